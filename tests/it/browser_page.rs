//! The live page in a real headless Chromium (Debian's /usr/bin/chromium, driven by
//! playwright-core from tests/browser/page.test.js).
//!
//! `page_against_fake_daemon` serves the real page (`web::routes()`, `web::events_route`)
//! next to `FakeDaemon`, a clearly-labelled test double of the daemon's JSON API
//! (status, goal, primitives, stop/resume, an annotated frame), so the page's own
//! behaviour is tested without the actors. `page_against_sim_daemon` runs the same
//! script against the real `brittlestar run` on the simulator.
//!
//! Needs: chromium (`scripts/install-deps.sh browser`), node and npm; the test runs
//! `npm ci` in tests/browser/ when node_modules is missing. Set
//! `BRITTLESTAR_SCREENSHOT=/abs/path.png` to keep a screenshot of the page.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::{Path as UrlPath, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use brittlestar::web;
use serde_json::{json, Value};
use tokio::sync::watch;

const CHROMIUM: &str = "/usr/bin/chromium";
const TANK: ([f64; 2], [f64; 2]) = ([-0.5, -0.3], [0.5, 0.3]);
/// The fake camera: 640x480, 600 px per metre, world origin at the image centre.
const PX_PER_M: f64 = 600.0;
const PHI_DEG: [f64; 5] = [90.0, 18.0, 306.0, 234.0, 162.0];

fn browser_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser")
}

