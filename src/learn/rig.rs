//! Rig mode of `learn-primitives` (`--url`): the same search over the same
//! [`GaitSpace`] ([`crate::optim::minimize`], CMA-ES against random search and
//! the one-factor sweep of `time_scale`), each candidate scored by a running
//! daemon: sent as a trial library to `POST /trial`, validated there by the
//! daemon's loader and safety validation (a refusal is an infeasible candidate
//! with the daemon's reason), played back to back through its pilot core,
//! executor and safety supervisor, and measured by its camera (`GET /trial`).
//! Between candidates the robot walks itself back toward the middle of the
//! tank with the daemon's own library (`PUT /goal`); the operator is asked
//! ("ready": Enter here, or the page's button) only when it cannot.
//!
//! The budget is in primitive trials (iterations played), per method. Every
//! scored candidate is appended to a state file; run again, the search replays
//! them from it (the same points, in the same order: the same trace) and goes
//! on where it stopped. An e-stop (the daemon switches everything off) ends the
//! search. It writes the learned library to `--out` and never installs it.
//!
//! It owns the client side of rig mode: the state file, the walk back, the
//! operator's "ready" and the objective from the camera's figures (the sim
//! mode's formula, [`super::objective`]). It must not decide what is safe (the
//! daemon refuses) nor move the robot other than through the daemon's API. The
//! report and its table are in [`report`].

mod report;
pub use report::render;
use report::report;
use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::{GaitSpace, LearnArgs};
use crate::config::Config;
use crate::experiment::Client;
use crate::optim::{self, Infeasible, Method, Settings};

/// A rig search method: the optimiser, its random baseline, or the sweep of
/// the one factor `time_scale` from the start point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RigMethod {
    /// The start point alone (the reference of every gain).
    Start,
    Cmaes,
    Random,
    Sweep,
}

impl RigMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            RigMethod::Start => "start",
            RigMethod::Cmaes => "cmaes",
            RigMethod::Random => "random",
            RigMethod::Sweep => "sweep",
        }
    }
}

impl std::str::FromStr for RigMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cmaes" => Ok(RigMethod::Cmaes),
            "random" => Ok(RigMethod::Random),
            "sweep" => Ok(RigMethod::Sweep),
            other => Err(format!(
                "unknown rig search method `{other}`: expected cmaes, random or sweep"
            )),
        }
    }
}

/// One candidate scored on the rig (or refused).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigEval {
    pub method: RigMethod,
    pub point: Vec<f64>,
    /// The objective (as the sim mode's: lower is faster), or why it was
    /// refused: by the local validation, by the daemon (422), or the trial
    /// failed.
    pub value: Result<f64, String>,
    /// Primitive trials it took (0 when refused before it ran).
    pub trials: usize,
    /// Mean speed over its primitives along their model's direction, cm/s.
    pub speed_cm_s: Option<f64>,
    /// Each primitive's mean displacement (cm), in the trial's order.
    pub mean_cm: Vec<f64>,
    /// The daemon's trial id.
    pub trial_id: Option<u64>,
}

/// What a state file must agree on to be resumed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SearchKey {
    pub seed: u64,
    pub trials: usize,
    pub iterations: u32,
    pub primitives: Option<Vec<String>>,
    pub methods: Vec<RigMethod>,
    pub parameters: Vec<String>,
    pub start: Vec<f64>,
}

/// The state file: the search and every candidate scored so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigState {
    pub search: SearchKey,
    pub evals: Vec<RigEval>,
}

impl RigState {
    /// The state in `file` for `key` (a new one when there is no file); a file
    /// of another search is refused.
    pub fn load_or_new(file: &Path, key: SearchKey) -> anyhow::Result<Self> {
        match std::fs::read_to_string(file) {
            Ok(text) => {
                let s: RigState = serde_json::from_str(&text)
                    .with_context(|| format!("the state file {}", file.display()))?;
                if s.search != key {
                    bail!(
                        "the state file {} is of another search ({:?}); remove it or pass \
                         another --state to start this one",
                        file.display(),
                        s.search
                    );
                }
                Ok(s)
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self {
                search: key,
                evals: Vec::new(),
            }),
            Err(e) => Err(anyhow!("the state file {}: {e}", file.display())),
        }
    }

