//! Planners over motion primitives and their transition models: the paper's greedy
//! Algorithm 1 ([`greedy::GreedyPlanner`], the baseline), a planner that learns each
//! primitive's real displacement online and looks a few primitives ahead
//! ([`lookahead::LookaheadPlanner`] over a [`learned::LearnedModel`]), and the same
//! search over the true mean effects (`oracle`, simulator only).
//!
//! Every planner implements [`Planner`] (pick one primitive for the current pose and
//! goal; learn from what happened). The rules common to all of them live in
//! [`Navigator`]: the tolerance `d`, the maximum number of primitives, stall
//! detection, and a goal that is re-read before every choice. Tank bounds are
//! enforced by every planner through [`PlanContext::admissible`]: no step predicted
//! to leave the tank minus a margin is ever chosen.
//!
//! This module is pure computation: it must not talk to the link or the camera, and
//! it never sleeps or reads a clock.

pub mod greedy;
pub mod learned;
pub mod lookahead;

/// What the planners' unit tests share: a 1 x 0.6 m floor and a context on it.
#[cfg(test)]
pub(crate) mod testing {
    use super::{Bounds, PlanContext};
    use crate::geometry::{Pose2, Rect, Vec2};

    /// The floor of the planners' tests: 1 x 0.6 m about the origin.
    pub fn floor() -> Rect {
        Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        }
    }

    /// `robot` to `goal` on [`floor`], 3 cm tolerance, 10 cm wall margin.
    pub fn ctx(robot: Pose2, goal: Vec2) -> PlanContext {
        PlanContext {
            robot_in_world: robot,
            goal_in_world: goal,
            tolerance_m: 0.03,
            bounds: Bounds {
                floor: floor(),
                margin_m: 0.1,
            },
        }
    }
}

use serde::{Deserialize, Serialize};

use crate::geometry::{wrap_angle, Pose2, Rect, Vec2};

pub use greedy::GreedyPlanner;
pub use learned::{LearnedModel, LearnedPriors};
pub use lookahead::LookaheadPlanner;

/// The nominal transition model of one primitive (the paper's `r^i`, `phi^i`): a
/// displacement of `r_m` along `theta + phi` and no rotation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalModel {
    pub r_m: f64,
    pub phi_rad: f64,
}

impl NominalModel {
    pub fn from_deg(r_m: f64, phi_deg: f64) -> Self {
        Self {
            r_m,
            phi_rad: phi_deg.to_radians(),
        }
    }

    /// The paper's five leading-limb primitives: r = 5 cm, phi = 90, 18, 306, 234, 162 deg.
    pub fn paper() -> Vec<NominalModel> {
        [90.0, 18.0, 306.0, 234.0, 162.0]
            .iter()
            .map(|&phi| NominalModel::from_deg(0.05, phi))
            .collect()
    }

    /// The displacement in the body frame.
    pub fn effect(&self) -> Effect {
        Effect {
            displacement_in_body: Vec2::from_angle(self.phi_rad) * self.r_m,
            rotation_rad: 0.0,
        }
    }
}

/// What each primitive does, depending on what ran just before it: the springs of
/// the last primitive are still warm and its limbs still bent when the next one
/// starts (the executor waits only for the safety cooling), so a primitive right
/// after another is not the primitive from rest. Row 0 is "from rest" (or after
/// an unknown past), row `1 + j` is "right after primitive `j`".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceEffects {
    rows: Vec<Vec<Effect>>,
}

impl SequenceEffects {
    /// The same effects in every context (a model without sequence effects).
    pub fn uniform(effects: Vec<Effect>) -> Self {
        let n = effects.len();
        Self {
            rows: vec![effects; n + 1],
        }
    }

    /// From `n + 1` rows of `n` effects (row 0 from rest, row `1 + j` after `j`).
    pub fn new(rows: Vec<Vec<Effect>>) -> Result<Self, String> {
        let n = rows.len().saturating_sub(1);
        if rows.is_empty() || rows.iter().any(|r| r.len() != n) {
            return Err(format!(
                "sequence effects need n + 1 rows of n effects, got {} rows",
                rows.len()
            ));
        }
        Ok(Self { rows })
    }

