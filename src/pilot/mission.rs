//! The mission: the goal's lifecycle as a plain synchronous state machine, for
//! the pilot core ([`crate::pilot::PilotCore`]). It decides *whether* the robot may
//! move (idle, seeking, reached, paused by a hold, e-stopped, a manual
//! primitive) and keeps each goal's bookkeeping (id, waypoints, dwell, laps,
//! result, history), from [`Event`]s at a given `now`.
//!
//! It must not pick primitives (the navigator does), time masks (the executor
//! does), track what is in flight or resting (the core does), or touch the link:
//! every transition that must stop the robot says so in its [`Effects`].

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::control::{
    AbortReason, ControlError, GoalFeedback, GoalId, GoalOutcome, GoalPlan, GoalRecord, GoalSpec,
    HoldReason, MissionState, Waypoint,
};
use crate::geometry::{Rect, Vec2};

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
    /// The primitive library is about to be swapped (SIGHUP).
    Reload,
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
    holds: Vec<(HoldReason, Instant)>,
    manual_running: bool,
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
            holds: Vec::new(),
            manual_running: false,
        }
    }

    pub fn limits(&self) -> &MissionLimits {
        &self.limits
    }

    pub fn state(&self) -> MissionState {
        if self.estop {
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

    /// When the dwell at a reached waypoint ends, while one is waited out.
    pub fn dwell_until(&self) -> Option<Instant> {
        self.active.as_ref().and_then(|a| a.dwell_until)
    }

    pub fn manual_running(&self) -> bool {
        self.manual_running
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
                let mut fx = self.end_or_drop(GoalOutcome::Aborted, Some(AbortReason::Safety), now);
                fx.all_off = true;
                Ok(fx)
            }
            Event::Resume => {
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
                if self.manual_running {
                    return Err(ControlError::Busy);
                }
                self.manual_running = true;
                Ok(Effects::default())
            }
            Event::Launched => {
                if let Some(a) = self.active.as_mut().filter(|a| a.result.is_none()) {
                    a.primitives += 1;
                }
                Ok(Effects::default())
            }
            Event::PrimitiveDone => {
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
            Event::Reload => {
                // The planner may change under the goal: the leg starts afresh.
                let mut fx = Effects::default();
                if let Some(a) = self.active.as_ref().filter(|a| a.result.is_none()) {
                    fx.leg_started = Some(a.leg_spec());
                }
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
        } else if !on && had {
            self.holds.retain(|(r, _)| *r != reason);
        }
        fx
    }

    fn tick(&mut self, now: Instant) -> Effects {
        let mut fx = Effects::default();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::FollowTarget;

    const P: GoalSpec = GoalSpec::Point { x_m: 0.1, y_m: 0.0 };

    use crate::pilot::fake_clock::Clock;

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
    fn reload_restarts_the_leg() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        ok(&mut m, Event::Launched, c.at(0.0));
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
        ] {
            let json = serde_json::to_value(s).unwrap();
            assert_eq!(json.as_str(), Some(s.as_str()), "{s:?}");
        }
    }

    #[test]
    fn shutdown_aborts_the_goal_and_turns_everything_off() {
        let c = Clock::new();
        let mut m = Mission::with_limits(limits());
        ok(&mut m, Event::SetGoal(P, None), c.at(0.0));
        let fx = ok(&mut m, Event::Shutdown, c.at(1.0));
        assert!(fx.all_off);
        assert_eq!(fx.goal_ended.unwrap().reason, Some(AbortReason::Shutdown));
    }
}
