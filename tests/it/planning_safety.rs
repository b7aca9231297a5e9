//! Property tests of the host-side safety supervisor: for random limits, random
//! primitive libraries played as an executor would (renewed leases), random raw
//! command sequences and random fault schedules (stale pose, lost link, e-stop,
//! resume, shutdown), no limit is ever broken by what the supervisor lets out.
//!
//! The checker is independent of the supervisor: it replays the *output* stream on a
//! model of the robot (an SMA is on from the command that turns it on until a command
//! turns it off or its lease runs out) and tracks faults from the input stream.

use std::time::Duration;

use brittlestar::safety::{Decision, SafetyConfig, SafetySupervisor};
use brittlestar_protocol::{Mask, SMA_COUNT};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Op {
    /// Ask for this mask with this lease.
    Request(u32, u32),
    PoseSeen,
    LinkHeard,
    LinkLost,
    EStop,
    Resume,
    Tick,
    Shutdown,
}

#[derive(Debug, Clone)]
struct Step {
    mask: u32,
    duration_ms: u64,
}

fn config() -> impl Strategy<Value = SafetyConfig> {
    (
        200u32..=3000,
        500u32..=1500,
        1u8..=8,
        50u32..=2000,
        0u32..=10_000,
        5.0f64..=100.0,
        100u32..=1500,
        100u32..=1500,
    )
        .prop_map(
            |(max_on, min_off, simult, lease, extra_window, duty, pose_to, link_to)| SafetyConfig {
                max_on_ms: max_on,
                min_off_ms: min_off,
                max_simultaneous: simult,
                max_lease_ms: lease,
                duty_window_ms: max_on + extra_window,
                max_duty_percent: duty,
                pose_timeout_ms: pose_to,
                link_timeout_ms: link_to,
                min_lease_ms: 20.min(lease),
            },
        )
        .prop_filter("valid config", |c| c.check().is_ok())
}

fn mask_bits() -> impl Strategy<Value = u32> {
    prop_oneof![
        // A few bits, as a gait step has.
        prop::collection::vec(0usize..SMA_COUNT, 0..10)
            .prop_map(|v| v.iter().fold(0u32, |m, &i| m | (1 << i))),
        // Anything, including every bit.
        0u32..(1 << SMA_COUNT),
    ]
}

fn library() -> impl Strategy<Value = Vec<Vec<Step>>> {
    let step =
        (mask_bits(), 20u64..3500).prop_map(|(mask, duration_ms)| Step { mask, duration_ms });
    prop::collection::vec(prop::collection::vec(step, 1..7), 1..6)
}

/// Expands primitive runs into timed requests the way the executor plays them:
/// each step's mask is sent at its start and renewed every `renew` ms with a lease
/// of the time to the next renewal plus slack.
fn play(library: &[Vec<Step>], order: &[usize], renew: u64) -> Vec<(u64, Op)> {
    let mut t = 0;
    let mut out = Vec::new();
    for &p in order {
        for s in &library[p % library.len()] {
            let end = t + s.duration_ms;
            let mut at = t;
            while at < end {
                let lease = ((end - at).min(renew) + 200) as u32;
                out.push((at, Op::Request(s.mask, lease)));
                at += renew;
            }
            t = end;
        }
        out.push((t, Op::Request(0, 0)));
        t += 100;
    }
    out
}

fn faults() -> impl Strategy<Value = Vec<(u64, Op)>> {
    let op = prop_oneof![
        6 => Just(Op::PoseSeen),
        6 => Just(Op::LinkHeard),
        1 => Just(Op::LinkLost),
        1 => Just(Op::EStop),
        2 => Just(Op::Resume),
        4 => Just(Op::Tick),
        6 => (mask_bits(), 0u32..3000).prop_map(|(m, l)| Op::Request(m, l)),
    ];
    prop::collection::vec((0u64..40_000, op), 0..300)
}

/// Keep-alives (pose and link) every `period` ms up to `until`, except in a gap.
fn keep_alive(period: u64, until: u64, gap: (u64, u64)) -> Vec<(u64, Op)> {
    let mut v = Vec::new();
    let mut t = 0;
    while t < until {
        if t < gap.0 || t >= gap.1 {
            v.push((t, Op::PoseSeen));
            v.push((t, Op::LinkHeard));
        }
        t += period;
    }
    v
}

#[derive(Default)]
struct Checker {
    /// Output commands (time, mask, lease).
    outputs: Vec<(u64, u32, u32)>,
    /// Index in `outputs` of the shutdown's own all-off, if shut down: ordering,
    /// not time, says what came after (a request may share the shutdown's ms).
    shutdown_output: Option<usize>,
}