    /// Number of primitives.
    pub fn len(&self) -> usize {
        self.rows.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every primitive's effect after `prev` (`None`: from rest). An unknown
    /// `prev` counts as from rest.
    pub fn after(&self, prev: Option<usize>) -> &[Effect] {
        let row = prev.map_or(0, |j| j + 1);
        self.rows.get(row).unwrap_or(&self.rows[0])
    }

    /// Every row: from rest first, then after each primitive.
    pub fn rows(&self) -> &[Vec<Effect>] {
        &self.rows
    }

    /// Each primitive's effect averaged over the contexts that follow another
    /// primitive (what it does in operation, on average).
    pub fn chained_means(&self) -> Vec<Effect> {
        let n = self.len();
        (0..n)
            .map(|i| {
                let k = n.max(1) as f64;
                let (d, r) = self.rows[1..]
                    .iter()
                    .fold((Vec2::ZERO, 0.0), |(d, r), row| {
                        (d + row[i].displacement_in_body, r + row[i].rotation_rad)
                    });
                Effect {
                    displacement_in_body: d * (1.0 / k),
                    rotation_rad: r / k,
                }
            })
            .collect()
    }
}

/// What one execution of a primitive does to the robot, in the body frame of the
/// pose it started from.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Effect {
    pub displacement_in_body: Vec2,
    pub rotation_rad: f64,
}

impl Effect {
    /// The pose after this effect, starting from `robot_in_world`.
    pub fn apply(&self, robot_in_world: &Pose2) -> Pose2 {
        let p = robot_in_world.transform(self.displacement_in_body);
        Pose2 {
            position: p,
            theta_rad: wrap_angle(robot_in_world.theta_rad + self.rotation_rad),
        }
    }

    /// The effect that took the robot from `before` to `after` (both in the world).
    pub fn between(before: &Pose2, after: &Pose2) -> Effect {
        Effect {
            displacement_in_body: before.inverse_transform(after.position),
            rotation_rad: wrap_angle(after.theta_rad - before.theta_rad),
        }
    }
}

/// The `[planner]` section of the configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// `greedy`, `learned` or `oracle` (simulator only).
    pub kind: PlannerKind,
    /// The paper's tolerance `d`: the goal is reached within this distance.
    pub tolerance_m: f64,
    /// An attempt ends after this many primitives.
    pub max_primitives: usize,
    /// Predicted robot centres must stay this far inside the tank walls (the robot
    /// is 25 cm across, so about its radius).
    pub tank_margin_m: f64,
    /// Stalled: over the last `stall_window` primitives the distance to the goal
    /// fell by less than `stall_min_progress_m`.
    pub stall_window: usize,
    pub stall_min_progress_m: f64,
    /// Lookahead depth (primitives) of the `learned` and `oracle` planners.
    pub lookahead_depth: usize,
    /// Where the `learned` planner keeps its estimate between runs (relative to the
    /// config file). Absent: start from the nominal prior every run, save nothing.
    pub learned_state_file: Option<std::path::PathBuf>,
    /// Prior and noise of the learned model.
    pub learned: LearnedPriors,
    /// What the `learned` and `oracle` planners minimise: `primitives` (SMA
    /// energy: every primitive costs the same charge of the pack, so fewer
    /// primitives is a longer mission) or `time` (time to the goal).
    pub objective: Objective,
    /// The dwell (ms) the lookahead planners may insert before a primitive so the
    /// springs of the last one cool and it moves as from rest; 0: never rest.
    /// Greedy (Algorithm 1) never rests.
    pub rest_ms: u32,
    /// Time one primitive takes including the executor's cooling wait (s): what a
    /// rest is weighed against under `objective = "time"`.
    pub primitive_time_s: f64,
    /// The executor's mean cooling wait before a primitive (s), part of
    /// `primitive_time_s`: a rest replaces it (the springs cool during the rest),
    /// so under `objective = "time"` a rest costs only the time beyond it.
    pub cooling_wait_s: f64,
}

/// What the lookahead planners minimise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// Primitives (energy). A rest costs no primitive, only a tie-break.
    Primitives,
    /// Time (the default): a rest costs `(rest_ms - cooling_wait_s) /
    /// primitive_time_s` primitives, since it also shortens the executor's own
    /// cooling wait.
    Time,
}

/// Tie-break cost (primitives) of a rest under the `primitives` objective: go now
/// unless resting saves something.
const REST_TIE_BREAK: f64 = 1e-3;

