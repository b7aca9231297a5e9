//! The goal lifecycle through the real daemon on the simulator over HTTP: a goal
//! gets an id and feedback, and ends `reached`, `cancelled`, `superseded` or
//! `aborted` (a stall, with its reason in `GET /goals` and in the recording);
//! a goal the planner cannot reach gets 422 naming the reachable rectangle; a
//! primitive run by hand shows as `manual`; a 3-point waypoint course finishes
//! in order.

use std::path::Path;
use std::time::Duration;

use crate::daemon_common::{http, status, temp_dir, test_config, wait_for};
use serde_json::Value;

async fn wait_ready(addr: std::net::SocketAddr) {
    wait_for(addr, Duration::from_secs(30), "link, camera, pose", |s| {
        s["link"]["state"] == "up"
            && s["camera"]["state"] == "ok"
            && s["calibration"]["state"] == "ok"
            && !s["pose"].is_null()
    })
    .await;
}

async fn put(addr: std::net::SocketAddr, path: &str, body: &str) -> crate::daemon_common::Reply {
    http(addr, "PUT", path, Some(body.as_bytes()), "").await
}

async fn goals(addr: std::net::SocketAddr) -> Vec<Value> {
    http(addr, "GET", "/goals", None, "").await.json()["goals"]
        .as_array()
        .cloned()
        .unwrap_or_default()
}

