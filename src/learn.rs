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
//! for a direction more than [`DIRECTION_FREE_DEG`] off the model. Each candidate
//! is scored over several training [`Build`]s: robot seeds with the simulator's
//! uncertain parameters (friction, coil cooling, limb-strength spread, pack
//! voltage) drawn across a range around the configured ones, so that the gait
//! does not rely on one detail of the model. [`compare`] runs libraries side by
//! side on builds the search never saw.
//!
//! It owns the builds, the objective, the comparison and the learned library's
//! text. It must not change the simulator's calibration (a build only moves the
//! parameters named above, within the ranges declared here), relax a safety
//! limit, or run a primitive other than through [`characterize::run_on`].

pub mod plot;
pub mod rig;
pub mod space;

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

/// The stream of the training builds; held-out builds use [`HELD_OUT_STREAM`].
pub const TRAINING_STREAM: u64 = 0x7a11_0001;
pub const HELD_OUT_STREAM: u64 = 0x4e1d_0002;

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
    /// What the search minimises: `-(speed + slowest) / 2 + penalty`.
    pub objective: f64,
}

/// Runs `library` on every build (`repeats` back-to-back iterations per
/// primitive, truth-measured), in parallel over the builds.
pub fn score(
    config: &Config,
    library: &PrimitiveLibrary,
    builds: &[Build],
    repeats: usize,
    parallel: bool,
) -> Result<Score, Infeasible> {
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
    Ok(Score {
        builds: figures,
        speed_cm_s: speed,
        slowest_cm_s: slowest,
        max_direction_error_deg: max_dir,
        objective: objective(speed, slowest, excess),
    })
}

/// What the search minimises, from the mean speed and the slowest primitive's
/// (cm/s, along the model's direction) and the mean direction error beyond
/// [`DIRECTION_FREE_DEG`] (deg): `-(speed + slowest) / 2 + penalty`. The sim
/// mode and rig mode ([`rig`]) score alike.
pub fn objective(speed_cm_s: f64, slowest_cm_s: f64, excess_deg: f64) -> f64 {
    -0.5 * (speed_cm_s + slowest_cm_s) + DIRECTION_PENALTY * excess_deg
}