struct FaultModel {
    estop: bool,
    shutdown: bool,
    link_down: bool,
    last_pose: Option<u64>,
    last_link: Option<u64>,
}

impl FaultModel {
    fn faulted(&self, now: u64, cfg: &SafetyConfig) -> bool {
        self.estop
            || self.shutdown
            || self.link_down
            || self
                .last_link
                .is_none_or(|t| now - t > cfg.link_timeout_ms as u64)
            || self
                .last_pose
                .is_none_or(|t| now - t > cfg.pose_timeout_ms as u64)
    }
}

fn run(cfg: &SafetyConfig, mut ops: Vec<(u64, Op)>) -> Result<Checker, TestCaseError> {
    ops.sort_by_key(|(t, _)| *t);
    let mut sup = SafetySupervisor::new(cfg.clone());
    let mut faults = FaultModel {
        estop: false,
        shutdown: false,
        link_down: false,
        last_pose: None,
        last_link: None,
    };
    let mut chk = Checker::default();
    for (t, op) in ops {
        let now = Duration::from_millis(t);
        let out: Option<Decision> = match op {
            Op::Request(m, lease) => {
                let faulted = faults.faulted(t, cfg);
                let d = sup.filter(now, Mask::from_bits_truncate(m), lease);
                if faulted {
                    prop_assert!(d.mask().is_empty(), "on during a fault at {t}: {d:?}");
                }
                Some(d)
            }
            Op::PoseSeen => {
                sup.pose_seen(now);
                faults.last_pose = Some(t);
                None
            }
            Op::LinkHeard => {
                sup.link_heard(now);
                faults.last_link = Some(t);
                faults.link_down = false;
                None
            }
            Op::LinkLost => {
                faults.link_down = true;
                Some(sup.link_lost(now))
            }
            Op::EStop => {
                faults.estop = true;
                Some(sup.estop(now))
            }
            Op::Resume => {
                let running = sup.resume();
                prop_assert_eq!(running, !faults.shutdown);
                faults.estop = false;
                None
            }
            Op::Tick => {
                let faulted = faults.faulted(t, cfg);
                let d = sup.tick(now);
                if let Some(d) = &d {
                    prop_assert!(d.mask().is_empty(), "tick turned something on");
                }
                if faulted {
                    prop_assert!(sup.on_mask().is_empty(), "still on after a fault tick");
                }
                d
            }
            Op::Shutdown => {
                faults.shutdown = true;
                chk.shutdown_output.get_or_insert(chk.outputs.len());
                Some(sup.shutdown(now))
            }
        };
        if let Some(d) = out {
            prop_assert!(
                d.lease_ms() <= cfg.max_lease_ms,
                "lease {} too long",
                d.lease_ms()
            );
            prop_assert_eq!(
                d.mask().is_empty(),
                d.lease_ms() == 0,
                "lease {} for {:?}",
                d.lease_ms(),
                d.mask()
            );
            chk.outputs.push((t, d.mask().bits(), d.lease_ms()));
        }
    }
    Ok(chk)
}

/// On intervals per SMA, replayed from the output stream on a model of the robot.
fn intervals(outputs: &[(u64, u32, u32)]) -> Vec<Vec<(u64, u64)>> {
    let mut per = vec![Vec::new(); SMA_COUNT];
    let mut state: Vec<Option<(u64, u64)>> = vec![None; SMA_COUNT]; // (start, expires)
    for &(t, mask, lease) in outputs {
        for b in 0..SMA_COUNT {
            if let Some((start, exp)) = state[b] {
                if exp <= t {
                    per[b].push((start, exp));
                    state[b] = None;
                }
            }
            let want = mask & (1 << b) != 0;
            match (state[b], want) {
                (Some((start, _)), true) => state[b] = Some((start, t + lease as u64)),
                (None, true) => state[b] = Some((t, t + lease as u64)),
                (Some((start, _)), false) => {
                    per[b].push((start, t));
                    state[b] = None;
                }
                (None, false) => {}
            }
        }
    }
    for b in 0..SMA_COUNT {
        if let Some((start, exp)) = state[b] {
            per[b].push((start, exp));
        }
    }
    for v in &mut per {
        v.retain(|(a, b)| b > a);
    }
    per
}

