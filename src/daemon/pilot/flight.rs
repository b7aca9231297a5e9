//! The pilot's turn of Algorithm 1: launch a primitive through the executor
//! ([`Flight`]), take its report back, wait for a pose taken after it ended,
//! measure what it did and let the planner learn ([`Measured`]), then ask the
//! [`crate::planner::Navigator`] for the next choice (a rest first, when the
//! planner asks for one), only while the mission is seeking.
//!
//! It must not touch the link itself: masks go through the executor, the safety
//! supervisor and the [`super::LinkSink`].

use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use super::{LinkSink, Pilot};
use crate::control::{GoalSpec, MissionState};
use crate::geometry::Pose2;
use crate::planner::{self, Next};
use crate::primitives::executor::{ExecutionReport, Executor, RunOutcome};
use crate::primitives::validate::RunGuard;
use crate::primitives::Primitive;
use crate::recorder::RecordEvent;
use crate::status::PrimitiveRun;

/// The primitive in flight: the executor's task and what to measure after it.
pub(super) struct Flight {
    pub(super) task: tokio::task::JoinHandle<(Executor<LinkSink>, ExecutionReport)>,
    pub(super) cancel: CancellationToken,
    pub(super) primitive: usize,
    pub(super) before: Pose2,
    pub(super) predicted: Pose2,
    pub(super) manual: bool,
    pub(super) started: Instant,
    /// Keeps library reloads out while the primitive runs.
    pub(super) _guard: Option<RunGuard>,
}

/// A primitive that ended and waits for a pose taken after it.
pub(super) struct Measured {
    pub(super) primitive: usize,
    pub(super) before: Pose2,
    pub(super) predicted: Pose2,
    pub(super) ended: Instant,
    pub(super) outcome: String,
    pub(super) duration_s: f64,
}

impl Pilot {
    /// Persists the learned estimate (a failure is logged by the store).
    fn save_learned(&self) {
        if let (Some(store), Some(model)) = (
            &self.learned_state,
            self.navigator.planner().learned_model(),
        ) {
            store.save(model);
        }
    }

    pub(super) fn launch(&mut self, index: usize, before: Pose2, predicted: Pose2, manual: bool) {
        let Some(mut exec) = self.executor.take() else {
            return;
        };
        let Some(primitive): Option<Primitive> = self.library.primitives.get(index).cloned() else {
            self.executor = Some(exec);
            return;
        };
        let cancel = self.parts.cancel.child_token();
        let c2 = cancel.clone();
        let task = tokio::spawn(async move {
            let report = exec.run(&primitive, &c2).await;
            (exec, report)
        });
        self.flight = Some(Flight {
            task,
            cancel,
            primitive: index,
            before,
            predicted,
            manual,
            started: Instant::now(),
            _guard: self.store.begin_run(),
        });
    }

    pub(super) fn on_flight_done(
        &mut self,
        r: Result<(Executor<LinkSink>, ExecutionReport), tokio::task::JoinError>,
    ) {
        let Some(f) = self.flight.take() else {
            return;
        };
        let (exec, report) = match r {
            Ok(v) => v,
            Err(e) => {
                // The executor panicked: that is a daemon fault.
                let fx = self.mission.fault(format!("the executor failed: {e}"));
                let _ = fx;
                std::panic::resume_unwind(Box::new(format!("executor task failed: {e}")));
            }
        };
        self.executor = Some(exec);
        self.primitives_run += 1;
        self.parts.metrics.primitives_run.inc();
        let outcome = match &report.outcome {
            RunOutcome::Completed => "completed".to_string(),
            other => {
                self.parts.metrics.primitives_aborted.inc();
                format!("aborted: {other:?}").to_lowercase()
            }
        };
        let name = self
            .library
            .primitives
            .get(f.primitive)
            .map(|p| p.name.clone())
            .unwrap_or_default();
        let duration_s = f.started.elapsed().as_secs_f64();
        self.last_primitive = Some(PrimitiveRun {
            name,
            predicted_m: [
                f.predicted.position.x - f.before.position.x,
                f.predicted.position.y - f.before.position.y,
            ],
            measured_m: None,
            outcome: outcome.clone(),
            duration_s,
        });
        self.awaiting_measure = Some(Measured {
            primitive: f.primitive,
            before: f.before,
            predicted: f.predicted,
            ended: Instant::now(),
            outcome,
            duration_s,
        });
        if f.manual {
            self.mission.end_manual();
        }
    }

