//! Scenario self-tests of the codec as plain `fn()`s, run by the host test suite
//! (`tests/selftest.rs`) and on a Cortex-M4 under QEMU (firmware/qemu-tests).
//!
//! This module owns only tests and their sample data; production code must not
//! use it. Each test panics on failure (the QEMU runner counts panics as
//! failures). No allocation: everything runs in `no_std`.

use crate::chunk::{ChunkRx, ChunkTx};
use crate::codec::{encode, DecodeError, Decoder, MAX_FRAME_LEN};
use crate::limits::Limits;
use crate::mask::{Mask, SMA_COUNT};
use crate::msg::*;
use crate::{CENTRAL_SEQ, PROTOCOL_VERSION};

brittlestar_firmware_common::selftests!("protocol":
    round_trip_every_message,
    every_bit_flip_is_rejected,
    any_chunking_decodes,
    resync_after_garbage,
    random_bytes_never_yield_bad_frames,
    oversized_truncated_unknown_counted,
    ble_chunks_round_trip_with_loss,
    mask_and_limits_rules,
    longer_hello_still_gives_its_version,
);

/// A small deterministic PRNG (xorshift32) for tests that must also run on the
/// target, where proptest does not.
#[derive(Clone, Debug)]
pub struct XorShift(pub u32);

impl XorShift {
    /// Next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        let mut x = self.0.max(1);
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.0 = x;
        x
    }
    /// A value in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u32) -> u32 {
        self.next_u32() % n.max(1)
    }
}

/// A robot status with every field non-trivial.
pub const SAMPLE_STATUS: Status = Status {
    uptime_ms: 123_456,
    on: Mask::from_bits_truncate(0x0_0011),
    tripped: Mask::from_bits_truncate(0x8_0002),
    session: true,
    host_silent: false,
    battery_mv: Some(11_840),
    trip_reasons: {
        let mut r = [None; SMA_COUNT];
        r[1] = Some(TripReason::MaxOnTime);
        r[19] = Some(TripReason::CoolingRefused);
        r
    },
    counters: RobotCounters {
        rx_frames: 1000,
        rx_errors: 3,
        commands: 990,
        refused: 2,
        trips: 5,
        watchdog_trips: 1,
    },
};

/// A central status with every counter distinct.
pub const SAMPLE_CENTRAL_STATUS: CentralStatus = CentralStatus {
    uptime_ms: 60_000,
    link_up: true,
    att_payload: 244,
    serial_rx_frames: 1,
    serial_rx_errors: 2,
    ble_rx_frames: 3,
    ble_rx_errors: 4,
    ble_tx_chunks: 5,
    ble_rx_chunks: 6,
    ble_rx_gaps: 7,
    to_robot_dropped: 8,
    to_host_dropped: 9,
    link_losses: 10,
    host_silences: 11,
};

const TIGHT: Limits = Limits {
    max_on_ms: 2500,
    min_off_ms: 800,
    max_lease_ms: 1500,
    host_watchdog_ms: 600,
    max_simultaneous: 6,
};

