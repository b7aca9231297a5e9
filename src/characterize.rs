//! `brittlestar characterize`: the paper's Fig. 4B procedure. Each primitive runs
//! N times from rest (the robot placed near the tank centre at a seeded heading,
//! its springs cooled), and the displacement, direction error, rotation and
//! duration of each run are measured through a [`PoseSource`]; the report gives
//! per-primitive mean and spread and the overall means.
//!
//! On the simulator the measurement is, for now, ground truth ([`SimTruth`],
//! `"source":"sim-truth"`); a camera-based source (renderer + tracker) plugs in
//! through the same trait once the vision pipeline lands. This module must not
//! tune anything: it measures what the primitives and the physics give.

use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::Config;
use crate::geometry::{wrap_angle, Pose2, Vec2};
use crate::primitives::PrimitiveLibrary;
use crate::sim::headless::HeadlessSim;
use crate::sim::scene::SceneSnapshot;

/// How a pose is measured.
pub trait PoseSource {
    /// `"sim-truth"` or `"camera"`, reported in the output.
    fn source(&self) -> &'static str;
    /// The robot's pose in the world as this source sees `scene`.
    fn measure(&mut self, scene: &SceneSnapshot) -> Result<Pose2, String>;
}

/// The simulator's ground truth.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimTruth;

impl PoseSource for SimTruth {
    fn source(&self) -> &'static str {
        "sim-truth"
    }
    fn measure(&mut self, scene: &SceneSnapshot) -> Result<Pose2, String> {
        Ok(scene.robot_in_world)
    }
}

/// Options of one characterization.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub repeats: usize,
    pub seed: u64,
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
    pub duration_s: f64,
    #[serde(skip)]
    pub nominal_phi_deg: f64,
    /// Direction of the mean displacement in the body frame minus phi (deg).
    #[serde(skip)]
    pub mean_direction_error_deg: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Overall {
    pub mean_cm: f64,
    pub mean_duration_s: f64,
}

