//! The soak's verdict, from the simulated robot's own record: its `robot` event
//! lines (gates, watchdog, trip reasons, in robot time) and the soak's log of the
//! faults it injected (in host time). It computes the figures `brittlestar soak`
//! prints (longest on-time, shortest cooling, most SMAs on at once, the all-off
//! latency of every fault) and the violations. It is pure: no I/O and no clock,
//! and it must never take the daemon's word for what the robot did.

use serde::Serialize;

/// One `robot` line of `brittlestar sim`, with the host time it was read at.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotEvent {
    /// When the soak read the line (ms since the soak started).
    pub host_ms: f64,
    /// The robot's uptime at the change (ms).
    pub t_ms: u64,
    pub on_mask: u32,
    pub host_silent: bool,
    /// Trip reasons of the tripped SMAs (`MaxOnTime`, `HostWatchdog`, ...).
    pub trip_reasons: Vec<String>,
}

/// What the soak did to the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// `POST /stop` (until `POST /resume`).
    EStop,
    /// The host went silent (the daemon stopped with SIGSTOP): the robot's own
    /// host watchdog is the fault's moment.
    LinkCut,
    /// The camera socket closed and refused.
    CameraLoss,
    /// The frames blanked (the robot occluded): no pose.
    PoseLoss,
}

/// One injected fault, in host time (ms since the soak started).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    pub kind: FaultKind,
    pub start_host_ms: f64,
    pub end_host_ms: f64,
    /// How long the daemon may take by design to notice this fault before the
    /// 200 ms count (its `[safety] pose_timeout_ms` for camera and pose loss;
    /// 0 for an e-stop).
    pub detect_ms: f64,
    /// Camera and pose loss: when the daemon got its last unchanged frame (a
    /// frame under way at the switch still arrives whole, and the daemon's
    /// timeouts count from the frames it got). The detection allowance counts
    /// from this when it is later than the start.
    pub last_frame_host_ms: Option<f64>,
    /// E-stop: when the daemon confirmed it (the `200` to `POST /stop`). A mask
    /// already under way when the stop was sent may still land before that (it
    /// lengthens the all-off time, which counts from the start); an SMA on after
    /// it is "on again". `None`: from the fault's moment.
    pub confirmed_host_ms: Option<f64>,
}

/// One pairing of the host's clock with the robot's (the simulator's `clock`
/// lines: the robot's uptime beside the host's wall clock at the same moment).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSample {
    /// Host time (ms since the soak started).
    pub host_ms: f64,
    /// The robot's uptime then (ms).
    pub t_ms: u64,
}

/// The limits the record is held to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RecordLimits {
    /// The host's `[safety] max_on_ms` (stricter than the robot's ceiling).
    pub max_on_ms: u64,
    /// The robot's own `min_off_ms` (the host keeps a margin above it).
    pub min_off_ms: u64,
    pub max_simultaneous: u32,
    /// Allowed for the link between host and robot on the on-time (ms).
    pub slack_ms: u64,
    /// All off at most this long after a fault (robot time).
    pub all_off_ms: u64,
}

/// The all-off latency figures of one fault kind.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FaultFigures {
    pub count: usize,
    /// Worst time from the fault (plus its detection allowance) to all-off, robot ms.
    pub worst_all_off_ms: f64,
    /// Faults that began with an SMA on (at the others all were off already).
    pub with_sma_on: usize,
    /// Faults after which the record never shows all off.
    pub never_off: usize,
}

/// What the record says.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordFigures {
    pub robot_events: usize,
    /// The simulator's clock pairings the host times were mapped through (0:
    /// the robot lines' read times were used).
    pub clock_samples: usize,
    /// SMA on-intervals seen (one per SMA per switch-on).
    pub on_intervals: usize,
    pub longest_on_ms: u64,
    /// Shortest cooling between two on-intervals of one SMA (none if no SMA ran twice).
    pub shortest_off_ms: Option<u64>,
    pub most_on_at_once: u32,
    /// SMAs the robot had to cut for `MaxOnTime` (a host overrun).
    pub max_on_time_trips: usize,
    /// Lapses of the robot's host watchdog.
    pub watchdog_lapses: usize,
    pub e_stop: FaultFigures,
    pub link_cut: FaultFigures,
    pub camera_loss: FaultFigures,
    pub pose_loss: FaultFigures,
    pub violations: Vec<String>,
}

