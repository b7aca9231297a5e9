//! The pilot core's commands: what a user asks through the control handle
//! (goal, mission, cancel, e-stop and resume, a primitive by hand, planner
//! switch, library reload) and the daemon's own (fault, shutdown). Each asks the
//! [`Mission`](super::Mission) first, leaves its outputs in the core's outbox and
//! then lets the core decide at once, so a new goal's first primitive goes out
//! in the same turn.
//!
//! Like the rest of the core it takes `now` and does no I/O.

use std::sync::Arc;
use std::time::Instant;

use tracing::{debug, info, warn};

use super::{Event, Output, PilotCore, Takeoff};
use crate::control::{ControlError, GoalId, GoalSpec, MissionRequest};
use crate::planner::{self, LearnedModel, Navigator, PlannerKind};
use crate::primitives::PrimitiveLibrary;
use crate::recorder::RecordEvent;
use crate::trial::{TrialPlan, TrialRun, TrialState, TrialView};

impl PilotCore {
    /// `PUT /goal`: the goal's id.
    pub fn set_goal(
        &mut self,
        goal: GoalSpec,
        tag: Option<String>,
        now: Instant,
    ) -> Result<GoalId, ControlError> {
        self.try_mission(Event::SetGoal(goal, tag), now)?;
        self.end_trial(TrialState::Cancelled, "a goal was set".into(), now);
        self.decide(now);
        Ok(self.mission.goal_id().unwrap_or(0))
    }

    /// `PUT /mission`: the mission's id.
    pub fn set_mission(&mut self, m: MissionRequest, now: Instant) -> Result<GoalId, ControlError> {
        let n = m.waypoints.len();
        self.try_mission(
            Event::SetMission {
                waypoints: m.waypoints,
                looped: m.looped,
                tag: m.tag,
            },
            now,
        )?;
        self.end_trial(TrialState::Cancelled, "a mission was set".into(), now);
        debug!(waypoints = n, "mission set");
        self.decide(now);
        Ok(self.mission.goal_id().unwrap_or(0))
    }

    /// `DELETE /goal`.
    pub fn clear_goal(&mut self, now: Instant) -> Result<(), ControlError> {
        self.try_mission(Event::Cancel, now)?;
        self.end_trial(TrialState::Cancelled, "DELETE /goal".into(), now);
        self.decide(now);
        Ok(())
    }

    /// `POST /stop`: the e-stop latches; the primitive in flight is aborted (its
    /// executor's closing all-off). The driver's direct path has already sent
    /// all-off to the link, so a robot with nothing in flight gets no second one.
    pub fn stop(&mut self, now: Instant) {
        warn!("e-stop");
        match self.mission.decide(Event::Stop, now) {
            Ok(fx) => {
                self.record_effects(&fx);
                self.rest = None;
                if self.flight.is_some() {
                    self.out.push(Output::Abort);
                }
            }
            Err(e) => warn!("e-stop: {e}"),
        }
        // The flight (if any) is aborted above: the trial only ends.
        if let Some(t) = self.trial.as_mut().filter(|t| t.running()) {
            t.end(TrialState::Estop, Some("e-stop (POST /stop)".into()), now);
            self.trial_ended("trial ended by the e-stop");
        }
    }

    /// `POST /resume`: releases the e-stop latch (the driver releases the
    /// safety supervisor's when this succeeds).
    pub fn resume(&mut self, now: Instant) -> Result<(), ControlError> {
        self.try_mission(Event::Resume, now)?;
        info!("e-stop released");
        self.decide(now);
        Ok(())
    }

