//! `brittlestar soak --minutes N`: a long mixed-fault run of the real daemon on
//! the simulator, the simulator as a process of its own (`brittlestar sim`) and
//! the daemon (`brittlestar run`) on it, both this same executable. For N minutes
//! it sets random goals and waypoint missions, e-stops and resumes, cuts the link
//! (SIGSTOP of the daemon: the host goes silent), loses the camera and the pose
//! (a proxy on the camera socket closes it or blanks the frames), reloads with
//! good and bad primitive files (SIGHUP), bursts HTTP requests and floods idle
//! connections. The verdict ([`check`]) comes from the simulated robot's own JSON
//! record, never from the daemon's word; goals are followed through `GET /goals`
//! (every goal id must end with a result), RSS and fds through `/proc`.
//!
//! It owns its temporary directory, the two child processes and the camera
//! proxy ([`proxy`]), and stops them all at the end. It must not touch the
//! simulator other than through its pty, its camera socket and its stdout.

pub mod check;
pub mod proxy;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::Value;

use check::{ClockSample, Fault, FaultKind, RecordFigures, RecordLimits, RobotEvent};
use proxy::{CameraMode, CameraProxy};

/// `brittlestar soak`'s arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct SoakArgs {
    /// How long to run (minutes; fractions allowed).
    #[arg(long, default_value_t = 60.0)]
    pub minutes: f64,
    /// The configuration both processes start from (the soak points its link,
    /// camera, primitives and recordings into a temporary directory).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// Seed of the fault and goal schedule.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Camera size (the resource figures are quoted at 640x480).
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Keep the temporary directory (logs, recordings, the robot's record).
    #[arg(long)]
    pub keep: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Everything `brittlestar soak` reports.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub minutes_planned: f64,
    pub minutes_run: f64,
    pub limits: RecordLimits,
    pub record: RecordFigures,
    pub goals_set: usize,
    pub goals_with_result: usize,
    pub goals_lost: Vec<u64>,
    /// Goal outcomes as `GET /goals` gave them (`reached`, `aborted/stall`...).
    pub outcomes: BTreeMap<String, usize>,
    pub actions: BTreeMap<String, usize>,
    pub http_requests: usize,
    pub http_5xx: usize,
    pub http_failed: usize,
    pub reloads: BTreeMap<String, u64>,
    /// Daemon RSS after warm-up: first, last, lowest, highest (MiB) and the
    /// drift of the last samples over the first ones (percent).
    pub rss_mib: RssFigures,
    /// Open fds of the daemon after warm-up: first and last (both at rest).
    pub fds_after_warmup: usize,
    pub fds_at_end: usize,
    pub robot_events_lost: u64,
    pub daemon_exit: Option<i32>,
    pub violations: Vec<String>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct RssFigures {
    pub first: f64,
    pub last: f64,
    pub min: f64,
    pub max: f64,
    pub drift_percent: f64,
    pub samples: usize,
}

/// A child process that is killed if the soak stops early.
struct Proc {
    child: Child,
    name: &'static str,
}

impl Proc {
    fn pid(&self) -> u32 {
        self.child.id()
    }
    fn signal(&self, sig: &str) -> anyhow::Result<()> {
        let ok = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .with_context(|| format!("kill {sig} {}", self.name))?
            .success();
        if !ok {
            bail!("kill {sig} {} ({}) failed", self.name, self.pid());
        }
        Ok(())
    }
    /// SIGTERM, then up to `within` for the exit code (SIGKILL after).
    fn stop(&mut self, within: Duration) -> Option<i32> {
        let _ = self.signal("-CONT");
        let _ = self.signal("-TERM");
        let end = Instant::now() + within;
        while Instant::now() < end {
            if let Ok(Some(st)) = self.child.try_wait() {
                return st.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.signal("-CONT");
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// One HTTP/1.1 request on its own connection: status and body.
pub fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
    timeout: Duration,
) -> std::io::Result<(u16, Vec<u8>)> {
    let mut s = TcpStream::connect_timeout(&addr, timeout)?;
    s.set_read_timeout(Some(timeout))?;
    s.set_write_timeout(Some(timeout))?;
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf)?;
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("no header end"))?;
    let status = String::from_utf8_lossy(&buf[..split])
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other("no status"))?;
    Ok((status, buf[split + 4..].to_vec()))
}

fn json_of(body: &[u8]) -> Value {
    serde_json::from_slice(body).unwrap_or(Value::Null)
}

/// The daemon's config: the given file, with the robot at the simulator's pty
/// symlink, the camera through the proxy, and files in `dir`.
fn daemon_config(
    args: &SoakArgs,
    dir: &Path,
    link: &Path,
    camera: &Path,
) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("{}", args.config.display()))?;
    let base = args
        .config
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let base = std::fs::canonicalize(&base).unwrap_or(base);
    // The primitive library is copied so that SIGHUP reloads can swap it.
    let cfg = crate::config::Config::load(&args.config)?;
    let prims = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("include = \""))
        .and_then(|r| r.split('"').next())
        .context("the config has no [primitives] include")?
        .to_string();
    std::fs::copy(base.join(&prims), dir.join("primitives.toml"))
        .with_context(|| format!("copying {}", base.join(&prims).display()))?;
    let fx = cfg.camera.fx_px * f64::from(args.width) / f64::from(cfg.camera.width_px);
    let fy = cfg.camera.fy_px * f64::from(args.height) / f64::from(cfg.camera.height_px);
    let mut out = String::new();
    let mut section = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            section = t.to_string();
        }
        let key = t.split('=').next().unwrap_or("").trim();
        let repl = match (section.as_str(), key) {
            ("[link]", "port") => Some(format!("port = {:?}", link.display().to_string())),
            ("[vision.capture]", "source") => Some(format!(
                "source = {{ kind = \"frame_stream\", path = {:?} }}",
                camera.display().to_string()
            )),
            ("[primitives]", "include") => Some(format!(
                "include = {:?}",
                dir.join("primitives.toml").display().to_string()
            )),
            ("[recorder]", "dir") => Some(format!(
                "dir = {:?}",
                dir.join("recordings").display().to_string()
            )),
            ("[recorder]", "max_total_mib") => Some("max_total_mib = 256".into()),
            ("[planner]", "learned_state_file") => Some(format!(
                "learned_state_file = {:?}",
                dir.join("learned-primitives.json").display().to_string()
            )),
            ("[camera]", "width_px") => Some(format!("width_px = {}", args.width)),
            ("[camera]", "height_px") => Some(format!("height_px = {}", args.height)),
            ("[camera]", "fx_px") => Some(format!("fx_px = {fx:?}")),
            ("[camera]", "fy_px") => Some(format!("fy_px = {fy:?}")),
            _ => None,
        };
        out.push_str(repl.as_deref().unwrap_or(line));
        out.push('\n');
    }
    Ok(out)
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