impl PlannerConfig {
    /// The rest option of the lookahead planners: the dwell and its cost in
    /// primitives under the configured objective (`None`: resting is off).
    pub fn rest_option(&self) -> Option<RestOption> {
        if self.rest_ms == 0 {
            return None;
        }
        let cost_primitives = match self.objective {
            Objective::Primitives => REST_TIE_BREAK,
            Objective::Time => {
                let rest_s = self.rest_ms as f64 / 1000.0;
                (rest_s - rest_s.min(self.cooling_wait_s)) / self.primitive_time_s
            }
        };
        Some(RestOption {
            rest_ms: self.rest_ms,
            cost_primitives,
        })
    }
}

/// A dwell the planner may insert before a primitive, and what it costs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestOption {
    pub rest_ms: u32,
    /// The cost of one rest in primitive-equivalents.
    pub cost_primitives: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            kind: PlannerKind::Greedy,
            tolerance_m: 0.03,
            max_primitives: 150,
            tank_margin_m: 0.12,
            stall_window: 12,
            stall_min_progress_m: 0.01,
            lookahead_depth: 3,
            learned_state_file: None,
            learned: LearnedPriors::default(),
            objective: Objective::Time,
            rest_ms: 0,
            primitive_time_s: 2.0,
            cooling_wait_s: 0.0,
        }
    }
}

impl PlannerConfig {
    /// Checks ranges; returns the offending key and a message.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.tolerance_m) {
            return Err((
                "tolerance_m",
                "must be a positive distance in metres".into(),
            ));
        }
        if self.max_primitives == 0 {
            return Err(("max_primitives", "must be at least 1".into()));
        }
        if !(self.tank_margin_m.is_finite() && self.tank_margin_m >= 0.0) {
            return Err((
                "tank_margin_m",
                "must be zero or a positive distance".into(),
            ));
        }
        if self.stall_window == 0 {
            return Err(("stall_window", "must be at least 1 primitive".into()));
        }
        if !(self.stall_min_progress_m.is_finite() && self.stall_min_progress_m >= 0.0) {
            return Err(("stall_min_progress_m", "must be zero or positive".into()));
        }
        if !(1..=5).contains(&self.lookahead_depth) {
            return Err((
                "lookahead_depth",
                "must be 1 to 5 (the search is exhaustive: 5^depth sequences)".into(),
            ));
        }
        if self.rest_ms > 60_000 {
            return Err((
                "rest_ms",
                "must be 0 (never rest) to 60000 ms (the springs cool in about 1.5 s)".into(),
            ));
        }
        if !(self.cooling_wait_s.is_finite() && self.cooling_wait_s >= 0.0) {
            return Err((
                "cooling_wait_s",
                "must be zero or a positive time in seconds".into(),
            ));
        }
        if !pos(self.primitive_time_s) {
            return Err((
                "primitive_time_s",
                "must be a positive time in seconds".into(),
            ));
        }
        self.learned.check()
    }
}

/// Which planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    Greedy,
    Learned,
    Oracle,
}

impl PlannerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            PlannerKind::Greedy => "greedy",
            PlannerKind::Learned => "learned",
            PlannerKind::Oracle => "oracle",
        }
    }
}

impl std::str::FromStr for PlannerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "greedy" => Ok(PlannerKind::Greedy),
            "learned" => Ok(PlannerKind::Learned),
            "oracle" => Ok(PlannerKind::Oracle),
            other => Err(format!(
                "unknown planner `{other}` (expected greedy, learned or oracle)"
            )),
        }
    }
}

/// Where predicted robot centres may go: the tank floor shrunk by a margin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub floor: Rect,
    pub margin_m: f64,
}

impl Bounds {
    /// How far `p` is outside the allowed area (0 inside).
    pub fn violation(&self, p: Vec2) -> f64 {
        let lo = self.floor.min + Vec2::new(self.margin_m, self.margin_m);
        let hi = self.floor.max - Vec2::new(self.margin_m, self.margin_m);
        let dx = (lo.x - p.x).max(p.x - hi.x).max(0.0);
        let dy = (lo.y - p.y).max(p.y - hi.y).max(0.0);
        dx.hypot(dy)
    }
}

/// What a planner sees when it chooses: the measured pose, the goal as it is now,
/// the tolerance and the bounds.
#[derive(Debug, Clone, Copy)]
pub struct PlanContext {
    pub robot_in_world: Pose2,
    pub goal_in_world: Vec2,
    pub tolerance_m: f64,
    pub bounds: Bounds,
}

impl PlanContext {
    /// Whether a step from `from` to `to` may be taken: `to` inside the tank minus
    /// the margin, or (when already outside it, e.g. pushed) not any further out.
    pub fn admissible(&self, from: Vec2, to: Vec2) -> bool {
        let v = self.bounds.violation(to);
        v <= 0.0 || v < self.bounds.violation(from) - 1e-9
    }
}

