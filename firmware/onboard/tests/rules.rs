//! Exact-boundary and bookkeeping checks of the onboard state machine that the
//! property tests (`properties.rs`) and the doc's claims (`protocol_doc.rs`) leave
//! open: each one kills a mutant `make mutants` found surviving (docs/testing.md).
//! They drive `Onboard` and `OnboardLink` through their public API only.

use brittlestar_onboard::{Onboard, OnboardLink};
use brittlestar_protocol::{
    encode_vec, Decoder, Frame, HostMsg, Limits, Mask, RobotMsg, PROTOCOL_VERSION,
};

const ONE: Mask = Mask::from_bits_truncate(1);

fn hello() -> HostMsg {
    HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    }
}

/// An `Onboard` with a session open at 0.
fn robot() -> Onboard {
    let mut r = Onboard::new(Limits::DEFAULT);
    r.handle(0, 1, &hello(), &mut |_| {});
    r
}

/// The robot messages in `bytes` (robot-to-host frames).
fn decode(bytes: &[u8]) -> Vec<RobotMsg> {
    Decoder::new().push_robot_msgs(bytes)
}

#[test]
fn session_opens_with_the_right_hello_and_closes_with_a_wrong_one() {
    let mut r = Onboard::new(Limits::DEFAULT);
    assert!(!r.session());
    r.handle(0, 1, &hello(), &mut |_| {});
    assert!(r.session());
    r.handle(
        1,
        2,
        &HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION + 1,
        },
        &mut |_| {},
    );
    assert!(!r.session());
}

#[test]
fn gates_at_drops_an_sma_at_the_instant_of_its_max_on_time() {
    let mut r = robot();
    let max_on = u64::from(Limits::DEFAULT.max_on_ms); // 3000, lease at most 2000
                                                       // Renewed within the host watchdog (1000 ms); the last lease runs to 4700.
    for (seq, now) in [(2, 0), (3, 900), (4, 1800), (5, 2700)] {
        r.handle(
            now,
            seq,
            &HostMsg::Actuate {
                mask: ONE,
                lease_ms: 2000,
            },
            &mut |_| {},
        );
    }
    // The on-time ends at 3000: gates_at says off then, though nothing ticked
    // since 2700.
    assert_eq!(r.gates_at(max_on - 1), ONE);
    assert_eq!(r.gates_at(max_on), Mask::EMPTY);
    assert_eq!(r.gates(), ONE, "gates_at must not change the state");
}

#[test]
fn gates_at_drops_an_sma_at_the_instant_its_lease_ends() {
    let mut r = robot();
    r.handle(
        0,
        2,
        &HostMsg::Actuate {
            mask: ONE,
            lease_ms: 300,
        },
        &mut |_| {},
    );
    assert_eq!(r.gates_at(299), ONE);
    assert_eq!(r.gates_at(300), Mask::EMPTY);
}

#[test]
fn status_reports_the_link_counters_of_the_decoder() {
    let mut link = OnboardLink::new(Limits::DEFAULT);
    let mut out = Vec::new();
    let mut bytes = encode_vec(&Frame::host(1, hello()));
    // A corrupted frame (CRC error), then the status request.
    let mut bad = encode_vec(&Frame::host(2, HostMsg::Heartbeat));
    bad[2] ^= 0x40;
    bytes.extend_from_slice(&bad);
    bytes.extend_from_slice(&encode_vec(&Frame::host(3, HostMsg::GetStatus)));
    link.receive(10, &bytes, &mut |f| out.extend_from_slice(f));
    let status = decode(&out)
        .into_iter()
        .find_map(|m| match m {
            RobotMsg::Status(s) => Some(s),
            _ => None,
        })
        .expect("a Status reply");
    assert_eq!(status.counters.rx_frames, 2, "{status:?}");
    assert_eq!(status.counters.rx_errors, 1, "{status:?}");
    assert_eq!(link.onboard().counters().rx_frames, 2);
    // A tick brings the counters up to date too (no frame needed).
    link.receive(20, &bad, &mut |_| {});
    link.tick(30, &mut |_| {});
    assert_eq!(link.onboard().counters().rx_errors, 2);
}

