//! The real `brittlestar` binary: a bad config exits 2 naming file, line and key
//! before anything starts; SIGTERM or SIGINT during a run exits 0 after an acknowledged
//! all-off; a recording cut by SIGKILL still reads in the Python `mcap` reader;
//! SIGHUP reloads the primitive library, keeps the old one when the new file is
//! invalid and refuses while a primitive runs;
//! with the simulator in its own process (`brittlestar sim`), a daemon killed
//! mid-primitive leaves the robot to its own watchdog, and a new daemon picks the
//! robot up again.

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

/// A daemon process; killed when dropped, so a failing test leaves none behind.
struct Child {
    child: std::process::Child,
    addr: String,
    /// Its stderr, when collected (`start_logged`).
    log: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start() -> Child {
    start_with(std::path::Path::new("config/sim.toml"))
}

fn start_with(config: &std::path::Path) -> Child {
    let mut child = Command::new(bin())
        .arg("run")
        .arg("--config")
        .arg(config)
        .args(["--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let first = lines.next().unwrap().unwrap();
    let addr = first.rsplit("http://").next().unwrap().trim().to_string();
    std::thread::spawn(move || for _ in lines {});
    Child {
        child,
        addr,
        log: Default::default(),
    }
}

fn get(addr: &str, method: &str, path: &str, body: &str) -> String {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{body}", body.len()).unwrap();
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
    stop_mid_primitive("-TERM");
}

/// Ctrl-C in a terminal takes the same path as SIGTERM (issue 31, finding 11).
#[test]
fn sigint_mid_primitive_exits_as_sigterm_does() {
    stop_mid_primitive("-INT");
}

fn stop_mid_primitive(signal: &str) {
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
        .args([signal, &pid])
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
            "still running 5 s after {signal}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    eprintln!("exited {:?} {:?} after {signal}", code, t0.elapsed());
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
    // This test's run (config/sim.toml records to ./recordings; other tests may
    // record there at the same time, so pick it by its goal).
    let this_run = || {
        std::fs::read_dir("recordings")
            .ok()?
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
    };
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
    // Once a flush has put the first primitive on disk (the deadline only bounds
    // a hang), no goodbye.
    let flushed = |run: &std::path::Path| {
        let mcap = run.join("run.mcap");
        mcap.exists()
            && crate::daemon_common::python_json(script, &mcap)["/primitives"]
                .as_u64()
                .is_some_and(|n| n >= 1)
    };
    wait_until(
        Duration::from_secs(30),
        "the first primitive flushed",
        || this_run().is_some_and(|run| flushed(&run)),
    );
    d.child.kill().unwrap(); // SIGKILL
    d.child.wait().unwrap();
    let run = this_run().expect("no run recorded");
    let csv = std::fs::read_to_string(run.join("trajectory.csv")).unwrap();
    assert!(csv.lines().count() > 5, "trajectory lost: {csv}");
    let counts = crate::daemon_common::python_json(script, &run.join("run.mcap"));
    eprintln!("after SIGKILL: {counts}");
    // As many poses as the CSV (flushed at the same moments) holds: nothing lost
    // beyond the last flush. (The count itself depends on the camera's rate.)
    let csv_poses = csv.lines().count() as u64 - 1;
    assert!(
        counts["/robot/pose"].as_u64().unwrap_or(0) + 2 >= csv_poses,
        "{counts} vs {csv_poses} CSV rows"
    );
    assert!(
        counts["/camera/image"].as_u64().unwrap_or(0) >= 1,
        "{counts}"
    );
    assert!(counts["/primitives"].as_u64().unwrap_or(0) >= 1, "{counts}");
    assert!(
        counts.get("_error").is_none(),
        "the file does not read to its end: {counts}"
    );
}

/// `brittlestar sim` in its own process; its JSON lines arrive on `events`.
struct SimProcess {
    child: std::process::Child,
    events: std::sync::mpsc::Receiver<(Instant, serde_json::Value)>,
}

impl SimProcess {
    fn start(link: &std::path::Path, frames: &std::path::Path) -> SimProcess {
        let mut child = Command::new(bin())
            .args(["sim", "--config", "config/sim.toml", "--link"])
            .arg(link)
            .arg("--frames")
            .arg(frames)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, events) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let v: serde_json::Value = serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("not a JSON line from the simulator ({e}): {line}"));
                if tx.send((Instant::now(), v)).is_err() {
                    break;
                }
            }
        });
        SimProcess { child, events }
    }

    /// The first event (after those already read) that satisfies `f`.
    fn wait_event(
        &self,
        within: Duration,
        f: impl Fn(&serde_json::Value) -> bool,
    ) -> (Instant, serde_json::Value) {
        let end = Instant::now() + within;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left) {
                Ok((t, v)) if f(&v) => return (t, v),
                Ok(_) => {}
                Err(e) => panic!("no such simulator event within {within:?}: {e}"),
            }
        }
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn after_sigkill_the_simulated_robots_own_watchdog_turns_everything_off() {
    let dir = std::env::temp_dir().join(format!("bs-simproc-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (link, frames) = (dir.join("robot.tty"), dir.join("camera.sock"));
    let sim = SimProcess::start(&link, &frames);
    let (_, ready) = sim.wait_event(Duration::from_secs(20), |v| v["event"] == "ready");
    assert_eq!(ready["link"], link.display().to_string(), "{ready}");
    assert!(std::fs::read_link(&link).is_ok(), "no symlink to the pty");

    // The daemon's config: the same rig, but the robot at the symlink and the
    // camera at the socket (what a lab would write for a separate simulator).
    let here = std::env::current_dir().unwrap();
    let text = std::fs::read_to_string("config/sim.toml").unwrap();
    let edits = [
        ("port = \"sim\"", format!("port = \"{}\"", link.display())),
        (
            "source = { kind = \"sim\" }",
            format!(
                "source = {{ kind = \"frame_stream\", path = \"{}\" }}",
                frames.display()
            ),
        ),
        (
            "include = \"primitives.toml\"",
            format!(
                "include = \"{}\"",
                here.join("config/primitives.toml").display()
            ),
        ),
        (
            "dir = \"../recordings\"",
            format!("dir = \"{}\"", dir.join("recordings").display()),
        ),
    ];
    let mut cfg = text.clone();
    for (from, to) in &edits {
        assert!(cfg.contains(from), "config/sim.toml has no `{from}`");
        cfg = cfg.replacen(from, to, 1);
    }
    let cfg_path = dir.join("daemon.toml");
    std::fs::write(&cfg_path, cfg).unwrap();

    let mut d = start_with(&cfg_path);
    let s = wait_status(&d.addr, Duration::from_secs(60), |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    });
    assert!(
        s["camera"].to_string().contains("frame stream"),
        "the daemon does not read the simulator's socket: {s}"
    );
    get(&d.addr, "PUT", "/goal", r#"{"x_m":0.3,"y_m":0.1}"#);
    // The robot's own report that springs are on (not the daemon's view).
    let (_, on) = sim.wait_event(Duration::from_secs(30), |v| {
        v["event"] == "robot" && v["on_mask"].as_u64().unwrap_or(0) != 0
    });
    d.child.kill().unwrap(); // SIGKILL: no goodbye, no all-off from the host
    let killed = Instant::now();
    d.child.wait().unwrap();
    // Until the robot reports everything off and its host watchdog lapsed
    // (possibly in the same event).
    let mut off_at = None;
    let silent = loop {
        let (t, v) = sim.wait_event(Duration::from_secs(10), |v| v["event"] == "robot");
        eprintln!("robot after SIGKILL: {v}");
        if v["on_mask"] == 0 && off_at.is_none() {
            off_at = Some(t);
        }
        if off_at.is_some() && v["host_silent"] == true {
            break v;
        }
    };
    let off_after = off_at.unwrap().saturating_duration_since(killed);
    eprintln!(
        "on {} -> all off {off_after:?} after SIGKILL",
        on["on_mask"]
    );
    // The robot turned everything off by itself, by its own timers: the host
    // watchdog (1000 ms, Limits::DEFAULT) or an earlier lease end. The bound
    // allows 1 s on top of the watchdog for a loaded test machine.
    assert!(
        off_after <= Duration::from_millis(2000),
        "SMAs still on {off_after:?} after the daemon died"
    );
    for (sma, why) in silent["trip_reasons"].as_object().unwrap() {
        assert!(
            why == "HostWatchdog" || why == "LeaseExpired",
            "SMA {sma} turned off for {why}, not by the robot's own timers: {silent}"
        );
    }

    // systemd would restart the daemon: the new one finds the robot again.
    let d2 = start_with(&cfg_path);
    wait_status(&d2.addr, Duration::from_secs(60), |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    });
    sim.wait_event(Duration::from_secs(10), |v| {
        v["event"] == "robot" && v["session"] == true && v["host_silent"] == false
    });
    let mut d2 = d2;
    let pid = d2.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    assert_eq!(d2.child.wait().unwrap().code(), Some(0));

    // The simulator stops on SIGTERM and removes its symlink and socket.
    let mut sim = sim;
    let pid = sim.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    sim.wait_event(Duration::from_secs(10), |v| v["event"] == "stopped");
    assert_eq!(sim.child.wait().unwrap().code(), Some(0));
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "symlink left behind"
    );
    assert!(
        std::fs::symlink_metadata(&frames).is_err(),
        "socket left behind"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A daemon whose stderr is collected (a long test must not fill the pipe).
fn start_logged(config: &std::path::Path) -> Child {
    let mut c = start_with(config);
    let stderr = c.child.stderr.take().unwrap();
    let sink = c.log.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let mut l = sink.lock().unwrap();
            l.push_str(&line);
            l.push('\n');
        }
    });
    c
}

