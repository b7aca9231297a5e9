//! The simulated robot behind its byte stream: it moves only by the masks the
//! real onboard logic accepted and keeps on, its safety trips cut the motion, runs
//! are reproducible from a seed, and the pty, duplex and lossy links work.

use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::Path;
use std::time::{Duration, Instant};

use brittlestar::config::{Config, TankConfig};
use brittlestar::geometry::Pose2;
use brittlestar::primitives::{Actuator, PrimitiveLibrary, Role};
use brittlestar::sim::device::{DeviceCore, SimDevice};
use brittlestar::sim::headless::HeadlessSim;
use brittlestar::sim::{LinkConfig, SimConfig};
use brittlestar_protocol::{
    encode_vec, Ack, AckResult, Decoder, Frame, HostMsg, Mask, Message, RobotMsg, TripReason,
    PROTOCOL_VERSION,
};

fn library() -> PrimitiveLibrary {
    PrimitiveLibrary::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/primitives.toml"))
        .expect("the shipped library loads")
}

fn sim(seed: u64) -> HeadlessSim {
    HeadlessSim::new(&SimConfig::default(), &TankConfig::default(), seed).expect("sim starts")
}

/// The stance mask of leader 0: limbs 1-4 press and sweep away from limb 0.
fn stance_mask() -> Mask {
    let lib = library();
    let p = &lib.primitives[0];
    p.mask_at(100)
}

fn hello() -> HostMsg {
    HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    }
}

fn on(mask: Mask, lease_ms: u32) -> HostMsg {
    HostMsg::Actuate { mask, lease_ms }
}

fn moved_m(a: Pose2, b: Pose2) -> f64 {
    (b.position - a.position).norm()
}

#[test]
fn no_on_command_never_moves() {
    let mut s = sim(3);
    let start = s.true_pose();
    s.idle(30_000);
    assert_eq!(s.true_pose(), start);
    assert_eq!(s.core().gate_on_ms(), 0);
    assert!(s.has_session());
}

#[test]
fn empty_and_refused_masks_give_no_motion() {
    let mut s = sim(4);
    let start = s.true_pose();
    for _ in 0..50 {
        s.send(HostMsg::Actuate {
            mask: Mask::EMPTY,
            lease_ms: 0,
        });
        s.idle(100);
    }
    // More springs than the robot allows at once: refused whole.
    s.send(HostMsg::Actuate {
        mask: Mask::ALL,
        lease_ms: 500,
    });
    s.idle(1000);
    // A lease of zero and one beyond the robot's maximum: rejected.
    s.send(HostMsg::Actuate {
        mask: stance_mask(),
        lease_ms: 0,
    });
    s.send(HostMsg::Actuate {
        mask: stance_mask(),
        lease_ms: 60_000,
    });
    s.idle(1000);
    // Garbage and a truncated frame: dropped by the decoder.
    s.send_raw(&[0x13, 0x37, 0xFF, 0x00, 0x42, 0x00]);
    let good = encode_vec(&Frame::host(
        900,
        HostMsg::Actuate {
            mask: stance_mask(),
            lease_ms: 1000,
        },
    ));
    s.send_raw(&good[..good.len() / 2]);
    s.send_raw(&[0x00]);
    s.idle(2000);
    assert_eq!(s.true_pose(), start);
    assert_eq!(s.core().gate_on_ms(), 0);
    assert!(s.rejected() >= 2, "lease 0 and lease 60 s are rejected");
    assert!(s.core().robot_decode_stats().errors() >= 2);
}

#[test]
fn actuate_without_a_session_does_nothing() {
    let mut core = DeviceCore::new(&SimConfig::default(), &TankConfig::default(), 5).expect("core");
    let start = core.robot().pose();
    core.host_write(&encode_vec(&Frame::host(
        0,
        HostMsg::Actuate {
            mask: stance_mask(),
            lease_ms: 1500,
        },
    )));
    core.advance(2000);
    assert_eq!(core.robot().pose(), start);
    let frames = Decoder::new().push_vec(&core.host_read());
    assert!(frames.iter().any(|f| matches!(
        f.msg,
        Message::Robot(RobotMsg::Ack(a)) if a.result == AckResult::NoSession
    )));
}

