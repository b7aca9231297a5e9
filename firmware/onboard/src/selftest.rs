//! Scenario self-tests of every onboard rule as plain `fn()`s against a fake
//! clock, run by the host test suite (`tests/selftest.rs`) and on a Cortex-M4
//! under QEMU (firmware/qemu-tests).
//!
//! This module owns only tests; production code must not use it. Each test
//! panics on failure. No allocation: everything runs in `no_std`.

use crate::{Onboard, OnboardLink};
use brittlestar_protocol::selftest::XorShift;
use brittlestar_protocol::{
    encode, Ack, AckResult, ChunkTx, Decoder, Frame, HostMsg, Limits, Mask, Message, RobotMsg,
    Trip, TripReason, CENTRAL_SEQ, PROTOCOL_VERSION, ROBOT_HEARTBEAT_MS, SMA_COUNT,
};

brittlestar_firmware_common::selftests!("onboard":
    actuate_needs_a_session,
    version_mismatch_refused,
    hello_starts_from_all_off,
    lease_expires_and_is_reported_once,
    renewal_never_extends_max_on,
    cooling_refuses_on,
    too_many_on_refused_whole,
    host_watchdog_turns_all_off,
    heartbeats_feed_the_watchdog,
    all_off_is_idempotent_and_wins,
    set_limits_tightens_never_loosens,
    set_limits_refuses_useless_limits,
    tightened_limits_apply_at_once,
    lease_out_of_range_rejected,
    partial_mask_changes,
    status_reports_trips_and_counters,
    robot_heartbeat_period,
    clock_never_runs_backwards,
    gates_at_anticipates_deadlines,
    link_speaks_bytes_and_chunks,
    random_storm_keeps_every_invariant,
);

const A: Mask = Mask::from_bits_truncate(0b0000_0000_0000_0000_0011);
const B: Mask = Mask::from_bits_truncate(0b0000_0000_0000_0011_0000);

/// An `Onboard` with a fake clock and a fixed-size record of what it said.
struct Rig {
    ob: Onboard,
    now: u64,
    seq: u16,
    out: [Option<RobotMsg>; 32],
    n: usize,
}

impl Rig {
    fn new() -> Rig {
        Rig::with(Limits::DEFAULT)
    }
    fn with(limits: Limits) -> Rig {
        Rig {
            ob: Onboard::new(limits),
            now: 0,
            seq: 0,
            out: [None; 32],
            n: 0,
        }
    }
    fn clear(&mut self) {
        self.out = [None; 32];
        self.n = 0;
    }
    fn record(out: &mut [Option<RobotMsg>; 32], n: &mut usize, m: RobotMsg) {
        assert!(*n < out.len(), "more replies than the rig holds");
        out[*n] = Some(m);
        *n += 1;
    }
    /// Handles `msg` at the current time; returns its Ack.
    fn send(&mut self, msg: HostMsg) -> Ack {
        self.clear();
        self.seq += 1;
        let (out, n) = (&mut self.out, &mut self.n);
        self.ob
            .handle(self.now, self.seq, &msg, &mut |m| Rig::record(out, n, m));
        let acks = self
            .msgs()
            .filter(|m| matches!(m, RobotMsg::Ack(_)))
            .count();
        assert_eq!(acks, 1, "exactly one Ack per command");
        match self.out[self.first_ack()] {
            Some(RobotMsg::Ack(a)) => {
                assert_eq!(a.seq, self.seq);
                assert_eq!(a.applied, self.ob.gates());
                a
            }
            _ => unreachable!(),
        }
    }
    fn first_ack(&self) -> usize {
        self.out
            .iter()
            .position(|m| matches!(m, Some(RobotMsg::Ack(_))))
            .unwrap_or(0)
    }
    fn hello(&mut self) {
        let a = self.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        assert_eq!(a.result, AckResult::Ok);
    }
    fn actuate(&mut self, mask: Mask, lease_ms: u32) -> Ack {
        self.send(HostMsg::Actuate { mask, lease_ms })
    }
    /// Ticks every millisecond up to `t`, recording what it said.
    fn run_to(&mut self, t: u64) {
        self.clear();
        while self.now < t {
            self.now += 1;
            let (out, n) = (&mut self.out, &mut self.n);
            self.ob.tick(self.now, &mut |m| {
                if !matches!(m, RobotMsg::Heartbeat { .. }) {
                    Rig::record(out, n, m)
                }
            });
        }
    }
    /// Ticks to `t` while feeding heartbeats every 200 ms.
    fn run_fed(&mut self, t: u64) {
        while self.now < t {
            let next = (self.now + 200).min(t);
            self.run_to(next);
            self.send(HostMsg::Heartbeat);
        }
    }
    fn msgs(&self) -> impl Iterator<Item = RobotMsg> + '_ {
        self.out[..self.n].iter().flatten().copied()
    }
    fn trips(&self) -> impl Iterator<Item = Trip> + '_ {
        self.msgs().filter_map(|m| match m {
            RobotMsg::Trip(t) => Some(t),
            _ => None,
        })
    }
    fn trip_count(&self) -> usize {
        self.trips().count()
    }
    fn only_trip(&self) -> Trip {
        assert_eq!(self.trip_count(), 1, "expected exactly one trip");
        self.trips().next().unwrap_or(Trip {
            mask: Mask::EMPTY,
            reason: TripReason::AllOff,
            uptime_ms: 0,
        })
    }
}

