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
use crate::control::{AbortReason, Event, GoalSpec, MissionState};
use crate::geometry::Pose2;
use crate::planner::{self, Next, StopReason};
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
    /// Persists the learned estimate off the decision path (the store writes a
    /// copy on the blocking pool; a failure is logged by the store).
    fn save_learned(&self) {
        if let (Some(store), Some(model)) = (
            &self.learned_state,
            self.navigator.planner().learned_model(),
        ) {
            store.save_in_background(model.clone());
        }
    }

    /// At shutdown: the estimate lands now if a background save is pending.
    pub(super) fn save_learned_now(&self) {
        if let (Some(store), Some(model)) = (
            &self.learned_state,
            self.navigator.planner().learned_model(),
        ) {
            store.save_pending(model);
        }
    }

    pub(super) fn launch(&mut self, index: usize, before: Pose2, predicted: Pose2) {
        let Some(mut exec) = self.executor.take() else {
            return;
        };
        let Some(primitive): Option<Primitive> = self.library.primitives.get(index).cloned() else {
            self.executor = Some(exec);
            return;
        };
        self.parts.recorder.record(RecordEvent::PrimitiveStart {
            name: primitive.name.clone(),
            start: [before.position.x, before.position.y, before.theta_deg()],
            predicted_end: [
                predicted.position.x,
                predicted.position.y,
                predicted.theta_deg(),
            ],
        });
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
                let _ = self.mission.decide(
                    Event::Fault(format!("the executor failed: {e}")),
                    Instant::now(),
                );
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
        // Ends a manual run (back to idle) or the planned primitive's flight.
        let _ = self.mission.decide(Event::PrimitiveDone, Instant::now());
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
        let distance_m = pose.position.distance(goal);
        let _ = self.decide(Event::Progress { distance_m }).await;
        match self.mission.state() {
            MissionState::Reached => {
                // A followed goal that moved away: seek again.
                if distance_m > self.tolerance() * 1.5 {
                    let _ = self.decide(Event::Unreached).await;
                }
                return;
            }
            MissionState::Seeking => {}
            _ => return,
        }
        if self.mission.resting() {
            return; // the mission's tick ends the rest and launches the choice
        }
        if distance_m <= self.tolerance() {
            // Within the active waypoint's own (wider) tolerance.
            info!(distance_m, "waypoint reached");
            let _ = self.decide(Event::Reached { distance_m }).await;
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
                let _ = self.decide(Event::Reached { distance_m }).await;
            }
            Next::Stop(reason) => {
                warn!("giving up on the goal: {reason}");
                let reason = match reason {
                    StopReason::MaxPrimitives => AbortReason::MaxPrimitives,
                    StopReason::Stalled => AbortReason::Stall,
                    StopReason::NoAdmissibleStep => AbortReason::TankBounds,
                };
                let _ = self.decide(Event::GaveUp(reason)).await;
            }
            Next::Execute(choice) => {
                if choice.rest_ms > 0 {
                    let rest = Duration::from_millis(u64::from(choice.rest_ms));
                    self.resting = Some((choice, at, Instant::now()));
                    let _ = self
                        .decide(Event::Rest {
                            until: Instant::now() + rest,
                        })
                        .await;
                    return;
                }
                self.launch_planned(&choice, pose, at, Instant::now());
            }
        }
    }

    /// Launches the planner's choice from `pose`, decided at `decided` on the
    /// frame captured at `captured` (the start of the frame-to-mask latency).
    pub(super) fn launch_planned(
        &mut self,
        choice: &planner::Choice,
        pose: Pose2,
        captured: Instant,
        decided: Instant,
    ) {
        if let Ok(mut g) = self.decided_on.lock() {
            *g = Some((captured, decided));
        }
        let _ = self.mission.decide(Event::Launched, Instant::now());
        self.launch(choice.primitive, pose, choice.predicted_robot_in_world);
    }

    fn tolerance(&self) -> f64 {
        self.mission.tolerance_m()
    }
}