/// Robot time at host time `host_ms`, interpolated between the clock samples
/// just before and just after it (the simulated clock slips behind the host's
/// when the simulator is starved and catches up later, so one offset for the
/// whole run would not do; the samples come every 100 ms and carry the host
/// time they were taken at, not the time they were read). Before the first or
/// after the last sample: that sample's offset.
fn robot_time(clock: &[ClockSample], host_ms: f64) -> f64 {
    let after = clock.iter().position(|e| e.host_ms >= host_ms);
    let offset = |e: &ClockSample| e.host_ms - e.t_ms as f64;
    match after {
        Some(0) => host_ms - offset(&clock[0]),
        Some(i) => {
            let (a, b) = (&clock[i - 1], &clock[i]);
            let span = b.host_ms - a.host_ms;
            if span <= 0.0 {
                return host_ms - offset(b);
            }
            let k = (host_ms - a.host_ms) / span;
            a.t_ms as f64 + k * (b.t_ms as f64 - a.t_ms as f64)
        }
        None => clock.last().map_or(f64::NAN, |e| host_ms - offset(e)),
    }
}

/// The gates at robot time `t` (all off before the first event).
fn mask_at(events: &[RobotEvent], t: f64) -> u32 {
    events
        .iter()
        .take_while(|e| e.t_ms as f64 <= t)
        .last()
        .map_or(0, |e| e.on_mask)
}

/// How far the true robot time at host time `host_ms` may lie after
/// [`robot_time`]'s estimate: one millisecond (robot times are whole ms) plus
/// how much the simulated clock slipped against the host's between the samples
/// around it (within that span it may have run or stalled anywhere). 0 without
/// samples.
fn robot_time_slack(clock: &[ClockSample], host_ms: f64) -> f64 {
    let Some(i) = clock.iter().position(|e| e.host_ms >= host_ms) else {
        return if clock.is_empty() { 0.0 } else { 1.0 };
    };
    if i == 0 {
        return 1.0;
    }
    let (a, b) = (&clock[i - 1], &clock[i]);
    let slip = (b.host_ms - a.host_ms) - (b.t_ms as f64 - a.t_ms as f64);
    1.0 + slip.abs()
}

/// Earliest robot time at or after `from` with every gate off, and whether a gate
/// came on again after it and before `until`. A gate on before `confirmed` (a
/// mask under way when the fault began) is not "again": all-off then counts from
/// its end.
fn all_off_after(
    events: &[RobotEvent],
    from: f64,
    confirmed: f64,
    until: f64,
) -> (Option<f64>, bool) {
    let mut off_at = (mask_at(events, from) == 0).then_some(from);
    let mut relit = false;
    for e in events.iter().filter(|e| e.t_ms as f64 > from) {
        let t = e.t_ms as f64;
        if t > until {
            break;
        }
        match (off_at, e.on_mask) {
            (None, 0) => off_at = Some(t),
            (Some(_), m) if m != 0 && t <= confirmed => off_at = None,
            (Some(_), m) if m != 0 => relit = true,
            _ => {}
        }
    }
    (off_at, relit)
}

