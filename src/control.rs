//! The mission: what the daemon is trying to do (idle, seek a goal, hold after an
//! e-stop, wait for the camera) as a plain synchronous state machine, plus the
//! typed commands the HTTP API sends it ([`ControlCmd`], through a [`ControlHandle`]).
//!
//! It decides *whether* the robot may move and records the run's bookkeeping; it must
//! not pick primitives (the planner does), time masks (the executor does) or touch
//! the link. Every transition that must stop the robot says so in its [`Effects`].

use serde::Serialize;
use tokio::sync::{mpsc, oneshot};

use crate::geometry::Vec2;

/// The externally visible state, exactly the `state` strings of `GET /status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum MissionState {
    /// No goal; a primitive may be run by hand.
    Idle,
    /// Moving towards the goal.
    Seeking,
    /// Within tolerance of the goal (a followed goal marker is still watched).
    Reached,
    /// A goal is set but the robot may not move: camera lost, pose stale or link down.
    Paused,
    /// Latched emergency stop; only `POST /resume` clears it.
    Estop,
    /// Something the daemon cannot recover from by itself (see the logs).
    Fault,
}

impl MissionState {
    /// The state's name: the `state` string of `GET /status`, the metrics' `state`
    /// label and the recorder's pose records.
    pub fn as_str(self) -> &'static str {
        match self {
            MissionState::Idle => "idle",
            MissionState::Seeking => "seeking",
            MissionState::Reached => "reached",
            MissionState::Paused => "paused",
            MissionState::Estop => "estop",
            MissionState::Fault => "fault",
        }
    }
}

/// What to follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FollowTarget {
    /// The yellow goal ball, wherever the camera sees it.
    GoalMarker,
}

/// A goal: a fixed point in the world frame, or the goal marker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum GoalSpec {
    /// A point on the floor, world frame, metres.
    Point { x_m: f64, y_m: f64 },
    /// Follow a moving target.
    Follow { follow: FollowTarget },
}

impl GoalSpec {
    /// The fixed point, if this is a point goal.
    pub fn point(&self) -> Option<Vec2> {
        match *self {
            GoalSpec::Point { x_m, y_m } => Some(Vec2::new(x_m, y_m)),
            GoalSpec::Follow { .. } => None,
        }
    }
}

/// Why the robot is held while a goal is set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HoldReason {
    /// No camera frame for too long.
    CameraLost,
    /// Frames arrive but the robot's markers are not seen (or pose is old).
    PoseStale,
    /// The link to the robot is down.
    LinkDown,
    /// Following the goal marker, and it is not in view.
    GoalUnseen,
}

impl HoldReason {
    pub fn as_str(self) -> &'static str {
        match self {
            HoldReason::CameraLost => "camera lost",
            HoldReason::PoseStale => "pose stale",
            HoldReason::LinkDown => "link down",
            HoldReason::GoalUnseen => "goal marker not in view",
        }
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunEnd {
    Reached,
    Cleared,
    Stopped,
    Replaced,
    Fault,
    Shutdown,
}

/// A refused command, with the HTTP status it maps to.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("the e-stop is latched: POST /resume first")]
    EstopLatched,
    #[error("the daemon is in fault ({0}); restart it after fixing the cause")]
    Fault(String),
    #[error("a primitive can only be run by hand when idle (state is {0:?}); DELETE /goal first")]
    NotIdle(MissionState),
    #[error("a primitive is already running")]
    Busy,
    #[error("unknown primitive `{name}`; known: {known}")]
    UnknownPrimitive { name: String, known: String },
    #[error("nothing to resume: the e-stop is not latched")]
    NotStopped,
    #[error("{0}")]
    Unavailable(String),
    #[error("the daemon is shutting down")]
    ShuttingDown,
}

impl ControlError {
    /// The HTTP status for this refusal (all 4xx: these are wrong requests for the state).
    pub fn http_status(&self) -> u16 {
        match self {
            ControlError::UnknownPrimitive { .. } => 404,
            ControlError::Unavailable(_) => 409,
            ControlError::ShuttingDown => 409,
            _ => 409,
        }
    }
}

/// What a transition asks the actor to do.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Effects {
    /// Abort the primitive in flight and command every SMA off.
    pub all_off: bool,
    /// A run (recording) begins with this goal.
    pub run_started: Option<GoalSpec>,
    /// The current run ends.
    pub run_ended: Option<RunEnd>,
}