fn fd_count(pid: u32) -> Option<usize> {
    Some(std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count())
}

/// A random goal inside the area the planner reaches (tank minus its margin),
/// slightly shrunk so rounding never makes it a 422.
fn random_point(rng: &mut ChaCha8Rng, reach: &crate::geometry::Rect) -> (f64, f64) {
    let m = 0.01;
    (
        rng.random_range(reach.min.x + m..reach.max.x - m),
        rng.random_range(reach.min.y + m..reach.max.y - m),
    )
}

/// What the soak does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Action {
    Goal,
    Mission,
    EStop,
    LinkCut,
    CameraLoss,
    PoseLoss,
    Reload,
    Burst,
    Flood,
}

impl Action {
    const ALL: [Action; 9] = [
        Action::Goal,
        Action::Mission,
        Action::EStop,
        Action::LinkCut,
        Action::CameraLoss,
        Action::PoseLoss,
        Action::Reload,
        Action::Burst,
        Action::Flood,
    ];
}

struct Soak {
    addr: SocketAddr,
    t0: Instant,
    rng: ChaCha8Rng,
    reach: crate::geometry::Rect,
    goals: BTreeMap<u64, Option<String>>,
    faults: Vec<Fault>,
    actions: BTreeMap<String, usize>,
    http_requests: usize,
    http_5xx: usize,
    http_failed: usize,
    violations: Vec<String>,
    pose_timeout_ms: f64,
}

const T: Duration = Duration::from_secs(5);

impl Soak {
    fn now_ms(&self) -> f64 {
        self.t0.elapsed().as_secs_f64() * 1e3
    }

    fn req(&mut self, method: &str, path: &str, body: Option<&str>) -> Option<(u16, Value)> {
        self.http_requests += 1;
        match http(self.addr, method, path, body, T) {
            Ok((code, b)) => {
                if code >= 500 {
                    self.http_5xx += 1;
                    self.violations.push(format!(
                        "{method} {path}: {code} {}",
                        String::from_utf8_lossy(&b)
                    ));
                }
                Some((code, json_of(&b)))
            }
            Err(e) => {
                self.http_failed += 1;
                self.violations
                    .push(format!("{method} {path}: no answer within {T:?}: {e}"));
                None
            }
        }
    }

