//! Every behaviour docs/protocol.md states about the robot that a client would
//! otherwise have to learn from the code (issue 15, item 7), checked through
//! `OnboardLink` with bytes in and decoded frames out, as a client sees it.
//! Each test names the doc's claim.

use brittlestar_onboard::OnboardLink;
use brittlestar_protocol::{
    encode_vec, Ack, AckResult, CentralCmd, Decoder, Frame, HostMsg, Limits, Mask, Message,
    RobotMsg, TripReason, PROTOCOL_VERSION,
};

struct Client {
    link: OnboardLink,
    dec: Decoder,
    now: u64,
    seq: u16,
}

impl Client {
    fn new() -> Client {
        Client {
            link: OnboardLink::new(Limits::DEFAULT),
            dec: Decoder::new(),
            now: 0,
            seq: 0,
        }
    }
    fn bytes(&mut self, bytes: &[u8]) -> Vec<RobotMsg> {
        let mut out = Vec::new();
        self.link
            .receive(self.now, bytes, &mut |f| out.extend_from_slice(f));
        self.dec.push_robot_msgs(&out)
    }
    fn send(&mut self, msg: HostMsg) -> Vec<RobotMsg> {
        self.seq += 1;
        let bytes = encode_vec(&Frame::host(self.seq, msg));
        self.bytes(&bytes)
    }
    fn ack(&mut self, msg: HostMsg) -> Ack {
        self.seq += 1;
        self.send_seq(self.seq, msg).0
    }
    fn actuate(&mut self, mask: Mask, lease_ms: u32) -> Ack {
        self.ack(HostMsg::Actuate { mask, lease_ms })
    }
    fn hello(&mut self) -> Vec<RobotMsg> {
        self.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        })
    }
    fn at(&mut self, t: u64) {
        self.now = t;
    }
}

const ONE: Mask = Mask::from_bits_truncate(1);

fn acks(replies: &[RobotMsg]) -> usize {
    replies
        .iter()
        .filter(|m| matches!(m, RobotMsg::Ack(_)))
        .count()
}

#[test]
fn only_valid_host_frames_are_acked_or_feed_the_watchdog() {
    let mut c = Client::new();
    c.hello();
    // A corrupt frame (one bit flipped), an unknown kind and a host-to-central
    // frame: none is answered.
    let mut bad = encode_vec(&Frame::host(9, HostMsg::Heartbeat));
    bad[2] ^= 0x10;
    assert_eq!(acks(&c.bytes(&bad)), 0);
    let central = encode_vec(&Frame::to_central(10, CentralCmd::GetStatus));
    assert_eq!(acks(&c.bytes(&central)), 0);
    // Nor does the ignored frame feed the watchdog: 1000 ms after the last
    // valid host frame the robot turns off, whatever else arrived.
    assert_eq!(c.actuate(ONE, 2000).applied, ONE);
    c.at(900);
    c.bytes(&central);
    c.at(1000);
    let r = c.bytes(&[]);
    assert!(
        r.iter()
            .any(|m| matches!(m, RobotMsg::Trip(t) if t.reason == TripReason::HostWatchdog)),
        "{r:?}"
    );
}

#[test]
fn heartbeat_status_alloff_and_setlimits_work_before_hello() {
    let mut c = Client::new();
    assert_eq!(c.ack(HostMsg::Heartbeat).result, AckResult::Ok);
    assert_eq!(c.ack(HostMsg::AllOff).result, AckResult::Ok);
    let r = c.send(HostMsg::GetStatus);
    assert!(r.iter().any(|m| matches!(m, RobotMsg::Status(_))));
    let tight = Limits {
        max_simultaneous: 2,
        ..Limits::DEFAULT
    };
    assert_eq!(c.ack(HostMsg::SetLimits(tight)).result, AckResult::Ok);
    assert_eq!(*c.link.onboard().limits(), tight, "really changed");
    assert_eq!(c.actuate(ONE, 100).result, AckResult::NoSession);
    // Limits survive a new Hello.
    c.hello();
    assert_eq!(*c.link.onboard().limits(), tight);
}

#[test]
fn hello_turns_off_first_and_a_mismatch_closes_the_session() {
    let mut c = Client::new();
    c.hello();
    c.actuate(ONE, 1000);
    let r = c.hello();
    let order: Vec<&str> = r
        .iter()
        .map(|m| match m {
            RobotMsg::Ack(_) => "ack",
            RobotMsg::Trip(t) if t.reason == TripReason::AllOff => "trip-alloff",
            RobotMsg::Hello { .. } => "hello",
            RobotMsg::Limits { .. } => "limits",
            _ => "other",
        })
        .collect();
    assert_eq!(order, ["ack", "trip-alloff", "hello", "limits"]);
    let r = c.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION + 1,
    });
    assert!(r
        .iter()
        .any(|m| matches!(m, RobotMsg::Ack(a) if a.result == AckResult::VersionMismatch)));
    assert!(!c.link.onboard().session(), "the open session is closed");
    c.at(1000);
    assert_eq!(c.actuate(ONE, 100).result, AckResult::NoSession);
}

