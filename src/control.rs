//! The mission: what the daemon is trying to do (idle, seek a goal, hold after an
//! e-stop, wait for the camera) as a plain synchronous state machine, plus the
//! typed commands the HTTP API sends it ([`ControlCmd`], through a [`ControlHandle`]).
//!
//! It decides *whether* the robot may move and records the run's bookkeeping; it must
//! not pick primitives (the planner does), time masks (the executor does) or touch
//! the link. Every transition that must stop the robot says so in its [`Effects`].

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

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
    /// Something the daemon cannot recover from by itself (see the logs).
    Fault,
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
    /// The daemon went into fault.
    Fault,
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
            AbortReason::Fault => "fault",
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
    fn label(&self) -> &'static str {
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
    /// A goal or waypoint the planner can never reach (outside the tank minus
    /// the planner's margin), or a tolerance it cannot keep.
    #[error("{0}")]
    Unreachable(String),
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
/// `PUT /goal`, Zenoh's `brittlestar/<rig>/goal`) before the [`Mission`] checks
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

/// A goal that began: its id, what it asks and the label of its recording.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalStarted {
    pub id: GoalId,
    pub plan: GoalPlan,
    pub label: String,
}

/// What a transition asks the actor to do.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Effects {
    /// Abort the primitive in flight and command every SMA off.
    pub all_off: bool,
    /// A goal began (a recording starts).
    pub goal_started: Option<GoalStarted>,
    /// A new leg began towards this point: restart the navigator's attempt.
    pub leg_started: Option<GoalSpec>,
    /// A waypoint was reached (its index).
    pub waypoint_reached: Option<usize>,
    /// The goal ended (its recording ends).
    pub goal_ended: Option<GoalRecord>,
    /// A rest the planner chose is over: launch its primitive now.
    pub rest_over: bool,
}

/// Something that happened, for [`Mission::decide`].
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// `PUT /goal`, with an optional tag.
    SetGoal(GoalSpec, Option<String>),
    /// `PUT /mission`.
    SetMission {
        waypoints: Vec<Waypoint>,
        looped: bool,
        tag: Option<String>,
    },
    /// `DELETE /goal`.
    Cancel,
    /// `POST /stop`.
    Stop,
    /// `POST /resume`.
    Resume,
    /// `POST /primitives/{name}/run` accepted by the pilot.
    BeginManual,
    /// The planner launched a primitive for the goal.
    Launched,
    /// The primitive in flight (planned or manual) ended.
    PrimitiveDone,
    /// The latest measured distance to the active point.
    Progress { distance_m: f64 },
    /// The navigator found the robot within tolerance of the active point.
    Reached { distance_m: f64 },
    /// A followed marker moved away again.
    Unreached,
    /// The navigator gave up.
    GaveUp(AbortReason),
    /// A hold began or ended.
    Hold(HoldReason, bool),
    /// The planner chose to rest until then before its primitive.
    Rest { until: Instant },
    /// The primitive library is about to be swapped (SIGHUP).
    Reload,
    /// An unrecoverable fault.
    Fault(String),
    /// The daemon shuts down.
    Shutdown,
    /// Time passes (dwell ends, rest ends, a hold runs out).
    Tick,
}

/// How many ended goals [`Mission::history`] keeps.
pub const HISTORY_LEN: usize = 32;

/// The fixed limits the mission checks goals against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionLimits {
    /// Where the planner can bring the robot: the tank minus the planner's margin.
    pub reachable: Option<Rect>,
    /// The planner's tolerance: the default, and the least a waypoint may ask.
    pub tolerance_m: f64,
    /// A hold (link, camera, pose) longer than this aborts the goal.
    pub hold_abort_after: Duration,
    /// The most waypoints a mission may have.
    pub max_waypoints: usize,
}

impl Default for MissionLimits {
    fn default() -> Self {
        Self {
            reachable: None,
            tolerance_m: 0.03,
            hold_abort_after: Duration::from_secs(30),
            max_waypoints: 100,
        }
    }
}

/// The goal being worked on.
#[derive(Debug, Clone)]
struct Active {
    id: GoalId,
    plan: GoalPlan,
    tag: Option<String>,
    leg: usize,
    laps: u32,
    started: Instant,
    primitives: u32,
    reached: bool,
    dwell_until: Option<Instant>,
    distance_m: Option<f64>,
    waypoints_reached: usize,
    /// Set once the goal ended (a reached point goal stays shown until replaced
    /// or cleared).
    result: Option<GoalRecord>,
}

impl Active {
    fn leg_spec(&self) -> GoalSpec {
        match &self.plan {
            GoalPlan::Goal { goal } => *goal,
            GoalPlan::Mission { waypoints, .. } => {
                let w = waypoints[self.leg.min(waypoints.len().saturating_sub(1))];
                GoalSpec::Point {
                    x_m: w.x_m,
                    y_m: w.y_m,
                }
            }
        }
    }

    fn waypoint(&self) -> Option<Waypoint> {
        match &self.plan {
            GoalPlan::Goal { .. } => None,
            GoalPlan::Mission { waypoints, .. } => waypoints.get(self.leg).copied(),
        }
    }
}

