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
//!
//! The run and its report are here; its actions and books `actions.rs`, its
//! processes and HTTP `process.rs`, what it reads from the simulator `record.rs`.

mod actions;
pub mod check;
mod process;
pub mod proxy;
mod record;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use check::{ClockSample, RecordFigures, RecordLimits};
use proxy::{CameraMode, CameraProxy};

use actions::{Action, Soak, T};
pub use process::http;
use process::{daemon_config, fd_count, rss_kib, Proc};
use record::{robot_event, sim_reader, unix_ms, Record};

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
