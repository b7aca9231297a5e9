//! Faults and the floating goal against the real daemon on the simulator (robot
//! behind a pty, frames rendered and read by the real tracker, HTTP on port 0):
//! a goal ball moving along `[camera.goal_path]` is followed; a link cut
//! mid-primitive leaves the robot all-off, then reconnects and the run goes on; a
//! hand over the robot (pose lost) pauses with all-off and the run resumes; a
//! panicking actor takes the shutdown path (all-off acknowledged) and the daemon
//! ends as failed; the systemd watchdog pings (real `NOTIFY_SOCKET` datagrams
//! from the real binary) stop when any actor is wedged, and only then.

use std::time::{Duration, Instant};

use crate::daemon_common::{http, temp_dir, test_config, wait_for};
use brittlestar::sim::GoalPath;
use serde_json::Value;

/// One request; the status code and the JSON body.
async fn call(addr: std::net::SocketAddr, method: &str, path: &str, body: &[u8]) -> (u16, Value) {
    let r = http(addr, method, path, Some(body), "").await;
    (r.status, r.json())
}

/// A daemon on the simulator that sees the robot (link up, camera, pose); with
/// the in-process simulator's fault hooks.
async fn seeing(
    name: &str,
) -> (
    brittlestar::daemon::Daemon,
    std::net::SocketAddr,
    brittlestar::sim::device::SimFaults,
) {
    let rec = temp_dir(name);
    let daemon = brittlestar::daemon::start(test_config(&rec), "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    let faults = daemon.sim_faults().expect("in-process simulator").clone();
    wait_for(addr, Duration::from_secs(20), "link, camera, pose", |s| {
        s["link"]["state"] == "up" && s["camera"]["state"] == "ok" && !s["pose"].is_null()
    })
    .await;
    (daemon, addr, faults)
}

/// A daemon on the simulator, seeking the goal (0.25, -0.1) once it sees the
/// robot; with the in-process simulator's fault hooks.
async fn seeking(
    name: &str,
) -> (
    brittlestar::daemon::Daemon,
    std::net::SocketAddr,
    brittlestar::sim::device::SimFaults,
) {
    let (daemon, addr, faults) = seeing(name).await;
    let (code, body) = call(addr, "PUT", "/goal", br#"{"x_m":0.25,"y_m":-0.1}"#).await;
    assert_eq!(code, 200, "{body}");
    (daemon, addr, faults)
}

/// The goal ball drifts slowly along a line ahead of the robot; with
/// `{"follow":"goal_marker"}` the daemon sees it only in the rendered frames (the
/// distance is null until the tracker finds the ball) and closes in on it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_floating_goal_is_followed() {
    let rec = temp_dir("follow");
    let mut cfg = test_config(&rec);
    cfg.camera.goal_path = Some(GoalPath::Line {
        from_m: [0.11, 0.03],
        to_m: [0.17, 0.03],
        speed_m_s: 0.004,
        back_and_forth: true,
    });
    let tolerance = cfg.planner.tolerance_m;
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    wait_for(addr, Duration::from_secs(20), "link, camera, pose", |s| {
        s["link"]["state"] == "up" && s["camera"]["state"] == "ok" && !s["pose"].is_null()
    })
    .await;
    let (code, body) = call(addr, "PUT", "/goal", br#"{"follow":"goal_marker"}"#).await;
    assert_eq!(code, 200, "{body}");
    let first = wait_for(addr, Duration::from_secs(10), "the ball seen", |s| {
        s["distance_m"].is_f64()
    })
    .await;
    assert_eq!(
        first["goal"],
        serde_json::json!({"follow":"goal_marker"}),
        "{first}"
    );
    let d0 = first["distance_m"].as_f64().unwrap();
    assert!(d0 > 0.08, "the ball starts ahead of the robot: {first}");
    let progress = 0.03;
    let s = wait_for(
        addr,
        Duration::from_secs(75),
        "the robot closing in on the moving ball",
        |s| s["state"] == "reached" || s["distance_m"].as_f64().is_some_and(|d| d <= d0 - progress),
    )
    .await;
    eprintln!(
        "follow: {d0:.3} m -> {} m after {} primitives, state {}",
        s["distance_m"], s["primitives_run"], s["state"]
    );
    assert_eq!(
        s["goal"],
        serde_json::json!({"follow":"goal_marker"}),
        "{s}"
    );
    assert!(s["primitives_run"].as_u64().unwrap_or(0) >= 1, "{s}");
    if s["state"] == "reached" {
        assert!(s["distance_m"].as_f64().unwrap() <= tolerance + 1e-9, "{s}");
    }
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}

/// The robot's cable is pulled mid-primitive (no bytes either way): the robot's
/// own lease turns its gates off, the daemon sees the silence and reports the link
/// down; plugged back, the link comes up again and the run goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_link_cut_mid_run_ends_all_off_then_reconnects_and_the_run_goes_on() {
    let (daemon, addr, faults) = seeking("cut").await;
    wait_for(addr, Duration::from_secs(20), "SMAs on", |s| {
        s["safety"]["on_mask"].as_u64().unwrap_or(0) != 0
    })
    .await;
    // The device publishes its gates every 10 ms: poll, bounded.
    let t0 = Instant::now();
    while faults.gates().is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(2),
            "the robot's gates never followed the host"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    faults.unplug();
    // The robot alone: its lease runs out with nobody renewing it.
    let t0 = Instant::now();
    while !faults.gates().is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(4),
            "the robot kept SMAs on with its host gone: {:?}",
            faults.gates()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let down = wait_for(
        addr,
        Duration::from_secs(6),
        "the link reported down",
        |s| s["link"]["state"] != "up",
    )
    .await;
    // (`safety.on_mask` is the last mask the robot acknowledged; while the link
    // is down it is not updated, so the robot's own gates are the ground truth.)
    assert!(faults.gates().is_empty(), "the robot is on again: {down}");
    let before = down["primitives_run"].as_u64().unwrap_or(0);
    faults.plug();
    wait_for(addr, Duration::from_secs(15), "the link back up", |s| {
        s["link"]["state"] == "up"
    })
    .await;
    let s = wait_for(addr, Duration::from_secs(40), "the run going on", |s| {
        s["state"] == "reached" || s["primitives_run"].as_u64().unwrap_or(0) > before + 1
    })
    .await;
    assert!(
        s["link"]["reconnects"].as_u64().unwrap_or(0) >= 1,
        "no reconnect counted: {s}"
    );
    eprintln!(
        "after the cut: {} primitives (was {before}), state {}, link {}",
        s["primitives_run"], s["state"], s["link"]
    );
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}

/// A hand covers the robot mid-run: the tracker loses its dots, the daemon pauses
/// and the robot ends all-off; uncovered, the run resumes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_pose_pauses_all_off_and_the_run_resumes() {
    let (daemon, addr, faults) = seeking("cover").await;
    wait_for(addr, Duration::from_secs(20), "SMAs on", |s| {
        s["safety"]["on_mask"].as_u64().unwrap_or(0) != 0
    })
    .await;
    faults.cover_robot();
    let paused = wait_for(addr, Duration::from_secs(5), "paused", |s| {
        s["state"] == "paused"
    })
    .await;
    let t0 = Instant::now();
    while !faults.gates().is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(4),
            "SMAs still on with the robot out of sight: {:?}",
            faults.gates()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    wait_for(addr, Duration::from_secs(4), "all-off acknowledged", |s| {
        s["safety"]["on_mask"] == 0 && s["state"] == "paused"
    })
    .await;
    let before = paused["primitives_run"].as_u64().unwrap_or(0);
    faults.uncover();
    let s = wait_for(addr, Duration::from_secs(40), "the run resumed", |s| {
        s["state"] == "reached" || s["primitives_run"].as_u64().unwrap_or(0) > before + 1
    })
    .await;
    eprintln!(
        "after the hand: {} primitives (was {before}), state {}",
        s["primitives_run"], s["state"]
    );
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}

