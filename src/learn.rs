//! `brittlestar learn-primitives`: a faster gait for this robot, found by search
//! in the simulator (the paper's "statistical learning instead of a trial and
//! error process"). The gait's free parameters and structure come from a
//! [`GaitSpace`] (`config/gait-space.toml`); every point of it becomes a
//! primitive library that the daemon's loader and safety validation must accept
//! before it runs ([`space::checked`]), otherwise it is an [`Infeasible`] for the
//! optimiser ([`crate::optim::minimize`], CMA-ES, with random search at the same
//! budget as its baseline).
//!
//! The objective is what the user feels: each primitive's sustained speed along
//! the direction the planner's model gives it (back to back, cooling waits
//! included, as `characterize --mode sustained` measures it, with the daemon's
//! executor and safety supervisor on the headless simulator: [`characterize::run_on`]),
//! half the mean over the five primitives and half the slowest, less a penalty
//! for a direction more than [`DIRECTION_FREE_DEG`] off the model; or, with
//! [`ObjectiveKind::GoalSpeed`], greedy's closed loop to goals ([`goal_speed`],
//! through `sim_bench::greedy_episodes`, the bench's episodes). Each candidate
//! is scored over several training [`Build`]s: robot seeds with the simulator's
//! uncertain parameters (friction, coil cooling, limb-strength spread, pack
//! voltage) drawn across a range around the configured ones, so that the gait
//! does not rely on one detail of the model. [`compare`] runs libraries side by
//! side on builds the search never saw.
//!
//! It owns the builds, the objective, the comparison and the learned library's
//! text. It must not change the simulator's calibration (a build only moves the
//! parameters named above, within the ranges declared here), relax a safety
//! limit, or run a primitive other than through [`characterize::run_on`] or the
//! bench's closed loop (both the pilot core, the executor and the supervisor). The
//! held-out comparison is in [`compare`], the printed and written text in
//! [`render`], the command in [`cli`], the rig in [`rig`].

mod cli;
mod compare;
pub mod plot;
mod render;
pub mod rig;
pub mod space;
pub use cli::{cli, LearnArgs};
use compare::compare_cli;
pub use compare::{
    compare, render_comparison, CompareReport, Comparison, ComparisonEntry, DriveCost,
};
pub use render::{learned_text, render, timing_chart};

use std::path::PathBuf;
use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::characterize::{self, Mode, Options, SimTruth};
use crate::config::Config;
use crate::optim::{self, Infeasible, Method, Settings, Trace};
use crate::primitives::PrimitiveLibrary;
use crate::sim::drive::DriveReport;
use crate::sim::runner::SimRunner;
use crate::sim_bench::{Fault, Scenario};
pub use space::GaitSpace;

/// A primitive's direction may be this far off the planner's model before the
/// objective is penalised (deg); the target is 15.
pub const DIRECTION_FREE_DEG: f64 = 8.0;
/// Objective penalty per degree beyond [`DIRECTION_FREE_DEG`] (cm/s per deg).
pub const DIRECTION_PENALTY: f64 = 0.03;

/// The training range of the uncertain parameters, relative to the configured
/// value (friction and cooling coefficient: `1 +- FRICTION_RANGE`, ...).
pub const FRICTION_RANGE: f64 = 0.2;
pub const COOLING_RANGE: f64 = 0.2;
/// Limb-strength spread: from `1 - SPREAD_RANGE` to `1 + SPREAD_RANGE` times.
pub const SPREAD_RANGE: f64 = 0.5;
/// Pack voltage: the configured one +- this (V).
pub const SUPPLY_RANGE_V: f64 = 0.4;

/// What a search minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ObjectiveKind {
    /// Each primitive's sustained speed (half the mean, half the slowest, the
    /// direction penalty).
    Sustained,
    /// The closed loop's speed toward its goals: greedy, the daemon's planner,
    /// to `--episodes` goals per training build.
    GoalSpeed,
}

impl ObjectiveKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ObjectiveKind::Sustained => "sustained",
            ObjectiveKind::GoalSpeed => "goal-speed",
        }
    }
}

/// How a library is scored: always its sustained runs (the figures, and the
/// displacements its `r_m` are set to), and what the objective is made of.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scoring {
    /// Back-to-back iterations per primitive in the sustained runs.
    pub repeats: usize,
    pub objective: ObjectiveKind,
    /// Greedy episodes per build (goal-speed only).
    pub episodes: usize,
}

impl Scoring {
    /// The sustained objective over `repeats` iterations per primitive.
    pub fn sustained(repeats: usize) -> Self {
        Self {
            repeats,
            objective: ObjectiveKind::Sustained,
            episodes: 0,
        }
    }
}

