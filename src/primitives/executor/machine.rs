//! The executor's decisions as a sans-IO state machine: [`ExecutorCore`] plays one
//! primitive's schedule on a clock it is given (`now`, time since the safety
//! supervisor's epoch) and says what to do next ([`Next`]): send this mask, wait
//! until this time, or done. The daemon's async [`super::Executor`] and the
//! simulator's [`crate::sim::runner::SimRunner`] both drive it, so the bench plays
//! a primitive with exactly the daemon's rules:
//!
//! - before the first command it waits until every spring the primitive needs has
//!   cooled (`min_off_ms`), and refuses the run when that is beyond
//!   `max_cooling_wait_ms`;
//! - between commands it asks to be woken at least every `tick_ms`, and on each
//!   wake lets the supervisor cut off on a fault (stale pose, lost link, e-stop,
//!   shutdown);
//! - a cancellation ([`ExecutorCore::cancel`]) ends the run at its next decision;
//! - whatever happens, the last thing it asks to send is an all-off.
//!
//! It owns no clock and no I/O: it must not read a clock, sleep or touch a sink,
//! and every mask it asks to send is the supervisor's ([`SafetySupervisor::filter`]).

use std::time::Duration;

use brittlestar_protocol::Mask;

use super::{
    DecisionBasis, ExecutionReport, ExecutorConfig, RunOutcome, SentCommand, SinkAck, SinkError,
};
use crate::primitives::{Command, Primitive};
use crate::safety::{Decision, SafetySupervisor, SupervisedMask, TripReason};

/// What to send to the sink.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outgoing {
    /// Exactly this supervised mask on; the first of a planned primitive carries
    /// the decision's basis.
    Actuate {
        mask: SupervisedMask,
        basis: Option<DecisionBasis>,
    },
    /// Everything off.
    AllOff,
}

/// What the driver does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Send this now, then report the sink's answer with [`ExecutorCore::on_sent`].
    Send(Outgoing),
    /// Poll again at this time (since the supervisor's epoch), or earlier on a
    /// cancellation.
    WaitUntil(Duration),
    /// The run ended (its closing all-off answered): [`ExecutorCore::into_report`].
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Not polled yet: the cooling wait is decided at the first poll.
    Start,
    /// Waiting for the springs to cool until `until`; `wait` goes in the report.
    Cooling {
        until: Duration,
        wait: Duration,
    },
    /// Playing: `next` is the next command; `waited` says the last poll asked for
    /// a wake (so this poll is a tick: the supervisor gets its say first).
    Running {
        next: usize,
        waited: bool,
    },
    /// Command `index` was handed out as `out` (the supervisor let out `sent`
    /// with `lease_ms`); its answer is awaited.
    Sent {
        index: usize,
        sent_ms: u64,
        sent: Mask,
        lease_ms: u32,
        out: Outgoing,
    },
    /// The closing all-off was handed out; its answer is awaited.
    Closing,
    Done,
}

/// One primitive's run, decided on the time it is given. See the module docs.
#[derive(Debug, Clone)]
pub struct ExecutorCore {
    config: ExecutorConfig,
    schedule: Vec<Command>,
    needs: Vec<(usize, Duration)>,
    basis: Option<DecisionBasis>,
    /// The first command's time (after the cooling wait).
    start: Duration,
    cancelled: bool,
    phase: Phase,
    report: ExecutionReport,
}

/// The trip reasons that end a run (everything else is a clip).
fn fault_of(d: &Decision) -> Option<TripReason> {
    d.trips.iter().map(|t| t.reason).find(|r| {
        matches!(
            r,
            TripReason::StalePose | TripReason::LinkLost | TripReason::EStop | TripReason::Shutdown
        )
    })
}

fn ms(d: Duration) -> u64 {
    d.as_millis() as u64
}

impl ExecutorCore {
    /// A run of `primitive` asked for at `now`; its first mask carries `basis`.
    pub fn new(
        primitive: &Primitive,
        config: ExecutorConfig,
        now: Duration,
        basis: Option<DecisionBasis>,
    ) -> Self {
        let schedule = primitive.schedule();
        let report = ExecutionReport {
            primitive: primitive.name.clone(),
            started_ms: ms(now),
            ended_ms: 0,
            cooling_wait_ms: 0,
            commands: Vec::with_capacity(schedule.len()),
            trips: Vec::new(),
            all_off_acked: false,
            outcome: RunOutcome::Completed,
        };
        Self {
            config,
            schedule,
            needs: primitive.first_on(),
            basis,
            start: now,
            cancelled: false,
            phase: Phase::Start,
            report,
        }
    }