#[test]
fn a_primitive_moves_the_robot_toward_its_leader() {
    let lib = library();
    let mut s = sim(1);
    let p = &lib.primitives[0];
    let out = s.run_primitive(p);
    let d = out.end.position - out.start.position;
    assert!(d.norm() > 0.01, "{d:?}");
    let err = brittlestar::geometry::wrap_deg(d.angle().to_degrees() - 90.0);
    assert!(err.abs() < 30.0, "direction error {err}");
    assert!((out.duration_s - 2.52).abs() < 0.01, "{}", out.duration_s);
    assert!(out.trips.is_empty(), "{:?}", out.trips);
    assert_eq!(out.refused, Mask::EMPTY);
}

#[test]
fn lease_expiry_cuts_the_motion() {
    // The same stance held by renewals for 1.2 s, against one 150 ms lease
    // that the host never renews (it keeps heart-beating); both measured at 1.2 s.
    let mut full = sim(2);
    let a = full.true_pose();
    for _ in 0..6 {
        full.send(HostMsg::Actuate {
            mask: stance_mask(),
            lease_ms: 400,
        });
        full.idle(200);
    }
    let full_m = moved_m(a, full.true_pose());

    let mut cut = sim(2);
    let b = cut.true_pose();
    cut.send(HostMsg::Actuate {
        mask: stance_mask(),
        lease_ms: 150,
    });
    cut.idle(1200);
    let cut_m = moved_m(b, cut.true_pose());
    assert!(full_m > 0.01, "{full_m}");
    assert!(cut_m < 0.2 * full_m, "{cut_m} vs {full_m}");
    assert!(cut
        .trips()
        .iter()
        .any(|t| t.reason == TripReason::LeaseExpired));
    let springs = stance_mask().count() as u64;
    assert!(
        cut.core().gate_on_ms() <= springs * 160,
        "{}",
        cut.core().gate_on_ms()
    );
}

#[test]
fn host_watchdog_and_max_on_time_turn_everything_off() {
    // A host that dies after one long lease: the watchdog ends it at ~1 s.
    let mut s = sim(6);
    s.send(HostMsg::Actuate {
        mask: stance_mask(),
        lease_ms: 2000,
    });
    s.idle_silent(1500);
    assert_eq!(s.core().gates(), Mask::EMPTY);
    assert!(s
        .trips()
        .iter()
        .any(|t| t.reason == TripReason::HostWatchdog));
    let springs = stance_mask().count() as u64;
    assert!(s.core().gate_on_ms() <= springs * 1010);

    // A host that keeps renewing one spring forever: the hard maximum on-time.
    let mut s = sim(6);
    let one = Mask::EMPTY.with(Actuator::new(1, Role::Press).map_or(5, Actuator::index));
    // Renewed every 200 ms for 3.2 s (after its trip at 3 s, the next ON falls
    // in its cooling time and is refused).
    for _ in 0..16 {
        s.send(HostMsg::Actuate {
            mask: one,
            lease_ms: 400,
        });
        s.idle(200);
    }
    assert_eq!(s.core().gates(), Mask::EMPTY);
    assert!(s.trips().iter().any(|t| t.reason == TripReason::MaxOnTime));
    assert!(s.core().gate_on_ms() <= 3010, "{}", s.core().gate_on_ms());
}

#[test]
fn the_same_seed_gives_the_same_run() {
    let lib = library();
    let run = |seed: u64| {
        let mut s = sim(seed);
        let mut poses = Vec::new();
        for p in lib.primitives.iter().chain(lib.primitives.iter().rev()) {
            poses.push(s.run_primitive(p).end);
        }
        (poses, s.core().robot().wire(9).map(|w| w.temperature_c))
    };
    assert_eq!(run(11), run(11));
    assert_ne!(run(11).0, run(12).0);
}