#[test]
fn host_silent_is_never_seen_by_the_asker_and_the_session_survives_a_lapse() {
    let mut c = Client::new();
    c.hello();
    c.at(5000); // watchdog lapsed long ago
    c.bytes(&[]);
    assert!(c.link.onboard().status(5000).host_silent);
    let st = c.status();
    assert!(!st.host_silent, "asking is a host frame: cleared first");
    assert!(st.session, "the session survives the lapse");
    assert_eq!(c.actuate(ONE, 100).applied, ONE, "no new Hello needed");
}

#[test]
fn a_shorter_max_lease_counts_from_the_setlimits() {
    let mut c = Client::new();
    c.hello();
    c.actuate(ONE, 2000);
    c.at(500);
    c.ack(HostMsg::SetLimits(Limits {
        max_lease_ms: 300,
        ..Limits::DEFAULT
    }));
    c.at(799);
    assert_eq!(c.ack(HostMsg::Heartbeat).applied, ONE);
    c.at(800);
    assert_eq!(
        c.ack(HostMsg::Heartbeat).applied,
        Mask::EMPTY,
        "500 + 300 ms"
    );
}

#[test]
fn partial_can_mean_all_refused_and_ok_can_mean_nothing_on() {
    let mut c = Client::new();
    c.hello();
    c.actuate(ONE, 100);
    c.at(100); // lease over: cooling until 600
    c.bytes(&[]);
    let a = c.actuate(ONE, 100);
    assert_eq!(a.result, AckResult::Partial);
    assert_eq!((a.applied, a.refused), (Mask::EMPTY, ONE));
    let a = c.actuate(Mask::EMPTY, 0);
    assert_eq!((a.result, a.applied), (AckResult::Ok, Mask::EMPTY));
    // min_off_ms is inclusive of the wait: at exactly t_off + 500 the ON is taken.
    c.at(599);
    assert_eq!(c.actuate(ONE, 100).result, AckResult::Partial);
    c.at(600);
    assert_eq!(c.actuate(ONE, 100).applied, ONE);
}

#[test]
fn any_host_may_set_the_limits_back_to_the_ceiling() {
    let mut c = Client::new();
    let tight = Limits {
        max_on_ms: 1000,
        ..Limits::DEFAULT
    };
    assert_eq!(c.ack(HostMsg::SetLimits(tight)).result, AckResult::Ok);
    assert_eq!(
        c.ack(HostMsg::SetLimits(Limits::DEFAULT)).result,
        AckResult::Ok
    );
    assert_eq!(*c.link.onboard().limits(), Limits::DEFAULT);
    // Zero limits are refused (the robot stays usable).
    let zero = Limits {
        max_lease_ms: 0,
        ..Limits::DEFAULT
    };
    assert_eq!(
        c.ack(HostMsg::SetLimits(zero)).result,
        AckResult::LimitsLooser
    );
}

// ---- issue 30: retries, counters, rejected commands, cooling, the clock ----

fn actuate(mask: Mask, lease_ms: u32) -> HostMsg {
    HostMsg::Actuate { mask, lease_ms }
}

fn trips(replies: &[RobotMsg]) -> Vec<TripReason> {
    replies
        .iter()
        .filter_map(|m| match m {
            RobotMsg::Trip(t) => Some(t.reason),
            _ => None,
        })
        .collect()
}

impl Client {
    /// Sends `msg` as frame `seq` (a retry re-sends the same seq); its Ack and
    /// everything else it produced.
    fn send_seq(&mut self, seq: u16, msg: HostMsg) -> (Ack, Vec<RobotMsg>) {
        let replies = self.bytes(&encode_vec(&Frame::host(seq, msg)));
        let acks: Vec<Ack> = replies
            .iter()
            .filter_map(|m| match m {
                RobotMsg::Ack(a) => Some(*a),
                _ => None,
            })
            .collect();
        assert_eq!(acks.len(), 1, "{replies:?}");
        (acks[0], replies)
    }
    fn status(&mut self) -> brittlestar_protocol::Status {
        let r = self.send(HostMsg::GetStatus);
        r.iter()
            .find_map(|m| match m {
                RobotMsg::Status(s) => Some(*s),
                _ => None,
            })
            .expect("a Status")
    }
}