    /// Asks the run to stop: it ends all-off at its next decision (at once when it
    /// waits; after the answer when a command is out; not once the last command
    /// was sent or the closing all-off is out).
    pub fn cancel(&mut self) {
        self.cancelled = true;
    }

    /// The report so far (complete once [`Next::Done`]).
    pub fn report(&self) -> &ExecutionReport {
        &self.report
    }

    /// The report of the ended run.
    pub fn into_report(self) -> ExecutionReport {
        self.report
    }

    /// What to do at `now`.
    pub fn poll(&mut self, sup: &mut SafetySupervisor, now: Duration) -> Next {
        loop {
            match self.phase {
                Phase::Start => {
                    let wait = sup.cooling_wait(now, &self.needs);
                    if wait > Duration::from_millis(u64::from(self.config.max_cooling_wait_ms)) {
                        return self.finish(sup, now, RunOutcome::NotCooled);
                    }
                    if wait.is_zero() {
                        self.begin(now, wait);
                    } else {
                        tracing::debug!(primitive = %self.report.primitive, wait_ms = ms(wait), "waiting for springs to cool");
                        self.phase = Phase::Cooling {
                            until: now + wait,
                            wait,
                        };
                    }
                }
                Phase::Cooling { until, wait } => {
                    if self.cancelled {
                        return self.finish(sup, now, RunOutcome::Cancelled);
                    }
                    if now < until {
                        return Next::WaitUntil(until);
                    }
                    self.begin(now, wait);
                }
                Phase::Running { next, waited } => {
                    let Some(cmd) = self.schedule.get(next).copied() else {
                        return self.finish(sup, now, RunOutcome::Completed);
                    };
                    if self.cancelled {
                        return self.finish(sup, now, RunOutcome::Cancelled);
                    }
                    if waited {
                        if let Some(d) = sup.tick(now) {
                            self.report.trips.extend(d.trips.iter().copied());
                        }
                        if let Some(reason) = sup.active_fault(now) {
                            return self.finish(sup, now, RunOutcome::Faulted(reason));
                        }
                    }
                    let due = self.start + Duration::from_millis(u64::from(cmd.t_ms));
                    if now < due {
                        let tick = Duration::from_millis(u64::from(self.config.tick_ms.max(1)));
                        self.phase = Phase::Running { next, waited: true };
                        return Next::WaitUntil(due.min(now + tick));
                    }
                    let d = sup.filter(now, cmd.mask, cmd.lease_ms);
                    self.report.trips.extend(d.trips.iter().copied());
                    if let Some(reason) = fault_of(&d) {
                        return self.finish(sup, now, RunOutcome::Faulted(reason));
                    }
                    let out = if d.is_all_off() {
                        Outgoing::AllOff
                    } else {
                        Outgoing::Actuate {
                            mask: d.supervised(),
                            basis: self.basis.take(),
                        }
                    };
                    self.phase = Phase::Sent {
                        index: next,
                        sent_ms: ms(now.saturating_sub(self.start)),
                        sent: d.mask(),
                        lease_ms: d.lease_ms(),
                        out,
                    };
                    return Next::Send(out);
                }
                // Unanswered: the same send again (the driver has not made it).
                Phase::Sent { out, .. } => return Next::Send(out),
                Phase::Closing => return Next::Send(Outgoing::AllOff),
                Phase::Done => return Next::Done,
            }
        }
    }

