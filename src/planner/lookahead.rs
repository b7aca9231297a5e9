//! A short-horizon search over primitive sequences: every sequence of up to `depth`
//! primitives is predicted with a model's mean effects (displacement in the body
//! frame *and* rotation, so later steps use the heading the earlier ones leave, and
//! each step's effect in the context of the one before it: a primitive right after
//! another that reuses its still-warm springs moves the robot much less), and
//! scored by the number of primitives it is expected to need in all: the steps
//! taken, plus, where it does not reach the tolerance, the distance left over the
//! model's expected progress per primitive. Only the first primitive of the best
//! sequence is executed; the planner replans after every primitive with the fresh
//! pose. Ties go to the sequence that ends closer to the goal.
//!
//! With a [`RestOption`] every step has a second form: rest first (a dwell that
//! lets the springs cool), then the primitive with its "from rest" effect. A rest
//! costs what the objective says (`primitives`: nothing but a tie-break, since the
//! SMA energy is per primitive; `time`: the dwell in primitive-equivalents), so the
//! planner rests exactly where the model says it pays.
//!
//! The same search drives `learned` (means from [`LearnedModel`], updated after every
//! primitive) and `oracle` (the true means, fixed). It must not read clocks or do I/O.

use super::{
    Choice, Effect, LearnedModel, Observation, PlanContext, Planner, RestOption, SequenceEffects,
};
use crate::geometry::{Pose2, Vec2};

enum Model {
    Learned(Box<LearnedModel>),
    Fixed(SequenceEffects),
}

/// Lookahead planner over a learned or a fixed model.
pub struct LookaheadPlanner {
    name: String,
    model: Model,
    depth: usize,
    /// The primitive executed last (`None`: the robot has rested since).
    last: Option<usize>,
    /// The rest the planner may insert (`None`: never).
    rest: Option<RestOption>,
    /// The last choice rested: the primitive observed next ran from rest.
    rest_chosen: bool,
}

/// Penalty (in primitives) for a sequence that cannot be continued inside the tank.
const DEAD_END_PENALTY: f64 = 3.0;

impl LookaheadPlanner {
    /// The `learned` planner, starting from `model` (prior or persisted).
    pub fn learned(model: LearnedModel, depth: usize) -> Self {
        Self {
            name: "learned".into(),
            model: Model::Learned(Box::new(model)),
            depth: depth.max(1),
            last: None,
            rest: None,
            rest_chosen: false,
        }
    }

    /// A planner over known, fixed effects, the same in every sequence context.
    pub fn fixed(name: &str, effects: Vec<Effect>, depth: usize) -> Self {
        Self::fixed_sequence(name, SequenceEffects::uniform(effects), depth)
    }

    /// A planner over known, fixed effects that depend on the previous primitive
    /// (`oracle`).
    pub fn fixed_sequence(name: &str, effects: SequenceEffects, depth: usize) -> Self {
        Self {
            name: name.into(),
            model: Model::Fixed(effects),
            depth: depth.max(1),
            last: None,
            rest: None,
            rest_chosen: false,
        }
    }

    /// Lets the planner rest before a primitive (`None`: never).
    pub fn with_rest(mut self, rest: Option<RestOption>) -> Self {
        self.rest = rest;
        self
    }

    fn effects(&self) -> SequenceEffects {
        match &self.model {
            Model::Learned(m) => m.planning_sequence_effects(),
            Model::Fixed(e) => e.clone(),
        }
    }
}

