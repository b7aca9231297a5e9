//! Several rigs on Zenoh, loopback only (127.0.0.1 endpoints, multicast scouting
//! off, ports chosen free): two daemons on the simulator as `rig-a` and `rig-b`;
//! a subscriber of the test's own sees both poses, a status query and a camera
//! frame; goals without the token (or with a wrong one) are refused with 401 and
//! the rig does not move; a goal with the token, sent through the fleet handle,
//! drives that rig only; `brittlestar fleet` lists both and refuses to send a
//! goal without a token; a stopped daemon is shown gone by the fleet within 5 s.
//! The pose latency bench is `#[ignore]`d (command in docs/zenoh.md).

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use brittlestar::zenoh::ZenohConfig;
use serde_json::Value;

use crate::daemon_common::{status, temp_dir, test_config, wait_for, wait_ready_within};

/// Link, camera, calibration and a pose (two daemons share the machine: a
/// generous bound).
async fn wait_ready(addr: std::net::SocketAddr) {
    wait_ready_within(addr, Duration::from_secs(60)).await;
}

const TOKEN: &str = "fleet-secret";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn ep(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

fn rig(name: &str, listen: u16, connect: &[u16]) -> brittlestar::config::Config {
    let mut c = test_config(&temp_dir(&format!("zenoh-{name}")));
    c.zenoh = ZenohConfig {
        enabled: true,
        rig: Some(name.into()),
        listen: vec![ep(listen)],
        connect: connect.iter().map(|p| ep(*p)).collect(),
        multicast_scouting: false,
        token: Some(TOKEN.into()),
        frame_rate_hz: 2.0,
        ..ZenohConfig::default()
    };
    c
}

/// A session of the test's own, a peer connected to every daemon.
fn client(ports: &[u16]) -> ZenohConfig {
    ZenohConfig {
        connect: ports.iter().map(|p| ep(*p)).collect(),
        multicast_scouting: false,
        ..ZenohConfig::default()
    }
}

/// `brittlestar fleet --no-scouting ARGS --connect` every port, without a token.
async fn fleet_cli(args: &[&str], ports: &[u16]) -> std::process::Output {
    let mut cmd = tokio::process::Command::new(env!("CARGO_BIN_EXE_brittlestar"));
    cmd.args(["fleet", "--no-scouting"]).args(args);
    for p in ports {
        cmd.args(["--connect", &ep(*p)]);
    }
    cmd.env_remove(brittlestar::zenoh::ZENOH_TOKEN_ENV)
        .output()
        .await
        .expect("brittlestar fleet runs")
}

async fn next_json(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    within: Duration,
    what: &str,
) -> (String, Value) {
    let s = tokio::time::timeout(within, sub.recv_async())
        .await
        .unwrap_or_else(|_| panic!("no {what} within {within:?}"))
        .expect("subscriber open");
    let v = serde_json::from_slice(&s.payload().to_bytes()).expect("a JSON payload");
    (s.key_expr().as_str().to_string(), v)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_rigs_on_zenoh_obey_only_authenticated_goals_and_a_stopped_one_is_gone() {
    let (pa, pb) = (free_port(), free_port());
    let a = brittlestar::daemon::start(rig("rig-a", pa, &[]), "127.0.0.1:0".parse().unwrap())
        .await
        .expect("rig-a starts");
    let b = brittlestar::daemon::start(rig("rig-b", pb, &[pa]), "127.0.0.1:0".parse().unwrap())
        .await
        .expect("rig-b starts");
    let (addr_a, addr_b) = (a.addr(), b.addr());

    let session = brittlestar::zenoh::shell::open_session(&client(&[pa, pb]))
        .await
        .expect("the test's session");
    let poses = session
        .declare_subscriber("brittlestar/*/pose")
        .await
        .unwrap();
    let replies = session
        .declare_subscriber("brittlestar/*/goal/reply")
        .await
        .unwrap();
    let frames = session
        .declare_subscriber("brittlestar/rig-a/frame")
        .await
        .unwrap();
    let ros = session
        .declare_subscriber("brittlestar/rig-b/ros/pose")
        .await
        .unwrap();
    let cancel = tokio_util::sync::CancellationToken::new();
    let (fleet, fleet_task) = brittlestar::zenoh::observe(&client(&[pa, pb]), cancel.clone())
        .await
        .expect("the fleet observer");
    wait_ready(addr_a).await;
    wait_ready(addr_b).await;

    // Both poses, with the HTTP pose's fields, the capture stamp and the state.
    let mut seen = std::collections::BTreeMap::new();
    let t0 = Instant::now();
    while seen.len() < 2 {
        let (key, v) = next_json(&poses, Duration::from_secs(20), "pose").await;
        assert!(v["x_m"].is_f64() && v["theta_deg"].is_f64(), "{v}");
        assert_eq!(v["frame_id"], "world");
        let now_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        let stamp = v["stamp_ns"].as_u64().expect("stamp_ns");
        assert!(stamp <= now_ns && now_ns - stamp < 10_000_000_000, "{v}");
        assert_eq!(
            key,
            format!("brittlestar/{}/pose", v["rig"].as_str().unwrap())
        );
        seen.insert(key, v);
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "poses seen: {seen:?}"
        );
    }
    assert!(
        seen.contains_key("brittlestar/rig-a/pose") && seen.contains_key("brittlestar/rig-b/pose")
    );
    // A FIFO subscriber nobody reads fills up (256 samples) and then blocks Zenoh's
    // receive threads, shared by every session of this process (the daemons' too):
    // undeclare each one once read.
    drop(poses);

    // The status queryable answers with the GET /status document.
    let answers = session.get("brittlestar/rig-b/status").await.unwrap();
    let reply = tokio::time::timeout(Duration::from_secs(5), answers.recv_async())
        .await
        .expect("a status reply")
        .expect("a reply");
    let doc: Value =
        serde_json::from_slice(&reply.result().expect("a sample").payload().to_bytes()).unwrap();
    assert_eq!(doc["link"]["state"], "up", "{doc}");
    assert_eq!(doc["state"], "idle");

    // A camera frame: JPEG bytes.
    let f = tokio::time::timeout(Duration::from_secs(10), frames.recv_async())
        .await
        .expect("a frame")
        .unwrap();
    let jpeg = f.payload().to_bytes();
    assert!(
        jpeg.starts_with(&[0xFF, 0xD8]) && jpeg.len() > 1000,
        "{} bytes",
        jpeg.len()
    );
    assert_eq!(f.encoding().to_string(), "image/jpeg");
    drop(frames);

    // The pose as ROS 2's PoseStamped in CDR: encapsulation, stamp, frame, position.
    let r = tokio::time::timeout(Duration::from_secs(10), ros.recv_async())
        .await
        .expect("a CDR pose")
        .unwrap();
    let cdr = r.payload().to_bytes();
    drop(ros);
    assert_eq!(r.encoding().to_string(), "application/cdr");
    assert_eq!(
        (&cdr[..4], &cdr[12..16], &cdr[16..22]),
        (
            &[0u8, 1, 0, 0][..],
            &6u32.to_le_bytes()[..],
            &b"world\0"[..]
        )
    );
    let x = f64::from_le_bytes(cdr[28..36].try_into().unwrap());
    assert!(x.is_finite() && x.abs() < 1.0, "x {x}");

    // Goals without the token, or with a wrong one: 401 on the reply key, and
    // the rig stays idle without a goal.
    for (id, body) in [
        (
            "no-token",
            serde_json::json!({"request_id": "no-token", "x_m": 0.05, "y_m": 0.0}),
        ),
        (
            "bad-token",
            serde_json::json!({"request_id": "bad-token", "token": "guess", "x_m": 0.05, "y_m": 0.0}),
        ),
    ] {
        session
            .put("brittlestar/rig-a/goal", serde_json::to_vec(&body).unwrap())
            .await
            .unwrap();
        let (key, r) = next_json(&replies, Duration::from_secs(5), "goal reply").await;
        assert_eq!(key, "brittlestar/rig-a/goal/reply");
        assert_eq!(
            (
                r["request_id"].as_str(),
                r["ok"].as_bool(),
                r["status"].as_u64()
            ),
            (Some(id), Some(false), Some(401)),
            "{r}"
        );
    }
    let s = status(addr_a).await;
    assert_eq!(
        (
            s["state"].as_str(),
            s["goal"].is_null(),
            s["primitives_run"].as_u64()
        ),
        (Some("idle"), true, Some(0)),
        "{s}"
    );

    // The fleet sees both rigs live.
    let mut view = fleet.view.clone();
    let both = tokio::time::timeout(
        Duration::from_secs(10),
        view.wait_for(|v| v.rigs.iter().filter(|r| r.live && r.pose.is_some()).count() == 2),
    )
    .await
    .expect("both rigs live in the fleet")
    .unwrap()
    .clone();
    assert_eq!(both.rigs[0].rig, "rig-a");
    assert_eq!(both.rigs[1].link.as_deref(), Some("up"));

    // `brittlestar fleet` lists both, and without a token its goal is refused.
    let out = fleet_cli(&["--json", "--wait-ms", "2000"], &[pa, pb]).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listed: Value = serde_json::from_slice(&out.stdout).expect("fleet --json");
    let live: Vec<&str> = listed["rigs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["live"] == true)
        .filter_map(|r| r["rig"].as_str())
        .collect();
    assert_eq!(live, ["rig-a", "rig-b"], "{listed}");
    let out = fleet_cli(
        &["--wait-ms", "2000", "--goal", "rig-b", "0.05", "0.0"],
        &[pa, pb],
    )
    .await;
    let refused: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "the rig's reply: {e}; stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert_eq!(
        (out.status.code(), refused["status"].as_u64()),
        (Some(1), Some(401)),
        "{refused}"
    );

    // With the token (the fleet handle of the test's observer carries none, so
    // through rig-a's own `/fleet` endpoint, which adds rig-a's token): a near goal
    // for rig-b is accepted and driven by rig-b only.
    let pose = &seen["brittlestar/rig-b/pose"];
    let (gx, gy) = (
        pose["x_m"].as_f64().unwrap() + 0.06,
        pose["y_m"].as_f64().unwrap(),
    );
    let body = serde_json::json!({"x_m": gx, "y_m": gy}).to_string();
    let r = crate::daemon_common::http(
        addr_a,
        "PUT",
        "/fleet/rigs/rig-b/goal",
        Some(body.as_bytes()),
        "",
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let reply = r.json();
    assert_eq!(
        (reply["ok"].as_bool(), reply["status"].as_u64()),
        (Some(true), Some(200)),
        "{reply}"
    );
    let goal_id = reply["goal_id"].as_u64().expect("a goal id");
    let reached_at = Instant::now();
    let driven = wait_for(addr_b, Duration::from_secs(90), "rig-b reached", |s| {
        s["state"] == "reached"
    })
    .await;
    eprintln!("rig-b reached its goal in {:?}", reached_at.elapsed());
    assert_eq!(
        driven["last_goal"]["id"].as_u64(),
        Some(goal_id),
        "{driven}"
    );
    assert_eq!(driven["last_goal"]["outcome"], "reached", "{driven}");
    assert!(
        driven["primitives_run"].as_u64().unwrap_or(0) >= 1,
        "rig-b reached without moving: {driven}"
    );
    let s = status(addr_a).await;
    assert_eq!(
        (s["goal"].is_null(), s["primitives_run"].as_u64()),
        (true, Some(0)),
        "rig-a moved: {s}"
    );
    // `/fleet/rigs` on rig-a lists both.
    let r = crate::daemon_common::http(addr_a, "GET", "/fleet/rigs", None, "").await;
    assert_eq!(r.status, 200);
    assert_eq!(r.json()["this_rig"], "rig-a");

    // Stopping rig-b is noticed by the fleet within 5 s (of the stop's start).
    let stopped = Instant::now();
    assert_eq!(b.wait(async {}).await, brittlestar::daemon::Outcome::Clean);
    let shut = stopped.elapsed();
    let gone = tokio::time::timeout(
        Duration::from_secs(5).saturating_sub(shut),
        view.wait_for(|v| {
            v.rigs.iter().any(|r| r.rig == "rig-b" && !r.live)
                && v.rigs.iter().any(|r| r.rig == "rig-a" && r.live)
        }),
    )
    .await
    .map(|r| r.is_ok());
    assert!(
        gone == Ok(true),
        "rig-b not shown gone (with rig-a live) within 5 s (its shutdown took {shut:?}): {:?}",
        *view.borrow()
    );
    eprintln!("rig-b gone after {:?}", stopped.elapsed());

    cancel.cancel();
    let _ = fleet_task.await;
    session.close().await.unwrap();
    assert_eq!(a.wait(async {}).await, brittlestar::daemon::Outcome::Clean);
}

/// Pose latency: camera frame capture (the pose's `stamp_ns`) to the sample at a
/// local subscriber, beside the part inside the daemon (capture to publication,
/// the sample's `age_ms`). Run:
/// `cargo test --workspace --test it zenoh_fleet::pose_latency -- --ignored --nocapture`
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "bench: prints the pose latency; run by hand (command above)"]
async fn pose_latency() {
    let p = free_port();
    let d = brittlestar::daemon::start(rig("rig-lat", p, &[]), "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    wait_ready(d.addr()).await;
    let session = brittlestar::zenoh::shell::open_session(&client(&[p]))
        .await
        .unwrap();
    let poses = session
        .declare_subscriber("brittlestar/rig-lat/pose")
        .await
        .unwrap();
    let n = 300;
    let (mut total_ms, mut inside_ms) = (Vec::with_capacity(n), Vec::with_capacity(n));
    while total_ms.len() < n {
        let (_, v) = next_json(&poses, Duration::from_secs(10), "pose").await;
        let now_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_nanos() as f64;
        total_ms.push((now_ns - v["stamp_ns"].as_f64().unwrap()) / 1e6);
        inside_ms.push(v["age_ms"].as_f64().unwrap());
    }
    let pct = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    println!(
        "pose latency over {n} poses, capture -> local Zenoh subscriber: p50 {:.2} ms, p99 {:.2} ms; \
         of which capture -> publication inside the daemon (age_ms, whole ms): p50 {:.0} ms, p99 {:.0} ms",
        pct(&mut total_ms, 0.5),
        pct(&mut total_ms, 0.99),
        pct(&mut inside_ms, 0.5),
        pct(&mut inside_ms, 0.99)
    );
    session.close().await.unwrap();
    assert_eq!(d.wait(async {}).await, brittlestar::daemon::Outcome::Clean);
}
