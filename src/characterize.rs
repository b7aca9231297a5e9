//! `brittlestar characterize`: the paper's Fig. 4B procedure. Each primitive runs
//! N times, and the displacement, direction error, rotation and duration of each
//! run are measured through a [`PoseSource`]; the report gives per-primitive mean
//! and spread and the overall means. Every run is the daemon's loop: a
//! [`PilotCore`] plays it as `POST /primitives/{name}/run` does and waits out its
//! settle tail, through the daemon's executor and safety supervisor
//! ([`SimRunner`], [`crate::pilot::headless::play`]).
//!
//! Two modes ([`Mode`]): `sustained` (the default, the paper's procedure: the
//! iterations run back to back as the closed loop runs them, in a seeded shuffled
//! order of all primitives, with only the cooling wait the safety rules impose;
//! the robot is put back near the tank centre at a seeded heading between
//! iterations without waiting, and one uncounted iteration warms the springs
//! first) and `rested` (each run from rest: the robot re-placed and its springs
//! cooled first). `mean_cycle_s` is start to start: the primitive, its settle tail
//! and every wait before it (in `rested` mode the cooling to rest as well).
//!
//! On the simulator the default measurement is the camera ([`CameraPoseSource`],
//! `"source":"camera"`): the headless simulator's scene is rendered by the
//! simulated camera and read back by the same [`VisionPipeline`] (tracker, floor
//! homography, two-dot pose) the daemon uses, so the figures carry the vision
//! error a rig would. Ground truth ([`SimTruth`], `--source sim-truth`) stays for
//! comparison, and with the camera the report also gives the camera-vs-truth error
//! of every measured pose. A robot the camera does not see is counted as lost and
//! its trial dropped; no pose is ever invented. On a rig config the command refuses
//! ([`CharacterizeError::NeedsRig`]): playing primitives on a real robot needs the
//! daemon and the link. This module must not tune anything: it measures what the
//! primitives and the physics give. The pose sources are in [`source`], the
//! checks and the table in [`render`].

mod render;
mod source;
use crate::stats::{mean, std_dev};
pub use render::{checks, render_table};
pub use source::{mean_pose, CameraPoseSource, MeasureError, PoseSource, SimTruth, SourceStats};
use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::Config;
use crate::geometry::{wrap_angle, Pose2, Vec2};
use crate::pilot::headless::{self, PlayError, SimClock};
use crate::primitives::PrimitiveLibrary;
use crate::sim::drive::DriveReport;
use crate::sim::runner::SimRunner;
use crate::sim::scene::SceneSnapshot;
use crate::sim::{CameraConfig, CameraError, RenderScene, Renderer};
use crate::vision::capture::Frame;
use crate::vision::config::{CalibrationMode, CaptureSourceConfig, VisionConfig};
use crate::vision::pose::Quality;
use crate::vision::{CalibrationStatus, VisionOutput, VisionPipeline};

/// How the iterations follow each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Back to back, as the closed loop runs them (the paper's figures).
    Sustained,
    /// Each run from rest (springs cooled, limbs relaxed).
    Rested,
}

/// Which source the CLI measures with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceKind {
    /// The simulated camera through the vision pipeline (tracker + calibration).
    Camera,
    /// The simulator's ground truth (for comparison).
    SimTruth,
}

/// Arguments of `brittlestar characterize`.
#[derive(clap::Args, Debug, Clone)]
pub struct CharacterizeArgs {
    /// The configuration file.
    #[arg(long, default_value = "config/sim.toml")]
    pub config: std::path::PathBuf,
    /// Runs per primitive.
    #[arg(long, default_value_t = 20)]
    pub repeats: usize,
    /// Seed of the simulated robot and its noise (default: the config's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// What measures the poses.
    #[arg(long, value_enum, default_value_t = SourceKind::Camera)]
    pub source: SourceKind,
    /// Camera frames averaged per measured pose (fresh sensor noise each).
    #[arg(long, default_value_t = 3)]
    pub frames: usize,
    /// Back to back (the paper's procedure) or each run from rest.
    #[arg(long, value_enum, default_value_t = Mode::Sustained)]
    pub mode: Mode,
    /// The simulated camera's light (default: the config's `[camera] preset`):
    /// `realistic` adds moving caustics and specular glints.
    #[arg(long, value_enum)]
    pub preset: Option<crate::sim::LightPreset>,
    /// The primitive library to characterize instead of the config's
    /// `[primitives] include` (checked against the config's `[safety]` limits
    /// as the daemon checks it; refused with the same message).
    #[arg(long)]
    pub primitives: Option<std::path::PathBuf>,
}

