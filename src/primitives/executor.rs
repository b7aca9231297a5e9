//! The executor: plays one primitive's [`Primitive::schedule`] at its times, each
//! command through the safety supervisor, to a [`MaskSink`] (the link handle in the
//! daemon, a recording sink in tests), and reports what the robot acknowledged.
//! The decisions are [`ExecutorCore`]'s (sans-IO, `now` passed in; `machine.rs`);
//! [`Executor`] is its async shell on tokio's clock, and the simulator's runner
//! drives the same core on simulated milliseconds. [`Player`] plays one
//! primitive at a time on a task of its own (the daemon's pilot launches
//! through it).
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
use crate::safety::{SafetyHandle, SupervisedMask, Trip, TripReason};

mod machine;
pub use machine::{ExecutorCore, Next, Outgoing};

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

/// Plays primitives through the supervisor to a sink: the async shell over
/// [`ExecutorCore`], which decides; this performs (sends to the sink, sleeps on
/// tokio's clock, watches the cancellation token).
pub struct Executor<S: MaskSink> {
    sink: S,
    safety: SafetyHandle,
    config: ExecutorConfig,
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
        basis: Option<DecisionBasis>,
    ) -> ExecutionReport {
        let config = self.config;
        let mut core = ExecutorCore::new(primitive, config, self.safety.now(), basis);
        loop {
            if cancel.is_cancelled() {
                core.cancel();
            }
            match self.safety.with(|s, now| core.poll(s, now)) {
                Next::Send(out) => {
                    let result = match out {
                        Outgoing::Actuate { mask, basis } => self.sink.actuate(mask, basis).await,
                        Outgoing::AllOff => self.sink.all_off().await,
                    };
                    self.safety.with(|s, now| core.on_sent(s, now, result));
                }
                Next::WaitUntil(t) => {
                    tokio::select! {
                        _ = cancel.cancelled() => core.cancel(),
                        _ = tokio::time::sleep_until(self.safety.instant_at(t)) => {}
                    }
                }
                Next::Done => return core.into_report(),
            }
        }
    }
}

/// The executor's task for the primitive in flight.
struct InFlight<S: MaskSink> {
    task: tokio::task::JoinHandle<(Executor<S>, ExecutionReport)>,
    cancel: CancellationToken,
    /// Keeps library reloads out while the primitive runs.
    _guard: Option<super::validate::RunGuard>,
}

/// The executor, idle or playing one primitive on a task of its own (the
/// daemon's pilot launches through it): a launch takes the executor onto the
/// task with its cancellation token; the task gives it back with its report.
pub struct Player<S: MaskSink> {
    idle: Option<Executor<S>>,
    flying: Option<InFlight<S>>,
}

/// Why a launch did not start: a primitive is already in flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Busy;

impl<S: MaskSink + Send + Sync + 'static> Player<S> {
    pub fn new(executor: Executor<S>) -> Self {
        Self {
            idle: Some(executor),
            flying: None,
        }
    }

    /// Plays `primitive` (its first mask with `basis`) on a task of its own,
    /// cancelled by `cancel` (or by [`Player::abort`]); `guard` is held until
    /// it ends.
    pub fn launch(
        &mut self,
        primitive: Primitive,
        basis: Option<DecisionBasis>,
        cancel: CancellationToken,
        guard: Option<super::validate::RunGuard>,
    ) -> Result<(), Busy> {
        let mut exec = self.idle.take().ok_or(Busy)?;
        let c = cancel.clone();
        let task = tokio::spawn(async move {
            let report = exec.run_decided(&primitive, &c, basis).await;
            (exec, report)
        });
        self.flying = Some(InFlight {
            task,
            cancel,
            _guard: guard,
        });
        Ok(())
    }

    /// Cancels the primitive in flight: the executor ends it with an
    /// acknowledged all-off.
    pub fn abort(&self) {
        if let Some(f) = &self.flying {
            f.cancel.cancel();
        }
    }

    /// The report of the primitive in flight when it ends (pending while
    /// nothing flies); the executor is idle again after it. An `Err` is the
    /// executor's task failing (a panic): the executor is gone with it.
    pub async fn ended(&mut self) -> Result<ExecutionReport, tokio::task::JoinError> {
        let Some(f) = self.flying.as_mut() else {
            return std::future::pending().await;
        };
        let r = (&mut f.task).await;
        self.flying = None;
        r.map(|(exec, report)| {
            self.idle = Some(exec);
            report
        })
    }

    /// At shutdown: cancels the primitive in flight and gives its task
    /// `within` to send its closing all-off.
    pub async fn stop(&mut self, within: std::time::Duration) {
        if let Some(f) = self.flying.take() {
            f.cancel.cancel();
            let _ = tokio::time::timeout(within, f.task).await;
        }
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
