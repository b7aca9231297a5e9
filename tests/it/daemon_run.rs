//! The whole daemon on the simulator: robot behind a pty (the real serial code),
//! frames rendered and read by the real tracker, HTTP on port 0. Covers a goal
//! reached over HTTP, the e-stop, every bad input of the API, the metrics and the
//! recording (read back with the Python `mcap` reader).

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::daemon_common::{
    http, python_json, reach_goal, status, temp_dir, test_config, wait_for,
};
use serde_json::Value;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn goal_over_http_is_reached_and_recorded() {
    let rec = temp_dir("reach");
    let cfg = test_config(&rec);
    let tolerance = cfg.planner.tolerance_m;
    let (daemon, addr) = crate::daemon_common::ready_daemon(cfg).await;
    // What the page needs for its floor view and camera overlay: the tank, and
    // the floor homography, which must put the robot inside the 640x480 frame.
    let s = status(addr).await;
    assert_eq!(
        s["tank"],
        serde_json::json!({"min_m": [-0.5, -0.3], "max_m": [0.5, 0.3]})
    );
    let h: Vec<f64> = s["calibration"]["image_from_world"]
        .as_array()
        .expect("image_from_world once calibrated")
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
        .collect();
    let (x, y) = (
        s["pose"]["x_m"].as_f64().unwrap(),
        s["pose"]["y_m"].as_f64().unwrap(),
    );
    let w = h[6] * x + h[7] * y + h[8];
    let (u, v) = (
        (h[0] * x + h[1] * y + h[2]) / w,
        (h[3] * x + h[4] * y + h[5]) / w,
    );
    assert!(
        (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v),
        "robot at ({u}, {v}) px"
    );
    let ready = http(addr, "GET", "/readyz", None, "").await;
    assert_eq!(
        ready.status,
        200,
        "{}",
        String::from_utf8_lossy(&ready.body)
    );
    let s = reach_goal(addr, br#"{"x_m":0.07,"y_m":0.02}"#, tolerance).await;
    assert!(s["last_primitive"]["name"].is_string());

    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, "").await.body).unwrap();
    for name in [
        "brittlestar_frame_to_mask_latency_seconds_count",
        "brittlestar_link_rtt_seconds_bucket",
        "brittlestar_primitives_run_total",
        "brittlestar_link_decode_errors_total{kind=\"crc\"}",
    ] {
        assert!(metrics.contains(name), "{name} missing from /metrics");
    }
    let frame = http(addr, "GET", "/frame.jpg", None, "").await;
    assert_eq!(frame.status, 200);
    assert!(frame.headers.contains("image/jpeg"));
    assert_eq!(&frame.body[..2], &[0xFF, 0xD8], "not a JPEG");
    for line in metrics
        .lines()
        .filter(|l| l.starts_with("brittlestar_frame_to_mask_latency_seconds_"))
    {
        eprintln!("{line}");
    }

    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    // The learned planner's estimate persisted, with what this run measured.
    let learned: Value = serde_json::from_str(
        &std::fs::read_to_string(rec.join("learned-primitives.json"))
            .expect("no learned estimate saved"),
    )
    .unwrap();
    let seen: u64 = learned["observations"]
        .as_array()
        .expect("observations")
        .iter()
        .filter_map(Value::as_u64)
        .sum();
    assert!(
        seen >= 1 && seen <= s["primitives_run"].as_u64().unwrap(),
        "{seen} observations saved after {} primitives",
        s["primitives_run"]
    );
    // The run was recorded; both files read back.
    let runs: Vec<PathBuf> = std::fs::read_dir(&rec)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let csv = std::fs::read_to_string(runs[0].join("trajectory.csv")).unwrap();
    assert!(csv.lines().count() > 10, "{csv}");
    read_mcap_with_python(
        &runs[0].join("run.mcap"),
        &[
            "/robot/pose",
            "/primitives",
            "/link/masks",
            "/goal",
            "/camera/image",
            "/vision/frame",
            "/robot/pose_in_frame",
            "/tf",
        ],
    );
}

