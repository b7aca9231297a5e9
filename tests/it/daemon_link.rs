//! The link actor against a robot running the real onboard firmware logic
//! (`brittlestar_onboard::OnboardLink`) at the far end of an in-memory duplex:
//! handshake, acks with the applied mask, retries, garbage, end of file, silence,
//! reconnection and the version check.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use brittlestar::link::{self, ChannelConnector, LinkConfig, LinkError, LinkEvent, LinkState};
use brittlestar::safety::{EstopLatch, SafetyConfig, SafetySupervisor, SupervisedMask};
use brittlestar_onboard::OnboardLink;
use brittlestar_protocol::{
    encode_vec, Ack, AckResult, Decoder, Frame, HostMsg, Limits, Mask, Message, RobotMsg,
    PROTOCOL_VERSION,
};
use tokio::io::{split, AsyncReadExt, AsyncWriteExt, DuplexStream};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

#[derive(Clone, Default)]
struct RobotOpts {
    /// Drop this many `Actuate` frames before letting them through.
    drop_actuates: usize,
    /// Write this garbage before every reply.
    garbage: Vec<u8>,
    /// Stop answering (but keep the stream open) after this many host frames.
    mute_after: Option<usize>,
    /// Set by the test: the robot stops reading for this long, once.
    pause_reads: Option<Arc<Mutex<Option<Duration>>>>,
}

/// What the robot's MOSFETs are, shared with the test.
type Gates = Arc<Mutex<Mask>>;

/// A robot: the real onboard logic behind a byte stream, clocked by tokio time.
async fn robot(stream: DuplexStream, opts: RobotOpts, gates: Gates, stop: CancellationToken) {
    let (mut rd, mut wr) = split(stream);
    let mut link = OnboardLink::new(Limits::DEFAULT);
    let mut filter = Decoder::new();
    let t0 = tokio::time::Instant::now();
    let mut dropped = 0;
    let mut seen = 0;
    let mut buf = [0u8; 1024];
    let mut tick = tokio::time::interval(Duration::from_millis(5));
    loop {
        let pause = opts
            .pause_reads
            .as_ref()
            .and_then(|p| p.lock().unwrap().take());
        if let Some(d) = pause {
            tokio::time::sleep(d).await;
        }
        let mut out = Vec::new();
        let now = || t0.elapsed().as_millis() as u64;
        tokio::select! {
            () = stop.cancelled() => return,
            r = rd.read(&mut buf) => {
                let n = match r { Ok(0) | Err(_) => return, Ok(n) => n };
                // Re-frame the host's bytes so frames can be dropped on purpose.
                for f in filter.push(&buf[..n]).flatten() {
                    seen += 1;
                    if matches!(f.msg, Message::Host(HostMsg::Actuate { .. })) && dropped < opts.drop_actuates {
                        dropped += 1;
                        continue;
                    }
                    link.receive(now(), &encode_vec(&f), &mut |b| out.extend_from_slice(b));
                }
            }
            _ = tick.tick() => link.tick(now(), &mut |b| out.extend_from_slice(b)),
        }
        *gates.lock().unwrap() = link.gates();
        if opts.mute_after.is_some_and(|m| seen > m) {
            continue;
        }
        if !out.is_empty() {
            let mut bytes = opts.garbage.clone();
            bytes.extend_from_slice(&out);
            if wr.write_all(&bytes).await.is_err() {
                return;
            }
        }
    }
}

fn fast_config() -> LinkConfig {
    LinkConfig {
        port: "duplex".into(),
        heartbeat_ms: 50,
        ack_timeout_ms: 60,
        retries: 2,
        silence_ms: 400,
        handshake_timeout_ms: 800,
        reconnect_min_ms: 20,
        reconnect_max_ms: 200,
        ..LinkConfig::default()
    }
}

struct Rig {
    handle: link::LinkHandle,
    /// The e-stop line the link reads before every mask.
    estop: EstopLatch,
    streams: mpsc::Sender<DuplexStream>,
    cancel: CancellationToken,
    task: tokio::task::JoinHandle<()>,
}

fn rig(config: LinkConfig) -> Rig {
    rig_with(config, None)
}

fn rig_with(config: LinkConfig, metrics: Option<Arc<brittlestar::metrics::Metrics>>) -> Rig {
    let (streams, rx) = mpsc::channel(4);
    let cancel = CancellationToken::new();
    let estop = EstopLatch::new();
    let (handle, task) = link::spawn(
        config,
        ChannelConnector::new(rx, "duplex"),
        metrics,
        estop.clone(),
        cancel.clone(),
    );
    Rig {
        handle,
        estop,
        streams,
        cancel,
        task,
    }
}

