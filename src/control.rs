//! The mission's contract: what a goal is ([`GoalSpec`], [`Waypoint`],
//! [`GoalPlan`]), how one ends ([`GoalRecord`], [`GoalOutcome`], [`AbortReason`]),
//! the state names of `GET /status` ([`MissionState`]), the refusals
//! ([`ControlError`]), the goal body's one validation ([`parse_goal_body`]), and the
//! typed commands HTTP, Zenoh and Foxglove send the pilot ([`ControlCmd`], through a
//! cloneable [`ControlHandle`]).
//!
//! It holds types and the handle only: the rules of the goal's lifecycle are the
//! pilot core's (`crate::pilot`). It must not decide anything, and carries no HTTP.

use std::sync::Arc;

use serde::Serialize;
use tokio::sync::{mpsc, oneshot};

use crate::geometry::{Rect, Vec2};

/// The externally visible state, exactly the `state` strings of `GET /status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum MissionState {
    /// No goal; a primitive may be run by hand.
    Idle,
    /// No goal; a primitive run by hand (`POST /primitives/{name}/run`) is moving.
    Manual,
    /// Moving towards the goal.
    Seeking,
    /// Within tolerance of the goal (a followed goal marker is still watched).
    Reached,
    /// A goal is set but the robot may not move: camera lost, pose stale or link down.
    Paused,
    /// Latched emergency stop; only `POST /resume` clears it.
    Estop,
}

impl MissionState {
    /// The state's name: the `state` string of `GET /status`, the metrics' `state`
    /// label and the recorder's pose records.
    pub fn as_str(self) -> &'static str {
        match self {
            MissionState::Idle => "idle",
            MissionState::Manual => "manual",
            MissionState::Seeking => "seeking",
            MissionState::Reached => "reached",
            MissionState::Paused => "paused",
            MissionState::Estop => "estop",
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

/// A goal's id, as `PUT /goal` and `PUT /mission` return it.
pub type GoalId = u64;

/// How a goal ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum GoalOutcome {
    /// Within tolerance of the goal (of the last waypoint, after its dwell).
    Reached,
    /// `DELETE /goal`.
    Cancelled,
    /// Given up; `reason` says why.
    Aborted,
    /// Replaced by a new goal or mission.
    Superseded,
}

impl GoalOutcome {
    /// The name the status document and the recording use.
    pub fn as_str(self) -> &'static str {
        match self {
            GoalOutcome::Reached => "reached",
            GoalOutcome::Cancelled => "cancelled",
            GoalOutcome::Aborted => "aborted",
            GoalOutcome::Superseded => "superseded",
        }
    }
}

/// Why a goal was aborted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum AbortReason {
    /// No progress over the planner's stall window.
    Stall,
    /// Every primitive is predicted to leave the tank (minus the margin).
    TankBounds,
    /// The planner's `max_primitives` were executed.
    MaxPrimitives,
    /// The e-stop (`POST /stop`).
    Safety,
    /// The link to the robot stayed down longer than the hold limit.
    Link,
    /// The camera, the robot's pose or a followed marker stayed lost longer than
    /// the hold limit.
    Camera,
    /// The daemon shut down.
    Shutdown,
}

impl AbortReason {
    pub fn as_str(self) -> &'static str {
        match self {
            AbortReason::Stall => "stall",
            AbortReason::TankBounds => "tank_bounds",
            AbortReason::MaxPrimitives => "max_primitives",
            AbortReason::Safety => "safety",
            AbortReason::Link => "link",
            AbortReason::Camera => "camera",
            AbortReason::Shutdown => "shutdown",
        }
    }
}

/// One point of a waypoint mission (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub x_m: f64,
    pub y_m: f64,
    /// Reached within this distance, metres (default: the planner's tolerance;
    /// never below it).
    #[serde(default)]
    pub tolerance_m: Option<f64>,
    /// Stay this long once reached before the next waypoint, seconds.
    #[serde(default)]
    pub dwell_s: f64,
}

