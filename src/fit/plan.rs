//! The identification plan (`experiments/identify.toml`) and its run on the
//! headless simulator (`fit-sim --simulate DIR`): blocks of the library's gait and
//! variants of it (every step's times scaled, steps dropped: shorter and longer
//! strokes, other timings, the gait without its fore sweep), and blocks with a
//! library of their own (the probes: one limb stroking alone), each run back to back
//! (`sustained`: the springs' heat carries over, which pins their cooling) or from
//! rest (`rested`), every primitive played by the pilot core as
//! `POST /primitives/{name}/run` plays it, through the daemon's executor and safety
//! supervisor ([`crate::pilot::headless::play`], [`SimRunner`]). Each block is
//! written by the daemon's own recorder writer ([`RunFile`]: `run.mcap` with
//! `/run`, `/robot/pose`, `/primitives/start`, `/link/masks`, `/primitives`,
//! and `trajectory.csv`) from the core's own records, with the simulated clock
//! as its time, so what the fit reads from a simulated robot is what it reads
//! from a rig.
//!
//! It owns the plan format, the variant libraries (each checked against
//! `[safety]` like any library) and the writing of those recordings; it must not
//! fit anything, and it never writes into an existing recording.

use std::path::{Path, PathBuf};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::config::Config;
use crate::geometry::{Pose2, Vec2};
use crate::pilot::headless::{self, SimClock};
use crate::primitives::PrimitiveLibrary;
use crate::recorder::channels::LinkRecord;
use crate::recorder::{RecordEvent, RunFile, RunScene};
use crate::sim::runner::SimRunner;

/// The plan file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Seed of the order and headings (the robot's own seed is the config's).
    #[serde(default)]
    pub seed: u64,
    #[serde(rename = "block")]
    pub blocks: Vec<Block>,
}

/// How a block's primitives follow each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Back to back, with only the cooling wait the safety rules impose.
    Sustained,
    /// Each from rest (springs cooled, limbs relaxed first).
    Rested,
}

/// One block: a gait variant, run `repeats` times per primitive.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    pub label: String,
    /// Every step's start and duration times this (the settle tail stays).
    #[serde(default = "one")]
    pub time_scale: f64,
    /// The sweeps' durations (`stance-back`, `swing-fore`) times this on top:
    /// shorter or longer strokes.
    #[serde(default = "one")]
    pub stroke_scale: f64,
    /// Template step ids left out (e.g. `["swing-fore"]`).
    #[serde(default)]
    pub drop_steps: Vec<String>,
    /// A library of the block's own instead of the config's (a path relative
    /// to the plan file; [`Plan::load`] makes it absolute and loads it once to
    /// check it): a probe gait such as one limb stroking alone. The scales and
    /// drops above apply to it as to the config's, and it is checked against
    /// the config's `[safety]` like every variant.
    #[serde(default)]
    pub primitives: Option<PathBuf>,
    pub mode: Mode,
    pub repeats: u32,
}

fn one() -> f64 {
    1.0
}

/// What is wrong with a plan.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Config(#[from] crate::toml_source::ConfigError),
    #[error("{file}: block `{label}`: {message}")]
    Block {
        file: PathBuf,
        label: String,
        message: String,
    },
}

impl Plan {
    pub fn load(file: &Path) -> Result<Self, PlanError> {
        let plan: Plan = crate::toml_source::load_toml(file)?;
        if plan.blocks.is_empty() {
            return Err(
                crate::toml_source::ConfigError::new(file, "the plan has no [[block]]").into(),
            );
        }
        for b in &plan.blocks {
            let bad = |message: String| PlanError::Block {
                file: file.to_path_buf(),
                label: b.label.clone(),
                message,
            };
            for (k, v) in [
                ("time_scale", b.time_scale),
                ("stroke_scale", b.stroke_scale),
            ] {
                if !(v.is_finite() && (0.1..=3.0).contains(&v)) {
                    return Err(bad(format!("{k} = {v} must be in 0.1..=3")));
                }
            }
            if b.repeats == 0 {
                return Err(bad("repeats must be at least 1".into()));
            }
        }
        let dir = file.parent().unwrap_or(Path::new("."));
        let mut plan = plan;
        for b in &mut plan.blocks {
            if let Some(p) = &mut b.primitives {
                *p = dir.join(&*p);
                if let Err(e) = PrimitiveLibrary::load(p) {
                    return Err(PlanError::Block {
                        file: file.to_path_buf(),
                        label: b.label.clone(),
                        message: format!("its `primitives` library: {e}"),
                    });
                }
            }
        }
        Ok(plan)
    }
}