/// A panic in the mission actor mid-primitive (injected): the supervisor takes the
/// shutdown path, the robot acknowledges all-off, and the daemon ends as failed
/// (the binary maps that to a non-zero exit).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_actor_ends_the_daemon_all_off_as_failed() {
    let (daemon, addr, faults) = seeking("panic").await;
    let t0 = Instant::now();
    while faults.gates().is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the robot never turned an SMA on"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let on = faults.gates();
    daemon.inject_mission_panic().await;
    let outcome = tokio::time::timeout(
        Duration::from_secs(5),
        daemon.wait(std::future::pending::<()>()),
    )
    .await
    .expect("the daemon did not shut down after the panic");
    match &outcome {
        brittlestar::daemon::Outcome::Failed(why) => {
            assert!(why.contains("mission"), "{why}")
        }
        other => panic!("a panic ended the daemon as {other:?}"),
    }
    assert!(
        faults.gates().is_empty(),
        "SMAs {:?} left on after the panic (were {on:?})",
        faults.gates()
    );
    // The HTTP API is gone with the rest.
    assert!(tokio::net::TcpStream::connect(addr).await.is_err());
}

/// What the `brittlestar` binary sent on its `NOTIFY_SOCKET`: every datagram
/// with the time it arrived, observed until `quiet` passed without a
/// `WATCHDOG=1` after the first one or `give_up` ran out; and its stderr.
fn notify_datagrams(
    wedge: Option<&str>,
    quiet: Duration,
    give_up: Duration,
) -> (Vec<(Instant, String)>, String) {
    use std::io::Read;
    let dir = temp_dir(&format!(
        "notify-{}",
        wedge.unwrap_or("none").replace('@', "-")
    ));
    let sock = dir.join("notify.sock");
    let _ = std::fs::remove_file(&sock);
    let rx = std::os::unix::net::UnixDatagram::bind(&sock).expect("bind the notify socket");
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let mut cmd = crate::daemon_common::sim_daemon_command();
    cmd.env("NOTIFY_SOCKET", &sock)
        .env("WATCHDOG_USEC", "1000000")
        .env("RUST_LOG", "info")
        .env_remove("BRITTLESTAR_TEST_WEDGE")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    if let Some(w) = wedge {
        cmd.env("BRITTLESTAR_TEST_WEDGE", w);
    }
    let mut child = cmd.spawn().expect("start the daemon");
    let mut stderr = child.stderr.take().expect("stderr");
    let log = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let mut got = Vec::new();
    let mut last_ping: Option<Instant> = None;
    let mut buf = [0u8; 512];
    while start.elapsed() < give_up {
        if last_ping.is_some_and(|t| t.elapsed() >= quiet) {
            break;
        }
        if let Ok(n) = rx.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).to_string();
            if text.contains("WATCHDOG=1") {
                last_ping = Some(Instant::now());
            }
            got.push((Instant::now(), text));
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let log = log.join().unwrap_or_default();
    let _ = std::fs::remove_dir_all(&dir);
    (got, log)
}

