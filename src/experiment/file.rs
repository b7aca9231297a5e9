//! The experiment file (`experiment FILE.toml`, docs/experiments.md): its format,
//! the checks a file must pass before anything runs, and its plan (every run of
//! every trial in order, with its tag and seed).
//!
//! It owns parsing and checking only; it must not talk to a daemon or run a
//! trial (that is [`super::trial`]).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use serde::Deserialize;

use crate::sim::GoalPath;

/// The experiment file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentFile {
    /// Names the output directory and tags every goal.
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The seeded starts: repeat `r` of trial `i` uses seed `seed + 1000 i + r`
    /// (the simulator's noise, and the start heading when none is given), the
    /// same for every planner of an A/B.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// How a trial with `start_m` begins: `place` (default: `POST /sim/reset` on
    /// the simulator, the operator's "ready" on a rig) or `drive` (drive there
    /// first, untimed, only when the goal would not fit from where the robot is).
    #[serde(default)]
    pub start: StartMode,
    /// What the learned planner knows when the experiment begins: `"fresh"`
    /// (default: the nominal prior), a file (an estimate saved by a daemon or
    /// `sim-bench --learned-state`, relative to the experiment file; copied, never
    /// written) or `"daemon"` (whatever the daemon has: not reproducible). See
    /// [`LearnedStart`].
    #[serde(default = "default_learned_state")]
    pub learned_state: String,
    /// The trials, in order.
    #[serde(rename = "trial")]
    pub trials: Vec<TrialSpec>,
}

/// How a trial reaches its start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartMode {
    #[default]
    Place,
    Drive,
}

/// One trial, run `repeats` times (times the planners).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialSpec {
    pub kind: TrialKind,
    #[serde(default = "one")]
    pub repeats: u32,
    /// `stationary`: the goal's distance from the start, metres (or `goal_m`).
    #[serde(default)]
    pub distance_m: f64,
    /// `stationary`: the goal's absolute position in the world frame, metres
    /// (instead of `distance_m` and `bearing_deg`).
    #[serde(default)]
    pub goal_m: Option<[f64; 2]>,
    /// `stationary`: the goal's bearing in the world frame, degrees (flipped by
    /// 180 degrees when the goal would leave the reachable area).
    #[serde(default)]
    pub bearing_deg: f64,
    /// Where the trial starts (world frame, m): see [`ExperimentFile::start`].
    #[serde(default)]
    pub start_m: Option<[f64; 2]>,
    /// The heading at the start, degrees; absent: drawn from the trial's seed.
    #[serde(default)]
    pub start_theta_deg: Option<f64>,
    /// Run every repeat once per planner (`greedy`, `learned`) from the same
    /// seeded start; empty: the daemon's planner.
    #[serde(default)]
    pub planners: Vec<String>,
    /// `course`: the waypoints, relative to the robot's position at the start.
    #[serde(default)]
    pub waypoints: Vec<RelWaypoint>,
    /// `characterize`: the primitives (empty: all).
    #[serde(default)]
    pub primitives: Vec<String>,
    /// `floating`: the goal ball's path (world frame; as `[camera.goal_path]`),
    /// set on the simulator by `POST /sim/reset`. On a rig the operator moves
    /// the ball.
    #[serde(default)]
    pub goal_path: Option<GoalPath>,
    /// `floating`: how long the robot follows the ball, seconds.
    #[serde(default)]
    pub duration_s: f64,
    /// `stationary`: the goal counts as reached within this, metres (sent as a
    /// one-waypoint `PUT /mission`); `floating`: success is ending within this of
    /// the ball. Default: the daemon's `planner.tolerance_m`. A course has one per
    /// waypoint.
    #[serde(default)]
    pub tolerance_m: Option<f64>,
    /// Give up on one repeat after this long, seconds.
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
}

fn one() -> u32 {
    1
}
fn default_timeout() -> f64 {
    600.0
}
fn default_seed() -> u64 {
    1
}
fn default_learned_state() -> String {
    "fresh".into()
}

/// Where the learned planner's estimate starts (`learned_state`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LearnedStart {
    /// The nominal prior: nothing learned.
    Fresh,
    /// The daemon's own estimate, as it is.
    Daemon,
    /// The estimate in this file (resolved against the experiment file).
    File(PathBuf),
}

impl LearnedStart {
    /// `fresh`, `daemon` or the file's path, as `results.csv` records it.
    pub fn label(&self) -> String {
        match self {
            LearnedStart::Fresh => "fresh".into(),
            LearnedStart::Daemon => "daemon".into(),
            LearnedStart::File(p) => p.display().to_string(),
        }
    }
}

/// The learned state files the runner keeps in the output directory: the
/// simulator daemon's estimate, copied from the stated start and saved there as
/// the experiment goes.
pub const LEARNED_STATE_FILE: &str = "learned-state.json";

/// A course waypoint relative to the start position.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RelWaypoint {
    pub dx_m: f64,
    pub dy_m: f64,
    #[serde(default)]
    pub tolerance_m: Option<f64>,
    #[serde(default)]
    pub dwell_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialKind {
    Stationary,
    Course,
    Floating,
    Characterize,
}

impl TrialKind {
    /// The name in the TOML file and in `results.csv`.
    pub fn as_str(self) -> &'static str {
        match self {
            TrialKind::Stationary => "stationary",
            TrialKind::Course => "course",
            TrialKind::Floating => "floating",
            TrialKind::Characterize => "characterize",
        }
    }
}