/// What a goal asks for: one goal, or waypoints in order.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GoalPlan {
    /// `PUT /goal`.
    Goal { goal: GoalSpec },
    /// `PUT /mission`.
    Mission {
        waypoints: Vec<Waypoint>,
        #[serde(rename = "loop")]
        looped: bool,
    },
}

impl GoalPlan {
    pub fn label(&self) -> &'static str {
        match self {
            GoalPlan::Goal {
                goal: GoalSpec::Point { .. },
            } => "goal",
            GoalPlan::Goal {
                goal: GoalSpec::Follow { .. },
            } => "follow",
            GoalPlan::Mission { .. } => "mission",
        }
    }
}

/// The result of one goal, as `GET /goals` serves it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct GoalRecord {
    pub id: GoalId,
    pub plan: GoalPlan,
    pub outcome: GoalOutcome,
    /// Set when `outcome` is `aborted`.
    pub reason: Option<AbortReason>,
    /// Primitives the planner executed for this goal.
    pub primitives: u32,
    /// From the goal being set to its end, seconds.
    pub elapsed_s: f64,
    /// Waypoints reached (1 for a reached single goal).
    pub waypoints_reached: usize,
    /// Distance to the active point at the end, metres (when a pose was known).
    pub final_distance_m: Option<f64>,
    /// A free-form tag given with the goal (experiments name their trials here).
    pub tag: Option<String>,
}

/// The feedback on the active goal (`GET /goal`, in `GET /status` and `/events`).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct GoalFeedback {
    pub id: GoalId,
    pub plan: GoalPlan,
    /// The mission state (`seeking`, `reached`, `paused`...).
    pub state: MissionState,
    /// Index of the active waypoint (0 for a single goal).
    pub active_waypoint: usize,
    /// Laps completed of a looped mission.
    pub laps: u32,
    /// The active point's tolerance, metres.
    pub tolerance_m: f64,
    /// Distance to the active point, metres (when a pose is known).
    pub distance_m: Option<f64>,
    pub primitives: u32,
    pub elapsed_s: f64,
    /// Time to go from the planner's model: distance over the best primitive's
    /// mean displacement, times the time a primitive takes (seconds).
    pub eta_s: Option<f64>,
    /// Dwell left at a reached waypoint, seconds.
    pub dwell_remaining_s: Option<f64>,
    /// The goal's end, once it ended (a reached point goal stays shown).
    pub result: Option<GoalRecord>,
    pub tag: Option<String>,
}

/// A refused command, with the HTTP status it maps to.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("the e-stop is latched: POST /resume first")]
    EstopLatched,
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
    /// A goal or waypoint the planner can never reach (outside the tank minus
    /// the planner's margin), or a tolerance it cannot keep.
    #[error("{0}")]
    Unreachable(String),
    /// A trial (`POST /trial`) refused for the robot's state.
    #[error("{0}")]
    Trial(String),
}

impl ControlError {
    /// The HTTP status for this refusal (all 4xx: these are wrong requests for the state).
    pub fn http_status(&self) -> u16 {
        match self {
            ControlError::UnknownPrimitive { .. } => 404,
            ControlError::Unreachable(_) => 422,
            _ => 409,
        }
    }
}

/// Whether `s` is a short plain name: 1 to 64 characters of `[A-Za-z0-9_.-]`
/// (a goal's tag, a rig's name on Zenoh).
pub fn is_short_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-'))
}

/// Why a goal body (`PUT /goal`'s, or a Zenoh goal's) was refused: the HTTP
/// status it maps to (400: not a goal; 422: a goal that cannot be) and the message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct GoalBodyError {
    pub status: u16,
    pub message: String,
}

impl GoalBodyError {
    fn bad(message: impl Into<String>) -> Self {
        Self {
            status: 400,
            message: message.into(),
        }
    }
    fn unprocessable(message: impl Into<String>) -> Self {
        Self {
            status: 422,
            message: message.into(),
        }
    }
}

