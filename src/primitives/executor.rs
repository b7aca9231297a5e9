//! The executor: plays one primitive's [`Primitive::schedule`] at its times, each
//! command through the safety supervisor, to a [`MaskSink`] (the link handle in the
//! daemon, a recording sink in tests), and reports what the robot acknowledged.
//!
//! - Before the first command it waits until every spring the primitive needs has
//!   cooled for `min_off_ms` (springs used at the end of the previous primitive).
//! - Between commands it wakes every `tick_ms` to let the supervisor cut off on a
//!   fault (stale pose, lost link, e-stop, shutdown): the run then ends all-off.
//! - Cancellation (a `CancellationToken`) ends the run at once with an all-off.
//! - Whatever happens, the last thing it sends is an all-off.
//!
//! It must not bypass the supervisor: every mask it sends is the supervisor's
//! [`crate::safety::Decision`].

use std::future::Future;
use std::time::Duration;

use brittlestar_protocol::Mask;
use serde::Serialize;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use super::Primitive;
use crate::safety::{Decision, SafetyHandle, SupervisedMask, Trip, TripReason};

/// The robot's answer to one command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SinkAck {
    /// SMAs on after the command (what the robot says its MOSFETs are).
    pub applied: Mask,
    /// SMAs the robot refused to turn on (its own limits).
    pub refused: Mask,
}

/// Why a command could not be delivered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SinkError {
    #[error("the link is down")]
    LinkDown,
    #[error("no acknowledgement within {0} ms")]
    Timeout(u32),
    #[error("the robot rejected the command: {0}")]
    Rejected(String),
}

/// The frame a planned primitive was decided on: its capture time and the time
/// of the decision. It travels with the launch to the primitive's first mask,
/// where the link times the frame-to-mask latency at its write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecisionBasis {
    pub captured: std::time::Instant,
    pub decided: std::time::Instant,
}

/// Where the executor's masks go: the link handle implements it (send a leased
/// mask, return the robot's ack; an idempotent all-off).
pub trait MaskSink: Send {
    /// Exactly the supervised mask on (all others off), each on bit with its
    /// lease. Only the safety supervisor makes a [`SupervisedMask`]. The first
    /// mask of a planned primitive carries the decision's `basis`.
    fn actuate(
        &mut self,
        mask: SupervisedMask,
        basis: Option<DecisionBasis>,
    ) -> impl Future<Output = Result<SinkAck, SinkError>> + Send;

    /// Everything off.
    fn all_off(&mut self) -> impl Future<Output = Result<SinkAck, SinkError>> + Send;
}

/// Executor settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutorConfig {
    /// Longest sleep between two safety checks while a primitive runs.
    pub tick_ms: u32,
    /// Longest cooling wait before a primitive; beyond it the run is refused.
    pub max_cooling_wait_ms: u32,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            tick_ms: 50,
            max_cooling_wait_ms: 5000,
        }
    }
}

/// One command as sent and acknowledged.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SentCommand {
    /// Planned time from the primitive's start, ms.
    pub planned_ms: u32,
    /// Actual time from the primitive's start, ms.
    pub sent_ms: u64,
    /// What the schedule asked for.
    pub requested: Mask,
    /// What the supervisor let out.
    pub sent: Mask,
    pub lease_ms: u32,
    /// The robot's ack (`None`: not delivered).
    pub ack: Option<SinkAck>,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "detail")]
