//! The executor's contract: plays one primitive's
//! [`super::Primitive::schedule`] at its times, each command through the safety
//! supervisor, and reports what the robot acknowledged. The decisions are
//! [`ExecutorCore`]'s (sans-IO, `now` passed in; `machine.rs`); its drivers
//! perform them: the daemon's pilot shell
//! (`src/daemon/pilot/flight.rs`, on the link, at real time) and the simulator's
//! runner (`src/sim/runner.rs`, on simulated milliseconds), each over its own
//! [`crate::safety::SafetySupervisor`] held by value. This file holds the types
//! both drivers and the pilot core share: the robot's answer, the decision
//! basis, the settings, the report.
//!
//! - Before the first command it waits until every spring the primitive needs has
//!   cooled for `min_off_ms` (springs used at the end of the previous primitive).
//! - Between commands it wakes every `tick_ms` to let the supervisor cut off on a
//!   fault (stale pose, lost link, e-stop, shutdown): the run then ends all-off.
//! - A cancellation ends the run at its next decision with an all-off.
//! - Whatever happens, the last thing it sends is an all-off.
//!
//! It must not bypass the supervisor (every mask a driver sends is the
//! supervisor's [`crate::safety::Decision`]), and it does no I/O.

use brittlestar_protocol::Mask;
use serde::Serialize;

use crate::safety::{Trip, TripReason};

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
    /// The link refused the mask: the e-stop line was pulled after the
    /// supervisor let it through.
    #[error("refused: the e-stop line is pulled")]
    Estop,
}

/// The frame a planned primitive was decided on: its capture time and the time
/// of the decision. It travels with the launch to the primitive's first mask,
/// where the link times the frame-to-mask latency at its write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecisionBasis {
    pub captured: std::time::Instant,
    pub decided: std::time::Instant,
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
