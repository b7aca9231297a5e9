//! The soak's actions: what it does next (random goals, missions, e-stops, link
//! cuts, camera and pose loss, reloads, bursts, floods) and the books it keeps
//! (goals, faults, requests, violations) while it does them.
//!
//! It owns the faults it injects and their log; it must not judge the robot's
//! record (that is [`super::check`]).

use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use super::check::{Fault, FaultKind};
use super::process::{http, json_of, Proc};
use super::proxy::{CameraMode, CameraProxy};

/// A random goal inside the area the planner reaches (tank minus its margin),
/// slightly shrunk so rounding never makes it a 422.
pub(super) fn random_point(rng: &mut ChaCha8Rng, reach: &crate::geometry::Rect) -> (f64, f64) {
    let m = 0.01;
    (
        rng.random_range(reach.min.x + m..reach.max.x - m),
        rng.random_range(reach.min.y + m..reach.max.y - m),
    )
}

/// What the soak does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Action {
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
    pub(super) const ALL: [Action; 9] = [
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

pub(super) struct Soak {
    pub(super) addr: SocketAddr,
    pub(super) t0: Instant,
    pub(super) rng: ChaCha8Rng,
    pub(super) reach: crate::geometry::Rect,
    pub(super) goals: BTreeMap<u64, Option<String>>,
    pub(super) faults: Vec<Fault>,
    pub(super) actions: BTreeMap<String, usize>,
    pub(super) http_requests: usize,
    pub(super) http_5xx: usize,
    pub(super) http_failed: usize,
    pub(super) violations: Vec<String>,
    pub(super) pose_timeout_ms: f64,
}

pub(super) const T: Duration = Duration::from_secs(5);

impl Soak {
    pub(super) fn now_ms(&self) -> f64 {
        self.t0.elapsed().as_secs_f64() * 1e3
    }

    pub(super) fn req(
        &mut self,
        method: &str,
        path: &str,
        body: Option<&str>,
    ) -> Option<(u16, Value)> {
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

    pub(super) fn count(&mut self, what: &str) {
        *self.actions.entry(what.to_string()).or_default() += 1;
    }

    pub(super) fn note_goal(&mut self, reply: Option<(u16, Value)>, what: &str) {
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

    pub(super) fn poll_goals(&mut self) {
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

    pub(super) fn goal(&mut self) {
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

    pub(super) fn mission(&mut self) {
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
    pub(super) fn idle(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            std::thread::sleep(Duration::from_millis(250).min(end - Instant::now()));
        }
        self.poll_goals();
    }

    pub(super) fn e_stop(&mut self, hold: Duration) {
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
    pub(super) fn resume(&mut self, start: f64, confirmed: f64) {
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

    pub(super) fn camera_fault(&mut self, proxy: &CameraProxy, mode: CameraMode, hold: Duration) {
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

    pub(super) fn link_cut(&mut self, daemon: &Proc, hold: Duration) -> anyhow::Result<()> {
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

    pub(super) fn reload(&mut self, daemon: &Proc, prims: &Path, good: &str) -> anyhow::Result<()> {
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

    pub(super) fn burst(&mut self) {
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
    pub(super) fn flood(&mut self, n: usize) {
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