pub enum RunOutcome {
    /// Played to the end.
    Completed,
    /// Stopped on request.
    Cancelled,
    /// Stopped by the supervisor (stale pose, lost link, e-stop, shutdown).
    Faulted(TripReason),
    /// The sink failed (link error).
    SinkFailed(String),
    /// The springs it needs would not cool within `max_cooling_wait_ms`.
    NotCooled,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExecutionReport {
    pub primitive: String,
    /// Start and end on the safety clock (time since its epoch), ms.
    pub started_ms: u64,
    pub ended_ms: u64,
    /// Cooling wait before the first command, ms.
    pub cooling_wait_ms: u64,
    pub commands: Vec<SentCommand>,
    /// Bits the supervisor kept off, with reasons.
    pub trips: Vec<Trip>,
    /// The final all-off was acknowledged.
    pub all_off_acked: bool,
    pub outcome: RunOutcome,
}

impl ExecutionReport {
    /// The masks the robot acknowledged, in order.
    pub fn acked_masks(&self) -> Vec<Mask> {
        self.commands
            .iter()
            .filter_map(|c| c.ack.map(|a| a.applied))
            .collect()
    }
}

/// Plays primitives through the supervisor to a sink.
pub struct Executor<S: MaskSink> {
    sink: S,
    safety: SafetyHandle,
    config: ExecutorConfig,
}

fn fault_of(d: &Decision) -> Option<TripReason> {
    d.trips.iter().map(|t| t.reason).find(|r| {
        matches!(
            r,
            TripReason::StalePose | TripReason::LinkLost | TripReason::EStop | TripReason::Shutdown
        )
    })
}

impl<S: MaskSink> Executor<S> {
    pub fn new(sink: S, safety: SafetyHandle, config: ExecutorConfig) -> Self {
        Self {
            sink,
            safety,
            config,
        }
    }

    pub fn sink(&self) -> &S {
        &self.sink
    }

    pub fn into_sink(self) -> S {
        self.sink
    }

    /// Plays `primitive`. Always ends with an all-off (acknowledged if the link
    /// allows); the report says how it ended.
    pub async fn run(
        &mut self,
        primitive: &Primitive,
        cancel: &CancellationToken,
    ) -> ExecutionReport {
        self.run_decided(primitive, cancel, None).await
    }

    /// [`Self::run`] for a planned primitive: its first mask carries `basis`.
    pub async fn run_decided(
        &mut self,
        primitive: &Primitive,
        cancel: &CancellationToken,
        mut basis: Option<DecisionBasis>,
    ) -> ExecutionReport {
        let schedule = primitive.schedule();
        let needs = primitive.first_on();
        let mut report = ExecutionReport {
            primitive: primitive.name.clone(),
            started_ms: self.safety.now().as_millis() as u64,
            ended_ms: 0,
            cooling_wait_ms: 0,
            commands: Vec::with_capacity(schedule.len()),
            trips: Vec::new(),
            all_off_acked: false,
            outcome: RunOutcome::Completed,
        };
        let wait = self.safety.cooling_wait(&needs);
        if wait > Duration::from_millis(self.config.max_cooling_wait_ms as u64) {
            report.outcome = RunOutcome::NotCooled;
            return self.finish(report).await;
        }
        if !wait.is_zero() {
            tracing::debug!(primitive = %primitive.name, wait_ms = wait.as_millis() as u64, "waiting for springs to cool");
            tokio::select! {
                _ = cancel.cancelled() => {
                    report.outcome = RunOutcome::Cancelled;
                    return self.finish(report).await;
                }
                _ = tokio::time::sleep(wait) => {}
            }
        }
        report.cooling_wait_ms = wait.as_millis() as u64;
        let start = Instant::now();
        report.started_ms = self.safety.now().as_millis() as u64;
        let tick = Duration::from_millis(self.config.tick_ms.max(1) as u64);
        for cmd in &schedule {
            let due = start + Duration::from_millis(cmd.t_ms as u64);
            // Sleep until due, checking the supervisor every tick.
            loop {
                let now = Instant::now();
                if now >= due {
                    break;
                }
                let wake = due.min(now + tick);
                tokio::select! {
                    _ = cancel.cancelled() => {
                        report.outcome = RunOutcome::Cancelled;
                        return self.finish(report).await;
                    }
                    _ = tokio::time::sleep_until(wake) => {}
                }
                if let Some(d) = self.safety.tick() {
                    report.trips.extend(d.trips.iter().copied());
                }
                if let Some(reason) = self.safety.active_fault() {
                    report.outcome = RunOutcome::Faulted(reason);
                    return self.finish(report).await;
                }
            }
            if cancel.is_cancelled() {
                report.outcome = RunOutcome::Cancelled;
                return self.finish(report).await;
            }
            let d = self.safety.filter(cmd.mask, cmd.lease_ms);
            report.trips.extend(d.trips.iter().copied());
            if let Some(reason) = fault_of(&d) {
                report.outcome = RunOutcome::Faulted(reason);
                return self.finish(report).await;
            }
            let sent_ms = start.elapsed().as_millis() as u64;
            let result = if d.is_all_off() {
                self.sink.all_off().await
            } else {
                self.sink.actuate(d.supervised(), basis.take()).await
            };
            match result {
                Ok(ack) => {
                    self.safety.link_heard();
                    if !ack.applied.is_subset(d.mask()) {
                        tracing::error!(sent = %d.mask(), applied = %ack.applied, "robot has springs on that were not commanded");
                    }
                    report.commands.push(SentCommand {
                        planned_ms: cmd.t_ms,
                        sent_ms,
                        requested: cmd.mask,
                        sent: d.mask(),
                        lease_ms: d.lease_ms(),
                        ack: Some(ack),
                    });
                    if !ack.applied.is_subset(d.mask()) {
                        report.outcome =
                            RunOutcome::SinkFailed("robot applied bits that were not sent".into());
                        return self.finish(report).await;
                    }
                }
                Err(e) => {
                    report.commands.push(SentCommand {
                        planned_ms: cmd.t_ms,
                        sent_ms,
                        requested: cmd.mask,
                        sent: d.mask(),
                        lease_ms: d.lease_ms(),
                        ack: None,
                    });
                    report.outcome = RunOutcome::SinkFailed(e.to_string());
                    return self.finish(report).await;
                }
            }
        }
        self.finish(report).await
    }