/// The mission state machine: every decision about the goal's lifecycle, the
/// e-stop, holds, manual runs and rests, as [`Mission::decide`] on events and a
/// given `now`. The pilot turns channel messages into events and [`Effects`]
/// into actions.
#[derive(Debug, Clone)]
pub struct Mission {
    limits: MissionLimits,
    active: Option<Active>,
    next_id: GoalId,
    history: VecDeque<GoalRecord>,
    estop: bool,
    fault: Option<String>,
    holds: Vec<(HoldReason, Instant)>,
    manual_running: bool,
    in_flight: bool,
    resting_until: Option<Instant>,
}

impl Default for Mission {
    fn default() -> Self {
        Self::new()
    }
}

impl Mission {
    pub fn new() -> Self {
        Self::with_limits(MissionLimits::default())
    }

    pub fn with_limits(limits: MissionLimits) -> Self {
        Self {
            limits,
            active: None,
            next_id: 1,
            history: VecDeque::new(),
            estop: false,
            fault: None,
            holds: Vec::new(),
            manual_running: false,
            in_flight: false,
            resting_until: None,
        }
    }

    pub fn limits(&self) -> &MissionLimits {
        &self.limits
    }

    pub fn state(&self) -> MissionState {
        if self.fault.is_some() {
            MissionState::Fault
        } else if self.estop {
            MissionState::Estop
        } else if self.active.is_none() {
            if self.manual_running {
                MissionState::Manual
            } else {
                MissionState::Idle
            }
        } else if !self.holds.is_empty() {
            MissionState::Paused
        } else if self.active.as_ref().is_some_and(|a| a.reached) {
            MissionState::Reached
        } else {
            MissionState::Seeking
        }
    }

    /// The active point (the current waypoint of a mission) or the followed marker.
    pub fn goal(&self) -> Option<GoalSpec> {
        self.active.as_ref().map(Active::leg_spec)
    }

    /// The active goal's id.
    pub fn goal_id(&self) -> Option<GoalId> {
        self.active.as_ref().map(|a| a.id)
    }

    /// The tolerance of the active point.
    pub fn tolerance_m(&self) -> f64 {
        self.active
            .as_ref()
            .and_then(Active::waypoint)
            .and_then(|w| w.tolerance_m)
            .unwrap_or(self.limits.tolerance_m)
    }

    pub fn estop(&self) -> bool {
        self.estop
    }

    pub fn holds(&self) -> Vec<HoldReason> {
        self.holds.iter().map(|(r, _)| *r).collect()
    }

    /// The ended goals, oldest first (at most [`HISTORY_LEN`]).
    pub fn history(&self) -> &VecDeque<GoalRecord> {
        &self.history
    }

    /// The robot may be actuated by the planner now.
    pub fn may_move(&self) -> bool {
        self.state() == MissionState::Seeking
    }

    /// A rest the planner chose is being waited out.
    pub fn resting(&self) -> bool {
        self.resting_until.is_some()
    }

    pub fn manual_running(&self) -> bool {
        self.manual_running
    }