/// `Actuate` before `Hello` changes nothing and says `NoSession`.
pub fn actuate_needs_a_session() {
    let mut r = Rig::new();
    let a = r.actuate(A, 500);
    assert_eq!(a.result, AckResult::NoSession);
    assert!(r.ob.gates().is_empty());
    r.hello();
    assert_eq!(r.actuate(A, 500).result, AckResult::Ok);
    assert_eq!(r.ob.gates(), A);
}

/// A `Hello` with another version is refused, answered with our version, and
/// closes the session.
pub fn version_mismatch_refused() {
    let mut r = Rig::new();
    r.hello();
    let a = r.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION + 1,
    });
    assert_eq!(a.result, AckResult::VersionMismatch);
    assert!(r.msgs().any(|m| m
        == RobotMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
            uptime_ms: 0
        }));
    assert!(r.msgs().any(|m| matches!(m, RobotMsg::Limits { .. })));
    assert!(!r.ob.session());
    assert_eq!(r.actuate(A, 500).result, AckResult::NoSession);
}

/// A second `Hello` (a restarted host) turns everything off first.
pub fn hello_starts_from_all_off() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A, 1000);
    r.run_fed(100);
    r.hello();
    assert!(r.ob.gates().is_empty());
    assert_eq!(r.only_trip().reason, TripReason::AllOff);
}

/// The lease ends the SMA at exactly `since + lease`, reported once.
pub fn lease_expires_and_is_reported_once() {
    let mut r = Rig::new();
    r.hello();
    assert_eq!(r.actuate(A, 300).applied, A);
    r.run_to(299);
    assert_eq!(r.ob.gates(), A);
    assert_eq!(r.trip_count(), 0);
    r.run_to(300);
    assert!(r.ob.gates().is_empty());
    let t = r.only_trip();
    assert_eq!(
        (t.mask, t.reason, t.uptime_ms),
        (A, TripReason::LeaseExpired, 300)
    );
    r.run_to(900);
    assert_eq!(r.trip_count(), 0, "reported once");
}

/// Renewing the lease every 500 ms never keeps an SMA on past `max_on_ms`.
pub fn renewal_never_extends_max_on() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A, 1000);
    let mut tripped_at = None;
    while r.now < 5000 {
        r.run_to(r.now + 100);
        if r.trips()
            .any(|t| t.reason == TripReason::MaxOnTime && t.mask == A)
        {
            tripped_at = Some(r.now);
        }
        if r.now.is_multiple_of(500) && tripped_at.is_none() {
            assert_eq!(r.actuate(A, 1000).applied, A);
        }
        if r.now < 3000 {
            assert_eq!(r.ob.gates(), A, "on until max_on at {}", r.now);
        }
        if tripped_at.is_some() {
            break;
        }
    }
    assert_eq!(tripped_at, Some(3000));
    assert!(r.ob.gates().is_empty());
}

