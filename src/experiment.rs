//! `brittlestar experiment FILE.toml`: a scripted series of trials run against a
//! daemon over its HTTP API only (the same calls any lab script would make):
//! stationary goals at a distance and bearing from the trial's start, waypoint
//! courses, a floating goal (the goal ball moving along a path, followed), and
//! characterization of primitives run by hand. Each trial is repeated, and with
//! `planners` run once per planner from the same seeded start (planners A/B,
//! `PUT /planner`). A trial with a start is put there first: on the simulator by
//! `POST /sim/reset` (seeded), on a rig by the operator, who answers with the
//! page's "ready" button, `POST /experiment/ready` or Enter in the terminal.
//! Its goal is tagged `<experiment>-t<trial>-r<repeat>[-<planner>]`, so its
//! recording is named after it. At the end (or at Ctrl-C/SIGTERM, which cancel
//! the goal and mark the remaining trials `not_run`) it writes the report
//! ([`report`]) into the output directory.
//!
//! It owns the experiment file format, the HTTP client calls and the trial
//! logic; it must not reach into the daemon's internals: with no `--url` it
//! starts a daemon on the simulator in-process and talks to it over loopback
//! HTTP like any other.

pub mod report;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use serde::Deserialize;
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::sim::GoalPath;
use report::opt;
pub use report::{headline, write_report};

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

    fn check(&self) -> Result<(), String> {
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

/// One row of `results.csv`.
#[derive(Debug, Clone)]
pub struct TrialResult {
    pub trial: usize,
    pub repeat: u32,
    pub kind: TrialKind,
    /// The planner the experiment chose (`""`: the daemon's own).
    pub planner: String,
    pub tag: String,
    /// `reached`, `cancelled`, `aborted:<reason>`, `superseded`, `timeout`,
    /// `missed` (floating: not within tolerance at the end), `completed`
    /// (characterize), `not_run` or `error: ...`.
    pub outcome: String,
    pub success: bool,
    pub time_s: f64,
    pub primitives: u32,
    /// Straight-line distance over the path length (1 = straight).
    pub path_efficiency: Option<f64>,
    pub final_error_m: Option<f64>,
    /// `floating`: the mean distance to the ball over the trial.
    pub mean_error_m: Option<f64>,
    pub start: [f64; 2],
    /// The heading the trial was started at (placed starts only).
    pub start_theta_deg: Option<f64>,
    /// The seed of a placed start.
    pub seed: Option<u64>,
    pub goal: Option<[f64; 2]>,
    pub path: Vec<[f64; 2]>,
    /// `characterize`: the measured displacement.
    pub displacement_m: Option<f64>,
    pub primitive: Option<String>,
    /// The learned planner's stated start (`learned_state` of the file).
    pub learned_state: String,
}

impl TrialResult {
    /// A row before the trial ran (`not_run` until it does).
    fn new(trial: usize, repeat: u32, kind: TrialKind, planner: &str, tag: &str) -> Self {
        Self {
            trial,
            repeat,
            kind,
            planner: planner.to_string(),
            tag: tag.to_string(),
            outcome: "not_run".into(),
            success: false,
            time_s: 0.0,
            primitives: 0,
            path_efficiency: None,
            final_error_m: None,
            mean_error_m: None,
            start: [0.0; 2],
            start_theta_deg: None,
            seed: None,
            goal: None,
            path: Vec::new(),
            displacement_m: None,
            primitive: None,
            learned_state: String::new(),
        }
    }
}

/// A tiny HTTP/1.1 client over TCP (one request per connection).
#[derive(Debug, Clone)]
pub struct Client {
    addr: SocketAddr,
    token: Option<String>,
}

impl Client {
    pub fn new(url: &str, token: Option<String>) -> anyhow::Result<Self> {
        let rest = url
            .strip_prefix("http://")
            .ok_or_else(|| anyhow!("--url must start with http:// (got {url})"))?;
        let host = rest.trim_end_matches('/');
        let addr = std::net::ToSocketAddrs::to_socket_addrs(host)
            .with_context(|| format!("resolving {host}"))?
            .next()
            .ok_or_else(|| anyhow!("{host} resolves to nothing"))?;
        Ok(Self { addr, token })
    }

    pub fn from_addr(addr: SocketAddr) -> Self {
        Self { addr, token: None }
    }

    pub async fn call(
        &self,
        method: &str,
        path: &str,
        body: Option<&Value>,
    ) -> anyhow::Result<(u16, Value)> {
        let mut s = tokio::time::timeout(
            Duration::from_secs(5),
            tokio::net::TcpStream::connect(self.addr),
        )
        .await
        .map_err(|_| anyhow!("connecting to {}: timed out", self.addr))??;
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        let auth = self
            .token
            .as_ref()
            .map(|t| format!("Authorization: Bearer {t}\r\n"))
            .unwrap_or_default();
        let head = format!(
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\ncontent-type: application/json\r\ncontent-length: {}\r\n{auth}\r\n",
            self.addr,
            body.len()
        );
        s.write_all(head.as_bytes()).await?;
        s.write_all(body.as_bytes()).await?;
        let mut buf = Vec::new();
        tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut buf))
            .await
            .map_err(|_| anyhow!("{method} {path}: no answer in 10 s"))??;
        parse_reply(&buf).with_context(|| format!("{method} {path}"))
    }

    async fn ok(&self, method: &str, path: &str, body: Option<&Value>) -> anyhow::Result<Value> {
        let (st, v) = self.call(method, path, body).await?;
        if !(200..300).contains(&st) {
            bail!(
                "{method} {path}: {st} {}",
                v["error"].as_str().unwrap_or("")
            );
        }
        Ok(v)
    }
}