impl ExperimentFile {
    /// The learned planner's stated start, files resolved against `file`'s
    /// directory (the experiment file).
    pub fn learned_start(&self, file: &Path) -> LearnedStart {
        match self.learned_state.as_str() {
            "fresh" => LearnedStart::Fresh,
            "daemon" => LearnedStart::Daemon,
            f => LearnedStart::File(file.parent().unwrap_or_else(|| Path::new(".")).join(f)),
        }
    }

    /// Whether a trial sets goals (so the planner and its learned state matter).
    pub fn uses_planner(&self) -> bool {
        self.trials
            .iter()
            .any(|t| t.kind != TrialKind::Characterize)
    }

    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        Self::parse(path, &text)
    }

    /// Parses and checks experiment text as if read from `path` (every error
    /// names it).
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<Self> {
        let f: ExperimentFile =
            toml::from_str(text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        f.check().map_err(|e| anyhow!("{}: {e}", path.display()))?;
        Ok(f)
    }

    pub(super) fn check(&self) -> Result<(), String> {
        let ok_name = !self.name.is_empty()
            && self.name.len() <= 40
            && self
                .name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-'));
        if !ok_name {
            return Err("name: 1 to 40 characters of [A-Za-z0-9_-]".into());
        }
        if self.trials.is_empty() {
            return Err("no [[trial]]".into());
        }
        if self.learned_state.trim().is_empty() {
            return Err(
                "learned_state: \"fresh\", \"daemon\" or the path of an estimate file".into(),
            );
        }
        for (i, t) in self.trials.iter().enumerate() {
            if t.repeats == 0 || t.repeats > 1000 {
                return Err(format!("trial {i}: repeats must be in [1, 1000]"));
            }
            if !(t.timeout_s.is_finite() && t.timeout_s > 0.0) {
                return Err(format!("trial {i}: timeout_s must be positive"));
            }
            for p in &t.planners {
                if p != "greedy" && p != "learned" {
                    return Err(format!(
                        "trial {i}: planners: unknown planner `{p}` (greedy or learned)"
                    ));
                }
            }
            if let Some(tol) = t.tolerance_m {
                if !(tol.is_finite() && tol > 0.0 && tol < 1.0) {
                    return Err(format!("trial {i}: tolerance_m must be in (0, 1) m"));
                }
                if !matches!(t.kind, TrialKind::Stationary | TrialKind::Floating) {
                    return Err(format!(
                        "trial {i}: tolerance_m is for stationary and floating trials \
                         (a course has one per waypoint)"
                    ));
                }
            }
            match t.kind {
                TrialKind::Stationary if t.goal_m.is_some() && t.distance_m != 0.0 => {
                    return Err(format!(
                        "trial {i}: goal_m (an absolute goal) or distance_m (a goal relative \
                         to the start), not both"
                    ));
                }
                TrialKind::Stationary
                    if t.goal_m.is_some_and(|g| !g.iter().all(|v| v.is_finite())) =>
                {
                    return Err(format!("trial {i}: goal_m must be two finite numbers"));
                }
                TrialKind::Stationary
                    if t.goal_m.is_none() && !(t.distance_m > 0.0 && t.distance_m < 2.0) =>
                {
                    return Err(format!(
                        "trial {i}: a stationary trial needs distance_m in (0, 2) m or goal_m = [x, y]"
                    ));
                }
                _ if t.kind != TrialKind::Stationary && t.goal_m.is_some() => {
                    return Err(format!("trial {i}: goal_m is for stationary trials"));
                }
                TrialKind::Course if t.waypoints.is_empty() => {
                    return Err(format!("trial {i}: a course needs waypoints"));
                }
                TrialKind::Floating if !(t.duration_s > 0.0 && t.duration_s <= t.timeout_s) => {
                    return Err(format!(
                        "trial {i}: a floating goal needs duration_s in (0, timeout_s]"
                    ));
                }
                TrialKind::Floating if t.start_m.is_none() => {
                    return Err(format!(
                        "trial {i}: a floating goal needs start_m (the ball's path starts \
                         with the trial)"
                    ));
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// One run of a trial: which trial, which repeat, which planner.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    pub trial: usize,
    pub repeat: u32,
    /// `""`: the daemon's planner.
    pub planner: String,
    pub tag: String,
    /// The seed of the repeat's start (the same for every planner).
    pub seed: u64,
}

/// Every run of the experiment in order: per trial, per repeat, per planner.
pub fn plan(exp: &ExperimentFile) -> Vec<Planned> {
    let mut out = Vec::new();
    for (i, t) in exp.trials.iter().enumerate() {
        for r in 0..t.repeats {
            let seed = exp
                .seed
                .wrapping_add(1000 * i as u64)
                .wrapping_add(u64::from(r));
            let planners: Vec<&str> = if t.planners.is_empty() {
                vec![""]
            } else {
                t.planners.iter().map(String::as_str).collect()
            };
            for p in planners {
                let mut tag = format!("{}-t{i}-r{r}", exp.name);
                if !p.is_empty() {
                    tag = format!("{tag}-{p}");
                }
                out.push(Planned {
                    trial: i,
                    repeat: r,
                    planner: p.to_string(),
                    tag,
                    seed,
                });
            }
        }
    }
    out
}

/// A heading in [-180, 180) degrees drawn from `seed` (SplitMix64).
pub fn seeded_heading_deg(seed: u64) -> f64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 360.0 - 180.0
}