/// Arguments of `brittlestar learn-primitives`.
#[derive(clap::Args, Debug, Clone)]
pub struct LearnArgs {
    /// The configuration file (its [sim], [tank] and [safety]; the limits every
    /// candidate is validated against).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// The gait search space.
    #[arg(long, default_value = "config/gait-space.toml")]
    pub space: PathBuf,
    /// Candidates per search method.
    #[arg(long, default_value_t = 120)]
    pub budget: usize,
    /// Seed of the search and of the training builds.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Training builds per candidate (domain randomisation).
    #[arg(long, default_value_t = 3)]
    pub builds: usize,
    /// Back-to-back iterations of each primitive per build.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Search methods, run one after the other at the same budget.
    #[arg(long, default_value = "cmaes,random", value_delimiter = ',')]
    pub method: Vec<Method>,
    /// Learn on one robot instead: this seed, with the fault `--scenario` draws
    /// for it (the per-robot search).
    #[arg(long)]
    pub robot_seed: Option<u64>,
    /// The robot's fault with `--robot-seed`.
    #[arg(long, value_enum, default_value_t = Scenario::Healthy)]
    pub scenario: Scenario,
    /// Held-out builds the learned library is checked on beside the start one
    /// (0: none).
    #[arg(long, default_value_t = 4)]
    pub held_out: usize,
    /// Write the learned library here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the report here (a directory): learned.toml, report.txt (the
    /// table), report.json, objective.svg (objective against candidates per
    /// method) and masks.svg (the start and learned masks of lead0).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Evaluation threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// No search: run these libraries side by side (the first is the
    /// reference of the ratios) on `--held-out` held-out builds and on the
    /// out-of-range builds; each loaded and validated as the daemon does.
    #[arg(long, value_delimiter = ',')]
    pub compare: Vec<PathBuf>,
    /// With `--compare`: add the first library with every time scaled by each
    /// of these factors (`timing_scale`), the one-factor sweep.
    #[arg(long, value_delimiter = ',')]
    pub scales: Vec<f64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Rig mode: score every candidate on the daemon at this URL
    /// (`http://HOST:PORT`) through `POST /trial`, measured by its camera
    /// (docs/learning.md, "On the rig"). `--config` then only gives the safety
    /// limits candidates are checked against before they are sent.
    #[arg(long)]
    pub url: Option<String>,
    /// The daemon's bearer token (default: the BRITTLESTAR_TOKEN environment
    /// variable).
    #[arg(long)]
    pub token: Option<String>,
    /// Rig mode: the budget of each method, in primitive trials (iterations
    /// played on the robot).
    #[arg(long, default_value_t = 300)]
    pub trials: usize,
    /// Rig mode: back-to-back iterations of each primitive per candidate.
    #[arg(long, default_value_t = 2)]
    pub iterations: u32,
    /// Rig mode: the primitives each candidate plays (default: all of them).
    #[arg(long, value_delimiter = ',')]
    pub trial_primitives: Vec<String>,
    /// Rig mode: the search methods, one after the other at the same budget
    /// (default: cmaes,random,sweep; `sweep` scales every time of the start
    /// point by one factor).
    #[arg(long = "rig-method", value_delimiter = ',')]
    pub rig_method: Vec<rig::RigMethod>,
    /// Rig mode: the state file; an interrupted search run again with it
    /// resumes where it stopped (the same trace).
    #[arg(long, default_value = "learn-rig-state.json")]
    pub state: PathBuf,
    /// Rig mode: farther than this from the middle of the tank (m) the robot
    /// walks back before the next candidate.
    #[arg(long = "centre-radius", default_value_t = 0.10)]
    pub centre_radius_m: f64,
}

pub use crate::primitives::scaled_text;

/// The held-out and out-of-range comparisons of `--compare`.
#[derive(Debug, Clone, Serialize)]
pub struct CompareReport {
    pub held_out: Comparison,
    pub out_of_range: Comparison,
    pub wall_s: f64,
}