    /// Writes the state (to a temporary file, then renamed: an interruption
    /// leaves the old state or the new one).
    pub fn save(&self, file: &Path) -> anyhow::Result<()> {
        let tmp = file.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, file).with_context(|| format!("writing {}", file.display()))
    }
}

/// One method's run on the rig.
#[derive(Clone, Debug, Serialize)]
pub struct RigRun {
    pub method: RigMethod,
    pub candidates: usize,
    pub trials: usize,
    /// Refused before any trial (locally or by the daemon).
    pub refused: usize,
    pub best_objective: Option<f64>,
    pub best_speed_cm_s: Option<f64>,
    /// Its best objective's gain over the start's (start - best, cm/s).
    pub gain: Option<f64>,
    /// Best objective so far against trials used: `(trials, best)`.
    pub curve: Vec<(usize, f64)>,
}

/// The whole rig search.
#[derive(Clone, Debug, Serialize)]
pub struct RigReport {
    pub url: String,
    pub search: SearchKey,
    pub start_objective: Option<f64>,
    pub start_speed_cm_s: Option<f64>,
    pub runs: Vec<RigRun>,
    /// CMA-ES's gain over random search's, and over the sweep's (same budget).
    pub cmaes_over_random: Option<f64>,
    pub cmaes_over_sweep: Option<f64>,
    pub best_method: Option<RigMethod>,
    pub best_point: Vec<f64>,
    pub best_speed_cm_s: Option<f64>,
    /// Candidates replayed from the state file (not run again).
    pub replayed: usize,
    /// Walks back to the middle, and times the operator was asked.
    pub walks: usize,
    pub operator_asked: usize,
    pub wall_s: f64,
}

/// How a trial on the daemon ended, for the objective.
enum Outcome {
    Scored {
        value: f64,
        speed: f64,
        mean_cm: Vec<f64>,
        trials: usize,
        id: u64,
    },
    Refused(String),
    Failed {
        why: String,
        trials: usize,
        id: Option<u64>,
    },
}

/// The client's side of the search: the daemon, the state, the counters.
struct Rig {
    client: Client,
    rt: tokio::runtime::Runtime,
    state_file: PathBuf,
    state: RigState,
    /// Replay: the scored candidates of the state file by method and point.
    done: HashMap<(RigMethod, Vec<u64>), RigEval>,
    /// Trials used per method so far (replayed ones included).
    used: HashMap<RigMethod, usize>,
    /// Set when the search must stop (e-stop, interruption, a daemon error).
    stopped: Option<String>,
    interrupted: Arc<AtomicBool>,
    keys: Option<std::sync::mpsc::Receiver<()>>,
    radius_m: f64,
    replayed: usize,
    walks: usize,
    operator_asked: usize,
    progress: crate::progress::Progress,
}

fn bits(point: &[f64]) -> Vec<u64> {
    point.iter().map(|v| v.to_bits()).collect()
}

/// The sim mode's objective of one robot's figures: `-(mean + slowest)/2` of
/// the speeds along the model's direction, plus the direction penalty.
fn objective_of(speeds: &[f64], directions_deg: &[f64]) -> f64 {
    let speed = crate::stats::mean(speeds);
    let slowest = speeds.iter().copied().fold(f64::INFINITY, f64::min);
    let excess = directions_deg
        .iter()
        .map(|d| (d.abs() - super::DIRECTION_FREE_DEG).max(0.0))
        .sum::<f64>()
        / directions_deg.len().max(1) as f64;
    super::objective(speed, slowest, excess)
}