    pub fn fault_reason(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    /// The feedback on the active goal at `now`; `eta_s` from the planner's model.
    pub fn feedback(&self, now: Instant, eta_s: Option<f64>) -> Option<GoalFeedback> {
        let a = self.active.as_ref()?;
        Some(GoalFeedback {
            id: a.id,
            plan: a.plan.clone(),
            state: self.state(),
            active_waypoint: a.leg,
            laps: a.laps,
            tolerance_m: self.tolerance_m(),
            distance_m: a.distance_m,
            primitives: a.primitives,
            elapsed_s: a
                .result
                .as_ref()
                .map(|r| r.elapsed_s)
                .unwrap_or_else(|| now.saturating_duration_since(a.started).as_secs_f64()),
            eta_s: if a.result.is_some() || a.reached {
                None
            } else {
                eta_s
            },
            dwell_remaining_s: a
                .dwell_until
                .map(|t| t.saturating_duration_since(now).as_secs_f64()),
            result: a.result.clone(),
            tag: a.tag.clone(),
        })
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

    /// Refuses a point the planner can never bring the robot to.
    fn check_reachable(&self, what: &str, x: f64, y: f64) -> Result<(), ControlError> {
        let Some(r) = self.limits.reachable else {
            return Ok(());
        };
        if r.contains(Vec2::new(x, y)) {
            return Ok(());
        }
        Err(ControlError::Unreachable(format!(
            "{what} ({x}, {y}) m is outside the area the planner can reach (the tank minus \
             its margin): x_m must be in [{}, {}] and y_m in [{}, {}]",
            r.min.x, r.max.x, r.min.y, r.max.y
        )))
    }

    /// The one entry of the state machine: what `event` at `now` changes, and what
    /// the actor must do about it.
    pub fn decide(&mut self, event: Event, now: Instant) -> Result<Effects, ControlError> {
        match event {
            Event::SetGoal(goal, tag) => {
                if let Some(p) = goal.point() {
                    self.check_live()?;
                    self.check_reachable("the goal", p.x, p.y)?;
                }
                self.begin(GoalPlan::Goal { goal }, tag, now)
            }
            Event::SetMission {
                waypoints,
                looped,
                tag,
            } => {
                self.check_live()?;
                self.check_waypoints(&waypoints)?;
                self.begin(GoalPlan::Mission { waypoints, looped }, tag, now)
            }
            Event::Cancel => Ok(self.end_or_drop(GoalOutcome::Cancelled, None, now)),
            Event::Stop => {
                self.estop = true;
                self.manual_running = false;
                self.resting_until = None;
                let mut fx = self.end_or_drop(GoalOutcome::Aborted, Some(AbortReason::Safety), now);
                fx.all_off = true;
                Ok(fx)
            }
            Event::Resume => {
                if let Some(f) = &self.fault {
                    return Err(ControlError::Fault(f.clone()));
                }
                if !self.estop {
                    return Err(ControlError::NotStopped);
                }
                self.estop = false;
                Ok(Effects::default())
            }
            Event::BeginManual => {
                self.check_live()?;
                if self.active.is_some() {
                    return Err(ControlError::NotIdle(self.state()));
                }
                if self.manual_running || self.in_flight {
                    return Err(ControlError::Busy);
                }
                self.manual_running = true;
                self.in_flight = true;
                Ok(Effects::default())
            }
            Event::Launched => {
                self.in_flight = true;
                self.resting_until = None;
                if let Some(a) = self.active.as_mut().filter(|a| a.result.is_none()) {
                    a.primitives += 1;
                }
                Ok(Effects::default())
            }
            Event::PrimitiveDone => {
                self.in_flight = false;
                self.manual_running = false;
                Ok(Effects::default())
            }
            Event::Progress { distance_m } => {
                if let Some(a) = self.active.as_mut().filter(|a| a.result.is_none()) {
                    a.distance_m = Some(distance_m);
                }
                Ok(Effects::default())
            }
            Event::Reached { distance_m } => Ok(self.reached(distance_m, now)),
            Event::Unreached => {
                if let Some(a) = self.active.as_mut() {
                    if matches!(
                        a.plan,
                        GoalPlan::Goal {
                            goal: GoalSpec::Follow { .. }
                        }
                    ) {
                        a.reached = false;
                    }
                }
                Ok(Effects::default())
            }
            Event::GaveUp(reason) => {
                let mut fx = self.end_or_drop(GoalOutcome::Aborted, Some(reason), now);
                fx.all_off = true;
                Ok(fx)
            }
            Event::Hold(reason, on) => Ok(self.set_hold(reason, on, now)),
            Event::Rest { until } => {
                if self.may_move() {
                    self.resting_until = Some(until);
                }
                Ok(Effects::default())
            }
            Event::Reload => {
                if self.in_flight {
                    return Err(ControlError::Busy);
                }
                // The planner may change under the goal: the leg starts afresh.
                self.resting_until = None;
                let mut fx = Effects::default();
                if let Some(a) = self.active.as_ref().filter(|a| a.result.is_none()) {
                    fx.leg_started = Some(a.leg_spec());
                }
                Ok(fx)
            }
            Event::Fault(why) => {
                self.fault = Some(why);
                self.manual_running = false;
                self.resting_until = None;
                let mut fx = self.end_or_drop(GoalOutcome::Aborted, Some(AbortReason::Fault), now);
                fx.all_off = true;
                Ok(fx)
            }
            Event::Shutdown => {
                self.manual_running = false;
                let mut fx =
                    self.end_or_drop(GoalOutcome::Aborted, Some(AbortReason::Shutdown), now);
                fx.all_off = true;
                Ok(fx)
            }
            Event::Tick => Ok(self.tick(now)),
        }
    }

    fn check_waypoints(&self, waypoints: &[Waypoint]) -> Result<(), ControlError> {
        if waypoints.is_empty() {
            return Err(ControlError::Unreachable(
                "a mission needs at least one waypoint".into(),
            ));
        }
        if waypoints.len() > self.limits.max_waypoints {
            return Err(ControlError::Unreachable(format!(
                "a mission has at most {} waypoints, this one has {}",
                self.limits.max_waypoints,
                waypoints.len()
            )));
        }
        for (i, w) in waypoints.iter().enumerate() {
            if !(w.x_m.is_finite() && w.y_m.is_finite()) {
                return Err(ControlError::Unreachable(format!(
                    "waypoint {i}: x_m and y_m must be finite"
                )));
            }
            self.check_reachable(&format!("waypoint {i}"), w.x_m, w.y_m)?;
            if let Some(t) = w.tolerance_m {
                if !(t.is_finite() && t >= self.limits.tolerance_m && t <= 0.5) {
                    return Err(ControlError::Unreachable(format!(
                        "waypoint {i}: tolerance_m must be in [{}, 0.5] m (the planner's \
                         tolerance is the least it keeps), got {t}",
                        self.limits.tolerance_m
                    )));
                }
            }
            if !(w.dwell_s.is_finite() && (0.0..=3600.0).contains(&w.dwell_s)) {
                return Err(ControlError::Unreachable(format!(
                    "waypoint {i}: dwell_s must be in [0, 3600] s, got {}",
                    w.dwell_s
                )));
            }
        }
        Ok(())
    }

    fn begin(
        &mut self,
        plan: GoalPlan,
        tag: Option<String>,
        now: Instant,
    ) -> Result<Effects, ControlError> {
        self.check_live()?;
        let mut fx = self.end_or_drop(GoalOutcome::Superseded, None, now);
        if self.manual_running {
            fx.all_off = true;
            self.manual_running = false;
        }
        self.resting_until = None;
        let id = self.next_id;
        self.next_id += 1;
        let a = Active {
            id,
            plan: plan.clone(),
            tag: tag.clone(),
            leg: 0,
            laps: 0,
            started: now,
            primitives: 0,
            reached: false,
            dwell_until: None,
            distance_m: None,
            waypoints_reached: 0,
            result: None,
        };
        fx.leg_started = Some(a.leg_spec());
        let label = match &tag {
            Some(t) => format!("{}-{}", plan.label(), t),
            None => plan.label().to_string(),
        };
        fx.goal_started = Some(GoalStarted { id, plan, label });
        self.active = Some(a);
        Ok(fx)
    }

    /// Ends the active goal with `outcome` (when it has not ended already) and
    /// drops it. A goal that ended earlier (a reached point) is dropped silently.
    fn end_or_drop(
        &mut self,
        outcome: GoalOutcome,
        reason: Option<AbortReason>,
        now: Instant,
    ) -> Effects {
        let mut fx = Effects::default();
        self.resting_until = None;
        if let Some(mut a) = self.active.take() {
            if a.result.is_none() {
                fx.goal_ended = Some(self.finish(&mut a, outcome, reason, now));
            }
            fx.all_off = true;
        }
        fx
    }

    fn finish(
        &mut self,
        a: &mut Active,
        outcome: GoalOutcome,
        reason: Option<AbortReason>,
        now: Instant,
    ) -> GoalRecord {
        let rec = GoalRecord {
            id: a.id,
            plan: a.plan.clone(),
            outcome,
            reason,
            primitives: a.primitives,
            elapsed_s: now.saturating_duration_since(a.started).as_secs_f64(),
            waypoints_reached: a.waypoints_reached,
            final_distance_m: a.distance_m,
            tag: a.tag.clone(),
        };
        a.result = Some(rec.clone());
        a.dwell_until = None;
        if self.history.len() >= HISTORY_LEN {
            self.history.pop_front();
        }
        self.history.push_back(rec.clone());
        rec
    }

    fn reached(&mut self, distance_m: f64, now: Instant) -> Effects {
        let mut fx = Effects::default();
        if self.state() != MissionState::Seeking {
            return fx;
        }
        let Some(mut a) = self.active.take() else {
            return fx;
        };
        a.reached = true;
        a.distance_m = Some(distance_m);
        self.resting_until = None;
        match &a.plan {
            GoalPlan::Goal {
                goal: GoalSpec::Point { .. },
            } => {
                a.waypoints_reached = 1;
                fx.goal_ended = Some(self.finish(&mut a, GoalOutcome::Reached, None, now));
            }
            // A followed marker keeps being watched.
            GoalPlan::Goal {
                goal: GoalSpec::Follow { .. },
            } => {}
            GoalPlan::Mission { .. } => {
                a.waypoints_reached += 1;
                fx.waypoint_reached = Some(a.leg);
                let dwell = a.waypoint().map_or(0.0, |w| w.dwell_s);
                a.dwell_until = Some(now + Duration::from_secs_f64(dwell));
            }
        }
        self.active = Some(a);
        // A waypoint without dwell moves on at once.
        let more = self.tick(now);
        merge(&mut fx, more);
        fx
    }

    /// Sets or clears one hold. Setting a new hold while moving asks for all-off.
    fn set_hold(&mut self, reason: HoldReason, on: bool, now: Instant) -> Effects {
        let mut fx = Effects::default();
        let had = self.holds.iter().any(|(r, _)| *r == reason);
        if on && !had {
            self.holds.push((reason, now));
            fx.all_off = true;
            self.manual_running = false;
            self.resting_until = None;
        } else if !on && had {
            self.holds.retain(|(r, _)| *r != reason);
        }
        fx
    }

    fn tick(&mut self, now: Instant) -> Effects {
        let mut fx = Effects::default();
        if self.resting_until.is_some_and(|t| now >= t) {
            self.resting_until = None;
            if self.may_move() {
                fx.rest_over = true;
            }
        }
        // A hold that lasts too long gives the goal up.
        let live = self.active.as_ref().is_some_and(|a| a.result.is_none());
        if live {
            let expired = self
                .holds
                .iter()
                .find(|(_, since)| {
                    now.saturating_duration_since(*since) >= self.limits.hold_abort_after
                })
                .map(|(r, _)| *r);
            if let Some(r) = expired {
                let reason = match r {
                    HoldReason::LinkDown => AbortReason::Link,
                    _ => AbortReason::Camera,
                };
                let more = self.end_or_drop(GoalOutcome::Aborted, Some(reason), now);
                merge(&mut fx, more);
                fx.all_off = true;
                return fx;
            }
        }
        // Dwell over at a reached waypoint: the next one, or the end.
        let dwell_over = self.state() == MissionState::Reached
            && self
                .active
                .as_ref()
                .and_then(|a| a.dwell_until)
                .is_some_and(|t| now >= t);
        if dwell_over {
            let Some(mut a) = self.active.take() else {
                return fx;
            };
            a.dwell_until = None;
            let (n, looped) = match &a.plan {
                GoalPlan::Mission { waypoints, looped } => (waypoints.len(), *looped),
                GoalPlan::Goal { .. } => (1, false),
            };
            if a.leg + 1 < n || looped {
                a.leg += 1;
                if a.leg >= n {
                    a.leg = 0;
                    a.laps += 1;
                }
                a.reached = false;
                a.distance_m = None;
                fx.leg_started = Some(a.leg_spec());
            } else {
                fx.goal_ended = Some(self.finish(&mut a, GoalOutcome::Reached, None, now));
            }
            self.active = Some(a);
        }
        fx
    }
}

fn merge(into: &mut Effects, more: Effects) {
    into.all_off |= more.all_off;
    into.rest_over |= more.rest_over;
    if more.goal_started.is_some() {
        into.goal_started = more.goal_started;
    }
    if more.leg_started.is_some() {
        into.leg_started = more.leg_started;
    }
    if more.waypoint_reached.is_some() {
        into.waypoint_reached = more.waypoint_reached;
    }
    if more.goal_ended.is_some() {
        into.goal_ended = more.goal_ended;
    }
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
    /// Fault injection (tests only): the mission actor is busy (blocks) for this
    /// long, as under a slow disk or a starved machine, to show that an e-stop
    /// does not wait for it.
    InjectStall(Duration),
    /// Re-read the primitive library (SIGHUP); refused while a primitive runs.
    ReloadPrimitives(oneshot::Sender<Result<usize, crate::primitives::validate::ReloadError>>),
    /// `GET /planner` (`None`) or `PUT /planner` (switch; only with no goal set).
    /// The answer is the planner in use after it.
    Planner(
        Option<crate::planner::PlannerKind>,
        oneshot::Sender<Result<crate::planner::PlannerKind, ControlError>>,
    ),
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
/// daemon's latches the safety supervisor and sends all-off to the link at once,
/// so a stop reaches the port even while the actor is busy with something else.
pub trait EstopPath: Send + Sync + std::fmt::Debug {
    /// Latch and all-off; must not block (it runs on an HTTP handler).
    fn trip(&self);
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
    /// E-stop: first the direct path (the robot goes off without waiting for the
    /// actor), then the actor's own stop (mission state, the primitive in flight);
    /// answered when the actor has taken it.
    pub async fn stop(&self) -> Result<(), ControlError> {
        if let Some(path) = &self.estop {
            path.trip();
        }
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
    /// The planner in use; with `Some(kind)`, switches to it first (refused while
    /// a goal is set or a primitive runs; a planner switched away from keeps what
    /// it learned for when it is chosen again).
    pub async fn planner(
        &self,
        kind: Option<crate::planner::PlannerKind>,
    ) -> Result<crate::planner::PlannerKind, ControlError> {
        self.ask(|r| ControlCmd::Planner(kind, r)).await?
    }
    /// Fault injection for tests: makes the mission actor panic.
    pub async fn inject_panic(&self) {
        let _ = self.tx.send(ControlCmd::InjectPanic).await;
    }
    /// Fault injection (tests only): the mission actor blocks for good.
    pub async fn inject_wedge(&self) {
        let _ = self.tx.send(ControlCmd::InjectWedge).await;
    }
    /// Fault injection (tests only): the mission actor blocks for `d`.
    pub async fn inject_stall(&self, d: Duration) {
        let _ = self.tx.send(ControlCmd::InjectStall(d)).await;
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

    /// A fake clock: `at(s)` is `s` seconds after an arbitrary origin.
    struct Clock(Instant);
    impl Clock {
        fn new() -> Self {
            Self(Instant::now())
        }
        fn at(&self, s: f64) -> Instant {
            self.0 + Duration::from_secs_f64(s)
        }
    }

    fn limits() -> MissionLimits {
        MissionLimits {
            reachable: Some(Rect {
                min: Vec2::new(-0.38, -0.18),
                max: Vec2::new(0.38, 0.18),
            }),
            tolerance_m: 0.03,
            hold_abort_after: Duration::from_secs(10),
            max_waypoints: 10,
        }
    }

    fn wp(x: f64, y: f64, dwell_s: f64) -> Waypoint {
        Waypoint {
            x_m: x,
            y_m: y,
            tolerance_m: None,
            dwell_s,
        }
    }

    fn ok(m: &mut Mission, e: Event, now: Instant) -> Effects {
        m.decide(e, now).unwrap()
    }

    #[test]
    fn goal_set_gets_an_id_and_starts_a_leg() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        assert_eq!(m.state(), MissionState::Idle);
        let fx = ok(&mut m, Event::SetGoal(P, Some("t1".into())), c.at(0.0));
        let started = fx.goal_started.expect("started");
        assert_eq!(started.id, 1);
        assert_eq!(started.label, "goal-t1");
        assert_eq!(fx.leg_started, Some(P));
        assert_eq!(m.state(), MissionState::Seeking);
        assert!(m.may_move());
        let fx = ok(&mut m, Event::SetGoal(P, None), c.at(1.0));
        assert_eq!(fx.goal_started.unwrap().id, 2, "ids increase");
    }

    #[test]
    fn reached_ends_with_primitives_and_elapsed() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        for i in 0..3 {
            ok(&mut m, Event::Launched, c.at(f64::from(i)));
            ok(&mut m, Event::PrimitiveDone, c.at(f64::from(i) + 0.5));
        }
        ok(&mut m, Event::Progress { distance_m: 0.05 }, c.at(3.0));
        let fb = m.feedback(c.at(3.0), Some(4.0)).unwrap();
        assert_eq!(
            (fb.primitives, fb.distance_m, fb.eta_s),
            (3, Some(0.05), Some(4.0))
        );
        assert!((fb.elapsed_s - 3.0).abs() < 1e-9);
        let fx = ok(&mut m, Event::Reached { distance_m: 0.02 }, c.at(4.0));
        let r = fx.goal_ended.expect("ended");
        assert_eq!(r.outcome, GoalOutcome::Reached);
        assert_eq!(r.reason, None);
        assert_eq!(r.primitives, 3);
        assert_eq!(r.final_distance_m, Some(0.02));
        assert!((r.elapsed_s - 4.0).abs() < 1e-9);
        assert_eq!(m.state(), MissionState::Reached);
        assert!(!m.may_move());
        // Clearing a goal that ended already records nothing more.
        let fx = ok(&mut m, Event::Cancel, c.at(5.0));
        assert_eq!(fx.goal_ended, None);
        assert_eq!(m.state(), MissionState::Idle);
        assert_eq!(m.history().len(), 1);
    }

    #[test]
    fn cancelled_and_superseded() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(&mut m, Event::SetGoal(P, None), c.at(1.0));
        assert_eq!(fx.goal_ended.unwrap().outcome, GoalOutcome::Superseded);
        assert!(fx.all_off, "the old goal's primitive stops");
        assert_eq!(fx.goal_started.unwrap().id, 2);
        let fx = ok(&mut m, Event::Cancel, c.at(2.0));
        assert!(fx.all_off);
        let r = fx.goal_ended.unwrap();
        assert_eq!((r.id, r.outcome), (2, GoalOutcome::Cancelled));
        assert_eq!(m.state(), MissionState::Idle);
        // Idempotent.
        assert_eq!(ok(&mut m, Event::Cancel, c.at(3.0)), Effects::default());
        let h: Vec<_> = m.history().iter().map(|r| (r.id, r.outcome)).collect();
        assert_eq!(
            h,
            [(1, GoalOutcome::Superseded), (2, GoalOutcome::Cancelled)]
        );
    }

    #[test]
    fn stall_and_bounds_abort_with_their_reason() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        for (reason, id) in [
            (AbortReason::Stall, 1),
            (AbortReason::TankBounds, 2),
            (AbortReason::MaxPrimitives, 3),
        ] {
            ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
            let fx = ok(&mut m, Event::GaveUp(reason), c.at(1.0));
            assert!(fx.all_off);
            let r = fx.goal_ended.unwrap();
            assert_eq!(
                (r.id, r.outcome, r.reason),
                (id, GoalOutcome::Aborted, Some(reason))
            );
            assert_eq!(m.state(), MissionState::Idle, "the goal is dropped");
        }
    }

    #[test]
    fn unreachable_goals_and_waypoints_are_refused_naming_the_rectangle() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        let corner = GoalSpec::Point { x_m: 0.5, y_m: 0.3 };
        let e = m
            .decide(Event::SetGoal(corner, None), c.at(0.0))
            .unwrap_err();
        assert_eq!(e.http_status(), 422);
        assert!(e.to_string().contains("[-0.38, 0.38]"), "{e}");
        assert_eq!(m.state(), MissionState::Idle);
        let e = m
            .decide(
                Event::SetMission {
                    waypoints: vec![wp(0.0, 0.0, 0.0), wp(0.0, 0.25, 0.0)],
                    looped: false,
                    tag: None,
                },
                c.at(0.0),
            )
            .unwrap_err();
        assert!(e.to_string().contains("waypoint 1"), "{e}");
        let tight = Waypoint {
            tolerance_m: Some(0.01),
            ..wp(0.0, 0.0, 0.0)
        };
        let e = m
            .decide(
                Event::SetMission {
                    waypoints: vec![tight],
                    looped: false,
                    tag: None,
                },
                c.at(0.0),
            )
            .unwrap_err();
        assert!(e.to_string().contains("tolerance_m"), "{e}");
        assert!(m.history().is_empty(), "nothing started");
    }