/// An ON during `min_off_ms` after an SMA was on is refused and reported.
pub fn cooling_refuses_on() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A, 200);
    r.run_to(200); // lease ends, cooling until 700
    r.run_fed(699);
    let a = r.actuate(A | B, 500);
    assert_eq!(a.result, AckResult::Partial);
    assert_eq!((a.applied, a.refused), (B, A));
    let t = r.only_trip();
    assert_eq!((t.mask, t.reason), (A, TripReason::CoolingRefused));
    assert!(r.ob.cooling(0, 699) && !r.ob.cooling(0, 700));
    r.run_to(700);
    let a = r.actuate(A | B, 500);
    assert_eq!((a.result, a.applied), (AckResult::Ok, A | B));
    // A commanded off starts cooling too.
    r.run_to(800);
    r.actuate(B, 500);
    r.run_to(900);
    assert_eq!(r.actuate(A | B, 500).refused, A);
}

/// More than `max_simultaneous` refuses every newly requested SMA; those
/// already on and still wanted stay on.
pub fn too_many_on_refused_whole() {
    let mut r = Rig::new();
    r.hello();
    let six = Mask::from_bits_truncate(0b11_1111);
    assert_eq!(r.actuate(six, 500).applied, six);
    let nine = Mask::from_bits_truncate(0b1_1111_1111 << 6).union(Mask::from_bits_truncate(0b11));
    let a = r.actuate(nine, 500);
    let kept = Mask::from_bits_truncate(0b11);
    assert_eq!(a.result, AckResult::Partial);
    assert_eq!(a.applied, kept);
    assert_eq!(a.refused, nine.difference(kept));
    assert_eq!(r.only_trip().reason, TripReason::TooManyOn);
    // Exactly eight is fine.
    r.run_to(r.now + 600);
    let eight = Mask::from_bits_truncate(0xff << 12);
    assert_eq!(r.actuate(eight, 500).applied, eight);
}

/// No host frame for `host_watchdog_ms`: all off, reported once.
pub fn host_watchdog_turns_all_off() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A | B, 2000);
    r.run_to(999);
    assert_eq!(r.ob.gates(), A | B);
    r.run_to(1000);
    assert!(r.ob.gates().is_empty());
    let t = r.only_trip();
    assert_eq!((t.mask, t.reason), (A | B, TripReason::HostWatchdog));
    assert!(r.ob.status(r.now).host_silent);
    r.run_to(3000);
    assert_eq!(r.trip_count(), 0, "reported once per silence");
    // The host is back: commands work again (after cooling).
    assert_eq!(r.actuate(A, 500).applied, A);
    assert!(!r.ob.status(r.now).host_silent);
    assert_eq!(r.ob.counters().watchdog_trips, 1);
}

/// Heartbeats alone keep a leased SMA on until its lease.
pub fn heartbeats_feed_the_watchdog() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A, 2000);
    r.run_fed(1999);
    assert_eq!(r.ob.gates(), A);
    r.run_fed(2000);
    assert!(r.ob.gates().is_empty());
    assert_eq!(r.ob.tripped(), A);
}

