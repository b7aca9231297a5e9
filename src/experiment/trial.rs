//! Running an experiment's trials against a daemon over its HTTP API: putting the
//! robot at each start (the simulator's reset, or the operator on a rig), setting
//! each goal, mission or primitive, following it to its end and filling in its
//! [`TrialResult`].
//!
//! It owns the trial logic; it must not reach into the daemon's internals (only
//! [`Client`] calls), parse the experiment file or write the report.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use serde_json::{json, Value};

use super::file::{
    plan, seeded_heading_deg, ExperimentFile, Planned, StartMode, TrialKind, TrialSpec,
};
use super::TrialResult;
use crate::api_client::Client;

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
pub(super) fn stationary_request(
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
