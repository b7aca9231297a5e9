//! Scenario self-tests of the central bridge as plain `fn()`s against a fake
//! clock and a fake robot (a decoder and chunker on the BLE side), run by the
//! host test suite and on a Cortex-M4 under QEMU.
//!
//! This module owns only tests; production code must not use it. Each test
//! panics on failure. No allocation.

use crate::{Central, CentralConfig, DEFAULT_HOST_SILENCE_MS, TO_HOST_QUEUE, TO_ROBOT_QUEUE};
use brittlestar_protocol::{
    encode, Ack, AckResult, CentralCmd, CentralMsg, ChunkRx, ChunkTx, Decoder, Frame, HostMsg,
    Mask, Message, RobotMsg, CENTRAL_SEQ, MAX_ATT_PAYLOAD, MAX_FRAME_LEN, PROTOCOL_VERSION,
};

brittlestar_firmware_common::selftests!("central":
    host_frames_reach_the_robot_in_chunks,
    corrupt_serial_frames_never_reach_ble,
    robot_frames_reach_the_host,
    ble_loss_is_reported_and_flushes,
    host_silence_sends_all_off_once,
    all_off_jumps_the_queue,
    queues_are_bounded,
    answers_hello_and_status,
);

fn frame_bytes(f: &Frame, out: &mut [u8; MAX_FRAME_LEN]) -> usize {
    encode(f, out).map_or(0, |b| b.len())
}

fn host(c: &mut Central, now: u64, f: Frame) {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = frame_bytes(&f, &mut buf);
    c.serial_rx(now, &buf[..n]);
}

/// Drains the BLE side into a fake robot; calls `seen` for each host frame.
fn drain_ble(
    c: &mut Central,
    rx: &mut ChunkRx,
    d: &mut Decoder,
    att: usize,
    mut seen: impl FnMut(Frame),
) {
    let mut chunk = [0u8; MAX_ATT_PAYLOAD];
    while let Some(n) = c.poll_ble(&mut chunk) {
        assert!(n <= att, "chunk of {n} bytes > ATT payload {att}");
        for f in rx.feed(&chunk[..n], d).flatten() {
            seen(f);
        }
    }
}

/// Drains the serial side; calls `seen` for each frame.
fn drain_serial(c: &mut Central, mut seen: impl FnMut(Frame)) {
    let mut d = Decoder::new();
    let mut buf = [0u8; MAX_FRAME_LEN];
    while let Some(n) = c.poll_serial(&mut buf) {
        let mut got = 0;
        for f in d.push(&buf[..n]).flatten() {
            seen(f);
            got += 1;
        }
        assert_eq!(got, 1, "one frame per poll_serial");
    }
}

/// Host frames come out of BLE, in order, within the ATT size, for every MTU.
pub fn host_frames_reach_the_robot_in_chunks() {
    for att in [20u16, 23, 100, 244] {
        let mut c = Central::new(CentralConfig::default());
        c.ble_connected(0, att);
        let (mut rx, mut d) = (ChunkRx::new(), Decoder::new());
        let mut expect = 0u16;
        for round in 0..20u16 {
            for k in 0..3u16 {
                let seq = round * 3 + k;
                let msg = if k == 1 {
                    HostMsg::Actuate {
                        mask: Mask::from_bits_truncate(u32::from(seq)),
                        lease_ms: 100,
                    }
                } else {
                    HostMsg::Heartbeat
                };
                host(&mut c, u64::from(seq), Frame::host(seq, msg));
            }
            drain_ble(&mut c, &mut rx, &mut d, usize::from(att), |f| {
                assert_eq!(f.seq, expect);
                expect += 1;
            });
        }
        assert_eq!(expect, 60);
        assert_eq!(d.stats().errors(), 0);
    }
}

/// Garbage and damaged frames on USB are dropped and counted at the central.
pub fn corrupt_serial_frames_never_reach_ble() {
    let mut c = Central::new(CentralConfig::default());
    c.ble_connected(0, 244);
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = frame_bytes(&Frame::host(1, HostMsg::AllOff), &mut buf);
    buf[3] ^= 0x10;
    c.serial_rx(1, &buf[..n]);
    c.serial_rx(1, &[0x11, 0x22, 0x33, 0x00]);
    let mut chunk = [0u8; 244];
    assert_eq!(c.poll_ble(&mut chunk), None);
    assert_eq!(c.status().serial_rx_errors, 2);
    assert_eq!(c.status().serial_rx_frames, 0);
}