/// Options of one characterization.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub repeats: usize,
    pub seed: u64,
    pub mode: Mode,
}

/// One primitive's statistics.
#[derive(Debug, Clone, Serialize)]
pub struct PrimitiveStats {
    pub name: String,
    pub mean_cm: f64,
    pub std_cm: f64,
    /// Mean signed error of the displacement direction against theta + phi (deg).
    pub direction_error_deg: f64,
    /// Mean heading change (deg).
    pub rotation_deg: f64,
    /// First command to the end of the settle tail (s).
    pub duration_s: f64,
    /// Start to start: the run and every wait before it (s).
    pub mean_cycle_s: f64,
    /// Trials measured (the others were dropped because the robot was not seen).
    pub trials: usize,
    /// Trials dropped: the source did not see the robot before or after.
    pub trials_lost: usize,
    #[serde(skip)]
    pub nominal_phi_deg: f64,
    /// Direction of the mean displacement in the body frame minus phi (deg).
    #[serde(skip)]
    pub mean_direction_error_deg: f64,
    /// Mean displacement by ground truth over the same trials (cm).
    #[serde(skip)]
    pub truth_mean_cm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Overall {
    pub mean_cm: f64,
    pub mean_duration_s: f64,
    /// Start to start, every wait included (s).
    pub mean_cycle_s: f64,
}

/// The measuring source against the simulator's ground truth, over every pose
/// it measured (only for a source that is not the truth itself).
#[derive(Debug, Clone, Serialize)]
pub struct TruthCheck {
    /// Mean and maximum |measured - true| position (mm).
    pub mean_position_error_mm: f64,
    pub max_position_error_mm: f64,
    /// Mean and maximum |measured - true| heading (deg).
    pub mean_theta_error_deg: f64,
    pub max_theta_error_deg: f64,
    /// Mean |measured - true| displacement vector of a trial (mm).
    pub mean_displacement_error_mm: f64,
    /// The overall mean displacement by ground truth, same trials (cm).
    pub truth_overall_mean_cm: f64,
}

/// How the poses were measured.
#[derive(Debug, Clone, Serialize)]
pub struct Measurement {
    /// Poses asked for (two per trial).
    pub measurements: usize,
    /// Of those, poses the source could not give (robot not seen).
    pub lost: usize,
    /// Trials dropped because a pose was lost.
    pub trials_dropped: usize,
    #[serde(flatten)]
    pub source_stats: SourceStats,
    /// Against the simulator's truth; `None` when the source is the truth.
    pub vs_truth: Option<TruthCheck>,
}

/// The whole report (its JSON form is the CLI's `--json` output).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub mode: Mode,
    pub primitives: Vec<PrimitiveStats>,
    pub overall: Overall,
    pub source: &'static str,
    pub measurement: Measurement,
    pub seed: u64,
    pub repeats: usize,
    /// Simulated seconds per wall-clock second (1.0 = real time).
    pub speed_factor: f64,
    /// What the counted iterations took from the drive: each spring's peak current,
    /// peak wire temperature and on-fraction, the pack's current, charge and energy,
    /// and the energy per centimetre (by the simulator's record, whatever measured
    /// the poses).
    pub drive: DriveReport,
    #[serde(skip)]
    pub limb_strengths: [f64; 5],
    #[serde(skip)]
    pub safety_events: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum CharacterizeError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Sim(#[from] crate::sim::device::SimError),
    #[error(transparent)]
    Runner(#[from] crate::sim::runner::RunnerError),
    #[error("measuring the pose failed: {0}")]
    Measure(#[from] MeasureError),
    #[error(transparent)]
    Play(#[from] PlayError),
    #[error("the pilot's planner: {0}")]
    Planner(String),
    #[error("--repeats must be at least 1")]
    NoRepeats,
    #[error(
        "the robot was never seen for primitive {primitive} ({lost} of {lost} trials lost); \
         nothing to report"
    )]
    NothingMeasured { primitive: String, lost: usize },
    #[error(
        "{file} is a rig config (camera source: {camera}), and characterizing a real robot is \
         not available: it needs the daemon (`brittlestar run`, not built yet) driving a \
         connected robot over the serial link while the camera watches, and someone or \
         something to put the robot back at rest between trials. Run it on the simulator \
         (`--config config/sim.toml`) meanwhile"
    )]
    NeedsRig { file: String, camera: String },
    #[error("--source sim-truth needs the simulator; {file} is a rig config")]
    NoTruthOnRig { file: String },
}