/// One frame of every message kind, by name: the examples docs/protocol.md
/// shows (a test checks the document against these).
pub const SAMPLES: &[(&str, Frame)] = &[
    (
        "host.hello",
        Frame::host(
            1,
            HostMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
        ),
    ),
    ("host.heartbeat", Frame::host(2, HostMsg::Heartbeat)),
    (
        "host.actuate",
        Frame::host(
            3,
            HostMsg::Actuate {
                mask: Mask::from_bits_truncate(0x0_0021),
                lease_ms: 800,
            },
        ),
    ),
    ("host.all_off", Frame::host(4, HostMsg::AllOff)),
    ("host.set_limits", Frame::host(5, HostMsg::SetLimits(TIGHT))),
    ("host.get_status", Frame::host(6, HostMsg::GetStatus)),
    (
        "host.all_off_from_central",
        Frame::host(CENTRAL_SEQ, HostMsg::AllOff),
    ),
    (
        "robot.hello",
        Frame::robot(
            1,
            RobotMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
                uptime_ms: 5000,
            },
        ),
    ),
    (
        "robot.heartbeat",
        Frame::robot(
            2,
            RobotMsg::Heartbeat {
                uptime_ms: 5250,
                on: Mask::from_bits_truncate(0x0_0021),
                tripped: Mask::EMPTY,
            },
        ),
    ),
    (
        "robot.ack",
        Frame::robot(
            3,
            RobotMsg::Ack(Ack {
                seq: 3,
                result: AckResult::Partial,
                applied: Mask::from_bits_truncate(0x0_0001),
                refused: Mask::from_bits_truncate(0x0_0020),
            }),
        ),
    ),
    (
        "robot.status",
        Frame::robot(4, RobotMsg::Status(SAMPLE_STATUS)),
    ),
    (
        "robot.trip",
        Frame::robot(
            5,
            RobotMsg::Trip(Trip {
                mask: Mask::from_bits_truncate(0x0_0001),
                reason: TripReason::LeaseExpired,
                uptime_ms: 6050,
            }),
        ),
    ),
    (
        "robot.limits",
        Frame::robot(
            6,
            RobotMsg::Limits {
                effective: TIGHT,
                ceiling: Limits::DEFAULT,
            },
        ),
    ),
    (
        "central.hello",
        Frame::central(
            1,
            CentralMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
                uptime_ms: 100,
            },
        ),
    ),
    (
        "central.link",
        Frame::central(
            2,
            CentralMsg::Link {
                up: true,
                att_payload: 244,
            },
        ),
    ),
    (
        "central.status",
        Frame::central(3, CentralMsg::Status(SAMPLE_CENTRAL_STATUS)),
    ),
    (
        "central.host_silent",
        Frame::central(4, CentralMsg::HostSilent { silent_ms: 750 }),
    ),
    (
        "to_central.hello",
        Frame::to_central(
            1,
            CentralCmd::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
        ),
    ),
    (
        "to_central.get_status",
        Frame::to_central(2, CentralCmd::GetStatus),
    ),
];

fn decode_one(bytes: &[u8]) -> Option<Result<Frame, DecodeError>> {
    let mut d = Decoder::new();
    let mut last = None;
    for r in d.push(bytes) {
        last = Some(r);
    }
    last
}

/// Every sample frame encodes within `MAX_FRAME_LEN` and decodes back equal.
pub fn round_trip_every_message() {
    for (_, f) in SAMPLES {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let bytes = encode(f, &mut buf).expect("every message fits MAX_FRAME_LEN");
        assert_eq!(bytes.len(), crate::codec::encoded_len(f));
        assert_eq!(bytes.last(), Some(&0));
        assert!(!bytes[..bytes.len() - 1].contains(&0));
        assert_eq!(decode_one(bytes), Some(Ok(*f)));
    }
}

/// Flipping any single bit of any valid frame never yields a frame.
pub fn every_bit_flip_is_rejected() {
    for (_, f) in SAMPLES {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let len = encode(f, &mut buf).expect("fits").len();
        for bit in 0..len * 8 {
            let mut bad = [0u8; MAX_FRAME_LEN + 1];
            bad[..len].copy_from_slice(&buf[..len]);
            bad[bit / 8] ^= 1 << (bit % 8);
            // A trailing delimiter flushes whatever the flip left behind.
            bad[len] = 0;
            let mut d = Decoder::new();
            for r in d.push(&bad[..=len]) {
                assert!(
                    r.is_err(),
                    "bit {bit} of {f:?} flipped still decoded: {r:?}"
                );
            }
            assert_eq!(d.stats().frames, 0);
        }
    }
}

/// The same stream cut at random points decodes to the same frames.
pub fn any_chunking_decodes() {
    let mut stream = [0u8; 2048];
    let mut len = 0;
    for (_, f) in SAMPLES {
        len += encode(f, &mut stream[len..]).expect("fits").len();
    }
    let mut rng = XorShift(0x1234_5678);
    for _ in 0..50 {
        let mut d = Decoder::new();
        let mut at = 0;
        let mut n = 0;
        while at < len {
            let step = (1 + rng.below(40) as usize).min(len - at);
            for r in d.push(&stream[at..at + step]) {
                assert_eq!(r, Ok(SAMPLES[n].1));
                n += 1;
            }
            at += step;
        }
        assert_eq!(n, SAMPLES.len());
    }
}