/// The goal episodes of a build come from its seeds and this stream, so every
/// candidate meets the same goals (and never the bench's, whose seed is its own).
pub const GOAL_STREAM: u64 = 0x60a1_5eed_0b5e_55ed;
/// Goal-speed: the time a missed goal costs beyond its own (s), more than the
/// paper's gait takes to a 40 cm goal (about 48 s), so that giving up early on
/// a goal never pays.
pub const MISSED_GOAL_PENALTY_S: f64 = 60.0;

/// One simulated robot the objective runs on: its seed (build and noise), the
/// uncertain parameters it got, and its fault.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Build {
    pub seed: u64,
    pub friction_mu: f64,
    pub convection_w_m2_k: f64,
    pub limb_strength_spread: f64,
    pub supply_v: f64,
    pub fault: Fault,
    /// The noise stream and trial order, when not the build's seed: the same
    /// robot (`seed`) run again with other noise.
    pub noise_seed: Option<u64>,
}

impl Build {
    /// The configuration of this build: `config` with its four parameters set.
    pub fn config(&self, config: &Config) -> Config {
        let mut c = config.clone();
        let r = &mut c.sim.robot;
        r.friction_mu = self.friction_mu;
        r.sma.convection_w_m2_k = self.convection_w_m2_k;
        r.limb_strength_spread = self.limb_strength_spread;
        r.supply_v = self.supply_v;
        c
    }

    /// The build with every parameter as configured.
    pub fn nominal(config: &Config, seed: u64, fault: Fault) -> Build {
        let r = &config.sim.robot;
        Build {
            seed,
            friction_mu: r.friction_mu,
            convection_w_m2_k: r.sma.convection_w_m2_k,
            limb_strength_spread: r.limb_strength_spread,
            supply_v: r.supply_v,
            fault,
            noise_seed: None,
        }
    }
}

/// Which robots a search trains on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Robots {
    /// `n` builds drawn across the training range (domain randomisation), from
    /// `stream` (the training stream and the held-out one never share a seed).
    Randomised { n: usize, stream: u64 },
    /// One robot (seed, its fault drawn from it under `scenario`), as
    /// configured, run with `n` noise seeds from `stream`: the per-robot
    /// search, which knows the robot only through its runs.
    One {
        seed: u64,
        scenario: Scenario,
        n: usize,
        stream: u64,
    },
}

impl Robots {
    /// The same robots, `n` of them, drawn from `stream`.
    pub fn drawn(self, n: usize, stream: u64) -> Self {
        match self {
            Robots::Randomised { .. } => Robots::Randomised { n, stream },
            Robots::One { seed, scenario, .. } => Robots::One {
                seed,
                scenario,
                n,
                stream,
            },
        }
    }

    /// How many builds.
    pub fn n(&self) -> usize {
        match self {
            Robots::Randomised { n, .. } | Robots::One { n, .. } => *n,
        }
    }
}

/// The stream of the training builds; held-out builds use [`HELD_OUT_STREAM`].
pub const TRAINING_STREAM: u64 = 0x7a11_0001;
pub const HELD_OUT_STREAM: u64 = 0x4e1d_0002;
/// The stream of the validation builds (`--validate`): neither the search nor
/// the held-out check draws from it.
pub const VALIDATION_STREAM: u64 = 0x5a1d_0003;

/// The builds of `robots` for search seed `seed`.
pub fn builds(config: &Config, robots: Robots, seed: u64) -> Vec<Build> {
    match robots {
        Robots::One {
            seed: robot,
            scenario,
            n,
            stream,
        } => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ stream);
            (0..n)
                .map(|_| Build {
                    noise_seed: Some(rng.random::<u64>() >> 1),
                    ..Build::nominal(config, robot, Fault::draw(scenario, robot))
                })
                .collect()
        }
        Robots::Randomised { n, stream } => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ stream);
            let r = &config.sim.robot;
            (0..n)
                .map(|_| {
                    let mut u = |range: f64| 1.0 + range * (2.0 * rng.random::<f64>() - 1.0);
                    let friction_mu = r.friction_mu * u(FRICTION_RANGE);
                    let convection_w_m2_k = r.sma.convection_w_m2_k * u(COOLING_RANGE);
                    let limb_strength_spread = r.limb_strength_spread * u(SPREAD_RANGE);
                    let supply_v = r.supply_v + SUPPLY_RANGE_V * (2.0 * rng.random::<f64>() - 1.0);
                    Build {
                        seed: rng.random::<u64>() >> 1,
                        friction_mu,
                        convection_w_m2_k,
                        limb_strength_spread,
                        supply_v,
                        fault: Fault::None,
                        noise_seed: None,
                    }
                })
                .collect()
        }
    }
}