impl Block {
    /// The library this block runs: its own (`primitives`) or `base`, with
    /// its changes ([`variant`]).
    pub fn library(
        &self,
        base: &PrimitiveLibrary,
    ) -> Result<PrimitiveLibrary, crate::toml_source::ConfigError> {
        Ok(match &self.primitives {
            Some(file) => variant(&PrimitiveLibrary::load(file)?, self),
            None => variant(base, self),
        })
    }
}

/// The library `base` with block `b`'s changes.
pub fn variant(base: &PrimitiveLibrary, b: &Block) -> PrimitiveLibrary {
    let mut lib = base.clone();
    let scale = |v: u32, f: f64| (f64::from(v) * f).round().max(0.0) as u32;
    for p in &mut lib.primitives {
        p.steps.retain(|s| !b.drop_steps.contains(&s.id));
        for s in &mut p.steps {
            s.start_ms = scale(s.start_ms, b.time_scale);
            let sweep = s.id.contains("back") || s.id.contains("fore");
            let f = b.time_scale * if sweep { b.stroke_scale } else { 1.0 };
            s.duration_ms = scale(s.duration_ms, f).max(1);
        }
        p.steps.sort_by_key(|s| s.start_ms);
    }
    lib
}

/// What `--simulate` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Simulated {
    pub recordings: Vec<PathBuf>,
    pub primitives: usize,
    /// Simulated robot time, the rests included (s).
    pub robot_time_s: f64,
    /// The simulated robot's own values of what the fit estimates (the truth the
    /// fit is checked against; a rig has none).
    pub truth: Truth,
}

/// The simulated robot's true values of the fitted parameters.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Truth {
    pub limb_strengths: [f64; 5],
    /// Each spring's stroke factor (protocol index `4 limb + role`).
    pub spring_strokes: [f64; 20],
    /// Each spring's resistance factor (the same order).
    pub spring_resistances: [f64; 20],
    pub sweep_gain_rad: f64,
    pub convection_w_m2_k: f64,
    pub friction_mu: f64,
    pub friction_spread: f64,
    pub drift_bias_rad_per_m: f64,
}