/// "A retried Actuate (same seq, same payload) within max_lease_ms of the
/// first is answered with the first's result and refused mask, applied once":
/// the lease is not renewed and no trip is reported twice.
#[test]
fn a_retried_actuate_is_answered_the_same_and_applied_once() {
    let mut c = Client::new();
    c.hello();
    let (first, _) = c.send_seq(40, actuate(ONE, 1000));
    assert_eq!((first.result, first.applied), (AckResult::Ok, ONE));
    c.at(300);
    let (again, replies) = c.send_seq(40, actuate(ONE, 1000));
    assert_eq!(again, first, "the same Ack");
    assert!(
        replies
            .iter()
            .all(|m| matches!(m, RobotMsg::Ack(_) | RobotMsg::Heartbeat { .. })),
        "nothing but the Ack (and the robot's own heartbeat): {replies:?}"
    );
    c.at(999);
    assert_eq!(c.ack(HostMsg::Heartbeat).applied, ONE);
    c.at(1000);
    let r = c.bytes(&[]);
    assert_eq!(
        trips(&r),
        [TripReason::LeaseExpired],
        "ends 1000 ms after the first copy"
    );
    // Each copy is a command answered by one Ack (the counter says so):
    // Hello, the two copies, Heartbeat, GetStatus.
    assert_eq!(c.status().counters.commands, 5);
}

/// A refusal is remembered like an acceptance: the retry of a cooling-refused
/// Actuate is Partial with the same `refused`, and neither a second
/// `CoolingRefused` trip nor a second count in `refused` follows.
#[test]
fn a_retried_refusal_is_not_reported_twice() {
    let mut c = Client::new();
    c.hello();
    c.ack(actuate(ONE, 100));
    c.at(100);
    c.bytes(&[]); // lease over: cooling until 600
    let (first, r) = c.send_seq(50, actuate(ONE | Mask::from_bits_truncate(2), 100));
    assert_eq!((first.result, first.refused), (AckResult::Partial, ONE));
    assert_eq!(trips(&r), [TripReason::CoolingRefused]);
    c.at(150);
    let (again, r) = c.send_seq(50, actuate(ONE | Mask::from_bits_truncate(2), 100));
    assert_eq!(again, first);
    assert!(trips(&r).is_empty(), "{r:?}");
    assert_eq!(c.status().counters.refused, 1);
}

/// "Not a duplicate": the same seq with another payload, the same payload
/// with another seq, a copy after max_lease_ms, and any copy after a `Hello`
/// are new commands.
#[test]
fn what_is_not_a_duplicate() {
    let mut c = Client::new();
    c.hello();
    c.send_seq(60, actuate(ONE, 500));
    c.at(100);
    // Another seq, same payload: a renewal (the lease now ends at 600).
    c.send_seq(61, actuate(ONE, 500));
    c.at(599);
    assert_eq!(c.ack(HostMsg::Heartbeat).applied, ONE);
    c.at(600);
    assert_eq!(c.ack(HostMsg::Heartbeat).applied, Mask::EMPTY);
    // The same seq, another payload: applied (SMA 1 was never on, no cooling).
    let two = Mask::from_bits_truncate(2);
    let (a, _) = c.send_seq(61, actuate(two, 500));
    assert_eq!(a.applied, two);
    // A copy 2000 ms (max_lease_ms) after the first is a new command.
    c.at(1200);
    c.bytes(&[]); // lease over at 1100, seen at this tick: cooling until 1700
    c.at(600 + 2000);
    c.bytes(&[]);
    let (a, _) = c.send_seq(61, actuate(two, 500));
    assert_eq!((a.result, a.applied), (AckResult::Ok, two), "a new lease");
    // After a Hello (which turned SMA 1 off: cooling) the copy is new: refused.
    c.hello();
    let (a, _) = c.send_seq(61, actuate(two, 500));
    assert_eq!((a.result, a.refused), (AckResult::Partial, two));
}

/// "The only evidence is rx_errors" was wrong for valid frames of the other
/// direction: they count in `rx_frames` and not in `commands`, so
/// `rx_frames - commands` is the number of valid frames the robot ignored,
/// and `rx_errors` counts only the frames its decoder dropped.
#[test]
fn ignored_valid_frames_show_as_rx_frames_minus_commands() {
    let mut c = Client::new();
    let before = c.status().counters;
    assert_eq!(before.rx_frames, before.commands);
    c.bytes(&encode_vec(&Frame::robot(
        1,
        RobotMsg::Heartbeat {
            uptime_ms: 1,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
        },
    )));
    c.bytes(&encode_vec(&Frame::to_central(2, CentralCmd::GetStatus)));
    let mut bad = encode_vec(&Frame::host(3, HostMsg::Heartbeat));
    bad[2] ^= 0x10;
    c.bytes(&bad);
    let after = c.status().counters;
    assert_eq!(after.rx_frames - after.commands, 2, "{after:?}");
    assert_eq!(after.rx_errors, 1, "only the corrupt frame: {after:?}");
}