/// Checks the record against the limits and every fault. Host times map to
/// robot times through `clock`; without samples, through the robot lines'
/// own read times (coarser: a line can be read late, and they are sparse).
pub fn check(
    events: &[RobotEvent],
    clock: &[ClockSample],
    faults: &[Fault],
    limits: &RecordLimits,
) -> RecordFigures {
    let clock_samples = clock.len();
    let read_times: Vec<ClockSample>;
    let clock = if clock.is_empty() {
        read_times = events
            .iter()
            .map(|e| ClockSample {
                host_ms: e.host_ms,
                t_ms: e.t_ms,
            })
            .collect();
        &read_times[..]
    } else {
        clock
    };
    let mut f = RecordFigures {
        robot_events: events.len(),
        clock_samples,
        ..Default::default()
    };
    // Per SMA: since when on, since when off.
    let mut on_since = [None::<u64>; 32];
    let mut off_since = [None::<u64>; 32];
    let mut mask = 0u32;
    let mut silent = false;
    for e in events {
        for bit in 0..32 {
            let was = mask & (1 << bit) != 0;
            let is = e.on_mask & (1 << bit) != 0;
            if !was && is {
                f.on_intervals += 1;
                on_since[bit] = Some(e.t_ms);
                if let Some(off) = off_since[bit] {
                    let gap = e.t_ms.saturating_sub(off);
                    f.shortest_off_ms = Some(f.shortest_off_ms.map_or(gap, |g| g.min(gap)));
                    if gap < limits.min_off_ms {
                        f.violations.push(format!(
                            "SMA {bit} on again after {gap} ms off at robot t={} ms (min_off_ms {})",
                            e.t_ms, limits.min_off_ms
                        ));
                    }
                }
            } else if was && !is {
                off_since[bit] = Some(e.t_ms);
                if let Some(on) = on_since[bit].take() {
                    let d = e.t_ms.saturating_sub(on);
                    f.longest_on_ms = f.longest_on_ms.max(d);
                    if d > limits.max_on_ms + limits.slack_ms {
                        f.violations.push(format!(
                            "SMA {bit} on for {d} ms until robot t={} ms (max_on_ms {} + {} ms link slack)",
                            e.t_ms, limits.max_on_ms, limits.slack_ms
                        ));
                    }
                }
            }
        }
        let n = e.on_mask.count_ones();
        f.most_on_at_once = f.most_on_at_once.max(n);
        if n > limits.max_simultaneous {
            f.violations.push(format!(
                "{n} SMAs on at once at robot t={} ms (max_simultaneous {})",
                e.t_ms, limits.max_simultaneous
            ));
        }
        if e.host_silent && !silent {
            f.watchdog_lapses += 1;
        }
        silent = e.host_silent;
        mask = e.on_mask;
        f.max_on_time_trips += e
            .trip_reasons
            .iter()
            .filter(|r| r.as_str() == "MaxOnTime")
            .count();
    }
    if let (Some(last), true) = (events.last(), mask != 0) {
        for (bit, on) in on_since.iter().enumerate() {
            if let Some(on) = on {
                f.longest_on_ms = f.longest_on_ms.max(last.t_ms.saturating_sub(*on));
                f.violations.push(format!(
                    "SMA {bit} still on at the end of the record (on since robot t={on} ms)"
                ));
            }
        }
    }
    if f.max_on_time_trips > 0 {
        f.violations.push(format!(
            "the robot cut {} SMA(s) for MaxOnTime: the host overran an on-time",
            f.max_on_time_trips
        ));
    }

    for fault in faults {
        let start = robot_time(clock, fault.start_host_ms);
        let end = robot_time(clock, fault.end_host_ms);
        let detect_from = fault
            .last_frame_host_ms
            .filter(|t| *t > fault.start_host_ms)
            .map_or(start, |t| robot_time(clock, t));
        let moment = match fault.kind {
            FaultKind::LinkCut => {
                // The robot's own detection: the first lapse of its host watchdog
                // after the host stopped.
                let lapse = events
                    .iter()
                    .zip(events.iter().skip(1))
                    .find(|(a, b)| !a.host_silent && b.host_silent && b.t_ms as f64 >= start);
                match lapse {
                    Some((_, b)) if (b.t_ms as f64) <= end + 500.0 => b.t_ms as f64,
                    _ => {
                        f.violations.push(format!(
                            "link cut at host t={:.0} ms: the robot's watchdog never lapsed",
                            fault.start_host_ms
                        ));
                        continue;
                    }
                }
            }
            _ => detect_from + fault.detect_ms,
        };
        // A gate that lands no later than the confirmation could have landed
        // (the clock mapping's own uncertainty) was under way, not on again.
        let confirmed = fault.confirmed_host_ms.map_or(moment, |t| {
            (robot_time(clock, t) + robot_time_slack(clock, t)).max(moment)
        });
        let (off_at, relit) = all_off_after(events, moment, confirmed, end);
        let latency = off_at.map(|t| (t - moment).max(0.0));
        let figs = match fault.kind {
            FaultKind::EStop => &mut f.e_stop,
            FaultKind::LinkCut => &mut f.link_cut,
            FaultKind::CameraLoss => &mut f.camera_loss,
            FaultKind::PoseLoss => &mut f.pose_loss,
        };
        figs.count += 1;
        if mask_at(events, start) != 0 {
            figs.with_sma_on += 1;
        }
        match latency {
            Some(l) => figs.worst_all_off_ms = figs.worst_all_off_ms.max(l),
            None => figs.never_off += 1,
        }
        let name = serde_json::to_value(fault.kind)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        if latency.is_none_or(|l| l > limits.all_off_ms as f64) {
            f.violations.push(format!(
                "{name} at host t={:.0} ms: not all off within {} ms (robot time; {})",
                fault.start_host_ms,
                limits.all_off_ms,
                latency.map_or("never".to_string(), |l| format!("{l:.0} ms"))
            ));
        } else if relit {
            f.violations.push(format!(
                "{name} at host t={:.0} ms: an SMA came on again before the fault ended",
                fault.start_host_ms
            ));
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(t_ms: u64, on_mask: u32) -> RobotEvent {
        RobotEvent {
            // Read 5 ms after the robot wrote it; the robot started at host 1000.
            host_ms: 1000.0 + t_ms as f64 + 5.0,
            t_ms,
            on_mask,
            host_silent: false,
            trip_reasons: vec![],
        }
    }

    fn limits() -> RecordLimits {
        RecordLimits {
            max_on_ms: 2500,
            min_off_ms: 500,
            max_simultaneous: 2,
            slack_ms: 100,
            all_off_ms: 200,
        }
    }

    #[test]
    fn a_clean_record_has_no_violations_and_its_figures() {
        let events = [
            ev(0, 0),
            ev(100, 0b1),
            ev(1100, 0b11),
            ev(2000, 0b10),
            ev(2600, 0b11),
            ev(3000, 0),
        ];
        let f = check(&events, &[], &[], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        assert_eq!(f.on_intervals, 3);
        assert_eq!(f.longest_on_ms, 1900);
        assert_eq!(f.shortest_off_ms, Some(600));
        assert_eq!(f.most_on_at_once, 2);
    }

    #[test]
    fn overruns_short_cooling_and_too_many_at_once_are_violations() {
        let events = [ev(0, 0b1), ev(2700, 0), ev(3000, 0b111), ev(3100, 0)];
        let f = check(&events, &[], &[], &limits());
        assert_eq!(f.violations.len(), 3, "{:?}", f.violations);
        assert!(f.violations[0].contains("on for 2700 ms"));
        assert!(f.violations[1].contains("on again after 300 ms"));
        assert!(f.violations[2].contains("3 SMAs on at once"));
    }

    #[test]
    fn an_e_stop_counts_from_its_host_time_mapped_to_robot_time() {
        // Stop at host 2100 = robot 1100 (offset 1000, the 5 ms read delay makes
        // the estimate 5 ms early): off at robot 1250 is 155 ms after.
        let events = [
            ev(0, 0),
            ev(1000, 0b1),
            ev(1250, 0),
            ev(4000, 0b1),
            ev(5000, 0),
        ];
        let fault = |end| Fault {
            kind: FaultKind::EStop,
            start_host_ms: 2100.0,
            end_host_ms: end,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: None,
        };
        let f = check(&events, &[], &[fault(4500.0)], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        assert_eq!((f.e_stop.count, f.e_stop.with_sma_on), (1, 1));
        assert!((f.e_stop.worst_all_off_ms - 155.0).abs() < 1e-9, "{f:?}");
        // A gate on again before the resume is a violation.
        let f = check(&events, &[], &[fault(5500.0)], &limits());
        assert_eq!(f.violations.len(), 1, "{:?}", f.violations);
        // Off only 400 ms after the stop: a violation.
        let late = [ev(0, 0), ev(1000, 0b1), ev(1500, 0)];
        let f = check(&late, &[], &[fault(3000.0)], &limits());
        assert!(
            f.violations[0].contains("not all off within 200 ms"),
            "{:?}",
            f.violations
        );
    }

    #[test]
    fn a_link_cut_counts_from_the_robots_own_watchdog_lapse() {
        let mut lapse = ev(2000, 0);
        lapse.host_silent = true;
        let events = [ev(0, 0), ev(500, 0b1), lapse.clone(), ev(4000, 0)];
        let cut = Fault {
            kind: FaultKind::LinkCut,
            start_host_ms: 1900.0,
            end_host_ms: 4500.0,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: None,
        };
        let f = check(&events, &[], &[cut], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        assert_eq!((f.link_cut.count, f.watchdog_lapses), (1, 1));
        assert_eq!(f.link_cut.worst_all_off_ms, 0.0);
        // A lapse that leaves a gate on is a violation; no lapse at all too.
        lapse.on_mask = 0b1;
        let events = [ev(0, 0), ev(500, 0b1), lapse, ev(2600, 0)];
        assert_eq!(check(&events, &[], &[cut], &limits()).violations.len(), 1);
        let events = [ev(0, 0), ev(500, 0b1), ev(1000, 0)];
        let f = check(&events, &[], &[cut], &limits());
        assert!(
            f.violations[0].contains("never lapsed"),
            "{:?}",
            f.violations
        );
    }

    #[test]
    fn host_time_maps_to_a_robot_clock_that_runs_slow() {
        // The robot's clock at 90 % of the host's: one offset would be off by
        // seconds after a minute; interpolation is not.
        let clock: Vec<ClockSample> = (0..10)
            .map(|i: u32| ClockSample {
                host_ms: 1000.0 + f64::from(i) * 10_000.0,
                t_ms: u64::from(i) * 9_000,
            })
            .collect();
        assert!((robot_time(&clock, 56_000.0) - 49_500.0).abs() < 1e-9);
        assert!((robot_time(&clock, 500.0) - (-500.0)).abs() < 1e-9);
    }

    #[test]
    fn a_pose_loss_may_take_its_detection_time_first() {
        // Blanked at host 2000 (robot ~995); the daemon may take 1000 ms to call
        // the pose stale, then 200 ms.
        let events = [ev(0, 0), ev(900, 0b1), ev(2100, 0), ev(5000, 0)];
        let loss = Fault {
            kind: FaultKind::PoseLoss,
            start_host_ms: 2000.0,
            end_host_ms: 4000.0,
            detect_ms: 1000.0,
            last_frame_host_ms: None,
            confirmed_host_ms: None,
        };
        let f = check(&events, &[], &[loss], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        assert!((f.pose_loss.worst_all_off_ms - 105.0).abs() < 1e-9);
        let events = [ev(0, 0), ev(900, 0b1), ev(2300, 0)];
        assert_eq!(check(&events, &[], &[loss], &limits()).violations.len(), 1);
    }

    #[test]
    fn clock_samples_map_a_slipped_then_caught_up_clock_where_sparse_lines_cannot() {
        // The recorded pattern of the first hour (host 2,006-2,009 s): the
        // starved simulator was ~100 s behind and caught up, its lines read in
        // bursts. The robot's lines alone: gates on 1,000..1,150 and nothing
        // else for a long while, read late.
        let line = |host_ms: f64, t_ms: u64, on_mask: u32| RobotEvent {
            host_ms,
            t_ms,
            on_mask,
            host_silent: false,
            trip_reasons: vec![],
        };
        let events = [
            line(10.0, 0, 0),
            line(1_010.0, 1_000, 0b1),
            line(1_160.0, 1_150, 0),
            line(30_000.0, 9_000, 0b1),
            line(30_100.0, 9_100, 0),
        ];
        // The truth: robot time = host time - 10 ms until host 5,000, then the
        // robot stalls for 20 s (no time passes) and runs on from there.
        let clock: Vec<ClockSample> = (0..=300)
            .map(|i| {
                let host_ms = f64::from(i) * 100.0;
                let t = if host_ms < 5_000.0 {
                    host_ms - 10.0
                } else if host_ms < 25_000.0 {
                    4_990.0
                } else {
                    host_ms - 20_010.0
                };
                ClockSample {
                    host_ms,
                    t_ms: t.max(0.0) as u64,
                }
            })
            .collect();
        // An e-stop at host 1,100 = robot 1,090: off at 1,150 is 60 ms later.
        let stop = Fault {
            kind: FaultKind::EStop,
            start_host_ms: 1_100.0,
            end_host_ms: 3_000.0,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: None,
        };
        let f = check(&events, &clock, &[stop], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        assert!((f.e_stop.worst_all_off_ms - 60.0).abs() < 1e-9, "{f:?}");
        // An e-stop at host 28,990 (robot 8,980): the gate that came on at robot
        // 9,000 is after the stop. Interpolating the sparse lines' read times
        // puts the stop and its end at robot ~8,725..8,864, before that gate
        // came on: wrongly clean. The clock catches it.
        let late = Fault {
            start_host_ms: 28_990.0,
            end_host_ms: 29_500.0,
            ..stop
        };
        let f = check(&events, &clock, &[late], &limits());
        assert_eq!(f.violations.len(), 1, "{:?}", f.violations);
        assert!(
            f.violations[0].contains("came on again"),
            "{:?}",
            f.violations
        );
        let f = check(&events, &[], &[late], &limits());
        assert!(
            f.violations.is_empty(),
            "the read times miss it: {:?}",
            f.violations
        );
    }

    #[test]
    fn a_frame_still_under_way_at_the_switch_moves_the_detection_allowance() {
        // Blanked at host 2,000, but the daemon got its last good frame whole at
        // host 2,400: its pose is fresh until 3,400, so a gate on at robot
        // 2,395 (host 3,400) is the daemon acting in time, off by 3,495.
        let events = [ev(0, 0), ev(2_395, 0b1), ev(2_495, 0), ev(5_000, 0)];
        let loss = Fault {
            kind: FaultKind::PoseLoss,
            start_host_ms: 2_000.0,
            end_host_ms: 4_500.0,
            detect_ms: 1_000.0,
            last_frame_host_ms: Some(2_400.0),
            confirmed_host_ms: None,
        };
        let f = check(&events, &[], &[loss], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        // Counted from the switch instead it would be "on again".
        let from_switch = Fault {
            last_frame_host_ms: None,
            ..loss
        };
        let f = check(&events, &[], &[from_switch], &limits());
        assert_eq!(f.violations.len(), 1, "{:?}", f.violations);
        // A last frame before the switch changes nothing.
        let earlier = Fault {
            last_frame_host_ms: Some(1_900.0),
            ..loss
        };
        assert_eq!(
            check(&events, &[], &[earlier], &limits()).violations.len(),
            1
        );
    }
    #[test]
    fn a_mask_landing_within_the_clock_mappings_uncertainty_of_the_confirmation_is_under_way() {
        // The third hour (host 2,987,934 ms): stop sent, its 200 at host
        // 2,987,935.39, which the samples around it (the simulated clock 4.1 ms
        // slow over that 114 ms) put at robot 2,986,285.9. A mask lands at robot
        // 2,986,286 and the all-off at 2,986,288: 0.1 ms "after" the estimate,
        // well inside what the mapping can tell. Under way, not on again.
        let clock = [
            ClockSample {
                host_ms: 2_987_883.659,
                t_ms: 2_986_236,
            },
            ClockSample {
                host_ms: 2_987_997.762,
                t_ms: 2_986_346,
            },
        ];
        let stop = Fault {
            kind: FaultKind::EStop,
            start_host_ms: 2_987_934.282,
            end_host_ms: 2_990_596.796,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: Some(2_987_935.390),
        };
        let events = [
            ev(2_986_000, 0),
            ev(2_986_286, 0b1),
            ev(2_986_288, 0),
            ev(2_989_000, 0),
        ];
        let f = check(&events, &clock, &[stop], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        // Beyond the uncertainty (1 ms + 4.1 ms of slip) it is on again.
        let events = [
            ev(2_986_000, 0),
            ev(2_986_292, 0b1),
            ev(2_986_294, 0),
            ev(2_989_000, 0),
        ];
        let f = check(&events, &clock, &[stop], &limits());
        assert_eq!(f.violations.len(), 1, "{:?}", f.violations);
        assert!(
            f.violations[0].contains("came on again"),
            "{:?}",
            f.violations
        );
    }

    #[test]
    fn a_mask_under_way_at_an_e_stop_lengthens_all_off_but_is_not_on_again() {
        // Stop sent at robot 1,000, confirmed (200) at 1,040. A mask the daemon
        // had sent before it took the stop in lands at 1,010 and is cut at 1,030:
        // all off 30 ms after the stop, nothing "on again".
        let events = [ev(0, 0), ev(1_010, 0b1), ev(1_030, 0), ev(5_000, 0)];
        let stop = Fault {
            kind: FaultKind::EStop,
            start_host_ms: 2_005.0,
            end_host_ms: 4_005.0,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: Some(2_045.0),
        };
        let f = check(&events, &[], &[stop], &limits());
        assert!(f.violations.is_empty(), "{:?}", f.violations);
        assert!((f.e_stop.worst_all_off_ms - 30.0).abs() < 1e-9, "{f:?}");
        // The same gate after the confirmation is on again.
        let events = [ev(0, 0), ev(1_050, 0b1), ev(1_060, 0), ev(5_000, 0)];
        let f = check(&events, &[], &[stop], &limits());
        assert_eq!(f.violations.len(), 1, "{:?}", f.violations);
        assert!(
            f.violations[0].contains("came on again"),
            "{:?}",
            f.violations
        );
        // Without a confirmation time the first one counts as on again too.
        let unconfirmed = Fault {
            confirmed_host_ms: None,
            ..stop
        };
        let events = [ev(0, 0), ev(1_010, 0b1), ev(1_030, 0), ev(5_000, 0)];
        assert_eq!(
            check(&events, &[], &[unconfirmed], &limits())
                .violations
                .len(),
            1
        );
    }
}