/// Plugs in a new robot; returns its gates and its stop token.
async fn plug(rig: &Rig, opts: RobotOpts) -> (Gates, CancellationToken) {
    plug_through(rig, opts, 4096).await
}

/// [`plug`] through a duplex that buffers `buffer` bytes each way.
async fn plug_through(rig: &Rig, opts: RobotOpts, buffer: usize) -> (Gates, CancellationToken) {
    let (host_end, robot_end) = tokio::io::duplex(buffer);
    let gates = Gates::default();
    let stop = CancellationToken::new();
    tokio::spawn(robot(robot_end, opts, gates.clone(), stop.clone()));
    rig.streams.send(host_end).await.unwrap();
    (gates, stop)
}

/// [`plug`], then waits for the link to come up.
async fn plug_up(rig: &Rig, opts: RobotOpts) -> (Gates, CancellationToken) {
    let plugged = plug(rig, opts).await;
    assert!(
        rig.handle.wait_up(Duration::from_secs(3)).await,
        "the link did not come up"
    );
    plugged
}

/// Limb 0 on for `lease_ms`, untimed; the robot's ack.
async fn limb0_on(rig: &Rig, lease_ms: u32) -> Ack {
    rig.handle
        .actuate(supervised(limb0(), lease_ms), None)
        .await
        .expect("the robot acknowledges limb 0")
}