/// Parses a goal body (`{"x_m", "y_m"}` or `{"follow": "goal_marker"}`) into a
/// goal inside `tank`: the one validation every transport applies (HTTP's
/// `PUT /goal`, Zenoh's `brittlestar/<rig>/goal`) before the [`crate::pilot::Mission`] checks
/// reachability.
pub fn parse_goal_body(body: &[u8], tank: &Rect) -> Result<GoalSpec, GoalBodyError> {
    const SHAPE: &str = r#"send {"x_m": <number>, "y_m": <number>} or {"follow": "goal_marker"}"#;
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err(GoalBodyError::bad(format!("the body is empty: {SHAPE}")));
    }
    let value: serde_json::Value = serde_json::from_slice(body).map_err(|e| {
        GoalBodyError::bad(format!(
            "malformed JSON at line {} column {}: {e}; {SHAPE}",
            e.line(),
            e.column()
        ))
    })?;
    let Some(obj) = value.as_object() else {
        return Err(GoalBodyError::bad(format!(
            "the body must be a JSON object: {SHAPE}"
        )));
    };
    if let Some(follow) = obj.get("follow") {
        if let Some(extra) = obj.keys().find(|k| *k != "follow") {
            return Err(GoalBodyError::bad(format!(
                "unexpected key `{extra}` next to `follow`: {SHAPE}"
            )));
        }
        return match follow.as_str() {
            Some("goal_marker") => Ok(GoalSpec::Follow {
                follow: FollowTarget::GoalMarker,
            }),
            _ => Err(GoalBodyError::unprocessable(format!(
                "cannot follow {follow}: the only target is \"goal_marker\""
            ))),
        };
    }
    if let Some(extra) = obj.keys().find(|k| *k != "x_m" && *k != "y_m") {
        return Err(GoalBodyError::bad(format!(
            "unexpected key `{extra}`: {SHAPE}"
        )));
    }
    let coord = |key: &str| -> Result<f64, GoalBodyError> {
        let v = obj
            .get(key)
            .ok_or_else(|| GoalBodyError::bad(format!("missing `{key}`: {SHAPE}")))?;
        let x = v.as_f64().ok_or_else(|| {
            GoalBodyError::bad(format!("`{key}` must be a number of metres, got {v}"))
        })?;
        if !x.is_finite() {
            return Err(GoalBodyError::bad(format!("`{key}` must be finite")));
        }
        Ok(x)
    };
    let (x, y) = (coord("x_m")?, coord("y_m")?);
    if !tank.contains(Vec2::new(x, y)) {
        return Err(GoalBodyError::unprocessable(format!(
            "the goal ({x}, {y}) m is outside the tank: x_m must be in [{}, {}] and \
             y_m in [{}, {}]",
            tank.min.x, tank.max.x, tank.min.y, tank.max.y
        )));
    }
    Ok(GoalSpec::Point { x_m: x, y_m: y })
}

/// A command for the mission actor, each with its reply.
#[derive(Debug)]
pub enum ControlCmd {
    SetGoal(
        GoalSpec,
        Option<String>,
        oneshot::Sender<Result<GoalId, ControlError>>,
    ),
    SetMission(
        MissionRequest,
        oneshot::Sender<Result<GoalId, ControlError>>,
    ),
    ClearGoal(oneshot::Sender<Result<(), ControlError>>),
    /// The e-stop. With the pull of the line that the handle's direct path
    /// made ([`EstopPath::trip`]); `None` without a direct path (the actor pulls
    /// it itself). A resume releases the line only up to pulls whose stop the
    /// actor has taken.
    Stop(
        Option<crate::safety::Pull>,
        oneshot::Sender<Result<(), ControlError>>,
    ),
    Resume(oneshot::Sender<Result<(), ControlError>>),
    RunPrimitive(String, oneshot::Sender<Result<(), ControlError>>),
    Calibrate(oneshot::Sender<Result<(), ControlError>>),
    ListPrimitives(oneshot::Sender<Vec<PrimitiveInfo>>),
    /// Re-read the primitive library (SIGHUP); refused while a primitive runs.
    ReloadPrimitives(oneshot::Sender<Result<usize, crate::primitives::validate::ReloadError>>),
    /// `GET /planner` (`None`) or `PUT /planner` (switch; only with no goal set).
    /// The answer is the planner in use after it.
    Planner(
        Option<crate::planner::PlannerKind>,
        oneshot::Sender<Result<crate::planner::PlannerKind, ControlError>>,
    ),
    /// `POST /trial`: play a validated trial library's primitives, measured.
    StartTrial(
        crate::trial::TrialPlan,
        oneshot::Sender<Result<crate::trial::TrialView, ControlError>>,
    ),
    /// `GET /trial`: the current or last trial.
    TrialStatus(oneshot::Sender<Option<crate::trial::TrialView>>),
    /// `DELETE /trial`: end the running trial.
    CancelTrial(oneshot::Sender<Option<crate::trial::TrialView>>),
}