/// The builds outside the training range: friction and cooling each at
/// `1 +- 0.3` of the configured value (the four corners) with twice the
/// configured limb-strength spread; seeds from the held-out stream.
pub fn out_of_range_builds(config: &Config, seed: u64) -> Vec<Build> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ HELD_OUT_STREAM ^ 0x0dd_0bad);
    let r = &config.sim.robot;
    let mut out = Vec::new();
    for f in [0.7, 1.3] {
        for c in [0.7, 1.3] {
            out.push(Build {
                seed: rng.random::<u64>() >> 1,
                friction_mu: r.friction_mu * f,
                convection_w_m2_k: r.sma.convection_w_m2_k * c,
                limb_strength_spread: r.limb_strength_spread * 2.0,
                supply_v: r.supply_v,
                fault: Fault::None,
                noise_seed: None,
            });
        }
    }
    out
}

/// One primitive on one build.
#[derive(Debug, Clone, Serialize)]
pub struct PrimitiveFigure {
    pub name: String,
    /// Mean displacement per iteration (cm) and its spread.
    pub mean_cm: f64,
    pub std_cm: f64,
    /// Start to start, every wait included (s).
    pub cycle_s: f64,
    /// Direction of the mean displacement against the planner's model (deg).
    pub direction_error_deg: f64,
    /// Speed along the model's direction (cm/s).
    pub speed_cm_s: f64,
}

/// A library on one build.
#[derive(Debug, Clone, Serialize)]
pub struct BuildFigure {
    pub build: Build,
    pub primitives: Vec<PrimitiveFigure>,
    /// Mean over the primitives of their speed (cm/s).
    pub speed_cm_s: f64,
    /// Robot trips (0 for a library the validation accepted).
    pub trips: usize,
    /// What it took from the drive (springs' peaks, the pack, energy per cm).
    pub drive: DriveReport,
}

/// A library on a set of builds, and its objective.
#[derive(Debug, Clone, Serialize)]
pub struct Score {
    pub builds: Vec<BuildFigure>,
    /// Mean over builds and primitives of the speed (cm/s).
    pub speed_cm_s: f64,
    /// Mean over builds of the slowest primitive's speed (cm/s).
    pub slowest_cm_s: f64,
    /// Largest |direction error| of any primitive on any build (deg).
    pub max_direction_error_deg: f64,
    /// The closed loop's figures (goal-speed only).
    pub goal: Option<GoalFigure>,
    /// What the search minimises: `-(speed + slowest) / 2 + penalty`
    /// (sustained), or `-goal.speed_cm_s` (goal-speed).
    pub objective: f64,
}

/// Greedy's closed loop with a library, over the goal episodes of every build.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalFigure {
    pub episodes: usize,
    pub reached: usize,
    /// The straight start-to-goal distance of the reached episodes over the
    /// time of all of them (cm/s): a goal missed costs its time and
    /// [`MISSED_GOAL_PENALTY_S`], and gains nothing.
    pub speed_cm_s: f64,
    /// Median time to goal of the reached episodes (s).
    pub median_time_s: f64,
}