/// `AllOff` turns everything off from any state, repeatedly, with or without a
/// session, also when the central sends it.
pub fn all_off_is_idempotent_and_wins() {
    let mut r = Rig::new();
    assert_eq!(r.send(HostMsg::AllOff).result, AckResult::Ok);
    r.hello();
    r.actuate(A | B, 1000);
    let a = r.send(HostMsg::AllOff);
    assert_eq!((a.result, a.applied), (AckResult::Ok, Mask::EMPTY));
    assert_eq!(r.only_trip().mask, A | B);
    let a = r.send(HostMsg::AllOff);
    assert_eq!((a.result, a.applied), (AckResult::Ok, Mask::EMPTY));
    assert_eq!(r.trip_count(), 0, "nothing was on: nothing to report");
    // From the central, with its reserved sequence number.
    r.run_to(r.now + 600);
    r.actuate(A, 1000);
    r.clear();
    let (out, n) = (&mut r.out, &mut r.n);
    r.ob.handle(r.now, CENTRAL_SEQ, &HostMsg::AllOff, &mut |m| {
        Rig::record(out, n, m)
    });
    assert!(r.ob.gates().is_empty());
    assert!(r.msgs().any(|m| matches!(
        m,
        RobotMsg::Ack(Ack {
            seq: CENTRAL_SEQ,
            ..
        })
    )));
}

/// `SetLimits` is accepted only if no field is looser than the ceiling.
pub fn set_limits_tightens_never_loosens() {
    let mut r = Rig::new();
    let d = Limits::DEFAULT;
    for looser in [
        Limits {
            max_on_ms: d.max_on_ms + 1,
            ..d
        },
        Limits {
            min_off_ms: d.min_off_ms - 1,
            ..d
        },
        Limits {
            max_lease_ms: d.max_lease_ms + 1,
            ..d
        },
        Limits {
            host_watchdog_ms: d.host_watchdog_ms + 1,
            ..d
        },
        Limits {
            max_simultaneous: d.max_simultaneous + 1,
            ..d
        },
    ] {
        let a = r.send(HostMsg::SetLimits(looser));
        assert_eq!(a.result, AckResult::LimitsLooser);
        assert_eq!(*r.ob.limits(), d);
        assert!(r.msgs().any(|m| m
            == RobotMsg::Limits {
                effective: d,
                ceiling: d
            }));
    }
    let tight = Limits {
        max_on_ms: 1000,
        min_off_ms: 2000,
        max_lease_ms: 500,
        host_watchdog_ms: 400,
        max_simultaneous: 2,
    };
    assert_eq!(r.send(HostMsg::SetLimits(tight)).result, AckResult::Ok);
    assert_eq!(*r.ob.limits(), tight);
    r.hello();
    assert_eq!(r.actuate(A, 501).result, AckResult::LeaseOutOfRange);
    assert_eq!(r.actuate(A, 500).applied, A);
    assert_eq!(r.actuate(A | B, 500).refused, B, "max_simultaneous = 2");
    // Back to the ceiling is not beyond it.
    assert_eq!(r.send(HostMsg::SetLimits(d)).result, AckResult::Ok);
}

/// `SetLimits` stricter than `Limits::STRICTEST` (zero lease, zero on-time,
/// no SMA at all, a watchdog shorter than the host heartbeat, minutes of
/// cooling) is refused like a looser one: the robot stays usable.
pub fn set_limits_refuses_useless_limits() {
    let mut r = Rig::new();
    let d = Limits::DEFAULT;
    for useless in [
        Limits { max_on_ms: 0, ..d },
        Limits {
            max_lease_ms: 0,
            ..d
        },
        Limits {
            host_watchdog_ms: 0,
            ..d
        },
        Limits {
            max_simultaneous: 0,
            ..d
        },
        Limits {
            min_off_ms: u32::MAX,
            ..d
        },
    ] {
        let a = r.send(HostMsg::SetLimits(useless));
        assert_eq!(a.result, AckResult::LimitsLooser);
        assert_eq!(*r.ob.limits(), d);
    }
    assert_eq!(
        r.send(HostMsg::SetLimits(Limits::STRICTEST)).result,
        AckResult::Ok
    );
    assert_eq!(*r.ob.limits(), Limits::STRICTEST);
    r.hello();
    let one = Mask::from_bits_truncate(1);
    assert_eq!(
        r.actuate(one, 50).applied,
        one,
        "the strictest limits still work"
    );
}