/// Runs `plan` on the config's simulated robot (`seed`) and writes one recording
/// per block under `out` (`<out>/<plan>-<i>-<label>/run.mcap`). `pose_noise_m` and
/// `heading_noise_rad` (sigma) stand in for the camera's error on each measured
/// pose. Refuses an `out` that already holds recordings of this plan.
pub fn simulate(
    config: &Config,
    plan: &Plan,
    seed: u64,
    out: &Path,
    pose_noise_m: f64,
    heading_noise_rad: f64,
) -> anyhow::Result<Simulated> {
    use anyhow::Context;
    let base = crate::config::load_library(config)?;
    let mut libs = Vec::new();
    for b in &plan.blocks {
        let lib = b
            .library(&base)
            .map_err(|e| anyhow::anyhow!("block `{}`: its `primitives` library: {e}", b.label))?;
        crate::primitives::validate::validate_library(&lib, &config.safety).map_err(|e| {
            anyhow::anyhow!(
                "block `{}`: the variant library breaks [safety]: {e}",
                b.label
            )
        })?;
        libs.push(lib);
    }
    let dirs: Vec<PathBuf> = plan
        .blocks
        .iter()
        .enumerate()
        .map(|(i, b)| out.join(format!("{}-{i:02}-{}", plan.name, b.label)))
        .collect();
    if let Some(d) = dirs.iter().find(|d| d.exists()) {
        anyhow::bail!(
            "{} exists: nothing written (choose another --simulate directory)",
            d.display()
        );
    }
    let mut runner = SimRunner::new(&config.sim, &config.tank, &config.safety, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed ^ 0x1DE7_F1E5);
    let floor = config.tank.floor();
    let centre = Vec2::new(
        0.5 * (floor.min.x + floor.max.x),
        0.5 * (floor.min.y + floor.max.y),
    );
    let t_begin = runner.now_s();
    let total: u64 = plan
        .blocks
        .iter()
        .zip(&libs)
        .map(|(b, l)| u64::from(b.repeats) * l.primitives.len() as u64)
        .sum();
    let bar = crate::progress::bar(total, "fit-sim --simulate");
    let mut primitives = 0;
    let mut written = Vec::new();
    let clock = SimClock::new();
    for ((b, lib), dir) in plan.blocks.iter().zip(&libs).zip(&dirs) {
        let n = lib.primitives.len();
        let mut core =
            headless::manual_core(config, lib, &clock, &runner).map_err(anyhow::Error::msg)?;
        let mut order: Vec<usize> = (0..n)
            .flat_map(|i| std::iter::repeat_n(i, b.repeats as usize))
            .collect();
        for k in (1..order.len()).rev() {
            let j = rng.random_range(0..=k);
            order.swap(k, j);
        }
        let scene = RunScene {
            tank: Some(config.tank.floor()),
            ..RunScene::default()
        };
        let label = format!("{}/{}", plan.name, b.label);
        let start = clock.at(runner.now_ms());
        let mut run = RunFile::create(dir, &label, serde_json::Value::Null, &scene, start)
            .with_context(|| format!("writing {}", dir.display()))?;
        let measure = |p: Pose2, rng: &mut ChaCha8Rng| {
            let g = |rng: &mut ChaCha8Rng| {
                let u1: f64 = 1.0 - rng.random::<f64>();
                let u2: f64 = rng.random::<f64>();
                (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
            };
            let (dx, dy, dt) = (g(rng), g(rng), g(rng));
            Pose2::new(
                p.position.x + pose_noise_m * dx,
                p.position.y + pose_noise_m * dy,
                p.theta_rad + heading_noise_rad * dt,
            )
        };
        for &i in &order {
            bar.inc(1);
            let Some(p) = lib.primitives.get(i) else {
                continue;
            };
            if b.mode == Mode::Rested {
                runner.settle(20_000);
            }
            let theta = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            runner.sim().set_pose(Pose2::new(centre.x, centre.y, theta));
            let start = measure(runner.sim().true_pose(), &mut rng);
            let delivered = runner.delivered().len();
            let played = headless::play(&mut core, &mut runner, &clock, &p.name, Some(start))?;
            let end = measure(played.run.outcome.end, &mut rng);
            let after = headless::seen_after(&mut core, &runner, &clock, Some(end));
            // What the daemon's recorder would hold: the core's records, each
            // mask the robot acknowledged (here: as the simulator received
            // it) and the robot's trips, in time order.
            let mut records = played.records;
            records.extend(runner.delivered()[delivered..].iter().map(|d| {
                let mask = RecordEvent::Mask {
                    seq: 0,
                    mask: d.mask.bits(),
                    lease_ms: d.lease_ms,
                    applied: Some(d.mask.bits()),
                    refused: Some(0),
                    result: brittlestar_protocol::AckResult::Ok,
                };
                (clock.at(d.t_ms), mask)
            }));
            let t_end = clock.at(runner.now_ms());
            records.extend(
                played
                    .run
                    .outcome
                    .trips
                    .iter()
                    .map(|t| (t_end, RecordEvent::Link(LinkRecord::trip(t)))),
            );
            records.extend(after);
            records.sort_by_key(|(at, _)| *at);
            for (at, ev) in records {
                run.record(ev, at);
            }
            primitives += 1;
        }
        run.finish("plan block done", clock.at(runner.now_ms()))
            .with_context(|| format!("writing {}", dir.display()))?;
        written.push(dir.clone());
    }
    bar.finish_and_clear();
    let truth = {
        let sim = runner.sim();
        let robot = sim.core().robot();
        let p = robot.params();
        Truth {
            limb_strengths: robot.limb_strengths(),
            spring_strokes: robot.spring_strokes(),
            spring_resistances: robot.spring_resistances(),
            sweep_gain_rad: p.sweep_gain_rad,
            convection_w_m2_k: p.sma.convection_w_m2_k,
            friction_mu: p.friction_mu,
            friction_spread: p.friction_spread,
            drift_bias_rad_per_m: robot.drift_bias_rad_per_m(),
        }
    };
    Ok(Simulated {
        recordings: written,
        primitives,
        robot_time_s: runner.now_s() - t_begin,
        truth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped identification plan loads, every variant passes the default
    /// config's [safety], and the no-fore block has no fore sweep left; a plan
    /// whose variant breaks [safety] is refused before anything runs.
    #[test]
    fn the_identification_plan_loads_and_every_variant_is_safe() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let plan = Plan::load(&root.join("experiments/identify.toml")).unwrap();
        let config = Config::load(&root.join("config/sim.toml")).unwrap();
        let base = crate::config::load_library(&config).unwrap();
        for b in &plan.blocks {
            let lib = b.library(&base).unwrap();
            crate::primitives::validate::validate_library(&lib, &config.safety)
                .unwrap_or_else(|e| panic!("{}: {e}", b.label));
            if b.drop_steps.iter().any(|s| s == "swing-fore") {
                assert!(lib
                    .primitives
                    .iter()
                    .all(|p| p.steps.iter().all(|s| s.id != "swing-fore")));
            }
        }
        assert!(plan.blocks.iter().any(|b| b.mode == Mode::Rested));
        assert!(plan.blocks.iter().any(|b| b.mode == Mode::Sustained));
        let bad = Plan {
            blocks: vec![Block {
                label: "long".into(),
                time_scale: 1.0,
                stroke_scale: 1.25,
                drop_steps: Vec::new(),
                primitives: None,
                mode: Mode::Sustained,
                repeats: 1,
            }],
            ..plan
        };
        let out = std::env::temp_dir().join(format!("brittlestar-plan-{}", std::process::id()));
        let e = simulate(&config, &bad, 1, &out, 0.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("breaks [safety]"), "{e}");
        assert!(!out.exists(), "nothing is written");
    }

    /// A block's own library is found beside the plan, its primitives are the
    /// ones the block runs, and a library that is missing or broken is refused
    /// at load, naming the plan, the block and the library's own file and line.
    #[test]
    fn a_block_runs_its_own_library_from_beside_the_plan() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let plan = Plan::load(&root.join("experiments/identify.toml")).unwrap();
        let probes = plan
            .blocks
            .iter()
            .find_map(|b| b.primitives.as_ref())
            .expect("the shipped plan has a probe block");
        assert_eq!(probes, &root.join("experiments/identify-probes.toml"));
        let lib = PrimitiveLibrary::load(probes).unwrap();
        let one0 = lib.get("one0").unwrap();
        assert!(one0.steps.iter().all(|s| s.mask().count() == 1));
        let pair0 = lib.get("pair0").unwrap();
        assert!(pair0.steps.iter().all(|s| s.mask().count() == 2));

        let dir = std::env::temp_dir().join(format!("brittlestar-plan-lib-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let plan_file = dir.join("plan.toml");
        let block = |lib: &str| {
            format!("name = \"p\"\n[[block]]\nlabel = \"probe\"\nprimitives = \"{lib}\"\nmode = \"sustained\"\nrepeats = 1\n")
        };
        std::fs::write(&plan_file, block("missing.toml")).unwrap();
        let e = Plan::load(&plan_file).unwrap_err().to_string();
        assert!(
            e.contains("plan.toml") && e.contains("`probe`") && e.contains("missing.toml"),
            "{e}"
        );
        let text = std::fs::read_to_string(probes).unwrap();
        std::fs::write(
            dir.join("bad.toml"),
            text.replace("role = \"lift\"", "role = \"up\""),
        )
        .unwrap();
        std::fs::write(&plan_file, block("bad.toml")).unwrap();
        let e = Plan::load(&plan_file).unwrap_err().to_string();
        assert!(e.contains("bad.toml:") && e.contains("up"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
