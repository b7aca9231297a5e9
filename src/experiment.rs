//! `brittlestar experiment FILE.toml`: a scripted series of trials run against a
//! daemon over its HTTP API only (the same calls any lab script would make):
//! stationary goals at a distance and bearing from where the robot stands,
//! waypoint courses, and characterization of primitives run by hand. Each trial
//! is repeated; its goal is tagged `<experiment>-<trial>-<repeat>`, so its
//! recording is named after it. At the end (or at Ctrl-C/SIGTERM, which cancel
//! the goal and mark the remaining trials `not_run`) it writes `results.csv`,
//! `summary.md`, `trajectories.svg` and the experiment file used into the output
//! directory.
//!
//! It owns the experiment file format, the HTTP client calls and the report; it
//! must not reach into the daemon's internals: with no `--url` it starts a daemon
//! on the simulator in-process and talks to it over loopback HTTP like any other.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use serde::Deserialize;
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// The experiment file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentFile {
    /// Names the output directory and tags every goal.
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The trials, in order.
    #[serde(rename = "trial")]
    pub trials: Vec<TrialSpec>,
}

/// One trial, run `repeats` times.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialSpec {
    pub kind: TrialKind,
    #[serde(default = "one")]
    pub repeats: u32,
    /// `stationary`: the goal's distance from the robot's position, metres.
    #[serde(default)]
    pub distance_m: f64,
    /// `stationary`: the goal's bearing in the world frame, degrees (flipped by
    /// 180 degrees when the goal would leave the reachable area).
    #[serde(default)]
    pub bearing_deg: f64,
    /// `stationary`: where to drive first (untimed, not counted) when no goal at
    /// `distance_m` from where the robot stands fits the reachable area.
    #[serde(default)]
    pub start_m: Option<[f64; 2]>,
    /// `course`: the waypoints, relative to the robot's position at the start.
    #[serde(default)]
    pub waypoints: Vec<RelWaypoint>,
    /// `characterize`: the primitives (empty: all).
    #[serde(default)]
    pub primitives: Vec<String>,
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
    Characterize,
}

