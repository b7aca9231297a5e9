//! The pilot core: Algorithm 1's closed loop as one synchronous state machine,
//! driven by the daemon's actor in real time and by the headless tools
//! (`sim-bench`, and whatever else runs the robot on a simulated clock) alike.
//!
//! [`PilotCore::handle`] takes what happened ([`Input`]: a camera sample, the link
//! going up or down, a primitive's end, a tick) and the time it happened; the
//! command methods take what a user asked (goal, mission, stop, resume, planner
//! switch, a primitive by hand). Both leave what must be done as [`Output`]s
//! (launch a primitive with its decision basis, abort the one in flight, all-off,
//! record, persist the learned estimate), drained with [`PilotCore::drain`]. It owns
//! the [`Mission`] (the goal's lifecycle), the [`Navigator`] (planner and
//! transition model) and the measurement of every primitive, and decides in one
//! place each: when a goal is reached ([`Navigator::next`] at the active point's
//! tolerance), when a primitive is measured (the first pose captured after its
//! settle tail), when the robot rests and when it is held (camera, pose, link).
//!
//! It must not read a clock (`now` is always an argument), touch the link, the
//! camera, a file or a channel, or time masks: the executor plays a launched
//! primitive through the safety supervisor and reports back with
//! [`Input::FlightEnded`].

mod commands;
pub mod headless;
pub mod mission;
mod trials;
mod views;

use std::sync::Arc;
use std::time::{Duration, Instant};

use tracing::{debug, info, warn};

use crate::trial;
pub use crate::trial::{TrialPlan, TrialState, TrialView};
pub use mission::{Effects, Event, GoalStarted, Mission, MissionLimits, HISTORY_LEN};

use crate::control::{
    AbortReason, ControlError, GoalFeedback, GoalOutcome, GoalPlan, GoalRecord, GoalSpec,
    HoldReason, MissionState, PrimitiveInfo,
};
use crate::geometry::{Pose2, Rect, Vec2};
use crate::planner::{self, Choice, LearnedModel, Navigator, Next, PlannerConfig, PlannerKind};
use crate::primitives::executor::{DecisionBasis, RunOutcome};
use crate::primitives::{Primitive, PrimitiveLibrary};
use crate::recorder::RecordEvent;
use crate::status::{PrimitiveOutcome, PrimitiveRun};

/// A followed goal marker farther than this many tolerances from a reached robot
/// is sought again.
const FOLLOW_RESEEK: f64 = 1.5;

/// What the core needs to know of the configuration.
#[derive(Debug, Clone)]
pub struct PilotSettings {
    pub planner: PlannerConfig,
    /// The tank floor, world frame.
    pub tank: Rect,
    /// A pose older than this holds the robot.
    pub pose_timeout: Duration,
    /// No camera sample for this long holds the robot (camera lost).
    pub camera_timeout: Duration,
    /// What goals are checked against.
    pub limits: MissionLimits,
}

impl PilotSettings {
    /// The settings of a loaded config: the planner's reachable rectangle is the
    /// tank minus the planner's margin, the mission's tolerance the planner's.
    pub fn from_config(config: &crate::config::Config) -> Self {
        let tank = config.tank.floor();
        let m = config.planner.tank_margin_m;
        let reachable = Rect {
            min: tank.min + Vec2::new(m, m),
            max: tank.max - Vec2::new(m, m),
        };
        let pose_timeout = Duration::from_millis(u64::from(config.safety.pose_timeout_ms));
        Self {
            planner: config.planner.clone(),
            tank,
            pose_timeout,
            camera_timeout: pose_timeout.max(Duration::from_millis(500)),
            limits: MissionLimits {
                reachable: Some(reachable),
                tolerance_m: config.planner.tolerance_m,
                ..MissionLimits::default()
            },
        }
    }
}

/// One camera sample, as the core sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// When the frame was captured.
    pub captured_at: Instant,
    /// The robot's pose and quality, when its markers were seen in this frame.
    pub robot: Option<(Pose2, f64)>,
    /// The goal marker, when seen.
    pub goal: Option<Vec2>,
}

/// How a primitive's flight ended, as the executor reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightEnd {
    pub outcome: RunOutcome,
}