#[test]
fn limb_strengths_change_with_the_seed() {
    let mut s = sim(1);
    let a = s.limb_strengths();
    s.randomize_limb_strengths(99);
    let b = s.limb_strengths();
    assert_ne!(a, b);
    let mean: f64 = b.iter().sum::<f64>() / 5.0;
    assert!((mean - 1.0).abs() < 0.05, "{b:?}");
}

#[test]
fn tank_walls_stop_the_robot() {
    let lib = library();
    let mut s = sim(8);
    let tank = TankConfig::default().floor();
    s.set_pose(Pose2::new(0.0, 0.15, 0.0));
    for _ in 0..20 {
        s.run_primitive(&lib.primitives[0]); // toward +Y
        assert!(tank.contains(s.true_pose().position));
    }
    assert!(s.true_pose().position.y <= tank.max.y - 0.1 + 1e-9);
}

#[test]
fn lossy_link_drops_and_corrupts_and_the_decoders_count_it() {
    let cfg = SimConfig {
        link: LinkConfig {
            drop_fraction: 0.02,
            corrupt_fraction: 0.02,
            seed: 4,
            latency_ms: 0,
        },
        ..SimConfig::default()
    };
    let mut core = DeviceCore::new(&cfg, &TankConfig::default(), 1).expect("core");
    let mut host_decoder = Decoder::new();
    let mut acks = 0;
    for seq in 0..300u16 {
        core.host_write(&encode_vec(&Frame::host(seq, HostMsg::Heartbeat)));
        core.advance(10);
        for f in host_decoder.push_vec(&core.host_read()) {
            if matches!(f.msg, Message::Robot(RobotMsg::Ack(_))) {
                acks += 1;
            }
        }
    }
    let (to_robot, to_host) = core.impair_stats();
    assert!(
        to_robot.dropped > 0 && to_robot.corrupted > 0,
        "{to_robot:?}"
    );
    assert!(to_host.dropped > 0 || to_host.corrupted > 0, "{to_host:?}");
    let robot = core.robot_decode_stats();
    assert!(robot.errors() > 0, "{robot:?}");
    assert!(robot.frames < 300 && robot.frames > 100, "{robot:?}");
    assert!(host_decoder.stats().errors() > 0);
    assert!(acks < 300 && acks > 30, "{acks}");
}

#[test]
fn latency_delays_the_answer() {
    let cfg = SimConfig {
        link: LinkConfig {
            latency_ms: 40,
            ..LinkConfig::default()
        },
        ..SimConfig::default()
    };
    let mut core = DeviceCore::new(&cfg, &TankConfig::default(), 1).expect("core");
    core.host_write(&encode_vec(&Frame::host(
        0,
        HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        },
    )));
    let mut dec = Decoder::new();
    let mut answered_at = None;
    while core.now_ms() < 500 && answered_at.is_none() {
        core.step();
        let frames = dec.push_vec(&core.host_read());
        if frames
            .iter()
            .any(|f| matches!(f.msg, Message::Robot(RobotMsg::Ack(a)) if a.seq == 0))
        {
            answered_at = Some(core.now_ms());
        }
    }
    let t = answered_at.expect("an answer");
    assert!((80..=90).contains(&t), "round trip {t} ms");
}

/// Reads frames from `read` until `want` says stop or the deadline passes.
fn read_frames(
    mut read: impl FnMut(&mut [u8]) -> usize,
    mut want: impl FnMut(&Frame) -> bool,
) -> Vec<Frame> {
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut dec = Decoder::new();
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    while Instant::now() < deadline {
        let n = read(&mut buf);
        for f in dec.push_vec(&buf[..n]) {
            let stop = want(&f);
            got.push(f);
            if stop {
                return got;
            }
        }
    }
    got
}

/// A device on a real pty (seed 1) and its slave opened for reading and writing.
fn pty_device() -> (SimDevice, std::path::PathBuf, std::fs::File) {
    let dev =
        SimDevice::spawn_pty(&SimConfig::default(), &TankConfig::default(), 1).expect("pty device");
    let path = dev.serial_path().expect("a pty path").to_path_buf();
    let port = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)
        .expect("open the slave");
    (dev, path, port)
}