impl ExperimentFile {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let f: ExperimentFile =
            toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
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
        for (i, t) in self.trials.iter().enumerate() {
            if t.repeats == 0 || t.repeats > 1000 {
                return Err(format!("trial {i}: repeats must be in [1, 1000]"));
            }
            if !(t.timeout_s.is_finite() && t.timeout_s > 0.0) {
                return Err(format!("trial {i}: timeout_s must be positive"));
            }
            match t.kind {
                TrialKind::Stationary if !(t.distance_m > 0.0 && t.distance_m < 2.0) => {
                    return Err(format!("trial {i}: distance_m must be in (0, 2) m"));
                }
                TrialKind::Course if t.waypoints.is_empty() => {
                    return Err(format!("trial {i}: a course needs waypoints"));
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
    pub tag: String,
    /// `reached`, `cancelled`, `aborted:<reason>`, `superseded`, `timeout`,
    /// `completed` (characterize), `not_run` or `error: ...`.
    pub outcome: String,
    pub success: bool,
    pub time_s: f64,
    pub primitives: u32,
    /// Straight-line distance over the path length (1 = straight).
    pub path_efficiency: Option<f64>,
    pub final_error_m: Option<f64>,
    pub start: [f64; 2],
    pub goal: Option<[f64; 2]>,
    pub path: Vec<[f64; 2]>,
    /// `characterize`: the measured displacement.
    pub displacement_m: Option<f64>,
    pub primitive: Option<String>,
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

/// The rectangle the planner can reach, from a 422's wording is not needed: the
/// status gives the tank; the margin is the daemon's. Conservative: the tank
/// shrunk by `margin_m`.
fn inside(p: [f64; 2], tank: ([f64; 2], [f64; 2]), margin_m: f64) -> bool {
    p[0] >= tank.0[0] + margin_m
        && p[0] <= tank.1[0] - margin_m
        && p[1] >= tank.0[1] + margin_m
        && p[1] <= tank.1[1] - margin_m
}

/// Runs the experiment against `client`; `stop` resolving interrupts it.
pub async fn run(
    exp: &ExperimentFile,
    client: &Client,
    margin_m: f64,
    stop: impl std::future::Future<Output = ()>,
) -> Vec<TrialResult> {
    let mut results = Vec::new();
    let mut plan = Vec::new();
    for (i, t) in exp.trials.iter().enumerate() {
        for r in 0..t.repeats {
            plan.push((i, r));
        }
    }
    tokio::pin!(stop);
    let mut interrupted = false;
    for (i, r) in plan {
        let t = &exp.trials[i];
        let tag = format!("{}-t{i}-r{r}", exp.name);
        if interrupted {
            results.push(not_run(i, r, t.kind, tag));
            continue;
        }
        let trial = run_trial(exp, t, i, r, &tag, client, margin_m);
        tokio::select! {
            res = trial => {
                match res {
                    Ok(mut rows) => {
                        for row in &rows {
                            eprintln!(
                                "{}: {} in {:.1} s, {} primitives",
                                row.tag, row.outcome, row.time_s, row.primitives
                            );
                        }
                        results.append(&mut rows);
                    }
                    Err(e) => {
                        let mut row = not_run(i, r, t.kind, tag);
                        row.outcome = format!("error: {e:#}");
                        eprintln!("{}: {}", row.tag, row.outcome);
                        results.push(row);
                    }
                }
            }
            () = &mut stop => {
                interrupted = true;
                eprintln!("interrupted: stopping the robot, keeping finished trials");
                let _ = client.call("DELETE", "/goal", None).await;
                results.push(not_run(i, r, t.kind, tag));
            }
        }
    }
    results
}

fn not_run(trial: usize, repeat: u32, kind: TrialKind, tag: String) -> TrialResult {
    TrialResult {
        trial,
        repeat,
        kind,
        tag,
        outcome: "not_run".into(),
        success: false,
        time_s: 0.0,
        primitives: 0,
        path_efficiency: None,
        final_error_m: None,
        start: [0.0; 2],
        goal: None,
        path: Vec::new(),
        displacement_m: None,
        primitive: None,
    }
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

async fn run_trial(
    exp: &ExperimentFile,
    t: &TrialSpec,
    i: usize,
    r: u32,
    tag: &str,
    client: &Client,
    margin_m: f64,
) -> anyhow::Result<Vec<TrialResult>> {
    let _ = exp;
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
    if t.kind == TrialKind::Stationary {
        let here = pose(&s).ok_or_else(|| anyhow!("no pose"))?;
        if let (None, Some(st)) = (goal_from(here), t.start_m) {
            // Set-up: drive to the trial's start first (not part of the trial).
            let setup = format!("{tag}-setup");
            let id = client
                .ok(
                    "PUT",
                    "/goal",
                    Some(&json!({"x_m": st[0], "y_m": st[1], "tag": setup})),
                )
                .await?["goal_id"]
                .as_u64()
                .ok_or_else(|| anyhow!("PUT /goal gave no goal_id"))?;
            let mut scratch = not_run(i, r, t.kind, setup);
            scratch.start = here;
            follow_goal(client, id, t.timeout_s, &mut scratch).await?;
            s = wait_idle(client, Duration::from_secs(60)).await?;
        }
    }
    let start = pose(&s).ok_or_else(|| anyhow!("no pose"))?;
    let mut row = not_run(i, r, t.kind, tag.to_string());
    row.start = start;
    match t.kind {
        TrialKind::Stationary => {
            let Some(goal) = goal_from(start) else {
                bail!(
                    "no goal {} m from ({:.3}, {:.3}) fits the reachable area (set start_m)",
                    t.distance_m,
                    start[0],
                    start[1]
                );
            };
            row.goal = Some(goal);
            let id = client
                .ok(
                    "PUT",
                    "/goal",
                    Some(&json!({"x_m": goal[0], "y_m": goal[1], "tag": tag})),
                )
                .await?["goal_id"]
                .as_u64()
                .ok_or_else(|| anyhow!("PUT /goal gave no goal_id"))?;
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
            let last = t
                .waypoints
                .last()
                .map(|w| [start[0] + w.dx_m, start[1] + w.dy_m]);
            row.goal = last;
            let id = client
                .ok(
                    "PUT",
                    "/mission",
                    Some(&json!({"waypoints": wps, "loop": false, "tag": tag})),
                )
                .await?["goal_id"]
                .as_u64()
                .ok_or_else(|| anyhow!("PUT /mission gave no goal_id"))?;
            follow_goal(client, id, t.timeout_s, &mut row).await?;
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
                let mut row = not_run(i, r, t.kind, tag.to_string());
                row.start = before;
                row.goal = None;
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

/// Polls `GET /goal` (and the pose) until goal `id` ends or times out.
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
        if let Some(p) = pose(&s) {
            if row
                .path
                .last()
                .is_none_or(|l| (l[0] - p[0]).hypot(l[1] - p[1]) > 0.001)
            {
                row.path.push(p);
            }
        }
        let res = [&s["goal_feedback"]["result"], &s["last_goal"]]
            .into_iter()
            .find(|r| r["id"] == id)
            .cloned();
        if let Some(res) = res {
            let outcome = res["outcome"].as_str().unwrap_or("?");
            row.outcome = match res["reason"].as_str() {
                Some(reason) => format!("{outcome}:{reason}"),
                None => outcome.to_string(),
            };
            row.success = outcome == "reached";
            row.time_s = res["elapsed_s"].as_f64().unwrap_or(0.0);
            row.primitives =
                u32::try_from(res["primitives"].as_u64().unwrap_or(0)).unwrap_or(u32::MAX);
            row.final_error_m = res["final_distance_m"].as_f64();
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

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

fn opt(v: Option<f64>, d: usize) -> String {
    v.map(|x| format!("{x:.d$}")).unwrap_or_default()
}

/// The headline figures: (successes, trials run, median time of successes,
/// median primitives of successes).
pub fn headline(results: &[TrialResult]) -> (usize, usize, Option<f64>, Option<f64>) {
    let run: Vec<_> = results.iter().filter(|r| r.outcome != "not_run").collect();
    let ok: Vec<_> = run.iter().filter(|r| r.success).collect();
    (
        ok.len(),
        run.len(),
        median(ok.iter().map(|r| r.time_s).collect()),
        median(ok.iter().map(|r| f64::from(r.primitives)).collect()),
    )
}

/// Writes `results.csv`, `summary.md`, `trajectories.svg` and the experiment file.
pub fn write_report(
    exp: &ExperimentFile,
    file: &Path,
    results: &[TrialResult],
    out: &Path,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    let mut csv = String::from(
        "trial,repeat,kind,tag,outcome,success,time_s,primitives,path_efficiency,final_error_m,start_x_m,start_y_m,goal_x_m,goal_y_m,primitive,displacement_m\n",
    );
    for r in results {
        csv.push_str(&format!(
            "{},{},{:?},{},{},{},{:.3},{},{},{},{:.4},{:.4},{},{},{},{}\n",
            r.trial,
            r.repeat,
            r.kind,
            r.tag,
            r.outcome.replace(',', ";"),
            r.success,
            r.time_s,
            r.primitives,
            opt(r.path_efficiency, 3),
            opt(r.final_error_m, 4),
            r.start[0],
            r.start[1],
            opt(r.goal.map(|g| g[0]), 4),
            opt(r.goal.map(|g| g[1]), 4),
            r.primitive.clone().unwrap_or_default(),
            opt(r.displacement_m, 4),
        ));
    }
    std::fs::write(out.join("results.csv"), csv)?;
    std::fs::copy(file, out.join("experiment.toml"))?;
    plot_trajectories(results, &out.join("trajectories.svg"))?;
    let (ok, n, t, p) = headline(results);
    let not_run = results.iter().filter(|r| r.outcome == "not_run").count();
    let mut md = format!(
        "# Experiment `{}`\n\n{}\n\n| | |\n|---|---|\n| trials run | {n} (not run: {not_run}) |\n| success | {ok}/{n} ({:.0} %) |\n| median time (successes) | {} s |\n| median primitives (successes) | {} |\n| median path efficiency | {} |\n| median final error | {} m |\n\n![trajectories](trajectories.svg)\n\n## Trials\n\n| tag | outcome | time (s) | primitives | path eff. | final error (m) |\n|---|---|---|---|---|---|\n",
        exp.name,
        exp.description,
        if n > 0 { 100.0 * ok as f64 / n as f64 } else { 0.0 },
        opt(t, 1),
        opt(p, 0),
        opt(median(results.iter().filter_map(|r| r.path_efficiency).collect()), 2),
        opt(median(results.iter().filter_map(|r| r.final_error_m).collect()), 3),
    );
    for r in results {
        md.push_str(&format!(
            "| {} | {} | {:.1} | {} | {} | {} |\n",
            r.tag,
            r.outcome,
            r.time_s,
            r.primitives,
            opt(r.path_efficiency, 2),
            opt(r.final_error_m, 3)
        ));
    }
    let chars: Vec<_> = results
        .iter()
        .filter(|r| r.displacement_m.is_some())
        .collect();
    if !chars.is_empty() {
        md.push_str("\n## Characterization\n\n| primitive | runs | median displacement (m) |\n|---|---|---|\n");
        let mut names: Vec<&str> = chars
            .iter()
            .filter_map(|r| r.primitive.as_deref())
            .collect();
        names.sort_unstable();
        names.dedup();
        for n in names {
            let d: Vec<f64> = chars
                .iter()
                .filter(|r| r.primitive.as_deref() == Some(n))
                .filter_map(|r| r.displacement_m)
                .collect();
            md.push_str(&format!("| {n} | {} | {} |\n", d.len(), opt(median(d), 4)));
        }
    }
    md.push_str(
        "\nThe experiment file used is `experiment.toml`; one row per trial in `results.csv`.\n",
    );
    std::fs::write(out.join("summary.md"), md)?;
    Ok(())
}

fn plot_trajectories(results: &[TrialResult], path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    crate::report::register_font().map_err(|e| anyhow!("plot: {e}"))?;
    let pts: Vec<[f64; 2]> = results
        .iter()
        .flat_map(|r| r.path.iter().copied().chain(r.goal))
        .collect();
    let (mut lo, mut hi) = ([-0.1, -0.1], [0.1, 0.1]);
    for p in &pts {
        for k in 0..2 {
            lo[k] = f64::min(lo[k], p[k] - 0.03);
            hi[k] = f64::max(hi[k], p[k] + 0.03);
        }
    }
    let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot: {e}");
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("trajectories (world frame, m)", (crate::report::FAMILY, 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(lo[0]..hi[0], lo[1]..hi[1])
        .map_err(|e| err(&e))?;
    chart.configure_mesh().draw().map_err(|e| err(&e))?;
    for (k, r) in results.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(
                r.path.iter().map(|p| (p[0], p[1])),
                colour.stroke_width(2),
            ))
            .map_err(|e| err(&e))?;
        if let Some(g) = r.goal {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[0], g[1]),
                    6,
                    colour.stroke_width(2),
                )))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The `experiment` subcommand's arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment file (see docs/experiments.md).
    pub file: PathBuf,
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
}

/// Runs the subcommand; `stop` interrupts (Ctrl-C/SIGTERM).
pub async fn main(
    args: ExperimentArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<Vec<TrialResult>> {
    let exp = ExperimentFile::load(&args.file)?;
    let config = crate::config::Config::load(&args.config).map_err(|e| anyhow!("{e}"))?;
    let margin = config.planner.tank_margin_m;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("experiments").join(&exp.name));
    let results = match &args.url {
        Some(url) => {
            let client = Client::new(url, args.token.clone())?;
            run(&exp, &client, margin, stop).await
        }
        None => {
            crate::config::load_checked(&config).map_err(|e| anyhow!("{e}"))?;
            let mut config = config;
            // The trials' recordings go beside the report.
            config.recorder.dir = out.join("recordings");
            let daemon = crate::daemon::start(config, "127.0.0.1:0".parse()?).await?;
            let client = Client::from_addr(daemon.addr());
            eprintln!("simulator daemon on http://{}", daemon.addr());
            let results = run(&exp, &client, margin, stop).await;
            let _ = daemon.wait(async {}).await;
            results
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
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_experiments_parse() {
        for f in ["fig5-stationary", "fig4b-characterize", "course"] {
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
    }

    #[test]
    fn headline_counts_only_trials_run() {
        let mut a = not_run(0, 0, TrialKind::Stationary, "a".into());
        a.outcome = "reached".into();
        a.success = true;
        a.time_s = 10.0;
        a.primitives = 4;
        let mut b = a.clone();
        b.time_s = 20.0;
        b.primitives = 6;
        let mut c = a.clone();
        c.success = false;
        c.outcome = "aborted:stall".into();
        let d = not_run(0, 3, TrialKind::Stationary, "d".into());
        assert_eq!(headline(&[a, b, c, d]), (2, 3, Some(15.0), Some(5.0)));
    }
}
