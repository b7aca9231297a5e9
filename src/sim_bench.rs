//! `brittlestar sim-bench`: the planners compared over seeded episodes in the fast
//! headless simulator ([`crate::sim::headless::HeadlessSim`]: physics and the real
//! onboard firmware logic in simulated time).
//!
//! Each episode is one robot (limb strengths freshly drawn from the episode's seed),
//! a random start pose and a goal 30 to 60 cm away inside the tank (minus the
//! planner's wall margin); every planner gets the same episodes. Poses reach the
//! planner through a camera model (Gaussian noise, `camera_sigma_m` on each axis and
//! `camera_sigma_deg` on the heading), never as truth; path length is measured on
//! the true poses. Each episode is the daemon's own loop: the pilot core
//! ([`crate::pilot::headless::seek`]) decides, measures each primitive after its
//! settle tail and rests, and every primitive runs through the daemon's executor
//! and safety supervisor ([`SimRunner`]): its cooling wait counts in the time to
//! goal.
//!
//! Learning across episodes (`learned`): the estimate carries from one episode to
//! the next, as a lab's persisted file does between runs, but every episode starts
//! from it *relaxed* to the prior's uncertainty ([`LearnedModel::relaxed`]): the
//! limbs were redrawn, so what carries over is the population's scale and bias,
//! not the last robot's quirks. `--learned-fresh` starts every episode from the
//! nominal prior instead.
//!
//! `oracle` knows each primitive's true mean effect on that episode's robot in
//! every sequence context (from rest, and right after each primitive: a primitive
//! started while the last one's springs are still warm moves the robot much less
//! when it reuses them), measured on a clone of it (same seed, same fault) with
//! true poses, back to back with the executor's cooling wait as in an episode
//! ([`measure_true_effects`]). By default ([`OracleEstimate::Expected`]) the
//! clone's process noise is held at its mean, which makes it deterministic: one
//! run per context gives the effect with no sampling error, at half the cost of
//! two noisy samples, and closer to the noisy robot's mean than two samples
//! are (`cargo bench --bench oracle_estimate` measures both).
//!
//! The oracle's measurements are in [`oracle`]. This module must not touch the link
//! or real hardware.

mod oracle;
pub use oracle::{
    measure_true_effects, nominal_models, oracle_estimate_error, transition_cover, EstimateError,
};
use std::path::PathBuf;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::Config;
use crate::control::AbortReason;
use crate::geometry::{wrap_angle, Pose2, Vec2};
use crate::pilot::headless::{manual_core, play, seek, seen_after, Cameras, SimClock};
use crate::pilot::{PilotCore, PilotSettings};
use crate::planner::{
    self, Effect, LearnedModel, NominalModel, PlannerKind, SequenceEffects, StopReason,
};
use crate::primitives::PrimitiveLibrary;
use crate::sim::runner::SimRunner;

/// Which robots the episodes get (`--scenario`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    /// The robot as built (its manufacturing spread only).
    Healthy,
    /// One seeded limb at 30 % of its strength.
    WeakLimb,
    /// One seeded SMA spring dead (conducts nothing).
    DeadSma,
    /// One of the three, drawn per episode.
    Mixed,
}

impl Scenario {
    pub fn as_str(self) -> &'static str {
        match self {
            Scenario::Healthy => "healthy",
            Scenario::WeakLimb => "weak-limb",
            Scenario::DeadSma => "dead-sma",
            Scenario::Mixed => "mixed",
        }
    }
}

/// Strength left to the weak limb of `weak-limb`.
pub const WEAK_LIMB_STRENGTH: f64 = 0.3;

/// What is wrong with one episode's robot. Greedy plans with the nominal model
/// regardless; the oracle measures its true effects on a clone with the same fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Fault {
    None,
    WeakLimb { limb: usize },
    DeadSma { index: usize },
}

impl Fault {
    /// The scenario name this fault belongs to.
    pub fn scenario(self) -> Scenario {
        match self {
            Fault::None => Scenario::Healthy,
            Fault::WeakLimb { .. } => Scenario::WeakLimb,
            Fault::DeadSma { .. } => Scenario::DeadSma,
        }
    }