fn pings(got: &[(Instant, String)]) -> Vec<Instant> {
    got.iter()
        .filter(|(_, t)| t.contains("WATCHDOG=1"))
        .map(|(at, _)| *at)
        .collect()
}

/// Control: with every actor healthy the pings keep coming (so the wedge
/// tests below can fail): no 6 s gap in 15 s.
#[test]
fn healthy_daemon_keeps_pinging_the_watchdog() {
    let (got, log) = notify_datagrams(None, Duration::from_secs(6), Duration::from_secs(15));
    assert!(
        got.iter().any(|(_, t)| t.contains("READY=1")),
        "{got:?}\n{log}"
    );
    let p = pings(&got);
    assert!(p.len() >= 5, "{} pings: {got:?}\n{log}", p.len());
    let last = *p.last().expect("a ping");
    assert!(
        last.elapsed() < Duration::from_secs(6),
        "the pings stopped though nothing was wedged\n{log}"
    );
    assert!(!log.contains("health:"), "{log}");
}

fn wedged_actor_stops_the_pings(actor: &str, names: &str) {
    let (got, log) = notify_datagrams(
        Some(&format!("{actor}@3000")),
        Duration::from_secs(6),
        Duration::from_secs(60),
    );
    let p = pings(&got);
    assert!(!p.is_empty(), "pings before the wedge: {got:?}\n{log}");
    let last = *p.last().expect("a ping");
    assert!(
        last.elapsed() >= Duration::from_secs(6),
        "the pings went on after the {actor} was wedged\n{log}"
    );
    assert!(
        log.contains("health:") && log.contains(names),
        "the log names the failed actor ({names}):\n{log}"
    );
    assert!(log.contains("health: all-off"), "all-off first:\n{log}");
}

#[test]
fn a_wedged_vision_thread_stops_the_watchdog_pings() {
    wedged_actor_stops_the_pings("vision", "camera thread");
}

#[test]
fn a_wedged_mission_actor_stops_the_watchdog_pings() {
    wedged_actor_stops_the_pings("mission", "mission actor");
}