/// A planner's pick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// Index into the primitive library.
    pub primitive: usize,
    /// Where the planner's model says the robot will be after it.
    pub predicted_robot_in_world: Pose2,
    /// Dwell before starting it (ms) so the springs cool: 0 = go now. The caller
    /// must honour it (the planner learns the primitive as "from rest").
    pub rest_ms: u32,
}

/// One executed primitive, measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub primitive: usize,
    pub before: Pose2,
    pub after: Pose2,
}

/// A planner: chooses the next primitive and learns from what it did.
pub trait Planner: Send {
    /// `greedy`, `learned`, `oracle`.
    fn name(&self) -> &str;

    /// The next primitive for this pose and goal, or `None` when no primitive is
    /// admissible (every one is predicted to leave the tank).
    fn choose(&mut self, ctx: &PlanContext) -> Option<Choice>;

    /// What the last primitive really did (measured poses before and after).
    fn observe(&mut self, _obs: &Observation) {}

    /// The planner's current mean effect of each primitive (for recording
    /// predicted against measured displacement).
    fn model(&self) -> Vec<Effect>;

    /// The learned estimate, for planners that learn (to persist it).
    fn learned_model(&self) -> Option<&LearnedModel> {
        None
    }

    /// The robot has rested since the last primitive (a new attempt): the next
    /// primitive starts from cool springs, not right after the last one.
    fn rested(&mut self) {}
}

/// Why an attempt ended without reaching the goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// `max_primitives` were executed.
    MaxPrimitives,
    /// No progress over the stall window.
    Stalled,
    /// Every primitive is predicted to leave the tank.
    NoAdmissibleStep,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::MaxPrimitives => "maximum number of primitives reached",
            StopReason::Stalled => "stalled: no progress towards the goal",
            StopReason::NoAdmissibleStep => "every primitive would leave the tank",
        })
    }
}

/// What to do next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Next {
    /// Execute this primitive, then call [`Navigator::observe`].
    Execute(Choice),
    /// Within tolerance of the goal.
    Reached { distance_m: f64 },
    /// Give up.
    Stop(StopReason),
}

/// The goal-seeking loop around a [`Planner`]: Algorithm 1's `while` with the
/// limits every planner shares. The caller measures, asks [`Navigator::next`] with
/// the goal as it is now, executes, and reports with [`Navigator::observe`].
pub struct Navigator {
    planner: Box<dyn Planner>,
    config: PlannerConfig,
    bounds: Bounds,
    executed: usize,
    /// Distance to the goal (as it was then) before each choice.
    distances: Vec<f64>,
}

impl Navigator {
    pub fn new(planner: Box<dyn Planner>, config: &PlannerConfig, floor: Rect) -> Self {
        Self {
            planner,
            bounds: Bounds {
                floor,
                margin_m: config.tank_margin_m,
            },
            config: config.clone(),
            executed: 0,
            distances: Vec::new(),
        }
    }

    pub fn planner(&self) -> &dyn Planner {
        self.planner.as_ref()
    }

    /// Gives the planner back (e.g. to save a learned estimate).
    pub fn into_planner(self) -> Box<dyn Planner> {
        self.planner
    }

    pub fn executed(&self) -> usize {
        self.executed
    }

    /// Starts a new attempt (new goal): counters and stall history reset, the
    /// planner's learning kept.
    pub fn restart(&mut self) {
        self.executed = 0;
        self.distances.clear();
        self.planner.rested();
    }

    /// The decision for the measured pose and the goal as it is now, at the
    /// planner's tolerance `d`.
    pub fn next(&mut self, robot_in_world: Pose2, goal_in_world: Vec2) -> Next {
        self.next_within(robot_in_world, goal_in_world, self.config.tolerance_m)
    }