/// The reason of the next `Lost` event, within `within`.
async fn lost_within(
    events: &mut tokio::sync::broadcast::Receiver<LinkEvent>,
    within: Duration,
    what: &str,
) -> String {
    tokio::time::timeout(within, async {
        loop {
            if let Ok(LinkEvent::Lost { reason }) = events.recv().await {
                return reason;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("{what}"))
}

/// A command now is refused: the link is down.
async fn assert_down(rig: &Rig) {
    let err = rig.handle.actuate(supervised(limb0(), 300), None).await;
    assert!(matches!(err, Err(LinkError::Down(_))), "{err:?}");
}

fn limb0() -> Mask {
    Mask::limb(0).unwrap()
}

/// `mask` for `lease_ms` as a fresh safety supervisor lets it out (pose and link
/// just seen): the only kind of mask the link accepts.
fn supervised(mask: Mask, lease_ms: u32) -> SupervisedMask {
    let mut sup = SafetySupervisor::new(SafetyConfig::default());
    sup.pose_seen(Duration::ZERO);
    sup.link_heard(Duration::ZERO);
    let d = sup.filter(Duration::ZERO, mask, lease_ms);
    assert_eq!(
        (d.mask(), d.lease_ms()),
        (mask, lease_ms),
        "the supervisor clipped it"
    );
    d.supervised()
}

#[tokio::test]
async fn handshake_then_ack_carries_the_applied_mask() {
    let rig = rig(fast_config());
    let (gates, _stop) = plug_up(&rig, RobotOpts::default()).await;
    let st = rig.handle.status().borrow().clone();
    assert_eq!(st.robot_version, Some(PROTOCOL_VERSION));
    let ack = limb0_on(&rig, 500).await;
    assert_eq!(ack.result, AckResult::Ok);
    assert_eq!(ack.applied, limb0());
    assert_eq!(
        *gates.lock().unwrap(),
        limb0(),
        "the robot's gates follow the command"
    );
    let ack = rig.handle.all_off().await.unwrap();
    assert!(ack.applied.is_empty());
    assert!(gates.lock().unwrap().is_empty());
    // Heartbeats are acked and timed: waited for on the link's own status (the
    // deadline only bounds a hang).
    // (The watch's guard is dropped at once: held, it would block the actor.)
    let mut status = rig.handle.status();
    let heard = tokio::time::timeout(
        Duration::from_secs(10),
        status.wait_for(|st| {
            st.rtt.is_some() && st.counters.frames_rx > 3 && st.counters.frames_tx > 3
        }),
    )
    .await
    .is_ok_and(|r| r.is_ok());
    assert!(
        heard,
        "no timed heartbeats: {:?}",
        rig.handle.status().borrow().counters
    );
    let status = rig.handle.robot_status().await.unwrap();
    assert!(status.session);
    rig.cancel.cancel();
    rig.task.await.unwrap();
}

/// A mask handed over after the e-stop line was pulled never reaches the robot,
/// even one that a supervisor let through before the pull: the link refuses
/// it, and an all-off still goes. After the release masks go again.
#[tokio::test]
async fn a_mask_after_the_estop_line_is_pulled_is_refused_unsent() {
    let rig = rig(fast_config());
    let (gates, _stop) = plug_up(&rig, RobotOpts::default()).await;
    let before = supervised(limb0(), 500);
    let pull = rig.estop.trip();
    let err = rig.handle.actuate(before, None).await;
    assert!(matches!(err, Err(LinkError::Estopped)), "{err:?}");
    assert!(gates.lock().unwrap().is_empty(), "nothing came on");
    let ack = rig.handle.all_off().await.expect("an all-off still goes");
    assert!(ack.applied.is_empty());
    rig.estop.take(pull);
    assert!(rig.estop.release());
    assert_eq!(limb0_on(&rig, 500).await.applied, limb0());
    assert_eq!(*gates.lock().unwrap(), limb0());
    rig.cancel.cancel();
    rig.task.await.unwrap();
}

#[tokio::test]
async fn a_timed_mask_observes_frame_to_mask_latency_at_its_write() {
    let metrics = Arc::new(brittlestar::metrics::Metrics::new());
    let rig = rig_with(fast_config(), Some(metrics.clone()));
    let (gates, _stop) = plug_up(&rig, RobotOpts::default()).await;
    // An untimed mask (a later phase, a manual run) is not observed.
    limb0_on(&rig, 500).await;
    assert_eq!(metrics.frame_to_mask.count(), 0);
    // Captured 30 ms before the decision, handed over now: at least 30 ms.
    let now = std::time::Instant::now();
    let basis = link::FrameBasis {
        captured: now - Duration::from_millis(40),
        decided: now - Duration::from_millis(10),
        handed: now,
    };
    let ack = rig
        .handle
        .actuate(supervised(Mask::limb(1).unwrap(), 500), Some(basis))
        .await
        .unwrap();
    assert_eq!(ack.applied, Mask::limb(1).unwrap());
    assert_eq!(*gates.lock().unwrap(), Mask::limb(1).unwrap());
    assert_eq!(metrics.frame_to_mask.count(), 1);
    let p50 = metrics.frame_to_mask.quantile(0.5).unwrap();
    assert!(p50 >= 0.03, "{p50}");
    // Refused without a session: no write, no observation.
    rig.cancel.cancel();
    rig.task.await.unwrap();
    assert!(rig
        .handle
        .actuate(supervised(limb0(), 500), Some(basis))
        .await
        .is_err());
    assert_eq!(metrics.frame_to_mask.count(), 1);
}

#[tokio::test]
async fn lost_command_is_retried_until_acked() {
    let rig = rig(fast_config());
    let (gates, _stop) = plug_up(
        &rig,
        RobotOpts {
            drop_actuates: 1,
            ..RobotOpts::default()
        },
    )
    .await;
    let ack = limb0_on(&rig, 500).await;
    assert_eq!(ack.applied, limb0());
    assert_eq!(*gates.lock().unwrap(), limb0());
    assert_eq!(rig.handle.status().borrow().counters.retries, 1);
}

#[tokio::test]
async fn garbage_on_the_line_is_counted_and_survived() {
    let rig = rig(fast_config());
    // Three corrupt frames per reply: random bytes, a short COBS run, a bad CRC.
    let garbage = vec![
        0x13, 0x37, 0xFF, 0x00, 0x05, 0x11, 0x22, 0x00, 0x08, 1, 2, 3, 4, 5, 6, 7, 0x00,
    ];
    let (_gates, _stop) = plug_up(
        &rig,
        RobotOpts {
            garbage,
            ..RobotOpts::default()
        },
    )
    .await;
    for _ in 0..5 {
        let ack = limb0_on(&rig, 300).await;
        assert_eq!(ack.applied, limb0());
    }
    let st = rig.handle.status().borrow().clone();
    assert!(
        st.counters.decode.dropped() >= 5,
        "{:?}",
        st.counters.decode
    );
    assert_eq!(st.state, LinkState::Up);
}

#[tokio::test]
async fn end_of_file_cuts_off_then_reconnects() {
    let rig = rig(fast_config());
    let mut events = rig.handle.events();
    let (gates, stop) = plug_up(&rig, RobotOpts::default()).await;
    limb0_on(&rig, 1500).await;
    assert_eq!(*gates.lock().unwrap(), limb0());
    stop.cancel(); // the robot end closes: EOF on the host side
    let lost = lost_within(&mut events, Duration::from_secs(2), "no cut-off event").await;
    assert!(lost.contains("end of file"), "{lost}");
    assert_down(&rig).await;
    // Plug a fresh robot: the link reopens, starts with an AllOff, and goes on.
    let (gates2, _stop2) = plug_up(&rig, RobotOpts::default()).await;
    assert!(gates2.lock().unwrap().is_empty());
    let ack = limb0_on(&rig, 300).await;
    assert_eq!(ack.applied, limb0());
    assert_eq!(rig.handle.status().borrow().counters.reconnects, 1);
}

#[tokio::test]
async fn silence_is_a_lost_link() {
    let rig = rig(fast_config());
    let mut events = rig.handle.events();
    let (_gates, _stop) = plug(
        &rig,
        RobotOpts {
            mute_after: Some(4),
            ..RobotOpts::default()
        },
    )
    .await;
    let reason = lost_within(
        &mut events,
        Duration::from_secs(3),
        "silence was not detected",
    )
    .await;
    assert!(reason.contains("no frame"), "{reason}");
    let st = rig.handle.status();
    let st = st.borrow();
    assert_ne!(st.state, LinkState::Up);
}

#[tokio::test]
async fn shutdown_sends_an_acknowledged_all_off() {
    let rig = rig(fast_config());
    let (gates, _stop) = plug_up(&rig, RobotOpts::default()).await;
    limb0_on(&rig, 1500).await;
    assert_eq!(*gates.lock().unwrap(), limb0());
    rig.cancel.cancel();
    rig.task.await.unwrap();
    assert!(gates.lock().unwrap().is_empty(), "the robot was left on");
}

/// A shutdown that comes while the actor is busy writing (here: the robot
/// stopped reading for 100 ms, a mask is stuck in a 16-byte pipe) still shuts
/// the session down with its acknowledged all-off once the write goes through.
/// On paused time, so the sleeps order the steps whatever the machine's load. The actor
/// used to take a cancellation only while it waited in its `select!`: one that
/// came during a write left the session open, and the link never stopped.
#[tokio::test(start_paused = true)]
async fn a_shutdown_during_a_write_still_ends_all_off() {
    // A write may wait up to the ack timeout: well past the robot's pause.
    let rig = rig(LinkConfig {
        ack_timeout_ms: 1000,
        silence_ms: 2000,
        ..fast_config()
    });
    let pause = Arc::new(Mutex::new(None));
    let opts = RobotOpts {
        pause_reads: Some(pause.clone()),
        ..RobotOpts::default()
    };
    let (gates, _stop) = plug_through(&rig, opts, 16).await;
    assert!(rig.handle.wait_up(Duration::from_secs(3)).await, "never up");
    limb0_on(&rig, 1500).await;
    *pause.lock().unwrap() = Some(Duration::from_millis(100));
    // The robot is asleep at its next turn (every 5 ms); the next mask's bytes
    // then wait in the pipe, with the actor in its write.
    tokio::time::sleep(Duration::from_millis(20)).await;
    let stuck = rig
        .handle
        .actuate(supervised(Mask::limb(1).unwrap(), 1500), None);
    tokio::time::sleep(Duration::from_millis(30)).await;
    rig.cancel.cancel();
    let ended = tokio::time::timeout(Duration::from_secs(3), rig.task).await;
    assert!(
        ended.is_ok(),
        "the link did not stop after a shutdown during a write"
    );
    drop(stuck);
    assert!(gates.lock().unwrap().is_empty(), "the robot was left on");
}

/// A robot of another protocol version (written by hand: the onboard logic only
/// ever speaks this version).
async fn foreign_robot(stream: DuplexStream) {
    let (mut rd, mut wr) = split(stream);
    let mut dec = Decoder::new();
    let mut buf = [0u8; 256];
    let mut seq = 0u16;
    while let Ok(n) = rd.read(&mut buf).await {
        if n == 0 {
            return;
        }
        for f in dec.push(&buf[..n]).flatten() {
            if let Message::Host(HostMsg::Hello { .. }) = f.msg {
                let ack = Ack {
                    seq: f.seq,
                    result: AckResult::VersionMismatch,
                    applied: Mask::EMPTY,
                    refused: Mask::EMPTY,
                };
                let mut out = encode_vec(&Frame::robot(seq, RobotMsg::Ack(ack)));
                out.extend(encode_vec(&Frame::robot(
                    seq + 1,
                    RobotMsg::Hello {
                        protocol_version: PROTOCOL_VERSION + 1,
                        uptime_ms: 5,
                    },
                )));
                seq += 2;
                if wr.write_all(&out).await.is_err() {
                    return;
                }
            }
        }
    }
}

#[tokio::test]
async fn version_mismatch_is_a_clear_error() {
    let rig = rig(fast_config());
    let (host_end, robot_end) = tokio::io::duplex(4096);
    tokio::spawn(foreign_robot(robot_end));
    rig.streams.send(host_end).await.unwrap();
    let mut st = rig.handle.status();
    let s = tokio::time::timeout(
        Duration::from_secs(3),
        st.wait_for(|s| s.state == LinkState::VersionMismatch),
    )
    .await
    .expect("mismatch not reported")
    .unwrap()
    .clone();
    let detail = s.detail.unwrap_or_default();
    assert!(
        detail.contains(&format!("version {}", PROTOCOL_VERSION + 1)),
        "{detail}"
    );
    assert_down(&rig).await;
}