/// The objective of a completed `GET /trial` answer, its mean speed and each
/// primitive's mean displacement; `None` when a primitive was not measured.
pub fn score_trial(view: &Value) -> Option<(f64, f64, Vec<f64>)> {
    let prims = view["primitives"].as_array()?;
    let mut speeds = Vec::new();
    let mut dirs = Vec::new();
    let mut mean_cm = Vec::new();
    for p in prims {
        speeds.push(p["speed_cm_s"].as_f64()?);
        dirs.push(p["direction_error_deg"].as_f64()?);
        mean_cm.push(p["mean_cm"].as_f64()?);
    }
    if speeds.is_empty() {
        return None;
    }
    Some((
        objective_of(&speeds, &dirs),
        crate::stats::mean(&speeds),
        mean_cm,
    ))
}

impl Rig {
    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> anyhow::Result<(u16, Value)> {
        Ok(self.rt.block_on(self.client.call(method, path, body))?)
    }

    fn ok(&self, method: &str, path: &str, body: Option<&Value>) -> anyhow::Result<Value> {
        Ok(self.rt.block_on(self.client.ok(method, path, body))?)
    }

    fn check_interrupt(&self) -> anyhow::Result<()> {
        if self.interrupted.load(Ordering::SeqCst) {
            bail!("interrupted");
        }
        Ok(())
    }