/// The mission state machine.
#[derive(Debug, Clone)]
pub struct Mission {
    goal: Option<GoalSpec>,
    reached: bool,
    estop: bool,
    fault: Option<String>,
    holds: Vec<HoldReason>,
    manual_running: bool,
}

impl Default for Mission {
    fn default() -> Self {
        Self::new()
    }
}

impl Mission {
    pub fn new() -> Self {
        Self {
            goal: None,
            reached: false,
            estop: false,
            fault: None,
            holds: Vec::new(),
            manual_running: false,
        }
    }

    pub fn state(&self) -> MissionState {
        if self.fault.is_some() {
            MissionState::Fault
        } else if self.estop {
            MissionState::Estop
        } else if self.goal.is_none() {
            MissionState::Idle
        } else if !self.holds.is_empty() {
            MissionState::Paused
        } else if self.reached {
            MissionState::Reached
        } else {
            MissionState::Seeking
        }
    }

    pub fn goal(&self) -> Option<GoalSpec> {
        self.goal
    }

    pub fn estop(&self) -> bool {
        self.estop
    }

    pub fn holds(&self) -> &[HoldReason] {
        &self.holds
    }

    /// The robot may be actuated by the planner now.
    pub fn may_move(&self) -> bool {
        self.state() == MissionState::Seeking
    }

    fn check_live(&self) -> Result<(), ControlError> {
        if let Some(f) = &self.fault {
            return Err(ControlError::Fault(f.clone()));
        }
        if self.estop {
            return Err(ControlError::EstopLatched);
        }
        Ok(())
    }

    /// `PUT /goal`.
    pub fn set_goal(&mut self, goal: GoalSpec) -> Result<Effects, ControlError> {
        self.check_live()?;
        let mut fx = Effects::default();
        if self.goal.is_some() {
            fx.run_ended = Some(RunEnd::Replaced);
        }
        if self.manual_running {
            fx.all_off = true;
            self.manual_running = false;
        }
        self.goal = Some(goal);
        self.reached = false;
        fx.run_started = Some(goal);
        Ok(fx)
    }

    /// `DELETE /goal`. Idempotent.
    pub fn clear_goal(&mut self) -> Effects {
        let mut fx = Effects::default();
        if self.goal.take().is_some() {
            fx.run_ended = Some(RunEnd::Cleared);
            fx.all_off = true;
        }
        self.reached = false;
        fx
    }

    /// `POST /stop`: latch and stop everything. Idempotent.
    pub fn stop(&mut self) -> Effects {
        self.estop = true;
        self.manual_running = false;
        let mut fx = Effects {
            all_off: true,
            ..Effects::default()
        };
        if self.goal.take().is_some() {
            fx.run_ended = Some(RunEnd::Stopped);
        }
        self.reached = false;
        fx
    }

    /// `POST /resume`: clear the latch. The goal was dropped at the stop, so the
    /// robot stays idle until a new goal: a resume never starts motion by itself.
    pub fn resume(&mut self) -> Result<Effects, ControlError> {
        if let Some(f) = &self.fault {
            return Err(ControlError::Fault(f.clone()));
        }
        if !self.estop {
            return Err(ControlError::NotStopped);
        }
        self.estop = false;
        Ok(Effects::default())
    }

    /// `POST /primitives/{name}/run`: allowed only when idle and nothing runs.
    pub fn begin_manual(&mut self) -> Result<(), ControlError> {
        self.check_live()?;
        if self.goal.is_some() {
            return Err(ControlError::NotIdle(self.state()));
        }
        if self.manual_running {
            return Err(ControlError::Busy);
        }
        self.manual_running = true;
        Ok(())
    }

    pub fn end_manual(&mut self) {
        self.manual_running = false;
    }

    pub fn manual_running(&self) -> bool {
        self.manual_running
    }

    /// The planner found the robot within tolerance.
    pub fn mark_reached(&mut self) -> Effects {
        let mut fx = Effects::default();
        if self.state() == MissionState::Seeking {
            self.reached = true;
            // A fixed goal's run ends here; a followed marker keeps being watched.
            if matches!(self.goal, Some(GoalSpec::Point { .. })) {
                fx.run_ended = Some(RunEnd::Reached);
            }
        }
        fx
    }