/// The `PUT /mission` body.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MissionRequest {
    /// The points, run in order.
    pub waypoints: Vec<Waypoint>,
    /// Start again at the first point after the last (until cancelled).
    #[serde(default, rename = "loop")]
    pub looped: bool,
    /// A free-form tag for the recording and the goal's result (at most 64
    /// characters of `[A-Za-z0-9_.-]`).
    #[serde(default)]
    pub tag: Option<String>,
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

/// The e-stop's direct path to the robot, beside the mission actor's queue: the
/// daemon's pulls the e-stop line (which the actor latches its safety supervisor
/// on before it lets another mask out) and queues an all-off to the link at
/// once, so a stop reaches the port even while the actor is busy with something
/// else.
pub trait EstopPath: Send + Sync + std::fmt::Debug {
    /// Latch and all-off; must not block (it runs on an HTTP handler). The
    /// number of the e-stop line's pull, which the actor's stop carries.
    fn trip(&self) -> crate::safety::Pull;
}

/// The cloneable handle the HTTP API (and tests) use to command the mission.
#[derive(Debug, Clone)]
pub struct ControlHandle {
    tx: mpsc::Sender<ControlCmd>,
    estop: Option<Arc<dyn EstopPath>>,
}

impl ControlHandle {
    pub fn new(tx: mpsc::Sender<ControlCmd>) -> Self {
        Self { tx, estop: None }
    }

    /// [`Self::stop`] trips `path` before it queues the stop for the actor.
    pub fn with_estop_path(mut self, path: Arc<dyn EstopPath>) -> Self {
        self.estop = Some(path);
        self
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

    /// Sets the goal; its id.
    pub async fn set_goal(
        &self,
        goal: GoalSpec,
        tag: Option<String>,
    ) -> Result<GoalId, ControlError> {
        self.ask(|r| ControlCmd::SetGoal(goal, tag, r)).await?
    }
    /// Starts a waypoint mission; its id.
    pub async fn set_mission(&self, mission: MissionRequest) -> Result<GoalId, ControlError> {
        self.ask(|r| ControlCmd::SetMission(mission, r)).await?
    }
    pub async fn clear_goal(&self) -> Result<(), ControlError> {
        self.ask(ControlCmd::ClearGoal).await?
    }
    /// E-stop: first the direct path (the supervisor latched, the all-off handed to
    /// the link, without waiting for the actor), then the actor's own stop (mission
    /// state, the primitive in flight) queued behind whatever it is doing. With a
    /// direct path the answer does not wait for the actor: the robot is already
    /// being switched off and nothing the actor sends can pass the latch. (The
    /// stop is queued before the answer, so a client's next command comes after
    /// it; only with the queue full is it handed to a task.) Without one it is
    /// answered when the actor has taken it.
    pub async fn stop(&self) -> Result<(), ControlError> {
        let Some(path) = &self.estop else {
            return self.ask(|r| ControlCmd::Stop(None, r)).await?;
        };
        let pull = path.trip();
        let (reply, answered) = oneshot::channel();
        match self.tx.try_send(ControlCmd::Stop(Some(pull), reply)) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(cmd)) => {
                let tx = self.tx.clone();
                tokio::spawn(async move {
                    // A closed queue is a daemon shutting down: its own all-off follows.
                    let _ = tx.send(cmd).await;
                });
            }
            Err(mpsc::error::TrySendError::Closed(_)) => return Err(ControlError::ShuttingDown),
        }
        tokio::spawn(async move {
            if let Ok(Err(e)) = answered.await {
                tracing::warn!("the mission actor's stop failed (the e-stop is latched): {e}");
            }
        });
        Ok(())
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
    /// The planner in use; with `Some(kind)`, switches to it first (refused while
    /// a goal is set or a primitive runs; a planner switched away from keeps what
    /// it learned for when it is chosen again).
    pub async fn planner(
        &self,
        kind: Option<crate::planner::PlannerKind>,
    ) -> Result<crate::planner::PlannerKind, ControlError> {
        self.ask(|r| ControlCmd::Planner(kind, r)).await?
    }
    /// Starts a trial of `plan` (see [`crate::pilot::PilotCore::start_trial`]).
    pub async fn start_trial(
        &self,
        plan: crate::trial::TrialPlan,
    ) -> Result<crate::trial::TrialView, ControlError> {
        self.ask(|r| ControlCmd::StartTrial(plan, r)).await?
    }
    /// The current or last trial.
    pub async fn trial(&self) -> Result<Option<crate::trial::TrialView>, ControlError> {
        self.ask(ControlCmd::TrialStatus).await
    }
    /// Ends the running trial; the trial as it ended.
    pub async fn cancel_trial(&self) -> Result<Option<crate::trial::TrialView>, ControlError> {
        self.ask(ControlCmd::CancelTrial).await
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

    #[derive(Debug, Default)]
    struct CountingPath(std::sync::atomic::AtomicU32);
    impl EstopPath for CountingPath {
        fn trip(&self) -> crate::safety::Pull {
            u64::from(self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst)) + 1
        }
    }

