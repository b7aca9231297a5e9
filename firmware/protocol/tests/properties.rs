//! Property tests of the codec: any message round-trips; any single-bit flip of
//! any frame is rejected; arbitrary bytes in arbitrary chunking never panic and
//! never yield a frame that was not in the input; valid frames survive garbage
//! between delimiters. Case counts are printed (`-- --nocapture`).

use brittlestar_protocol::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn mask() -> impl Strategy<Value = Mask> {
    any::<u32>().prop_map(Mask::from_bits_truncate)
}

fn limits() -> impl Strategy<Value = Limits> {
    (
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        any::<u8>(),
    )
        .prop_map(|(a, b, c, d, e)| Limits {
            max_on_ms: a,
            min_off_ms: b,
            max_lease_ms: c,
            host_watchdog_ms: d,
            max_simultaneous: e,
        })
}

fn reason() -> impl Strategy<Value = TripReason> {
    (1u8..=7).prop_map(|c| TripReason::from_code(c).unwrap_or(TripReason::AllOff))
}

fn status() -> impl Strategy<Value = Status> {
    (
        (
            any::<u32>(),
            mask(),
            mask(),
            any::<bool>(),
            any::<bool>(),
            any::<u16>(),
        ),
        prop::array::uniform20(prop::option::of(reason())),
        prop::array::uniform6(any::<u32>()),
    )
        .prop_map(|((up, on, tr, se, hs, mv), reasons, c)| Status {
            uptime_ms: up,
            on,
            tripped: tr,
            session: se,
            host_silent: hs,
            battery_mv: if mv == 0 { None } else { Some(mv) },
            trip_reasons: reasons,
            counters: RobotCounters {
                rx_frames: c[0],
                rx_errors: c[1],
                commands: c[2],
                refused: c[3],
                trips: c[4],
                watchdog_trips: c[5],
            },
        })
}

fn central_status() -> impl Strategy<Value = CentralStatus> {
    (
        any::<u32>(),
        any::<bool>(),
        any::<u16>(),
        prop::array::uniform11(any::<u32>()),
    )
        .prop_map(|(up, link, att, c)| CentralStatus {
            uptime_ms: up,
            link_up: link,
            att_payload: att,
            serial_rx_frames: c[0],
            serial_rx_errors: c[1],
            ble_rx_frames: c[2],
            ble_rx_errors: c[3],
            ble_tx_chunks: c[4],
            ble_rx_chunks: c[5],
            ble_rx_gaps: c[6],
            to_robot_dropped: c[7],
            to_host_dropped: c[8],
            link_losses: c[9],
            host_silences: c[10],
        })
}

fn message() -> impl Strategy<Value = Message> {
    let result = (0u8..=5).prop_map(|c| AckResult::from_code(c).unwrap_or(AckResult::Ok));
    prop_oneof![
        any::<u16>().prop_map(|v| Message::Host(HostMsg::Hello {
            protocol_version: v
        })),
        Just(Message::Host(HostMsg::Heartbeat)),
        (mask(), any::<u32>())
            .prop_map(|(mask, lease_ms)| Message::Host(HostMsg::Actuate { mask, lease_ms })),
        Just(Message::Host(HostMsg::AllOff)),
        limits().prop_map(|l| Message::Host(HostMsg::SetLimits(l))),
        Just(Message::Host(HostMsg::GetStatus)),
        (any::<u16>(), any::<u32>()).prop_map(|(v, u)| Message::Robot(RobotMsg::Hello {
            protocol_version: v,
            uptime_ms: u
        })),
        (any::<u32>(), mask(), mask()).prop_map(|(u, on, tripped)| Message::Robot(
            RobotMsg::Heartbeat {
                uptime_ms: u,
                on,
                tripped
            }
        )),
        (any::<u16>(), result, mask(), mask()).prop_map(|(seq, result, applied, refused)| {
            Message::Robot(RobotMsg::Ack(Ack {
                seq,
                result,
                applied,
                refused,
            }))
        }),
        status().prop_map(|s| Message::Robot(RobotMsg::Status(s))),
        (mask(), reason(), any::<u32>()).prop_map(|(mask, reason, uptime_ms)| Message::Robot(
            RobotMsg::Trip(Trip {
                mask,
                reason,
                uptime_ms
            })
        )),
        (limits(), limits()).prop_map(|(effective, ceiling)| Message::Robot(RobotMsg::Limits {
            effective,
            ceiling
        })),
        (any::<u16>(), any::<u32>()).prop_map(|(v, u)| Message::Central(CentralMsg::Hello {
            protocol_version: v,
            uptime_ms: u
        })),
        (any::<bool>(), any::<u16>())
            .prop_map(|(up, att_payload)| Message::Central(CentralMsg::Link { up, att_payload })),
        central_status().prop_map(|s| Message::Central(CentralMsg::Status(s))),
        any::<u32>().prop_map(|s| Message::Central(CentralMsg::HostSilent { silent_ms: s })),
        any::<u16>().prop_map(|v| Message::ToCentral(CentralCmd::Hello {
            protocol_version: v
        })),
        Just(Message::ToCentral(CentralCmd::GetStatus)),
    ]
}