/// Tighter limits apply to SMAs already on.
pub fn tightened_limits_apply_at_once() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A | B, 2000);
    r.run_fed(1200);
    // max_on 1000 < 1200 on: off now, reported after the Ack.
    let a = r.send(HostMsg::SetLimits(Limits {
        max_on_ms: 1000,
        ..Limits::DEFAULT
    }));
    assert_eq!((a.result, a.applied), (AckResult::Ok, Mask::EMPTY));
    assert_eq!(r.only_trip().reason, TripReason::MaxOnTime);
    r.send(HostMsg::SetLimits(Limits::DEFAULT));
    r.run_fed(2000);
    r.actuate(A | B, 2000);
    let a = r.send(HostMsg::SetLimits(Limits {
        max_simultaneous: 3,
        ..Limits::DEFAULT
    }));
    assert_eq!(a.applied, Mask::EMPTY, "4 on > 3 allowed: all off");
    assert_eq!(r.only_trip().reason, TripReason::LimitsChanged);
    r.send(HostMsg::SetLimits(Limits::DEFAULT));
    r.run_fed(3000);
    r.actuate(A, 2000);
    r.send(HostMsg::SetLimits(Limits {
        max_lease_ms: 300,
        ..Limits::DEFAULT
    }));
    r.run_to(r.now + 299);
    assert_eq!(r.ob.gates(), A);
    r.run_to(r.now + 1);
    assert!(r.ob.gates().is_empty(), "running lease shortened to 300 ms");
}

/// A lease of 0 or above `max_lease_ms` with a non-empty mask changes nothing.
pub fn lease_out_of_range_rejected() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(B, 1000);
    for lease in [0, Limits::DEFAULT.max_lease_ms + 1, u32::MAX] {
        let a = r.actuate(A, lease);
        assert_eq!((a.result, a.applied), (AckResult::LeaseOutOfRange, B));
    }
    // An empty mask needs no lease: it is "all off".
    let a = r.actuate(Mask::EMPTY, 0);
    assert_eq!((a.result, a.applied), (AckResult::Ok, Mask::EMPTY));
    assert_eq!(r.trip_count(), 0, "commanded off is not a trip");
}

/// Masks are absolute: bits left out turn off, kept bits get the new lease.
pub fn partial_mask_changes() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A | B, 300);
    r.run_fed(200);
    assert_eq!(r.actuate(A, 300).applied, A);
    r.run_to(499);
    assert_eq!(r.ob.gates(), A, "lease renewed at 200 for 300 ms");
    r.run_to(500);
    assert!(r.ob.gates().is_empty());
}

/// `Status` carries on/tripped masks, per-SMA reasons, battery, counters.
pub fn status_reports_trips_and_counters() {
    let mut r = Rig::new();
    r.ob.set_battery_mv(Some(11_900));
    r.hello();
    r.actuate(A, 100);
    r.run_to(100);
    r.run_fed(200);
    r.actuate(A | B, 100);
    r.send(HostMsg::GetStatus);
    let s = match r.msgs().find(|m| matches!(m, RobotMsg::Status(_))) {
        Some(RobotMsg::Status(s)) => s,
        _ => panic!("GetStatus answered without Status"),
    };
    assert_eq!(s.on, B);
    assert_eq!(s.tripped, A);
    assert_eq!(s.trip_reasons[0], Some(TripReason::CoolingRefused));
    assert_eq!(s.trip_reasons[4], None);
    assert_eq!(s.battery_mv, Some(11_900));
    assert!(s.session && !s.host_silent);
    assert_eq!(s.counters.refused, 2);
    assert_eq!(s.counters.trips, 2, "two SMAs' leases expired");
    assert_eq!(s.counters.commands, u32::from(r.seq));
    assert_eq!(s.uptime_ms, 200);
}