/// Something that happened.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A camera sample.
    Sample(Sample),
    /// The link is up (or not).
    Link { up: bool },
    /// The link was lost: the primitive in flight is abandoned.
    LinkLost,
    /// The executor finished the primitive in flight (its closing all-off sent).
    FlightEnded(FlightEnd),
    /// Time passes (holds, rests, dwells).
    Tick,
}

/// A primitive to play now.
#[derive(Debug, Clone)]
pub struct Launch {
    /// Its index in the library.
    pub index: usize,
    pub primitive: Primitive,
    /// The frame it was decided on (planned primitives only): the start of the
    /// frame-to-mask latency, carried to the first mask.
    pub basis: Option<DecisionBasis>,
}

/// Something the core asks its driver to do.
#[derive(Debug, Clone)]
pub enum Output {
    /// Play this primitive through the executor, then report
    /// [`Input::FlightEnded`].
    Launch(Launch),
    /// Abort the primitive in flight: the executor ends it with its closing
    /// all-off.
    Abort,
    /// Nothing is in flight: command every SMA off.
    AllOff,
    /// Write this to the recording.
    Record(RecordEvent),
    /// Persist the learned estimate (after each measured primitive).
    SaveLearned(LearnedModel),
    /// The primitives changed under the learned estimate: keep its file aside.
    SetAsideLearned,
}

/// A primitive in the air.
#[derive(Debug, Clone, Copy)]
struct Flight {
    index: usize,
    before: Pose2,
    predicted: Pose2,
    started: Instant,
    /// Started by hand (no goal): measured and recorded, not learned from.
    manual: bool,
    /// An iteration of this trial (`index` is into the trial's plan, not the
    /// library).
    trial: Option<u64>,
}

/// A flight about to be launched (by `decide`, the one place that launches):
/// planned, asked for by hand, or a trial's iteration.
#[derive(Debug, Clone)]
struct Takeoff {
    /// The library's primitive (a trial's: its plan's).
    primitive: Primitive,
    flight: Flight,
    basis: Option<DecisionBasis>,
}

impl Takeoff {
    /// A primitive by hand (or a trial's iteration) from `before`: nothing
    /// predicted, no decision basis.
    fn manual(
        primitive: Primitive,
        index: usize,
        before: Pose2,
        trial: Option<u64>,
        now: Instant,
    ) -> Self {
        let flight = Flight {
            index,
            before,
            predicted: before,
            started: now,
            manual: true,
            trial,
        };
        Self {
            primitive,
            flight,
            basis: None,
        }
    }
}

/// A primitive that ended, waiting for a pose captured after its settle tail.
#[derive(Debug, Clone)]
struct Measuring {
    flight: Flight,
    /// The first pose captured at or after this measures it.
    settled_at: Instant,
    /// The recording's outcome text ([`outcome_label`]).
    outcome: String,
    duration_s: f64,
}

/// A choice the planner asked to rest before.
#[derive(Debug, Clone, Copy)]
struct Rest {
    choice: Choice,
    pose: Pose2,
    until: Instant,
    basis: DecisionBasis,
}

/// The latest pose: where, how sure, when captured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFix {
    pub pose: Pose2,
    pub quality: f64,
    pub at: Instant,
}

/// What the core knows, for the status document.
#[derive(Debug, Clone)]
pub struct CoreView<'a> {
    pub state: MissionState,
    pub feedback: Option<GoalFeedback>,
    pub goals: &'a std::collections::VecDeque<GoalRecord>,
    pub goal: Option<GoalSpec>,
    pub goal_point: Option<Vec2>,
    pub estop: bool,
    pub last_pose: Option<PoseFix>,
    pub primitives_run: u64,
    pub last_primitive: Option<&'a PrimitiveRun>,
    /// A primitive is being played (or wound down after a cancel).
    pub primitive_running: bool,
}