/// What the port has within 50 ms (0 bytes when nothing came).
fn read_within_50ms(port: &mut std::fs::File, buf: &mut [u8]) -> usize {
    let mut fds = [nix::poll::PollFd::new(
        port.as_fd(),
        nix::poll::PollFlags::POLLIN,
    )];
    match nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(50u16)) {
        Ok(n) if n > 0 => port.read(buf).unwrap_or(0),
        _ => 0,
    }
}

#[test]
fn pty_device_answers_hello_and_actuate() {
    let (dev, path, mut port) = pty_device();
    let mut read = |buf: &mut [u8]| read_within_50ms(&mut port, buf);
    let mut w = std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .expect("open for writing");
    w.write_all(&encode_vec(&Frame::host(
        1,
        HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        },
    )))
    .expect("write");
    let frames = read_frames(&mut read, |f| {
        matches!(f.msg, Message::Robot(RobotMsg::Hello { .. }))
    });
    assert!(
        frames.iter().any(|f| matches!(
            f.msg,
            Message::Robot(RobotMsg::Ack(a)) if a.seq == 1 && a.result == AckResult::Ok
        )),
        "{frames:?}"
    );
    let mask = stance_mask();
    w.write_all(&encode_vec(&Frame::host(
        2,
        HostMsg::Actuate {
            mask,
            lease_ms: 300,
        },
    )))
    .expect("write");
    let frames = read_frames(
        &mut read,
        |f| matches!(f.msg, Message::Robot(RobotMsg::Ack(a)) if a.seq == 2),
    );
    assert!(
        frames.iter().any(|f| matches!(
            f.msg,
            Message::Robot(RobotMsg::Ack(a)) if a.seq == 2 && a.applied == mask
        )),
        "{frames:?}"
    );
    // The lease runs out on the robot: it reports the trip by itself.
    let frames = read_frames(
        &mut read,
        |f| matches!(f.msg, Message::Robot(RobotMsg::Trip(t)) if t.reason == TripReason::LeaseExpired),
    );
    assert!(frames.iter().any(|f| matches!(
        f.msg,
        Message::Robot(RobotMsg::Trip(t)) if t.reason == TripReason::LeaseExpired
    )));
    dev.shutdown();
}

/// Sends `Hello` as frame `seq` and waits (at most 5 s) for its Ack.
async fn hello_acked<S>(port: &mut S, seq: u16) -> Ack
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    port.write_all(&encode_vec(&Frame::host(seq, hello())))
        .await
        .expect("write");
    let mut dec = Decoder::new();
    let mut buf = [0u8; 256];
    tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let n = port.read(&mut buf).await.expect("read");
            for m in dec.push_robot_msgs(&buf[..n]) {
                if let RobotMsg::Ack(a) = m {
                    if a.seq == seq {
                        return a;
                    }
                }
            }
        }
    })
    .await
    .expect("an answer within 5 s")
}

#[tokio::test]
async fn duplex_device_speaks_the_protocol() {
    let (dev, mut host) = SimDevice::spawn_duplex(&SimConfig::default(), &TankConfig::default(), 1)
        .expect("duplex device");
    let ack = hello_acked(&mut host, 7).await;
    assert_eq!(ack.seq, 7);
    assert_eq!(ack.result, AckResult::Ok);
    let snaps = dev.snapshots();
    assert_eq!(snaps.borrow().limbs.len(), 5);
    drop(dev); // stops the thread
}

#[test]
fn the_default_config_loads_with_its_library() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    let cfg = Config::load(&path).expect("config/sim.toml loads");
    cfg.sim.validate().expect("valid sim section");
    let lib = brittlestar::config::load_library(&cfg).expect("library loads");
    assert_eq!(lib.primitives.len(), 5);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

    /// Random bytes on the link (after a valid session opened) never decode to a
    /// command, so the robot never turns anything on and never moves.
    #[test]
    fn random_bytes_never_move_the_robot(chunks in proptest::collection::vec(
        proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64), 1..20)) {
        let mut s = sim(9);
        let start = s.true_pose();
        for c in &chunks {
            s.send_raw(c);
            s.idle(50);
        }
        s.idle(500);
        proptest::prop_assert_eq!(s.core().gate_on_ms(), 0);
        proptest::prop_assert_eq!(s.true_pose(), start);
    }
}

