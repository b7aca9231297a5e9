//! The real `brittlestar` binary: a bad config exits 2 naming file, line and key
//! before anything starts; SIGTERM during a run exits 0 after an acknowledged
//! all-off; a recording cut by SIGKILL still reads in the Python `mcap` reader.

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_brittlestar")
}

#[test]
fn bad_config_exits_2_with_file_line_and_key() {
    let dir = std::env::temp_dir().join(format!("bs-badcfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    let good = std::fs::read_to_string("config/sim.toml").unwrap();
    let bad = good.replace("heartbeat_ms = 200", "heartbeat_ms = 0");
    assert_ne!(good, bad, "config/sim.toml has no heartbeat_ms = 200 line");
    let line = bad
        .lines()
        .position(|l| l.starts_with("heartbeat_ms = 0"))
        .unwrap()
        + 1;
    std::fs::write(&file, bad).unwrap();
    let out = Command::new(bin())
        .args(["run", "--config"])
        .arg(&file)
        .args(["--listen", "127.0.0.1:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("bad.toml:{line}")) && err.contains("link.heartbeat_ms"),
        "{err}"
    );
}

struct Child {
    child: std::process::Child,
    addr: String,
}

fn start() -> Child {
    let mut child = Command::new(bin())
        .args([
            "run",
            "--config",
            "config/sim.toml",
            "--listen",
            "127.0.0.1:0",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let first = lines.next().unwrap().unwrap();
    let addr = first.rsplit("http://").next().unwrap().trim().to_string();
    std::thread::spawn(move || for _ in lines {});
    Child { child, addr }
}

fn get(addr: &str, method: &str, path: &str, body: &str) -> String {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "{method} {path} HTTP/1.1\r\nHost: t\r\nConnection: close\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{body}", body.len()).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

fn json_body(reply: &str) -> serde_json::Value {
    let body = reply.split("\r\n\r\n").nth(1).unwrap_or("");
    serde_json::from_str(body).unwrap_or(serde_json::Value::Null)
}

fn wait_status(
    addr: &str,
    within: Duration,
    f: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let s = json_body(&get(addr, "GET", "/status", ""));
        if f(&s) {
            return s;
        }
        assert!(t0.elapsed() < within, "timed out; last {s}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigterm_mid_primitive_exits_cleanly_after_an_acknowledged_all_off() {
    let mut d = start();
    wait_status(&d.addr, Duration::from_secs(30), |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    });
    get(&d.addr, "PUT", "/goal", r#"{"x_m":0.3,"y_m":0.1}"#);
    wait_status(&d.addr, Duration::from_secs(30), |s| {
        s["safety"]["on_mask"].as_u64().unwrap_or(0) != 0
    });
    let pid = d.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let t0 = Instant::now();
    let code = loop {
        if let Some(st) = d.child.try_wait().unwrap() {
            break st.code();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "still running 5 s after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    eprintln!("exited {:?} {:?} after SIGTERM", code, t0.elapsed());
    assert_eq!(code, Some(0));
    let mut err = String::new();
    d.child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(
        err.contains("all off acknowledged"),
        "no acknowledged all-off in the log:\n{err}"
    );
}

#[test]
fn a_run_cut_by_sigkill_still_reads_in_the_python_mcap_reader() {
    let started = std::time::SystemTime::now();
    let mut d = start();
    wait_status(&d.addr, Duration::from_secs(30), |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    });
    get(&d.addr, "PUT", "/goal", r#"{"x_m":-0.3,"y_m":0.1}"#);
    wait_status(&d.addr, Duration::from_secs(30), |s| {
        s["primitives_run"].as_u64().unwrap_or(0) >= 1
    });
    // More than one flush interval after the first primitive, then no goodbye.
    std::thread::sleep(Duration::from_millis(1500));
    d.child.kill().unwrap(); // SIGKILL
    d.child.wait().unwrap();
    // This test's run (config/sim.toml records to ./recordings; other tests may
    // record there at the same time, so pick it by its goal).
    let run = std::fs::read_dir("recordings")
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| {
            e.metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= started)
        })
        .map(|e| e.path())
        .filter(|p| {
            std::fs::read_to_string(p.join("trajectory.csv"))
                .is_ok_and(|c| c.contains(",-0.30000,0.10000,"))
        })
        .max()
        .expect("no run recorded");
    let csv = std::fs::read_to_string(run.join("trajectory.csv")).unwrap();
    assert!(csv.lines().count() > 5, "trajectory lost: {csv}");
    let script = r#"
import sys, json
from collections import Counter
from mcap.reader import make_reader
c = Counter()
with open(sys.argv[1], "rb") as f:
    try:
        for _, ch, _ in make_reader(f).iter_messages():
            c[ch.topic] += 1
    except Exception as e:  # a torn last record: what came before still counts
        c["_error"] = 1
print(json.dumps(c))
"#;
    let out = match Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(run.join("run.mcap"))
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            eprintln!("SKIPPED the Python mcap check: python3 is not available ({e})");
            return;
        }
    };
    assert!(
        out.status.success(),
        "python: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let counts: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("after SIGKILL: {counts}");
    assert!(counts["/robot/pose"].as_u64().unwrap_or(0) > 10, "{counts}");
    assert!(counts["/primitives"].as_u64().unwrap_or(0) >= 1, "{counts}");
    assert!(
        counts.get("_error").is_none(),
        "the file does not read to its end: {counts}"
    );
}