    /// The sink's answer, at `now`, to the last [`Next::Send`].
    pub fn on_sent(
        &mut self,
        sup: &mut SafetySupervisor,
        now: Duration,
        result: Result<SinkAck, SinkError>,
    ) {
        match self.phase {
            Phase::Sent {
                index,
                sent_ms,
                sent,
                lease_ms,
                ..
            } => {
                let Some(cmd) = self.schedule.get(index).copied() else {
                    return;
                };
                let ack = result.as_ref().ok().copied();
                self.report.commands.push(SentCommand {
                    planned_ms: cmd.t_ms,
                    sent_ms,
                    requested: cmd.mask,
                    sent,
                    lease_ms,
                    ack,
                });
                match result {
                    Ok(ack) => {
                        sup.link_heard(now);
                        if ack.applied.is_subset(sent) {
                            self.phase = Phase::Running {
                                next: index + 1,
                                waited: false,
                            };
                        } else {
                            tracing::error!(sent = %sent, applied = %ack.applied, "robot has springs on that were not commanded");
                            self.close(
                                sup,
                                now,
                                RunOutcome::SinkFailed(
                                    "robot applied bits that were not sent".into(),
                                ),
                            );
                        }
                    }
                    // The e-stop came between the supervisor and the link: it
                    // latches here too, and the run ends as an e-stop's does.
                    Err(SinkError::Estop) => {
                        sup.estop(now);
                        self.close(sup, now, RunOutcome::Faulted(TripReason::EStop));
                    }
                    Err(e) => {
                        self.close(sup, now, RunOutcome::SinkFailed(e.to_string()));
                    }
                }
            }
            Phase::Closing => {
                match result {
                    Ok(ack) => {
                        self.report.all_off_acked = ack.applied.is_empty();
                        if !self.report.all_off_acked {
                            tracing::error!(applied = %ack.applied, "all-off acknowledged with springs still on");
                        }
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "all-off not acknowledged; the robot's lease and watchdog turn it off");
                    }
                }
                self.report.ended_ms = ms(now);
                self.phase = Phase::Done;
            }
            Phase::Start | Phase::Cooling { .. } | Phase::Running { .. } | Phase::Done => {}
        }
    }

    /// The first command goes out from `now`, after a cooling wait of `wait`.
    fn begin(&mut self, now: Duration, wait: Duration) {
        self.report.cooling_wait_ms = ms(wait);
        self.start = now;
        self.report.started_ms = ms(now);
        self.phase = Phase::Running {
            next: 0,
            waited: false,
        };
    }

    /// Ends the run with `outcome`: the all-off on the supervisor's books, then to
    /// the sink.
    fn close(&mut self, sup: &mut SafetySupervisor, now: Duration, outcome: RunOutcome) {
        self.report.outcome = outcome;
        // Everything off on the books; what goes to the sink is the all-off below.
        let _books: Decision = sup.filter(now, Mask::EMPTY, 0);
        self.phase = Phase::Closing;
    }

    /// [`Self::close`], and the all-off to send.
    fn finish(&mut self, sup: &mut SafetySupervisor, now: Duration, outcome: RunOutcome) -> Next {
        self.close(sup, now, outcome);
        Next::Send(Outgoing::AllOff)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::primitives::PrimitiveLibrary;
    use crate::safety::SafetyConfig;

    fn library() -> PrimitiveLibrary {
        PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml"))
            .expect("config/primitives.toml loads")
    }

    fn t(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }

    fn live(config: SafetyConfig) -> SafetySupervisor {
        let mut s = SafetySupervisor::new(config);
        s.pose_seen(t(0));
        s.link_heard(t(0));
        s
    }

    fn ack(out: Outgoing) -> Result<SinkAck, SinkError> {
        let applied = match out {
            Outgoing::Actuate { mask, .. } => mask.mask(),
            Outgoing::AllOff => Mask::EMPTY,
        };
        Ok(SinkAck {
            applied,
            refused: Mask::EMPTY,
        })
    }

    /// One run on a fake clock: what was sent when, every wake asked for.
    #[derive(Debug, Default)]
    struct Trace {
        sends: Vec<(Duration, Outgoing)>,
        wakes: Vec<(Duration, Duration)>,
    }

    /// Drives `core` from `now` to its end: a camera and link alive at every poll
    /// unless `live` says otherwise, `before` runs before each poll (faults,
    /// cancellations), `sink` answers each send. The clock jumps to each wake.
    fn drive(
        core: &mut ExecutorCore,
        sup: &mut SafetySupervisor,
        mut now: Duration,
        live: impl Fn(Duration) -> bool,
        mut before: impl FnMut(&mut ExecutorCore, &mut SafetySupervisor, Duration),
        mut sink: impl FnMut(Outgoing) -> Result<SinkAck, SinkError>,
    ) -> (Trace, Duration) {
        let mut trace = Trace::default();
        for _ in 0..10_000 {
            if live(now) {
                sup.pose_seen(now);
                sup.link_heard(now);
            }
            before(core, sup, now);
            match core.poll(sup, now) {
                Next::Send(out) => {
                    trace.sends.push((now, out));
                    core.on_sent(sup, now, sink(out));
                }
                Next::WaitUntil(at) => {
                    assert!(at > now, "a wait into the past: {at:?} at {now:?}");
                    trace.wakes.push((now, at));
                    now = at;
                }
                Next::Done => return (trace, now),
            }
        }
        panic!("the run did not end: {:?}", core.report());
    }

    /// `lead4` played to its end, camera and link alive, each send answered
    /// by `answer(n, out)` (`n` counts the sends from 1).
    fn play_answering(
        mut answer: impl FnMut(usize, Outgoing) -> Result<SinkAck, SinkError>,
    ) -> (Trace, ExecutorCore, SafetySupervisor) {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(&lib.primitives[4], ExecutorConfig::default(), t(0), None);
        let mut n = 0;
        let (trace, _) = drive(&mut core, &mut sup, t(0), always, nothing, |out| {
            n += 1;
            answer(n, out)
        });
        (trace, core, sup)
    }

    fn always(_: Duration) -> bool {
        true
    }

    fn nothing(_: &mut ExecutorCore, _: &mut SafetySupervisor, _: Duration) {}

    #[test]
    fn plays_the_schedule_at_its_times_waking_every_tick_and_ends_all_off() {
        let lib = library();
        let p = &lib.primitives[0];
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(p, ExecutorConfig::default(), t(0), None);
        let (trace, end) = drive(&mut core, &mut sup, t(0), always, nothing, ack);
        let report = core.into_report();
        assert_eq!(report.outcome, RunOutcome::Completed);
        let schedule = p.schedule();
        assert_eq!(trace.sends.len(), schedule.len() + 1);
        for (cmd, (at, _)) in schedule.iter().zip(&trace.sends) {
            assert_eq!(*at, t(u64::from(cmd.t_ms)));
        }
        assert_eq!(trace.sends.last().map(|s| s.1), Some(Outgoing::AllOff));
        for (from, to) in &trace.wakes {
            assert!(
                *to - *from <= t(50),
                "a wake beyond one tick: {from:?} -> {to:?}"
            );
        }
        assert_eq!(report.commands.len(), schedule.len());
        for c in &report.commands {
            assert_eq!(c.sent_ms, u64::from(c.planned_ms));
            assert_eq!(c.sent, c.requested);
        }
        assert_eq!((report.started_ms, report.cooling_wait_ms), (0, 0));
        assert_eq!(report.ended_ms, u64::from(p.active_ms()));
        assert_eq!(end, t(u64::from(p.active_ms())));
        assert!(report.all_off_acked && report.trips.is_empty());
        assert!(sup.status(end).on_mask.is_empty());
    }

    #[test]
    fn the_first_mask_carries_the_decision_basis_and_only_it() {
        let lib = library();
        let basis = DecisionBasis {
            captured: std::time::Instant::now(),
            decided: std::time::Instant::now(),
        };
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(
            &lib.primitives[0],
            ExecutorConfig::default(),
            t(0),
            Some(basis),
        );
        let (trace, _) = drive(&mut core, &mut sup, t(0), always, nothing, ack);
        let bases: Vec<_> = trace
            .sends
            .iter()
            .filter_map(|(_, o)| match o {
                Outgoing::Actuate { basis, .. } => Some(*basis),
                Outgoing::AllOff => None,
            })
            .collect();
        assert_eq!(bases.first(), Some(&Some(basis)));
        assert!(bases[1..].iter().all(Option::is_none), "{bases:?}");
    }

    #[test]
    fn waits_for_the_springs_to_cool_before_the_first_command() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        // lead2 ends with limb1.ccw sweeping back; lead0 starts with it sweeping fore.
        let mut first =
            ExecutorCore::new(&lib.primitives[2], ExecutorConfig::default(), t(0), None);
        let (_, end) = drive(&mut first, &mut sup, t(0), always, nothing, ack);
        let mut second =
            ExecutorCore::new(&lib.primitives[0], ExecutorConfig::default(), end, None);
        let Next::WaitUntil(until) = second.poll(&mut sup, end) else {
            panic!("no cooling wait: {:?}", second.report());
        };
        let wait = until - end;
        assert!(wait > Duration::ZERO && wait <= t(600), "{wait:?}");
        // Nothing goes out before the springs cooled.
        assert!(matches!(second.poll(&mut sup, until - t(1)), Next::WaitUntil(u) if u == until));
        let (trace, _) = drive(&mut second, &mut sup, until, always, nothing, ack);
        assert_eq!(trace.sends[0].0, until);
        let report = second.into_report();
        assert_eq!(report.outcome, RunOutcome::Completed);
        assert_eq!(report.cooling_wait_ms, wait.as_millis() as u64);
        assert_eq!(report.started_ms, until.as_millis() as u64);
        assert!(
            report.trips.is_empty(),
            "the wait avoided every clip: {:?}",
            report.trips
        );
    }

    #[test]
    fn a_cooling_wait_beyond_the_limit_refuses_the_run_all_off() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut first =
            ExecutorCore::new(&lib.primitives[2], ExecutorConfig::default(), t(0), None);
        let (_, end) = drive(&mut first, &mut sup, t(0), always, nothing, ack);
        let strict = ExecutorConfig {
            max_cooling_wait_ms: 0,
            ..ExecutorConfig::default()
        };
        let mut second = ExecutorCore::new(&lib.primitives[0], strict, end, None);
        let (trace, _) = drive(&mut second, &mut sup, end, always, nothing, ack);
        assert_eq!(trace.sends, vec![(end, Outgoing::AllOff)]);
        let report = second.into_report();
        assert_eq!(report.outcome, RunOutcome::NotCooled);
        assert!(report.commands.is_empty() && report.all_off_acked);
    }

    #[test]
    fn an_estop_during_a_wait_cuts_off_at_the_next_tick() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(&lib.primitives[1], ExecutorConfig::default(), t(0), None);
        let estop_at = t(1234);
        let mut done = false;
        let (trace, end) = drive(
            &mut core,
            &mut sup,
            t(0),
            always,
            |_, sup, now| {
                if now >= estop_at && !done {
                    sup.estop(estop_at);
                    done = true;
                }
            },
            ack,
        );
        assert_eq!(trace.sends.last().map(|s| s.1), Some(Outgoing::AllOff));
        assert!(end >= estop_at && end <= estop_at + t(50), "{end:?}");
        assert!(trace
            .sends
            .iter()
            .all(|(at, o)| *at < estop_at || *o == Outgoing::AllOff));
        let report = core.into_report();
        assert_eq!(report.outcome, RunOutcome::Faulted(TripReason::EStop));
        assert!(sup.status(end).on_mask.is_empty());
        // Latched: the next run (after its cooling wait) turns nothing on.
        let mut again = ExecutorCore::new(&lib.primitives[1], ExecutorConfig::default(), end, None);
        let (trace, _) = drive(&mut again, &mut sup, end, always, nothing, ack);
        assert_eq!(trace.sends.len(), 1, "{:?}", trace.sends);
        assert_eq!(trace.sends[0].1, Outgoing::AllOff);
        assert_eq!(
            again.report().outcome,
            RunOutcome::Faulted(TripReason::EStop)
        );
    }

    #[test]
    fn a_stale_pose_cuts_off_within_the_timeout_and_a_tick() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(&lib.primitives[3], ExecutorConfig::default(), t(0), None);
        // The camera (and with it the link keep-alive) stops at 300 ms.
        let (trace, end) = drive(&mut core, &mut sup, t(0), |now| now <= t(300), nothing, ack);
        assert_eq!(trace.sends.last().map(|s| s.1), Some(Outgoing::AllOff));
        // The last pose at most 300 ms, timeout 1000 ms, one 50 ms tick.
        assert!(end > t(1000) && end <= t(300 + 1000 + 50), "{end:?}");
        assert!(
            matches!(core.report().outcome, RunOutcome::Faulted(_)),
            "{:?}",
            core.report()
        );
        assert!(sup.status(end).on_mask.is_empty());
    }

    #[test]
    fn a_cancellation_during_a_wait_ends_at_once_all_off() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(&lib.primitives[0], ExecutorConfig::default(), t(0), None);
        assert!(matches!(
            core.poll(&mut sup, t(0)),
            Next::Send(Outgoing::Actuate { .. })
        ));
        core.on_sent(&mut sup, t(0), ack(Outgoing::AllOff));
        let Next::WaitUntil(_) = core.poll(&mut sup, t(0)) else {
            panic!("expected a wait: {:?}", core.report());
        };
        // Woken early by the cancellation, between two ticks.
        core.cancel();
        assert_eq!(core.poll(&mut sup, t(17)), Next::Send(Outgoing::AllOff));
        core.on_sent(&mut sup, t(17), ack(Outgoing::AllOff));
        assert_eq!(core.poll(&mut sup, t(17)), Next::Done);
        let report = core.into_report();
        assert_eq!(report.outcome, RunOutcome::Cancelled);
        assert_eq!((report.ended_ms, report.all_off_acked), (17, true));
        assert!(sup.status(t(17)).on_mask.is_empty());
    }

    #[test]
    fn a_cancellation_while_a_command_is_out_ends_after_its_answer() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(&lib.primitives[0], ExecutorConfig::default(), t(0), None);
        let Next::Send(first) = core.poll(&mut sup, t(0)) else {
            panic!("expected the first command");
        };
        core.cancel();
        // Unanswered, the core repeats what is owed instead of deciding anew.
        assert_eq!(core.poll(&mut sup, t(0)), Next::Send(first));
        core.on_sent(&mut sup, t(1), ack(first));
        assert_eq!(core.poll(&mut sup, t(1)), Next::Send(Outgoing::AllOff));
        assert_eq!(core.report().commands.len(), 1);
        assert_eq!(core.report().outcome, RunOutcome::Cancelled);
    }

    /// The link refused a mask because the e-stop line was pulled after the
    /// supervisor let it through: the supervisor latches too, and the run ends
    /// as an e-stop's, all-off.
    #[test]
    fn a_mask_the_link_refuses_for_the_estop_ends_the_run_as_an_estop() {
        let (trace, core, sup) = play_answering(|n, out| {
            if n == 2 {
                Err(SinkError::Estop)
            } else {
                ack(out)
            }
        });
        assert_eq!(trace.sends.len(), 3, "one acked, one refused, the all-off");
        assert_eq!(trace.sends.last().map(|s| s.1), Some(Outgoing::AllOff));
        assert_eq!(
            core.report().outcome,
            RunOutcome::Faulted(TripReason::EStop)
        );
        assert!(sup.is_estopped(), "the supervisor latched on the refusal");
    }

    #[test]
    fn a_sink_error_ends_the_run_all_off() {
        let (trace, core, sup) = play_answering(|n, out| {
            if n > 2 {
                Err(SinkError::LinkDown)
            } else {
                ack(out)
            }
        });
        assert_eq!(trace.sends.len(), 4, "two acked, one failed, the all-off");
        assert_eq!(trace.sends.last().map(|s| s.1), Some(Outgoing::AllOff));
        let report = core.into_report();
        assert_eq!(
            report.outcome,
            RunOutcome::SinkFailed(SinkError::LinkDown.to_string())
        );
        assert_eq!(report.commands.len(), 3);
        assert!(report.commands[2].ack.is_none());
        assert!(!report.all_off_acked, "the all-off failed too");
        assert!(sup.status(t(10_000)).on_mask.is_empty());
    }

    #[test]
    fn a_robot_that_applies_more_than_was_sent_ends_the_run() {
        let lib = library();
        let mut sup = live(SafetyConfig::default());
        let mut core = ExecutorCore::new(&lib.primitives[0], ExecutorConfig::default(), t(0), None);
        let (trace, _) = drive(
            &mut core,
            &mut sup,
            t(0),
            always,
            nothing,
            |out| match out {
                Outgoing::Actuate { .. } => Ok(SinkAck {
                    applied: Mask::ALL,
                    refused: Mask::EMPTY,
                }),
                Outgoing::AllOff => ack(out),
            },
        );
        assert_eq!(trace.sends.len(), 2);
        let report = core.into_report();
        assert!(
            matches!(report.outcome, RunOutcome::SinkFailed(_)),
            "{report:?}"
        );
        assert_eq!(report.commands[0].ack.map(|a| a.applied), Some(Mask::ALL));
    }

    #[test]
    fn a_supervisor_clip_goes_out_clipped_and_into_the_report() {
        let lib = library();
        let mut sup = live(SafetyConfig {
            max_simultaneous: 4,
            ..SafetyConfig::default()
        });
        let mut core = ExecutorCore::new(&lib.primitives[1], ExecutorConfig::default(), t(0), None);
        let (trace, _) = drive(&mut core, &mut sup, t(0), always, nothing, ack);
        let report = core.into_report();
        assert_eq!(report.outcome, RunOutcome::Completed);
        let clipped: Vec<_> = report
            .commands
            .iter()
            .filter(|c| c.sent != c.requested)
            .collect();
        assert!(!clipped.is_empty(), "the gait has 8 on at once");
        assert!(clipped
            .iter()
            .all(|c| c.sent.is_subset(c.requested) && c.sent.count() <= 4));
        assert!(!report.trips.is_empty());
        for (c, (_, out)) in report.commands.iter().zip(&trace.sends) {
            let sent = match out {
                Outgoing::Actuate { mask, .. } => mask.mask(),
                Outgoing::AllOff => Mask::EMPTY,
            };
            assert_eq!(sent, c.sent);
        }
    }
}