    /// The status once the robot is idle with a pose and the link up; an
    /// e-stop or fault ends the search.
    fn wait_idle(&self, within: Duration) -> anyhow::Result<Value> {
        let t0 = Instant::now();
        loop {
            self.check_interrupt()?;
            let s = self.ok("GET", "/status", None)?;
            let state = s["state"].as_str().unwrap_or("");
            if matches!(state, "estop" | "fault") {
                bail!("the daemon is in {state}: everything is off; the search stops");
            }
            let idle = matches!(state, "idle" | "reached")
                && s["primitive_running"] == false
                && s["link"]["state"] == "up"
                && s["pose"].is_object();
            if idle {
                return Ok(s);
            }
            if t0.elapsed() > within {
                bail!(
                    "the robot is not idle with a pose and the link up after {} s (state {state})",
                    within.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// The tank's middle and the robot's distance from it.
    fn off_centre(s: &Value) -> Option<([f64; 2], f64)> {
        let t = &s["tank"];
        let c = [
            (t["min_m"][0].as_f64()? + t["max_m"][0].as_f64()?) / 2.0,
            (t["min_m"][1].as_f64()? + t["max_m"][1].as_f64()?) / 2.0,
        ];
        let (x, y) = (s["pose"]["x_m"].as_f64()?, s["pose"]["y_m"].as_f64()?);
        Some((c, (x - c[0]).hypot(y - c[1])))
    }

    /// Before a candidate: the robot idle, near the middle of the tank. Farther
    /// than the radius it walks back with the daemon's library (`PUT /goal`);
    /// when that does not bring it within, the operator is asked.
    fn walk_back(&mut self) -> anyhow::Result<()> {
        let s = self.wait_idle(Duration::from_secs(60))?;
        if !s["goal"].is_null() {
            self.ok("DELETE", "/goal", None)?;
        }
        let Some((centre, d)) = Self::off_centre(&s) else {
            return self.ask_operator("the robot's pose or the tank is unknown", [0.0, 0.0]);
        };
        if d <= self.radius_m {
            return Ok(());
        }
        self.walks += 1;
        let body = json!({"x_m": centre[0], "y_m": centre[1], "tag": "learn-walk-back"});
        let (code, v) = self.call("PUT", "/goal", Some(&body))?;
        if code != 200 {
            let why = format!("PUT /goal: {code} {}", v["error"].as_str().unwrap_or(""));
            return self.ask_operator(&why, centre);
        }
        let id = v["goal_id"]
            .as_u64()
            .ok_or_else(|| anyhow!("PUT /goal gave no goal_id: {v}"))?;
        let t0 = Instant::now();
        let outcome = loop {
            self.check_interrupt()?;
            std::thread::sleep(Duration::from_millis(300));
            let g = self.ok("GET", "/goal", None)?;
            let ended = |r: &Value| (r["id"].as_u64() == Some(id)).then(|| r["outcome"].clone());
            if let Some(o) = ended(&g["active"]["result"]).or_else(|| ended(&g["last"])) {
                break o.as_str().unwrap_or("").to_string();
            }
            if t0.elapsed() > Duration::from_secs(180) {
                break "still walking after 180 s".to_string();
            }
        };
        self.ok("DELETE", "/goal", None)?;
        let s = self.wait_idle(Duration::from_secs(30))?;
        match Self::off_centre(&s) {
            Some((_, d)) if d <= self.radius_m * 1.5 => Ok(()),
            _ => self.ask_operator(&format!("the walk back ended {outcome}"), centre),
        }
    }

    /// Asks the operator to put the robot near `centre`: Enter on the terminal
    /// or the page's "ready" (`POST /experiment/ready`), whichever comes first.
    fn ask_operator(&mut self, why: &str, centre: [f64; 2]) -> anyhow::Result<()> {
        self.operator_asked += 1;
        if let Some(k) = &self.keys {
            while k.try_recv().is_ok() {}
        }
        let wait = json!({"waiting": true, "experiment": "learn-primitives", "trial": "walk-back"});
        self.ok("PUT", "/experiment", Some(&wait))?;
        eprintln!(
            "learn-primitives: the robot cannot walk back to the middle ({why}): put it near \
             ({:.3}, {:.3}) m, then press Enter here or click \"ready\" on the page",
            centre[0], centre[1]
        );
        loop {
            self.check_interrupt()?;
            if self.keys.as_ref().is_some_and(|k| k.try_recv().is_ok()) {
                self.ok("PUT", "/experiment", Some(&json!({"waiting": false})))?;
                break;
            }
            let v = self.ok("GET", "/experiment", None)?;
            if v["ready"] == true && v["waiting_for_ready"] == false {
                break;
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        self.wait_idle(Duration::from_secs(60)).map(|_| ())
    }

    /// Plays `text` on the daemon and waits for its end.
    fn run_on_rig(
        &mut self,
        text: &str,
        primitives: &Option<Vec<String>>,
        iterations: u32,
    ) -> anyhow::Result<Outcome> {
        let body = json!({"library": text, "primitives": primitives, "iterations": iterations});
        let mut tries = 0;
        let id = loop {
            self.walk_back()?;
            let (code, v) = self.call("POST", "/trial", Some(&body))?;
            match code {
                202 => {
                    break v["id"]
                        .as_u64()
                        .ok_or_else(|| anyhow!("POST /trial: no id"))?
                }
                422 => {
                    return Ok(Outcome::Refused(format!(
                        "the daemon refused it: {}",
                        v["error"].as_str().unwrap_or("")
                    )))
                }
                // The robot was busy (a primitive winding down): once more.
                409 if tries < 3 => {
                    tries += 1;
                    std::thread::sleep(Duration::from_millis(500));
                }
                _ => bail!("POST /trial: {code} {}", v["error"].as_str().unwrap_or("")),
            }
        };
        let v = loop {
            if self.interrupted.load(Ordering::SeqCst) {
                let _ = self.call("DELETE", "/trial", None);
                bail!("interrupted (trial {id} cancelled)");
            }
            std::thread::sleep(Duration::from_millis(250));
            let v = self.ok("GET", "/trial", None)?;
            if v["id"].as_u64() != Some(id) {
                bail!("GET /trial answers another trial than {id}");
            }
            if v["state"] != "running" {
                break v;
            }
        };
        let measured = v["measured"].as_u64().unwrap_or(0) as usize;
        let reason = v["reason"].as_str().unwrap_or("").to_string();
        match v["state"].as_str().unwrap_or("") {
            "completed" => match score_trial(&v) {
                Some((value, speed, mean_cm)) => Ok(Outcome::Scored {
                    value,
                    speed,
                    mean_cm,
                    trials: measured,
                    id,
                }),
                None => Ok(Outcome::Failed {
                    why: "a primitive was not measured".into(),
                    trials: measured,
                    id: Some(id),
                }),
            },
            "failed" => Ok(Outcome::Failed {
                why: format!("trial {id} failed: {reason}"),
                trials: measured,
                id: Some(id),
            }),
            "estop" => bail!(
                "the e-stop ended trial {id}: everything is off; the search stops (POST /resume, \
                 then run the same command to resume it)"
            ),
            other => bail!("trial {id} ended {other} ({reason}): the search stops"),
        }
    }

    fn record(&mut self, e: RigEval) -> anyhow::Result<()> {
        *self.used.entry(e.method).or_default() += e.trials;
        self.done.insert((e.method, bits(&e.point)), e.clone());
        self.state.evals.push(e);
        self.state.save(&self.state_file)
    }

    /// Scores `point` for `method` within `budget` trials.
    #[allow(clippy::too_many_arguments)]
    fn evaluate(
        &mut self,
        method: RigMethod,
        point: &[f64],
        budget: usize,
        space: &GaitSpace,
        config: &Config,
        primitives: &Option<Vec<String>>,
        iterations: u32,
    ) -> Result<f64, Infeasible> {
        if let Some(why) = &self.stopped {
            return Err(Infeasible(format!("not run: {why}")));
        }
        if let Some(e) = self.done.get(&(method, bits(point))).cloned() {
            *self.used.entry(method).or_default() += e.trials;
            self.replayed += 1;
            self.progress.inc(e.trials as u64);
            return e.value.map_err(Infeasible);
        }
        if self.used.get(&method).copied().unwrap_or(0) >= budget {
            return Err(Infeasible("the trial budget is spent".into()));
        }
        let base = RigEval {
            method,
            point: point.to_vec(),
            value: Err(String::new()),
            trials: 0,
            speed_cm_s: None,
            mean_cm: Vec::new(),
            trial_id: None,
        };
        let c = match space.candidate(point, &config.safety) {
            Ok(c) => c,
            Err(Infeasible(why)) => {
                let e = RigEval {
                    value: Err(why.clone()),
                    ..base
                };
                self.record(e).map_err(|e| self.stop(e))?;
                return Err(Infeasible(why));
            }
        };
        let n = primitives
            .as_ref()
            .map_or(c.library.primitives.len(), Vec::len);
        let cost = n * iterations as usize;
        let used = self.used.get(&method).copied().unwrap_or(0);
        if used + cost > budget {
            return Err(Infeasible("the trial budget is spent".into()));
        }
        let e = match self.run_on_rig(&c.text, primitives, iterations) {
            Ok(Outcome::Scored {
                value,
                speed,
                mean_cm,
                trials,
                id,
            }) => RigEval {
                value: Ok(value),
                trials,
                speed_cm_s: Some(speed),
                mean_cm,
                trial_id: Some(id),
                ..base
            },
            Ok(Outcome::Refused(why)) => RigEval {
                value: Err(why),
                ..base
            },
            Ok(Outcome::Failed { why, trials, id }) => RigEval {
                value: Err(why),
                trials,
                trial_id: id,
                ..base
            },
            Err(e) => return Err(self.stop(e)),
        };
        self.progress.inc(e.trials as u64);
        if let Ok(v) = e.value {
            self.progress
                .set_message(format!("{}: {:.3} cm/s", method.as_str(), -v));
        }
        let value = e.value.clone();
        self.record(e).map_err(|e| self.stop(e))?;
        value.map_err(Infeasible)
    }

    fn stop(&mut self, e: anyhow::Error) -> Infeasible {
        let why = format!("{e:#}");
        self.stopped.get_or_insert(why.clone());
        Infeasible(format!("not run: {why}"))
    }
}

/// The sweep's points: the start with `time_scale` at `n` values from its
/// largest to its smallest.
fn sweep_points(space: &GaitSpace, n: usize) -> anyhow::Result<Vec<Vec<f64>>> {
    let params = space.space().params();
    let i = params
        .iter()
        .position(|p| p.name == "time_scale")
        .ok_or_else(|| anyhow!("the sweep needs a `time_scale` parameter in the space"))?;
    let (lo, hi) = (params[i].lo, params[i].hi);
    Ok((0..n)
        .map(|k| {
            let mut p = space.start().to_vec();
            let f = if n > 1 {
                k as f64 / (n - 1) as f64
            } else {
                0.0
            };
            p[i] = hi - f * (hi - lo);
            p
        })
        .collect())
}

/// `learn-primitives --url`: see the module documentation.
pub fn cli(args: &LearnArgs, url: &str) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let config = Config::load(&args.config)?;
    let space = GaitSpace::load(&args.space)?;
    if args.trials == 0 || args.iterations == 0 {
        bail!("--trials and --iterations must be at least 1");
    }
    let token = args
        .token
        .clone()
        .or_else(|| std::env::var(crate::http::TOKEN_ENV).ok());
    let client = Client::new(url, token)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        rt.spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                flag.store(true, Ordering::SeqCst);
            }
        });
    }
    let methods: Vec<RigMethod> = if args.rig_method.is_empty() {
        vec![RigMethod::Cmaes, RigMethod::Random, RigMethod::Sweep]
    } else {
        args.rig_method.clone()
    };
    let primitives = (!args.trial_primitives.is_empty()).then(|| args.trial_primitives.clone());
    let key = SearchKey {
        seed: args.seed,
        trials: args.trials,
        iterations: args.iterations,
        primitives: primitives.clone(),
        methods: methods.clone(),
        parameters: space.parameter_names(),
        start: space.start().to_vec(),
    };
    let state = RigState::load_or_new(&args.state, key.clone())?;
    let done = state
        .evals
        .iter()
        .map(|e| ((e.method, bits(&e.point)), e.clone()))
        .collect();
    let keys = std::io::stdin().is_terminal().then(|| {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
                line.clear();
                if tx.send(()).is_err() {
                    break;
                }
            }
        });
        rx
    });
    let start = space
        .candidate(space.start(), &config.safety)
        .map_err(|e| anyhow!("the space's start point is refused: {}", e.0))?;
    let per_candidate = primitives
        .as_ref()
        .map_or(start.library.primitives.len(), Vec::len)
        .max(1)
        * args.iterations as usize;
    let total = args.trials * methods.len() + per_candidate;
    let rig = Rig {
        client,
        rt,
        state_file: args.state.clone(),
        state,
        done,
        used: HashMap::new(),
        stopped: None,
        interrupted,
        keys,
        radius_m: args.centre_radius_m,
        replayed: 0,
        walks: 0,
        operator_asked: 0,
        progress: crate::progress::bar(total as u64, "learn on the rig (trials)"),
    };
    let rig = Mutex::new(rig);
    let eval = |method: RigMethod, point: &[f64], budget: usize| -> Result<f64, Infeasible> {
        let mut r = rig
            .lock()
            .map_err(|_| Infeasible("a poisoned lock".into()))?;
        r.evaluate(
            method,
            point,
            budget,
            &space,
            &config,
            &primitives,
            args.iterations,
        )
    };
    // The start point, the reference of every gain (its trials beside the
    // methods' budgets).
    let start_value = eval(RigMethod::Start, space.start(), usize::MAX).ok();
    for &method in &methods {
        let budget = args.trials;
        match method {
            RigMethod::Cmaes | RigMethod::Random => {
                let m = if method == RigMethod::Cmaes {
                    Method::Cmaes
                } else {
                    Method::Random
                };
                // The budget in trials ends it: a candidate refused before it
                // runs costs none, so allow up to three candidates per trial.
                let mut settings = Settings::new(m, budget.saturating_mul(3), args.seed);
                settings.start = Some(space.start().to_vec());
                settings.threads = 1;
                settings.step = space.search_step();
                optim::minimize(
                    space.space(),
                    &settings,
                    |p| eval(method, p, budget),
                    |_| {},
                )?;
            }
            RigMethod::Sweep => {
                for p in sweep_points(&space, (budget / per_candidate).max(2))? {
                    let _ = eval(method, &p, budget);
                }
            }
            RigMethod::Start => {}
        }
        if rig.lock().map(|r| r.stopped.is_some()).unwrap_or(true) {
            break;
        }
    }
    let rig = rig.into_inner().map_err(|_| anyhow!("a poisoned lock"))?;
    rig.progress.finish_and_clear();
    if let Some(why) = &rig.stopped {
        bail!(
            "{why}\nthe {} candidate(s) scored so far are in {}; run the same command again to \
             resume",
            rig.state.evals.len(),
            args.state.display()
        );
    }
    let report = report(&rig, url, key, start_value, &methods, t0);
    if let (Some(out), Some(method)) = (&args.out, report.best_method) {
        let best = rig
            .state
            .evals
            .iter()
            .find(|e| e.method == method && e.point == report.best_point);
        let r_m: Option<Vec<f64>> = best
            .filter(|e| primitives.is_none() && !e.mean_cm.is_empty())
            .map(|e| e.mean_cm.iter().map(|c| c / 100.0).collect());
        let header = vec![
            "A primitive library learned on a rig by `brittlestar learn-primitives --url`".to_string(),
            format!(
                "(src/learn/rig.rs, docs/learning.md) against {url}: {} of {} primitive trials per method, seed {},",
                method.as_str(),
                args.trials,
                args.seed
            ),
            format!(
                "{} back-to-back iterations per primitive per candidate, measured by the daemon's camera;",
                args.iterations
            ),
            format!(
                "best {:.3} cm/s against the start's {:.3} cm/s on that rig. Not installed: review it, then",
                report.best_speed_cm_s.unwrap_or(f64::NAN),
                report.start_speed_cm_s.unwrap_or(f64::NAN)
            ),
            "point [primitives] include at it and reload (SIGHUP) once the rig confirms it.".to_string(),
        ];
        let text = space.library_text(&report.best_point, r_m.as_deref(), &header);
        super::space::checked(&text, &config.safety)
            .map_err(|e| anyhow!("the learned library's text: {}", e.0))?;
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", render(&report));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_is_scored_with_the_sim_modes_objective() {
        let v = json!({"primitives": [
            {"speed_cm_s": 1.0, "direction_error_deg": 2.0, "mean_cm": 2.0},
            {"speed_cm_s": 2.0, "direction_error_deg": -18.0, "mean_cm": 3.0},
        ]});
        let (obj, speed, cm) = score_trial(&v).expect("scored");
        let want = -0.5 * (1.5 + 1.0) + super::super::DIRECTION_PENALTY * (10.0 / 2.0);
        assert!((obj - want).abs() < 1e-12, "{obj} {want}");
        assert_eq!((speed, cm), (1.5, vec![2.0, 3.0]));
        let unmeasured = json!({"primitives": [{"speed_cm_s": null}]});
        assert!(score_trial(&unmeasured).is_none());
    }

    #[test]
    fn a_state_file_of_another_search_is_refused() {
        let dir = std::env::temp_dir().join(format!("bs-rig-state-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("state.json");
        let key = SearchKey {
            seed: 1,
            trials: 10,
            iterations: 1,
            primitives: None,
            methods: vec![RigMethod::Cmaes],
            parameters: vec!["a".into()],
            start: vec![0.5],
        };
        let mut s = RigState::load_or_new(&file, key.clone()).unwrap();
        s.evals.push(RigEval {
            method: RigMethod::Cmaes,
            point: vec![0.25],
            value: Err("refused".into()),
            trials: 0,
            speed_cm_s: None,
            mean_cm: vec![],
            trial_id: None,
        });
        s.save(&file).unwrap();
        assert_eq!(RigState::load_or_new(&file, key.clone()).unwrap(), s);
        let other = SearchKey { seed: 2, ..key };
        let e = RigState::load_or_new(&file, other).unwrap_err().to_string();
        assert!(e.contains("another search"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