#[test]
fn a_link_that_never_reconnects_stops_the_watchdog_pings() {
    wedged_actor_stops_the_pings("link", "without reconnecting");
}

/// An e-stop does not wait for the mission actor: `POST /stop` latches the
/// safety supervisor, hands the link an all-off itself and is answered at once.
/// A primitive is run by hand; once its SMAs are on, the actor is stalled
/// (blocked, as under a slow disk) for longer than the whole primitive lasts, and
/// the stop is sent. The 200 comes while the actor is still stalled (the status
/// already says `estop`, and the primitive has no outcome yet); the robot goes
/// all-off and no SMA comes on again; and the primitive's recorded outcome is that
/// the executor aborted on the e-stop's latch. Without the direct path the robot
/// would go off anyway, but for another reason: the stalled actor stops vouching
/// for the pose, so the supervisor trips on a stale pose (and had the primitive
/// been shorter than that, its own closing all-off would have ended it). The
/// outcome is what tells the paths apart: with `EstopPath::trip` disabled this
/// test fails on it (`faulted`, `stale_pose`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_reaches_the_robot_while_the_mission_actor_is_busy() {
    let (daemon, addr, faults) = seeing("estop-busy").await;
    let (name, duration_s) = first_primitive(addr).await;
    let (code, body) = call(addr, "POST", &format!("/primitives/{name}/run"), b"").await;
    assert_eq!(code, 200, "{body}");
    let t0 = Instant::now();
    while faults.gates().is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(10), "no SMA came on");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    // Longer than the whole primitive: left alone, it ends during the stall.
    let stall = Duration::from_secs_f64(duration_s) + Duration::from_millis(1500);
    daemon.inject_mission_stall(stall).await;
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let ack: Value = serde_json::from_slice(&r.body).expect("a JSON ack");
    assert_eq!(ack["state"], "estop", "{ack}");
    // Answered while the actor is stalled: it has not recorded the primitive's end.
    let (_, s) = call(addr, "GET", "/status", b"").await;
    assert_eq!(
        (&s["state"], &s["safety"]["estop"]),
        (&serde_json::json!("estop"), &serde_json::json!(true)),
        "{s}"
    );
    assert!(s["last_primitive"].is_null(), "{s}");
    // Off, and never on again until the actor has recorded the primitive's end.
    let mut off = false;
    let t1 = Instant::now();
    for i in 0u64.. {
        let g = faults.gates();
        if g.is_empty() {
            off = true;
        } else {
            assert!(
                !off,
                "an SMA came on again after the e-stop's all-off: {g:?}"
            );
        }
        if i % 25 == 0 {
            let (_, s) = call(addr, "GET", "/status", b"").await;
            if s["last_primitive"]["name"] == name.as_str() {
                break;
            }
            assert_eq!(
                s["state"], "estop",
                "the status left estop before the actor took it: {s}"
            );
        }
        assert!(
            t1.elapsed() < stall + Duration::from_secs(10),
            "the primitive never ended"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    assert!(off, "the robot never went off");
    let s = wait_for(
        addr,
        Duration::from_secs(10),
        "the primitive's outcome",
        |s| s["state"] == "estop" && s["last_primitive"]["name"] == name.as_str(),
    )
    .await;
    // The typed outcome of the status document: faulted, on the e-stop's latch.
    assert_eq!(
        (
            &s["last_primitive"]["outcome"],
            &s["last_primitive"]["outcome_detail"]
        ),
        (
            &serde_json::json!(brittlestar::status::PrimitiveOutcome::Faulted.as_str()),
            &serde_json::json!(brittlestar::safety::TripReason::EStop.as_str())
        ),
        "the e-stop did not stop the primitive while the actor was stalled: {s}"
    );
    assert!(faults.gates().is_empty(), "{s}");
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}

/// The library's first primitive (`GET /primitives`, answered by the mission
/// actor): its name and duration.
async fn first_primitive(addr: std::net::SocketAddr) -> (String, f64) {
    let (code, list) = call(addr, "GET", "/primitives", b"").await;
    assert_eq!(code, 200, "{list}");
    let name = list[0]["name"].as_str().expect("a primitive").to_string();
    (name, list[0]["duration_s"].as_f64().expect("a duration"))
}

/// `brittlestar_masks_sent_total` from `GET /metrics`.
async fn masks_sent(addr: std::net::SocketAddr) -> u64 {
    let r = http(addr, "GET", "/metrics", None, "").await;
    assert_eq!(r.status, 200);
    let text = String::from_utf8_lossy(&r.body).into_owned();
    text.lines()
        .find_map(|l| l.strip_prefix("brittlestar_masks_sent_total "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no masks_sent counter in:\n{text}"))
}

/// A resume that waits in the mission actor's queue behind a busy turn, with a
/// newer stop pressed after it, must not release that newer stop. The robot is
/// e-stopped and the stop taken; the actor is stalled; a resume, a primitive run
/// by hand and a second stop are sent in that order, 250 ms apart within a
/// 1.5 s stall (the pauses only order the requests; nothing here is timed). The
/// stop's direct path pulls the line at once; the other two wait for the actor.
/// When the actor comes back it takes the resume, then the run, then the stop:
/// the resume releases only the first pull, so the run meets a supervisor
/// latched by the newer stop: it ends `faulted`, `estop`, and not one mask
/// reaches the link (the masks-sent counter does not move, no SMA comes on).
/// With the old rule (any resume released the line) the supervisor was not
/// latched: after this stall the run tripped on the link's silence instead
/// (`link_lost`), and after a stall shorter than the safety timeouts its first
/// mask reached the link before the queued stop was taken (both seen).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resume_queued_before_a_newer_stop_does_not_release_it() {
    let (daemon, addr, faults) = seeing("resume-before-stop").await;
    let (name, _) = first_primitive(addr).await;
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    // Answered by the actor behind the first stop: it has taken that stop.
    first_primitive(addr).await;
    let before = masks_sent(addr).await;
    // The actor is busy; the hook is taken before the requests below arrive
    // (the pause only lets it be read first, it is not a measured time).
    daemon
        .inject_mission_stall(Duration::from_millis(1500))
        .await;
    tokio::time::sleep(Duration::from_millis(250)).await;
    let resume = tokio::spawn(async move { http(addr, "POST", "/resume", None, "").await });
    tokio::time::sleep(Duration::from_millis(250)).await;
    let run = tokio::spawn({
        let path = format!("/primitives/{name}/run");
        async move { http(addr, "POST", &path, None, "").await }
    });
    tokio::time::sleep(Duration::from_millis(250)).await;
    let r = http(addr, "POST", "/stop", None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let resumed = resume.await.expect("the resume's task");
    assert_eq!(
        resumed.status,
        200,
        "the resume (taken before the newer stop) is accepted: {}",
        String::from_utf8_lossy(&resumed.body)
    );
    let ran = run.await.expect("the run's task");
    // Taken between the resume and the newer stop, the run starts: its masks
    // meet the latch, and its outcome is that e-stop.
    assert_eq!(ran.status, 200, "{}", String::from_utf8_lossy(&ran.body));
    let s = wait_for(addr, Duration::from_secs(10), "the run's end", |s| {
        s["last_primitive"]["name"] == name.as_str() && s["primitive_running"] == false
    })
    .await;
    assert_eq!(
        masks_sent(addr).await,
        before,
        "a mask reached the link after the second stop was pressed: {s}"
    );
    assert_eq!(
        (&s["state"], &s["last_primitive"]["outcome_detail"]),
        (
            &serde_json::json!("estop"),
            &serde_json::json!(brittlestar::safety::TripReason::EStop.as_str())
        ),
        "{s}"
    );
    assert_eq!(s["safety"]["estop"], true, "{s}");
    assert!(faults.gates().is_empty(), "{s}");
    // A resume after the newer stop releases the line: masks go again.
    let (code, body) = call(addr, "POST", "/resume", b"").await;
    assert_eq!(code, 200, "{body}");
    let (code, body) = call(addr, "POST", &format!("/primitives/{name}/run"), b"").await;
    assert_eq!(code, 200, "{body}");
    let runs = s["primitives_run"].as_u64().expect("a count");
    let s = wait_for(
        addr,
        Duration::from_secs(30),
        "the run after the resume",
        |s| s["primitives_run"].as_u64() == Some(runs + 1) && s["primitive_running"] == false,
    )
    .await;
    assert_eq!(
        s["last_primitive"]["outcome"],
        brittlestar::status::PrimitiveOutcome::Completed.as_str(),
        "{s}"
    );
    assert!(
        masks_sent(addr).await > before,
        "no mask went out after the resume: {s}"
    );
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}