fn frame() -> impl Strategy<Value = Frame> {
    (any::<u16>(), message()).prop_map(|(seq, msg)| Frame { seq, msg })
}

fn run<S: Strategy>(
    name: &str,
    cases: u32,
    s: S,
    test: impl Fn(S::Value) -> Result<(), TestCaseError>,
) where
    S::Value: std::fmt::Debug,
{
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    let result = runner.run(&s, test);
    println!("protocol property {name}: {cases} cases");
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
}

#[test]
fn any_frame_round_trips() {
    run("round_trip", 1000, frame(), |f| {
        let bytes = encode_vec(&f);
        prop_assert!(bytes.len() <= MAX_FRAME_LEN);
        prop_assert_eq!(bytes.len(), encoded_len(&f));
        prop_assert_eq!(bytes.last(), Some(&0u8));
        prop_assert!(!bytes[..bytes.len() - 1].contains(&0));
        let mut d = Decoder::new();
        prop_assert_eq!(d.push_vec(&bytes), vec![f]);
        Ok(())
    });
}

#[test]
fn any_bit_flip_of_any_frame_is_rejected() {
    run(
        "bit_flip",
        500,
        (frame(), any::<prop::sample::Index>()),
        |(f, at)| {
            let mut bytes = encode_vec(&f);
            let bit = at.index(bytes.len() * 8);
            bytes[bit / 8] ^= 1 << (bit % 8);
            bytes.push(0);
            let mut d = Decoder::new();
            prop_assert_eq!(d.push_vec(&bytes), vec![], "bit {} flipped", bit);
            Ok(())
        },
    );
}

#[test]
fn random_bytes_in_random_chunks_never_invent_frames() {
    let input = (
        prop::collection::vec(prop_oneof![4 => any::<u8>(), 1 => Just(0u8)], 0..2000),
        prop::collection::vec(1usize..64, 1..50),
    );
    run("random_bytes", 500, input, |(bytes, cuts)| {
        let mut d = Decoder::new();
        let mut at = 0;
        let mut outcomes = 0u32;
        let mut cut = cuts.iter().cycle();
        while at < bytes.len() {
            let n = (*cut.next().unwrap_or(&1)).min(bytes.len() - at);
            for r in d.push(&bytes[at..at + n]) {
                outcomes += 1;
                if let Ok(f) = r {
                    // A decoded frame's exact encoding must be in the input.
                    let enc = encode_vec(&f);
                    prop_assert!(bytes.windows(enc.len()).any(|w| w == enc.as_slice()));
                }
            }
            at += n;
        }
        let s = d.stats();
        prop_assert_eq!(s.bytes as usize, bytes.len());
        prop_assert_eq!(s.frames + s.errors(), outcomes);
        Ok(())
    });
}

#[test]
fn frames_survive_garbage_between_delimiters() {
    let input = (
        prop::collection::vec(frame(), 1..8),
        prop::collection::vec(prop::collection::vec(1u8..=255, 0..300), 8),
    );
    run("garbage_resync", 300, input, |(frames, garbage)| {
        let mut stream = Vec::new();
        for (f, g) in frames.iter().zip(garbage.iter()) {
            stream.extend_from_slice(g);
            stream.push(0);
            stream.extend_from_slice(&encode_vec(f));
        }
        let mut d = Decoder::new();
        prop_assert_eq!(d.push_vec(&stream), frames);
        Ok(())
    });
}

#[test]
fn chunked_stream_with_losses_never_corrupts() {
    let input = (
        prop::collection::vec(frame(), 1..20),
        20usize..=244,
        prop::collection::vec(any::<bool>(), 64),
    );
    run("ble_chunks", 300, input, |(frames, att, lose)| {
        let mut stream = Vec::new();
        for f in &frames {
            stream.extend_from_slice(&encode_vec(f));
        }
        let mut tx = ChunkTx::new();
        let mut rx = ChunkRx::new();
        let mut d = Decoder::new();
        let mut at = 0;
        let mut k = 0;
        let mut got = Vec::new();
        let mut lost_any = false;
        while at < stream.len() {
            let mut chunk = [0u8; MAX_ATT_PAYLOAD];
            let (n, len) = tx.write_chunk(&stream[at..], att, &mut chunk);
            prop_assert!(len <= att && n > 0);
            at += n;
            // Lose about one chunk in eight.
            let lost = lose[k % lose.len()] && k % 8 == 3;
            k += 1;
            if lost {
                lost_any = true;
                continue;
            }
            got.extend(rx.feed(&chunk[..len], &mut d).flatten());
        }
        // What arrives is a subsequence of what was sent, in order.
        let mut it = frames.iter();
        for g in &got {
            prop_assert!(it.any(|f| f == g), "frame {:?} out of order or invented", g);
        }
        prop_assert_eq!(
            d.stats().crc_errors,
            0,
            "losses are caught by the chunk counter"
        );
        if !lost_any {
            prop_assert_eq!(got, frames);
        }
        Ok(())
    });
}