    /// A followed goal moved away again: back to seeking.
    pub fn mark_unreached(&mut self) {
        if matches!(self.goal, Some(GoalSpec::Follow { .. })) {
            self.reached = false;
        }
    }

    /// Sets or clears one hold. Setting a new hold while moving asks for all-off.
    pub fn set_hold(&mut self, reason: HoldReason, on: bool) -> Effects {
        let mut fx = Effects::default();
        let had = self.holds.contains(&reason);
        if on && !had {
            self.holds.push(reason);
            fx.all_off = true;
            if self.manual_running {
                self.manual_running = false;
            }
        } else if !on && had {
            self.holds.retain(|r| *r != reason);
        }
        fx
    }

    /// An unrecoverable fault: stop and stay stopped.
    pub fn fault(&mut self, why: impl Into<String>) -> Effects {
        self.fault = Some(why.into());
        let mut fx = Effects {
            all_off: true,
            ..Effects::default()
        };
        if self.goal.take().is_some() {
            fx.run_ended = Some(RunEnd::Fault);
        }
        fx
    }

    pub fn fault_reason(&self) -> Option<&str> {
        self.fault.as_deref()
    }
}

/// A command for the mission actor, each with its reply.
#[derive(Debug)]
pub enum ControlCmd {
    SetGoal(GoalSpec, oneshot::Sender<Result<(), ControlError>>),
    ClearGoal(oneshot::Sender<Result<(), ControlError>>),
    Stop(oneshot::Sender<Result<(), ControlError>>),
    Resume(oneshot::Sender<Result<(), ControlError>>),
    RunPrimitive(String, oneshot::Sender<Result<(), ControlError>>),
    Calibrate(oneshot::Sender<Result<(), ControlError>>),
    ListPrimitives(oneshot::Sender<Vec<PrimitiveInfo>>),
    /// Fault injection (tests only, not reachable from the API): the mission
    /// actor panics, to exercise the daemon's failure path.
    InjectPanic,
    /// Fault injection (tests only, `BRITTLESTAR_TEST_WEDGE=mission@ms`): the
    /// mission actor blocks for good, to exercise the health watchdog.
    InjectWedge,
    /// Re-read the primitive library (SIGHUP); refused while a primitive runs.
    ReloadPrimitives(oneshot::Sender<Result<usize, crate::primitives::validate::ReloadError>>),
}

/// One primitive as `GET /primitives` lists it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PrimitiveInfo {
    pub name: String,
    /// Direction of the nominal displacement relative to the heading, degrees.
    pub phi_deg: f64,
    /// Nominal displacement, metres.
    pub displacement_m: f64,
    /// Total duration, seconds.
    pub duration_s: f64,
    /// Number of mask steps.
    pub steps: usize,
}

/// The cloneable handle the HTTP API (and tests) use to command the mission.
#[derive(Debug, Clone)]
pub struct ControlHandle {
    tx: mpsc::Sender<ControlCmd>,
}

impl ControlHandle {
    pub fn new(tx: mpsc::Sender<ControlCmd>) -> Self {
        Self { tx }
    }