/// Robot frames in chunks reach the host whole; a lost chunk drops only the
/// frames it touched.
pub fn robot_frames_reach_the_host() {
    let mut c = Central::new(CentralConfig::default());
    c.ble_connected(0, 20);
    drain_serial(&mut c, |_| {});
    let mut tx = ChunkTx::new();
    let mut stream = [0u8; 512];
    let mut len = 0;
    for seq in 0..10u16 {
        let ack = RobotMsg::Ack(Ack {
            seq,
            result: AckResult::Ok,
            applied: Mask::EMPTY,
            refused: Mask::EMPTY,
        });
        len += encode(&Frame::robot(seq, ack), &mut stream[len..]).map_or(0, |b| b.len());
    }
    let mut at = 0;
    let mut k = 0;
    while at < len {
        let mut chunk = [0u8; 20];
        let (n, clen) = tx.write_chunk(&stream[at..len], 20, &mut chunk);
        at += n;
        k += 1;
        if k != 4 {
            c.ble_rx(1, &chunk[..clen]);
        }
    }
    let mut got = 0;
    let mut last = None;
    drain_serial(&mut c, |f| {
        if let Message::Robot(RobotMsg::Ack(a)) = f.msg {
            if let Some(l) = last {
                assert!(a.seq > l, "in order");
            }
            last = Some(a.seq);
            got += 1;
        }
    });
    assert!(
        (7..10).contains(&got),
        "one lost chunk costs one or two frames, got {got}"
    );
    let s = c.status();
    assert_eq!(s.ble_rx_gaps, 1);
    assert_eq!(s.ble_rx_errors, 1, "the damaged frame is counted once");
}

/// BLE loss: the host hears `Link { up: false }`; queued commands are dropped,
/// never delivered on the next connection.
pub fn ble_loss_is_reported_and_flushes() {
    let mut c = Central::new(CentralConfig::default());
    c.ble_connected(0, 20);
    host(&mut c, 1, Frame::host(1, HostMsg::Heartbeat));
    host(&mut c, 1, Frame::host(2, HostMsg::Heartbeat));
    c.ble_disconnected(2);
    host(&mut c, 3, Frame::host(3, HostMsg::Heartbeat));
    let mut links = [None; 4];
    let mut n = 0;
    drain_serial(&mut c, |f| {
        if let Message::Central(CentralMsg::Link { up, att_payload }) = f.msg {
            links[n] = Some((up, att_payload));
            n += 1;
        }
    });
    assert_eq!(&links[..2], &[Some((true, 20)), Some((false, 0))]);
    assert_eq!(c.status().link_losses, 1);
    assert_eq!(c.status().to_robot_dropped, 3);
    c.ble_connected(4, 244);
    let (mut rx, mut d) = (ChunkRx::new(), Decoder::new());
    let mut delivered = 0;
    drain_ble(&mut c, &mut rx, &mut d, 244, |_| delivered += 1);
    assert_eq!(
        delivered, 0,
        "stale frames are not delivered after reconnect"
    );
}

/// Host silent for `host_silence_ms` with the link up: one `AllOff` to the
/// robot with `CENTRAL_SEQ`, one `HostSilent` to the host.
pub fn host_silence_sends_all_off_once() {
    let mut c = Central::new(CentralConfig::default());
    c.ble_connected(0, 20);
    host(&mut c, 100, Frame::host(1, HostMsg::Heartbeat));
    let (mut rx, mut d) = (ChunkRx::new(), Decoder::new());
    let mut all_offs = 0;
    let silence = u64::from(DEFAULT_HOST_SILENCE_MS);
    for t in 100..100 + silence {
        c.tick(t);
    }
    drain_ble(&mut c, &mut rx, &mut d, 20, |f| {
        assert_eq!(f, Frame::host(1, HostMsg::Heartbeat));
    });
    for t in 100 + silence..3000 {
        c.tick(t);
        drain_ble(&mut c, &mut rx, &mut d, 20, |f| {
            assert_eq!(f, Frame::host(CENTRAL_SEQ, HostMsg::AllOff));
            assert_eq!(t, 100 + silence, "sent when the silence reaches the limit");
            all_offs += 1;
        });
    }
    assert_eq!(all_offs, 1);
    let mut silent = 0;
    drain_serial(&mut c, |f| {
        if let Message::Central(CentralMsg::HostSilent { silent_ms }) = f.msg {
            assert_eq!(u64::from(silent_ms), silence);
            silent += 1;
        }
    });
    assert_eq!(silent, 1);
    // The host is back, then silent again: a second episode.
    host(&mut c, 3000, Frame::host(2, HostMsg::Heartbeat));
    c.tick(3000 + silence);
    drain_ble(&mut c, &mut rx, &mut d, 20, |_| {});
    assert_eq!(c.status().host_silences, 2);
}