/// The pilot core. See the module documentation.
pub struct PilotCore {
    settings: PilotSettings,
    mission: Mission,
    library: Arc<PrimitiveLibrary>,
    navigator: Navigator,
    /// Planners switched away from (`PUT /planner`), each with what it learned.
    parked: Vec<(PlannerKind, Box<dyn planner::Planner>)>,
    /// Whether the learned estimate persists (the driver owns the file).
    persist_learned: bool,
    flight: Option<Flight>,
    /// A primitive asked for by hand (`POST /primitives/{name}/run`): the
    /// command's own `decide` launches it, in the same turn.
    by_hand: Option<Takeoff>,
    measuring: Option<Measuring>,
    rest: Option<Rest>,
    last_pose: Option<PoseFix>,
    last_sample: Option<Sample>,
    /// Whether the input being handled is a camera sample (a decision on it is
    /// timed from the frame's capture; any other, from the input's arrival).
    on_frame: bool,
    link_up: bool,
    primitives_run: u64,
    last_primitive: Option<PrimitiveRun>,
    /// The current or last trial (`POST /trial`), and the next trial's id.
    trial: Option<trial::TrialRun>,
    trial_ids: u64,
    out: Vec<Output>,
}

impl PilotCore {
    /// A core over `library` with `planner` (built by the driver, which owns the
    /// learned estimate's file: `persist_learned` says whether it wants
    /// [`Output::SaveLearned`]).
    pub fn new(
        settings: PilotSettings,
        library: Arc<PrimitiveLibrary>,
        planner: Box<dyn planner::Planner>,
        persist_learned: bool,
    ) -> Self {
        let navigator = Navigator::new(planner, &settings.planner, settings.tank);
        Self {
            mission: Mission::with_limits(settings.limits),
            settings,
            library,
            navigator,
            parked: Vec::new(),
            persist_learned,
            flight: None,
            by_hand: None,
            measuring: None,
            rest: None,
            last_pose: None,
            last_sample: None,
            on_frame: false,
            link_up: false,
            primitives_run: 0,
            last_primitive: None,
            trial: None,
            trial_ids: 0,
            out: Vec::new(),
        }
    }

    // ---- inputs -------------------------------------------------------------

    /// Takes what happened at `now`, then decides; what to do is in [`Self::drain`].
    pub fn handle(&mut self, input: Input, now: Instant) {
        self.on_frame = matches!(input, Input::Sample(_));
        match input {
            Input::Sample(s) => self.on_sample(s),
            Input::Link { up } => {
                self.link_up = up;
                self.mission_event(Event::Hold(HoldReason::LinkDown, !up), now);
            }
            Input::LinkLost => {
                self.link_up = false;
                if self.flight.is_some() {
                    self.out.push(Output::Abort);
                }
            }
            Input::FlightEnded(end) => self.on_flight_ended(end, now),
            Input::Tick => {
                self.check_holds(now);
                self.check_trial_pose(now);
                self.mission_event(Event::Tick, now);
            }
        }
        self.decide(now);
        self.on_frame = false;
    }

    /// What the driver must do, in order.
    pub fn drain(&mut self) -> Vec<Output> {
        std::mem::take(&mut self.out)
    }

    fn on_sample(&mut self, s: Sample) {
        if let Some((pose, quality)) = s.robot {
            self.last_pose = Some(PoseFix {
                pose,
                quality,
                at: s.captured_at,
            });
            let goal = self.goal_point_with(Some(&s));
            self.out.push(Output::Record(RecordEvent::Pose {
                x_m: pose.position.x,
                y_m: pose.position.y,
                theta_deg: pose.theta_deg(),
                quality,
                goal_m: goal.map(|g| [g.x, g.y]),
                state: self.mission.state().as_str(),
            }));
        }
        self.last_sample = Some(s);
    }

    fn on_flight_ended(&mut self, end: FlightEnd, now: Instant) {
        let Some(f) = self.flight.take() else {
            warn!("a flight ended that the pilot did not launch");
            return;
        };
        self.primitives_run += 1;
        let (outcome, outcome_detail) = outcome_of(&end.outcome);
        let duration_s = now.saturating_duration_since(f.started).as_secs_f64();
        let primitive = self.flown(&f);
        let name = primitive.map(|p| p.name.clone()).unwrap_or_default();
        let settle = Duration::from_millis(u64::from(primitive.map_or(0, |p| p.settle_ms)));
        self.last_primitive = Some(PrimitiveRun {
            name,
            predicted_m: delta(f.before, f.predicted),
            measured_m: None,
            outcome,
            outcome_detail: outcome_detail.clone(),
            duration_s,
        });
        self.measuring = Some(Measuring {
            flight: f,
            settled_at: now + settle,
            outcome: outcome_label(outcome, outcome_detail.as_deref()),
            duration_s,
        });
        // Ends a manual run (back to idle) or the planned primitive's flight.
        self.mission_event(Event::PrimitiveDone, now);
    }

