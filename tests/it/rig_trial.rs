//! Rig mode of the primitive learner (issue 28, item 3) against the real daemon
//! on the simulator (port 0, the pty link, the camera): `POST /trial` runs a
//! valid trial library and reports what the camera measured, refuses a library
//! that breaks the duty limit with the rule and moves nothing, answers 409 during
//! a goal, and an e-stop mid-trial ends it all-off; `learn-primitives --url`
//! searches through it, is interrupted, and resumes from its state file.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::daemon_common::{http, status, temp_dir, test_config, wait_for, Reply};
use serde_json::{json, Value};

/// How long a wait for an event may last before the test fails: a hang guard,
/// not a figure (the events come in seconds; the tests check what happened, on
/// the daemon's and the robot's own record, never how fast).
const HANG: Duration = Duration::from_secs(90);

async fn post_trial(addr: std::net::SocketAddr, body: &Value) -> Reply {
    let b = body.to_string();
    http(addr, "POST", "/trial", Some(b.as_bytes()), "").await
}

/// Polls `GET /trial` until the trial is no longer running.
async fn trial_end(addr: std::net::SocketAddr, within: Duration) -> Value {
    let t0 = Instant::now();
    loop {
        let v = http(addr, "GET", "/trial", None, "").await.json();
        if v["state"] != "running" {
            return v;
        }
        assert!(t0.elapsed() < within, "the trial still runs: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn paper() -> String {
    std::fs::read_to_string("config/primitives.toml").expect("the paper's library")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trials_run_measured_refused_and_stopped_and_a_rig_search_resumes() {
    let rec = temp_dir("rig-trial");
    let cfg = test_config(&rec);
    let (daemon, addr) = crate::daemon_common::ready_daemon(cfg).await;
    let own = http(addr, "GET", "/primitives", None, "").await.json();

    // Before any trial: 404; a body that is no trial: 400.
    assert_eq!(http(addr, "GET", "/trial", None, "").await.status, 404);
    let r = http(addr, "POST", "/trial", Some(b"{\"library\":1}"), "").await;
    assert_eq!(r.status, 400, "{}", String::from_utf8_lossy(&r.body));

    // The paper's gait with every time scaled by 0.4 breaks the 70 % duty limit:
    // refused with the rule, nothing actuated.
    let before = status(addr).await["primitives_run"].as_u64().unwrap();
    let fast = brittlestar::learn::scaled_text(&paper(), 0.4);
    let r = post_trial(addr, &json!({"library": fast, "iterations": 1})).await;
    assert_eq!(r.status, 422, "{}", String::from_utf8_lossy(&r.body));
    let why = r.json()["error"].as_str().unwrap().to_string();
    assert!(why.contains("max_duty_percent"), "{why}");
    // `GET /trial` is answered by the mission actor, after anything the refused
    // request could have queued for it; a trial it had started would have
    // launched in that same turn, and the status published before the answer
    // would show it flying. No wait is needed to see that nothing started.
    assert_eq!(http(addr, "GET", "/trial", None, "").await.status, 404);
    let s = status(addr).await;
    assert_eq!(s["primitives_run"].as_u64().unwrap(), before, "{s}");
    assert_eq!(s["primitive_running"], false, "{s}");
    assert_eq!(s["safety"]["on_mask"], 0, "{s}");

    // A valid trial: two back-to-back iterations of lead0, measured by the camera.
    let body = json!({"library": paper(), "primitives": ["lead0"], "iterations": 2});
    let r = post_trial(addr, &body).await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["state"], "running");
    // While it runs, no other trial and no primitive by hand.
    assert_eq!(post_trial(addr, &body).await.status, 409);
    let v = trial_end(addr, HANG).await;
    assert_eq!(v["state"], "completed", "{v}");
    assert_eq!(v["measured"], 2, "{v}");
    for it in v["iterations"].as_array().unwrap() {
        let d = it["distance_cm"].as_f64().unwrap();
        assert!((0.5..6.0).contains(&d), "{it}");
        assert!(it["cycle_s"].as_f64().unwrap() > 2.0, "{it}");
        assert_eq!(it["outcome"], "completed");
    }
    let p = &v["primitives"][0];
    assert!(p["speed_cm_s"].as_f64().unwrap() > 0.2, "{p}");
    assert!(
        p["direction_error_deg"].as_f64().unwrap().abs() < 45.0,
        "{p}"
    );
    // The daemon's own library is still the one in force.
    assert_eq!(http(addr, "GET", "/primitives", None, "").await.json(), own);

    // During a goal a trial is refused with 409.
    let r = http(addr, "PUT", "/goal", Some(br#"{"x_m":0.2,"y_m":0.0}"#), "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let r = post_trial(addr, &body).await;
    assert_eq!(r.status, 409, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.json()["error"].as_str().unwrap().contains("idle"));
    assert_eq!(http(addr, "DELETE", "/goal", None, "").await.status, 200);
    wait_for(addr, Duration::from_secs(10), "idle", |s| {
        s["state"] == "idle" && s["primitive_running"] == false
    })
    .await;

    // An e-stop mid-trial ends it with every SMA off, and nothing more runs.
    let body = json!({"library": paper(), "primitives": ["lead0"], "iterations": 3});
    let r = post_trial(addr, &body).await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    wait_for(addr, Duration::from_secs(10), "a spring on", |s| {
        s["safety"]["on_mask"].as_u64().unwrap_or(0) != 0
    })
    .await;
    assert_eq!(http(addr, "POST", "/stop", None, "").await.status, 200);
    let v = trial_end(addr, HANG).await;
    assert_eq!(v["state"], "estop", "{v}");
    let s = wait_for(addr, Duration::from_secs(5), "all off", |s| {
        s["safety"]["on_mask"] == 0 && s["primitive_running"] == false
    })
    .await;
    let run = s["primitives_run"].as_u64().unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let s = status(addr).await;
    assert_eq!(s["primitives_run"].as_u64().unwrap(), run, "{s}");
    assert_eq!(s["state"], "estop");
    assert_eq!(http(addr, "POST", "/resume", None, "").await.status, 200);

    // A tiny rig search: interrupted after its first candidates, then resumed
    // from its state file with the same trace.
    let state = rec.join("rig-state.json");
    let args = |state: &Path| -> Vec<String> {
        [
            "learn-primitives",
            "--config",
            "config/sim.toml",
            "--url",
            &format!("http://{addr}"),
            "--trials",
            "4",
            "--iterations",
            "1",
            "--trial-primitives",
            "lead0",
            "--rig-method",
            "random",
            "--json",
            "--state",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([state.display().to_string()])
        .collect()
    };
    let bin = env!("CARGO_BIN_EXE_brittlestar");
    let mut child = std::process::Command::new(bin)
        .args(args(&state))
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let first: Value = loop {
        let text = std::fs::read_to_string(&state).unwrap_or_default();
        let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        if v["evals"].as_array().is_some_and(|e| e.len() >= 2) {
            break v;
        }
        assert!(t0.elapsed() < HANG, "no candidate scored: {text}");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the search ended early"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let pid = child.id().to_string();
    let killed = std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = tokio::task::spawn_blocking(move || child.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    assert_ne!(out.status.code(), Some(0), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("resume"), "{err}");
    let out = tokio::task::spawn_blocking({
        let a = args(&state);
        move || {
            std::process::Command::new(bin)
                .args(a)
                .env("RUST_LOG", "error")
                .output()
        }
    })
    .await
    .unwrap()
    .unwrap();
    crate::daemon_common::assert_exit(&out, 0);
    let report: Value = serde_json::from_slice(&out.stdout).expect("one JSON report");
    let done: Value = serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    let (a, b) = (
        first["evals"].as_array().unwrap(),
        done["evals"].as_array().unwrap(),
    );
    assert!(b.len() > a.len(), "{done}");
    assert_eq!(&b[..a.len()], &a[..], "the resumed search kept the trace");
    assert!(
        report["replayed"].as_u64().unwrap() >= a.len() as u64,
        "{report}"
    );
    let run = &report["runs"][0];
    assert_eq!(run["method"], "random");
    assert!(run["trials"].as_u64().unwrap() <= 4, "{report}");
    assert!(
        report["start_speed_cm_s"].as_f64().unwrap() > 0.0,
        "{report}"
    );

    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&rec);
}