/// The whole report (its JSON form is the CLI's `--json` output).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub primitives: Vec<PrimitiveStats>,
    pub overall: Overall,
    pub source: &'static str,
    pub seed: u64,
    pub repeats: usize,
    /// Simulated seconds per wall-clock second (1.0 = real time).
    pub speed_factor: f64,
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
    #[error("measuring the pose failed: {0}")]
    Measure(String),
    #[error("--repeats must be at least 1")]
    NoRepeats,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn std_dev(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Characterizes every primitive of the config's library on the headless sim.
pub fn run(
    config: &Config,
    opts: Options,
    source: &mut dyn PoseSource,
) -> Result<Report, CharacterizeError> {
    if opts.repeats == 0 {
        return Err(CharacterizeError::NoRepeats);
    }
    let library = PrimitiveLibrary::load_for(config)?;
    let mut sim = HeadlessSim::new(&config.sim, &config.tank, opts.seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xC4A2_AC7E);
    let floor = config.tank.floor();
    let centre = Vec2::new(
        0.5 * (floor.min.x + floor.max.x),
        0.5 * (floor.min.y + floor.max.y),
    );
    let wall_start = Instant::now();
    let sim_start = sim.now_s();
    let mut stats = Vec::new();
    for p in &library.primitives {
        let mut dist = Vec::new();
        let mut dir_err = Vec::new();
        let mut rot = Vec::new();
        let mut dur = Vec::new();
        let mut body_sum = Vec2::ZERO;
        for _ in 0..opts.repeats {
            sim.settle(10_000);
            let theta = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            sim.set_pose(Pose2::new(centre.x, centre.y, theta));
            let start = source
                .measure(&sim.snapshot())
                .map_err(CharacterizeError::Measure)?;
            let out = sim.run_primitive(p);
            let end = source
                .measure(&sim.snapshot())
                .map_err(CharacterizeError::Measure)?;
            let d = end.position - start.position;
            dist.push(d.norm() * 100.0);
            let nominal = start.theta_rad + p.nominal.phi_deg.to_radians();
            dir_err.push(wrap_angle(d.angle() - nominal).to_degrees());
            rot.push(wrap_angle(end.theta_rad - start.theta_rad).to_degrees());
            dur.push(out.duration_s);
            body_sum = body_sum + d.rotated(-start.theta_rad);
        }
        let mean_dir = wrap_angle(body_sum.angle() - p.nominal.phi_deg.to_radians()).to_degrees();
        stats.push(PrimitiveStats {
            name: p.name.clone(),
            mean_cm: mean(&dist),
            std_cm: std_dev(&dist),
            direction_error_deg: mean(&dir_err),
            rotation_deg: mean(&rot),
            duration_s: mean(&dur),
            nominal_phi_deg: p.nominal.phi_deg,
            mean_direction_error_deg: mean_dir,
        });
    }
    let wall = wall_start.elapsed().as_secs_f64().max(1e-9);
    let simulated = sim.now_s() - sim_start;
    let overall = Overall {
        mean_cm: mean(&stats.iter().map(|s| s.mean_cm).collect::<Vec<_>>()),
        mean_duration_s: mean(&stats.iter().map(|s| s.duration_s).collect::<Vec<_>>()),
    };
    Ok(Report {
        primitives: stats,
        overall,
        source: source.source(),
        seed: opts.seed,
        repeats: opts.repeats,
        speed_factor: simulated / wall,
        limb_strengths: sim.limb_strengths(),
        safety_events: sim.trips().len(),
    })
}

/// The paper's numbers as pass/fail checks (issue 3, item 4).
pub fn checks(r: &Report) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    out.push((
        format!("overall mean {:.2} cm in [2.0, 2.6]", r.overall.mean_cm),
        (2.0..=2.6).contains(&r.overall.mean_cm),
    ));
    out.push((
        format!(
            "mean duration {:.2} s in [2.3, 2.8]",
            r.overall.mean_duration_s
        ),
        (2.3..=2.8).contains(&r.overall.mean_duration_s),
    ));
    for p in &r.primitives {
        out.push((
            format!(
                "{}: direction error {:+.1} deg within 15",
                p.name, p.direction_error_deg
            ),
            p.direction_error_deg.abs() <= 15.0,
        ));
    }
    let means: Vec<f64> = r.primitives.iter().map(|p| p.mean_cm).collect();
    let (lo, hi) = means
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &m| {
            (a.min(m), b.max(m))
        });
    out.push((
        format!(
            "per-primitive means differ (range {:.2} cm >= 0.2)",
            hi - lo
        ),
        hi - lo >= 0.2,
    ));
    let spread = mean(&r.primitives.iter().map(|p| p.std_cm).collect::<Vec<_>>());
    out.push((
        format!("trial-to-trial spread (mean std {spread:.2} cm >= 0.1)"),
        spread >= 0.1,
    ));
    out.push((
        format!("no safety trips ({} events)", r.safety_events),
        r.safety_events == 0,
    ));
    out
}

/// The human-readable table.
pub fn render_table(r: &Report) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "characterize: {} repeats per primitive, seed {}, measured by {}{}\n",
        r.repeats,
        r.seed,
        r.source,
        if r.source == "sim-truth" {
            " (simulator ground truth; no camera in the loop yet)"
        } else {
            ""
        }
    ));
    s.push_str(&format!(
        "{:<8} {:>7} {:>9} {:>7} {:>10} {:>9} {:>8}\n",
        "prim", "phi", "mean cm", "std cm", "dir err", "rot deg", "dur s"
    ));
    for p in &r.primitives {
        s.push_str(&format!(
            "{:<8} {:>7.0} {:>9.2} {:>7.2} {:>+10.1} {:>+9.2} {:>8.2}\n",
            p.name,
            p.nominal_phi_deg,
            p.mean_cm,
            p.std_cm,
            p.direction_error_deg,
            p.rotation_deg,
            p.duration_s
        ));
    }
    s.push_str(&format!(
        "{:<8} {:>7} {:>9.2} {:>7} {:>10} {:>9} {:>8.2}\n",
        "overall", "", r.overall.mean_cm, "", "", "", r.overall.mean_duration_s
    ));
    s.push_str("paper (Fig. 4B): 2.31 cm and 2.52 s per primitive\n");
    let ls: Vec<String> = r.limb_strengths.iter().map(|v| format!("{v:.2}")).collect();
    s.push_str(&format!(
        "limb strengths (this seed): [{}]\n",
        ls.join(", ")
    ));
    s.push_str(&format!(
        "speed: {:.0}x real time (simulated s / wall s; real time = 1x)\n",
        r.speed_factor
    ));
    for (what, ok) in checks(r) {
        s.push_str(&format!(
            "  [{}] {what}\n",
            if ok { "pass" } else { "FAIL" }
        ));
    }
    s
}