    /// The camera and pose holds, from the age of what was last seen.
    fn check_holds(&mut self, now: Instant) {
        let age = |at: Instant| now.saturating_duration_since(at);
        let camera_lost = self
            .last_sample
            .is_none_or(|s| age(s.captured_at) > self.settings.camera_timeout);
        let pose_stale = self
            .last_pose
            .is_none_or(|p| age(p.at) > self.settings.pose_timeout);
        let goal_unseen = matches!(self.mission.goal(), Some(GoalSpec::Follow { .. }))
            && self.last_sample.is_none_or(|s| s.goal.is_none());
        for (reason, on) in [
            (HoldReason::CameraLost, camera_lost),
            (HoldReason::PoseStale, pose_stale && !camera_lost),
            (HoldReason::GoalUnseen, goal_unseen),
        ] {
            let before = self.mission.holds().contains(&reason);
            if on == before {
                continue;
            }
            if self.mission.goal().is_some() {
                if on {
                    warn!("holding the robot: {}", reason.as_str());
                } else {
                    info!("resuming: {} cleared", reason.as_str());
                }
            }
            self.mission_event(Event::Hold(reason, on), now);
        }
    }

    // ---- the decision ----------------------------------------------------------

    /// Algorithm 1's turn, whenever nothing flies: a primitive asked for by
    /// hand goes at once; otherwise measure the primitive that ended, then
    /// (seeking) reached, gave up, rest, or the next primitive, and (with no
    /// goal) a running trial's next iteration. Every flight is launched here,
    /// at the end, and nowhere else.
    fn decide(&mut self, now: Instant) {
        if self.flight.is_some() {
            return;
        }
        let takeoff = 'takeoff: {
            if let Some(t) = self.by_hand.take() {
                break 'takeoff t;
            }
            let Some(fix) = self.last_pose else {
                return;
            };
            if let Some(m) = &self.measuring {
                if fix.at < m.settled_at {
                    return; // wait for a pose taken after the limbs relaxed
                }
                if let Some(m) = self.measuring.take() {
                    let (f, outcome) = (m.flight, m.outcome.clone());
                    self.measure(m, fix.pose);
                    if f.trial.is_some() {
                        self.trial_measured(f, outcome, fix, now);
                    }
                }
            }
            let Some(goal) = self.goal_point() else {
                self.rest = None;
                match self.trial_next(now) {
                    Some(t) => break 'takeoff t,
                    None => return,
                }
            };
            let distance_m = fix.pose.position.distance(goal);
            self.mission_event(Event::Progress { distance_m }, now);
            let tolerance_m = self.mission.tolerance_m();
            match self.mission.state() {
                MissionState::Reached => {
                    if distance_m > tolerance_m * FOLLOW_RESEEK {
                        // A followed goal that moved away: seek again.
                        self.mission_event(Event::Unreached, now);
                    }
                    return;
                }
                MissionState::Seeking => {}
                _ => return,
            }
            let (choice, pose, basis) = match self.rest {
                Some(rest) if now < rest.until => return,
                Some(rest) => {
                    self.rest = None;
                    (rest.choice, rest.pose, rest.basis)
                }
                None => {
                    if let Some(GoalSpec::Follow { .. }) = self.mission.goal() {
                        self.out.push(Output::Record(RecordEvent::Goal {
                            x_m: goal.x,
                            y_m: goal.y,
                            follow: true,
                        }));
                    }
                    // The decision path starts at the frame's capture when a frame led to
                    // the decision. When a command or a tick did (a goal set between two
                    // frames), the pose it used was already up to a frame period old when
                    // the command came: that age is a wait for the command, not the path's,
                    // so the path is timed from the command (`frame_to_mask` then holds the
                    // decision and the link, docs/web.md).
                    let basis = DecisionBasis {
                        captured: if self.on_frame {
                            fix.at
                        } else {
                            now.max(fix.at)
                        },
                        decided: now,
                    };
                    let next = self.navigator.next_within(fix.pose, goal, tolerance_m);
                    match next {
                        Next::Reached { distance_m } => {
                            debug!(distance_m, "within tolerance");
                            self.mission_event(Event::Reached { distance_m }, now);
                            return;
                        }
                        Next::Stop(reason) => {
                            warn!("giving up on the goal: {reason}");
                            let reason = match reason {
                                planner::StopReason::MaxPrimitives => AbortReason::MaxPrimitives,
                                planner::StopReason::Stalled => AbortReason::Stall,
                                planner::StopReason::NoAdmissibleStep => AbortReason::TankBounds,
                            };
                            self.mission_event(Event::GaveUp(reason), now);
                            return;
                        }
                        Next::Execute(choice) if choice.rest_ms > 0 => {
                            debug!(
                                rest_ms = choice.rest_ms,
                                "resting before the next primitive"
                            );
                            self.rest = Some(Rest {
                                choice,
                                pose: fix.pose,
                                until: now + Duration::from_millis(u64::from(choice.rest_ms)),
                                basis,
                            });
                            return;
                        }
                        Next::Execute(choice) => (choice, fix.pose, basis),
                    }
                }
            };
            self.mission_event(Event::Launched, now);
            let Some(primitive) = self.library.primitives.get(choice.primitive).cloned() else {
                warn!(
                    index = choice.primitive,
                    "the planner chose a primitive the library does not have"
                );
                return;
            };
            Takeoff {
                primitive,
                flight: Flight {
                    index: choice.primitive,
                    before: pose,
                    predicted: choice.predicted_robot_in_world,
                    started: now,
                    manual: false,
                    trial: None,
                },
                basis: Some(basis),
            }
        };
        let Takeoff {
            primitive,
            flight,
            basis,
        } = takeoff;
        self.out.push(Output::Record(RecordEvent::PrimitiveStart {
            name: primitive.name.clone(),
            start: flight.before.xy_deg(),
            predicted_end: flight.predicted.xy_deg(),
        }));
        // An all-off asked for earlier in this turn (a goal set after a
        // reached one) goes: nothing flies, so every SMA is off already; this
        // launch's commands each set the complete SMA state; and an all-off
        // sent beside them could reach the link after the first and supersede it.
        self.out.retain(|o| !matches!(o, Output::AllOff));
        self.measuring = None;
        self.flight = Some(flight);
        self.out.push(Output::Launch(Launch {
            index: flight.index,
            primitive,
            basis,
        }));
    }

    /// What the primitive that ended did: recorded, and learned from when it was
    /// planned.
    fn measure(&mut self, m: Measuring, after: Pose2) {
        let f = m.flight;
        let measured = delta(f.before, after);
        if let Some(lp) = self.last_primitive.as_mut() {
            lp.measured_m = Some(measured);
        }
        if !f.manual {
            self.navigator.observe(f.index, f.before, after);
            if self.persist_learned {
                if let Some(model) = self.navigator.planner().learned_model() {
                    self.out.push(Output::SaveLearned(model.clone()));
                }
            }
        }
        let name = self.flown(&f).map(|p| p.name.clone()).unwrap_or_default();
        self.out.push(Output::Record(RecordEvent::Primitive {
            name,
            predicted_m: delta(f.before, f.predicted),
            measured_m: Some(measured),
            start: f.before.xy_deg(),
            end: Some(after.xy_deg()),
            duration_s: m.duration_s,
            outcome: m.outcome,
        }));
        if f.manual && f.trial.is_none() && self.mission.state() == MissionState::Idle {
            self.out.push(Output::Record(RecordEvent::RunEnd {
                reason: "manual primitive done".into(),
            }));
        }
    }

    // ---- the mission -----------------------------------------------------------

    /// Feeds `event` to the mission and turns its effects into outputs. The
    /// events the core makes itself cannot be refused; one that is is logged.
    fn mission_event(&mut self, event: Event, now: Instant) {
        if let Err(e) = self.try_mission(event, now) {
            warn!("the mission refused an internal event: {e}");
        }
    }

    fn try_mission(&mut self, event: Event, now: Instant) -> Result<(), ControlError> {
        let fx = self.mission.decide(event, now)?;
        self.apply(fx);
        Ok(())
    }

    fn apply(&mut self, fx: Effects) {
        self.record_effects(&fx);
        if fx.all_off {
            self.rest = None;
            if self.flight.is_some() {
                self.out.push(Output::Abort);
            } else if self.link_up {
                self.out.push(Output::AllOff);
            }
        }
        if fx.leg_started.is_some() {
            self.navigator.restart();
            self.rest = None;
        }
    }

    /// Records a transition's lifecycle: the end of a goal (and its run), the
    /// start of a goal (a new run), a new leg, a reached waypoint.
    fn record_effects(&mut self, fx: &Effects) {
        if let Some(rec) = &fx.goal_ended {
            let reason = match (rec.outcome, rec.reason) {
                (GoalOutcome::Aborted, Some(r)) => format!("aborted:{}", r.as_str()),
                (o, _) => o.as_str().to_string(),
            };
            self.out.push(Output::Record(RecordEvent::Lifecycle {
                goal_id: rec.id,
                event: "ended",
                detail: serde_json::to_value(rec).unwrap_or_default(),
            }));
            self.out
                .push(Output::Record(RecordEvent::RunEnd { reason }));
        }
        if let Some(st) = &fx.goal_started {
            let mut goal = match &st.plan {
                GoalPlan::Goal { goal } => serde_json::to_value(goal).unwrap_or_default(),
                GoalPlan::Mission { .. } => serde_json::json!({}),
            };
            if let Some(obj) = goal.as_object_mut() {
                obj.insert("goal_id".into(), st.id.into());
                obj.insert(
                    "plan".into(),
                    serde_json::to_value(&st.plan).unwrap_or_default(),
                );
            }
            self.out.push(Output::Record(RecordEvent::RunStart {
                label: st.label.clone(),
                goal,
            }));
            self.out.push(Output::Record(RecordEvent::Lifecycle {
                goal_id: st.id,
                event: "started",
                detail: serde_json::to_value(&st.plan).unwrap_or_default(),
            }));
        }
        let id = self.mission.goal_id().unwrap_or(0);
        if let Some(i) = fx.waypoint_reached {
            self.out.push(Output::Record(RecordEvent::Lifecycle {
                goal_id: id,
                event: "waypoint_reached",
                detail: serde_json::json!({ "waypoint": i }),
            }));
        }
        if let Some(p) = fx.leg_started.and_then(|g| g.point()) {
            self.out.push(Output::Record(RecordEvent::Goal {
                x_m: p.x,
                y_m: p.y,
                follow: false,
            }));
        }
    }
}