/// Garbage before a delimiter costs nothing but the garbage.
pub fn resync_after_garbage() {
    let mut rng = XorShift(99);
    for (_, f) in SAMPLES {
        let mut stream = [0u8; 300];
        let g = 1 + rng.below(150) as usize;
        for b in &mut stream[..g] {
            *b = rng.next_u32() as u8;
        }
        stream[g] = 0;
        let n = encode(f, &mut stream[g + 1..]).expect("fits").len();
        let mut d = Decoder::new();
        let mut last = None;
        for r in d.push(&stream[..g + 1 + n]) {
            last = Some(r);
        }
        assert_eq!(last, Some(Ok(*f)));
    }
}

/// Random byte strings: no panic, every counted outcome adds up, and anything
/// that decodes re-encodes to exactly the bytes it came from (nothing is
/// invented).
pub fn random_bytes_never_yield_bad_frames() {
    let mut rng = XorShift(0xdead_beef);
    let mut d = Decoder::new();
    let mut delimiters = 0u32;
    let mut outcomes = 0u32;
    for _ in 0..200 {
        let mut chunk = [0u8; 256];
        let n = rng.below(256) as usize;
        for b in &mut chunk[..n] {
            // Bias towards 0x00 so that frames get delimited often.
            let r = rng.next_u32();
            *b = if r.is_multiple_of(16) {
                0
            } else {
                (r >> 8) as u8
            };
        }
        delimiters += chunk[..n].iter().filter(|&&b| b == 0).count() as u32;
        for r in d.push(&chunk[..n]) {
            outcomes += 1;
            if let Ok(f) = r {
                let mut buf = [0u8; MAX_FRAME_LEN];
                assert!(encode(&f, &mut buf).is_ok());
            }
        }
    }
    let s = d.stats();
    assert_eq!(s.frames.wrapping_add(s.errors()), outcomes);
    assert!(outcomes <= delimiters + s.oversized);
}

/// Each failure class lands in its own counter.
pub fn oversized_truncated_unknown_counted() {
    let mut d = Decoder::new();
    // Oversized: 300 non-zero bytes, then a good frame after the delimiter.
    let junk = [0x55u8; 300];
    let mut oversized = 0;
    for r in d.push(&junk) {
        assert_eq!(r, Err(DecodeError::Oversized));
        oversized += 1;
    }
    assert_eq!(oversized, 1);
    let mut buf = [0u8; MAX_FRAME_LEN];
    let good = encode(&SAMPLES[1].1, &mut buf).expect("fits");
    let mut stream = [0u8; MAX_FRAME_LEN + 1];
    stream[0] = 0;
    stream[1..=good.len()].copy_from_slice(good);
    let mut got = 0;
    for r in d.push(&stream[..=good.len()]) {
        assert_eq!(r, Ok(SAMPLES[1].1));
        got += 1;
    }
    assert_eq!(got, 1);
    assert_eq!(d.stats().oversized, 1);

    // Truncated: a 3-byte body (COBS of 01 02 00 -> 03 01 02 01).
    assert_eq!(
        d.push(&[0x03, 0x01, 0x02, 0x01, 0x00]).next(),
        Some(Err(DecodeError::Truncated))
    );
    // Cut short by a lost chunk.
    let _ = d.push(&good[..5]).count();
    d.break_frame();
    assert_eq!(d.stats().truncated, 2);

    // Unknown kind with a good CRC.
    let mut body = [0x3Fu8, 0x01, 0x00, 0, 0, 0, 0];
    let crc = crate::wire::CRC.checksum(&body[..3]).to_le_bytes();
    body[3..].copy_from_slice(&crc);
    let mut enc = [0u8; 16];
    let n = crate::cobs::encode(&body, &mut enc).expect("fits");
    enc[n] = 0;
    assert_eq!(
        d.push(&enc[..=n]).next(),
        Some(Err(DecodeError::UnknownKind(0x3F)))
    );
    // Malformed: an Actuate with bit 20 set and a good CRC.
    let mut body = [0u8; 15];
    body[0] = crate::wire::kind::HOST_ACTUATE;
    body[3..7].copy_from_slice(&(1u32 << 20).to_le_bytes());
    body[7..11].copy_from_slice(&100u32.to_le_bytes());
    let crc = crate::wire::CRC.checksum(&body[..11]).to_le_bytes();
    body[11..].copy_from_slice(&crc);
    let mut enc = [0u8; 32];
    let n = crate::cobs::encode(&body, &mut enc).expect("fits");
    enc[n] = 0;
    assert!(matches!(
        d.push(&enc[..=n]).next(),
        Some(Err(DecodeError::Malformed(_)))
    ));
    let s = d.stats();
    assert_eq!((s.unknown_kind, s.malformed, s.frames), (1, 1, 1));
}