    /// The episode's fault under `scenario`, drawn from its robot's seed.
    pub fn draw(scenario: Scenario, sim_seed: u64) -> Fault {
        let mut rng = ChaCha8Rng::seed_from_u64(sim_seed ^ 0x0fa0_17ed);
        let kind = match scenario {
            Scenario::Mixed => match rng.random_range(0..3u32) {
                0 => Scenario::Healthy,
                1 => Scenario::WeakLimb,
                _ => Scenario::DeadSma,
            },
            s => s,
        };
        match kind {
            Scenario::WeakLimb => Fault::WeakLimb {
                limb: rng.random_range(0..crate::sim::scene::LIMBS),
            },
            Scenario::DeadSma => Fault::DeadSma {
                index: rng.random_range(0..crate::sim::robot::SPRINGS),
            },
            _ => Fault::None,
        }
    }

    /// Applies the fault to a freshly built robot.
    pub fn apply(self, runner: &mut SimRunner) {
        let mut sim = runner.sim();
        let robot = sim.core_mut().robot_mut();
        match self {
            Fault::None => {}
            Fault::WeakLimb { limb } => {
                let mut st = robot.limb_strengths();
                if let Some(v) = st.get_mut(limb) {
                    *v *= WEAK_LIMB_STRENGTH;
                }
                robot.set_limb_strengths(st);
            }
            Fault::DeadSma { index } => robot.kill_spring(index),
        }
    }
}

/// How the oracle measures the true effects ([`measure_true_effects`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum OracleEstimate {
    /// On a clone whose process noise is held at its mean
    /// ([`crate::sim::robot::RobotSim::set_noise_at_mean`]): deterministic, so one
    /// run per context is that robot's effect with no sampling error (31
    /// primitives, against 61 for two samples and 121 for four). The default.
    /// Against a 16-sample mean on six robots (`cargo bench --bench
    /// oracle_estimate`): RMS 3.79 mm and 1.27 deg per effect, against 5.20 mm
    /// and 3.15 deg for 2 samples and 3.81 mm and 2.16 deg for 4. Of the 16-sample
    /// reference's own noise (~1.7 mm) taken out, what is left is a bias of
    /// ~3.4 mm (the friction's spread acts on the gait non-linearly), where two
    /// samples scatter by ~4.9 mm and four by ~3.5 mm.
    Expected,
    /// The mean of `repeats` runs per context on the noisy clone (sampling
    /// error ~0.45 cm / sqrt(repeats) on each effect).
    Sampled { repeats: usize },
}

/// Bench settings.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub episodes: usize,
    pub seed: u64,
    pub planners: Vec<PlannerKind>,
    pub camera_sigma_m: f64,
    pub camera_sigma_deg: f64,
    pub goal_min_m: f64,
    pub goal_max_m: f64,
    /// How the oracle learns each primitive's true effect in each sequence
    /// context ([`OracleEstimate`]).
    pub oracle: OracleEstimate,
    /// Start every learned episode from the nominal prior.
    pub learned_fresh: bool,
    /// Load the learned estimate from here (if it exists) and save it at the end.
    pub learned_state: Option<PathBuf>,
    /// Which robots the episodes get.
    pub scenario: Scenario,
    /// The paper's stationary-goal run (`--distance-m`): the distance the robot
    /// must cover to reach the goal state. The paper's caption counts what the
    /// robot moved ("moves roughly 40 cm over the course of 50 seconds to reach
    /// the goal state, stopping before collision"), not where the ball was, so
    /// every goal is placed this far plus `planner.tolerance_m` from its start.
    /// Overrides `goal_min_m`/`goal_max_m`.
    pub travel_m: Option<f64>,
    /// One robot for every episode (`--robot-seed`): built from this seed, its
    /// fault drawn from it under `scenario`, each episode with noise of its own
    /// (the per-robot bench, as `learn-primitives --robot-seed` trains on).
    pub robot_seed: Option<u64>,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            episodes: 200,
            seed: 1,
            planners: vec![
                PlannerKind::Greedy,
                PlannerKind::Learned,
                PlannerKind::Oracle,
            ],
            camera_sigma_m: 0.003,
            camera_sigma_deg: 1.0,
            goal_min_m: 0.30,
            goal_max_m: 0.60,
            oracle: OracleEstimate::Expected,
            learned_fresh: false,
            learned_state: None,
            scenario: Scenario::Healthy,
            travel_m: None,
            robot_seed: None,
        }
    }
}

/// Why the bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("simulator: {0}")]
    Sim(String),
    #[error("{0}")]
    Setup(String),
}

/// One episode's setup.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Episode {
    pub index: usize,
    /// The robot's seed (its build, and its noise unless `noise_seed`).
    pub sim_seed: u64,
    /// The noise of this episode when the robot is one for every episode
    /// (`BenchOptions::robot_seed`).
    pub noise_seed: Option<u64>,
    pub start: Pose2,
    pub goal: Vec2,
    /// What is wrong with this episode's robot.
    pub fault: Fault,
}