fn record(goals: &[Value], id: u64) -> Value {
    goals
        .iter()
        .find(|g| g["id"] == id)
        .cloned()
        .unwrap_or_else(|| panic!("goal {id} not in {goals:?}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn goal_lifecycle_ends_and_a_waypoint_course_runs_in_order() {
    let rec = temp_dir("goals");
    let cfg = test_config(&rec);
    let margin = cfg.planner.tank_margin_m;
    let (daemon, addr) = crate::daemon_common::ready_daemon(cfg).await;

    // A tank corner: inside the tank, outside what the planner can reach.
    let r = put(addr, "/goal", r#"{"x_m":0.5,"y_m":0.3}"#).await;
    assert_eq!(r.status, 422, "{}", String::from_utf8_lossy(&r.body));
    let err = r.json()["error"].as_str().unwrap().to_string();
    let hi_x = format!("{}", 0.5 - margin);
    assert!(err.contains("reach") && err.contains(&hi_x), "{err}");
    let r = put(
        addr,
        "/mission",
        r#"{"waypoints":[{"x_m":0.0,"y_m":0.0},{"x_m":0.45,"y_m":0.0}]}"#,
    )
    .await;
    assert_eq!(r.status, 422, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.json()["error"].as_str().unwrap().contains("waypoint 1"));
    let r = put(addr, "/mission", r#"{"waypoints":[],"lop":true}"#).await;
    assert_eq!(
        r.status,
        400,
        "unknown key: {}",
        String::from_utf8_lossy(&r.body)
    );
    assert!(
        goals(addr).await.is_empty(),
        "refused goals leave no result"
    );

    // A primitive run by hand is `manual`, not `idle`.
    let r = http(addr, "POST", "/primitives/lead0/run", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(status(addr).await["state"], "manual");
    wait_for(
        addr,
        Duration::from_secs(30),
        "the manual primitive's end",
        |s| s["state"] == "idle",
    )
    .await;

    // Superseded, then cancelled.
    let r = put(addr, "/goal", r#"{"x_m":0.2,"y_m":0.0,"tag":"first"}"#).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let first = r.json()["goal_id"].as_u64().expect("goal_id");
    let g = http(addr, "GET", "/goal", None, "").await.json();
    assert_eq!(g["active"]["id"], first);
    assert_eq!(g["active"]["tag"], "first");
    assert_eq!(g["active"]["plan"]["kind"], "goal");
    let r = put(addr, "/goal", r#"{"x_m":-0.2,"y_m":0.0}"#).await;
    let second = r.json()["goal_id"].as_u64().expect("goal_id");
    assert!(second > first);
    let r = http(addr, "DELETE", "/goal", None, "").await;
    assert_eq!(r.status, 200);
    let all = goals(addr).await;
    assert_eq!(record(&all, first)["outcome"], "superseded");
    assert_eq!(record(&all, second)["outcome"], "cancelled");
    assert_eq!(status(addr).await["last_goal"]["id"], second);

    // Reached, with feedback on the way.
    let r = put(addr, "/goal", r#"{"x_m":0.06,"y_m":0.01}"#).await;
    let third = r.json()["goal_id"].as_u64().unwrap();
    let fb = wait_for(addr, Duration::from_secs(30), "feedback", |s| {
        s["goal_feedback"]["distance_m"].is_number()
    })
    .await;
    assert_eq!(fb["goal_feedback"]["id"], third);
    assert!(fb["goal_feedback"]["elapsed_s"].as_f64().unwrap() >= 0.0);
    wait_for(addr, Duration::from_secs(120), "reached", |s| {
        s["state"] == "reached"
    })
    .await;
    let g = http(addr, "GET", "/goal", None, "").await.json();
    let res = &g["active"]["result"];
    assert_eq!(res["outcome"], "reached", "{g}");
    assert!(res["primitives"].as_u64().unwrap() >= 1, "{g}");
    assert!(
        res["final_distance_m"].as_f64().unwrap() <= 0.03 + 1e-9,
        "{g}"
    );
    assert_eq!(g["last"]["id"], third);

    // A 3-point course near where the robot is, one point with a dwell.
    let p = status(addr).await["pose"].clone();
    let (x, y) = (p["x_m"].as_f64().unwrap(), p["y_m"].as_f64().unwrap());
    let pts = [(x + 0.06, y), (x + 0.06, y + 0.06), (x, y + 0.06)];
    let body = serde_json::json!({
        "waypoints": pts.iter().enumerate().map(|(i, (px, py))| serde_json::json!({
            "x_m": px, "y_m": py, "tolerance_m": 0.04, "dwell_s": if i == 0 { 1.0 } else { 0.0 }
        })).collect::<Vec<_>>(),
        "loop": false,
        "tag": "course",
    });
    let r = put(addr, "/mission", &body.to_string()).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let course = r.json()["goal_id"].as_u64().unwrap();
    assert_eq!(record(&goals(addr).await, third)["outcome"], "reached");
    let mut seen: Vec<u64> = Vec::new();
    let mut dwelt = false;
    let t0 = std::time::Instant::now();
    let done = loop {
        let g = http(addr, "GET", "/goal", None, "").await.json();
        let a = &g["active"];
        if a["id"] == course {
            let w = a["active_waypoint"].as_u64().unwrap();
            if seen.last() != Some(&w) {
                seen.push(w);
            }
            dwelt |= a["dwell_remaining_s"].as_f64().is_some_and(|d| d > 0.0);
            if !a["result"].is_null() {
                break a["result"].clone();
            }
        }
        if g["last"]["id"] == course {
            break g["last"].clone();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "course not done; waypoints seen {seen:?}, {g}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(done["outcome"], "reached", "{done}");
    assert_eq!(done["waypoints_reached"], 3, "{done}");
    assert_eq!(seen, [0, 1, 2], "waypoints in order");
    assert!(dwelt, "the first waypoint's dwell was seen");
    let s = status(addr).await;
    let (fx, fy) = (
        s["pose"]["x_m"].as_f64().unwrap(),
        s["pose"]["y_m"].as_f64().unwrap(),
    );
    let last = pts[2];
    assert!(
        ((fx - last.0).powi(2) + (fy - last.1).powi(2)).sqrt() <= 0.04 + 0.02,
        "ended at ({fx}, {fy}), last waypoint {last:?}"
    );

    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&rec);
}

/// The `/run` events of every recording under `dir`.
fn run_events(dir: &Path) -> Vec<Value> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let f = e.path().join("run.mcap");
        let Ok(bytes) = std::fs::read(&f) else {
            continue;
        };
        let stream = mcap::MessageStream::new_with_options(
            &bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .unwrap();
        for m in stream.flatten() {
            if m.channel.topic == "/run" {
                out.push(serde_json::from_slice(&m.data).unwrap_or(Value::Null));
            }
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stall_aborts_the_goal_and_is_recorded_with_its_reason() {
    let rec = temp_dir("goal-stall");
    let mut cfg = test_config(&rec);
    // Stalled after one primitive: no primitive makes 0.5 m of progress.
    cfg.planner.stall_window = 1;
    cfg.planner.stall_min_progress_m = 0.5;
    let (daemon, addr) = crate::daemon_common::ready_daemon(cfg).await;
    let r = put(addr, "/goal", r#"{"x_m":0.25,"y_m":0.0}"#).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["goal_id"].as_u64().unwrap();
    let s = wait_for(addr, Duration::from_secs(60), "the stall", |s| {
        s["last_goal"]["id"] == id
    })
    .await;
    assert_eq!(s["last_goal"]["outcome"], "aborted", "{s}");
    assert_eq!(s["last_goal"]["reason"], "stall", "{s}");
    assert_eq!(s["state"], "idle", "{s}");
    assert!(s["goal"].is_null());
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let events = run_events(&rec);
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "end" && e["reason"] == "aborted:stall"),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "ended" && e["detail"]["reason"] == "stall"),
        "{events:?}"
    );
    let _ = std::fs::remove_dir_all(&rec);
}

async fn post(addr: std::net::SocketAddr, path: &str, body: &str) -> crate::daemon_common::Reply {
    http(addr, "POST", path, Some(body.as_bytes()), "").await
}

fn text(r: &crate::daemon_common::Reply) -> String {
    String::from_utf8_lossy(&r.body).to_string()
}

/// `POST /sim/reset` while a primitive run by hand moves the robot: 409 at once,
/// as web.md and the OpenAPI say (it used to wait for the primitive to end and
/// answer 200, issue 31), and the primitive is not stopped by it. What reached
/// the robot, as the recording's `/link/masks` has it, is the primitive's
/// schedule, command by command with its lease, then the closing all-off: the
/// pilot's shell plays it through its supervisor and nothing else.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_reset_is_refused_while_a_primitive_runs_by_hand() {
    let rec = temp_dir("goals-reset-manual");
    let cfg = test_config(&rec);
    let library = brittlestar::config::load_checked(&cfg).expect("the library");
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    wait_ready(addr).await;
    let list = http(addr, "GET", "/primitives", None, "").await.json();
    let name = list[0]["name"].as_str().unwrap().to_string();
    let r = post(addr, &format!("/primitives/{name}/run"), "").await;
    assert_eq!(r.status, 200, "{}", text(&r));
    let r = post(addr, "/sim/reset", r#"{"x_m":0.0,"y_m":0.0}"#).await;
    assert_eq!(r.status, 409, "{}", text(&r));
    assert!(text(&r).contains("by hand"), "{}", text(&r));
    // The hand-run primitive goes on to its end and is measured.
    let s = wait_for(
        addr,
        Duration::from_secs(20),
        "the primitive measured",
        |s| s["last_primitive"]["measured_m"].is_array(),
    )
    .await;
    assert_eq!(s["last_primitive"]["outcome"], "completed", "{s}");
    let r = post(addr, "/sim/reset", r#"{"x_m":0.0,"y_m":0.0}"#).await;
    assert_eq!(r.status, 200, "{}", text(&r));
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let p = library
        .primitives
        .iter()
        .find(|p| p.name == name)
        .expect("the primitive run");
    let planned: Vec<(u64, u64)> = p
        .schedule()
        .iter()
        .map(|c| {
            if c.mask.is_empty() {
                (0, 0)
            } else {
                (u64::from(c.mask.bits()), u64::from(c.lease_ms))
            }
        })
        .collect();
    let sent = recorded_masks(&rec);
    // The link's own all-offs stand before the first and after the last.
    let first = sent.iter().position(|m| m.0 != 0).expect("a mask was sent");
    let played = &sent[first..(first + planned.len() + 1).min(sent.len())];
    let mut expected = planned.clone();
    expected.push((0, 0));
    assert_eq!(played, &expected[..], "recorded {sent:?}");
    assert!(
        sent[first + planned.len()..].iter().all(|m| *m == (0, 0)),
        "a mask after the closing all-off: {sent:?}"
    );
    let _ = std::fs::remove_dir_all(&rec);
}

/// `(mask, lease_ms)` of every acknowledged command in the one run under `rec`,
/// in order, read back with the Python `mcap` reader.
fn recorded_masks(rec: &Path) -> Vec<(u64, u64)> {
    let run = std::fs::read_dir(rec)
        .expect("the recordings")
        .map(|e| e.expect("an entry").path())
        .find(|p| p.join("run.mcap").exists())
        .expect("a recorded run");
    let script = r#"
import sys, json
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    out = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/link/masks"]
print(json.dumps(out))
"#;
    crate::daemon_common::python_json(script, &run.join("run.mcap"))
        .as_array()
        .expect("a list")
        .iter()
        .map(|m| {
            (
                m["mask"].as_u64().expect("a mask"),
                m["lease_ms"].as_u64().expect("a lease"),
            )
        })
        .collect()
}

/// The lab's endpoints on the simulator: `POST /sim/reset` clears the goal and
/// the camera then sees the robot at the new place (and the goal ball on the
/// path it was given); `PUT /planner` switches planners only with no goal set;
/// `PUT /experiment` + `POST /experiment/ready` is the operator's handshake.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_reset_places_the_robot_and_the_lab_endpoints_answer() {
    let rec = temp_dir("goals-lab");
    let daemon = brittlestar::daemon::start(test_config(&rec), "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    wait_ready(addr).await;

    // Planner choice.
    let r = http(addr, "GET", "/planner", None, "").await;
    assert_eq!(r.status, 200, "{}", text(&r));
    assert_eq!(r.json()["kind"], "learned", "config/sim.toml's planner");
    let r = put(addr, "/planner", r#"{"kind":"greedy"}"#).await;
    assert_eq!(
        (r.status, r.json()["kind"].clone()),
        (200, "greedy".into()),
        "{}",
        text(&r)
    );
    for (body, code) in [
        (r#"{"kind":"oracle"}"#, 422),
        (r#"{"kind":"astar"}"#, 422),
        (r#"{"planner":"greedy"}"#, 400),
    ] {
        let r = put(addr, "/planner", body).await;
        assert_eq!(r.status, code, "{body}: {}", text(&r));
        assert!(r.json()["error"].is_string(), "{body}: {}", text(&r));
    }

    // A goal is set: the planner stays; the reset cancels the goal.
    let r = put(
        addr,
        "/goal",
        r#"{"x_m":0.1,"y_m":0.1,"tag":"before-reset"}"#,
    )
    .await;
    assert_eq!(r.status, 200, "{}", text(&r));
    let id = r.json()["goal_id"].as_u64().unwrap();
    let r = put(addr, "/planner", r#"{"kind":"learned"}"#).await;
    assert_eq!(r.status, 409, "{}", text(&r));
    assert!(r.json()["error"].as_str().unwrap().contains("DELETE /goal"));
    for (body, code) in [
        (r#"{"x_m":2.0,"y_m":0.0}"#, 422),
        (r#"{"x_m":0.1}"#, 400),
        (r#"{"x_m":0.1,"y_m":0.0,"z_m":1}"#, 400),
        (
            r#"{"x_m":0.1,"y_m":0.0,"goal_path":{"kind":"fixed","x_m":3.0,"y_m":0.0}}"#,
            422,
        ),
        (
            r#"{"x_m":0.1,"y_m":0.0,"goal_path":{"kind":"waypoints","points_m":[],"speed_m_s":0.0}}"#,
            422,
        ),
    ] {
        let r = post(addr, "/sim/reset", body).await;
        assert_eq!(r.status, code, "{body}: {}", text(&r));
    }
    let (x, y, theta) = (0.2, -0.1, 90.0);
    let body = serde_json::json!({
        "x_m": x, "y_m": y, "theta_deg": theta, "seed": 3,
        "goal_path": {"kind": "fixed", "x_m": 0.05, "y_m": -0.1},
    });
    let r = post(addr, "/sim/reset", &body.to_string()).await;
    assert_eq!(r.status, 200, "{}", text(&r));
    let placed = r.json();
    assert!(
        (placed["x_m"].as_f64().unwrap() - x).abs() < 1e-9,
        "{placed}"
    );
    assert!(
        (placed["theta_deg"].as_f64().unwrap() - theta).abs() < 1e-6,
        "{placed}"
    );
    let g = http(addr, "GET", "/goal", None, "").await.json();
    assert!(g["active"].is_null(), "{g}");
    assert_eq!(g["last"]["id"], id);
    assert_eq!(g["last"]["outcome"], "cancelled", "{g}");
    let s = wait_for(
        addr,
        Duration::from_secs(30),
        "the pose at the reset place",
        |s| {
            let p = &s["pose"];
            match (
                p["x_m"].as_f64(),
                p["y_m"].as_f64(),
                p["theta_deg"].as_f64(),
            ) {
                (Some(px), Some(py), Some(pt)) => {
                    (px - x).hypot(py - y) < 0.015
                        && ((pt - theta + 540.0) % 360.0 - 180.0).abs() < 8.0
                }
                _ => false,
            }
        },
    )
    .await;
    assert_eq!(s["state"], "idle", "{s}");
    // The planner may change now; the goal ball is where the reset put it. The
    // primitive the reset cut may still be winding down (a loaded machine saw a
    // 409 "nothing running" here once): the 409 says so, and a retry gets through.
    let t0 = std::time::Instant::now();
    let r = loop {
        let r = put(addr, "/planner", r#"{"kind":"learned"}"#).await;
        if r.status != 409 || t0.elapsed() > Duration::from_secs(10) {
            break r;
        }
        assert!(
            text(&r).contains("nothing running"),
            "a 409 for another reason: {}",
            text(&r)
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(r.status, 200, "{}", text(&r));
    let r = put(addr, "/goal", r#"{"follow":"goal_marker"}"#).await;
    assert_eq!(r.status, 200, "{}", text(&r));
    let s = wait_for(
        addr,
        Duration::from_secs(20),
        "the distance to the ball",
        |s| s["goal_feedback"]["distance_m"].is_number(),
    )
    .await;
    let d = s["goal_feedback"]["distance_m"].as_f64().unwrap();
    assert!(
        (d - 0.15).abs() < 0.03,
        "robot at (0.2, -0.1), ball at (0.05, -0.1): {d}"
    );
    assert_eq!(http(addr, "DELETE", "/goal", None, "").await.status, 200);

    // The operator's "ready".
    let e = http(addr, "GET", "/experiment", None, "").await.json();
    assert_eq!(e["waiting_for_ready"], false, "{e}");
    assert_eq!(post(addr, "/experiment/ready", "").await.status, 409);
    let r = put(
        addr,
        "/experiment",
        r#"{"waiting":true,"experiment":"lab","trial":"lab-t0-r0"}"#,
    )
    .await;
    assert_eq!(r.status, 200, "{}", text(&r));
    let e = http(addr, "GET", "/experiment", None, "").await.json();
    assert_eq!(
        (e["waiting_for_ready"].clone(), e["trial"].clone()),
        (true.into(), "lab-t0-r0".into())
    );
    let r = post(addr, "/experiment/ready", "").await;
    assert_eq!(r.status, 200, "{}", text(&r));
    let e = http(addr, "GET", "/experiment", None, "").await.json();
    assert_eq!(
        (e["waiting_for_ready"].clone(), e["ready"].clone()),
        (false.into(), true.into()),
        "{e}"
    );
    assert_eq!(
        put(addr, "/experiment", r#"{"waiting":"yes"}"#)
            .await
            .status,
        400
    );

    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&rec);
}

/// On a rig (a real port, a real camera: here a port that is not there and a
/// directory of images) there is no `/sim/reset`; the operator's handshake is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rig_has_no_sim_reset() {
    let rec = temp_dir("goals-rig");
    let images = rec.join("images");
    std::fs::create_dir_all(&images).unwrap();
    // Any image will do: the camera of this rig sees no robot.
    std::fs::copy("docs/report/trajectory.png", images.join("0001.png")).unwrap();
    let mut cfg = test_config(&rec);
    cfg.link.port = rec.join("no-such-tty").display().to_string();
    cfg.vision.capture.source = brittlestar::vision::config::CaptureSourceConfig::Images {
        dir: images.display().to_string(),
        timing: Default::default(),
    };
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    let r = post(addr, "/sim/reset", r#"{"x_m":0.0,"y_m":0.0}"#).await;
    assert_eq!(r.status, 404, "{}", text(&r));
    assert!(r.json()["error"].is_string(), "{}", text(&r));
    let r = http(addr, "GET", "/experiment", None, "").await;
    assert_eq!(r.status, 200, "{}", text(&r));
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&rec);
}