    /// Planner step: measure the last primitive, then choose the next one.
    pub(super) async fn step(&mut self) {
        if self.flight.is_some() {
            return;
        }
        let Some((pose, _q, at)) = self.last_pose else {
            return;
        };
        if let Some(m) = &self.awaiting_measure {
            if at <= m.ended {
                return; // wait for a frame taken after the primitive ended
            }
            let m = self.awaiting_measure.take().expect("checked above");
            let measured = [
                pose.position.x - m.before.position.x,
                pose.position.y - m.before.position.y,
            ];
            if let Some(lp) = self.last_primitive.as_mut() {
                lp.measured_m = Some(measured);
            }
            let manual = self.mission.goal().is_none();
            if !manual {
                self.navigator.observe(m.primitive, m.before, pose);
                self.save_learned();
            }
            let name = self
                .library
                .primitives
                .get(m.primitive)
                .map(|p| p.name.clone())
                .unwrap_or_default();
            self.parts.recorder.record(RecordEvent::Primitive {
                name,
                predicted_m: [
                    m.predicted.position.x - m.before.position.x,
                    m.predicted.position.y - m.before.position.y,
                ],
                measured_m: Some(measured),
                start: [
                    m.before.position.x,
                    m.before.position.y,
                    m.before.theta_deg(),
                ],
                end: Some([pose.position.x, pose.position.y, pose.theta_deg()]),
                duration_s: m.duration_s,
                outcome: m.outcome.clone(),
            });
            if manual
                && !self.mission.manual_running()
                && self.mission.state() == MissionState::Idle
            {
                self.parts.recorder.record(RecordEvent::RunEnd {
                    reason: "manual primitive done".into(),
                });
            }
        }
        let Some(goal) = self.goal_point() else {
            self.resting = None;
            return;
        };
        if self.mission.state() != MissionState::Seeking {
            self.resting = None;
        }
        match self.mission.state() {
            MissionState::Reached => {
                // A followed goal that moved away: seek again.
                if pose.position.distance(goal) > self.tolerance() * 1.5 {
                    self.mission.mark_unreached();
                }
                return;
            }
            MissionState::Seeking => {}
            _ => return,
        }
        if let Some((choice, not_before)) = self.resting {
            if Instant::now() >= not_before {
                self.resting = None;
                // The latency is from this frame: the rest was chosen, not waited on.
                self.launch_planned(&choice, pose, at);
            }
            return;
        }
        if let Some(GoalSpec::Follow { .. }) = self.mission.goal() {
            self.parts.recorder.record(RecordEvent::Goal {
                x_m: goal.x,
                y_m: goal.y,
                follow: true,
            });
        }
        match self.navigator.next(pose, goal) {
            Next::Reached { distance_m } => {
                info!(distance_m, "goal reached");
                let fx = self.mission.mark_reached();
                self.apply(fx).await;
            }
            Next::Stop(reason) => {
                warn!("giving up on the goal: {reason}");
                let fx = self.mission.clear_goal();
                self.apply(fx).await;
            }
            Next::Execute(choice) => {
                if choice.rest_ms > 0 {
                    let rest = Duration::from_millis(u64::from(choice.rest_ms));
                    self.resting = Some((choice, Instant::now() + rest));
                    return;
                }
                self.launch_planned(&choice, pose, at);
            }
        }
    }

    /// Launches the planner's choice from `pose`, measured on the frame captured
    /// at `captured` (the start of the frame-to-mask latency).
    fn launch_planned(&mut self, choice: &planner::Choice, pose: Pose2, captured: Instant) {
        if let Ok(mut g) = self.decided_on.lock() {
            *g = Some((captured, Instant::now()));
        }
        self.launch(
            choice.primitive,
            pose,
            choice.predicted_robot_in_world,
            false,
        );
    }

    fn tolerance(&self) -> f64 {
        self.tolerance_m
    }
}