fn parse_reply(buf: &[u8]) -> anyhow::Result<(u16, Value)> {
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| anyhow!("no HTTP header end"))?;
    let head = String::from_utf8_lossy(&buf[..split]);
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| anyhow!("no HTTP status"))?;
    let mut body = buf[split + 4..].to_vec();
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = dechunk(&body);
    }
    Ok((status, serde_json::from_slice(&body).unwrap_or(Value::Null)))
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = b.windows(2).position(|w| w == b"\r\n") {
        let n = usize::from_str_radix(String::from_utf8_lossy(&b[..eol]).trim(), 16).unwrap_or(0);
        if n == 0 || b.len() < eol + 2 + n {
            break;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + n]);
        b = b.get(eol + 2 + n + 2..).unwrap_or(&[]);
    }
    out
}

fn pose(s: &Value) -> Option<[f64; 2]> {
    Some([s["pose"]["x_m"].as_f64()?, s["pose"]["y_m"].as_f64()?])
}

/// Conservative reachability: the tank shrunk by `margin_m` (the daemon's 422
/// has the last word).
fn inside(p: [f64; 2], tank: ([f64; 2], [f64; 2]), margin_m: f64) -> bool {
    p[0] >= tank.0[0] + margin_m
        && p[0] <= tank.1[0] - margin_m
        && p[1] >= tank.0[1] + margin_m
        && p[1] <= tank.1[1] - margin_m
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

/// The operator's "ready" on a rig: the page's button and `POST /experiment/ready`
/// (through `GET /experiment`), or Enter in the terminal, whichever comes first.
pub struct Operator {
    keys: Option<tokio::sync::mpsc::Receiver<()>>,
}

impl Operator {
    /// With `terminal`, Enter on stdin counts as ready too.
    pub fn new(terminal: bool) -> Self {
        if !terminal {
            return Self { keys: None };
        }
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        // Blocking reads of stdin on a thread of their own; it ends with stdin.
        let spawned = std::thread::Builder::new()
            .name("experiment-keys".into())
            .spawn(move || {
                let mut line = String::new();
                while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
                    line.clear();
                    if tx.blocking_send(()).is_err() {
                        break;
                    }
                }
            });
        Self {
            keys: spawned.ok().map(|_| rx),
        }
    }

    async fn key(&mut self) {
        match self.keys.as_mut() {
            Some(k) => {
                if k.recv().await.is_none() {
                    self.keys = None;
                    std::future::pending::<()>().await;
                }
            }
            None => std::future::pending::<()>().await,
        }
    }

    /// Asks for the robot at `start` and waits for the operator.
    async fn wait(
        &mut self,
        client: &Client,
        exp: &str,
        tag: &str,
        start: [f64; 3],
    ) -> anyhow::Result<()> {
        while let Some(k) = self.keys.as_mut() {
            // Keys pressed before the question do not answer it.
            if k.try_recv().is_err() {
                break;
            }
        }
        client
            .ok(
                "PUT",
                "/experiment",
                Some(&json!({"waiting": true, "experiment": exp, "trial": tag})),
            )
            .await?;
        eprintln!(
            "{tag}: put the robot at ({:.3}, {:.3}) m heading {:.0} deg, then press Enter \
             here or click \"ready\" on the page (POST /experiment/ready)",
            start[0], start[1], start[2]
        );
        loop {
            tokio::select! {
                () = self.key() => {
                    client.ok("PUT", "/experiment", Some(&json!({"waiting": false}))).await?;
                    return Ok(());
                }
                () = tokio::time::sleep(Duration::from_millis(300)) => {
                    let v = client.ok("GET", "/experiment", None).await?;
                    if v["ready"] == true && v["waiting_for_ready"] == false {
                        return Ok(());
                    }
                }
            }
        }
    }
}

/// Runs the experiment against `client`; `stop` resolving interrupts it.
pub async fn run(
    exp: &ExperimentFile,
    client: &Client,
    margin_m: f64,
    operator: &mut Operator,
    stop: impl std::future::Future<Output = ()>,
) -> Vec<TrialResult> {
    let mut results = Vec::new();
    tokio::pin!(stop);
    let mut interrupted = false;
    let planned = plan(exp);
    let progress = crate::progress::bar(planned.len() as u64, "experiment");
    for p in planned {
        let t = &exp.trials[p.trial];
        let mut row = TrialResult::new(p.trial, p.repeat, t.kind, &p.planner, &p.tag);
        row.learned_state = exp.learned_state.clone();
        if interrupted {
            results.push(row);
            continue;
        }
        let trial = run_trial(exp, t, &p, client, margin_m, operator);
        tokio::select! {
            res = trial => {
                match res {
                    Ok(mut rows) => {
                        for r in &mut rows {
                            r.learned_state = exp.learned_state.clone();
                        }
                        let note = rows
                            .iter()
                            .map(|r| {
                                format!(
                                    "{} ({}): {} in {:.1} s, {} primitives",
                                    r.tag, r.planner, r.outcome, r.time_s, r.primitives
                                )
                            })
                            .collect::<Vec<_>>()
                            .join("; ");
                        progress.inc_with(1, &note);
                        results.append(&mut rows);
                    }
                    Err(e) => {
                        let mut row = row;
                        row.outcome = format!("error: {e:#}");
                        progress.inc_with(1, &format!("{}: {}", row.tag, row.outcome));
                        results.push(row);
                    }
                }
            }
            () = &mut stop => {
                interrupted = true;
                eprintln!("interrupted: stopping the robot, keeping finished trials");
                let _ = client.call("DELETE", "/goal", None).await;
                let _ = client.call("PUT", "/experiment", Some(&json!({"waiting": false}))).await;
                results.push(row);
            }
        }
    }
    progress.finish_and_clear();
    results
}

