//! Property tests of the onboard safety invariants: for any sequence of host
//! commands (delivered, lost, bit-flipped, truncated or split), and any clock
//! steps, observed after every call:
//!
//! 1. no SMA is on at or past its lease (from the acked `Actuate` that set it);
//! 2. no SMA is on for `max_on_ms` or longer since it turned on;
//! 3. an SMA turns on only `min_off_ms` or more after it last turned off;
//! 4. never more than `max_simultaneous` SMAs on;
//! 5. after an acked `AllOff`, all off; past the host watchdog, all off;
//! 6. only SMAs of the last accepted `Actuate` are on, and every `Ack` carries
//!    exactly the gates.
//!
//! Limits are checked against the effective ones and the ceiling. The number of
//! cases run is printed (`cargo test -p brittlestar-onboard -- --nocapture`).

use brittlestar_onboard::OnboardLink;
use brittlestar_protocol::{
    encode_vec, AckResult, Decoder, Frame, HostMsg, Limits, Mask, Message, RobotMsg,
    PROTOCOL_VERSION, SMA_COUNT,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

#[derive(Clone, Debug)]
enum Fate {
    Deliver,
    Drop,
    FlipBit(u16),
    Truncate(u8),
    Split(u8),
}

#[derive(Clone, Debug)]
enum Op {
    Wait(u16),
    Cmd(HostMsg, Fate),
    /// `Actuate` with the previous `Actuate`'s mask and this lease: renewals
    /// are what push an SMA towards `max_on_ms`.
    Renew(u32, Fate),
    /// Jump the clock to the `n % 4`-th next rule boundary, so that the next
    /// command lands on it (an ON at the last ms of cooling, say).
    ToBoundary(u8),
}

fn mask() -> impl Strategy<Value = Mask> {
    prop_oneof![
        // One limb's worth or fewer: mostly valid patterns.
        (0usize..SMA_COUNT, 0usize..SMA_COUNT, any::<bool>())
            .prop_map(|(a, b, two)| { Mask::EMPTY.with(a).with(if two { b } else { a }) }),
        any::<u32>().prop_map(Mask::from_bits_truncate),
        Just(Mask::EMPTY),
    ]
}

fn limits() -> impl Strategy<Value = Limits> {
    let d = Limits::DEFAULT;
    prop_oneof![
        // Tighter than the ceiling (accepted).
        (
            0..=d.max_on_ms,
            d.min_off_ms..2000,
            0..=d.max_lease_ms,
            0..=d.host_watchdog_ms,
            0..=d.max_simultaneous
        )
            .prop_map(|(a, b, c, e, f)| Limits {
                max_on_ms: a,
                min_off_ms: b,
                max_lease_ms: c,
                host_watchdog_ms: e,
                max_simultaneous: f
            }),
        // Anything (mostly rejected).
        (0u32..5000, 0u32..2000, 0u32..5000, 0u32..3000, 0u8..30).prop_map(|(a, b, c, e, f)| {
            Limits {
                max_on_ms: a,
                min_off_ms: b,
                max_lease_ms: c,
                host_watchdog_ms: e,
                max_simultaneous: f,
            }
        }),
        Just(d),
    ]
}

fn host_msg() -> impl Strategy<Value = HostMsg> {
    prop_oneof![
        2 => prop_oneof![Just(PROTOCOL_VERSION), any::<u16>()]
            .prop_map(|v| HostMsg::Hello { protocol_version: v }),
        6 => Just(HostMsg::Heartbeat),
        8 => (mask(), prop_oneof![1u32..2500, Just(0u32), Just(u32::MAX)])
            .prop_map(|(mask, lease_ms)| HostMsg::Actuate { mask, lease_ms }),
        1 => Just(HostMsg::AllOff),
        1 => limits().prop_map(HostMsg::SetLimits),
        1 => Just(HostMsg::GetStatus),
    ]
}

fn fate() -> impl Strategy<Value = Fate> {
    prop_oneof![
        12 => Just(Fate::Deliver),
        1 => Just(Fate::Drop),
        1 => any::<u16>().prop_map(Fate::FlipBit),
        1 => any::<u8>().prop_map(Fate::Truncate),
        2 => any::<u8>().prop_map(Fate::Split),
    ]
}

fn ops() -> impl Strategy<Value = Vec<Op>> {
    prop::collection::vec(
        prop_oneof![
            3 => prop_oneof![0u16..50, 0u16..700, 900u16..1400].prop_map(Op::Wait),
            5 => (host_msg(), fate()).prop_map(|(m, f)| Op::Cmd(m, f)),
            3 => (1u32..2100, fate()).prop_map(|(l, f)| Op::Renew(l, f)),
            2 => any::<u8>().prop_map(Op::ToBoundary),
        ],
        1..120,
    )
}

/// What the test has observed, to check the robot against.
struct Observer {
    ceiling: Limits,
    decoder: Decoder,
    on_since: [Option<u64>; SMA_COUNT],
    off_at: [Option<u64>; SMA_COUNT],
    lease_until: [u64; SMA_COUNT],
    last_host: Option<u64>,
    allowed: Mask,
}

impl Observer {
    /// The next time after `t` at which a rule changes its verdict, or the
    /// millisecond before it: the clock visits every boundary exactly.
    fn next_boundary(&self, t: u64, eff: &Limits) -> Option<u64> {
        let mut deadlines = [u64::MAX; 2 * SMA_COUNT + 1];
        for i in 0..SMA_COUNT {
            if let Some(since) = self.on_since[i] {
                deadlines[2 * i] = since + u64::from(eff.max_on_ms);
                deadlines[2 * i + 1] = self.lease_until[i];
            } else if let Some(off) = self.off_at[i] {
                deadlines[2 * i] = off + u64::from(eff.min_off_ms);
            }
        }
        if let Some(h) = self.last_host {
            deadlines[2 * SMA_COUNT] = h + u64::from(eff.host_watchdog_ms);
        }
        deadlines
            .iter()
            .filter(|&&d| d != u64::MAX)
            .flat_map(|&d| [d.saturating_sub(1), d])
            .filter(|&d| d > t)
            .min()
    }

    /// Checks every invariant after a call at time `t`; `sent` is the command
    /// that was offered in this call (if any) with its sequence number.
    fn check(
        &mut self,
        t: u64,
        link: &OnboardLink,
        replies: &[u8],
        sent: Option<(u16, HostMsg)>,
    ) -> Result<(), TestCaseError> {
        let g = link.gates();
        let eff = *link.onboard().limits();
        prop_assert!(
            eff.is_within(&self.ceiling),
            "effective limits loosened: {eff:?}"
        );
        let mut all_off_acked = false;
        for f in self.decoder.push(replies).flatten() {
            let Message::Robot(RobotMsg::Ack(a)) = f.msg else {
                continue;
            };
            let Some((seq, cmd)) = sent else {
                return Err(TestCaseError::fail("Ack without a command"));
            };
            prop_assert_eq!(a.seq, seq);
            prop_assert_eq!(a.applied, g, "Ack carries the gates");
            self.last_host = Some(t);
            match cmd {
                HostMsg::Actuate { mask, lease_ms } => {
                    if matches!(a.result, AckResult::Ok | AckResult::Partial) {
                        prop_assert!(lease_ms <= self.ceiling.max_lease_ms || mask.is_empty());
                        prop_assert!(a.applied.union(a.refused).is_subset(mask));
                        self.allowed = mask;
                        for i in a.applied.iter() {
                            self.lease_until[i] = t + u64::from(lease_ms);
                        }
                    }
                }
                HostMsg::AllOff => all_off_acked = true,
                HostMsg::SetLimits(l) if a.result == AckResult::Ok => {
                    // A shorter maximum lease shortens the running leases.
                    for until in &mut self.lease_until {
                        *until = (*until).min(t + u64::from(l.max_lease_ms));
                    }
                }
                HostMsg::Hello { .. } => self.allowed = Mask::EMPTY,
                _ => {}
            }
        }
        prop_assert!(
            g.count() <= u32::from(eff.max_simultaneous),
            "{} on > {}",
            g.count(),
            eff.max_simultaneous
        );
        prop_assert!(g.count() <= u32::from(self.ceiling.max_simultaneous));
        prop_assert!(
            g.is_subset(self.allowed),
            "{g:?} not commanded ({:?})",
            self.allowed
        );
        if all_off_acked {
            prop_assert!(g.is_empty(), "ALL-OFF acked but {g:?} on");
        }
        if let Some(h) = self.last_host {
            if t >= h + u64::from(eff.host_watchdog_ms) {
                prop_assert!(g.is_empty(), "host silent since {h}, {g:?} on at {t}");
            }
        }
        for i in 0..SMA_COUNT {
            let on = g.contains(i);
            match (self.on_since[i], on) {
                (None, true) => {
                    if let Some(off) = self.off_at[i] {
                        prop_assert!(
                            t - off >= u64::from(eff.min_off_ms),
                            "SMA {i} on at {t}, off at {off}"
                        );
                        prop_assert!(t - off >= u64::from(self.ceiling.min_off_ms));
                    }
                    self.on_since[i] = Some(t);
                }
                (Some(_), false) => {
                    self.on_since[i] = None;
                    self.off_at[i] = Some(t);
                }
                _ => {}
            }
            if let Some(since) = self.on_since[i] {
                prop_assert!(
                    t - since < u64::from(eff.max_on_ms),
                    "SMA {i} on since {since} at {t}"
                );
                prop_assert!(t - since < u64::from(self.ceiling.max_on_ms));
                prop_assert!(t < self.lease_until[i], "SMA {i} past its lease at {t}");
            }
        }
        Ok(())
    }
}

fn run(ops: &[Op]) -> Result<(), TestCaseError> {
    let ceiling = Limits::DEFAULT;
    let mut link = OnboardLink::new(ceiling);
    let mut obs = Observer {
        ceiling,
        decoder: Decoder::new(),
        on_since: [None; SMA_COUNT],
        off_at: [None; SMA_COUNT],
        lease_until: [0; SMA_COUNT],
        last_host: None,
        allowed: Mask::EMPTY,
    };
    let mut t = 0u64;
    let mut seq = 0u16;
    let mut last_mask = Mask::EMPTY;
    for op in ops {
        let mut replies = Vec::new();
        match op {
            Op::Wait(dt) => {
                // Tick at every rule boundary (and the ms before it) and in
                // uneven steps between, checking after each.
                let end = t + u64::from(*dt);
                while t < end {
                    let step = t + 1 + t % 37;
                    let boundary = obs.next_boundary(t, link.onboard().limits());
                    t = step.min(boundary.unwrap_or(step)).min(end);
                    replies.clear();
                    link.tick(t, &mut |b| replies.extend_from_slice(b));
                    obs.check(t, &link, &replies, None)?;
                }
            }
            Op::ToBoundary(n) => {
                for _ in 0..=(n % 4) {
                    let limits = *link.onboard().limits();
                    let Some(b) = obs.next_boundary(t, &limits) else {
                        break;
                    };
                    t = b;
                    replies.clear();
                    link.tick(t, &mut |b| replies.extend_from_slice(b));
                    obs.check(t, &link, &replies, None)?;
                }
            }
            Op::Cmd(_, fate) | Op::Renew(_, fate) => {
                let msg = &match op {
                    Op::Renew(lease_ms, _) => HostMsg::Actuate {
                        mask: last_mask,
                        lease_ms: *lease_ms,
                    },
                    Op::Cmd(m, _) => *m,
                    Op::Wait(_) | Op::ToBoundary(_) => continue,
                };
                if let HostMsg::Actuate { mask, .. } = msg {
                    last_mask = *mask;
                }
                seq = seq.wrapping_add(1);
                let mut bytes = encode_vec(&Frame::host(seq, *msg));
                let sent = Some((seq, *msg));
                match fate {
                    Fate::Deliver => link.receive(t, &bytes, &mut |b| replies.extend_from_slice(b)),
                    Fate::Drop => {}
                    Fate::FlipBit(b) => {
                        let bit = usize::from(*b) % (bytes.len() * 8);
                        bytes[bit / 8] ^= 1 << (bit % 8);
                        link.receive(t, &bytes, &mut |b| replies.extend_from_slice(b));
                    }
                    Fate::Truncate(n) => {
                        let n = usize::from(*n) % bytes.len();
                        link.receive(t, &bytes[..n], &mut |b| replies.extend_from_slice(b));
                    }
                    Fate::Split(n) => {
                        let n = usize::from(*n) % bytes.len();
                        link.receive(t, &bytes[..n], &mut |b| replies.extend_from_slice(b));
                        obs.check(t, &link, &replies, sent)?;
                        replies.clear();
                        t += 1;
                        link.receive(t, &bytes[n..], &mut |b| replies.extend_from_slice(b));
                    }
                }
                obs.check(t, &link, &replies, sent)?;
            }
        }
    }
    Ok(())
}

const CASES: u32 = 1500;

#[test]
fn safety_invariants_hold_for_any_command_sequence() {
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    });
    let result = runner.run(&ops(), |ops| run(&ops));
    println!("onboard safety property: {CASES} cases");
    if let Err(e) = result {
        panic!("{e}");
    }
}