/// Runs `library` on every build (`how.repeats` back-to-back iterations per
/// primitive, truth-measured; with goal-speed, then greedy to the build's goals
/// with the library's `r_m` set to what those runs measured), in parallel over
/// the builds.
pub fn score(
    config: &Config,
    library: &PrimitiveLibrary,
    builds: &[Build],
    how: Scoring,
    parallel: bool,
) -> Result<Score, Infeasible> {
    let repeats = how.repeats;
    let one = |b: &Build| -> Result<BuildFigure, Infeasible> {
        let cfg = b.config(config);
        let mut runner = SimRunner::new(&cfg.sim, &cfg.tank, &cfg.safety, b.seed)
            .map_err(|e| Infeasible(format!("the simulated robot: {e}")))?;
        b.fault.apply(&mut runner);
        if let Some(noise) = b.noise_seed {
            let pose = runner.sim().true_pose();
            runner
                .sim()
                .core_mut()
                .robot_mut()
                .place_at_rest(pose, Some(noise));
        }
        let opts = Options {
            repeats,
            seed: b.noise_seed.unwrap_or(b.seed),
            mode: Mode::Sustained,
        };
        let r = characterize::run_on(&cfg, library, runner, opts, &mut SimTruth)
            .map_err(|e| Infeasible(format!("characterize: {e}")))?;
        let primitives: Vec<PrimitiveFigure> = r
            .primitives
            .iter()
            .map(|p| {
                let along = p.mean_cm * p.mean_direction_error_deg.to_radians().cos();
                PrimitiveFigure {
                    name: p.name.clone(),
                    mean_cm: p.mean_cm,
                    std_cm: p.std_cm,
                    cycle_s: p.mean_cycle_s,
                    direction_error_deg: p.mean_direction_error_deg,
                    speed_cm_s: along / p.mean_cycle_s.max(1e-3),
                }
            })
            .collect();
        let speed =
            crate::stats::mean(&primitives.iter().map(|p| p.speed_cm_s).collect::<Vec<_>>());
        Ok(BuildFigure {
            build: b.clone(),
            primitives,
            speed_cm_s: speed,
            trips: r.safety_events,
            drive: r.drive,
        })
    };
    let figures: Vec<Result<BuildFigure, Infeasible>> = if parallel {
        builds.par_iter().map(one).collect()
    } else {
        builds.iter().map(one).collect()
    };
    let figures: Vec<BuildFigure> = figures.into_iter().collect::<Result<_, _>>()?;
    if let Some(f) = figures.iter().find(|f| f.trips > 0) {
        return Err(Infeasible(format!(
            "the robot tripped {} time(s) on build seed {}",
            f.trips, f.build.seed
        )));
    }
    let n = figures.len().max(1) as f64;
    let speed = figures.iter().map(|f| f.speed_cm_s).sum::<f64>() / n;
    let slowest = figures
        .iter()
        .map(|f| {
            f.primitives
                .iter()
                .map(|p| p.speed_cm_s)
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / n;
    let all: Vec<&PrimitiveFigure> = figures.iter().flat_map(|f| &f.primitives).collect();
    let excess = all
        .iter()
        .map(|p| (p.direction_error_deg.abs() - DIRECTION_FREE_DEG).max(0.0))
        .sum::<f64>()
        / all.len().max(1) as f64;
    let max_dir = all
        .iter()
        .map(|p| p.direction_error_deg.abs())
        .fold(0.0, f64::max);
    let goal = match how.objective {
        ObjectiveKind::Sustained => None,
        ObjectiveKind::GoalSpeed => Some(goal_speed(
            config,
            &measured(library, &figures),
            builds,
            how.episodes,
            parallel,
        )?),
    };
    let objective = match &goal {
        Some(g) => -g.speed_cm_s,
        None => objective(speed, slowest, excess),
    };
    Ok(Score {
        builds: figures,
        speed_cm_s: speed,
        slowest_cm_s: slowest,
        max_direction_error_deg: max_dir,
        goal,
        objective,
    })
}

/// Each primitive's mean displacement over `figures` (m): the learned
/// library's `r_m` (the planner's model is what the gait does, not the
/// template's figure).
pub fn measured_r_m(figures: &[BuildFigure]) -> Vec<f64> {
    let prims = figures.first().map_or(0, |b| b.primitives.len());
    (0..prims)
        .map(|i| {
            let cm: Vec<f64> = figures
                .iter()
                .filter_map(|f| f.primitives.get(i))
                .map(|p| p.mean_cm)
                .collect();
            crate::stats::mean(&cm) / 100.0
        })
        .collect()
}

/// `library` with its `r_m` set to what `figures` measured ([`measured_r_m`]).
fn measured(library: &PrimitiveLibrary, figures: &[BuildFigure]) -> PrimitiveLibrary {
    let mut lib = library.clone();
    for (p, r_m) in lib.primitives.iter_mut().zip(measured_r_m(figures)) {
        p.nominal.r_m = r_m;
    }
    lib
}

/// Greedy, the daemon's planner, with `library` to `episodes` goals on every
/// build (`sim_bench::greedy_episodes`: each build's robot, physics and fault,
/// a noise of each episode's own, starts and goals 0.30-0.60 m apart from the
/// build's seeds and [`GOAL_STREAM`]): the distance to the goals reached over
/// the time of every episode.
pub fn goal_speed(
    config: &Config,
    library: &PrimitiveLibrary,
    builds: &[Build],
    episodes: usize,
    parallel: bool,
) -> Result<GoalFigure, Infeasible> {
    let one = |b: &Build| -> Result<Vec<crate::sim_bench::EpisodeResult>, Infeasible> {
        let opts = crate::sim_bench::BenchOptions {
            episodes,
            seed: b.noise_seed.unwrap_or(b.seed) ^ GOAL_STREAM,
            scenario: b.fault.scenario(),
            robot_seed: Some(b.seed),
            ..Default::default()
        };
        crate::sim_bench::greedy_episodes(&b.config(config), library, &opts)
            .map_err(|e| Infeasible(format!("the closed loop: {e}")))
    };
    let results: Vec<_> = if parallel {
        builds.par_iter().map(one).collect::<Result<_, _>>()?
    } else {
        builds.iter().map(one).collect::<Result<_, _>>()?
    };
    let all: Vec<&crate::sim_bench::EpisodeResult> = results.iter().flatten().collect();
    if let Some(r) = all
        .iter()
        .find(|r| r.robot_refusals > 0 || r.safety_clips > 0)
    {
        return Err(Infeasible(format!(
            "in the closed loop the robot refused {} spring(s) and the supervisor clipped {} time(s)",
            r.robot_refusals, r.safety_clips
        )));
    }
    let reached: Vec<&crate::sim_bench::EpisodeResult> =
        all.iter().copied().filter(|r| r.success).collect();
    let missed = all.len() - reached.len();
    let time_s: f64 =
        all.iter().map(|r| r.time_s).sum::<f64>() + MISSED_GOAL_PENALTY_S * missed as f64;
    let straight_m: f64 = reached.iter().map(|r| r.straight_m).sum();
    Ok(GoalFigure {
        episodes: all.len(),
        reached: reached.len(),
        speed_cm_s: 100.0 * straight_m / time_s.max(1e-9),
        median_time_s: crate::sim_bench::median_of(reached.iter().map(|r| r.time_s).collect()),
    })
}

/// What the search minimises, from the mean speed and the slowest primitive's
/// (cm/s, along the model's direction) and the mean direction error beyond
/// [`DIRECTION_FREE_DEG`] (deg): `-(speed + slowest) / 2 + penalty`. The sim
/// mode and rig mode ([`rig`]) score alike.
pub fn objective(speed_cm_s: f64, slowest_cm_s: f64, excess_deg: f64) -> f64 {
    -0.5 * (speed_cm_s + slowest_cm_s) + DIRECTION_PENALTY * excess_deg
}

pub use crate::primitives::scaled_text;

/// One search method's run.
#[derive(Debug, Clone, Serialize)]
pub struct MethodRun {
    pub method: Method,
    /// The objective of the best feasible candidate, and its speed (cm/s).
    pub best_objective: Option<f64>,
    pub best_speed_cm_s: Option<f64>,
    /// Best objective after each candidate ("objective against trials").
    pub best_so_far: Vec<Option<f64>>,
    /// Candidates the loader or the validation refused (never run).
    pub infeasible: usize,
    pub wall_s: f64,
    /// Every candidate: its point and its objective or why it was refused.
    pub trace: Trace,
}

/// The whole search.
#[derive(Debug, Clone, Serialize)]
pub struct LearnReport {
    pub seed: u64,
    pub budget: usize,
    pub repeats: usize,
    /// What the search minimised.
    pub scoring: Scoring,
    pub robots: Robots,
    pub training_builds: Vec<Build>,
    pub parameters: Vec<String>,
    /// The start point (the space's `start`, the paper's gait) on the training builds.
    pub start: Score,
    pub runs: Vec<MethodRun>,
    /// CMA-ES's best objective gain over the start against random search's
    /// (`(start - cmaes) / (start - random)`), when both ran.
    pub cmaes_over_random: Option<f64>,
    /// The best point over every method, its library text and its figures on
    /// the training builds (training figures: not a result).
    pub best_point: Vec<f64>,
    pub best_text: String,
    pub best: Score,
    /// How the learned point was picked among the best training candidates
    /// (`--validate N`); `None`: the best training candidate.
    pub validation: Option<Validation>,
    /// The start and the learned library side by side on held-out builds.
    pub held_out: Option<Comparison>,
    pub wall_s: f64,
}

/// The validation pick: the best training candidates (and the start) scored
/// again on builds of their own, the learned point the best there. The single
/// best of thousands of noisy training scores is partly luck (its training
/// figure overstates it); a second, independent score tells the candidates
/// apart without touching the held-out builds.
#[derive(Debug, Clone, Serialize)]
pub struct Validation {
    pub builds: Vec<Build>,
    pub candidates: Vec<ValidationCandidate>,
    /// The picked candidate's position in `candidates`.
    pub picked: usize,
}

/// One candidate of the validation pick.
#[derive(Debug, Clone, Serialize)]
pub struct ValidationCandidate {
    /// Its rank by training objective (1: the best), `None` for the start.
    pub rank: Option<usize>,
    pub point: Vec<f64>,
    pub training_objective: f64,
    /// Its objective on the validation builds, or why it was refused there
    /// (a trip on a build it had not met).
    pub validation_objective: Result<f64, Infeasible>,
}

/// Scores the `n` best distinct feasible candidates of `runs` and the start
/// on `builds` and picks the lowest validation objective (the first of equals;
/// the start when nothing scored).
fn pick_on_validation(
    config: &Config,
    space: &GaitSpace,
    runs: &[MethodRun],
    start: &Score,
    n: usize,
    builds: Vec<Build>,
    how: Scoring,
) -> Validation {
    let mut evals: Vec<&optim::Eval> = runs
        .iter()
        .flat_map(|r| r.trace.evals.iter())
        .filter(|e| e.value.is_ok())
        .collect();
    evals.sort_by(|a, b| {
        let v = |e: &optim::Eval| e.value.as_ref().copied().unwrap_or(f64::INFINITY);
        v(a).total_cmp(&v(b))
    });
    let mut candidates = vec![(None, space.start().to_vec(), start.objective)];
    for e in evals {
        if candidates.len() > n {
            break;
        }
        if candidates.iter().all(|(_, p, _)| *p != e.point) {
            let v = e.value.as_ref().copied().unwrap_or(f64::INFINITY);
            candidates.push((Some(candidates.len()), e.point.clone(), v));
        }
    }
    let candidates: Vec<ValidationCandidate> = candidates
        .into_par_iter()
        .map(|(rank, point, training_objective)| {
            let validation_objective = space
                .candidate(&point, &config.safety)
                .and_then(|c| score(config, &c.library, &builds, how, false))
                .map(|s| s.objective);
            ValidationCandidate {
                rank,
                point,
                training_objective,
                validation_objective,
            }
        })
        .collect();
    let picked = candidates
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.validation_objective.as_ref().ok().map(|v| (i, *v)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(i, _)| i);
    Validation {
        builds,
        candidates,
        picked,
    }
}

/// Why learning could not run.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("the search: {0}")]
    Optim(#[from] optim::OptimError),
    #[error("the space's start point is refused, nothing to start from: {0}")]
    StartRefused(String),
    #[error("no search method ran a feasible candidate")]
    NothingFeasible,
    #[error(
        "--builds and --repeats (and --episodes with --objective goal-speed) must be at least 1"
    )]
    Empty,
    #[error("writing {file}: {error}")]
    Write { file: String, error: std::io::Error },
}