fn check_limits(cfg: &SafetyConfig, chk: &Checker) -> Result<(), TestCaseError> {
    let per = intervals(&chk.outputs);
    let budget = cfg.duty_budget().as_secs_f64() * 1000.0;
    let window = cfg.duty_window_ms as u64;
    for (b, iv) in per.iter().enumerate() {
        for (k, &(a, e)) in iv.iter().enumerate() {
            prop_assert!(
                e - a <= cfg.max_on_ms as u64,
                "SMA {b} on {a}..{e}: {} ms > {}",
                e - a,
                cfg.max_on_ms
            );
            if k > 0 {
                let prev_end = iv[k - 1].1;
                prop_assert!(
                    a - prev_end >= cfg.min_off_ms as u64,
                    "SMA {b} off only {} ms before {a}",
                    a - prev_end
                );
            }
        }
        // Duty: the worst window starts at an interval start or ends at an end.
        let on_in = |from: u64, to: u64| -> u64 {
            iv.iter()
                .map(|&(a, e)| e.min(to).saturating_sub(a.max(from)))
                .sum()
        };
        for &(a, e) in iv {
            let w1 = on_in(a, a + window) as f64;
            let w2 = on_in(e.saturating_sub(window), e) as f64;
            prop_assert!(
                w1 <= budget + 1.0 && w2 <= budget + 1.0,
                "SMA {b}: {w1} / {w2} ms on in a {window} ms window, budget {budget}"
            );
        }
    }
    // Simultaneous: count at every interval start.
    let all: Vec<(u64, u64)> = per.iter().flatten().copied().collect();
    for &(a, _) in &all {
        let n = all.iter().filter(|&&(s, e)| s <= a && a < e).count();
        prop_assert!(
            n <= cfg.max_simultaneous as usize,
            "{n} SMAs on at {a} (max {})",
            cfg.max_simultaneous
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    /// Random libraries played back to back by an executor, with keep-alives
    /// (except during a random gap: stale pose and silent link) and random faults.
    #[test]
    fn primitive_playback_never_breaks_a_limit(
        cfg in config(),
        lib in library(),
        order in prop::collection::vec(0usize..8, 1..12),
        renew in 100u64..600,
        gap_start in 0u64..30_000,
        gap_len in 0u64..3_000,
        random_ops in faults(),
    ) {
        let mut ops = play(&lib, &order, renew);
        let until = ops.last().map(|(t, _)| *t).unwrap_or(0) + 1000;
        ops.extend(keep_alive(200, until, (gap_start, gap_start + gap_len)));
        ops.extend(random_ops);
        let chk = run(&cfg, ops)?;
        check_limits(&cfg, &chk)?;
    }

    /// Raw random command sequences and faults, including shutdown.
    #[test]
    fn raw_commands_and_faults_never_break_a_limit(
        cfg in config(),
        ops in faults(),
        shutdown_at in prop::option::of(0u64..40_000),
    ) {
        let mut ops = ops;
        ops.extend(keep_alive(300, 40_000, (0, 0)));
        if let Some(t) = shutdown_at {
            ops.push((t, Op::Shutdown));
        }
        let chk = run(&cfg, ops)?;
        check_limits(&cfg, &chk)?;
        if let Some(first) = chk.shutdown_output {
            // The shutdown's own output and everything after it: all off.
            for &(at, mask, _) in &chk.outputs[first..] {
                prop_assert!(mask == 0, "on after shutdown, at {at}");
            }
        } else {
            prop_assert!(shutdown_at.is_none(), "a shutdown produced no output");
        }
    }

    /// Liveness: without faults, a request of fresh bits within the simultaneous
    /// limit passes whole (the supervisor is not a wall that stops everything).
    #[test]
    fn a_harmless_request_passes(cfg in config(), bits in prop::collection::btree_set(0usize..SMA_COUNT, 1..=8)) {
        // Only configurations the daemon would load (`check-config` refuses one
        // whose duty budget is below the minimum lease: nothing could ever run).
        prop_assume!(cfg.check().is_ok());
        let mut sup = SafetySupervisor::new(cfg.clone());
        sup.pose_seen(Duration::ZERO);
        sup.link_heard(Duration::ZERO);
        let want: Mask = bits.iter().copied().take(cfg.max_simultaneous as usize).collect();
        let d = sup.filter(Duration::from_millis(1), want, cfg.max_lease_ms);
        prop_assert_eq!(d.mask(), want);
        prop_assert!(d.trips.is_empty());
    }
}

#[test]
fn checker_catches_a_too_long_on_period() {
    // The checker itself must fail on a broken output stream.
    let cfg = SafetyConfig::default();
    let chk = Checker {
        outputs: vec![(0, 1, 1000), (900, 1, 1000), (1800, 1, 1000), (2700, 0, 0)],
        shutdown_output: None,
    };
    assert!(check_limits(&cfg, &chk).is_err());
    let chk = Checker {
        outputs: vec![(0, 1, 100), (300, 1, 100)],
        shutdown_output: None,
    };
    assert!(check_limits(&cfg, &chk).is_err(), "min off-time");
}