/// Whether a config describes the simulator (its camera is the renderer).
pub fn is_simulator(config: &Config) -> bool {
    config.vision.capture.source == CaptureSourceConfig::Sim
}

/// Per-pose and per-trial errors of a source against the truth.
#[derive(Default)]
struct TruthTally {
    position_mm: Vec<f64>,
    theta_deg: Vec<f64>,
    displacement_mm: Vec<f64>,
}

impl TruthTally {
    fn pose(&mut self, measured: Pose2, truth: Pose2) {
        self.position_mm
            .push((measured.position - truth.position).norm() * 1000.0);
        self.theta_deg.push(
            wrap_angle(measured.theta_rad - truth.theta_rad)
                .abs()
                .to_degrees(),
        );
    }
}

fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

/// One primitive's measurements.
#[derive(Default)]
struct Trials {
    dist: Vec<f64>,
    truth_dist: Vec<f64>,
    dir_err: Vec<f64>,
    rot: Vec<f64>,
    dur: Vec<f64>,
    cycle: Vec<f64>,
    body_sum: Vec2,
    lost: usize,
}

/// The order of the runs: primitive by primitive from rest, or every primitive
/// `repeats` times in a seeded shuffled order back to back.
fn trial_order(n: usize, repeats: usize, mode: Mode, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n)
        .flat_map(|i| std::iter::repeat_n(i, repeats))
        .collect();
    if mode == Mode::Sustained {
        for k in (1..order.len()).rev() {
            let j = rng.random_range(0..=k);
            order.swap(k, j);
        }
    }
    order
}

/// Characterizes every primitive of the config's library on the headless sim.
/// The library is loaded and checked against the safety limits as the daemon
/// and `check-config` do ([`crate::config::load_checked`]): one they refuse is
/// refused here, with the same message.
pub fn run(
    config: &Config,
    opts: Options,
    source: &mut dyn PoseSource,
) -> Result<Report, CharacterizeError> {
    let library = crate::config::load_checked(config)?;
    run_library(config, &library, opts, source)
}

/// [`run`] on a library already loaded and checked by the caller (the
/// primitive learner's candidates, each validated before it is run), on the
/// robot of `config.sim` and `opts.seed`.
pub fn run_library(
    config: &Config,
    library: &PrimitiveLibrary,
    opts: Options,
    source: &mut dyn PoseSource,
) -> Result<Report, CharacterizeError> {
    let runner = SimRunner::new(&config.sim, &config.tank, &config.safety, opts.seed)?;
    measure(config, library, runner, opts, source, true)
}

/// [`run_library`] on a runner the caller built (a robot with a fault
/// applied), without a progress bar of its own (the caller, which runs many,
/// draws one).
pub fn run_on(
    config: &Config,
    library: &PrimitiveLibrary,
    runner: SimRunner,
    opts: Options,
    source: &mut dyn PoseSource,
) -> Result<Report, CharacterizeError> {
    measure(config, library, runner, opts, source, false)
}