/// The robot says `Heartbeat` every `ROBOT_HEARTBEAT_MS` on its own.
pub fn robot_heartbeat_period() {
    let mut ob = Onboard::new(Limits::DEFAULT);
    let mut beats = 0;
    for t in 0..=(10 * ROBOT_HEARTBEAT_MS as u64) {
        ob.tick(t, &mut |m| {
            if matches!(m, RobotMsg::Heartbeat { .. }) {
                beats += 1;
            }
        });
    }
    assert_eq!(beats, 11);
}

/// A clock that jumps back is treated as standing still: nothing stays on longer.
pub fn clock_never_runs_backwards() {
    let mut r = Rig::new();
    r.hello();
    r.now = 1000;
    r.send(HostMsg::Heartbeat);
    r.actuate(A, 300);
    r.now = 10;
    r.run_to(20);
    assert_eq!(r.ob.gates(), A);
    r.now = 1300;
    r.run_to(1300);
    r.ob.tick(1300, &mut |_| {});
    assert!(r.ob.gates().is_empty());
}

/// `gates_at` drops SMAs whose deadline passed even before `tick` runs.
pub fn gates_at_anticipates_deadlines() {
    let mut r = Rig::new();
    r.hello();
    r.actuate(A, 300);
    assert_eq!(r.ob.gates_at(299), A);
    assert_eq!(r.ob.gates_at(300), Mask::EMPTY, "lease");
    r.actuate(A, 2000);
    assert_eq!(r.ob.gates_at(999), A);
    assert_eq!(r.ob.gates_at(1000), Mask::EMPTY, "watchdog");
    assert_eq!(r.ob.gates(), A, "gates_at does not mutate");
}

/// `OnboardLink` decodes a byte stream and BLE chunks, answers in frames.
pub fn link_speaks_bytes_and_chunks() {
    let mut link = OnboardLink::new(Limits::DEFAULT);
    let mut stream = [0u8; 512];
    let mut len = 0;
    let cmds = [
        HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        },
        HostMsg::Actuate {
            mask: A,
            lease_ms: 500,
        },
        HostMsg::GetStatus,
    ];
    stream[0] = 0; // flush byte
    len += 1;
    for (i, c) in cmds.iter().enumerate() {
        let f = Frame::host(i as u16 + 10, *c);
        len += encode(&f, &mut stream[len..]).map_or(0, |b| b.len());
    }
    // Deliver in awkward 7-byte pieces.
    let mut dec = Decoder::new();
    let mut acks = 0;
    let mut last_seq = None;
    for piece in stream[..len].chunks(7) {
        link.receive(5, piece, &mut |bytes| {
            for f in dec.push(bytes).flatten() {
                if let Some(s) = last_seq {
                    assert_eq!(f.seq, s + 1, "robot numbers its frames");
                }
                last_seq = Some(f.seq);
                if let Message::Robot(RobotMsg::Ack(a)) = f.msg {
                    assert_eq!(a.seq, 10 + acks);
                    acks += 1;
                }
            }
        });
    }
    assert_eq!(acks, 3);
    assert_eq!(link.gates(), A);
    // The same over BLE chunks (19 data bytes each), the second chunk lost:
    // six 9-byte frames span chunks 0..19, 19..38 (lost), 38..57; frames 2, 3
    // and 4 touch the lost chunk and are dropped, the others are handled.
    let mut tx = ChunkTx::new();
    let mut s2 = [0u8; 64];
    let mut s2len = 0;
    let kinds = [
        HostMsg::AllOff,
        HostMsg::Heartbeat,
        HostMsg::Heartbeat,
        HostMsg::Heartbeat,
        HostMsg::Heartbeat,
        HostMsg::AllOff,
    ];
    for (i, m) in kinds.iter().enumerate() {
        s2len += encode(&Frame::host(20 + i as u16, *m), &mut s2[s2len..]).map_or(0, |b| b.len());
    }
    assert_eq!(s2len, 54);
    let mut acked = [false; 6];
    let (mut at, mut k) = (0, 0);
    while at < s2len {
        let mut chunk = [0u8; 20];
        let (n, clen) = tx.write_chunk(&s2[at..s2len], 20, &mut chunk);
        at += n;
        k += 1;
        if k == 2 {
            continue; // lost
        }
        link.receive_chunk(6, &chunk[..clen], &mut |bytes| {
            for f in dec.push(bytes).flatten() {
                if let Message::Robot(RobotMsg::Ack(a)) = f.msg {
                    acked[usize::from(a.seq - 20)] = true;
                }
            }
        });
    }
    assert_eq!(acked, [true, true, false, false, false, true]);
    assert!(link.gates().is_empty());
    assert!(link.decode_stats().truncated >= 1);
    assert_eq!(link.decode_stats().crc_errors, 0);
}