fn signal(child: &std::process::Child, sig: &str) {
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args([sig, &pid])
        .status()
        .unwrap()
        .success());
}

fn lead0_duration_s(addr: &str) -> f64 {
    let list = json_body(&get(addr, "GET", "/primitives", ""));
    list.as_array()
        .and_then(|a| a.iter().find(|p| p["name"] == "lead0"))
        .and_then(|p| p["duration_s"].as_f64())
        .unwrap_or_else(|| panic!("no lead0 in {list}"))
}

fn reloads(addr: &str, result: &str) -> u64 {
    let metrics = get(addr, "GET", "/metrics", "");
    let key = format!("brittlestar_primitive_reloads_total{{result=\"{result}\"}} ");
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(&key))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {key} in /metrics"))
}

fn wait_until(within: Duration, what: &str, f: impl Fn() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < within, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sighup_reloads_primitives_keeps_the_old_library_on_error_and_refuses_mid_primitive() {
    let dir = std::env::temp_dir().join(format!("bs-sighup-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let prims = dir.join("primitives.toml");
    let original = std::fs::read_to_string("config/primitives.toml").unwrap();
    std::fs::write(&prims, &original).unwrap();
    let mut cfg = std::fs::read_to_string("config/sim.toml").unwrap();
    for (from, to) in [
        (
            "dir = \"../recordings\"",
            "dir = \"recordings\"".to_string(),
        ),
        (
            "learned_state_file = \"../state/learned-primitives.json\"",
            "learned_state_file = \"learned.json\"".to_string(),
        ),
    ] {
        assert!(cfg.contains(from), "config/sim.toml has no `{from}`");
        cfg = cfg.replacen(from, &to, 1);
    }
    let cfg_path = dir.join("brittlestar.toml");
    std::fs::write(&cfg_path, cfg).unwrap();

    let mut d = start_logged(&cfg_path);
    wait_status(&d.addr, Duration::from_secs(60), |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    });
    let before = lead0_duration_s(&d.addr);

    // A longer settle time: applied on SIGHUP, without a restart.
    assert!(original.contains("settle_ms = 520"));
    std::fs::write(
        &prims,
        original.replace("settle_ms = 520", "settle_ms = 820"),
    )
    .unwrap();
    signal(&d.child, "-HUP");
    wait_until(Duration::from_secs(10), "the reload", || {
        (lead0_duration_s(&d.addr) - (before + 0.3)).abs() < 1e-6
    });
    assert_eq!(reloads(&d.addr, "applied"), 1);

    // A spring held on past the 3 s limit: refused, named, old library kept.
    let bad = original.replacen("duration_ms = 900", "duration_ms = 4900", 1);
    // The validator names the step's table (`[[template.steps]]` of stance-press).
    let lines: Vec<&str> = bad.lines().collect();
    let id = lines
        .iter()
        .position(|l| l.starts_with("id = \"stance-press\""))
        .unwrap();
    let line = id; // the header is the line before `id`, numbered from 1
    assert!(lines[id - 1].starts_with("[[template.steps]]"));
    std::fs::write(&prims, bad).unwrap();
    signal(&d.child, "-HUP");
    wait_until(Duration::from_secs(10), "the refused reload", || {
        reloads(&d.addr, "invalid") == 1
    });
    assert!((lead0_duration_s(&d.addr) - (before + 0.3)).abs() < 1e-6);
    // The counter moves in the pilot before the SIGHUP task logs the refusal
    // it was answered, and the log comes through a pipe: wait for the line.
    let named = format!("primitives.toml:{line}");
    wait_until(
        Duration::from_secs(10),
        &format!("the refusal naming the file and line ({named}) in the log"),
        || d.log.lock().unwrap().contains(&named),
    );

    // A valid file, but a primitive is running: refused, applied once it ended.
    std::fs::write(&prims, &original).unwrap();
    let r = get(&d.addr, "POST", "/primitives/lead0/run", "");
    assert!(r.starts_with("HTTP/1.1 2"), "{r}");
    signal(&d.child, "-HUP");
    wait_until(Duration::from_secs(10), "the busy refusal", || {
        reloads(&d.addr, "refused") == 1
    });
    assert!((lead0_duration_s(&d.addr) - (before + 0.3)).abs() < 1e-6);
    wait_status(&d.addr, Duration::from_secs(30), |s| {
        s["primitives_run"].as_u64().unwrap_or(0) >= 1 && s["state"] == "idle"
    });
    std::thread::sleep(Duration::from_millis(200));
    signal(&d.child, "-HUP");
    wait_until(Duration::from_secs(10), "the second reload", || {
        (lead0_duration_s(&d.addr) - before).abs() < 1e-6
    });
    assert_eq!(reloads(&d.addr, "applied"), 2);

    signal(&d.child, "-TERM");
    assert_eq!(d.child.wait().unwrap().code(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}

/// SIGHUP reloads the colour thresholds of the config file's `[vision]` section
/// too (issue 31, finding 12: they needed a restart): thresholds that miss the
/// robot's centre dot lose it, a file that no longer loads is refused with its
/// line and keeps the thresholds in use, and the original ones find it again.
#[test]
fn sighup_reloads_the_colour_thresholds() {
    let dir = std::env::temp_dir().join(format!("bs-sighup-vision-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut cfg = std::fs::read_to_string("config/sim.toml").unwrap();
    for (from, to) in [
        ("dir = \"../recordings\"", "dir = \"recordings\""),
        (
            "learned_state_file = \"../state/learned-primitives.json\"",
            "learned_state_file = \"learned.json\"",
        ),
        (
            "include = \"primitives.toml\"",
            &format!(
                "include = \"{}\"",
                std::fs::canonicalize("config/primitives.toml")
                    .unwrap()
                    .display()
            ),
        ),
    ] {
        assert!(cfg.contains(from), "config/sim.toml has no `{from}`");
        cfg = cfg.replacen(from, to, 1);
    }
    let cfg_path = dir.join("brittlestar.toml");
    std::fs::write(&cfg_path, &cfg).unwrap();
    // Seen lately: the status keeps the last pose when the robot is lost, and
    // its age grows (quality 1.0: the markers were seen in that frame).
    let detected = |s: &serde_json::Value| {
        s["pose"]["quality"].as_f64() == Some(1.0) && s["pose"]["age_ms"].as_u64() < Some(1000)
    };
    let mut d = start_logged(&cfg_path);
    wait_status(&d.addr, Duration::from_secs(60), |s| {
        s["link"]["state"] == "up" && detected(s)
    });

    let centre = "name = \"dot_center\"\nhue_min = 153\nhue_max = 169";
    assert!(cfg.contains(centre), "config/sim.toml's dot_center changed");
    let blind = cfg.replacen(
        centre,
        "name = \"dot_center\"\nhue_min = 40\nhue_max = 45",
        1,
    );
    std::fs::write(&cfg_path, &blind).unwrap();
    signal(&d.child, "-HUP");
    wait_status(&d.addr, Duration::from_secs(20), |s| !detected(s));
    assert!(d.log.lock().unwrap().contains("colour thresholds reloaded"));

    // A broken file: refused with its line, the thresholds in use stay.
    let broken = blind.replacen("hue_min = 40", "hue_min = \"forty\"", 1);
    let line = broken
        .lines()
        .position(|l| l == "hue_min = \"forty\"")
        .unwrap()
        + 1;
    std::fs::write(&cfg_path, &broken).unwrap();
    signal(&d.child, "-HUP");
    wait_until(Duration::from_secs(10), "the refused reload", || {
        d.log
            .lock()
            .unwrap()
            .contains(&format!("brittlestar.toml:{line}"))
    });
    std::thread::sleep(Duration::from_millis(500));
    let s = json_body(&get(&d.addr, "GET", "/status", ""));
    assert!(!detected(&s), "{s}");

    std::fs::write(&cfg_path, &cfg).unwrap();
    signal(&d.child, "-HUP");
    wait_status(&d.addr, Duration::from_secs(20), detected);

    signal(&d.child, "-TERM");
    assert_eq!(d.child.wait().unwrap().code(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}