/// Makes sure chromium and the node packages are there; a missing browser is a clear
/// failure, not a skip.
async fn prepare() {
    assert!(
        Path::new(CHROMIUM).exists(),
        "{CHROMIUM} is missing: install it with `scripts/install-deps.sh browser` (Debian's chromium)"
    );
    let dir = browser_dir();
    if !dir.join("node_modules/playwright-core").exists() {
        let out = tokio::process::Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund"])
            .current_dir(&dir)
            .output()
            .await
            .expect("npm runs (install node and npm)");
        assert!(
            out.status.success(),
            "npm ci in tests/browser failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// Runs the page script against `base`; panics with its whole output on failure.
async fn run_page_script(base: &str, token: Option<&str>, env: &[(&str, &str)]) {
    run_script("page.test.js", base, token, env).await;
}

/// Runs one script of tests/browser against `base`; panics with its whole output
/// on failure, else returns its stdout.
async fn run_script(script: &str, base: &str, token: Option<&str>, env: &[(&str, &str)]) -> String {
    let mut cmd = tokio::process::Command::new("node");
    cmd.arg(script)
        .current_dir(browser_dir())
        .env("BRITTLESTAR_URL", base)
        .envs(env.iter().copied())
        .kill_on_drop(true);
    if let Some(t) = token {
        cmd.env("BRITTLESTAR_TOKEN", t);
    }
    let out = tokio::time::timeout(Duration::from_secs(120), cmd.output())
        .await
        .expect("the browser script finishes within 120 s")
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    eprintln!("{stderr}");
    assert!(
        out.status.success(),
        "browser checks failed:\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains(" passed, 0 failed"), "{stdout}");
    stdout.into_owned()
}

// ---- FakeDaemon: a test double of the daemon's HTTP API --------------------------------

#[derive(Debug, Clone)]
struct FakeState {
    x: f64,
    y: f64,
    theta_deg: f64,
    goal: Option<(f64, f64)>,
    state: &'static str,
    on_mask: u32,
    primitives_run: u32,
    last_primitive: Option<Value>,
    estop: bool,
    /// A primitive being played: (leading limb, elapsed ticks).
    playing: Option<(usize, u32)>,
    by_hand: bool,
}

/// Test double of the daemon: the real page and the real SSE endpoint, in front of a
/// scripted robot that moves 2 cm per "primitive" and plays SMA masks while it does.
#[derive(Clone)]
struct FakeDaemon {
    s: Arc<Mutex<FakeState>>,
    tx: Arc<watch::Sender<Value>>,
}

const TICK: Duration = Duration::from_millis(50);
/// Ticks per fake primitive (1.5 s).
const PRIMITIVE_TICKS: u32 = 30;

impl FakeDaemon {
    fn new() -> (Self, watch::Receiver<Value>) {
        let s = FakeState {
            x: -0.15,
            y: -0.05,
            theta_deg: 10.0,
            goal: None,
            state: "idle",
            on_mask: 0,
            primitives_run: 0,
            last_primitive: None,
            estop: false,
            playing: None,
            by_hand: false,
        };
        let (tx, rx) = watch::channel(Value::Null);
        let d = Self {
            s: Arc::new(Mutex::new(s)),
            tx: Arc::new(tx),
        };
        d.publish();
        (d, rx)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, FakeState> {
        self.s.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn status(&self) -> Value {
        let s = self.lock().clone();
        let distance = s.goal.map(|(gx, gy)| (gx - s.x).hypot(gy - s.y));
        json!({
            "state": s.state,
            "pose": {"x_m": s.x, "y_m": s.y, "theta_deg": s.theta_deg, "age_ms": 40, "quality": 0.97},
            "goal": s.goal.map(|(x, y)| json!({"x_m": x, "y_m": y})),
            "distance_m": distance,
            "tolerance_m": 0.02,
            "primitives_run": s.primitives_run,
            "last_primitive": s.last_primitive,
            // Shapes as the daemon's src/http/api.rs; `tank`, `tolerance_m` and
            // `calibration.image_from_world` are the additions the page asks for.
            "link": {"state": "up", "detail": null, "port": "fake", "rtt_ms": 4.2, "reconnects": 0,
                     "frames_tx": 100, "frames_rx": 100, "frames_dropped": 0, "retries": 0, "timeouts": 0},
            "camera": {"state": "ok", "source": "test double", "frames": 100, "fps": 20.0, "frame_age_ms": 30},
            "calibration": {
                "state": "ok",
                "error_m": 0.0012,
                "markers_seen": 4,
                "image_from_world": [[PX_PER_M, 0.0, 320.0], [0.0, -PX_PER_M, 240.0], [0.0, 0.0, 1.0]]
            },
            "safety": {"on_mask": s.on_mask, "estop": s.estop, "trips": 0},
            "tank": {"min_m": TANK.0, "max_m": TANK.1},
        })
    }

    fn publish(&self) {
        let v = self.status();
        self.tx.send_replace(v);
    }

    fn tick(&self) {
        {
            let mut s = self.lock();
            if s.estop {
                s.on_mask = 0;
                s.playing = None;
            } else if let Some((limb, t)) = s.playing {
                // Swing-stance pattern: the two limbs either side of the leader, in two phases.
                let left = (limb + 1) % 5;
                let right = (limb + 4) % 5;
                let phase = t * 4 / PRIMITIVE_TICKS;
                s.on_mask = match phase {
                    0 => (0b0011 << (left * 4)) | (0b0011 << (right * 4)),
                    1 => (0b1100 << (left * 4)) | (0b1100 << (right * 4)),
                    2 => 0b0101 << (limb * 4),
                    _ => 0,
                };
                if t + 1 >= PRIMITIVE_TICKS {
                    let dir = (s.theta_deg + PHI_DEG[limb]).to_radians();
                    let (sx, sy) = (s.x, s.y);
                    s.x = (s.x + 0.023 * dir.cos()).clamp(TANK.0[0], TANK.1[0]);
                    s.y = (s.y + 0.023 * dir.sin()).clamp(TANK.0[1], TANK.1[1]);
                    s.theta_deg += 1.5;
                    s.primitives_run += 1;
                    let (mx, my) = (s.x - sx, s.y - sy);
                    s.last_primitive = Some(json!({
                        "name": format!("lead{limb}"),
                        "predicted_m": [0.05 * dir.cos(), 0.05 * dir.sin()],
                        "measured_m": [mx, my],
                        "outcome": "completed",
                        "duration_s": 1.5
                    }));
                    s.playing = None;
                    s.on_mask = 0;
                    if s.by_hand {
                        s.state = "idle";
                    }
                } else {
                    s.playing = Some((limb, t + 1));
                }
            } else if let Some((gx, gy)) = s.goal {
                let d = (gx - s.x).hypot(gy - s.y);
                if d < 0.02 {
                    s.state = "reached";
                } else {
                    // Greedy: the leading limb whose direction points closest to the goal.
                    let want = (gy - s.y).atan2(gx - s.x);
                    let limb = (0..5)
                        .min_by(|&a, &b| {
                            let da = angle_diff(want, (s.theta_deg + PHI_DEG[a]).to_radians());
                            let db = angle_diff(want, (s.theta_deg + PHI_DEG[b]).to_radians());
                            da.total_cmp(&db)
                        })
                        .unwrap_or(0);
                    s.state = "seeking";
                    s.by_hand = false;
                    s.playing = Some((limb, 0));
                }
            }
        }
        self.publish();
    }

    fn frame_jpeg(&self) -> Vec<u8> {
        let s = self.lock().clone();
        let mut img = image::RgbImage::from_pixel(640, 480, image::Rgb([38, 70, 96]));
        let to_px = |x: f64, y: f64| (320.0 + PX_PER_M * x, 240.0 - PX_PER_M * y);
        // Uneven light, so the frame is not flat.
        for (u, v, p) in img.enumerate_pixels_mut() {
            let shade = (f64::from(u) / 640.0 * 30.0 + f64::from(v) / 480.0 * 20.0) as u8;
            p.0 = [38 + shade, 70 + shade, 96 + shade];
        }
        let mut disc = |cx: f64, cy: f64, r: f64, c: [u8; 3]| {
            for v in (cy - r).max(0.0) as u32..((cy + r).min(479.0) as u32) {
                for u in (cx - r).max(0.0) as u32..((cx + r).min(639.0) as u32) {
                    if (f64::from(u) - cx).hypot(f64::from(v) - cy) <= r {
                        img.put_pixel(u, v, image::Rgb(c));
                    }
                }
            }
        };
        if let Some((gx, gy)) = s.goal {
            let (u, v) = to_px(gx, gy);
            disc(u, v, 9.0, [240, 210, 20]);
        }
        let (u, v) = to_px(s.x, s.y);
        disc(u, v, 18.0, [220, 110, 150]);
        let th = s.theta_deg.to_radians();
        disc(u + 10.0 * th.cos(), v - 10.0 * th.sin(), 4.0, [30, 200, 60]);
        disc(u - 10.0 * th.cos(), v + 10.0 * th.sin(), 4.0, [200, 30, 30]);
        let mut out = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80);
        img.write_with_encoder(enc).expect("JPEG encodes in memory");
        out
    }

    /// The fake API plus the real page. `token`: mutating endpoints need
    /// `Authorization: Bearer <token>` (401 otherwise), as the daemon off loopback.
    /// `events`: mount the real `/events` stream (without it the page must poll).
    fn router(
        self,
        rx: watch::Receiver<Value>,
        token: Option<&'static str>,
        events: bool,
    ) -> Router {
        let mutating = Router::new()
            .route("/goal", axum::routing::put(put_goal).delete(delete_goal))
            .route("/stop", post(stop))
            .route("/resume", post(resume))
            .route("/primitives/{name}/run", post(run_primitive))
            .route_layer(axum::middleware::from_fn(
                move |req: axum::extract::Request, next: axum::middleware::Next| async move {
                    let ok = token.is_none_or(|t| {
                        req.headers()
                            .get(header::AUTHORIZATION)
                            .and_then(|v| v.to_str().ok())
                            .is_some_and(|v| v == format!("Bearer {t}"))
                    });
                    if ok {
                        next.run(req).await
                    } else {
                        bad(
                            StatusCode::UNAUTHORIZED,
                            "this endpoint needs Authorization: Bearer <token>",
                        )
                    }
                },
            ));
        let api = Router::new()
            .route(
                "/status",
                get(|State(d): State<FakeDaemon>| async move { Json(d.status()) }),
            )
            .route("/primitives", get(primitives))
            .route("/frame.jpg", get(frame))
            // The page polls whether an experiment waits for "ready" (nothing does).
            .route(
                "/experiment",
                get(|| async { Json(json!({"waiting_for_ready": false, "ready": false})) }),
            )
            .merge(mutating)
            .with_state(self);
        let app = api.merge(web::routes());
        if events {
            app.merge(web::events_route(rx))
        } else {
            app
        }
    }
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

fn bad(status: StatusCode, msg: &str) -> Response {
    (
        status,
        Json(json!({"error": "bad_request", "message": msg})),
    )
        .into_response()
}

async fn put_goal(State(d): State<FakeDaemon>, body: Json<Value>) -> Response {
    let (Some(x), Some(y)) = (body["x_m"].as_f64(), body["y_m"].as_f64()) else {
        return bad(
            StatusCode::UNPROCESSABLE_ENTITY,
            "goal needs x_m and y_m (metres)",
        );
    };
    if !(TANK.0[0]..=TANK.1[0]).contains(&x) || !(TANK.0[1]..=TANK.1[1]).contains(&y) {
        return bad(StatusCode::UNPROCESSABLE_ENTITY, "goal outside the tank");
    }
    {
        let mut s = d.lock();
        s.goal = Some((x, y));
        s.state = "seeking";
    }
    d.publish();
    Json(d.status()).into_response()
}

async fn delete_goal(State(d): State<FakeDaemon>) -> Response {
    {
        let mut s = d.lock();
        s.goal = None;
        if !s.estop {
            // The primitive in flight finishes first (as the real executor does).
            s.by_hand = true;
            if s.playing.is_none() {
                s.state = "idle";
            }
        }
    }
    d.publish();
    StatusCode::NO_CONTENT.into_response()
}

async fn stop(State(d): State<FakeDaemon>) -> Response {
    {
        let mut s = d.lock();
        s.estop = true;
        s.state = "estop";
        s.on_mask = 0;
        s.playing = None;
    }
    d.publish();
    Json(json!({"ok": true, "state": "estop"})).into_response()
}

async fn resume(State(d): State<FakeDaemon>) -> Response {
    {
        let mut s = d.lock();
        s.estop = false;
        s.state = if s.goal.is_some() { "seeking" } else { "idle" };
    }
    d.publish();
    Json(json!({"ok": true, "state": d.lock().state})).into_response()
}

async fn primitives() -> Json<Value> {
    Json(json!((0..5)
        .map(|i| json!({"name": format!("lead{i}"), "phi_deg": PHI_DEG[i], "displacement_m": 0.05, "duration_s": 1.5, "steps": 4}))
        .collect::<Vec<_>>()))
}

async fn run_primitive(State(d): State<FakeDaemon>, UrlPath(name): UrlPath<String>) -> Response {
    let Some(limb) = name
        .strip_prefix("lead")
        .and_then(|n| n.parse::<usize>().ok())
        .filter(|&n| n < 5)
    else {
        return bad(StatusCode::NOT_FOUND, "unknown primitive");
    };
    {
        let mut s = d.lock();
        if s.state != "idle" || s.playing.is_some() {
            return bad(
                StatusCode::CONFLICT,
                "a primitive runs by hand only when idle",
            );
        }
        s.state = "seeking";
        s.by_hand = true;
        s.playing = Some((limb, 0));
    }
    d.publish();
    (
        StatusCode::ACCEPTED,
        Json(json!({"ok": true, "state": "seeking"})),
    )
        .into_response()
}

async fn frame(State(d): State<FakeDaemon>) -> Response {
    (
        [
            (header::CONTENT_TYPE, "image/jpeg"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        d.frame_jpeg(),
    )
        .into_response()
}

/// Serves a fresh FakeDaemon on a loopback port; its tasks end when this is dropped.
struct FakeServer {
    base: String,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        self.tasks.iter().for_each(tokio::task::JoinHandle::abort);
    }
}

async fn serve_fake(token: Option<&'static str>, events: bool) -> FakeServer {
    let (daemon, rx) = FakeDaemon::new();
    let ticker = daemon.clone();
    let tick_task = tokio::spawn(async move {
        let mut iv = tokio::time::interval(TICK);
        loop {
            iv.tick().await;
            ticker.tick();
        }
    });
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind loopback");
    let addr = listener.local_addr().expect("local addr");
    let app = daemon.router(rx, token, events);
    let server = tokio::spawn(async move {
        let _ = axum::serve(listener, app).await;
    });
    FakeServer {
        base: format!("http://{addr}"),
        tasks: vec![tick_task, server],
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn page_against_fake_daemon() {
    prepare().await;
    let fake = serve_fake(None, true).await;
    run_page_script(&fake.base, None, &[("BRITTLESTAR_EXPECT_TRANSPORT", "sse")]).await;
}

/// With a token configured, every mutating call the page makes carries it (the fake
/// answers 401 otherwise, and the goal click would not show up in /status).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn page_sends_the_bearer_token() {
    prepare().await;
    let fake = serve_fake(Some("s3cret-token"), true).await;
    run_page_script(
        &fake.base,
        Some("s3cret-token"),
        &[("BRITTLESTAR_SEEK_MS", "500")],
    )
    .await;
}

/// Without `/events` the page falls back to polling `/status` and still works.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn page_polls_when_there_is_no_event_stream() {
    prepare().await;
    let fake = serve_fake(None, false).await;
    run_page_script(
        &fake.base,
        None,
        &[
            ("BRITTLESTAR_EXPECT_TRANSPORT", "poll"),
            ("BRITTLESTAR_SEEK_MS", "500"),
            // Chromium reports the refused event stream on the console: expected here.
            ("BRITTLESTAR_ALLOW_CONSOLE", "/events|EventSource"),
        ],
    )
    .await;
}

// ---- the real daemon on the simulator ------------------------------------------------

/// `GET path` on `addr` with a bare HTTP/1.1 request; returns the status code.
async fn http_status(addr: std::net::SocketAddr, path: &str) -> std::io::Result<u16> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await?;
    s.write_all(
        format!("GET {path} HTTP/1.1\r\nhost: {addr}\r\nconnection: close\r\n\r\n").as_bytes(),
    )
    .await?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await?;
    let head = String::from_utf8_lossy(&buf);
    head.split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("not an HTTP answer: {head:.80}")))
}

/// config/sim.toml with its recordings sent to a scratch directory (not the work tree)
/// and its relative include made absolute.
fn sim_config_with_scratch_recordings() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/sim.toml")).expect("config/sim.toml");
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("browser-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let mut out = String::new();
    let (mut include, mut recordings) = (false, false);
    for line in text.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        if key == "include" && !include {
            out.push_str(&format!(
                "include = {:?}\n",
                root.join("config/primitives.toml").display().to_string()
            ));
            include = true;
        } else if key == "dir" && line.contains("recordings") && !recordings {
            out.push_str(&format!(
                "dir = {:?}\n",
                dir.join("recordings").display().to_string()
            ));
            recordings = true;
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    assert!(
        include && recordings,
        "config/sim.toml changed shape: update this test's rewrite"
    );
    let file = dir.join("sim.toml");
    std::fs::write(&file, out).expect("write scratch config");
    file
}

/// The page against `brittlestar run` on the simulator (config/sim.toml).
///
/// The daemon's `http::router` mounts `web::routes()` and `web::events_route_map`.
/// Run alone with `cargo test --test it browser_page::page_against_sim_daemon`; set
/// `BRITTLESTAR_SCREENSHOT=$PWD/docs/page.png` to refresh the committed screenshot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn page_against_sim_daemon() {
    prepare().await;
    let (child, addr) = start_sim_daemon().await;
    run_page_script(
        &format!("http://{addr}"),
        None,
        &[("BRITTLESTAR_WAYPOINTS", "1"), ("BRITTLESTAR_READY", "1")],
    )
    .await;
    stop_sim_daemon(child).await;
}

/// The page's colour tuning against `brittlestar run` on the simulator (720p):
/// tests/browser/tuning.test.js clicks the red floor marker and drags a box
/// around it on the panel's canvas, then over bare floor. The thresholds the page
/// shows must track that marker: the library's tracker with them, on the raw
/// frame, finds it alone within 1 px of where the floor calibration puts it; the
/// floor box must be refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tuning_panel_against_sim_daemon() {
    use crate::tuning::{assert_tracks, floor_px, raw_frame, BARE_FLOOR_M, RED_MARKER_M};
    prepare().await;
    let (child, addr) = start_sim_daemon().await;
    let status = crate::daemon_common::status(addr).await;
    let (mx, my) = floor_px(&status, RED_MARKER_M);
    let (fx, fy) = floor_px(&status, BARE_FLOOR_M);
    let marker = format!("{mx:.2},{my:.2},25");
    let floor = format!("{},{},24,24", fx.round() - 12.0, fy.round() - 12.0);
    let out = run_script(
        "tuning.test.js",
        &format!("http://{addr}"),
        None,
        &[
            ("BRITTLESTAR_MARKER", marker.as_str()),
            ("BRITTLESTAR_BACKGROUND", floor.as_str()),
        ],
    )
    .await;
    let json = out
        .lines()
        .find_map(|l| l.strip_prefix("TUNING_PROPOSAL "))
        .unwrap_or_else(|| panic!("the script printed no proposal:\n{out}"));
    let proposal: Value = serde_json::from_str(json).expect("the proposal is JSON");
    let (bgr, w, h) = raw_frame(addr, "").await;
    assert_eq!((w, h), (1280, 720));
    assert_tracks(&proposal, &bgr, w, h, (mx, my));
    stop_sim_daemon(child).await;
}

/// `brittlestar run` on config/sim.toml (scratch recordings), on a free loopback
/// port, once it is ready.
async fn start_sim_daemon() -> (tokio::process::Child, std::net::SocketAddr) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port();
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let config = sim_config_with_scratch_recordings();
    let mut child = tokio::process::Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .args(["run", "--config"])
        .arg(&config)
        .arg("--listen")
        .arg(addr.to_string())
        .kill_on_drop(true)
        .spawn()
        .expect("brittlestar run starts");
    // Ready: frames flowing, link up, calibrated.
    let mut ready = false;
    for _ in 0..300 {
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the daemon exited early: {status}");
        }
        if matches!(http_status(addr, "/readyz").await, Ok(200)) {
            ready = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    assert!(
        ready,
        "the daemon did not become ready on {addr} within 60 s"
    );
    (child, addr)
}

async fn stop_sim_daemon(mut child: tokio::process::Child) {
    if let Some(pid) = child.id() {
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status();
    }
    let _ = tokio::time::timeout(Duration::from_secs(5), child.wait()).await;
}

/// The one-line mount the daemon's router needs type-checks against its real types
/// (`http::AppState`, `status::StatusSnapshot`). Not called: compiling is the test.
#[allow(dead_code)]
fn mounts_on_the_daemon_router(
    status: watch::Receiver<brittlestar::status::StatusSnapshot>,
) -> Router<brittlestar::http::AppState> {
    web::routes().merge(web::events_route_map(
        status,
        |s: &brittlestar::status::StatusSnapshot| {
            serde_json::to_value(s.at(std::time::Instant::now())).unwrap_or(Value::Null)
        },
    ))
}