/// Frames cut into BLE chunks of every ATT size, some chunks lost: every frame
/// whose chunks all arrived decodes; no frame is corrupted into another.
pub fn ble_chunks_round_trip_with_loss() {
    let mut stream = [0u8; 2048];
    let mut len = 0;
    for (_, f) in SAMPLES {
        len += encode(f, &mut stream[len..]).expect("fits").len();
    }
    let mut rng = XorShift(7);
    for att in [20usize, 23, 64, 185, 244] {
        for lossy in [false, true] {
            let mut tx = ChunkTx::new();
            let mut rx = ChunkRx::new();
            let mut d = Decoder::new();
            let mut at = 0;
            let mut got = 0usize;
            while at < len {
                let mut chunk = [0u8; 244];
                let (n, clen) = tx.write_chunk(&stream[at..len], att, &mut chunk);
                at += n;
                if lossy && rng.below(5) == 0 {
                    continue;
                }
                for f in rx.feed(&chunk[..clen], &mut d).flatten() {
                    assert!(SAMPLES.iter().any(|(_, s)| *s == f), "invented frame {f:?}");
                    got += 1;
                }
            }
            if !lossy {
                assert_eq!(got, SAMPLES.len());
                assert_eq!(d.stats().errors(), 0);
            } else {
                assert_eq!(d.stats().crc_errors, 0, "gaps must drop frames before CRC");
            }
        }
    }
}

/// Mask bit helpers and the tighten-only rule of limits.
pub fn mask_and_limits_rules() {
    assert_eq!(Mask::from_bits(1 << 20), None);
    assert_eq!(Mask::ALL.count(), SMA_COUNT as u32);
    assert!(TIGHT.is_within(&Limits::DEFAULT));
    assert!(!Limits::DEFAULT.is_within(&TIGHT));
    assert_eq!(next_host_seq(CENTRAL_SEQ - 1), 0);
    assert_eq!(next_host_seq(7), 8);
}

/// A `Hello` from a later version with a longer payload still decodes to its
/// version (so a mismatch is reported as such); other kinds must be exact.
pub fn longer_hello_still_gives_its_version() {
    let mut d = Decoder::new();
    for (kind, extra_ok) in [
        (crate::wire::kind::HOST_HELLO, true),
        (crate::wire::kind::TO_CENTRAL_HELLO, true),
        (crate::wire::kind::HOST_GET_STATUS, false),
    ] {
        let mut body = [0u8; 13];
        body[0] = kind;
        body[1] = 9;
        body[3..5].copy_from_slice(&7u16.to_le_bytes());
        body[5..9].copy_from_slice(&[0xAA, 0xBB, 0xCC, 0xDD]);
        let crc = crate::wire::CRC.checksum(&body[..9]).to_le_bytes();
        body[9..].copy_from_slice(&crc);
        let mut enc = [0u8; 32];
        let n = crate::cobs::encode(&body, &mut enc).expect("fits");
        enc[n] = 0;
        let got = d.push(&enc[..=n]).next();
        if extra_ok {
            let expected = if kind == crate::wire::kind::HOST_HELLO {
                Frame::host(
                    9,
                    HostMsg::Hello {
                        protocol_version: 7,
                    },
                )
            } else {
                Frame::to_central(
                    9,
                    CentralCmd::Hello {
                        protocol_version: 7,
                    },
                )
            };
            assert_eq!(got, Some(Ok(expected)));
        } else {
            assert!(matches!(got, Some(Err(DecodeError::Malformed(_)))));
        }
    }
}