/// Expected number of primitives to cover `remaining` (world frame) with the
/// primitives' displacements `steps` (world frame, at the current heading), as the
/// cheapest non-negative combination. Large when no combination points that way.
pub fn steps_to_cover(remaining: Vec2, steps: &[Vec2]) -> f64 {
    let len = remaining.norm();
    if len < 1e-12 {
        return 0.0;
    }
    let mut best = f64::INFINITY;
    for (i, a) in steps.iter().enumerate() {
        let an = a.norm();
        if an < 1e-9 {
            continue;
        }
        // Single primitive, exactly along.
        if a.cross(remaining).abs() <= 1e-9 * an * len && a.dot(remaining) > 0.0 {
            best = best.min(len / an);
        }
        for b in steps.iter().skip(i + 1) {
            let det = a.cross(*b);
            if det.abs() < 1e-12 {
                continue;
            }
            let ka = remaining.cross(*b) / det;
            let kb = a.cross(remaining) / det;
            if ka >= 0.0 && kb >= 0.0 {
                best = best.min(ka + kb);
            }
        }
    }
    if best.is_finite() {
        best
    } else {
        // Nothing points that way: as if the best primitive made a tenth of its
        // length of progress.
        let vmax = steps.iter().map(|s| s.norm()).fold(0.0, f64::max);
        len / (0.1 * vmax).max(1e-3)
    }
}

struct Search<'a> {
    ctx: &'a PlanContext,
    effects: &'a SequenceEffects,
    /// Expected progress towards a far goal per primitive-equivalent of cost
    /// (m), for the leaves.
    progress_per_step_m: f64,
    depth: usize,
    /// Cost of a rest (primitives); `None`: resting is off.
    rest_cost: Option<f64>,
}

impl Search<'_> {
    /// Estimated primitives still needed from a leaf at `pose`: the distance left
    /// beyond the tolerance over the expected progress per primitive. It does not
    /// depend on the leaf's heading on purpose: a heading only pays if the
    /// sequence itself turns it into progress (scoring headings by a cover or
    /// rollout estimate made the planner buy headings by walking away, on a model
    /// whose rotations are the least certain part).
    fn leaf_cost(&self, pose: &Pose2) -> f64 {
        let d = pose.position.distance(self.ctx.goal_in_world);
        (d - self.ctx.tolerance_m).max(0.0) / self.progress_per_step_m
    }

    /// The steps from `pose` after `prev`: go now (the effect after `prev`) and,
    /// with resting on and warm springs, rest first (the effect from rest).
    fn options(&self, prev: Option<usize>) -> impl Iterator<Item = (bool, usize, &Effect)> + '_ {
        let now = self
            .effects
            .after(prev)
            .iter()
            .enumerate()
            .map(|(i, e)| (false, i, e));
        let rest = self
            .rest_cost
            .filter(|_| prev.is_some())
            .into_iter()
            .flat_map(|_| self.effects.after(None).iter().enumerate())
            .map(|(i, e)| (true, i, e));
        now.chain(rest)
    }

    /// Best (cost, final distance) below `pose`, reached by `prev` after `taken`
    /// primitives at cost `cost`: the cost to the tolerance if the sequence gets
    /// there, else the cost so far plus the leaf estimate.
    fn best(&self, pose: &Pose2, prev: Option<usize>, taken: usize, cost: f64) -> (f64, f64) {
        let dist = pose.position.distance(self.ctx.goal_in_world);
        if taken > 0 && dist <= self.ctx.tolerance_m {
            return (cost, dist);
        }
        if taken == self.depth {
            return (cost + self.leaf_cost(pose), dist);
        }
        let mut best: Option<(f64, f64)> = None;
        for (rest, i, e) in self.options(prev) {
            let next = e.apply(pose);
            if !self.ctx.admissible(pose.position, next.position) {
                continue;
            }
            let c = self.best(&next, Some(i), taken + 1, cost + self.step_cost(rest));
            if best.is_none_or(|b| better(c, b)) {
                best = Some(c);
            }
        }
        best.unwrap_or((cost + DEAD_END_PENALTY + self.leaf_cost(pose), dist))
    }

    /// One primitive, plus a rest before it if `rest`.
    fn step_cost(&self, rest: bool) -> f64 {
        1.0 + if rest {
            self.rest_cost.unwrap_or(0.0)
        } else {
            0.0
        }
    }
}