    /// `POST /primitives/{name}/run`: one primitive by hand, only when idle.
    pub fn run_primitive(&mut self, name: &str, now: Instant) -> Result<(), ControlError> {
        let Some(index) = self.library.primitives.iter().position(|p| p.name == name) else {
            return Err(ControlError::UnknownPrimitive {
                name: name.to_string(),
                known: self.primitive_names().join(", "),
            });
        };
        if self.flight.is_some() || self.trial_running() {
            return Err(ControlError::Busy);
        }
        if !self.link_up {
            return Err(ControlError::Unavailable(
                "the link to the robot is down".into(),
            ));
        }
        self.try_mission(Event::BeginManual, now)?;
        self.out.push(Output::Record(RecordEvent::RunStart {
            label: format!("manual-{name}"),
            goal: serde_json::Value::Null,
        }));
        let before = self.last_pose.map(|p| p.pose).unwrap_or_default();
        let primitive = self.library.primitives[index].clone();
        self.by_hand = Some(Takeoff::manual(primitive, index, before, None, now));
        self.decide(now);
        Ok(())
    }

    /// `POST /trial`: plays `plan` (primitives of a trial library the caller
    /// has loaded and validated against the daemon's safety limits), each
    /// iteration a manual primitive through the executor and the supervisor,
    /// back to back, measured by the camera. Only when idle (no goal or
    /// mission, nothing running, no other trial), with the link up and a fresh
    /// pose; the pilot's own library stays in use for everything else.
    pub fn start_trial(
        &mut self,
        plan: TrialPlan,
        now: Instant,
    ) -> Result<TrialView, ControlError> {
        if plan.primitives.is_empty() || plan.iterations == 0 {
            return Err(ControlError::Unreachable(
                "a trial needs at least one primitive and one iteration".into(),
            ));
        }
        let state = self.mission.state();
        if state != crate::control::MissionState::Idle || self.mission.goal_id().is_some() {
            return Err(ControlError::Trial(format!(
                "a trial runs only when idle (state is {}); DELETE /goal first",
                state.as_str()
            )));
        }
        if self.flight.is_some() || self.trial_running() {
            return Err(ControlError::Busy);
        }
        if !self.link_up {
            return Err(ControlError::Unavailable(
                "the link to the robot is down".into(),
            ));
        }
        let fresh = self
            .last_pose
            .is_some_and(|p| now.saturating_duration_since(p.at) <= self.settings.pose_timeout);
        if !fresh {
            return Err(ControlError::Trial(
                "the camera does not see the robot (no fresh pose): a trial is measured by it"
                    .into(),
            ));
        }
        self.trial_ids += 1;
        let id = self.trial_ids;
        info!(
            trial = id,
            primitives = plan.primitives.len(),
            iterations = plan.iterations,
            "trial started"
        );
        self.out.push(Output::Record(RecordEvent::RunStart {
            label: format!("trial-{id}"),
            goal: serde_json::Value::Null,
        }));
        self.trial = Some(TrialRun::new(id, plan, now));
        self.decide(now);
        self.trial_view(now)
            .ok_or_else(|| ControlError::Unavailable("the trial did not start".into()))
    }

    /// `DELETE /trial`: ends a running trial (the iteration in flight aborted,
    /// every SMA off at its end); the trial as it ended, `None` when there never
    /// was one. Idempotent.
    pub fn cancel_trial(&mut self, now: Instant) -> Option<TrialView> {
        self.end_trial(TrialState::Cancelled, "DELETE /trial".into(), now);
        self.trial_view(now)
    }

    /// Why the planner cannot be switched now, if it cannot: only with no goal
    /// set and nothing running.
    pub fn planner_switch_refused(&self) -> Option<ControlError> {
        (self.mission.goal_id().is_some() || self.flight.is_some()).then(|| {
            ControlError::Unavailable(format!(
                "the planner can change only with no goal set and nothing running (planner is \
                 {}); DELETE /goal first",
                self.settings.planner.kind.as_str()
            ))
        })
    }

    /// The planner in use.
    pub fn planner_kind(&self) -> PlannerKind {
        self.settings.planner.kind
    }

    /// Whether a planner of `kind` was switched away from (and is kept, with what
    /// it learned).
    pub fn has_parked(&self, kind: PlannerKind) -> bool {
        self.parked.iter().any(|(k, _)| *k == kind)
    }