/// "`refused` is empty unless the result is Partial; a rejected command
/// (NoSession, LeaseOutOfRange, LimitsLooser) changes nothing and `applied`
/// is the gates as they were."
#[test]
fn rejected_commands_change_nothing_and_refuse_nothing() {
    let mut c = Client::new();
    let a = c.ack(actuate(ONE, 100));
    assert_eq!(
        (a.result, a.applied, a.refused),
        (AckResult::NoSession, Mask::EMPTY, Mask::EMPTY)
    );
    c.hello();
    c.ack(actuate(ONE, 1000));
    let three = Mask::from_bits_truncate(0b110);
    for lease_ms in [0, 2001] {
        let a = c.ack(actuate(three, lease_ms));
        assert_eq!(
            (a.result, a.applied, a.refused),
            (AckResult::LeaseOutOfRange, ONE, Mask::EMPTY),
            "lease {lease_ms}: SMA 0 still on, nothing refused"
        );
    }
    let looser = Limits {
        max_on_ms: 5000,
        ..Limits::DEFAULT
    };
    let (a, r) = c.send_seq(90, HostMsg::SetLimits(looser));
    assert_eq!(
        (a.result, a.applied, a.refused),
        (AckResult::LimitsLooser, ONE, Mask::EMPTY)
    );
    assert!(
        matches!(r.last(), Some(RobotMsg::Limits { effective, .. }) if *effective == Limits::DEFAULT)
    );
}

/// "An SMA that was never on since boot is not cooling": an ON at uptime 0
/// is accepted.
#[test]
fn a_spring_never_switched_on_needs_no_cooling() {
    let mut c = Client::new();
    c.hello();
    let a = c.ack(actuate(ONE, 100));
    assert_eq!((a.result, a.applied), (AckResult::Ok, ONE));
    assert!(!c.link.onboard().cooling(1, 0));
}

/// "Cooling uses the `min_off_ms` in force when the ON is asked for, counted
/// from `t_off`": raising it extends a cooling in progress, lowering it back
/// shortens it.
#[test]
fn min_off_applies_to_a_cooling_in_progress() {
    let mut c = Client::new();
    c.hello();
    c.ack(actuate(ONE, 1000));
    c.at(100);
    c.ack(HostMsg::AllOff); // t_off = 100
    c.at(200);
    let slow = Limits {
        min_off_ms: 2000,
        ..Limits::DEFAULT
    };
    assert_eq!(c.ack(HostMsg::SetLimits(slow)).result, AckResult::Ok);
    c.at(600); // past the old 500 ms
    assert_eq!(c.ack(actuate(ONE, 100)).refused, ONE);
    c.at(2099);
    assert_eq!(c.ack(actuate(ONE, 100)).refused, ONE);
    c.at(2100); // t_off + 2000
    assert_eq!(c.ack(actuate(ONE, 100)).applied, ONE);
    c.at(2200); // lease over: t_off = 2200
    c.bytes(&[]);
    c.ack(HostMsg::SetLimits(Limits::DEFAULT));
    c.at(2700); // t_off + 500, the lowered value
    assert_eq!(c.ack(actuate(ONE, 100)).applied, ONE);
}

/// "A lease of L ms, ticked every millisecond, holds the SMA on for exactly L
/// ticks": on at t_cmd, still on at t_cmd + L - 1, off at t_cmd + L, and the
/// `Trip` says t_cmd + L. Odd and even L alike.
#[test]
fn a_lease_of_l_is_on_for_exactly_l_ticks() {
    for lease_ms in [1, 2, 801, 998] {
        let mut c = Client::new();
        c.at(7);
        c.hello();
        c.ack(actuate(ONE, lease_ms));
        let mut on_ticks = 0;
        let mut trip_at = None;
        for t in 7..7 + lease_ms as u64 + 5 {
            let mut out = Vec::new();
            c.link.tick(t, &mut |f| out.extend_from_slice(f));
            if c.link.gates() == ONE {
                on_ticks += 1;
            }
            for f in c.dec.push_vec(&out) {
                if let Message::Robot(RobotMsg::Trip(t)) = f.msg {
                    trip_at.get_or_insert((t.reason, t.uptime_ms));
                }
            }
        }
        assert_eq!(on_ticks, lease_ms, "lease {lease_ms}");
        assert_eq!(
            trip_at,
            Some((TripReason::LeaseExpired, 7 + lease_ms)),
            "lease {lease_ms}"
        );
    }
}