    /// The closing all-off: on the books and to the sink.
    async fn finish(&mut self, mut report: ExecutionReport) -> ExecutionReport {
        let _ = self.safety.filter(Mask::EMPTY, 0);
        match self.sink.all_off().await {
            Ok(ack) => {
                report.all_off_acked = ack.applied.is_empty();
                if !report.all_off_acked {
                    tracing::error!(applied = %ack.applied, "all-off acknowledged with springs still on");
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "all-off not acknowledged; the robot's lease and watchdog turn it off");
            }
        }
        report.ended_ms = self.safety.now().as_millis() as u64;
        report
    }
}

/// A sink for tests and dry runs: records every command with its time and acks
/// with exactly what was sent (optionally failing after `fail_after` commands).
#[derive(Debug, Default, Clone)]
pub struct RecordingSink {
    /// (time since the sink was created, mask, lease), all-off as an empty mask.
    pub sent: Vec<(Duration, Mask, u32)>,
    pub fail_after: Option<usize>,
    epoch: Option<Instant>,
}

impl RecordingSink {
    pub fn new() -> Self {
        Self {
            sent: Vec::new(),
            fail_after: None,
            epoch: Some(Instant::now()),
        }
    }

    fn record(&mut self, mask: Mask, lease: u32) -> Result<SinkAck, SinkError> {
        if self.fail_after.is_some_and(|n| self.sent.len() >= n) {
            return Err(SinkError::LinkDown);
        }
        let epoch = *self.epoch.get_or_insert_with(Instant::now);
        self.sent.push((epoch.elapsed(), mask, lease));
        Ok(SinkAck {
            applied: mask,
            refused: Mask::EMPTY,
        })
    }
}

impl MaskSink for RecordingSink {
    fn actuate(
        &mut self,
        mask: SupervisedMask,
        _basis: Option<DecisionBasis>,
    ) -> impl Future<Output = Result<SinkAck, SinkError>> + Send {
        let r = self.record(mask.mask(), mask.lease_ms());
        async move { r }
    }

    fn all_off(&mut self) -> impl Future<Output = Result<SinkAck, SinkError>> + Send {
        let r = self.record(Mask::EMPTY, 0);
        async move { r }
    }
}