/// What one planner did in one episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeResult {
    pub episode: usize,
    pub success: bool,
    pub primitives: usize,
    /// Wall time including cooling waits and the planner's rests.
    pub time_s: f64,
    /// Primitives the planner rested before (dwell of `planner.rest_ms`).
    pub rests: usize,
    /// True path length and straight start-goal distance.
    pub path_m: f64,
    pub straight_m: f64,
    /// Fraction of primitives after which the true distance to the goal fell.
    pub monotonic_fraction: f64,
    pub stop: Option<StopReason>,
    /// Host-side clips (should be 0: the executor waits for cooling).
    pub safety_clips: u64,
    /// SMAs the robot refused over the episode (cooling, too many).
    pub robot_refusals: u32,
}

/// Per-planner summary (the JSON fields of the issue, plus a few diagnostics).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannerSummary {
    pub success_rate: f64,
    pub median_primitives: f64,
    pub p90_primitives: f64,
    pub median_time_s: f64,
    pub p90_time_s: f64,
    /// Fraction of primitives the planner rested before.
    pub rest_fraction: f64,
    pub path_efficiency: f64,
    pub mean_step_m: f64,
    pub monotonic_fraction: f64,
    pub safety_clips: u64,
    pub robot_refusals: u64,
    /// Why the failed episodes stopped.
    pub failures: std::collections::BTreeMap<String, usize>,
}

/// The whole bench.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub episodes: usize,
    pub seed: u64,
    pub scenario: Scenario,
    /// The range the start-goal distances were drawn from (m).
    pub goal_min_m: f64,
    pub goal_max_m: f64,
    /// `--distance-m`: the distance each robot had to cover (the goal is this
    /// plus the tolerance away); `null` otherwise.
    pub travel_m: Option<f64>,
    pub planners: std::collections::BTreeMap<String, PlannerSummary>,
    /// The same summaries per scenario of the episodes' robots (under `mixed`,
    /// each of the three; otherwise the one), per planner.
    pub scenarios:
        std::collections::BTreeMap<String, std::collections::BTreeMap<String, PlannerSummary>>,
    pub ratios: std::collections::BTreeMap<String, f64>,
    #[serde(skip)]
    pub results: std::collections::BTreeMap<String, Vec<EpisodeResult>>,
    pub wall_s: f64,
}

/// The start-goal distances the episodes are drawn from (m): `goal_min_m` to
/// `goal_max_m`, or exactly `travel_m` plus the tolerance.
pub fn goal_range(config: &Config, opts: &BenchOptions) -> Result<(f64, f64), BenchError> {
    match opts.travel_m {
        Some(t) if t.is_finite() && t > 0.0 => {
            let d = t + config.planner.tolerance_m;
            Ok((d, d))
        }
        Some(t) => Err(BenchError::Setup(format!(
            "distance to cover {t} m: needs a positive distance"
        ))),
        None => Ok((opts.goal_min_m, opts.goal_max_m)),
    }
}