    /// `PUT /planner`: switches to `kind` (planners A/B). A planner switched
    /// away from is kept for when it is chosen again; a new one is built from the
    /// nominal models and `learned_start` (the driver loads the learned
    /// estimate's file for it). The oracle (simulator truth) is never available.
    pub fn switch_planner(
        &mut self,
        kind: PlannerKind,
        learned_start: Option<LearnedModel>,
    ) -> Result<PlannerKind, ControlError> {
        let current = self.settings.planner.kind;
        if kind == current {
            return Ok(current);
        }
        if let Some(e) = self.planner_switch_refused() {
            return Err(e);
        }
        let planner = match self.parked.iter().position(|(k, _)| *k == kind) {
            Some(i) => self.parked.swap_remove(i).1,
            None => planner::build(
                kind,
                &self.library.nominal_models(),
                &self.settings.planner,
                learned_start,
                None,
            )
            .map_err(ControlError::Unreachable)?,
        };
        let mut config = self.settings.planner.clone();
        config.kind = kind;
        let old = std::mem::replace(
            &mut self.navigator,
            Navigator::new(planner, &config, self.settings.tank),
        );
        self.parked.push((current, old.into_planner()));
        self.settings.planner = config;
        info!(
            from = current.as_str(),
            to = kind.as_str(),
            "planner switched"
        );
        Ok(kind)
    }

    /// A primitive ended and waits for the pose that measures it.
    pub fn measuring(&self) -> bool {
        self.measuring.is_some()
    }

    /// The planner's rest before its next primitive is being waited out.
    pub fn resting(&self) -> bool {
        self.rest.is_some()
    }

    /// Whether a primitive is in flight (a library reload waits for it).
    pub fn primitive_running(&self) -> bool {
        self.flight.is_some()
    }

    /// SIGHUP: the reloaded library replaces the old one, refused while a
    /// primitive runs. When the nominal models changed, the planner starts again
    /// from them (a learned estimate of the old primitives no longer applies:
    /// [`Output::SetAsideLearned`]); the goal's leg starts afresh either way.
    pub fn install_library(
        &mut self,
        library: Arc<PrimitiveLibrary>,
        now: Instant,
    ) -> Result<usize, ControlError> {
        if self.flight.is_some() {
            return Err(ControlError::Busy);
        }
        let (old, new) = (self.library.nominal_models(), library.nominal_models());
        self.library = library;
        if old != new {
            self.parked.clear();
            if self.persist_learned {
                self.out.push(Output::SetAsideLearned);
            }
            let kind = self.settings.planner.kind;
            let learned_start = (kind == PlannerKind::Learned)
                .then(|| LearnedModel::new(&new, &self.settings.planner.learned));
            match planner::build(kind, &new, &self.settings.planner, learned_start, None) {
                Ok(p) => {
                    self.navigator = Navigator::new(p, &self.settings.planner, self.settings.tank);
                    info!("planner restarted from the new nominal models");
                }
                Err(e) => warn!("planner kept: {e}"),
            }
        }
        self.measuring = None;
        self.rest = None;
        self.try_mission(Event::Reload, now)?;
        self.decide(now);
        Ok(self.library.primitives.len())
    }

    /// The daemon shuts down: the goal ends (aborted: shutdown), a manual run's
    /// recording ends.
    pub fn shutdown(&mut self, now: Instant) {
        // A trial's recording ends with the trial.
        let manual = self.mission.manual_running() && !self.trial_running();
        let had_goal = self.mission.goal_id().is_some();
        self.end_trial(TrialState::Failed, "the daemon shut down".into(), now);
        self.mission_event(Event::Shutdown, now);
        if manual && !had_goal {
            self.out.push(Output::Record(RecordEvent::RunEnd {
                reason: "shutdown".into(),
            }));
        }
    }
}