#[test]
fn frames_not_for_the_robot_are_counted_as_ignored() {
    let mut link = OnboardLink::new(Limits::DEFAULT);
    assert_eq!(link.ignored(), 0);
    let echo = encode_vec(&Frame::robot(
        5,
        RobotMsg::Heartbeat {
            uptime_ms: 1,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
        },
    ));
    let mut out = Vec::new();
    link.receive(0, &echo, &mut |f| out.extend_from_slice(f));
    link.receive(1, &echo, &mut |f| out.extend_from_slice(f));
    assert_eq!(link.ignored(), 2);
    assert!(
        !decode(&out).iter().any(|m| matches!(m, RobotMsg::Ack(_))),
        "an ignored frame is not acked"
    );
}

#[test]
fn link_reset_drops_the_partial_frame() {
    let frame = encode_vec(&Frame::host(1, hello()));
    let (head, tail) = frame.split_at(frame.len() / 2);
    let acked = |reset: bool| {
        let mut link = OnboardLink::new(Limits::DEFAULT);
        let mut out = Vec::new();
        link.receive(0, head, &mut |f| out.extend_from_slice(f));
        if reset {
            link.link_reset();
        }
        link.receive(1, tail, &mut |f| out.extend_from_slice(f));
        decode(&out)
            .iter()
            .filter(|m| matches!(m, RobotMsg::Ack(_)))
            .count()
    };
    // Without a reset the two halves make the frame; with one they do not.
    assert_eq!(acked(false), 1);
    assert_eq!(acked(true), 0);
}

/// The `Trip`s of `reason` among `msgs`.
fn trips(msgs: &[RobotMsg], reason: brittlestar_protocol::TripReason) -> Vec<Mask> {
    msgs.iter()
        .filter_map(|m| match m {
            RobotMsg::Trip(t) if t.reason == reason => Some(t.mask),
            _ => None,
        })
        .collect()
}

#[test]
fn the_watchdog_reports_a_silent_session_even_with_nothing_on() {
    use brittlestar_protocol::TripReason::HostWatchdog;
    let mut r = robot();
    let mut msgs = Vec::new();
    r.tick(u64::from(Limits::DEFAULT.host_watchdog_ms), &mut |m| {
        msgs.push(m)
    });
    assert_eq!(trips(&msgs, HostWatchdog), vec![Mask::EMPTY], "{msgs:?}");
    assert_eq!(r.counters().watchdog_trips, 1);
    assert!(r.status(1000).host_silent);
}

#[test]
fn the_watchdog_says_nothing_without_a_session_and_nothing_on() {
    use brittlestar_protocol::TripReason::HostWatchdog;
    let mut r = Onboard::new(Limits::DEFAULT);
    // A valid host frame, but no session: the watchdog runs, with nothing to report.
    r.handle(0, 1, &HostMsg::Heartbeat, &mut |_| {});
    let mut msgs = Vec::new();
    r.tick(5000, &mut |m| msgs.push(m));
    assert!(trips(&msgs, HostWatchdog).is_empty(), "{msgs:?}");
    assert_eq!(r.counters().watchdog_trips, 0);
    assert!(r.status(5000).host_silent, "silent all the same");
}

#[test]
fn set_limits_keeps_a_pattern_of_exactly_the_new_simultaneous_limit() {
    use brittlestar_protocol::TripReason::LimitsChanged;
    let mut r = robot();
    let two = Mask::from_bits_truncate(0b11);
    r.handle(
        0,
        2,
        &HostMsg::Actuate {
            mask: two,
            lease_ms: 1000,
        },
        &mut |_| {},
    );
    let limits = |n| Limits {
        max_simultaneous: n,
        ..Limits::DEFAULT
    };
    let mut msgs = Vec::new();
    r.handle(10, 3, &HostMsg::SetLimits(limits(2)), &mut |m| msgs.push(m));
    assert_eq!(r.gates(), two, "{msgs:?}");
    assert!(trips(&msgs, LimitsChanged).is_empty());
    msgs.clear();
    r.handle(20, 4, &HostMsg::SetLimits(limits(1)), &mut |m| msgs.push(m));
    assert_eq!(r.gates(), Mask::EMPTY);
    assert_eq!(trips(&msgs, LimitsChanged), vec![two]);
}