    /// The decision at the active point's own tolerance (a waypoint may ask for
    /// a wider one than the planner's): the one place "reached" is decided.
    pub fn next_within(
        &mut self,
        robot_in_world: Pose2,
        goal_in_world: Vec2,
        tolerance_m: f64,
    ) -> Next {
        let distance = robot_in_world.position.distance(goal_in_world);
        if distance <= tolerance_m {
            return Next::Reached {
                distance_m: distance,
            };
        }
        if self.executed >= self.config.max_primitives {
            return Next::Stop(StopReason::MaxPrimitives);
        }
        self.distances.push(distance);
        let w = self.config.stall_window;
        if self.distances.len() > w {
            let then = self.distances[self.distances.len() - 1 - w];
            if then - distance < self.config.stall_min_progress_m {
                return Next::Stop(StopReason::Stalled);
            }
        }
        let ctx = PlanContext {
            robot_in_world,
            goal_in_world,
            tolerance_m,
            bounds: self.bounds,
        };
        match self.planner.choose(&ctx) {
            Some(choice) => Next::Execute(choice),
            None => Next::Stop(StopReason::NoAdmissibleStep),
        }
    }

    /// Reports what the chosen primitive did.
    pub fn observe(&mut self, primitive: usize, before: Pose2, after: Pose2) {
        self.executed += 1;
        self.planner.observe(&Observation {
            primitive,
            before,
            after,
        });
    }
}