fn measure(
    config: &Config,
    library: &PrimitiveLibrary,
    mut runner: SimRunner,
    opts: Options,
    source: &mut dyn PoseSource,
    show_progress: bool,
) -> Result<Report, CharacterizeError> {
    if opts.repeats == 0 {
        return Err(CharacterizeError::NoRepeats);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xC4A2_AC7E);
    let floor = config.tank.floor();
    let centre = Vec2::new(
        0.5 * (floor.min.x + floor.max.x),
        0.5 * (floor.min.y + floor.max.y),
    );
    let wall_start = Instant::now();
    let sim_start = runner.now_s();
    let mut truth = TruthTally::default();
    let (mut measurements, mut lost, mut dropped) = (0usize, 0usize, 0usize);
    let mut safety_events = 0usize;
    let n = library.primitives.len();
    let order = trial_order(n, opts.repeats, opts.mode, &mut rng);
    let clock = SimClock::new();
    let mut core = headless::manual_core(config, library, &clock, &runner)
        .map_err(CharacterizeError::Planner)?;
    if opts.mode == Mode::Sustained {
        // One uncounted iteration: the counted ones all start mid-run.
        if let Some(p) = order.last().and_then(|&i| library.primitives.get(i)) {
            runner.sim().set_pose(Pose2::new(centre.x, centre.y, 0.0));
            let out = headless::play(&mut core, &mut runner, &clock, &p.name, None)?.run;
            safety_events += out.outcome.trips.len() + out.execution.trips.len();
        }
    }
    // The drive's figures cover the counted iterations only.
    runner.sim().core_mut().robot_mut().reset_drive_meter();
    let mut travelled_cm = 0.0;
    let mut acc: Vec<Trials> = (0..n).map(|_| Trials::default()).collect();
    let bar = show_progress.then(|| crate::progress::bar(order.len() as u64, "characterize"));
    for &i in &order {
        if let Some(bar) = &bar {
            bar.inc(1);
        }
        let (Some(p), Some(a)) = (library.primitives.get(i), acc.get_mut(i)) else {
            continue;
        };
        let t_start = runner.now_s();
        if opts.mode == Mode::Rested {
            runner.settle(10_000);
        }
        let theta = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        // Re-placing the robot takes no time and keeps its springs as they are.
        runner.sim().set_pose(Pose2::new(centre.x, centre.y, theta));
        // The source sees only the snapshot: measuring never touches the sim,
        // so every source sees the same trials for the same seed.
        let before = runner.sim().snapshot();
        let start = source.measure(&before)?;
        let out = headless::play(&mut core, &mut runner, &clock, &p.name, start)?.run;
        safety_events += out.outcome.trips.len() + out.execution.trips.len();
        let after = runner.sim().snapshot();
        let cycle = runner.now_s() - t_start;
        let end = source.measure(&after)?;
        headless::seen_after(&mut core, &runner, &clock, end);
        let d_true = after.robot_in_world.position - before.robot_in_world.position;
        travelled_cm += d_true.norm() * 100.0;
        measurements += 2;
        lost += usize::from(start.is_none()) + usize::from(end.is_none());
        let (Some(start), Some(end)) = (start, end) else {
            a.lost += 1;
            dropped += 1;
            tracing::debug!(primitive = %p.name, "trial dropped: robot not seen");
            continue;
        };
        let d = end.position - start.position;
        if !source.is_ground_truth() {
            truth.pose(start, before.robot_in_world);
            truth.pose(end, after.robot_in_world);
            truth.displacement_mm.push((d - d_true).norm() * 1000.0);
        }
        a.dist.push(d.norm() * 100.0);
        a.truth_dist.push(d_true.norm() * 100.0);
        let nominal = start.theta_rad + p.nominal.phi_deg.to_radians();
        a.dir_err.push(wrap_angle(d.angle() - nominal).to_degrees());
        a.rot
            .push(wrap_angle(end.theta_rad - start.theta_rad).to_degrees());
        a.dur.push(out.outcome.duration_s);
        a.cycle.push(cycle);
        a.body_sum = a.body_sum + d.rotated(-start.theta_rad);
    }
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut stats = Vec::with_capacity(n);
    for (p, a) in library.primitives.iter().zip(&acc) {
        if a.dist.is_empty() {
            return Err(CharacterizeError::NothingMeasured {
                primitive: p.name.clone(),
                lost: a.lost,
            });
        }
        let mean_dir = wrap_angle(a.body_sum.angle() - p.nominal.phi_deg.to_radians()).to_degrees();
        stats.push(PrimitiveStats {
            name: p.name.clone(),
            mean_cm: mean(&a.dist),
            std_cm: std_dev(&a.dist),
            direction_error_deg: mean(&a.dir_err),
            rotation_deg: mean(&a.rot),
            duration_s: mean(&a.dur),
            mean_cycle_s: mean(&a.cycle),
            trials: a.dist.len(),
            trials_lost: a.lost,
            nominal_phi_deg: p.nominal.phi_deg,
            mean_direction_error_deg: mean_dir,
            truth_mean_cm: mean(&a.truth_dist),
        });
    }
    let wall = wall_start.elapsed().as_secs_f64().max(1e-9);
    let simulated = runner.now_s() - sim_start;
    let over = |f: fn(&PrimitiveStats) -> f64| mean(&stats.iter().map(f).collect::<Vec<_>>());
    let overall = Overall {
        mean_cm: over(|s| s.mean_cm),
        mean_duration_s: over(|s| s.duration_s),
        mean_cycle_s: over(|s| s.mean_cycle_s),
    };
    let vs_truth = (!source.is_ground_truth()).then(|| TruthCheck {
        mean_position_error_mm: mean(&truth.position_mm),
        max_position_error_mm: max(&truth.position_mm),
        mean_theta_error_deg: mean(&truth.theta_deg),
        max_theta_error_deg: max(&truth.theta_deg),
        mean_displacement_error_mm: mean(&truth.displacement_mm),
        truth_overall_mean_cm: over(|s| s.truth_mean_cm),
    });
    let drive = DriveReport::new(runner.sim().core().robot().drive_meter(), travelled_cm);
    let limb_strengths = runner.sim().limb_strengths();
    Ok(Report {
        mode: opts.mode,
        primitives: stats,
        overall,
        source: source.source(),
        measurement: Measurement {
            measurements,
            lost,
            trials_dropped: dropped,
            source_stats: source.stats(),
            vs_truth,
        },
        seed: opts.seed,
        repeats: opts.repeats,
        speed_factor: simulated / wall,
        drive,
        limb_strengths,
        safety_events,
    })
}