/// Expected progress per primitive towards a far goal: the mean chained step
/// length times the mean efficiency of zigzagging between the two primitives that
/// bracket the goal direction (for `n` evenly spread primitives, the mean of
/// `cos(pi/n) / cos(pi/n - a)` over `a` in `[0, pi/n]`; about 0.90 for five).
fn progress_per_step(chained: &[Effect]) -> f64 {
    let n = chained.len().max(1);
    let mean = chained
        .iter()
        .map(|e| e.displacement_in_body.norm())
        .sum::<f64>()
        / n as f64;
    let half = std::f64::consts::PI / n as f64;
    let k = 32;
    let eff = (0..k)
        .map(|j| {
            let a = half * (j as f64 + 0.5) / k as f64;
            half.cos() / (half - a).cos()
        })
        .sum::<f64>()
        / k as f64;
    (mean * if n >= 3 { eff } else { 1.0 }).max(1e-3)
}

fn better(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 < b.0 - 1e-9 || ((a.0 - b.0).abs() <= 1e-9 && a.1 < b.1 - 1e-12)
}

impl Planner for LookaheadPlanner {
    fn name(&self) -> &str {
        &self.name
    }

    fn choose(&mut self, ctx: &PlanContext) -> Option<Choice> {
        let effects = self.effects();
        let rest_cost = self.rest.map(|r| r.cost_primitives);
        // Leaves: the better of chaining and resting before every primitive, per
        // unit of cost.
        let chained = progress_per_step(&effects.chained_means());
        let rested = rest_cost.map_or(0.0, |c| progress_per_step(effects.after(None)) / (1.0 + c));
        let search = Search {
            ctx,
            progress_per_step_m: chained.max(rested),
            effects: &effects,
            depth: self.depth,
            rest_cost,
        };
        let x = ctx.robot_in_world;
        let mut best: Option<((f64, f64), Choice)> = None;
        for (rest, i, e) in search.options(self.last) {
            let next = e.apply(&x);
            if !ctx.admissible(x.position, next.position) {
                continue;
            }
            let c = search.best(&next, Some(i), 1, search.step_cost(rest));
            if best.as_ref().is_none_or(|(b, _)| better(c, *b)) {
                best = Some((
                    c,
                    Choice {
                        primitive: i,
                        predicted_robot_in_world: next,
                        rest_ms: match (rest, self.rest) {
                            (true, Some(r)) => r.rest_ms,
                            _ => 0,
                        },
                    },
                ));
            }
        }
        self.rest_chosen = best.as_ref().is_some_and(|(_, c)| c.rest_ms > 0);
        best.map(|(_, c)| c)
    }

    fn observe(&mut self, obs: &Observation) {
        // A rested primitive ran from rest: that is the context it teaches.
        let prev = if std::mem::take(&mut self.rest_chosen) {
            None
        } else {
            self.last
        };
        if let Model::Learned(m) = &mut self.model {
            let measured = Effect::between(&obs.before, &obs.after);
            if !m.observe_after(prev, obs.primitive, &measured) {
                tracing::debug!(
                    primitive = obs.primitive,
                    "measured effect ignored as an outlier"
                );
            }
        }
        self.last = Some(obs.primitive);
    }

    fn rested(&mut self) {
        self.last = None;
        self.rest_chosen = false;
    }

    fn learned_model(&self) -> Option<&LearnedModel> {
        match &self.model {
            Model::Learned(m) => Some(m),
            Model::Fixed(_) => None,
        }
    }