/// Builds the planner a config asks for. `oracle` needs the true mean effects in
/// every sequence context (only a simulator knows them) and is refused without them.
pub fn build(
    kind: PlannerKind,
    nominal: &[NominalModel],
    config: &PlannerConfig,
    learned_start: Option<LearnedModel>,
    true_effects: Option<SequenceEffects>,
) -> Result<Box<dyn Planner>, String> {
    Ok(match kind {
        PlannerKind::Greedy => Box::new(GreedyPlanner::new(nominal.to_vec())),
        PlannerKind::Learned => {
            let model =
                learned_start.unwrap_or_else(|| LearnedModel::new(nominal, &config.learned));
            Box::new(
                LookaheadPlanner::learned(model, config.lookahead_depth)
                    .with_rest(config.rest_option()),
            )
        }
        PlannerKind::Oracle => {
            let effects = true_effects.ok_or_else(|| {
                "the oracle planner knows the true primitive effects, which only the simulator has"
                    .to_string()
            })?;
            if effects.len() != nominal.len() {
                return Err(format!(
                    "the oracle's true effects cover {} primitives, the library has {}",
                    effects.len(),
                    nominal.len()
                ));
            }
            Box::new(
                LookaheadPlanner::fixed_sequence("oracle", effects, config.lookahead_depth)
                    .with_rest(config.rest_option()),
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn floor() -> Rect {
        Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        }
    }

    /// A fake planner that always picks primitive 0.
    struct Always0;
    impl Planner for Always0 {
        fn name(&self) -> &str {
            "always0"
        }
        fn choose(&mut self, ctx: &PlanContext) -> Option<Choice> {
            Some(Choice {
                primitive: 0,
                predicted_robot_in_world: ctx.robot_in_world,
                rest_ms: 0,
            })
        }
        fn model(&self) -> Vec<Effect> {
            vec![]
        }
    }

    #[test]
    fn reached_within_tolerance() {
        let cfg = PlannerConfig::default();
        let mut nav = Navigator::new(Box::new(Always0), &cfg, floor());
        let r = nav.next(Pose2::new(0.0, 0.0, 0.0), Vec2::new(0.02, 0.0));
        assert!(matches!(r, Next::Reached { .. }), "{r:?}");
        let r = nav.next(Pose2::new(0.0, 0.0, 0.0), Vec2::new(0.2, 0.0));
        assert!(matches!(r, Next::Execute(_)), "{r:?}");
    }

    #[test]
    fn stall_is_detected_when_distance_does_not_fall() {
        let cfg = PlannerConfig {
            stall_window: 4,
            stall_min_progress_m: 0.01,
            ..PlannerConfig::default()
        };
        let mut nav = Navigator::new(Box::new(Always0), &cfg, floor());
        let goal = Vec2::new(0.3, 0.0);
        let mut pose = Pose2::new(0.0, 0.0, 0.0);
        let mut stopped = None;
        for k in 0..20 {
            match nav.next(pose, goal) {
                Next::Execute(c) => {
                    // The robot jiggles in place: 1 mm forward, 1 mm back.
                    let after = Pose2::new(if k % 2 == 0 { 0.001 } else { 0.0 }, 0.0, 0.0);
                    nav.observe(c.primitive, pose, after);
                    pose = after;
                }
                other => {
                    stopped = Some((k, other));
                    break;
                }
            }
        }
        assert_eq!(stopped, Some((4, Next::Stop(StopReason::Stalled))));
    }

    #[test]
    fn progress_is_not_a_stall() {
        let cfg = PlannerConfig {
            stall_window: 4,
            ..PlannerConfig::default()
        };
        let mut nav = Navigator::new(Box::new(Always0), &cfg, floor());
        let goal = Vec2::new(0.3, 0.0);
        let mut pose = Pose2::new(-0.3, 0.0, 0.0);
        for _ in 0..40 {
            match nav.next(pose, goal) {
                Next::Execute(c) => {
                    let after = Pose2::new(pose.position.x + 0.02, 0.0, 0.0);
                    nav.observe(c.primitive, pose, after);
                    pose = after;
                }
                Next::Reached { .. } => return,
                other => panic!("{other:?}"),
            }
        }
        panic!("never reached");
    }

    #[test]
    fn max_primitives_ends_the_attempt() {
        let cfg = PlannerConfig {
            max_primitives: 3,
            stall_window: 100,
            ..PlannerConfig::default()
        };
        let mut nav = Navigator::new(Box::new(Always0), &cfg, floor());
        let pose = Pose2::new(0.0, 0.0, 0.0);
        for _ in 0..3 {
            let Next::Execute(c) = nav.next(pose, Vec2::new(0.3, 0.0)) else {
                panic!()
            };
            nav.observe(c.primitive, pose, pose);
        }
        assert_eq!(
            nav.next(pose, Vec2::new(0.3, 0.0)),
            Next::Stop(StopReason::MaxPrimitives)
        );
    }

    #[test]
    fn bounds_violation_and_admissibility() {
        let b = Bounds {
            floor: floor(),
            margin_m: 0.1,
        };
        assert_eq!(b.violation(Vec2::new(0.0, 0.0)), 0.0);
        assert!((b.violation(Vec2::new(0.45, 0.0)) - 0.05).abs() < 1e-12);
        let ctx = PlanContext {
            robot_in_world: Pose2::default(),
            goal_in_world: Vec2::ZERO,
            tolerance_m: 0.03,
            bounds: b,
        };
        assert!(ctx.admissible(Vec2::new(0.3, 0.0), Vec2::new(0.39, 0.0)));
        assert!(!ctx.admissible(Vec2::new(0.39, 0.0), Vec2::new(0.41, 0.0)));
        // Already outside: moving back in is allowed, further out is not.
        assert!(ctx.admissible(Vec2::new(0.45, 0.0), Vec2::new(0.43, 0.0)));
        assert!(!ctx.admissible(Vec2::new(0.45, 0.0), Vec2::new(0.46, 0.0)));
    }

    #[test]
    fn effect_between_inverts_apply() {
        let before = Pose2::new(0.1, -0.05, 1.1);
        let e = Effect {
            displacement_in_body: Vec2::new(0.01, 0.02),
            rotation_rad: 0.1,
        };
        let after = e.apply(&before);
        let back = Effect::between(&before, &after);
        assert!((back.displacement_in_body - e.displacement_in_body).norm() < 1e-12);
        assert!((back.rotation_rad - e.rotation_rad).abs() < 1e-12);
    }

    #[test]
    fn sequence_effects_rows_and_contexts() {
        let e = |x: f64| Effect {
            displacement_in_body: Vec2::new(x, 0.0),
            rotation_rad: 0.0,
        };
        assert!(SequenceEffects::new(vec![vec![e(1.0)]; 3]).is_err());
        assert!(SequenceEffects::new(vec![]).is_err());
        // Two primitives: from rest, after 0, after 1.
        let s = SequenceEffects::new(vec![
            vec![e(0.03), e(0.02)],
            vec![e(0.01), e(0.02)],
            vec![e(0.03), e(0.04)],
        ])
        .unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s.after(None)[0], e(0.03));
        assert_eq!(s.after(Some(0))[0], e(0.01));
        assert_eq!(s.after(Some(1))[1], e(0.04));
        // An unknown previous primitive counts as from rest.
        assert_eq!(s.after(Some(7)), s.after(None));
        let m = s.chained_means();
        assert!((m[0].displacement_in_body.x - 0.02).abs() < 1e-12);
        assert!((m[1].displacement_in_body.x - 0.03).abs() < 1e-12);
        let u = SequenceEffects::uniform(vec![e(0.02); 5]);
        assert_eq!(u.rows().len(), 6);
        assert_eq!(u.after(Some(3)), u.after(None));
    }

    #[test]
    fn planner_kind_parses() {
        assert_eq!("learned".parse::<PlannerKind>(), Ok(PlannerKind::Learned));
        assert!("astar".parse::<PlannerKind>().is_err());
    }
}