    #[tokio::test]
    async fn a_stop_trips_the_direct_path_before_the_actor_takes_it() {
        let (tx, mut rx) = mpsc::channel(4);
        let path = Arc::new(CountingPath::default());
        let handle = ControlHandle::new(tx).with_estop_path(path.clone());
        let stop = tokio::spawn({
            let h = handle.clone();
            async move { h.stop().await }
        });
        // Answered while the actor has not even read its queue: the path is
        // tripped, and the actor's stop waits in the queue.
        assert_eq!(stop.await.unwrap(), Ok(()));
        assert_eq!(path.0.load(std::sync::atomic::Ordering::SeqCst), 1);
        let cmd = rx.recv().await.expect("the stop is queued too");
        let ControlCmd::Stop(pull, reply) = cmd else {
            panic!("not a stop: {cmd:?}");
        };
        assert_eq!(pull, Some(1), "the stop carries the direct path's pull");
        reply.send(Ok(())).unwrap();
        // With the queue full (a wedged actor) the answer still comes at once and
        // the stop follows when there is room.
        let small = mpsc::channel(1);
        let (full_tx, mut full_rx) = small;
        let h = ControlHandle::new(full_tx.clone()).with_estop_path(path.clone());
        full_tx
            .try_send(ControlCmd::Resume(oneshot::channel().0))
            .unwrap();
        assert_eq!(h.stop().await, Ok(()));
        assert_eq!(path.0.load(std::sync::atomic::Ordering::SeqCst), 2);
        assert!(matches!(full_rx.recv().await, Some(ControlCmd::Resume(_))));
        assert!(matches!(
            full_rx.recv().await,
            Some(ControlCmd::Stop(Some(2), _))
        ));
        // Without a direct path it waits for the actor.
        let (tx2, mut rx2) = mpsc::channel(4);
        let bare = ControlHandle::new(tx2);
        let waiting = tokio::spawn(async move { bare.stop().await });
        let Some(ControlCmd::Stop(None, reply)) = rx2.recv().await else {
            panic!("no stop queued");
        };
        tokio::task::yield_now().await;
        assert!(!waiting.is_finished(), "answered before the actor took it");
        reply.send(Ok(())).unwrap();
        assert_eq!(waiting.await.unwrap(), Ok(()));
        // Other commands do not trip it.
        let other = tokio::spawn(async move { handle.clear_goal().await });
        let _ = rx.recv().await;
        other.abort();
        assert_eq!(path.0.load(std::sync::atomic::Ordering::SeqCst), 2);
    }
}