/// A seeded storm of random commands and clock steps (the on-target cousin of
/// the proptest in `tests/properties.rs`): after every call, no SMA past its
/// lease or `max_on_ms`, none back on within `min_off_ms`, never more than
/// `max_simultaneous`, ALL-OFF and the host watchdog leave nothing on.
pub fn random_storm_keeps_every_invariant() {
    let limits = Limits::DEFAULT;
    let mut rng = XorShift(0x5eed_0001);
    let mut ob = Onboard::new(limits);
    let mut now = 0u64;
    let mut on_since = [None::<u64>; SMA_COUNT];
    let mut off_at = [None::<u64>; SMA_COUNT];
    let mut lease_until = [0u64; SMA_COUNT];
    let mut last_host: Option<u64> = None;
    let mut seq = 0u16;
    for _ in 0..4000 {
        let mut all_off = false;
        if rng.below(3) == 0 {
            now += u64::from(rng.below(400));
            ob.tick(now, &mut |_| {});
        } else {
            seq = seq.wrapping_add(1);
            let msg = match rng.below(12) {
                0 => HostMsg::Hello {
                    protocol_version: PROTOCOL_VERSION,
                },
                1 => HostMsg::AllOff,
                2..=4 => HostMsg::Heartbeat,
                _ => HostMsg::Actuate {
                    mask: Mask::from_bits_truncate(
                        rng.next_u32() & rng.next_u32() & rng.next_u32(),
                    ),
                    lease_ms: rng.below(2200),
                },
            };
            let mut acked = None;
            ob.handle(now, seq, &msg, &mut |m| {
                if let RobotMsg::Ack(a) = m {
                    acked = Some(a);
                }
            });
            let Some(a) = acked else {
                panic!("no Ack for {msg:?}");
            };
            assert_eq!(a.applied, ob.gates());
            last_host = Some(now);
            all_off = msg == HostMsg::AllOff;
            if let HostMsg::Actuate { lease_ms, .. } = msg {
                for i in a.applied.iter() {
                    lease_until[i] = now + u64::from(lease_ms);
                }
            }
        }
        let g = ob.gates();
        assert!(g.count() <= u32::from(limits.max_simultaneous));
        if all_off || last_host.is_some_and(|h| now >= h + u64::from(limits.host_watchdog_ms)) {
            assert!(g.is_empty());
        }
        for i in 0..SMA_COUNT {
            match (on_since[i], g.contains(i)) {
                (None, true) => {
                    if let Some(off) = off_at[i] {
                        assert!(
                            now - off >= u64::from(limits.min_off_ms),
                            "SMA {i} cooled too little"
                        );
                    }
                    on_since[i] = Some(now);
                }
                (Some(_), false) => {
                    on_since[i] = None;
                    off_at[i] = Some(now);
                }
                _ => {}
            }
            if let Some(since) = on_since[i] {
                assert!(
                    now - since < u64::from(limits.max_on_ms),
                    "SMA {i} past max_on"
                );
                assert!(now < lease_until[i], "SMA {i} past its lease");
            }
        }
    }
    assert!(ob.counters().commands > 2000);
    assert!(
        ob.counters().trips > 0 && ob.counters().refused > 0,
        "the storm exercised the rules"
    );
}