    #[test]
    fn estop_aborts_for_safety_and_latches_until_resume() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(&mut m, Event::Stop, c.at(1.0));
        assert!(fx.all_off);
        let r = fx.goal_ended.unwrap();
        assert_eq!(
            (r.outcome, r.reason),
            (GoalOutcome::Aborted, Some(AbortReason::Safety))
        );
        assert_eq!(m.state(), MissionState::Estop);
        assert_eq!(
            m.decide(Event::SetGoal(P, None), c.at(2.0)),
            Err(ControlError::EstopLatched)
        );
        assert_eq!(
            m.decide(Event::BeginManual, c.at(2.0)),
            Err(ControlError::EstopLatched)
        );
        ok(&mut m, Event::Resume, c.at(3.0));
        assert_eq!(
            m.state(),
            MissionState::Idle,
            "resume never restarts motion"
        );
        assert_eq!(
            m.decide(Event::Resume, c.at(4.0)),
            Err(ControlError::NotStopped)
        );
    }

    #[test]
    fn link_loss_holds_then_aborts_after_the_hold_limit() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(&mut m, Event::Hold(HoldReason::LinkDown, true), c.at(1.0));
        assert!(fx.all_off);
        assert_eq!(m.state(), MissionState::Paused);
        assert_eq!(ok(&mut m, Event::Tick, c.at(10.9)).goal_ended, None);
        // Back in time: the goal goes on.
        ok(
            &mut m,
            Event::Hold(HoldReason::LinkDown, false),
            c.at(10.95),
        );
        assert_eq!(m.state(), MissionState::Seeking);
        ok(&mut m, Event::Hold(HoldReason::LinkDown, true), c.at(20.0));
        let fx = ok(&mut m, Event::Tick, c.at(30.0));
        let r = fx.goal_ended.expect("aborted");
        assert_eq!(r.reason, Some(AbortReason::Link));
        assert!(fx.all_off);
        assert_eq!(m.state(), MissionState::Idle, "the goal is dropped");
        assert_eq!(
            m.holds(),
            [HoldReason::LinkDown],
            "the hold stays until the link is back"
        );
    }

    #[test]
    fn pose_loss_holds_and_aborts_as_camera() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(&mut m, Event::Hold(HoldReason::PoseStale, true), c.at(0.0));
        assert!(fx.all_off);
        assert!(!m.may_move());
        // A second report of the same hold is not a new transition.
        assert!(!ok(&mut m, Event::Hold(HoldReason::PoseStale, true), c.at(5.0)).all_off);
        let fx = ok(&mut m, Event::Tick, c.at(10.0));
        assert_eq!(fx.goal_ended.unwrap().reason, Some(AbortReason::Camera));
    }

    #[test]
    fn rest_waits_then_asks_for_the_launch_and_a_hold_cancels_it() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        ok(&mut m, Event::Rest { until: c.at(3.0) }, c.at(0.0));
        assert!(m.resting());
        assert!(!ok(&mut m, Event::Tick, c.at(2.9)).rest_over);
        assert!(ok(&mut m, Event::Tick, c.at(3.0)).rest_over);
        assert!(!m.resting());
        ok(&mut m, Event::Rest { until: c.at(6.0) }, c.at(4.0));
        ok(&mut m, Event::Hold(HoldReason::CameraLost, true), c.at(4.5));
        assert!(!m.resting(), "a hold drops the rest");
        ok(
            &mut m,
            Event::Hold(HoldReason::CameraLost, false),
            c.at(5.0),
        );
        assert!(!ok(&mut m, Event::Tick, c.at(7.0)).rest_over);
    }

    #[test]
    fn reload_is_refused_in_flight_and_restarts_the_leg() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        ok(&mut m, Event::Launched, c.at(0.0));
        assert_eq!(m.decide(Event::Reload, c.at(1.0)), Err(ControlError::Busy));
        ok(&mut m, Event::PrimitiveDone, c.at(2.0));
        let fx = ok(&mut m, Event::Reload, c.at(3.0));
        assert_eq!(fx.leg_started, Some(P));
        assert_eq!(m.state(), MissionState::Seeking);
    }

    #[test]
    fn manual_run_is_its_own_state_and_only_when_idle() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::BeginManual, c.at(0.0));
        assert_eq!(m.state(), MissionState::Manual);
        assert_eq!(
            m.decide(Event::BeginManual, c.at(0.1)),
            Err(ControlError::Busy)
        );
        ok(&mut m, Event::PrimitiveDone, c.at(1.0));
        assert_eq!(m.state(), MissionState::Idle);
        ok(&mut m, Event::SetGoal(P, None), c.at(2.0));
        assert!(matches!(
            m.decide(Event::BeginManual, c.at(2.0)),
            Err(ControlError::NotIdle(_))
        ));
        // A goal set while a manual primitive moves stops it.
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::BeginManual, c.at(0.0));
        assert!(ok(&mut m, Event::SetGoal(P, None), c.at(0.5)).all_off);
    }

    #[test]
    fn waypoints_run_in_order_with_dwell_and_end_reached() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        let pts = vec![wp(0.1, 0.0, 2.0), wp(0.1, 0.1, 0.0), wp(0.0, 0.1, 1.0)];
        let fx = ok(
            &mut m,
            Event::SetMission {
                waypoints: pts.clone(),
                looped: false,
                tag: None,
            },
            c.at(0.0),
        );
        assert_eq!(fx.goal_started.unwrap().label, "mission");
        assert_eq!(m.goal(), Some(GoalSpec::Point { x_m: 0.1, y_m: 0.0 }));
        let fx = ok(&mut m, Event::Reached { distance_m: 0.01 }, c.at(5.0));
        assert_eq!(fx.waypoint_reached, Some(0));
        assert_eq!(fx.leg_started, None, "dwelling first");
        assert_eq!(m.state(), MissionState::Reached);
        let fb = m.feedback(c.at(6.0), None).unwrap();
        assert_eq!(fb.active_waypoint, 0);
        assert!((fb.dwell_remaining_s.unwrap() - 1.0).abs() < 1e-9);
        let fx = ok(&mut m, Event::Tick, c.at(7.0));
        assert_eq!(fx.leg_started, Some(GoalSpec::Point { x_m: 0.1, y_m: 0.1 }));
        assert_eq!(m.state(), MissionState::Seeking);
        // No dwell: straight on to the third.
        let fx = ok(&mut m, Event::Reached { distance_m: 0.02 }, c.at(9.0));
        assert_eq!(fx.waypoint_reached, Some(1));
        assert_eq!(fx.leg_started, Some(GoalSpec::Point { x_m: 0.0, y_m: 0.1 }));
        assert_eq!(m.feedback(c.at(9.0), None).unwrap().active_waypoint, 2);
        ok(&mut m, Event::Reached { distance_m: 0.02 }, c.at(12.0));
        assert_eq!(ok(&mut m, Event::Tick, c.at(12.5)).goal_ended, None);
        let fx = ok(&mut m, Event::Tick, c.at(13.0));
        let r = fx.goal_ended.expect("course done");
        assert_eq!((r.outcome, r.waypoints_reached), (GoalOutcome::Reached, 3));
        assert!((r.elapsed_s - 13.0).abs() < 1e-9);
    }

    #[test]
    fn a_looped_mission_wraps_and_counts_laps() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(
            &mut m,
            Event::SetMission {
                waypoints: vec![wp(0.1, 0.0, 0.0), wp(0.0, 0.0, 0.0)],
                looped: true,
                tag: None,
            },
            c.at(0.0),
        );
        ok(&mut m, Event::Reached { distance_m: 0.0 }, c.at(1.0));
        let fx = ok(&mut m, Event::Reached { distance_m: 0.0 }, c.at(2.0));
        assert_eq!(fx.leg_started, Some(GoalSpec::Point { x_m: 0.1, y_m: 0.0 }));
        assert_eq!(m.feedback(c.at(2.0), None).unwrap().laps, 1);
        assert_eq!(fx.goal_ended, None);
    }

    #[test]
    fn follow_goal_is_not_ended_by_reaching() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        let f = GoalSpec::Follow {
            follow: FollowTarget::GoalMarker,
        };
        ok(&mut m, Event::SetGoal(f, None), c.at(0.0));
        assert_eq!(
            ok(&mut m, Event::Reached { distance_m: 0.0 }, c.at(1.0)).goal_ended,
            None
        );
        assert_eq!(m.state(), MissionState::Reached);
        ok(&mut m, Event::Unreached, c.at(2.0));
        assert_eq!(m.state(), MissionState::Seeking);
    }

    #[test]
    fn history_keeps_the_last_n() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        for i in 0..(HISTORY_LEN + 5) {
            ok(&mut m, Event::SetGoal(P, None), c.at(i as f64));
        }
        ok(&mut m, Event::Cancel, c.at(100.0));
        assert_eq!(m.history().len(), HISTORY_LEN);
        assert_eq!(m.history().back().unwrap().outcome, GoalOutcome::Cancelled);
    }

    #[test]
    fn state_names_are_the_status_documents_strings() {
        use MissionState as S;
        for s in [
            S::Idle,
            S::Manual,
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
    fn fault_and_shutdown_abort_and_fault_is_terminal() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(
            &mut m,
            Event::Fault("link protocol version mismatch".into()),
            c.at(1.0),
        );
        assert!(fx.all_off);
        assert_eq!(fx.goal_ended.unwrap().reason, Some(AbortReason::Fault));
        assert_eq!(m.state(), MissionState::Fault);
        assert!(matches!(
            m.decide(Event::SetGoal(P, None), c.at(2.0)),
            Err(ControlError::Fault(_))
        ));
        assert!(matches!(
            m.decide(Event::Resume, c.at(2.0)),
            Err(ControlError::Fault(_))
        ));
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(&mut m, Event::Shutdown, c.at(1.0));
        assert_eq!(fx.goal_ended.unwrap().reason, Some(AbortReason::Shutdown));
    }

    #[derive(Debug, Default)]
    struct CountingPath(std::sync::atomic::AtomicU32);
    impl EstopPath for CountingPath {
        fn trip(&self) {
            self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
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
        // The actor has not read its queue yet, and the path is already tripped.
        let cmd = rx.recv().await.expect("the stop is queued too");
        assert_eq!(path.0.load(std::sync::atomic::Ordering::SeqCst), 1);
        assert!(!stop.is_finished(), "answered before the actor took it");
        let ControlCmd::Stop(reply) = cmd else {
            panic!("not a stop: {cmd:?}");
        };
        reply.send(Ok(())).unwrap();
        assert_eq!(stop.await.unwrap(), Ok(()));
        // Other commands do not trip it.
        let other = tokio::spawn(async move { handle.clear_goal().await });
        let _ = rx.recv().await;
        other.abort();
        assert_eq!(path.0.load(std::sync::atomic::Ordering::SeqCst), 1);
    }
}