/// The daemon's own code path: tokio-serial opens the pty slave as it would
/// /dev/ttyACM0.
#[tokio::test]
async fn tokio_serial_opens_the_pty() {
    use tokio_serial::SerialPortBuilderExt;
    let dev =
        SimDevice::spawn_pty(&SimConfig::default(), &TankConfig::default(), 1).expect("pty device");
    let path = dev
        .serial_path()
        .expect("path")
        .to_string_lossy()
        .into_owned();
    let mut port = tokio_serial::new(path, 115_200)
        .open_native_async()
        .expect("tokio-serial opens the pty slave");
    let ack = hello_acked(&mut port, 3).await;
    assert_eq!(ack.result, AckResult::Ok);
}

#[test]
fn a_cloned_sim_is_an_independent_fork() {
    let lib = library();
    let mut a = sim(21);
    a.run_primitive(&lib.primitives[2]);
    let mut b = a.clone();
    let pa = a.run_primitive(&lib.primitives[3]);
    let pb = b.run_primitive(&lib.primitives[3]);
    assert_eq!(pa, pb);
    b.run_primitive(&lib.primitives[0]);
    assert_ne!(a.true_pose(), b.true_pose());
}

/// A burst far larger than the pty can hold at once (issue 15, item 8): the
/// robot's replies back-pressure like a UART path instead of being cut
/// mid-frame. Every frame that arrives is intact, and every Heartbeat is either
/// acknowledged or counted as a whole dropped reply frame by the device.
#[test]
fn a_burst_of_heartbeats_is_answered_by_whole_frames() {
    const N: u16 = 1000;
    let (dev, _, mut port) = pty_device();
    let mut burst = Vec::new();
    for seq in 0..N {
        burst.extend_from_slice(&encode_vec(&Frame::host(seq, HostMsg::Heartbeat)));
    }
    port.write_all(&burst).expect("write the burst");
    let mut dec = Decoder::new();
    let mut acked = std::collections::BTreeSet::new();
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(10);
    // Let the device answer everything before reading, as a slow host would.
    std::thread::sleep(Duration::from_millis(300));
    while Instant::now() < deadline {
        let dropped = dev.tx_stats().frames_dropped;
        if acked.len() as u64 + dropped >= N as u64 {
            break;
        }
        let n = read_within_50ms(&mut port, &mut buf);
        for f in dec.push_vec(&buf[..n]) {
            if let Message::Robot(RobotMsg::Ack(a)) = f.msg {
                assert_eq!(a.result, AckResult::Ok, "{a:?}");
                acked.insert(a.seq);
            }
        }
    }
    let stats = *dec.stats();
    assert_eq!(stats.errors(), 0, "a reply frame arrived cut: {stats:?}");
    let tx = dev.tx_stats();
    assert_eq!(
        acked.len() as u64 + tx.frames_dropped,
        N as u64,
        "every Heartbeat is acked or its Ack counted as dropped: {} acked, {tx:?}",
        acked.len()
    );
    // The device's queue holds a burst this size: nothing had to be dropped.
    assert_eq!(tx.frames_dropped, 0, "{tx:?}");
    dev.shutdown();
}