async fn wait_idle(client: &Client, within: Duration) -> anyhow::Result<Value> {
    let t0 = Instant::now();
    loop {
        let s = client.ok("GET", "/status", None).await?;
        if s["state"] == "idle" && pose(&s).is_some() && s["link"]["state"] == "up" {
            return Ok(s);
        }
        if t0.elapsed() > within {
            bail!("the daemon is not idle with a pose (state {})", s["state"]);
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Puts the robot at the trial's start (see [`StartMode::Place`]): the
/// simulator's reset, or the operator on a rig (`/sim/reset` answers 404).
/// Returns the start pose (x, y, heading in degrees).
async fn place_at_start(
    exp: &ExperimentFile,
    t: &TrialSpec,
    p: &Planned,
    client: &Client,
    operator: &mut Operator,
) -> anyhow::Result<Option<[f64; 3]>> {
    let Some(st) = t.start_m else {
        return Ok(None);
    };
    if exp.start == StartMode::Drive {
        return Ok(None);
    }
    let theta = t
        .start_theta_deg
        .unwrap_or_else(|| seeded_heading_deg(p.seed));
    let body = json!({
        "x_m": st[0], "y_m": st[1], "theta_deg": theta, "seed": p.seed,
        "goal_path": t.goal_path,
    });
    let (code, v) = client.call("POST", "/sim/reset", Some(&body)).await?;
    match code {
        200 => {
            // The tracker sees the robot at its new place within a few frames.
            let t0 = Instant::now();
            loop {
                let s = wait_idle(client, Duration::from_secs(30)).await?;
                let near = pose(&s).is_some_and(|q| (q[0] - st[0]).hypot(q[1] - st[1]) < 0.02);
                if near {
                    break;
                }
                if t0.elapsed() > Duration::from_secs(30) {
                    bail!(
                        "after POST /sim/reset the robot is not seen at its start: {}",
                        s["pose"]
                    );
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
        404 => {
            client.ok("DELETE", "/goal", None).await?;
            operator
                .wait(client, &exp.name, &p.tag, [st[0], st[1], theta])
                .await?;
        }
        _ => bail!(
            "POST /sim/reset: {code} {}",
            v["error"].as_str().unwrap_or("")
        ),
    }
    Ok(Some([st[0], st[1], theta]))
}

/// A stationary trial's request: `PUT /goal`, or with its own tolerance a
/// one-waypoint `PUT /mission` (the goal body has no tolerance; a waypoint has).
fn stationary_request(
    goal: [f64; 2],
    tolerance_m: Option<f64>,
    tag: &str,
) -> (&'static str, Value) {
    match tolerance_m {
        None => ("/goal", json!({"x_m": goal[0], "y_m": goal[1], "tag": tag})),
        Some(tol) => (
            "/mission",
            json!({
                "waypoints": [{"x_m": goal[0], "y_m": goal[1], "tolerance_m": tol}],
                "loop": false,
                "tag": tag,
            }),
        ),
    }
}

/// Sets a goal or mission; its id.
async fn start_goal(client: &Client, path: &str, body: Value) -> anyhow::Result<u64> {
    client.ok("PUT", path, Some(&body)).await?["goal_id"]
        .as_u64()
        .ok_or_else(|| anyhow!("PUT {path} gave no goal_id"))
}

async fn run_trial(
    exp: &ExperimentFile,
    t: &TrialSpec,
    p: &Planned,
    client: &Client,
    margin_m: f64,
    operator: &mut Operator,
) -> anyhow::Result<Vec<TrialResult>> {
    let placed = place_at_start(exp, t, p, client, operator).await?;
    // The planner that runs the trial, as the daemon says (the experiment's
    // choice, or the daemon's own when the trial names none).
    let planner_used = if p.planner.is_empty() {
        client.ok("GET", "/planner", None).await?["kind"]
            .as_str()
            .unwrap_or("")
            .to_string()
    } else {
        let v = client
            .ok("PUT", "/planner", Some(&json!({"kind": p.planner})))
            .await?;
        v["kind"].as_str().unwrap_or(&p.planner).to_string()
    };
    let mut s = wait_idle(client, Duration::from_secs(60)).await?;
    let tank = (
        [
            s["tank"]["min_m"][0].as_f64().unwrap_or(-0.5),
            s["tank"]["min_m"][1].as_f64().unwrap_or(-0.3),
        ],
        [
            s["tank"]["max_m"][0].as_f64().unwrap_or(0.5),
            s["tank"]["max_m"][1].as_f64().unwrap_or(0.3),
        ],
    );
    let b = t.bearing_deg.to_radians();
    let goal_from = |p: [f64; 2]| {
        let at = |b: f64| [p[0] + t.distance_m * b.cos(), p[1] + t.distance_m * b.sin()];
        [at(b), at(b + std::f64::consts::PI)]
            .into_iter()
            .find(|g| inside(*g, tank, margin_m))
    };
    let new_row = || TrialResult::new(p.trial, p.repeat, t.kind, &planner_used, &p.tag);
    if t.kind == TrialKind::Stationary && placed.is_none() {
        let here = pose(&s).ok_or_else(|| anyhow!("no pose"))?;
        // Driven to the start when a relative goal would not fit from here, or,
        // with an absolute goal, when the robot is not at the start.
        let away = match (t.goal_m, t.start_m) {
            (Some(_), Some(st)) => (here[0] - st[0]).hypot(here[1] - st[1]) > 0.02,
            (Some(_), None) => false,
            (None, _) => goal_from(here).is_none(),
        };
        if let (true, Some(st)) = (away, t.start_m) {
            // Set-up: drive to the trial's start first (not part of the trial).
            let setup = format!("{}-setup", p.tag);
            let id = start_goal(
                client,
                "/goal",
                json!({"x_m": st[0], "y_m": st[1], "tag": setup}),
            )
            .await?;
            let mut scratch = new_row();
            scratch.start = here;
            follow_goal(client, id, t.timeout_s, &mut scratch).await?;
            s = wait_idle(client, Duration::from_secs(60)).await?;
        }
    }
    let start = pose(&s).ok_or_else(|| anyhow!("no pose"))?;
    let mut row = new_row();
    row.start = start;
    if let Some(pl) = placed {
        row.start_theta_deg = Some(pl[2]);
        row.seed = Some(p.seed);
    }
    let tag = p.tag.as_str();
    match t.kind {
        TrialKind::Stationary => {
            let goal = match t.goal_m {
                Some(g) => g,
                None => goal_from(start).ok_or_else(|| {
                    anyhow!(
                        "no goal {} m from ({:.3}, {:.3}) fits the reachable area (set start_m)",
                        t.distance_m,
                        start[0],
                        start[1]
                    )
                })?,
            };
            row.goal = Some(goal);
            let (path, body) = stationary_request(goal, t.tolerance_m, tag);
            let id = start_goal(client, path, body).await?;
            follow_goal(client, id, t.timeout_s, &mut row).await?;
        }
        TrialKind::Course => {
            let wps: Vec<Value> = t
                .waypoints
                .iter()
                .map(|w| {
                    let mut v = json!({"x_m": start[0] + w.dx_m, "y_m": start[1] + w.dy_m, "dwell_s": w.dwell_s});
                    if let Some(tol) = w.tolerance_m {
                        v["tolerance_m"] = json!(tol);
                    }
                    v
                })
                .collect();
            row.goal = t
                .waypoints
                .last()
                .map(|w| [start[0] + w.dx_m, start[1] + w.dy_m]);
            let body = json!({"waypoints": wps, "loop": false, "tag": tag});
            let id = start_goal(client, "/mission", body).await?;
            follow_goal(client, id, t.timeout_s, &mut row).await?;
        }
        TrialKind::Floating => {
            let id = start_goal(
                client,
                "/goal",
                json!({"follow": "goal_marker", "tag": tag}),
            )
            .await?;
            follow_floating(client, id, t, &mut row).await?;
        }
        TrialKind::Characterize => {
            let names: Vec<String> = if t.primitives.is_empty() {
                client
                    .ok("GET", "/primitives", None)
                    .await?
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter_map(|p| p["name"].as_str().map(str::to_string))
                            .collect()
                    })
                    .unwrap_or_default()
            } else {
                t.primitives.clone()
            };
            let mut rows = Vec::new();
            for name in names {
                let s = wait_idle(client, Duration::from_secs(60)).await?;
                let before = pose(&s).ok_or_else(|| anyhow!("no pose"))?;
                let ran_before = s["primitives_run"].as_u64().unwrap_or(0);
                let t0 = Instant::now();
                client
                    .ok("POST", &format!("/primitives/{name}/run"), None)
                    .await?;
                // Done when idle again with a pose measured after it.
                let after = loop {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                    let s = client.ok("GET", "/status", None).await?;
                    let done = s["state"] == "idle"
                        && s["primitives_run"].as_u64().unwrap_or(0) > ran_before
                        && !s["last_primitive"]["measured_m"].is_null();
                    if done {
                        break s;
                    }
                    if t0.elapsed().as_secs_f64() > t.timeout_s {
                        bail!("{name} did not finish in {} s", t.timeout_s);
                    }
                };
                let end = pose(&after).unwrap_or(before);
                let mut row = row.clone();
                row.start = before;
                row.path = vec![before, end];
                row.primitive = Some(name.clone());
                row.outcome = after["last_primitive"]["outcome"]
                    .as_str()
                    .unwrap_or("?")
                    .to_string();
                row.success = row.outcome == "completed";
                row.time_s = after["last_primitive"]["duration_s"]
                    .as_f64()
                    .unwrap_or(0.0);
                row.primitives = 1;
                row.displacement_m =
                    Some(((end[0] - before[0]).powi(2) + (end[1] - before[1]).powi(2)).sqrt());
                rows.push(row);
            }
            return Ok(rows);
        }
    }
    Ok(vec![row])
}

/// Appends the robot's pose of `s` to the row's path when it moved.
fn track_pose(row: &mut TrialResult, s: &Value) {
    if let Some(p) = pose(s) {
        if row
            .path
            .last()
            .is_none_or(|l| (l[0] - p[0]).hypot(l[1] - p[1]) > 0.001)
        {
            row.path.push(p);
        }
    }
}

/// Copies a goal's result (`GET /goal`'s `result`, or `last_goal`) into the row.
fn take_result(row: &mut TrialResult, res: &Value) {
    let outcome = res["outcome"].as_str().unwrap_or("?");
    row.outcome = match res["reason"].as_str() {
        Some(reason) => format!("{outcome}:{reason}"),
        None => outcome.to_string(),
    };
    row.success = outcome == "reached";
    row.time_s = res["elapsed_s"].as_f64().unwrap_or(0.0);
    row.primitives = u32::try_from(res["primitives"].as_u64().unwrap_or(0)).unwrap_or(u32::MAX);
    row.final_error_m = res["final_distance_m"].as_f64();
}

/// The result of goal `id` in a status document, once it ended.
fn ended(s: &Value, id: u64) -> Option<Value> {
    [&s["goal_feedback"]["result"], &s["last_goal"]]
        .into_iter()
        .find(|r| r["id"] == id)
        .cloned()
}

/// Polls `GET /status` until goal `id` ends or times out.
async fn follow_goal(
    client: &Client,
    id: u64,
    timeout_s: f64,
    row: &mut TrialResult,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    row.path.push(row.start);
    loop {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let s = client.ok("GET", "/status", None).await?;
        track_pose(row, &s);
        if let Some(res) = ended(&s, id) {
            take_result(row, &res);
            break;
        }
        if t0.elapsed().as_secs_f64() > timeout_s {
            let _ = client.call("DELETE", "/goal", None).await;
            row.outcome = "timeout".into();
            row.time_s = t0.elapsed().as_secs_f64();
            break;
        }
    }
    // A reached point goal stays shown: clear it for the next trial.
    let _ = client.call("DELETE", "/goal", None).await;
    let length: f64 = row
        .path
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum();
    if let (Some(g), true) = (row.goal, length > 1e-6) {
        let straight =
            (g[0] - row.start[0]).hypot(g[1] - row.start[1]) - row.final_error_m.unwrap_or(0.0);
        row.path_efficiency = Some((straight.max(0.0) / length).min(1.0));
    }
    Ok(())
}

/// A floating goal: the robot follows the goal ball for `duration_s`; the
/// distance to it is sampled at 5 Hz. Success: within the tolerance at the end.
/// A goal that ends on its own first (lost ball, a hold that ran out) keeps
/// its result.
async fn follow_floating(
    client: &Client,
    id: u64,
    t: &TrialSpec,
    row: &mut TrialResult,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    row.path.push(row.start);
    let mut errors = Vec::new();
    let mut last = Value::Null;
    let mut early = None;
    while t0.elapsed().as_secs_f64() < t.duration_s {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let s = client.ok("GET", "/status", None).await?;
        track_pose(row, &s);
        if let Some(res) = ended(&s, id) {
            early = Some(res);
            break;
        }
        if s["goal_feedback"]["id"] == id {
            if let Some(d) = s["goal_feedback"]["distance_m"].as_f64() {
                errors.push(d);
            }
            last = s["goal_feedback"].clone();
        }
    }
    let _ = client.call("DELETE", "/goal", None).await;
    let elapsed = t0.elapsed().as_secs_f64();
    row.mean_error_m =
        (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64);
    row.goal = t.goal_path.as_ref().map(|g| {
        let v = g.goal_at(elapsed);
        [v.x, v.y]
    });
    if let Some(res) = early {
        take_result(row, &res);
        return Ok(());
    }
    let tolerance = t
        .tolerance_m
        .or_else(|| last["tolerance_m"].as_f64())
        .unwrap_or(0.03);
    row.final_error_m = errors.last().copied();
    row.success = row.final_error_m.is_some_and(|d| d <= tolerance);
    row.outcome = if row.success { "reached" } else { "missed" }.into();
    row.time_s = elapsed;
    row.primitives = u32::try_from(last["primitives"].as_u64().unwrap_or(0)).unwrap_or(u32::MAX);
    Ok(())
}

/// The `experiment` subcommand's arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment file (see docs/experiments.md).
    pub file: PathBuf,
    /// Check the file (and its learned_state file against --config's primitive
    /// library) without running anything: exit 0 when it would run, 2 when not.
    #[arg(long)]
    pub validate: bool,
    /// A running daemon (http://HOST:PORT); without it, a daemon on the simulator
    /// is started in-process from --config.
    #[arg(long)]
    pub url: Option<String>,
    /// The bearer token of a daemon that has one.
    #[arg(long)]
    pub token: Option<String>,
    /// The config of the in-process simulator daemon (and the planner's tank
    /// margin for choosing goals).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// Output directory (default experiments/<name>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overrides the file's learned_state: fresh, daemon (the daemon's own
    /// estimate; needed with --url unless the experiment sets no goals) or a file.
    #[arg(long)]
    pub learned_state: Option<String>,
}

/// The exit status of a finished experiment: 0 when every trial that ran ran
/// (whatever its outcome), 1 when one ended in an error (the report says which).
pub fn exit_code(results: &[TrialResult]) -> u8 {
    u8::from(results.iter().any(|r| r.outcome.starts_with("error")))
}

/// The in-process simulator daemon's config for `exp` (no `--url`): its
/// recordings in `OUT/recordings/` with rotation off for the experiment (that
/// folder holds only this experiment's runs, so `keep_runs` and `max_total_mib`
/// never drop one of them), and the learned estimate in
/// `OUT/learned-state.json`, started as the file states: removed for `fresh`,
/// copied from the named file (which is never written), the config's own for
/// `daemon`.
pub fn sim_daemon_config(
    mut config: crate::config::Config,
    exp: &ExperimentFile,
    exp_file: &Path,
    out: &Path,
) -> anyhow::Result<crate::config::Config> {
    config.recorder.dir = out.join("recordings");
    config.recorder.keep_runs = 0;
    config.recorder.max_total_mib = 0;
    let state = out.join(LEARNED_STATE_FILE);
    match exp.learned_start(exp_file) {
        LearnedStart::Daemon => {}
        LearnedStart::Fresh => {
            match std::fs::remove_file(&state) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => bail!("removing the last run's {}: {e}", state.display()),
            }
            config.planner.learned_state_file = Some(absolute(&state)?);
        }
        LearnedStart::File(f) => {
            if config.planner.kind != crate::planner::PlannerKind::Learned {
                bail!(
                    "learned_state = {:?}: the daemon loads an estimate only with \
                     [planner] kind = \"learned\" in {}",
                    exp.learned_state,
                    config.file.display()
                );
            }
            std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
            std::fs::copy(&f, &state).with_context(|| {
                format!(
                    "learned_state: copying {} to {}",
                    f.display(),
                    state.display()
                )
            })?;
            config.planner.learned_state_file = Some(absolute(&state)?);
        }
    }
    Ok(config)
}

fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    if p.is_absolute() {
        return Ok(p.to_path_buf());
    }
    Ok(std::env::current_dir()?.join(p))
}

/// Runs `exp` on a simulator daemon started here from `config` (made with
/// [`sim_daemon_config`]) and talked to over loopback HTTP.
pub async fn run_sim(
    exp: &ExperimentFile,
    config: crate::config::Config,
    operator: &mut Operator,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<Vec<TrialResult>> {
    crate::config::load_checked(&config).map_err(|e| anyhow!("{e}"))?;
    let margin = config.planner.tank_margin_m;
    let daemon = crate::daemon::start(config, "127.0.0.1:0".parse()?).await?;
    let client = Client::from_addr(daemon.addr());
    eprintln!("simulator daemon on http://{}", daemon.addr());
    let results = run(exp, &client, margin, operator, stop).await;
    let _ = daemon.wait(async {}).await;
    Ok(results)
}

/// `--validate`: what the experiment would run, or why it cannot.
pub fn validate(args: &ExperimentArgs) -> anyhow::Result<String> {
    let mut exp = ExperimentFile::load(&args.file)?;
    if let Some(l) = &args.learned_state {
        exp.learned_state = l.clone();
        exp.check().map_err(|e| anyhow!("--learned-state: {e}"))?;
    }
    check_learned_start(&exp, args)?;
    let runs = plan(&exp).len();
    Ok(format!(
        "{}: ok (trials {}, runs {runs}, learned_state {})",
        args.file.display(),
        exp.trials.len(),
        exp.learned_state
    ))
}

/// The stated learned start can be honoured: a file exists and fits the
/// config's library; against `--url` only `daemon` (a running daemon's
/// estimate cannot be set over HTTP) unless the experiment sets no goals.
fn check_learned_start(exp: &ExperimentFile, args: &ExperimentArgs) -> anyhow::Result<()> {
    let start = exp.learned_start(&args.file);
    if args.url.is_some() && exp.uses_planner() && start != LearnedStart::Daemon {
        bail!(
            "learned_state = {:?}: a running daemon's learned estimate cannot be set over \
             HTTP. Run without --url (the simulator daemon started here starts from it), \
             start the daemon with [planner] learned_state_file set to that state, or pass \
             --learned-state daemon to run on the daemon's own estimate (results.csv says so)",
            exp.learned_state
        );
    }
    if let LearnedStart::File(f) = &start {
        let config = crate::config::Config::load(&args.config).map_err(|e| anyhow!("{e}"))?;
        let lib = crate::config::load_checked(&config).map_err(|e| anyhow!("{e}"))?;
        crate::planner::LearnedModel::load(f, &lib.nominal_models(), &config.planner.learned)
            .map_err(|e| anyhow!("learned_state {}: {e}", f.display()))?;
    }
    Ok(())
}

/// Runs the subcommand; `stop` interrupts (Ctrl-C/SIGTERM). An unreachable
/// `--url` is an error before any trial (no report is written).
pub async fn main(
    args: ExperimentArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<Vec<TrialResult>> {
    use std::io::IsTerminal as _;
    if args.validate {
        println!("{}", validate(&args)?);
        return Ok(Vec::new());
    }
    let mut exp = ExperimentFile::load(&args.file)?;
    if let Some(l) = &args.learned_state {
        exp.learned_state = l.clone();
        exp.check().map_err(|e| anyhow!("--learned-state: {e}"))?;
    }
    check_learned_start(&exp, &args)?;
    let config = crate::config::Config::load(&args.config).map_err(|e| anyhow!("{e}"))?;
    let margin = config.planner.tank_margin_m;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("experiments").join(&exp.name));
    let mut operator = Operator::new(std::io::stdin().is_terminal());
    let runs = plan(&exp).len();
    let results = match &args.url {
        Some(url) => {
            let client = Client::new(url, args.token.clone())?;
            client
                .ok("GET", "/status", None)
                .await
                .with_context(|| format!("cannot reach the daemon at {url}"))?;
            eprintln!(
                "{}: {runs} runs against {url}; its own [recorder] keep_runs must be at \
                 least {runs} to keep every recording",
                exp.name
            );
            run(&exp, &client, margin, &mut operator, stop).await
        }
        None => {
            let config = sim_daemon_config(config, &exp, &args.file, &out)?;
            run_sim(&exp, config, &mut operator, stop).await?
        }
    };
    write_report(&exp, &args.file, &results, &out)?;
    let (ok, n, t, p) = headline(&results);
    println!(
        "{}: success {ok}/{n}, median time {} s, median primitives {}; report in {}",
        exp.name,
        opt(t, 1),
        opt(p, 0),
        out.display()
    );
    for name in report::planners(&results).iter().filter(|n| !n.is_empty()) {
        let (ok, n, t, p) = report::headline_of(&results, name);
        println!(
            "  {name}: success {ok}/{n}, median time {} s, median primitives {}",
            opt(t, 1),
            opt(p, 0)
        );
    }
    let errors = results
        .iter()
        .filter(|r| r.outcome.starts_with("error"))
        .count();
    if errors > 0 {
        eprintln!(
            "{}: {errors} of {} runs ended in an error",
            exp.name,
            results.len()
        );
    }
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_experiments_parse() {
        for f in [
            "fig5-stationary",
            "fig4b-characterize",
            "course",
            "floating-goal",
            "planner-ab",
        ] {
            let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("experiments/{f}.toml"));
            ExperimentFile::load(&p).unwrap_or_else(|e| panic!("{e:#}"));
        }
    }

    #[test]
    fn bad_files_name_the_problem() {
        let bad = |t: &str| {
            toml::from_str::<ExperimentFile>(t)
                .map_err(|e| e.to_string())
                .and_then(|f| f.check())
        };
        assert!(bad("name = \"x\"\n[[trial]]\nkind = \"stationary\"\n")
            .unwrap_err()
            .contains("distance_m"));
        assert!(bad("name = \"a b\"\n[[trial]]\nkind = \"course\"\n")
            .unwrap_err()
            .contains("name"));
        assert!(bad("name = \"x\"\n[[trial]]\nkind = \"jump\"\n").is_err());
        assert!(bad("name = \"x\"\nfoo = 1\n[[trial]]\nkind = \"characterize\"\n").is_err());
        assert!(bad(
            "name = \"x\"\n[[trial]]\nkind = \"stationary\"\ndistance_m = 0.4\nplanners = [\"oracle\"]\n"
        )
        .unwrap_err()
        .contains("oracle"));
        assert!(
            bad("name = \"x\"\n[[trial]]\nkind = \"floating\"\nduration_s = 10\n")
                .unwrap_err()
                .contains("start_m")
        );
        assert!(
            bad("name = \"x\"\n[[trial]]\nkind = \"floating\"\nstart_m = [0, 0]\n")
                .unwrap_err()
                .contains("duration_s")
        );
    }

    #[test]
    fn absolute_goals_tolerances_and_learned_states_are_checked() {
        let parse = |t: &str| {
            toml::from_str::<ExperimentFile>(t)
                .map_err(|e| e.to_string())
                .and_then(|f| f.check().map(|()| f))
        };
        let f = parse(
            "name = \"x\"\n[[trial]]\nkind = \"stationary\"\ngoal_m = [0.2, 0.05]\ntolerance_m = 0.05\n",
        )
        .unwrap();
        assert_eq!(f.trials[0].goal_m, Some([0.2, 0.05]));
        assert_eq!(f.learned_state, "fresh", "the default start is the prior");
        assert_eq!(f.learned_start(Path::new("e/x.toml")), LearnedStart::Fresh);
        assert!(parse(
            "name = \"x\"\n[[trial]]\nkind = \"stationary\"\ngoal_m = [0.2, 0.0]\ndistance_m = 0.4\n"
        )
        .unwrap_err()
        .contains("not both"));
        assert!(parse(
            "name = \"x\"\n[[trial]]\nkind = \"course\"\ntolerance_m = 0.05\nwaypoints = [{ dx_m = 0.1, dy_m = 0.0 }]\n"
        )
        .unwrap_err()
        .contains("per waypoint"));
        assert!(parse("name = \"x\"\n[[trial]]\nkind = \"floating\"\nstart_m = [0, 0]\nduration_s = 5\ngoal_m = [0, 0]\n")
            .unwrap_err()
            .contains("goal_m is for stationary"));
        assert!(
            parse("name = \"x\"\nlearned_state = \"\"\n[[trial]]\nkind = \"characterize\"\n")
                .unwrap_err()
                .contains("learned_state")
        );
        let f = parse(
            "name = \"x\"\nlearned_state = \"state/l.json\"\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        assert_eq!(
            f.learned_start(Path::new("exps/x.toml")),
            LearnedStart::File(PathBuf::from("exps/state/l.json"))
        );
        assert!(!f.uses_planner());
    }

    #[test]
    fn a_stationary_tolerance_goes_as_a_one_waypoint_mission() {
        let (path, body) = stationary_request([0.2, 0.1], None, "t");
        assert_eq!(path, "/goal");
        assert_eq!(body, json!({"x_m": 0.2, "y_m": 0.1, "tag": "t"}));
        let (path, body) = stationary_request([0.2, 0.1], Some(0.05), "t");
        assert_eq!(path, "/mission");
        assert_eq!(body["waypoints"][0]["tolerance_m"], 0.05);
        assert_eq!(body["waypoints"][0]["x_m"], 0.2);
        assert_eq!(body["loop"], false);
    }

    #[test]
    fn an_errored_trial_makes_the_exit_code_non_zero() {
        let mut a = TrialResult::new(0, 0, TrialKind::Stationary, "greedy", "a");
        a.outcome = "aborted:stall".into();
        let mut b = a.clone();
        assert_eq!(exit_code(&[a.clone(), b.clone()]), 0);
        b.outcome = "error: GET /status: connection refused".into();
        assert_eq!(exit_code(&[a, b]), 1);
        assert_eq!(exit_code(&[]), 0);
    }

    #[test]
    fn the_sim_daemon_keeps_every_recording_and_starts_from_the_stated_state() {
        let dir = std::env::temp_dir().join(format!("bs-exp-cfg-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut config = crate::config::Config::load(&root.join("config/sim.toml")).unwrap();
        config.recorder.keep_runs = 3;
        config.recorder.max_total_mib = 10;
        let out = dir.join("out");
        std::fs::create_dir_all(&out).unwrap();
        let last = out.join(LEARNED_STATE_FILE);
        std::fs::write(&last, "{}").unwrap();
        let file = dir.join("e.toml");
        let fresh: ExperimentFile =
            toml::from_str("name = \"e\"\n[[trial]]\nkind = \"characterize\"\n").unwrap();
        let c = sim_daemon_config(config.clone(), &fresh, &file, &out).unwrap();
        assert_eq!(c.recorder.dir, out.join("recordings"));
        assert_eq!((c.recorder.keep_runs, c.recorder.max_total_mib), (0, 0));
        assert!(!last.exists(), "fresh: the last run's estimate is gone");
        assert_eq!(
            c.planner.learned_state_file.as_deref(),
            Some(last.as_path())
        );
        // A named file is copied, so the daemon's saves never change it.
        std::fs::write(dir.join("saved.json"), "{\"saved\": 1}").unwrap();
        let named: ExperimentFile = toml::from_str(
            "name = \"e\"\nlearned_state = \"saved.json\"\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        let c = sim_daemon_config(config.clone(), &named, &file, &out).unwrap();
        assert_eq!(std::fs::read_to_string(&last).unwrap(), "{\"saved\": 1}");
        assert_eq!(
            c.planner.learned_state_file.as_deref(),
            Some(last.as_path())
        );
        let mut greedy = config.clone();
        greedy.planner.kind = crate::planner::PlannerKind::Greedy;
        let e = sim_daemon_config(greedy, &named, &file, &out).unwrap_err();
        assert!(e.to_string().contains("kind = \"learned\""), "{e}");
        let missing: ExperimentFile = toml::from_str(
            "name = \"e\"\nlearned_state = \"nope.json\"\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        let e = sim_daemon_config(config, &missing, &file, &out).unwrap_err();
        assert!(format!("{e:#}").contains("nope.json"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn validate_checks_without_running_and_refuses_a_fresh_start_over_url() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut args = ExperimentArgs {
            file: root.join("experiments/fig5-stationary.toml"),
            validate: true,
            url: None,
            token: None,
            config: root.join("config/sim.toml"),
            out: None,
            learned_state: None,
        };
        let ok = validate(&args).unwrap();
        assert!(
            ok.contains(": ok (trials 1, runs 10, learned_state fresh)"),
            "{ok}"
        );
        args.url = Some("http://127.0.0.1:1".into());
        let e = validate(&args).unwrap_err().to_string();
        assert!(
            e.contains("cannot be set over HTTP") && e.contains("--learned-state daemon"),
            "{e}"
        );
        args.learned_state = Some("daemon".into());
        assert!(validate(&args).is_ok());
        args.learned_state = Some("no-such-state.json".into());
        args.url = None;
        let e = format!("{:#}", validate(&args).unwrap_err());
        assert!(e.contains("no-such-state.json"), "{e}");
    }

    #[test]
    fn planners_ab_share_the_seeded_start_of_each_repeat() {
        let exp: ExperimentFile = toml::from_str(
            "name = \"ab\"\nseed = 7\n[[trial]]\nkind = \"stationary\"\ndistance_m = 0.4\nrepeats = 2\nplanners = [\"greedy\", \"learned\"]\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        let p = plan(&exp);
        let tags: Vec<&str> = p.iter().map(|p| p.tag.as_str()).collect();
        assert_eq!(
            tags,
            [
                "ab-t0-r0-greedy",
                "ab-t0-r0-learned",
                "ab-t0-r1-greedy",
                "ab-t0-r1-learned",
                "ab-t1-r0"
            ]
        );
        assert_eq!(p[0].seed, p[1].seed);
        assert_eq!(p[2].seed, p[3].seed);
        assert_ne!(p[0].seed, p[2].seed);
        assert_eq!(p[4].seed, 7 + 1000);
        let h = seeded_heading_deg(p[0].seed);
        assert!((-180.0..180.0).contains(&h));
        assert_eq!(h, seeded_heading_deg(p[1].seed));
        assert_ne!(h, seeded_heading_deg(p[2].seed));
    }

    #[test]
    fn headline_counts_only_trials_run_and_splits_by_planner() {
        let mut a = TrialResult::new(0, 0, TrialKind::Stationary, "greedy", "a");
        a.outcome = "reached".into();
        a.success = true;
        a.time_s = 10.0;
        a.primitives = 4;
        let mut b = a.clone();
        b.time_s = 20.0;
        b.primitives = 6;
        b.planner = "learned".into();
        let mut c = a.clone();
        c.success = false;
        c.outcome = "aborted:stall".into();
        let d = TrialResult::new(0, 3, TrialKind::Stationary, "learned", "d");
        let all = [a, b, c, d];
        assert_eq!(headline(&all), (2, 3, Some(15.0), Some(5.0)));
        assert_eq!(report::planners(&all), ["greedy", "learned"]);
        assert_eq!(
            report::headline_of(&all, "greedy"),
            (1, 2, Some(10.0), Some(4.0))
        );
        assert_eq!(
            report::headline_of(&all, "learned"),
            (1, 1, Some(20.0), Some(6.0))
        );
    }

    #[test]
    fn the_report_writes_lower_case_kinds_and_per_planner_plots() {
        let dir = std::env::temp_dir().join(format!("bs-exp-report-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("ab.toml");
        std::fs::write(
            &file,
            "name = \"ab\"\n[[trial]]\nkind = \"stationary\"\ndistance_m = 0.4\nplanners = [\"greedy\", \"learned\"]\n",
        )
        .unwrap();
        let exp = ExperimentFile::load(&file).unwrap();
        let rows: Vec<TrialResult> = ["greedy", "learned"]
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let mut r =
                    TrialResult::new(0, 0, TrialKind::Stationary, p, &format!("ab-t0-r0-{p}"));
                r.outcome = "reached".into();
                r.success = true;
                r.time_s = 30.0 + 10.0 * k as f64;
                r.primitives = 12 + k as u32;
                r.start = [-0.2, 0.0];
                r.goal = Some([0.2, 0.0]);
                r.path = vec![[-0.2, 0.0], [0.0, 0.01 * k as f64], [0.19, 0.0]];
                r
            })
            .collect();
        let out = dir.join("out");
        write_report(&exp, &file, &rows, &out).unwrap();
        let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some(report::CSV_COLUMNS));
        let first: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(first.len(), report::CSV_COLUMNS.split(',').count());
        assert_eq!((first[2], first[3]), ("stationary", "greedy"));
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(md.contains("## Per planner"), "{md}");
        assert!(md.contains("| learned | 1/1 | 40.0 | 13 |"), "{md}");
        let svg = std::fs::read_to_string(out.join("planners.svg")).unwrap();
        assert!(
            svg.contains("success per planner") && svg.contains("learned"),
            "{svg:.300}"
        );
        let traj = std::fs::read_to_string(out.join("trajectories.svg")).unwrap();
        assert!(traj.contains("by planner"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