/// An `AllOff` overtakes queued `Actuate`s (which it overrides anyway).
pub fn all_off_jumps_the_queue() {
    let mut c = Central::new(CentralConfig::default());
    c.ble_connected(0, 20);
    for seq in 1..=4 {
        let a = HostMsg::Actuate {
            mask: Mask::ALL,
            lease_ms: 100,
        };
        host(&mut c, 1, Frame::host(seq, a));
    }
    host(&mut c, 1, Frame::host(5, HostMsg::GetStatus));
    host(&mut c, 1, Frame::host(6, HostMsg::AllOff));
    let (mut rx, mut d) = (ChunkRx::new(), Decoder::new());
    let mut order = [0u16; 8];
    let mut n = 0;
    drain_ble(&mut c, &mut rx, &mut d, 20, |f| {
        order[n] = f.seq;
        n += 1;
    });
    // Nothing was polled yet, so all four Actuates are removed and AllOff
    // goes first.
    assert_eq!(&order[..n], &[6, 5]);
    assert_eq!(c.status().to_robot_dropped, 4);
}

/// Neither queue grows past its bound; the newest frames survive.
pub fn queues_are_bounded() {
    let mut c = Central::new(CentralConfig::default());
    c.ble_connected(0, 20);
    for seq in 0..100u16 {
        host(&mut c, 1, Frame::host(seq, HostMsg::Heartbeat));
        assert!(c.to_robot_len() <= TO_ROBOT_QUEUE);
    }
    let (mut rx, mut d) = (ChunkRx::new(), Decoder::new());
    let mut first = None;
    let mut n = 0;
    drain_ble(&mut c, &mut rx, &mut d, 20, |f| {
        first.get_or_insert(f.seq);
        n += 1;
    });
    assert_eq!(n, TO_ROBOT_QUEUE);
    assert_eq!(first, Some(100 - TO_ROBOT_QUEUE as u16));
    for _ in 0..100 {
        host(&mut c, 1, Frame::to_central(1, CentralCmd::GetStatus));
        assert!(c.to_host_len() <= TO_HOST_QUEUE);
    }
    assert!(c.status().to_host_dropped > 0);
}

/// `CentralCmd::Hello` gets `Hello` + `Link`; `GetStatus` gets `Status`.
pub fn answers_hello_and_status() {
    let mut c = Central::new(CentralConfig::default());
    let mut boot_hello = false;
    drain_serial(&mut c, |f| {
        boot_hello |= matches!(f.msg, Message::Central(CentralMsg::Hello { .. }));
    });
    assert!(boot_hello, "Hello at boot");
    host(
        &mut c,
        5,
        Frame::to_central(
            1,
            CentralCmd::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
        ),
    );
    host(&mut c, 6, Frame::to_central(2, CentralCmd::GetStatus));
    let mut kinds = [0u8; 4];
    let mut n = 0;
    drain_serial(&mut c, |f| {
        kinds[n] = match f.msg {
            Message::Central(CentralMsg::Hello {
                protocol_version, ..
            }) => {
                assert_eq!(protocol_version, PROTOCOL_VERSION);
                1
            }
            Message::Central(CentralMsg::Link { up, .. }) => {
                assert!(!up);
                2
            }
            Message::Central(CentralMsg::Status(s)) => {
                assert_eq!(s.serial_rx_frames, 2);
                assert_eq!(s.uptime_ms, 6);
                3
            }
            _ => 9,
        };
        n += 1;
    });
    assert_eq!(&kinds[..n], &[1, 2, 3]);
}