/// The CLI: loads the config, picks the source, runs, prints. On a rig config it
/// refuses with [`CharacterizeError::NeedsRig`].
pub fn cli(args: &CharacterizeArgs) -> anyhow::Result<()> {
    let mut cfg = Config::load(&args.config)?;
    if let Some(file) = &args.primitives {
        cfg.use_primitives(file);
    }
    if let Some(p) = args.preset {
        cfg.camera.preset = p;
    }
    if !is_simulator(&cfg) {
        let file = args.config.display().to_string();
        if args.source == SourceKind::SimTruth {
            return Err(CharacterizeError::NoTruthOnRig { file }.into());
        }
        return Err(CharacterizeError::NeedsRig {
            file,
            camera: format!("{:?}", cfg.vision.capture.source),
        }
        .into());
    }
    let opts = Options {
        repeats: args.repeats,
        seed: args.seed.unwrap_or(cfg.sim.seed),
        mode: args.mode,
    };
    let report = match args.source {
        SourceKind::SimTruth => run(&cfg, opts, &mut SimTruth)?,
        SourceKind::Camera => {
            let mut camera = CameraPoseSource::new(&cfg, args.frames)?;
            run(&cfg, opts, &mut camera)?
        }
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", render_table(&report));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_pose_averages_headings_across_the_wrap() {
        let a = Pose2::new(0.0, 0.0, std::f64::consts::PI - 0.01);
        let b = Pose2::new(0.002, 0.004, -std::f64::consts::PI + 0.03);
        let m = mean_pose(&[a, b]).expect("two poses");
        assert!((m.position - Vec2::new(0.001, 0.002)).norm() < 1e-12);
        assert!(wrap_angle(m.theta_rad - (-std::f64::consts::PI + 0.01)).abs() < 1e-9);
        assert!(mean_pose(&[]).is_none());
    }

    #[test]
    fn the_truth_is_not_compared_with_itself() {
        assert!(SimTruth.is_ground_truth());
        let snap = SceneSnapshot {
            robot_in_world: Pose2::new(0.1, -0.2, 0.3),
            ..SceneSnapshot::default()
        };
        assert_eq!(
            SimTruth.measure(&snap).ok().flatten(),
            Some(snap.robot_in_world)
        );
    }
}