    async fn ask<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<T>) -> ControlCmd,
    ) -> Result<T, ControlError> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(make(tx))
            .await
            .map_err(|_| ControlError::ShuttingDown)?;
        rx.await.map_err(|_| ControlError::ShuttingDown)
    }

    pub async fn set_goal(&self, goal: GoalSpec) -> Result<(), ControlError> {
        self.ask(|r| ControlCmd::SetGoal(goal, r)).await?
    }
    pub async fn clear_goal(&self) -> Result<(), ControlError> {
        self.ask(ControlCmd::ClearGoal).await?
    }
    pub async fn stop(&self) -> Result<(), ControlError> {
        self.ask(ControlCmd::Stop).await?
    }
    pub async fn resume(&self) -> Result<(), ControlError> {
        self.ask(ControlCmd::Resume).await?
    }
    pub async fn run_primitive(&self, name: String) -> Result<(), ControlError> {
        self.ask(|r| ControlCmd::RunPrimitive(name, r)).await?
    }
    pub async fn calibrate(&self) -> Result<(), ControlError> {
        self.ask(ControlCmd::Calibrate).await?
    }
    pub async fn primitives(&self) -> Result<Vec<PrimitiveInfo>, ControlError> {
        self.ask(ControlCmd::ListPrimitives).await
    }
    /// Fault injection for tests: makes the mission actor panic.
    pub async fn inject_panic(&self) {
        let _ = self.tx.send(ControlCmd::InjectPanic).await;
    }
    /// Fault injection (tests only): the mission actor blocks for good.
    pub async fn inject_wedge(&self) {
        let _ = self.tx.send(ControlCmd::InjectWedge).await;
    }
    /// Reloads the primitive library from its file; the number of primitives now
    /// in use, or why the old library stays.
    pub async fn reload_primitives(
        &self,
    ) -> Result<Result<usize, crate::primitives::validate::ReloadError>, ControlError> {
        self.ask(ControlCmd::ReloadPrimitives).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: GoalSpec = GoalSpec::Point { x_m: 0.1, y_m: 0.0 };

    #[test]
    fn goal_seek_reach_clear() {
        let mut m = Mission::new();
        assert_eq!(m.state(), MissionState::Idle);
        let fx = m.set_goal(P).unwrap();
        assert_eq!(fx.run_started, Some(P));
        assert_eq!(m.state(), MissionState::Seeking);
        assert!(m.may_move());
        let fx = m.mark_reached();
        assert_eq!(fx.run_ended, Some(RunEnd::Reached));
        assert_eq!(m.state(), MissionState::Reached);
        assert!(!m.may_move());
        let fx = m.clear_goal();
        assert_eq!(fx.run_ended, Some(RunEnd::Cleared));
        assert_eq!(m.state(), MissionState::Idle);
    }

    #[test]
    fn estop_latches_until_resume_and_refuses_goals() {
        let mut m = Mission::new();
        m.set_goal(P).unwrap();
        let fx = m.stop();
        assert!(fx.all_off);
        assert_eq!(fx.run_ended, Some(RunEnd::Stopped));
        assert_eq!(m.state(), MissionState::Estop);
        assert_eq!(m.set_goal(P), Err(ControlError::EstopLatched));
        assert_eq!(m.begin_manual(), Err(ControlError::EstopLatched));
        m.resume().unwrap();
        assert_eq!(
            m.state(),
            MissionState::Idle,
            "resume never restarts motion"
        );
        assert_eq!(m.resume(), Err(ControlError::NotStopped));
    }

    #[test]
    fn holds_pause_with_all_off_and_release() {
        let mut m = Mission::new();
        m.set_goal(P).unwrap();
        let fx = m.set_hold(HoldReason::CameraLost, true);
        assert!(fx.all_off);
        assert_eq!(m.state(), MissionState::Paused);
        assert!(!m.may_move());
        // A second report of the same hold is not a new transition.
        assert!(!m.set_hold(HoldReason::CameraLost, true).all_off);
        m.set_hold(HoldReason::CameraLost, false);
        assert_eq!(m.state(), MissionState::Seeking);
    }

    #[test]
    fn manual_run_only_when_idle() {
        let mut m = Mission::new();
        m.begin_manual().unwrap();
        assert_eq!(m.begin_manual(), Err(ControlError::Busy));
        m.end_manual();
        m.set_goal(P).unwrap();
        assert!(matches!(m.begin_manual(), Err(ControlError::NotIdle(_))));
    }

    #[test]
    fn follow_goal_is_not_ended_by_reaching() {
        let mut m = Mission::new();
        let f = GoalSpec::Follow {
            follow: FollowTarget::GoalMarker,
        };
        m.set_goal(f).unwrap();
        assert_eq!(m.mark_reached().run_ended, None);
        assert_eq!(m.state(), MissionState::Reached);
        m.mark_unreached();
        assert_eq!(m.state(), MissionState::Seeking);
    }

    #[test]
    fn state_names_are_the_status_documents_strings() {
        use MissionState as S;
        for s in [
            S::Idle,
            S::Seeking,
            S::Reached,
            S::Paused,
            S::Estop,
            S::Fault,
        ] {
            let json = serde_json::to_value(s).unwrap();
            assert_eq!(json.as_str(), Some(s.as_str()), "{s:?}");
        }
    }

    #[test]
    fn fault_is_terminal() {
        let mut m = Mission::new();
        m.set_goal(P).unwrap();
        assert!(m.fault("link protocol version mismatch").all_off);
        assert_eq!(m.state(), MissionState::Fault);
        assert!(matches!(m.set_goal(P), Err(ControlError::Fault(_))));
        assert!(matches!(m.resume(), Err(ControlError::Fault(_))));
    }
}
