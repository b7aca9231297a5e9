//! Exact figures of the framing that the property tests (`properties.rs`) leave
//! open: the largest body a decoder takes, the `needed` size an encode error
//! reports, the error messages, and `Decoder::has_partial`. Each one kills a mutant
//! `make mutants` found surviving (docs/testing.md).

use brittlestar_protocol::wire::CRC;
use brittlestar_protocol::*;

/// A frame of `body_len` bytes (kind, seq, payload, a correct CRC-32) of a kind
/// this version does not know, COBS-encoded and delimited.
fn unknown_kind_frame(body_len: usize) -> Vec<u8> {
    let mut body = vec![0x5Au8; body_len - 4];
    body[0] = 0xEE; // no such kind
    let crc = CRC.checksum(&body);
    body.extend_from_slice(&crc.to_le_bytes());
    let mut out = vec![0u8; body_len + 8];
    let n = cobs::encode(&body, &mut out).expect("room");
    out.truncate(n);
    out.push(0);
    out
}

#[test]
fn a_body_of_max_body_len_is_decoded_and_one_more_byte_is_oversized() {
    assert_eq!(MAX_BODY_LEN, 128);
    // COBS adds one byte to a body below 254 bytes, the delimiter one more.
    assert_eq!(MAX_FRAME_LEN, MAX_BODY_LEN + 2);
    let mut d = Decoder::new();
    let largest = unknown_kind_frame(MAX_BODY_LEN);
    assert_eq!(largest.len(), MAX_FRAME_LEN);
    let got: Vec<_> = d.push(&largest).collect();
    assert_eq!(got, vec![Err(DecodeError::UnknownKind(0xEE))]);
    let got: Vec<_> = d.push(&unknown_kind_frame(MAX_BODY_LEN + 1)).collect();
    assert_eq!(got, vec![Err(DecodeError::Oversized)]);
    assert_eq!((d.stats().unknown_kind, d.stats().oversized), (1, 1));
}

#[test]
fn a_too_small_buffer_reports_the_exact_size_needed() {
    let frame = Frame::host(
        3,
        HostMsg::Actuate {
            mask: Mask::limb(1).unwrap(),
            lease_ms: 400,
        },
    );
    let needed = encoded_len(&frame);
    let mut small = vec![0u8; needed - 1];
    assert_eq!(
        encode(&frame, &mut small),
        Err(EncodeError::BufferTooSmall { needed })
    );
    let mut exact = vec![0u8; needed];
    assert_eq!(encode(&frame, &mut exact).map(<[u8]>::len), Ok(needed));
    let e = EncodeError::BufferTooSmall { needed };
    assert_eq!(
        e.to_string(),
        format!("output buffer too small for frame: needs {needed} bytes (MAX_FRAME_LEN = 130)")
    );
}

#[test]
fn decode_errors_say_what_was_wrong() {
    let cases = [
        (DecodeError::Oversized, "frame longer than 130 bytes"),
        (DecodeError::Cobs, "invalid COBS encoding"),
        (DecodeError::Truncated, "truncated frame"),
        (DecodeError::Crc, "CRC-32 mismatch"),
        (DecodeError::UnknownKind(0xEE), "unknown message kind 0xee"),
    ];
    for (e, text) in cases {
        assert_eq!(e.to_string(), text);
    }
}

#[test]
fn has_partial_while_a_frame_is_unfinished_or_being_skipped() {
    let frame = encode_vec(&Frame::host(1, HostMsg::Heartbeat));
    let mut d = Decoder::new();
    assert!(!d.has_partial());
    let _ = d.push(&frame[..3]).count();
    assert!(d.has_partial(), "three bytes of a frame buffered");
    let _ = d.push(&frame[3..]).count();
    assert!(!d.has_partial(), "the frame completed");
    // Skipping to the next delimiter counts as unfinished, with nothing buffered.
    d.resync();
    assert!(d.has_partial());
    let _ = d.push(&[0]).count();
    assert!(!d.has_partial());
    // So does an overflowed frame until its delimiter.
    let _ = d.push(&[1u8; MAX_FRAME_LEN]).count();
    assert!(d.has_partial());
    let _ = d.push(&[0]).count();
    assert!(!d.has_partial());
}