/// 1,000 `GetStatus` in one write (issue 30): every one is answered, by
/// back-pressure, even by a host that only starts reading after a pause (the
/// replies, 88,000 bytes, are more than the robot's 32 KiB transmit FIFO and
/// the pty hold). Before flow control 373-531 were answered and the rest
/// dropped. The write runs on its own thread: it may block until the host
/// reads, as on a serial line with flow control.
#[test]
fn a_burst_of_get_status_is_answered_in_full() {
    const N: u16 = 1000;
    let (dev, _, mut port) = pty_device();
    let mut writer = port.try_clone().expect("a second handle");
    let mut burst = Vec::new();
    for seq in 0..N {
        burst.extend_from_slice(&encode_vec(&Frame::host(seq, HostMsg::GetStatus)));
    }
    let wrote = std::thread::spawn(move || writer.write_all(&burst));
    // A slow host: it reads only after the robot could have answered all.
    std::thread::sleep(Duration::from_millis(300));
    let mut dec = Decoder::new();
    let mut acked = std::collections::BTreeSet::new();
    let mut statuses = 0u32;
    let mut last_commands = 0;
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(20);
    while (acked.len() < N as usize || statuses < N as u32) && Instant::now() < deadline {
        let n = read_within_50ms(&mut port, &mut buf);
        for f in dec.push_vec(&buf[..n]) {
            match f.msg {
                Message::Robot(RobotMsg::Ack(a)) => {
                    assert_eq!(a.result, AckResult::Ok, "{a:?}");
                    acked.insert(a.seq);
                }
                Message::Robot(RobotMsg::Status(st)) => {
                    statuses += 1;
                    last_commands = st.counters.commands;
                }
                _ => {}
            }
        }
    }
    wrote
        .join()
        .expect("the writer thread")
        .expect("the whole burst was written");
    let tx = dev.tx_stats();
    assert_eq!(dec.stats().errors(), 0, "{:?}", dec.stats());
    assert_eq!(
        (acked.len(), statuses),
        (N as usize, N as u32),
        "every GetStatus answered: {tx:?}"
    );
    assert_eq!(last_commands, N as u32, "the robot handled each once");
    assert_eq!(tx.frames_dropped, 0, "{tx:?}");
    dev.shutdown();
}

/// A `Write` that hands complete lines to a channel.
struct LineSink {
    buf: Vec<u8>,
    tx: std::sync::mpsc::Sender<serde_json::Value>,
}

impl Write for LineSink {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        while let Some(i) = self.buf.iter().position(|&c| c == b'\n') {
            let line: Vec<u8> = self.buf.drain(..=i).collect();
            if let Ok(v) = serde_json::from_slice(&line) {
                let _ = self.tx.send(v);
            }
        }
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// `brittlestar sim`'s JSON lines show a state that lasted less than one
/// physics step (an ON cancelled by the next frame) and a change of trip
/// reason alone (AllOff, then a cooling refusal of the same SMA), which its
/// old 5 ms poll missed.
#[test]
fn sim_lines_show_short_states_and_reason_changes() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let cfg = Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml"))
        .expect("config");
    let (tx, rx) = std::sync::mpsc::channel();
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let sim = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            brittlestar::sim::standalone::run(
                &cfg,
                &brittlestar::sim::standalone::StandaloneOptions::default(),
                stop,
                LineSink {
                    buf: Vec::new(),
                    tx,
                },
            )
        })
    };
    let ready = rx.recv_timeout(Duration::from_secs(10)).expect("ready");
    assert_eq!(ready["event"], "ready");
    let mut port = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(ready["pty"].as_str().expect("pty path"))
        .expect("open the pty");
    let sma0 = Mask::EMPTY.with(0);
    // A short ON, then a second one refused while SMA 0 cools.
    let burst = [hello(), on(sma0, 500), HostMsg::AllOff, on(sma0, 500)];
    let bytes = brittlestar_protocol::encode_host_burst(burst);
    port.write_all(&bytes).expect("write");
    let mut lines = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if let Ok(v) = rx.recv_timeout(Duration::from_millis(50)) {
            let done = v["trip_reasons"]["0"] == "CoolingRefused";
            lines.push(v);
            if done {
                break;
            }
        }
    }
    stop.store(true, Ordering::SeqCst);
    sim.join().expect("sim thread").expect("sim ran");
    assert!(
        lines.iter().any(|v| v["on_mask"] == 1),
        "the short ON is printed: {lines:#?}"
    );
    let reasons: Vec<_> = lines
        .iter()
        .filter(|v| v["tripped"] == 1)
        .map(|v| v["trip_reasons"]["0"].clone())
        .collect();
    assert_eq!(
        reasons,
        [
            serde_json::json!("AllOff"),
            serde_json::json!("CoolingRefused")
        ],
        "{lines:#?}"
    );
}