/// Reads an MCAP file with the Python `mcap` package and checks the topics.
pub fn read_mcap_with_python(path: &Path, topics: &[&str]) {
    let script = r#"
import sys, json
from collections import Counter
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    c = Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages())
print(json.dumps(c))
"#;
    let counts = python_json(script, path);
    for t in topics {
        assert!(
            counts[t].as_u64().unwrap_or(0) > 0,
            "topic {t} empty in {counts}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_get_4xx_json_errors_and_estop_turns_all_off() {
    let rec = temp_dir("bad");
    let daemon = brittlestar::daemon::start(test_config(&rec), "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    wait_for(addr, Duration::from_secs(20), "pose", |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    })
    .await;

    let big = vec![b' '; 64 * 1024];
    let cases: Vec<(&str, &str, Option<&[u8]>, u16)> = vec![
        ("PUT", "/goal", Some(b"{not json"), 400),
        ("PUT", "/goal", Some(br#"{"x_m":NaN,"y_m":0}"#), 400),
        ("PUT", "/goal", Some(br#"{"x_m":1e400,"y_m":0}"#), 400),
        ("PUT", "/goal", Some(br#"{"x_m":5.0,"y_m":0}"#), 422),
        ("PUT", "/goal", Some(br#"{"follow":"cat"}"#), 422),
        ("PUT", "/goal", Some(b""), 400),
        ("PUT", "/goal", Some(&big), 413),
        ("POST", "/primitives/no_such/run", None, 404),
        ("POST", "/resume", None, 409),
        ("POST", "/goal", None, 405),
        ("GET", "/nowhere", None, 404),
    ];
    for (method, path, body, code) in cases {
        let r = http(addr, method, path, body, "").await;
        assert_eq!(
            r.status,
            code,
            "{method} {path}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let msg = r.json()["error"].as_str().map(str::to_owned);
        assert!(
            msg.is_some_and(|m| m.len() > 5),
            "{method} {path}: no JSON error: {:?}",
            String::from_utf8_lossy(&r.body)
        );
    }
    let prims = http(addr, "GET", "/primitives", None, "").await.json();
    let first = prims[0]["name"].as_str().unwrap().to_string();
    let api = http(addr, "GET", "/openapi.json", None, "").await;
    assert_eq!(api.status, 200);
    assert!(api.json()["paths"]["/goal"].is_object());

    // Seeking: a manual primitive is refused (409), then e-stop mid-primitive.
    let r = http(
        addr,
        "PUT",
        "/goal",
        Some(br#"{"x_m":0.25,"y_m":-0.1}"#),
        "",
    )
    .await;
    assert_eq!(r.status, 200);
    let r = http(addr, "POST", &format!("/primitives/{first}/run"), None, "").await;
    assert_eq!(r.status, 409, "{}", String::from_utf8_lossy(&r.body));
    wait_for(addr, Duration::from_secs(20), "SMAs on", |s| {
        s["safety"]["on_mask"].as_u64().unwrap_or(0) != 0
    })
    .await;
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 200);
    // All off, as the robot reports it (how fast is daemon_faults' business, on
    // the simulated robot's own record, not this machine's clock).
    let s = wait_for(
        addr,
        Duration::from_secs(10),
        "all off after the e-stop",
        |s| s["safety"]["on_mask"] == 0,
    )
    .await;
    assert_eq!(s["state"], "estop");
    // Latched: goals refused until resume.
    let r = http(addr, "PUT", "/goal", Some(br#"{"x_m":0.1,"y_m":0.0}"#), "").await;
    assert_eq!(r.status, 409);
    assert_eq!(http(addr, "POST", "/resume", None, "").await.status, 200);
    assert_eq!(status(addr).await["state"], "idle");
    // Still up after all that.
    assert_eq!(http(addr, "GET", "/healthz", None, "").await.status, 200);
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}

#[tokio::test]
async fn off_loopback_without_a_token_is_refused() {
    let rec = temp_dir("tok");
    let mut cfg = test_config(&rec);
    cfg.http.token = None;
    let err = brittlestar::daemon::start(cfg, "0.0.0.0:0".parse().unwrap())
        .await
        .err()
        .expect("must refuse");
    assert!(err.to_string().contains("token"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_token_mutations_need_it() {
    let rec = temp_dir("auth");
    let mut cfg = test_config(&rec);
    cfg.http.token = Some("s3cret".into());
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 401);
    let r = http(
        addr,
        "POST",
        "/stop",
        None,
        "authorization: Bearer wrong\r\n",
    )
    .await;
    assert_eq!(r.status, 401);
    assert!(r.json()["error"].as_str().unwrap().contains("wrong"));
    let r = http(
        addr,
        "POST",
        "/stop",
        None,
        "authorization: Bearer s3cret\r\n",
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    // Reads stay open.
    assert_eq!(http(addr, "GET", "/status", None, "").await.status, 200);
    daemon.wait(async {}).await;
}