#[test]
fn resync_counts_one_lost_frame_once_whenever_it_is_noticed() {
    let frame = encode_vec(&Frame::host(1, HostMsg::Heartbeat));
    // Nothing buffered: the loss is counted when the skipped bytes end.
    let mut d = Decoder::new();
    d.resync();
    assert_eq!(d.stats().truncated, 0);
    let got: Vec<_> = d.push(&[7, 7, 7, 0]).collect();
    assert_eq!(got, vec![Err(DecodeError::Truncated)]);
    assert_eq!(d.stats().truncated, 1);
    // A partial frame buffered: counted at once, not again at the delimiter.
    let mut d = Decoder::new();
    let _ = d.push(&frame[..3]).count();
    d.resync();
    assert_eq!(d.stats().truncated, 1);
    assert_eq!(d.push(&[7, 7, 0]).count(), 0);
    assert_eq!(d.stats().truncated, 1);
    // A second resync while still skipping keeps "already counted".
    let mut d = Decoder::new();
    let _ = d.push(&frame[..3]).count();
    d.resync();
    d.resync();
    assert_eq!(d.push(&[7, 7, 0]).count(), 0);
    assert_eq!(d.stats().truncated, 1);
    // The next frame decodes.
    let got: Vec<_> = d.push(&frame).collect();
    assert_eq!(got.len(), 1);
    assert!(got[0].is_ok(), "{got:?}");
}

#[test]
fn push_with_hands_out_each_valid_frame_in_order_and_only_counts_drops() {
    let a = Frame::host(1, HostMsg::Heartbeat);
    let b = Frame::host(2, HostMsg::AllOff);
    let mut bytes = encode_vec(&a);
    bytes.extend_from_slice(&[9, 9, 9, 0]); // garbage: a dropped frame
    bytes.extend_from_slice(&encode_vec(&b));
    let mut d = Decoder::new();
    let mut got = Vec::new();
    d.push_with(&bytes, |f| got.push(f));
    assert_eq!(got, vec![a, b]);
    assert_eq!((d.stats().frames, d.stats().errors()), (2, 1));
}

#[test]
fn every_ack_result_and_trip_reason_code_maps_back_and_no_other_does() {
    let results = [
        AckResult::Ok,
        AckResult::Partial,
        AckResult::NoSession,
        AckResult::VersionMismatch,
        AckResult::LeaseOutOfRange,
        AckResult::LimitsLooser,
    ];
    for (code, r) in results.into_iter().enumerate() {
        assert_eq!(r.code() as usize, code);
        assert_eq!(AckResult::from_code(code as u8), Some(r));
    }
    assert_eq!(AckResult::from_code(6), None);
    let reasons = [
        TripReason::LeaseExpired,
        TripReason::MaxOnTime,
        TripReason::CoolingRefused,
        TripReason::TooManyOn,
        TripReason::HostWatchdog,
        TripReason::AllOff,
        TripReason::LimitsChanged,
    ];
    for (i, r) in reasons.into_iter().enumerate() {
        assert_eq!(r.code() as usize, i + 1);
        assert_eq!(TripReason::from_code(i as u8 + 1), Some(r));
    }
    assert_eq!(TripReason::from_code(0), None, "0 is 'no trip'");
    assert_eq!(TripReason::from_code(8), None);
}

#[test]
fn write_body_needs_exactly_the_body_length_and_status_is_the_largest() {
    let status = Frame::robot(
        9,
        RobotMsg::Status(Status {
            uptime_ms: 1,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
            session: true,
            host_silent: true,
            battery_mv: Some(11_100),
            trip_reasons: [None; SMA_COUNT],
            counters: RobotCounters::default(),
        }),
    );
    assert_eq!(wire::LARGEST_BODY_LEN, 66);
    let mut buf = [0u8; MAX_BODY_LEN];
    assert_eq!(
        wire::write_body(&status, &mut buf),
        Some(wire::LARGEST_BODY_LEN)
    );
    // Exactly that long is enough; one byte less is refused, not overrun.
    let mut exact = [0u8; wire::LARGEST_BODY_LEN];
    assert_eq!(
        wire::write_body(&status, &mut exact),
        Some(wire::LARGEST_BODY_LEN)
    );
    assert_eq!(exact[..], buf[..wire::LARGEST_BODY_LEN]);
    let mut short = [0u8; wire::LARGEST_BODY_LEN - 1];
    assert_eq!(wire::write_body(&status, &mut short), None);
    assert_eq!(encoded_len(&status), wire::LARGEST_BODY_LEN + 2);
}

#[test]
fn read_body_refuses_a_body_shorter_than_kind_seq_and_crc() {
    use brittlestar_protocol::wire::{kind, read_body, BodyError};
    // A heartbeat has no payload, so only the missing CRC bytes make it short.
    for len in 0..wire::MIN_BODY_LEN {
        let mut body = vec![0u8; len];
        if let Some(k) = body.first_mut() {
            *k = kind::HOST_HEARTBEAT;
        }
        let want = if len == 0 { 0 } else { kind::HOST_HEARTBEAT };
        assert_eq!(
            read_body(&body),
            Err(BodyError::BadLength { kind: want, len: 0 }),
            "{len} bytes"
        );
    }
    let whole = [kind::HOST_HEARTBEAT, 7, 0, 0, 0, 0, 0];
    assert_eq!(read_body(&whole), Ok(Frame::host(7, HostMsg::Heartbeat)));
}