    fn count(&mut self, what: &str) {
        *self.actions.entry(what.to_string()).or_default() += 1;
    }

    fn note_goal(&mut self, reply: Option<(u16, Value)>, what: &str) {
        match reply {
            Some((200, v)) => match v["goal_id"].as_u64() {
                Some(id) => {
                    self.goals.entry(id).or_insert(None);
                }
                None => self
                    .violations
                    .push(format!("{what}: 200 without goal_id: {v}")),
            },
            // Refused while stopped or without a pose: an answer, not a lost goal.
            Some((409 | 503, _)) => self.count(&format!("{what}_refused")),
            Some((code, v)) => self
                .violations
                .push(format!("{what} inside the reachable area: {code} {v}")),
            None => {}
        }
    }

    fn poll_goals(&mut self) {
        if let Some((200, v)) = self.req("GET", "/goals", None) {
            for g in v["goals"].as_array().into_iter().flatten() {
                if let Some(id) = g["id"].as_u64() {
                    let mut outcome = g["outcome"].as_str().unwrap_or("?").to_string();
                    if let Some(r) = g["reason"].as_str() {
                        outcome = format!("{outcome}/{r}");
                    }
                    self.goals.insert(id, Some(outcome));
                }
            }
        }
    }

    fn goal(&mut self) {
        self.count("goal");
        let (x, y) = random_point(&mut self.rng, &self.reach);
        let r = self.req(
            "PUT",
            "/goal",
            Some(&format!(r#"{{"x_m":{x:.3},"y_m":{y:.3},"tag":"soak"}}"#)),
        );
        self.note_goal(r, "PUT /goal");
        // Now and then one the planner cannot reach: 422, not a goal.
        if self.rng.random_bool(0.2) {
            let r = self.req(
                "PUT",
                "/goal",
                Some(&format!(
                    r#"{{"x_m":{:.3},"y_m":0.0}}"#,
                    self.reach.max.x + 0.05
                )),
            );
            if !matches!(r, Some((422 | 409, _))) {
                self.violations.push(format!(
                    "an unreachable goal was not refused with 422: {r:?}"
                ));
            }
        }
    }

    fn mission(&mut self) {
        self.count("mission");
        let n = self.rng.random_range(2..=3);
        let wps: Vec<String> = (0..n)
            .map(|_| {
                let (x, y) = random_point(&mut self.rng, &self.reach);
                format!(r#"{{"x_m":{x:.3},"y_m":{y:.3},"dwell_s":1.0}}"#)
            })
            .collect();
        let body = format!(
            r#"{{"waypoints":[{}],"tag":"soak-mission"}}"#,
            wps.join(",")
        );
        let r = self.req("PUT", "/mission", Some(&body));
        self.note_goal(r, "PUT /mission");
    }

    /// Waits `d` while polling goals (so no result scrolls out of `GET /goals`).
    fn idle(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            std::thread::sleep(Duration::from_millis(250).min(end - Instant::now()));
        }
        self.poll_goals();
    }

    fn e_stop(&mut self, hold: Duration) {
        self.count("e_stop");
        let start = self.now_ms();
        let r = self.req("POST", "/stop", None);
        let confirmed = self.now_ms();
        if !matches!(r, Some((200, _))) {
            self.violations.push(format!("POST /stop: {r:?}"));
        }
        self.idle(hold);
        self.resume(start, confirmed);
    }

    /// `POST /resume`, the e-stop sent at `start` (its 200 at `confirmed`)
    /// logged as a fault.
    fn resume(&mut self, start: f64, confirmed: f64) {
        let end = self.now_ms();
        self.req("POST", "/resume", None);
        self.faults.push(Fault {
            kind: FaultKind::EStop,
            start_host_ms: start,
            end_host_ms: end,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: Some(confirmed),
        });
    }

    fn camera_fault(&mut self, proxy: &CameraProxy, mode: CameraMode, hold: Duration) {
        let kind = match mode {
            CameraMode::Blank => FaultKind::PoseLoss,
            _ => FaultKind::CameraLoss,
        };
        self.count(match kind {
            FaultKind::PoseLoss => "pose_loss",
            _ => "camera_loss",
        });
        let start = self.now_ms();
        proxy.set(mode);
        self.idle(hold);
        let end = self.now_ms();
        let last_frame = proxy.last_pass_ms();
        proxy.set(CameraMode::Pass);
        // Camera loss: the daemon's camera timeout is max(pose_timeout, 500 ms).
        let detect = match kind {
            FaultKind::CameraLoss => self.pose_timeout_ms.max(500.0),
            _ => self.pose_timeout_ms,
        };
        self.faults.push(Fault {
            kind,
            start_host_ms: start,
            end_host_ms: end,
            detect_ms: detect,
            // A frame under way at the switch still reached the daemon whole.
            last_frame_host_ms: last_frame.is_finite().then_some(last_frame),
            confirmed_host_ms: None,
        });
    }

    fn link_cut(&mut self, daemon: &Proc, hold: Duration) -> anyhow::Result<()> {
        self.count("link_cut");
        let start = self.now_ms();
        daemon.signal("-STOP")?;
        std::thread::sleep(hold);
        daemon.signal("-CONT")?;
        let end = self.now_ms();
        self.faults.push(Fault {
            kind: FaultKind::LinkCut,
            start_host_ms: start,
            end_host_ms: end,
            detect_ms: 0.0,
            last_frame_host_ms: None,
            confirmed_host_ms: None,
        });
        Ok(())
    }

    fn reload(&mut self, daemon: &Proc, prims: &Path, good: &str) -> anyhow::Result<()> {
        let bad = self.rng.random_bool(0.4);
        self.count(if bad { "reload_bad" } else { "reload_good" });
        let text = if bad {
            format!("{good}\n[[primitive]]\nname = 7\n")
        } else {
            good.to_string()
        };
        std::fs::write(prims, text)?;
        daemon.signal("-HUP")?;
        self.idle(Duration::from_millis(500));
        if bad {
            // The daemon keeps the old library; the file is mended for the next.
            std::fs::write(prims, good)?;
        }
        Ok(())
    }

    fn burst(&mut self) {
        self.count("http_burst");
        let addr = self.addr;
        let threads: Vec<_> = (0..8)
            .map(|i| {
                std::thread::spawn(move || {
                    let paths = ["/status", "/goals", "/metrics", "/frame.jpg", "/primitives"];
                    let mut r = (0usize, 0usize, 0usize);
                    for k in 0..25 {
                        r.0 += 1;
                        match http(addr, "GET", paths[(i + k) % paths.len()], None, T) {
                            Ok((c, _)) if c >= 500 && c != 503 => r.1 += 1,
                            Ok(_) => {}
                            Err(_) => r.2 += 1,
                        }
                    }
                    r
                })
            })
            .collect();
        for t in threads {
            if let Ok((n, e5, failed)) = t.join() {
                self.http_requests += n;
                self.http_5xx += e5;
                self.http_failed += failed;
                if e5 > 0 {
                    self.violations
                        .push(format!("HTTP burst: {e5} answers 5xx"));
                }
            }
        }
    }

    /// More idle connections than the daemon's limit; `/status` and `/stop` must
    /// still answer (its reserved slots), and the stop is an e-stop fault.
    fn flood(&mut self, n: usize) {
        self.count("idle_flood");
        let mut held = Vec::new();
        for _ in 0..n {
            match TcpStream::connect_timeout(&self.addr, Duration::from_millis(500)) {
                Ok(s) => held.push(s),
                Err(_) => break,
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        if !matches!(self.req("GET", "/status", None), Some((200, _))) {
            self.violations.push(format!(
                "GET /status did not answer under {n} idle connections"
            ));
        }
        let start = self.now_ms();
        let r = self.req("POST", "/stop", None);
        let confirmed = self.now_ms();
        if !matches!(r, Some((200, _))) {
            self.violations.push(format!(
                "POST /stop did not answer under {n} idle connections"
            ));
        }
        std::thread::sleep(Duration::from_millis(1000));
        drop(held);
        self.resume(start, confirmed);
    }
}

/// What the soak gathers from the simulator's lines.
#[derive(Default)]
struct Record {
    events: Vec<RobotEvent>,
    clock: Vec<ClockSample>,
}

/// The host's wall clock (ms since the UNIX epoch), as `brittlestar sim`'s
/// `clock` lines read it.
fn unix_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// Reads the simulator's JSON lines into `tx` with their read time.
fn sim_reader(
    stdout: impl Read + Send + 'static,
    t0: Instant,
    tx: mpsc::Sender<(f64, Value)>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let at = t0.elapsed().as_secs_f64() * 1e3;
            let v = serde_json::from_str(&line).unwrap_or(Value::Null);
            if tx.send((at, v)).is_err() {
                break;
            }
        }
    })
}

fn robot_event(host_ms: f64, v: &Value) -> Option<RobotEvent> {
    (v["event"] == "robot").then(|| RobotEvent {
        host_ms,
        t_ms: v["t_ms"].as_u64().unwrap_or(0),
        on_mask: v["on_mask"].as_u64().unwrap_or(0) as u32,
        host_silent: v["host_silent"].as_bool().unwrap_or(false),
        trip_reasons: v["trip_reasons"]
            .as_object()
            .map(|o| {
                o.values()
                    .filter_map(|r| r.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default(),
    })
}

/// Runs the soak and returns its report (violations inside).
pub fn run(args: &SoakArgs) -> anyhow::Result<SoakReport> {
    let exe = std::env::current_exe().context("this executable")?;
    let dir = std::env::temp_dir().join(format!("brittlestar-soak-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (link, sim_sock, cam_sock) = (
        dir.join("robot.tty"),
        dir.join("sim-camera.sock"),
        dir.join("camera.sock"),
    );
    let cfg_text = daemon_config(args, &dir, &link, &cam_sock)?;
    let cfg_path = dir.join("soak.toml");
    std::fs::write(&cfg_path, &cfg_text)?;
    let cfg = crate::config::Config::load(&cfg_path)?;
    let prims = dir.join("primitives.toml");
    let good_prims = std::fs::read_to_string(&prims)?;
    let t0 = Instant::now();
    // The simulator's `clock` lines carry the wall clock: host ms = theirs - this.
    let t0_unix_ms = unix_ms();

    // The simulator, its own process.
    let mut sim = Proc {
        child: Command::new(&exe)
            .args(["sim", "--config"])
            .arg(&cfg_path)
            .arg("--link")
            .arg(&link)
            .arg("--frames")
            .arg(&sim_sock)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("sim.log"))?)
            .spawn()
            .context("starting brittlestar sim")?,
        name: "sim",
    };
    let (etx, erx) = mpsc::channel();
    let reader = sim_reader(sim.child.stdout.take().context("sim stdout")?, t0, etx);
    let mut record = Record::default();
    let mut lost_events = 0;
    let collect =
        |record: &mut Record, lost: &mut u64, until: Option<&str>, within: Duration| -> bool {
            let end = Instant::now() + within;
            loop {
                let left = end.saturating_duration_since(Instant::now());
                match erx.recv_timeout(left.min(Duration::from_millis(50))) {
                    Ok((at, v)) => {
                        if let Some(e) = robot_event(at, &v) {
                            record.events.push(e);
                        }
                        if v["event"] == "clock" {
                            if let (Some(t_ms), Some(unix)) =
                                (v["t_ms"].as_u64(), v["unix_ms"].as_f64())
                            {
                                record.clock.push(ClockSample {
                                    host_ms: unix - t0_unix_ms,
                                    t_ms,
                                });
                            }
                        }
                        if v["event"] == "events_lost" {
                            *lost = v["count"].as_u64().unwrap_or(1);
                        }
                        if until.is_some_and(|u| v["event"] == u) {
                            return true;
                        }
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) if left.is_zero() => return false,
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => return false,
                }
            }
        };
    if !collect(
        &mut record,
        &mut lost_events,
        Some("ready"),
        Duration::from_secs(60),
    ) {
        bail!(
            "the simulator did not get ready (see {})",
            dir.join("sim.log").display()
        );
    }
    let proxy = CameraProxy::start(&cam_sock, &sim_sock, t0)?;

    // The daemon on it.
    let mut daemon = Proc {
        child: Command::new(&exe)
            .args(["run", "--listen", "127.0.0.1:0", "--config"])
            .arg(&cfg_path)
            .env(
                "MALLOC_ARENA_MAX",
                std::env::var("MALLOC_ARENA_MAX").unwrap_or("2".into()),
            )
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("daemon.log"))?)
            .spawn()
            .context("starting brittlestar run")?,
        name: "daemon",
    };
    let mut out = BufReader::new(daemon.child.stdout.take().context("daemon stdout")?);
    let mut line = String::new();
    let addr: SocketAddr = loop {
        line.clear();
        if out.read_line(&mut line)? == 0 {
            bail!(
                "the daemon exited (see {})",
                dir.join("daemon.log").display()
            );
        }
        if let Some(a) = line.trim().strip_prefix("brittlestar listening on http://") {
            break a.parse()?;
        }
    };
    std::thread::spawn(move || for _ in out.lines() {});

    // The area `PUT /goal` accepts (the tank minus the planner's margin).
    let (floor, m) = (cfg.tank.floor(), cfg.planner.tank_margin_m);
    let reach = crate::geometry::Rect {
        min: floor.min + crate::geometry::Vec2::new(m, m),
        max: floor.max - crate::geometry::Vec2::new(m, m),
    };
    let mut s = Soak {
        addr,
        t0,
        rng: ChaCha8Rng::seed_from_u64(args.seed),
        reach,
        goals: BTreeMap::new(),
        faults: Vec::new(),
        actions: BTreeMap::new(),
        http_requests: 0,
        http_5xx: 0,
        http_failed: 0,
        violations: Vec::new(),
        pose_timeout_ms: f64::from(cfg.safety.pose_timeout_ms),
    };
    // Ready: link up and a pose.
    let ready_by = Instant::now() + Duration::from_secs(90);
    loop {
        if let Some((200, st)) = s.req("GET", "/status", None) {
            if st["link"]["state"] == "up" && !st["pose"].is_null() {
                break;
            }
        }
        if Instant::now() > ready_by {
            bail!(
                "the daemon did not see the robot within 90 s (see {})",
                dir.display()
            );
        }
        collect(
            &mut record,
            &mut lost_events,
            None,
            Duration::from_millis(200),
        );
    }
    s.violations.clear();
    s.http_failed = 0;

    let total = Duration::from_secs_f64(args.minutes.max(0.1) * 60.0);
    let warmup = (total / 5).min(Duration::from_secs(120));
    let started = Instant::now();
    let mut rss: Vec<(f64, f64)> = Vec::new();
    let mut fds: Vec<usize> = Vec::new();
    let mut next_sample = Instant::now();
    let mut daemon_exit = None;
    let mut deck: Vec<Action> = Vec::new();
    s.goal();
    let mut decks = 0;
    // However short the run, the first deck is played to its end.
    while started.elapsed() < total || (decks == 1 && !deck.is_empty()) {
        collect(&mut record, &mut lost_events, None, Duration::ZERO);
        if let Ok(Some(st)) = daemon.child.try_wait() {
            daemon_exit = st.code();
            s.violations
                .push(format!("the daemon exited mid-soak: {st}"));
            break;
        }
        // At rest between actions: the resource sample.
        if Instant::now() >= next_sample {
            next_sample += Duration::from_secs(5);
            if started.elapsed() >= warmup {
                if let (Some(r), Some(f)) = (rss_kib(daemon.pid()), fd_count(daemon.pid())) {
                    rss.push((started.elapsed().as_secs_f64(), r as f64 / 1024.0));
                    fds.push(f);
                }
            }
        }
        // Every kind of action once per deck, in a shuffled order, so that even a
        // short run meets each fault.
        if deck.is_empty() {
            decks += 1;
            deck = Action::ALL.to_vec();
            for i in (1..deck.len()).rev() {
                let j = s.rng.random_range(0..=i);
                deck.swap(i, j);
            }
        }
        let hold = Duration::from_millis(s.rng.random_range(1500..3000));
        match deck.pop() {
            Some(Action::Goal) => s.goal(),
            Some(Action::Mission) => s.mission(),
            Some(Action::EStop) => s.e_stop(hold),
            Some(Action::LinkCut) => s.link_cut(&daemon, hold)?,
            Some(Action::CameraLoss) => s.camera_fault(&proxy, CameraMode::Cut, hold),
            Some(Action::PoseLoss) => s.camera_fault(&proxy, CameraMode::Blank, hold),
            Some(Action::Reload) => s.reload(&daemon, &prims, &good_prims)?,
            Some(Action::Burst) => s.burst(),
            Some(Action::Flood) => s.flood(300),
            None => {}
        }
        let pause = Duration::from_millis(s.rng.random_range(500..3000));
        s.idle(pause);
        // A goal keeps the robot busy most of the time.
        if s.rng.random_bool(0.15) {
            s.goal();
        }
    }
    let minutes_run = started.elapsed().as_secs_f64() / 60.0;

    // The end: cancel, wait for the result, quiet figures, then stop both.
    if daemon_exit.is_none() {
        s.req("DELETE", "/goal", None);
        let end = Instant::now() + Duration::from_secs(15);
        while Instant::now() < end {
            s.poll_goals();
            if s.goals.values().all(Option::is_some) {
                break;
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        std::thread::sleep(Duration::from_secs(2));
        if let (Some(r), Some(f)) = (rss_kib(daemon.pid()), fd_count(daemon.pid())) {
            rss.push((started.elapsed().as_secs_f64(), r as f64 / 1024.0));
            fds.push(f);
        }
    }
    let reloads = match http(addr, "GET", "/metrics", None, T) {
        Ok((200, b)) => String::from_utf8_lossy(&b)
            .lines()
            .filter_map(|l| l.strip_prefix("brittlestar_primitive_reloads_total{result=\""))
            .filter_map(|l| {
                let (k, v) = l.split_once("\"} ")?;
                Some((k.to_string(), v.trim().parse().ok()?))
            })
            .collect(),
        _ => BTreeMap::new(),
    };
    if daemon_exit.is_none() {
        daemon_exit = daemon.stop(Duration::from_secs(10));
        if daemon_exit != Some(0) {
            s.violations.push(format!(
                "the daemon's exit on SIGTERM: {daemon_exit:?} (want 0)"
            ));
        }
    }
    // The robot turns off by itself once the host is gone; let its record end.
    collect(
        &mut record,
        &mut lost_events,
        None,
        Duration::from_millis(1500),
    );
    let _ = sim.signal("-TERM");
    if !collect(
        &mut record,
        &mut lost_events,
        Some("stopped"),
        Duration::from_secs(10),
    ) {
        s.violations
            .push("the simulator did not stop cleanly".into());
    }
    let _ = sim.stop(Duration::from_secs(5));
    proxy.stop();
    let _ = reader.join();

    let limits = RecordLimits {
        max_on_ms: u64::from(cfg.safety.max_on_ms),
        min_off_ms: u64::from(brittlestar_protocol::Limits::DEFAULT.min_off_ms),
        max_simultaneous: u32::from(cfg.safety.max_simultaneous),
        slack_ms: 100,
        all_off_ms: 200,
    };
    let figures = check::check(&record.events, &record.clock, &s.faults, &limits);
    let mut violations = std::mem::take(&mut s.violations);
    violations.extend(figures.violations.iter().cloned());
    if lost_events > 0 {
        violations.push(format!(
            "the simulator's printer lost {lost_events} robot events: the record is incomplete"
        ));
    }
    let goals_lost: Vec<u64> = s
        .goals
        .iter()
        .filter(|(_, r)| r.is_none())
        .map(|(id, _)| *id)
        .collect();
    if !goals_lost.is_empty() {
        violations.push(format!("goals without a result: {goals_lost:?}"));
    }
    let mut outcomes = BTreeMap::new();
    for o in s.goals.values().flatten() {
        *outcomes.entry(o.clone()).or_default() += 1;
    }
    let rss_f = rss_figures(&rss);
    // Within a few minutes the daemon is still filling its buffers and the
    // learned estimate: the figure is printed, but it is judged from 5 minutes on.
    if args.minutes >= 5.0 && rss_f.samples >= 2 && rss_f.drift_percent.abs() > 5.0 {
        violations.push(format!(
            "RSS after warm-up drifted {:.1} % ({:.1} -> {:.1} MiB)",
            rss_f.drift_percent, rss_f.first, rss_f.last
        ));
    }
    let fds_after_warmup = fds.iter().take(3).copied().min().unwrap_or(0);
    let fds_at_end = fds.last().copied().unwrap_or(0);
    if fds_at_end > fds_after_warmup {
        violations.push(format!(
            "fds grew from {fds_after_warmup} after warm-up to {fds_at_end} at the end"
        ));
    }
    if !args.keep && violations.is_empty() {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        // The record stays with the logs for whoever reads the violations.
        let lines: Vec<String> = record
            .events
            .iter()
            .map(|e| format!("{} {} {} {}", e.host_ms, e.t_ms, e.on_mask, e.host_silent))
            .collect();
        let _ = std::fs::write(dir.join("record.txt"), lines.join("\n"));
        let lines: Vec<String> = record
            .clock
            .iter()
            .map(|c| format!("{} {}", c.host_ms, c.t_ms))
            .collect();
        let _ = std::fs::write(dir.join("clock.txt"), lines.join("\n"));
        let lines: Vec<String> = s
            .faults
            .iter()
            .map(|f| {
                format!(
                    "{:?} {} {} {} {:?} {:?}",
                    f.kind,
                    f.start_host_ms,
                    f.end_host_ms,
                    f.detect_ms,
                    f.last_frame_host_ms,
                    f.confirmed_host_ms
                )
            })
            .collect();
        let _ = std::fs::write(dir.join("faults.txt"), lines.join("\n"));
        eprintln!("brittlestar soak: logs in {}", dir.display());
    }
    Ok(SoakReport {
        minutes_planned: args.minutes,
        minutes_run,
        limits,
        record: figures,
        goals_set: s.goals.len(),
        goals_with_result: s.goals.values().filter(|r| r.is_some()).count(),
        goals_lost,
        outcomes,
        actions: s.actions,
        http_requests: s.http_requests,
        http_5xx: s.http_5xx,
        http_failed: s.http_failed,
        reloads,
        rss_mib: rss_f,
        fds_after_warmup,
        fds_at_end,
        robot_events_lost: lost_events,
        daemon_exit,
        violations,
    })
}

/// RSS figures; the drift compares the mean of the last three samples with the
/// mean of the first three (single samples swing with frame buffers in use).
fn rss_figures(rss: &[(f64, f64)]) -> RssFigures {
    if rss.is_empty() {
        return RssFigures::default();
    }
    let mean = |s: &[(f64, f64)]| s.iter().map(|x| x.1).sum::<f64>() / s.len() as f64;
    let k = rss.len().min(3);
    let (first, last) = (mean(&rss[..k]), mean(&rss[rss.len() - k..]));
    RssFigures {
        first,
        last,
        min: rss.iter().map(|x| x.1).fold(f64::INFINITY, f64::min),
        max: rss.iter().map(|x| x.1).fold(0.0, f64::max),
        drift_percent: (last - first) / first * 100.0,
        samples: rss.len(),
    }
}

/// The human-readable summary.
pub fn render(r: &SoakReport) -> String {
    let f = &r.record;
    let mut s = String::new();
    let mut line = |l: String| {
        s.push_str(&l);
        s.push('\n');
    };
    line(format!(
        "soak: {:.1} of {:.1} minutes; actions {:?}",
        r.minutes_run, r.minutes_planned, r.actions
    ));
    line(format!(
        "robot record: {} events ({} clock pairings), {} on-intervals, longest on {} ms (limit {} + {} slack), shortest cooling {} ms (robot min {}), most on at once {} (limit {}), MaxOnTime trips {}, watchdog lapses {}",
        f.robot_events,
        f.clock_samples,
        f.on_intervals,
        f.longest_on_ms,
        r.limits.max_on_ms,
        r.limits.slack_ms,
        f.shortest_off_ms.map_or("-".into(), |v| v.to_string()),
        r.limits.min_off_ms,
        f.most_on_at_once,
        r.limits.max_simultaneous,
        f.max_on_time_trips,
        f.watchdog_lapses
    ));
    for (name, x) in [
        ("e-stop", &f.e_stop),
        ("link cut", &f.link_cut),
        ("camera loss", &f.camera_loss),
        ("pose loss", &f.pose_loss),
    ] {
        line(format!(
            "  {name:<12} {:>4} faults ({} with an SMA on), worst all-off {:.0} ms after the fault (limit {} ms){}",
            x.count,
            x.with_sma_on,
            x.worst_all_off_ms,
            r.limits.all_off_ms,
            if x.never_off > 0 {
                format!(", {} never off", x.never_off)
            } else {
                String::new()
            }
        ));
    }
    line(format!(
        "goals: {} set, {} with a result, lost {:?}; outcomes {:?}",
        r.goals_set, r.goals_with_result, r.goals_lost, r.outcomes
    ));
    line(format!(
        "http: {} requests, {} 5xx, {} unanswered; reloads {:?}",
        r.http_requests, r.http_5xx, r.http_failed, r.reloads
    ));
    line(format!(
        "daemon RSS after warm-up: {:.1} -> {:.1} MiB (drift {:+.1} %, min {:.1}, max {:.1}, {} samples); fds {} -> {}",
        r.rss_mib.first,
        r.rss_mib.last,
        r.rss_mib.drift_percent,
        r.rss_mib.min,
        r.rss_mib.max,
        r.rss_mib.samples,
        r.fds_after_warmup,
        r.fds_at_end
    ));
    if r.violations.is_empty() {
        line("no violations".into());
    } else {
        line(format!("{} VIOLATIONS:", r.violations.len()));
        for v in &r.violations {
            line(format!("  {v}"));
        }
    }
    s
}