/// The status document's typed outcome of a run, and its detail (the fault's
/// reason, the link's error).
pub fn outcome_of(r: &RunOutcome) -> (PrimitiveOutcome, Option<String>) {
    match r {
        RunOutcome::Completed => (PrimitiveOutcome::Completed, None),
        RunOutcome::Cancelled => (PrimitiveOutcome::Cancelled, None),
        RunOutcome::Faulted(reason) => (PrimitiveOutcome::Faulted, Some(reason.as_str().into())),
        RunOutcome::SinkFailed(e) => (PrimitiveOutcome::LinkFailed, Some(e.clone())),
        RunOutcome::NotCooled => (PrimitiveOutcome::NotCooled, None),
    }
}

/// The recording's `outcome` of a primitive: the typed outcome's name, and its
/// detail after a colon (`completed`, `cancelled`, `faulted:estop`, ...).
pub fn outcome_label(outcome: PrimitiveOutcome, detail: Option<&str>) -> String {
    match detail {
        Some(d) => format!("{}:{d}", outcome.as_str()),
        None => outcome.as_str().to_string(),
    }
}

fn delta(before: Pose2, after: Pose2) -> [f64; 2] {
    [
        after.position.x - before.position.x,
        after.position.y - before.position.y,
    ]
}

/// The tests' clock.
#[cfg(test)]
pub(crate) mod fake_clock {
    use std::time::{Duration, Instant};

    /// A fake clock: `at(s)` is `s` seconds after an arbitrary origin, which is
    /// the only time it ever reads.
    pub struct Clock(Instant);

    impl Clock {
        pub fn new() -> Self {
            Self(Instant::now())
        }

        pub fn at(&self, s: f64) -> Instant {
            self.0 + Duration::from_secs_f64(s)
        }
    }
}

#[cfg(test)]
mod tests;