/// Runs the search.
pub fn learn(
    config: &Config,
    space: &GaitSpace,
    args: &LearnArgs,
) -> Result<LearnReport, LearnError> {
    let t0 = Instant::now();
    let how = args.scoring();
    if args.builds == 0
        || args.repeats == 0
        || (how.objective == ObjectiveKind::GoalSpeed && how.episodes == 0)
    {
        return Err(LearnError::Empty);
    }
    let robots = match args.robot_seed {
        Some(seed) => Robots::One {
            seed,
            scenario: args.scenario,
            n: args.builds,
            stream: TRAINING_STREAM,
        },
        None => Robots::Randomised {
            n: args.builds,
            stream: TRAINING_STREAM,
        },
    };
    let train = builds(config, robots, args.seed);
    let start_lib = space
        .candidate(space.start(), &config.safety)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    let start = score(config, &start_lib.library, &train, how, true)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    let objective = |point: &[f64]| -> Result<f64, Infeasible> {
        let c = space.candidate(point, &config.safety)?;
        // The optimiser runs candidates in parallel; the builds of one in turn.
        score(config, &c.library, &train, how, false).map(|s| s.objective)
    };
    let mut runs = Vec::new();
    for &method in &args.method {
        let tm = Instant::now();
        let mut settings = Settings::new(method, args.budget, args.seed);
        settings.start = Some(space.start().to_vec());
        settings.threads = args.threads;
        settings.step = space.search_step();
        let bar = crate::progress::bar(args.budget as u64, &format!("learn {method}"));
        let mut best_so_far = f64::INFINITY;
        let mut refused = 0usize;
        let trace = optim::minimize(space.space(), &settings, objective, |e| {
            match &e.value {
                Ok(v) => best_so_far = best_so_far.min(*v),
                Err(_) => refused += 1,
            }
            if best_so_far.is_finite() {
                bar.set_message(format!("best {:.3} cm/s, {refused} refused", -best_so_far));
            }
            bar.inc(1);
        })?;
        bar.finish_and_clear();
        let best = trace.best().cloned();
        runs.push(MethodRun {
            method,
            best_objective: best.as_ref().and_then(|b| b.value.as_ref().ok().copied()),
            best_speed_cm_s: None,
            best_so_far: trace.best_so_far(),
            infeasible: trace.infeasible(),
            wall_s: tm.elapsed().as_secs_f64(),
            trace,
        });
    }
    let best_eval = runs
        .iter()
        .filter_map(|r| r.trace.best())
        .min_by(|a, b| {
            let v = |e: &optim::Eval| e.value.as_ref().copied().unwrap_or(f64::INFINITY);
            v(a).total_cmp(&v(b))
        })
        .cloned()
        .ok_or(LearnError::NothingFeasible)?;
    let validation = (args.validate > 0).then(|| {
        let builds = builds(
            config,
            robots.drawn(robots.n(), VALIDATION_STREAM),
            args.seed,
        );
        pick_on_validation(config, space, &runs, &start, args.validate, builds, how)
    });
    let best_point = match &validation {
        Some(v) => v.candidates[v.picked].point.clone(),
        None => best_eval.point.clone(),
    };
    let best_lib = space
        .candidate(&best_point, &config.safety)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    let best = score(config, &best_lib.library, &train, how, true)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    // Each method's best, in speed whatever the objective was.
    let sustained = Scoring::sustained(args.repeats);
    for r in &mut runs {
        if let Some(b) = r.trace.best() {
            if let Ok(c) = space.candidate(&b.point, &config.safety) {
                r.best_speed_cm_s = score(config, &c.library, &train, sustained, true)
                    .ok()
                    .map(|s| s.speed_cm_s);
            }
        }
    }
    let gain = |m: Method| {
        runs.iter()
            .find(|r| r.method == m)
            .and_then(|r| r.best_objective)
            .map(|b| start.objective - b)
    };
    let cmaes_over_random = match (gain(Method::Cmaes), gain(Method::Random)) {
        (Some(c), Some(r)) if r > 0.0 => Some(c / r),
        _ => None,
    };
    let held_out = (args.held_out > 0).then(|| {
        let robots = robots.drawn(args.held_out, HELD_OUT_STREAM);
        let hb = builds(config, robots, args.seed);
        compare(
            config,
            &[
                ("start".to_string(), Ok(start_lib.library.clone())),
                ("learned".to_string(), Ok(best_lib.library.clone())),
            ],
            &hb,
            args.repeats.max(5),
        )
    });
    Ok(LearnReport {
        seed: args.seed,
        budget: args.budget,
        repeats: args.repeats,
        scoring: how,
        robots,
        training_builds: train,
        parameters: space.parameter_names(),
        start,
        runs,
        cmaes_over_random,
        best_point,
        best_text: best_lib.text,
        best,
        validation,
        held_out,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(budget: usize) -> LearnArgs {
        LearnArgs {
            config: PathBuf::from("config/sim.toml"),
            space: PathBuf::from("config/gait-space.toml"),
            budget,
            seed: 3,
            builds: 1,
            repeats: 1,
            method: vec![Method::Cmaes, Method::Random],
            robot_seed: None,
            scenario: Scenario::Healthy,
            held_out: 0,
            validate: 0,
            start_from: None,
            objective: ObjectiveKind::Sustained,
            episodes: 2,
            out: None,
            report: None,
            threads: 2,
            compare: Vec::new(),
            scales: Vec::new(),
            json: false,
            url: None,
            token: None,
            trials: 300,
            iterations: 2,
            trial_primitives: Vec::new(),
            rig_method: Vec::new(),
            state: PathBuf::from("learn-rig-state.json"),
            centre_radius_m: 0.10,
        }
    }

    /// A tiny seeded search (seconds): both methods spend exactly the budget,
    /// every refused candidate carries the loader's or the validation's own
    /// message for that point (it was refused before anything ran), the same
    /// seed gives the same trace, and the learned text loads and validates.
    #[test]
    fn a_tiny_search_is_reproducible_and_validates_every_candidate() {
        let config = Config::load(std::path::Path::new("config/sim.toml")).expect("config");
        let space = GaitSpace::load(std::path::Path::new("config/gait-space.toml")).expect("space");
        let a = args(8);
        let r = learn(&config, &space, &a).expect("the search runs");
        assert_eq!(r.runs.len(), 2);
        for run in &r.runs {
            assert_eq!(run.trace.evals.len(), 8, "{}", run.method);
            for e in &run.trace.evals {
                if let Err(Infeasible(why)) = &e.value {
                    let text = space.library_text(&e.point, None, &[]);
                    assert_eq!(
                        space::checked(&text, &config.safety).err(),
                        Some(Infeasible(why.clone()))
                    );
                }
            }
        }
        // Random search evaluates the start point first: the paper's gait.
        let first = &r.runs[1].trace.evals[0];
        assert_eq!(first.point, space.start());
        assert!((first.value.clone().unwrap() - r.start.objective).abs() < 1e-12);
        let again = learn(&config, &space, &a).expect("the search runs again");
        for (x, y) in r.runs.iter().zip(&again.runs) {
            assert_eq!(x.trace, y.trace, "{}", x.method);
        }
        let text = learned_text(&space, &r, &a);
        assert!(text.starts_with("# A primitive library learned by"));
        let lib = space::checked(&text, &config.safety).expect("the learned text validates");
        assert_eq!(lib.primitives.len(), 5);
        assert!(r.best.objective <= r.start.objective);
    }

    /// `--objective goal-speed`: the score runs greedy's closed loop on each
    /// build's own goals, with the library's `r_m` as its sustained runs
    /// measured; the objective is the negated speed toward the goals, and the
    /// same library on the same builds meets the same goals (the same figure).
    #[test]
    fn the_goal_speed_objective_is_the_closed_loop_on_each_builds_goals() {
        let config = Config::load(std::path::Path::new("config/sim.toml")).expect("config");
        let lib = PrimitiveLibrary::load(std::path::Path::new("config/primitives-learned.toml"))
            .expect("the learned library");
        let train = builds(
            &config,
            Robots::One {
                seed: 7,
                scenario: Scenario::WeakLimb,
                n: 2,
                stream: TRAINING_STREAM,
            },
            1,
        );
        let how = Scoring {
            repeats: 1,
            objective: ObjectiveKind::GoalSpeed,
            episodes: 2,
        };
        let s = score(&config, &lib, &train, how, false).expect("scored");
        let g = s.goal.clone().expect("the closed loop's figures");
        assert_eq!(g.episodes, 4);
        assert!(g.reached >= 1 && g.reached <= 4, "{g:?}");
        assert!(g.speed_cm_s > 0.5 && g.speed_cm_s < 10.0, "{g:?}");
        assert_eq!(s.objective, -g.speed_cm_s);
        let again = score(&config, &lib, &train, how, true).expect("scored again");
        assert_eq!(again.goal, s.goal, "the same goals, the same figure");
        // The sustained figures are there too, and differ from the objective.
        let sustained = score(&config, &lib, &train, Scoring::sustained(1), false).expect("scored");
        assert_eq!(sustained.goal, None);
        assert_eq!(sustained.speed_cm_s, s.speed_cm_s);
        assert_ne!(sustained.objective, s.objective);
        // The planner's model is what the gait did on these builds.
        let r_m = measured_r_m(&s.builds);
        assert_eq!(r_m.len(), 5);
        let measured = measured(&lib, &s.builds);
        for (p, r) in measured.primitives.iter().zip(&r_m) {
            assert_eq!(p.nominal.r_m, *r);
            assert!(*r > 0.0 && *r < 0.05, "{r}");
        }
    }

    /// `--validate`: the start and the best distinct training candidates are
    /// scored again on validation builds (drawn from neither the training nor
    /// the held-out stream), and the learned point is the one that did best
    /// there, whatever its training rank.
    #[test]
    fn the_validation_pick_is_the_best_on_its_own_builds() {
        let config = Config::load(std::path::Path::new("config/sim.toml")).expect("config");
        let space = GaitSpace::load(std::path::Path::new("config/gait-space.toml")).expect("space");
        let mut a = args(6);
        a.validate = 3;
        let r = learn(&config, &space, &a).expect("the search runs");
        let v = r.validation.as_ref().expect("a validation pick");
        assert_eq!(v.candidates[0].rank, None, "the start is a candidate");
        assert_eq!(v.candidates.len(), 4);
        for (i, c) in v.candidates.iter().enumerate().skip(1) {
            assert_eq!(c.rank, Some(i));
        }
        for w in v.candidates[1..].windows(2) {
            assert!(w[0].training_objective <= w[1].training_objective);
        }
        for (i, c) in v.candidates.iter().enumerate() {
            for d in &v.candidates[i + 1..] {
                assert_ne!(c.point, d.point, "candidates are distinct");
            }
        }
        let picked = v.candidates[v.picked]
            .validation_objective
            .clone()
            .expect("scored");
        for c in &v.candidates {
            if let Ok(x) = c.validation_objective {
                assert!(picked <= x);
            }
        }
        assert_eq!(r.best_point, v.candidates[v.picked].point);
        let train: Vec<u64> = r.training_builds.iter().map(|b| b.seed).collect();
        assert!(v.builds.iter().all(|b| !train.contains(&b.seed)));
        let held = builds(
            &config,
            r.robots.drawn(r.robots.n(), HELD_OUT_STREAM),
            a.seed,
        );
        let held: Vec<u64> = held.iter().map(|b| b.seed).collect();
        assert!(v.builds.iter().all(|b| !held.contains(&b.seed)));
        assert!(learned_text(&space, &r, &a).contains("validation build(s)"));
    }

    /// Training and held-out builds never share a seed, stay inside the
    /// declared ranges, and the out-of-range ones lie outside them.
    #[test]
    fn held_out_builds_are_not_training_builds() {
        let config = Config::load(std::path::Path::new("config/sim.toml")).expect("config");
        let r = &config.sim.robot;
        let train = builds(
            &config,
            Robots::Randomised {
                n: 8,
                stream: TRAINING_STREAM,
            },
            1,
        );
        let held = builds(
            &config,
            Robots::Randomised {
                n: 8,
                stream: HELD_OUT_STREAM,
            },
            1,
        );
        let out = out_of_range_builds(&config, 1);
        for b in &train {
            assert!(held.iter().chain(&out).all(|h| h.seed != b.seed));
            assert!((b.friction_mu / r.friction_mu - 1.0).abs() <= FRICTION_RANGE + 1e-9);
            assert!(
                (b.convection_w_m2_k / r.sma.convection_w_m2_k - 1.0).abs() <= COOLING_RANGE + 1e-9
            );
            assert!((b.supply_v - r.supply_v).abs() <= SUPPLY_RANGE_V + 1e-9);
        }
        for b in &out {
            assert!((b.friction_mu / r.friction_mu - 1.0).abs() > FRICTION_RANGE);
            assert!((b.convection_w_m2_k / r.sma.convection_w_m2_k - 1.0).abs() > COOLING_RANGE);
            assert!(b.limb_strength_spread > r.limb_strength_spread * (1.0 + SPREAD_RANGE));
        }
    }
}