fn compare_cli(config: &Config, args: &LearnArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let mut libs: Vec<(String, Result<PrimitiveLibrary, String>)> = Vec::new();
    for file in &args.compare {
        let mut c = config.clone();
        c.use_primitives(file);
        libs.push((
            file.display().to_string(),
            crate::config::load_checked(&c).map_err(|e| e.to_string()),
        ));
    }
    if let Some(first) = args.compare.first() {
        let text = std::fs::read_to_string(first)
            .map_err(|e| anyhow::anyhow!("{}: {e}", first.display()))?;
        for &k in &args.scales {
            let lib = PrimitiveLibrary::parse(first, &scaled_text(&text, k))
                .map_err(|e| e.to_string())
                .and_then(|l| {
                    crate::primitives::validate::validate_library(&l, &config.safety)
                        .map(|()| l)
                        .map_err(|e| e.to_string())
                });
            libs.push((format!("{} x{k}", first.display()), lib));
        }
    }
    let robots = match args.robot_seed {
        Some(seed) => Robots::One {
            seed,
            scenario: args.scenario,
            n: args.held_out.max(1),
            stream: HELD_OUT_STREAM,
        },
        None => Robots::Randomised {
            n: args.held_out.max(1),
            stream: HELD_OUT_STREAM,
        },
    };
    let held = builds(config, robots, args.seed);
    let held_out = compare(config, &libs, &held, args.repeats);
    // On one robot, the out-of-range physics are not that robot.
    let out_of_range = match args.robot_seed {
        Some(_) => compare(config, &[], &[], args.repeats),
        None => compare(
            config,
            &libs,
            &out_of_range_builds(config, args.seed),
            args.repeats,
        ),
    };
    let r = CompareReport {
        held_out,
        out_of_range,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "held-out builds (seeds never used by a search, parameters in the training range):"
        );
        print!("{}", render_comparison(&r.held_out));
        if !r.out_of_range.builds.is_empty() {
            println!(
                "out-of-range builds (friction and cooling x0.7 / x1.3, twice the limb-strength spread):"
            );
            print!("{}", render_comparison(&r.out_of_range));
        }
        println!("elapsed {:.1} s", r.wall_s);
    }
    Ok(())
}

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
    /// The start and the learned library side by side on held-out builds.
    pub held_out: Option<Comparison>,
    pub wall_s: f64,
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
    #[error("--builds and --repeats must be at least 1")]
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
    if args.builds == 0 || args.repeats == 0 {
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
    let start = score(config, &start_lib.library, &train, args.repeats, true)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    let objective = |point: &[f64]| -> Result<f64, Infeasible> {
        let c = space.candidate(point, &config.safety)?;
        // The optimiser runs candidates in parallel; the builds of one in turn.
        score(config, &c.library, &train, args.repeats, false).map(|s| s.objective)
    };
    let mut runs = Vec::new();
    for &method in &args.method {
        let tm = Instant::now();
        let mut settings = Settings::new(method, args.budget, args.seed);
        settings.start = Some(space.start().to_vec());
        settings.threads = args.threads;
        settings.step = 0.25;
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
    let best_lib = space
        .candidate(&best_eval.point, &config.safety)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    let best = score(config, &best_lib.library, &train, args.repeats, true)
        .map_err(|e| LearnError::StartRefused(e.0))?;
    for r in &mut runs {
        if let Some(b) = r.trace.best() {
            if let Ok(c) = space.candidate(&b.point, &config.safety) {
                r.best_speed_cm_s = score(config, &c.library, &train, args.repeats, true)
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
        let robots = match robots {
            Robots::One { seed, scenario, .. } => Robots::One {
                seed,
                scenario,
                n: args.held_out,
                stream: HELD_OUT_STREAM,
            },
            Robots::Randomised { .. } => Robots::Randomised {
                n: args.held_out,
                stream: HELD_OUT_STREAM,
            },
        };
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
        robots,
        training_builds: train,
        parameters: space
            .space()
            .params()
            .iter()
            .map(|p| p.name.clone())
            .collect(),
        start,
        runs,
        cmaes_over_random,
        best_point: best_eval.point.clone(),
        best_text: best_lib.text,
        best,
        held_out,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The learned library's text: the best point with each primitive's nominal
/// `r_m` set to its mean displacement on the training builds, under a header
/// that says how it was learned.
pub fn learned_text(space: &GaitSpace, report: &LearnReport, args: &LearnArgs) -> String {
    let n = report.best.builds.len().max(1) as f64;
    let prims = report.best.builds.first().map_or(0, |b| b.primitives.len());
    let r_m: Vec<f64> = (0..prims)
        .map(|i| {
            report
                .best
                .builds
                .iter()
                .filter_map(|b| b.primitives.get(i))
                .map(|p| p.mean_cm)
                .sum::<f64>()
                / n
                / 100.0
        })
        .collect();
    let mut header = vec![
        "A primitive library learned by `brittlestar learn-primitives` (src/learn.rs,".to_string(),
        format!(
            "docs/learning.md) over the space {} (base {}).",
            space.file().display(),
            space.base_file().display()
        ),
        format!(
            "Search: {} at {} candidates each, seed {}; {} training build(s) ({:?}), {} back-to-back",
            report
                .runs
                .iter()
                .map(|r| r.method.as_str())
                .collect::<Vec<_>>()
                .join(" and "),
            report.budget,
            report.seed,
            report.training_builds.len(),
            report.robots,
            report.repeats
        ),
        "iterations per primitive per build, measured by the simulator's truth through the".to_string(),
        "daemon's executor and safety supervisor; every candidate validated as the daemon does.".to_string(),
        format!(
            "Objective: -(mean speed + slowest primitive's speed)/2 along the model's direction, \
             + {DIRECTION_PENALTY} cm/s per deg beyond {DIRECTION_FREE_DEG} deg."
        ),
        format!(
            "Training builds (not a result): {:.3} cm/s against the start's {:.3} ({:.2}x); slowest {:.3} cm/s;",
            report.best.speed_cm_s,
            report.start.speed_cm_s,
            report.best.speed_cm_s / report.start.speed_cm_s.max(1e-9),
            report.best.slowest_cm_s
        ),
        format!(
            "largest direction error {:.1} deg. r_m below: the mean displacement on those builds.",
            report.best.max_direction_error_deg
        ),
    ];
    if let Some(h) = &report.held_out {
        if let (Some(s), Some(l)) = (h.entries.first(), h.entries.get(1)) {
            header.push(format!(
                "Held-out builds ({}): {:.3} cm/s against the start's {:.3} ({:.2}x).",
                h.builds.len(),
                l.speed_cm_s.unwrap_or(f64::NAN),
                s.speed_cm_s.unwrap_or(f64::NAN),
                l.speed_cm_s.unwrap_or(f64::NAN) / s.speed_cm_s.unwrap_or(f64::NAN)
            ));
        }
    }
    header.push(format!(
        "Reproduce: brittlestar learn-primitives --config {} --space {} --seed {} --budget {} --builds {} --repeats {}",
        args.config.display(),
        args.space.display(),
        args.seed,
        args.budget,
        args.builds,
        args.repeats
    ));
    space.library_text(&report.best_point, Some(&r_m), &header)
}

/// Libraries side by side on the same builds.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub builds: Vec<Build>,
    pub repeats: usize,
    pub entries: Vec<ComparisonEntry>,
}

/// One library of a [`Comparison`].
#[derive(Debug, Clone, Serialize)]
pub struct ComparisonEntry {
    pub name: String,
    /// Why the loader or the validation refused it (then it was not run).
    pub refused: Option<String>,
    /// Mean speed over builds and primitives (cm/s).
    pub speed_cm_s: Option<f64>,
    /// Per build, its speed over the first entry's on that build.
    pub ratio_per_build: Vec<f64>,
    /// Mean per-primitive displacement (cm) and cycle (s) over builds.
    pub mean_cm: Option<f64>,
    pub cycle_s: Option<f64>,
    pub max_direction_error_deg: Option<f64>,
    /// What it costs, over the builds (the simulated robot's own record).
    pub cost: Option<DriveCost>,
    pub score: Option<Score>,
}

/// A library's cost over a set of builds: the peaks are the highest on any build,
/// the means the mean over them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DriveCost {
    pub peak_temperature_c: f64,
    pub peak_spring_current_a: f64,
    pub pack_peak_a: f64,
    pub pack_mean_a: f64,
    pub energy_j_per_cm: Option<f64>,
}

impl DriveCost {
    fn of(builds: &[BuildFigure]) -> Option<Self> {
        if builds.is_empty() {
            return None;
        }
        let top =
            |f: fn(&DriveReport) -> f64| builds.iter().map(|b| f(&b.drive)).fold(0.0, f64::max);
        let per_cm: Vec<f64> = builds
            .iter()
            .filter_map(|b| b.drive.energy_j_per_cm)
            .collect();
        Some(Self {
            peak_temperature_c: top(|d| d.peak_temperature_c),
            peak_spring_current_a: top(|d| d.peak_spring_current_a),
            pack_peak_a: top(|d| d.pack_peak_a),
            pack_mean_a: crate::stats::mean(
                &builds
                    .iter()
                    .map(|b| b.drive.pack_mean_a)
                    .collect::<Vec<_>>(),
            ),
            energy_j_per_cm: (per_cm.len() == builds.len()).then(|| crate::stats::mean(&per_cm)),
        })
    }
}

/// Runs every library on every build; the first entry is the reference of the
/// ratios.
pub fn compare(
    config: &Config,
    libraries: &[(String, Result<PrimitiveLibrary, String>)],
    builds: &[Build],
    repeats: usize,
) -> Comparison {
    let scores: Vec<Result<Score, String>> = libraries
        .par_iter()
        .map(|(_, l)| match l {
            Ok(lib) => score(config, lib, builds, repeats, true).map_err(|e| e.0),
            Err(e) => Err(e.clone()),
        })
        .collect();
    let reference: Option<Vec<f64>> = scores
        .first()
        .and_then(|s| s.as_ref().ok())
        .map(|s| s.builds.iter().map(|b| b.speed_cm_s).collect());
    let entries = libraries
        .iter()
        .zip(scores)
        .map(|((name, _), s)| match s {
            Ok(s) => {
                let n = s.builds.len().max(1) as f64;
                let avg = |f: fn(&PrimitiveFigure) -> f64| {
                    s.builds
                        .iter()
                        .map(|b| {
                            crate::stats::mean(&b.primitives.iter().map(f).collect::<Vec<_>>())
                        })
                        .sum::<f64>()
                        / n
                };
                ComparisonEntry {
                    name: name.clone(),
                    refused: None,
                    speed_cm_s: Some(s.speed_cm_s),
                    ratio_per_build: reference
                        .as_ref()
                        .map(|r| {
                            s.builds
                                .iter()
                                .zip(r)
                                .map(|(b, r)| b.speed_cm_s / r.max(1e-9))
                                .collect()
                        })
                        .unwrap_or_default(),
                    mean_cm: Some(avg(|p| p.mean_cm)),
                    cycle_s: Some(avg(|p| p.cycle_s)),
                    max_direction_error_deg: Some(s.max_direction_error_deg),
                    cost: DriveCost::of(&s.builds),
                    score: Some(s),
                }
            }
            Err(why) => ComparisonEntry {
                name: name.clone(),
                refused: Some(why),
                speed_cm_s: None,
                ratio_per_build: Vec::new(),
                mean_cm: None,
                cycle_s: None,
                max_direction_error_deg: None,
                cost: None,
                score: None,
            },
        })
        .collect();
    Comparison {
        builds: builds.to_vec(),
        repeats,
        entries,
    }
}

/// The comparison as a table.
pub fn render_comparison(c: &Comparison) -> String {
    let mut s = format!(
        "{} build(s), {} back-to-back iterations per primitive each (truth-measured)\n",
        c.builds.len(),
        c.repeats
    );
    s.push_str(&format!(
        "{:<44} {:>9} {:>7} {:>8} {:>8} {:>9} {:>9} {:>9}\n",
        "library", "cm/s", "ratio", "cm", "cycle s", "dir max", "min ratio", "mean ratio"
    ));
    let reference = c.entries.first().and_then(|e| e.speed_cm_s);
    for e in &c.entries {
        match (&e.refused, e.speed_cm_s) {
            (Some(why), _) => s.push_str(&format!("{:<44} refused: {why}\n", e.name)),
            (None, Some(v)) => {
                let rmin = e
                    .ratio_per_build
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                let rmean = crate::stats::mean(&e.ratio_per_build);
                s.push_str(&format!(
                    "{:<44} {:>9.3} {:>7.2} {:>8.2} {:>8.2} {:>9.1} {:>9.2} {:>9.2}\n",
                    e.name,
                    v,
                    reference.map_or(f64::NAN, |r| v / r),
                    e.mean_cm.unwrap_or(f64::NAN),
                    e.cycle_s.unwrap_or(f64::NAN),
                    e.max_direction_error_deg.unwrap_or(f64::NAN),
                    rmin,
                    rmean
                ));
            }
            (None, None) => {}
        }
    }
    s.push_str(&format!(
        "{:<44} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "cost (simulated robot's record)", "wire C", "spring A", "pack A", "mean A", "J/cm"
    ));
    for e in &c.entries {
        if let Some(k) = e.cost {
            s.push_str(&format!(
                "{:<44} {:>9.1} {:>9.2} {:>9.2} {:>9.2} {:>9}\n",
                e.name,
                k.peak_temperature_c,
                k.peak_spring_current_a,
                k.pack_peak_a,
                k.pack_mean_a,
                k.energy_j_per_cm
                    .map_or("-".to_string(), |v| format!("{v:.1}"))
            ));
        }
    }
    s
}

/// The per-primitive figures of a score (the paper's Fig. 4B, mean over builds).
fn render_fig4b(s: &Score) -> String {
    let mut out = String::new();
    let n = s.builds.len().max(1) as f64;
    let prims = s.builds.first().map_or(0, |b| b.primitives.len());
    for i in 0..prims {
        let get = |f: fn(&PrimitiveFigure) -> f64| {
            s.builds
                .iter()
                .filter_map(|b| b.primitives.get(i))
                .map(f)
                .sum::<f64>()
                / n
        };
        let name = s.builds[0].primitives[i].name.clone();
        out.push_str(&format!(
            "    {:<8} {:>6.2} cm +- {:>4.2}  cycle {:>5.2} s  dir {:>+6.1} deg  {:>6.3} cm/s\n",
            name,
            get(|p| p.mean_cm),
            get(|p| p.std_cm),
            get(|p| p.cycle_s),
            get(|p| p.direction_error_deg),
            get(|p| p.speed_cm_s)
        ));
    }
    out
}

/// The learned masks as a timing chart (one row per spring of the first
/// primitive, 50 ms a character).
pub fn timing_chart(library: &PrimitiveLibrary) -> String {
    let mut out = String::new();
    let Some(p) = library.primitives.first() else {
        return out;
    };
    let total = p.duration_ms();
    let cols = total.div_ceil(50) as usize;
    out.push_str(&format!(
        "  {} (leader {}): {} ms active + {} ms settle; '#' on, 50 ms a column\n",
        p.name,
        p.leader,
        p.active_ms(),
        p.settle_ms
    ));
    for run_actuator in p
        .on_runs()
        .iter()
        .map(|r| r.actuator)
        .collect::<std::collections::BTreeSet<_>>()
    {
        let mut row = String::with_capacity(cols);
        for c in 0..cols {
            let t = c as u32 * 50 + 25;
            row.push(if p.mask_at(t).contains(run_actuator.index()) {
                '#'
            } else if t < p.active_ms() {
                '.'
            } else {
                ' '
            });
        }
        out.push_str(&format!("  {:<12} |{row}|\n", run_actuator.to_string()));
    }
    out
}

/// The search as a table: objective against trials per method, the ratio, the
/// best's figures before and after, its masks.
pub fn render(r: &LearnReport, best: &PrimitiveLibrary) -> String {
    let mut s = format!(
        "learn-primitives: seed {}, {} candidates per method, {} training build(s), {} repeats; {} parameters\n",
        r.seed,
        r.budget,
        r.training_builds.len(),
        r.repeats,
        r.parameters.len()
    );
    s.push_str("best objective so far (cm/s, negated objective) after N candidates:\n");
    let marks: Vec<usize> = [0.1, 0.25, 0.5, 0.75, 1.0]
        .iter()
        .map(|f| ((r.budget as f64 * f).ceil() as usize).clamp(1, r.budget))
        .collect();
    s.push_str(&format!("  {:<8}", "method"));
    for m in &marks {
        s.push_str(&format!(" {:>8}", format!("N={m}")));
    }
    s.push_str("  refused    wall s\n");
    for run in &r.runs {
        s.push_str(&format!("  {:<8}", run.method.as_str()));
        for m in &marks {
            let v = run.best_so_far.get(m - 1).copied().flatten();
            s.push_str(&format!(
                " {:>8}",
                v.map_or("-".into(), |v| format!("{:.3}", -v))
            ));
        }
        s.push_str(&format!("  {:>7} {:>9.1}\n", run.infeasible, run.wall_s));
    }
    s.push_str(&format!(
        "  start (the space's start point): {:.3}\n",
        -r.start.objective
    ));
    if let Some(x) = r.cmaes_over_random {
        s.push_str(&format!(
            "  cmaes's gain over the start / random search's at the same budget: {x:.2}x\n"
        ));
    }
    s.push_str(&format!(
        "training builds (not a result): start {:.3} cm/s -> learned {:.3} cm/s ({:.2}x)\n  start:\n{}  learned:\n{}",
        r.start.speed_cm_s,
        r.best.speed_cm_s,
        r.best.speed_cm_s / r.start.speed_cm_s.max(1e-9),
        render_fig4b(&r.start),
        render_fig4b(&r.best)
    ));
    s.push_str("learned masks:\n");
    s.push_str(&timing_chart(best));
    if let Some(h) = &r.held_out {
        s.push_str("held-out builds (never used in the search):\n");
        s.push_str(&render_comparison(h));
    }
    s.push_str(&format!("elapsed {:.1} s\n", r.wall_s));
    s
}

/// The CLI.
pub fn cli(args: &LearnArgs) -> anyhow::Result<()> {
    if let Some(url) = &args.url {
        return rig::cli(args, url);
    }
    let config = Config::load(&args.config)?;
    if !characterize::is_simulator(&config) {
        anyhow::bail!(
            "{} is a rig config: the simulator-mode search needs the simulator; on the rig, \
             run it against the daemon (`--url http://HOST:PORT`, docs/learning.md)",
            args.config.display()
        );
    }
    if !args.compare.is_empty() {
        return compare_cli(&config, args);
    }
    let space = GaitSpace::load(&args.space)?;
    let report = learn(&config, &space, args)?;
    let best = space::checked(&report.best_text, &config.safety)
        .map_err(|e| anyhow::anyhow!("the learned library: {}", e.0))?;
    let text = learned_text(&space, &report, args);
    // What is written must load and validate as the daemon would.
    space::checked(&text, &config.safety)
        .map_err(|e| anyhow::anyhow!("the learned library's text: {}", e.0))?;
    let write = |file: &std::path::Path, body: &str| {
        std::fs::write(file, body).map_err(|error| LearnError::Write {
            file: file.display().to_string(),
            error,
        })
    };
    if let Some(out) = &args.out {
        write(out, &text)?;
    }
    let table = render(&report, &best);
    let json = serde_json::to_string(&report)?;
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).map_err(|error| LearnError::Write {
            file: dir.display().to_string(),
            error,
        })?;
        write(&dir.join("learned.toml"), &text)?;
        write(&dir.join("report.txt"), &table)?;
        write(&dir.join("report.json"), &json)?;
        let curves: Vec<(String, Vec<Option<f64>>)> = report
            .runs
            .iter()
            .map(|r| (r.method.as_str().to_string(), r.best_so_far.clone()))
            .collect();
        plot::objective_svg(&dir.join("objective.svg"), &curves, -report.start.objective)
            .map_err(|e| anyhow::anyhow!("objective.svg: {e}"))?;
        let start = space
            .candidate(space.start(), &config.safety)
            .map_err(|e| anyhow::anyhow!("the start point: {}", e.0))?;
        if let (Some(a), Some(b)) = (start.library.primitives.first(), best.primitives.first()) {
            plot::masks_svg(&dir.join("masks.svg"), a, b)
                .map_err(|e| anyhow::anyhow!("masks.svg: {e}"))?;
        }
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
    }
    Ok(())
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
