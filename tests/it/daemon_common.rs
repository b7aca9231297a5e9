//! What the daemon integration tests share: requests through the project's own
//! HTTP client over a real TCP socket, the test configuration (config/sim.toml with a 640x480
//! camera, recordings and the learned estimate in a temporary directory), and
//! polling of `GET /status`. Each daemon test module uses some of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use brittlestar::api_client::Client;
use brittlestar::config::Config;
use serde_json::Value;

pub struct Reply {
    pub status: u16,
    pub headers: String,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }
}

/// One request through the project's HTTP client ([`brittlestar::api_client`],
/// one connection per request); `extra` is header lines (`"Name: value\r\n"`...),
/// sent after the client's own `Host`, `Connection` and `Content-Type`.
pub async fn http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<&[u8]>,
    extra: &str,
) -> Reply {
    let headers: Vec<(&str, &str)> = extra
        .split("\r\n")
        .filter(|l| !l.is_empty())
        .map(|l| {
            l.split_once(':')
                .map(|(n, v)| (n.trim(), v.trim()))
                .unwrap_or_else(|| panic!("not a header line: {l:?}"))
        })
        .collect();
    let r = Client::from_addr(addr)
        .with_timeout(Duration::from_secs(60))
        .request(method, path, &headers, body.unwrap_or(b"").to_vec())
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    Reply {
        status: r.status,
        headers: r
            .headers
            .iter()
            .map(|(n, v)| format!("{n}: {}\r\n", v.to_str().unwrap_or("(not text)")))
            .collect(),
        body: r.body.to_vec(),
    }
}

/// A raw HTTP/1.1 response as read off a socket by the tests that send raw
/// (malformed or hostile) requests: status, header lines and the body as sent.
/// The daemon's refusals carry a `Content-Length`, never a chunked body.
pub fn parse_reply(buf: &[u8]) -> Reply {
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no header end in {:?}", String::from_utf8_lossy(buf)));
    let headers = String::from_utf8_lossy(&buf[..split]).to_string();
    let status: u16 = headers
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .expect("status");
    assert!(
        !headers
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked"),
        "a raw reply is read as sent, and this one is chunked: {headers}"
    );
    Reply {
        status,
        headers,
        body: buf[split + 4..].to_vec(),
    }
}

/// Runs the Python `script` on `path` (its `sys.argv[1]`) and parses the one JSON
/// object it prints: the recordings' checks by the `mcap` package, a reader this
/// project does not ship. `make deps` installs python3 and mcap, so either missing
/// fails the test.
pub fn python_json(script: &str, path: &Path) -> Value {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(path)
        .output()
        .unwrap_or_else(|e| panic!("python3 is needed for this check (`make deps`): {e}"));
    assert!(
        out.status.success(),
        "the Python mcap reader failed (`make deps` installs mcap): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object from Python")
}

/// The daemon on `cfg`, in this process, on a free port, once ready.
pub async fn ready_daemon(cfg: Config) -> (brittlestar::daemon::Daemon, std::net::SocketAddr) {
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().expect("an address"))
        .await
        .expect("the daemon starts");
    let addr = daemon.addr();
    wait_ready(addr).await;
    (daemon, addr)
}

/// `brittlestar run` on the shipped simulator config, on a free port.
pub fn sim_daemon_command() -> std::process::Command {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_brittlestar"));
    cmd.args([
        "run",
        "--config",
        "config/sim.toml",
        "--listen",
        "127.0.0.1:0",
    ]);
    cmd
}

/// The command ended with `code`; else its stderr says why.
pub fn assert_exit(out: &std::process::Output, code: i32) {
    assert_eq!(
        out.status.code(),
        Some(code),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn test_config(recordings: &Path) -> Config {
    // Parsed, not `Config::load`ed: the tests' daemons do not take a token from
    // the environment (`BRITTLESTAR_TOKEN`), so they behave the same wherever run.
    let path = Path::new("config/sim.toml");
    let text = std::fs::read_to_string(path).expect("config/sim.toml reads");
    let mut c = Config::parse(path, &text).expect("config/sim.toml parses");
    // A smaller camera keeps the tests light; the field of view is unchanged.
    c.camera.width_px = 640;
    c.camera.height_px = 480;
    c.camera.fx_px /= 2.0;
    c.camera.fy_px /= 2.0;
    c.recorder.dir = recordings.to_path_buf();
    // The learned estimate persists beside the test's recordings, not in the tree.
    c.planner.learned_state_file = Some(recordings.join("learned-primitives.json"));
    c
}

pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub async fn status(addr: std::net::SocketAddr) -> Value {
    http(addr, "GET", "/status", None, "").await.json()
}

pub async fn wait_for(
    addr: std::net::SocketAddr,
    within: Duration,
    what: &str,
    f: impl Fn(&Value) -> bool,
) -> Value {
    let t0 = Instant::now();
    loop {
        let s = status(addr).await;
        if f(&s) {
            return s;
        }
        assert!(
            t0.elapsed() < within,
            "timed out waiting for {what}; last status {s}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits (20 s at most) until what a goal needs is up: the link, the camera, the
/// floor calibration and a pose.
pub async fn wait_ready(addr: std::net::SocketAddr) -> Value {
    wait_ready_within(addr, Duration::from_secs(20)).await
}

/// [`wait_ready`] with another bound (several daemons on one machine).
pub async fn wait_ready_within(addr: std::net::SocketAddr, within: Duration) -> Value {
    wait_for(addr, within, "link, camera and calibration", |s| {
        s["link"]["state"] == "up"
            && s["camera"]["state"] == "ok"
            && s["calibration"]["state"] == "ok"
            && !s["pose"].is_null()
    })
    .await
}

/// `PUT /goal` with `body`, then waits (120 s at most) for `reached` within
/// `tolerance_m` after at least one primitive; returns that status.
pub async fn reach_goal(addr: std::net::SocketAddr, body: &[u8], tolerance_m: f64) -> Value {
    let r = http(addr, "PUT", "/goal", Some(body), "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let s = wait_for(addr, Duration::from_secs(120), "reached", |s| {
        s["state"] == "reached"
    })
    .await;
    let d = s["distance_m"].as_f64().unwrap();
    assert!(
        d <= tolerance_m + 1e-9,
        "reached at {d} m, tolerance {tolerance_m}"
    );
    assert!(s["primitives_run"].as_u64().unwrap() >= 1);
    s
}