    fn model(&self) -> Vec<Effect> {
        match &self.model {
            Model::Learned(m) => m.means_after(self.last),
            Model::Fixed(e) => e.after(self.last).to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::{
        LearnedPriors, Navigator, Next, NominalModel, PlannerConfig, SequenceEffects,
    };

    use crate::planner::testing::{ctx, floor};

    #[test]
    fn steps_to_cover_uses_the_spanning_pair() {
        let steps = [Vec2::new(0.02, 0.0), Vec2::new(0.0, 0.01)];
        assert!((steps_to_cover(Vec2::new(0.1, 0.0), &steps) - 5.0).abs() < 1e-9);
        assert!((steps_to_cover(Vec2::new(0.1, 0.1), &steps) - 15.0).abs() < 1e-9);
        // Behind both: large.
        assert!(steps_to_cover(Vec2::new(-0.1, -0.1), &steps) > 50.0);
    }

    /// A true model where the primitive closest to the goal direction is weak:
    /// greedy (nominal) keeps using it, the oracle goes with the strong pair.
    fn lopsided() -> Vec<Effect> {
        NominalModel::paper()
            .iter()
            .enumerate()
            .map(|(i, n)| Effect {
                displacement_in_body: Vec2::from_angle(n.phi_rad)
                    * if i == 0 { 0.006 } else { 0.025 },
                rotation_rad: 0.0,
            })
            .collect()
    }

    fn run(planner: Box<dyn Planner>, truth: &[Effect], goal: Vec2) -> Option<usize> {
        let cfg = PlannerConfig::default();
        let mut nav = Navigator::new(planner, &cfg, floor());
        let mut pose = Pose2::new(0.0, -0.15, 0.0);
        for _ in 0..200 {
            match nav.next(pose, goal) {
                Next::Execute(c) => {
                    let after = truth[c.primitive].apply(&pose);
                    nav.observe(c.primitive, pose, after);
                    pose = after;
                }
                Next::Reached { .. } => return Some(nav.executed()),
                Next::Stop(_) => return None,
            }
        }
        None
    }

    #[test]
    fn oracle_and_learned_beat_greedy_on_a_lopsided_robot() {
        let truth = lopsided();
        let goal = Vec2::new(0.0, 0.15);
        let greedy = run(
            Box::new(super::super::GreedyPlanner::new(NominalModel::paper())),
            &truth,
            goal,
        )
        .unwrap();
        let oracle = run(
            Box::new(LookaheadPlanner::fixed("oracle", truth.clone(), 3)),
            &truth,
            goal,
        )
        .unwrap();
        let learned = run(
            Box::new(LookaheadPlanner::learned(
                LearnedModel::new(&NominalModel::paper(), &LearnedPriors::default()),
                3,
            )),
            &truth,
            goal,
        )
        .unwrap();
        assert!(oracle < greedy, "oracle {oracle} greedy {greedy}");
        assert!(learned < greedy, "learned {learned} greedy {greedy}");
        // Learning costs a little exploration, within 15 % of knowing the truth.
        assert!(
            learned as f64 <= oracle as f64 * 1.15,
            "learned {learned} oracle {oracle}"
        );
    }

    /// A (synthetic) robot whose primitives move a third as far when repeated.
    /// A planner that knows it interleaves neighbours instead of repeating; one
    /// with the context-averaged effects repeats; both run the same goals.
    #[test]
    fn knowing_sequence_effects_avoids_weak_transitions() {
        let base: Vec<Effect> = NominalModel::paper()
            .iter()
            .map(|n| Effect {
                displacement_in_body: Vec2::from_angle(n.phi_rad) * 0.02,
                rotation_rad: 0.0,
            })
            .collect();
        let rows: Vec<Vec<Effect>> = std::iter::once(None)
            .chain((0..5).map(Some))
            .map(|prev: Option<usize>| {
                (0..5)
                    .map(|i| {
                        let weak = prev == Some(i);
                        Effect {
                            displacement_in_body: base[i].displacement_in_body
                                * if weak { 0.33 } else { 1.0 },
                            rotation_rad: 0.0,
                        }
                    })
                    .collect()
            })
            .collect();
        let truth = SequenceEffects::new(rows).unwrap();
        let run_seq = |planner: Box<dyn Planner>, start: Pose2, goal: Vec2| {
            let cfg = PlannerConfig::default();
            let mut nav = Navigator::new(planner, &cfg, floor());
            let mut pose = start;
            let mut prev = None;
            for _ in 0..300 {
                match nav.next(pose, goal) {
                    Next::Execute(c) => {
                        let after = truth.after(prev)[c.primitive].apply(&pose);
                        nav.observe(c.primitive, pose, after);
                        prev = Some(c.primitive);
                        pose = after;
                    }
                    Next::Reached { .. } => return nav.executed(),
                    Next::Stop(r) => panic!("stopped: {r}"),
                }
            }
            panic!("never reached");
        };
        let (mut aware, mut averaged) = (0, 0);
        for k in 0..12 {
            let a = k as f64 * 0.55;
            let start = Pose2::new(0.0, 0.0, a);
            let goal = Vec2::from_angle(a * 1.7 + 0.3) * 0.15;
            aware += run_seq(
                Box::new(LookaheadPlanner::fixed_sequence("oracle", truth.clone(), 3)),
                start,
                goal,
            );
            averaged += run_seq(
                Box::new(LookaheadPlanner::fixed("avg", truth.chained_means(), 3)),
                start,
                goal,
            );
        }
        assert!(
            (aware as f64) < 0.95 * averaged as f64,
            "aware {aware} averaged {averaged}"
        );
    }

    #[test]
    fn accounts_for_rotation() {
        // Primitive 0 turns the body by 30 deg each time; predicting that, the
        // planner's predicted heading follows.
        let mut effects = lopsided();
        effects[0].rotation_rad = 30f64.to_radians();
        let mut p = LookaheadPlanner::fixed("oracle", effects.clone(), 2);
        let c = p
            .choose(&ctx(Pose2::new(0.0, 0.0, 0.0), Vec2::new(0.0, 0.003)))
            .unwrap();
        assert_eq!(
            c.predicted_robot_in_world,
            effects[c.primitive].apply(&Pose2::new(0.0, 0.0, 0.0))
        );
    }

    #[test]
    fn never_predicts_leaving_the_tank() {
        let truth = lopsided();
        let mut p = LookaheadPlanner::fixed("oracle", truth, 3);
        // Goal outside the allowed area beyond the top wall.
        let c = ctx(Pose2::new(0.0, 0.19, 0.0), Vec2::new(0.0, 0.29));
        for _ in 0..10 {
            if let Some(choice) = p.choose(&c) {
                assert_eq!(
                    c.bounds.violation(choice.predicted_robot_in_world.position),
                    0.0
                );
            }
        }
    }

    #[test]
    fn follows_a_moving_goal() {
        // The goal is re-read before every choice: moving it to the other side
        // reverses the chosen direction.
        let truth = lopsided();
        let cfg = PlannerConfig::default();
        let mut nav = Navigator::new(
            Box::new(LookaheadPlanner::fixed("oracle", truth.clone(), 3)),
            &cfg,
            floor(),
        );
        let mut pose = Pose2::new(0.0, 0.0, 0.0);
        let mut reached = false;
        for k in 0..100 {
            // Goal drifts along x at 5 mm per primitive.
            let goal = Vec2::new(-0.3 + 0.005 * k as f64, 0.1);
            match nav.next(pose, goal) {
                Next::Execute(c) => {
                    let after = truth[c.primitive].apply(&pose);
                    nav.observe(c.primitive, pose, after);
                    pose = after;
                }
                Next::Reached { .. } => {
                    reached = true;
                    break;
                }
                Next::Stop(r) => panic!("stopped: {r}"),
            }
        }
        assert!(reached);
    }

    /// A synthetic robot like the simulated one: 2.25 cm from rest, 1.65 cm
    /// chained. Runs a planner; a rest before a primitive gives the from-rest row.
    fn run_warm(planner: Box<dyn Planner>, cfg: &PlannerConfig, goal: Vec2) -> (usize, usize) {
        let row = |r: f64| -> Vec<Effect> {
            NominalModel::paper()
                .iter()
                .map(|n| Effect {
                    displacement_in_body: Vec2::from_angle(n.phi_rad) * r,
                    rotation_rad: 0.0,
                })
                .collect()
        };
        let truth = SequenceEffects::new(
            std::iter::once(row(0.0225))
                .chain((0..5).map(|_| row(0.0165)))
                .collect(),
        )
        .unwrap();
        let mut nav = Navigator::new(planner, cfg, floor());
        let mut pose = Pose2::new(-0.2, -0.1, 0.4);
        let (mut prev, mut rests) = (None, 0);
        for _ in 0..200 {
            match nav.next(pose, goal) {
                Next::Execute(c) => {
                    if c.rest_ms > 0 {
                        prev = None;
                        rests += 1;
                    }
                    let after = truth.after(prev)[c.primitive].apply(&pose);
                    nav.observe(c.primitive, pose, after);
                    prev = Some(c.primitive);
                    pose = after;
                }
                Next::Reached { .. } => return (nav.executed(), rests),
                Next::Stop(r) => panic!("stopped: {r}"),
            }
        }
        panic!("never reached");
    }

    fn learned_with(cfg: &PlannerConfig) -> Box<dyn Planner> {
        crate::planner::build(
            crate::planner::PlannerKind::Learned,
            &NominalModel::paper(),
            cfg,
            None,
            None,
        )
        .unwrap()
    }

    #[test]
    fn resting_saves_primitives_when_energy_is_the_objective() {
        let goal = Vec2::new(0.25, 0.12);
        let go = PlannerConfig {
            objective: crate::planner::Objective::Primitives,
            ..PlannerConfig::default()
        };
        assert_eq!(go.rest_ms, 0);
        let rest = PlannerConfig {
            rest_ms: 1500,
            ..go.clone()
        };
        // Learned from the prior and its own measurements only.
        let (n_go, r_go) = run_warm(learned_with(&go), &go, goal);
        let (n_rest, r_rest) = run_warm(learned_with(&rest), &rest, goal);
        assert_eq!(r_go, 0);
        assert!(r_rest > n_rest / 2, "rested {r_rest} of {n_rest}");
        assert!(
            (n_rest as f64) < 0.85 * n_go as f64,
            "rest {n_rest} go {n_go}"
        );
    }

    #[test]
    fn resting_is_refused_when_it_does_not_pay_in_time() {
        // 1.5 s rest for 2.25 instead of 1.65 cm, against 2.55 s per primitive:
        // 4.05 s per 2.25 cm is slower than 2.55 s per 1.65 cm.
        let cfg = PlannerConfig {
            rest_ms: 1500,
            objective: crate::planner::Objective::Time,
            primitive_time_s: 2.55,
            ..PlannerConfig::default()
        };
        let (n, rests) = run_warm(learned_with(&cfg), &cfg, Vec2::new(0.25, 0.12));
        // At most once, at the end, where one longer rested step saves a whole
        // primitive (4.05 s instead of 2 x 2.55 s): that is time well spent.
        assert!(rests <= 1, "rested {rests} of {n} primitives");
        // A cheap rest (fast primitives are the slow part) pays in time too.
        let cheap = PlannerConfig {
            rest_ms: 200,
            primitive_time_s: 10.0,
            ..cfg.clone()
        };
        let (n, rests) = run_warm(learned_with(&cheap), &cheap, Vec2::new(0.25, 0.12));
        assert!(rests > n / 2, "rested {rests} of {n}");
        // A rest no longer than the executor's cooling wait it replaces is free.
        let replaces_wait = PlannerConfig {
            rest_ms: 200,
            cooling_wait_s: 0.2,
            ..cfg.clone()
        };
        let opt = replaces_wait.rest_option().expect("resting is on");
        assert_eq!(opt.cost_primitives, 0.0);
        let longer = PlannerConfig {
            rest_ms: 1500,
            cooling_wait_s: 0.5,
            ..cfg
        };
        let opt = longer.rest_option().expect("resting is on");
        assert!((opt.cost_primitives - 1.0 / 2.55).abs() < 1e-12);
    }

    #[test]
    fn greedy_never_rests() {
        let cfg = PlannerConfig {
            rest_ms: 1500,
            ..PlannerConfig::default()
        };
        let (_, rests) = run_warm(
            Box::new(super::super::GreedyPlanner::new(NominalModel::paper())),
            &cfg,
            Vec2::new(0.25, 0.12),
        );
        assert_eq!(rests, 0);
    }
}