/// The episodes for `seed`: identical for every planner.
pub fn episodes(config: &Config, opts: &BenchOptions) -> Result<Vec<Episode>, BenchError> {
    let (goal_min_m, goal_max_m) = goal_range(config, opts)?;
    let floor = config.tank.floor();
    let m = config.planner.tank_margin_m + 0.01;
    let (lo, hi) = (floor.min + Vec2::new(m, m), floor.max - Vec2::new(m, m));
    if hi.x <= lo.x || hi.y <= lo.y {
        return Err(BenchError::Setup(
            "the tank minus planner.tank_margin_m leaves no room".into(),
        ));
    }
    if !(goal_min_m.is_finite()
        && goal_min_m > 0.0
        && goal_max_m.is_finite()
        && goal_max_m >= goal_min_m)
    {
        return Err(BenchError::Setup(format!(
            "goal distance {}..{} m: needs 0 < min <= max",
            goal_min_m, goal_max_m
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut out = Vec::with_capacity(opts.episodes);
    for index in 0..opts.episodes {
        let drawn: u64 = rng.random();
        let (sim_seed, noise_seed) = match opts.robot_seed {
            Some(robot) => (robot, Some(drawn >> 1)),
            None => (drawn, None),
        };
        let mut found = None;
        for _ in 0..10_000 {
            let start = Vec2::new(
                lo.x + (hi.x - lo.x) * rng.random::<f64>(),
                lo.y + (hi.y - lo.y) * rng.random::<f64>(),
            );
            let d = goal_min_m + (goal_max_m - goal_min_m) * rng.random::<f64>();
            let a = (2.0 * rng.random::<f64>() - 1.0) * std::f64::consts::PI;
            let goal = start + Vec2::from_angle(a) * d;
            if goal.x >= lo.x && goal.x <= hi.x && goal.y >= lo.y && goal.y <= hi.y {
                let theta = wrap_angle((2.0 * rng.random::<f64>() - 1.0) * std::f64::consts::PI);
                found = Some(Episode {
                    index,
                    sim_seed,
                    noise_seed,
                    start: Pose2 {
                        position: start,
                        theta_rad: theta,
                    },
                    goal,
                    fault: Fault::draw(opts.scenario, sim_seed),
                });
                break;
            }
        }
        out.push(found.ok_or_else(|| {
            BenchError::Setup(format!(
                "no start/goal pair {}..{} m apart fits the tank",
                goal_min_m, goal_max_m
            ))
        })?);
    }
    Ok(out)
}

/// The simulated robot driven by the daemon's executor and supervisor
/// ([`SimRunner`]), with the count of the supervisor's clips; with a library
/// ([`Rig::playing`]), a pilot core that plays its primitives one by one as
/// `POST /primitives/{name}/run` does.
struct Rig {
    runner: SimRunner,
    clips: u64,
    clock: SimClock,
    core: Option<PilotCore>,
}

impl Rig {
    fn new(config: &Config, seed: u64, fault: Fault) -> Result<Self, BenchError> {
        let mut runner = SimRunner::new(&config.sim, &config.tank, &config.safety, seed)
            .map_err(|e| BenchError::Sim(e.to_string()))?;
        fault.apply(&mut runner);
        Ok(Self {
            runner,
            clips: 0,
            clock: SimClock::new(),
            core: None,
        })
    }

    /// The rig with a core over `library` for [`Rig::run`].
    fn playing(mut self, config: &Config, library: &PrimitiveLibrary) -> Result<Self, BenchError> {
        let core =
            manual_core(config, library, &self.clock, &self.runner).map_err(BenchError::Setup)?;
        self.core = Some(core);
        Ok(self)
    }

    fn set_pose(&mut self, pose: Pose2) {
        self.runner.sim().set_pose(pose);
    }

    fn true_pose(&self) -> Pose2 {
        self.runner.sim().true_pose()
    }

    /// The library's primitive `index`, played by the core through the
    /// executor (its cooling wait first) and its settle tail waited as the
    /// core waits it, the core seeing the true pose before and after. Returns
    /// the true outcome.
    fn run(&mut self, index: usize) -> Result<crate::sim::headless::PrimitiveOutcome, BenchError> {
        let core = self
            .core
            .as_mut()
            .ok_or_else(|| BenchError::Setup("the rig has no library to play".into()))?;
        let name = core
            .library()
            .primitives
            .get(index)
            .map(|p| p.name.clone())
            .ok_or_else(|| BenchError::Setup(format!("no primitive {index}")))?;
        let seen = Some(self.runner.sim().true_pose());
        let r = play(core, &mut self.runner, &self.clock, &name, seen)
            .map_err(|e| BenchError::Setup(e.to_string()))?
            .run;
        seen_after(core, &self.runner, &self.clock, Some(r.outcome.end));
        let clipped = r
            .execution
            .commands
            .iter()
            .filter(|c| c.sent != c.requested)
            .count();
        if clipped > 0 {
            self.clips += clipped as u64;
            tracing::warn!(primitive = %name, trips = ?r.execution.trips, "host supervisor clipped a bench command");
        }
        Ok(r.outcome)
    }
}

/// Runs one planner on one episode through the daemon's loop: the pilot core
/// ([`crate::pilot::headless::seek`]) with the executor and the safety supervisor
/// on the simulated robot. Returns the result and the planner (with whatever it
/// learned).
fn run_episode(
    config: &Config,
    library: &PrimitiveLibrary,
    opts: &BenchOptions,
    ep: &Episode,
    planner: Box<dyn planner::Planner>,
) -> Result<(EpisodeResult, Option<LearnedModel>), BenchError> {
    let mut rig = Rig::new(config, ep.sim_seed, ep.fault)?;
    if let Some(noise) = ep.noise_seed {
        // The same robot, with this episode's noise (and floor friction draw).
        let mut robot = rig.runner.sim();
        robot
            .core_mut()
            .robot_mut()
            .place_at_rest(ep.start, Some(noise));
    }
    rig.set_pose(ep.start);
    let mut cameras = Cameras::new(
        ep.noise_seed.unwrap_or(ep.sim_seed) ^ 0x00ca_3e7a,
        opts.camera_sigma_m,
        opts.camera_sigma_deg,
    );
    let mut core = PilotCore::new(
        PilotSettings::from_config(config),
        std::sync::Arc::new(library.clone()),
        planner,
        false,
    );
    let run = seek(&mut core, &mut rig.runner, &mut cameras, ep.goal)
        .map_err(|e| BenchError::Setup(format!("episode {}: {e}", ep.index)))?;
    let stop = match run.record.reason {
        Some(AbortReason::MaxPrimitives) => Some(StopReason::MaxPrimitives),
        Some(AbortReason::Stall) => Some(StopReason::Stalled),
        Some(AbortReason::TankBounds) => Some(StopReason::NoAdmissibleStep),
        _ => None,
    };
    if run.clips > 0 {
        tracing::warn!(
            episode = ep.index,
            clips = run.clips,
            "host supervisor clipped bench commands"
        );
    }
    let n = run.primitives;
    Ok((
        EpisodeResult {
            episode: ep.index,
            success: run.reached(),
            primitives: n,
            time_s: run.time_s,
            rests: run.rests,
            path_m: run.path_m,
            straight_m: ep.start.position.distance(ep.goal),
            monotonic_fraction: if n == 0 {
                1.0
            } else {
                run.falls as f64 / n as f64
            },
            stop,
            safety_clips: run.clips,
            robot_refusals: run.refusals,
        },
        core.learned_model().cloned(),
    ))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The median (interpolated); NaN for an empty sample.
pub fn median_of(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    quantile(&v, 0.5)
}

fn summarise(results: &[EpisodeResult]) -> PlannerSummary {
    let ok: Vec<&EpisodeResult> = results.iter().filter(|r| r.success).collect();
    let mut times: Vec<f64> = ok.iter().map(|r| r.time_s).collect();
    times.sort_by(|a, b| a.total_cmp(b));
    let mut prims: Vec<f64> = ok.iter().map(|r| r.primitives as f64).collect();
    prims.sort_by(|a, b| a.total_cmp(b));
    let total_prims: usize = results.iter().map(|r| r.primitives).sum();
    let total_path: f64 = results.iter().map(|r| r.path_m).sum();
    PlannerSummary {
        success_rate: ok.len() as f64 / results.len().max(1) as f64,
        median_primitives: quantile(&prims, 0.5),
        p90_primitives: quantile(&prims, 0.9),
        median_time_s: quantile(&times, 0.5),
        p90_time_s: quantile(&times, 0.9),
        rest_fraction: results.iter().map(|r| r.rests).sum::<usize>() as f64
            / total_prims.max(1) as f64,
        path_efficiency: median_of(
            ok.iter()
                .filter(|r| r.path_m > 0.0)
                .map(|r| r.straight_m / r.path_m)
                .collect(),
        ),
        mean_step_m: total_path / total_prims.max(1) as f64,
        monotonic_fraction: median_of(results.iter().map(|r| r.monotonic_fraction).collect()),
        safety_clips: results.iter().map(|r| r.safety_clips).sum(),
        robot_refusals: results.iter().map(|r| r.robot_refusals as u64).sum(),
        failures: results.iter().filter_map(|r| r.stop).fold(
            std::collections::BTreeMap::new(),
            |mut m, s| {
                *m.entry(format!("{s:?}")).or_insert(0) += 1;
                m
            },
        ),
    }
}

/// Median primitives of `a` over median of `b`, over the episodes both reached.
fn ratio(a: &[EpisodeResult], b: &[EpisodeResult]) -> f64 {
    ratio_of(a, b, |r| r.primitives as f64)
}

/// Median `f` of `a` over median `f` of `b`, over the episodes both reached.
fn ratio_of(a: &[EpisodeResult], b: &[EpisodeResult], f: fn(&EpisodeResult) -> f64) -> f64 {
    let pairs: Vec<(f64, f64)> = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.success && y.success)
        .map(|(x, y)| (f(x), f(y)))
        .collect();
    let ma = median_of(pairs.iter().map(|p| p.0).collect());
    let mb = median_of(pairs.iter().map(|p| p.1).collect());
    ma / mb
}

/// Greedy, the daemon's planner, to each of `opts`' episodes with `library`
/// (its nominal model the library's): every episode's result (`opts.planners`
/// is not read). The learner's
/// goal-speed objective runs the closed loop through this, as the bench does.
pub fn greedy_episodes(
    config: &Config,
    library: &PrimitiveLibrary,
    opts: &BenchOptions,
) -> Result<Vec<EpisodeResult>, BenchError> {
    let nominal = nominal_models(library);
    episodes(config, opts)?
        .iter()
        .map(|ep| {
            let p = planner::build(PlannerKind::Greedy, &nominal, &config.planner, None, None)
                .map_err(BenchError::Setup)?;
            run_episode(config, library, opts, ep, p).map(|(r, _)| r)
        })
        .collect()
}

/// Runs the bench.
pub fn run(
    config: &Config,
    library: &PrimitiveLibrary,
    opts: &BenchOptions,
) -> Result<BenchReport, BenchError> {
    let started = std::time::Instant::now();
    let eps = episodes(config, opts)?;
    let (goal_min_m, goal_max_m) = goal_range(config, opts)?;
    let nominal = nominal_models(library);
    let mut results = std::collections::BTreeMap::new();
    let bar = crate::progress::bar((eps.len() * opts.planners.len()) as u64, "sim-bench");
    for &kind in &opts.planners {
        bar.set_message(kind.as_str());
        let mut rs = Vec::with_capacity(eps.len());
        let mut carried: Option<LearnedModel> = match (&opts.learned_state, kind) {
            (Some(path), PlannerKind::Learned) => Some(
                LearnedModel::load_or_prior(path, &nominal, &config.planner.learned)
                    .map_err(|e| BenchError::Setup(e.to_string()))?,
            ),
            _ => None,
        };
        // The oracle's truth depends only on the robot (its seed and fault):
        // measured once per robot, which `--robot-seed` makes one for all.
        let mut measured: Option<((u64, Fault), SequenceEffects)> = None;
        for ep in &eps {
            let truth = match kind {
                PlannerKind::Oracle => {
                    let robot = (ep.sim_seed, ep.fault);
                    let effects = match measured.take() {
                        Some((r, t)) if r == robot => t,
                        _ => measure_true_effects(
                            config,
                            library,
                            ep.sim_seed,
                            ep.fault,
                            opts.oracle,
                        )?,
                    };
                    measured = Some((robot, effects.clone()));
                    Some(effects)
                }
                _ => None,
            };
            if let Some(t) = &truth {
                for (c, row) in t.rows().iter().enumerate() {
                    for (i, e) in row.iter().enumerate() {
                        tracing::trace!(
                            episode = ep.index,
                            after = c as i64 - 1,
                            primitive = i,
                            dx = e.displacement_in_body.x,
                            dy = e.displacement_in_body.y,
                            rot_deg = e.rotation_rad.to_degrees(),
                            "true effect"
                        );
                    }
                }
            }
            let start_model = match (kind, &carried) {
                (PlannerKind::Learned, Some(m)) if !opts.learned_fresh => Some(m.relaxed()),
                _ => None,
            };
            if let Some(m) = &start_model {
                for (c, row) in m.sequence_effects().rows().iter().enumerate() {
                    tracing::trace!(
                        episode = ep.index,
                        after = c as i64 - 1,
                        effects = ?row
                            .iter()
                            .map(|e| {
                                let d = e.displacement_in_body;
                                (
                                    (1000.0 * d.norm()).round() / 10.0,
                                    d.y.atan2(d.x).to_degrees().round(),
                                    (10.0 * e.rotation_rad.to_degrees()).round() / 10.0,
                                )
                            })
                            .collect::<Vec<_>>(),
                        "learned start (cm, deg, rot deg)"
                    );
                }
            }
            let p = planner::build(kind, &nominal, &config.planner, start_model, truth)
                .map_err(BenchError::Setup)?;
            let (r, learned) = run_episode(config, library, opts, ep, p)?;
            if kind == PlannerKind::Learned {
                carried = learned;
            }
            tracing::debug!(
                planner = kind.as_str(),
                episode = ep.index,
                primitives = r.primitives,
                success = r.success,
                "episode"
            );
            rs.push(r);
            bar.inc(1);
        }
        if let (Some(path), PlannerKind::Learned, Some(m)) = (&opts.learned_state, kind, &carried) {
            m.save(path).map_err(|e| BenchError::Setup(e.to_string()))?;
        }
        results.insert(kind.as_str().to_string(), rs);
    }
    bar.finish_and_clear();
    let planners = results
        .iter()
        .map(|(k, v)| (k.clone(), summarise(v)))
        .collect();
    let mut scenarios = std::collections::BTreeMap::new();
    for sc in [Scenario::Healthy, Scenario::WeakLimb, Scenario::DeadSma] {
        let idx: Vec<usize> = eps
            .iter()
            .enumerate()
            .filter(|(_, e)| e.fault.scenario() == sc)
            .map(|(i, _)| i)
            .collect();
        if idx.is_empty() {
            continue;
        }
        let per: std::collections::BTreeMap<String, PlannerSummary> = results
            .iter()
            .map(|(k, v)| {
                let sub: Vec<EpisodeResult> =
                    idx.iter().filter_map(|&i| v.get(i).cloned()).collect();
                (k.clone(), summarise(&sub))
            })
            .collect();
        scenarios.insert(sc.as_str().to_string(), per);
    }
    let mut ratios = std::collections::BTreeMap::new();
    let time = |r: &EpisodeResult| r.time_s;
    let prims = |r: &EpisodeResult| r.primitives as f64;
    if let (Some(l), Some(g)) = (results.get("learned"), results.get("greedy")) {
        ratios.insert("learned_over_greedy".into(), ratio(l, g));
        ratios.insert(
            "primitives_learned_over_greedy".into(),
            ratio_of(l, g, prims),
        );
        ratios.insert("time_learned_over_greedy".into(), ratio_of(l, g, time));
    }
    if let (Some(l), Some(o)) = (results.get("learned"), results.get("oracle")) {
        ratios.insert("learned_over_oracle".into(), ratio(l, o));
        ratios.insert(
            "primitives_learned_over_oracle".into(),
            ratio_of(l, o, prims),
        );
        ratios.insert("time_learned_over_oracle".into(), ratio_of(l, o, time));
    }
    if let (Some(o), Some(g)) = (results.get("oracle"), results.get("greedy")) {
        ratios.insert("oracle_over_greedy".into(), ratio(o, g));
        ratios.insert("time_oracle_over_greedy".into(), ratio_of(o, g, time));
    }
    Ok(BenchReport {
        episodes: eps.len(),
        seed: opts.seed,
        scenario: opts.scenario,
        goal_min_m,
        goal_max_m,
        travel_m: opts.travel_m,
        planners,
        scenarios,
        ratios,
        results,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The human-readable table.
pub fn render_table(r: &BenchReport) -> String {
    let mut s = format!(
        "sim-bench: {} episodes, seed {}, scenario {}, goals {:.2}-{:.2} m, {:.1} s wall\n{:<8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>8} {:>8} {:>8} {:>7}\n",
        r.episodes, r.seed, r.scenario.as_str(), r.goal_min_m, r.goal_max_m, r.wall_s, "planner", "success", "med n", "p90 n", "med t(s)", "p90 t(s)", "path eff", "step cm", "monoton", "rests"
    );
    for (k, p) in &r.planners {
        s.push_str(&format!(
            "{:<8} {:>7.1}% {:>8.1} {:>8.1} {:>9.1} {:>9.1} {:>8.3} {:>8.2} {:>8.2} {:>6.1}%\n",
            k,
            100.0 * p.success_rate,
            p.median_primitives,
            p.p90_primitives,
            p.median_time_s,
            p.p90_time_s,
            p.path_efficiency,
            100.0 * p.mean_step_m,
            p.monotonic_fraction,
            100.0 * p.rest_fraction
        ));
        if !p.failures.is_empty() {
            s.push_str(&format!("         failures: {:?}\n", p.failures));
        }
    }
    for (k, v) in &r.ratios {
        s.push_str(&format!("{k}: {v:.3}\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn transition_cover_has_every_ordered_pair_repeats_times() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for (n, r) in [(5, 1), (5, 4), (3, 2), (1, 3)] {
            let seq = transition_cover(n, r, &mut rng);
            assert_eq!(seq.len(), n * n * r + 1);
            let mut count = vec![0usize; n * n];
            for w in seq.windows(2) {
                count[w[0] * n + w[1]] += 1;
            }
            assert!(count.iter().all(|&c| c == r), "n {n} r {r}: {count:?}");
        }
        assert!(transition_cover(0, 3, &mut rng).is_empty());
    }

    /// The host books of back-to-back primitives with the cooling wait never clip.
    #[test]
    fn cooling_wait_then_schedule_never_clips() {
        let lib = PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml")).unwrap();
        let mut sup = crate::safety::SafetySupervisor::new(crate::safety::SafetyConfig::default());
        let mut now = Duration::from_millis(1);
        let n = lib.primitives.len();
        // Every ordered pair, and repeats.
        let order: Vec<usize> = (0..n * n)
            .flat_map(|k| [k / n, k % n])
            .chain([2, 2, 2, 0, 0])
            .collect();
        for (k, &i) in order.iter().enumerate() {
            let p = &lib.primitives[i];
            sup.pose_seen(now);
            sup.link_heard(now);
            let wait = sup.cooling_wait(now, &p.first_on());
            now += wait;
            for cmd in p.schedule() {
                let t = now + Duration::from_millis(cmd.t_ms as u64);
                sup.pose_seen(t);
                sup.link_heard(t);
                let d = sup.filter(t, cmd.mask, cmd.lease_ms);
                assert!(
                    d.clipped.is_empty(),
                    "step {k} {} at {}: {:?} (wait {wait:?})",
                    p.name,
                    cmd.t_ms,
                    d.trips
                );
            }
            now += Duration::from_millis(p.duration_ms() as u64);
        }
    }
}

#[cfg(test)]
mod rest_measurement {
    use super::*;

    /// How long the springs need to give back the "from rest" step: the step of
    /// primitive 0 right after primitive 1 (with the executor's cooling wait),
    /// after an extra dwell of 0 .. 5000 ms, against the step after a full settle.
    /// Run: `cargo test --release --lib sim_bench::rest_measurement -- --ignored --nocapture`
    #[test]
    #[ignore = "measurement: prints step length against dwell; run by hand (command above)"]
    fn step_length_against_dwell() {
        let cfg = Config::load(std::path::Path::new("config/sim.toml")).unwrap();
        let lib = PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml")).unwrap();
        for dwell in [0u64, 250, 500, 1000, 1500, 2000, 2500, 3000, 5000, 20_000] {
            let mut total = 0.0;
            let k = 5;
            for s in 0..k {
                let mut rig = Rig::new(&cfg, 100 + s, Fault::None)
                    .and_then(|r| r.playing(&cfg, &lib))
                    .unwrap();
                rig.set_pose(Pose2::default());
                for (a, b) in [(1usize, 0usize), (2, 1), (3, 2), (4, 3), (0, 4)] {
                    rig.set_pose(Pose2::default());
                    rig.runner.settle(20_000);
                    rig.run(a).unwrap();
                    rig.runner.idle(dwell);
                    let o = rig.run(b).unwrap();
                    total += o.start.position.distance(o.end.position);
                }
            }
            println!(
                "dwell {dwell} ms: step {:.2} cm",
                100.0 * total / (5 * k) as f64
            );
        }
    }
}

#[cfg(test)]
mod fault_measurement {
    use super::*;

    /// Each primitive's true chained effect (length, direction against the
    /// nominal, rotation) on healthy robots and with each limb weak or each
    /// spring of limb 1 dead: how a fault changes a primitive.
    /// Run: `cargo test --release --lib sim_bench::fault_measurement -- --ignored --nocapture`
    #[test]
    #[ignore = "measurement: prints each primitive's effect under faults; run by hand (command above)"]
    fn primitive_effects_under_faults() {
        let cfg = Config::load(std::path::Path::new("config/sim.toml")).unwrap();
        let lib = PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml")).unwrap();
        let nominal = lib.nominal_models();
        let mut faults = vec![("healthy".to_string(), Fault::None)];
        for limb in 0..5 {
            faults.push((format!("weak limb {limb}"), Fault::WeakLimb { limb }));
        }
        for role in 0..4 {
            faults.push((format!("dead 4+{role}"), Fault::DeadSma { index: 4 + role }));
        }
        for (name, fault) in faults {
            let mut line = format!("{name:>12}:");
            let seeds = [11u64, 12, 13];
            let mut acc = vec![(0.0, 0.0, 0.0); nominal.len()];
            for &s in &seeds {
                let t =
                    measure_true_effects(&cfg, &lib, s, fault, OracleEstimate::Expected).unwrap();
                for (i, e) in t.chained_means().iter().enumerate() {
                    let d = e.displacement_in_body;
                    let dir = wrap_angle(d.y.atan2(d.x) - nominal[i].phi_rad).to_degrees();
                    acc[i].0 += 100.0 * d.norm() / seeds.len() as f64;
                    acc[i].1 += dir / seeds.len() as f64;
                    acc[i].2 += e.rotation_rad.to_degrees() / seeds.len() as f64;
                }
            }
            for (l, d, r) in acc {
                line.push_str(&format!("  {l:4.2}cm {d:+5.1}d {r:+5.1}r"));
            }
            println!("{line}");
        }
    }
}
