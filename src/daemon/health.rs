//! The health watchdog: systemd's `WATCHDOG=1` is sent only while every actor
//! has reported within its deadline, so a wedged actor makes systemd restart
//! the daemon (`WatchdogSec` in `deploy/brittlestar.service`).
//!
//! [`Health`] is the sans-IO core: reports in, a verdict out, `now` passed in
//! (unit-tested on a fake clock). [`spawn`] is the thin shell: it probes the
//! mission actor (a `ListPrimitives` round trip, `ControlHandle::primitives`) and the link actor (a
//! `GetStatus` round trip: an answer, or a prompt "link down", proves the actor
//! alive), reads the vision thread's beat and latest sample, and pings
//! systemd while the verdict is healthy. On the first unhealthy verdict it
//! commands an acknowledged all-off, logs which actor failed, and stops
//! pinging for good. It must not decide anything about the mission or the
//! robot beyond that all-off, and never pings on its own account.
//!
//! Test-only hook: `BRITTLESTAR_TEST_WEDGE=<actor>@<ms>` (actor `vision`,
//! `mission` or `link`) wedges that actor `ms` after start-up: the vision
//! thread stops (no beat, no frames), the mission actor blocks, or the
//! in-process simulated robot is unplugged for good (a link that never comes
//! back; the reconnect bound is then 3 s instead of 30 s). Never set it in
//! production.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Deadlines of each actor's reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthConfig {
    /// The camera thread must have beaten within this (frames fresh, or the
    /// thread alive and honestly reporting the camera lost).
    pub camera_deadline: Duration,
    /// The link actor must answer a probe within this, and the mission actor.
    pub probe_deadline: Duration,
    /// The link may be down (reconnecting) at most this long.
    pub link_reconnect_bound: Duration,
}

impl Default for HealthConfig {
    fn default() -> Self {
        Self {
            camera_deadline: Duration::from_secs(5),
            probe_deadline: Duration::from_secs(3),
            link_reconnect_bound: Duration::from_secs(30),
        }
    }
}

/// What the link actor's probe found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkReport {
    /// The robot answered through the link.
    Up,
    /// The actor answered at once that the link is not up (reconnecting).
    Down,
    /// The robot speaks another protocol version: honest, and a restart
    /// would not help, so it counts as healthy (`/status` says so).
    VersionMismatch,
}

/// An actor that missed its deadline.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unhealthy {
    Camera { silent_ms: u128 },
    Link { silent_ms: u128 },
    LinkDown { down_ms: u128 },
    Mission { silent_ms: u128 },
}

impl std::fmt::Display for Unhealthy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Unhealthy::Camera { silent_ms } => {
                write!(f, "the camera thread has not reported for {silent_ms} ms")
            }
            Unhealthy::Link { silent_ms } => {
                write!(f, "the link actor has not answered for {silent_ms} ms")
            }
            Unhealthy::LinkDown { down_ms } => {
                write!(
                    f,
                    "the link has been down for {down_ms} ms without reconnecting"
                )
            }
            Unhealthy::Mission { silent_ms } => {
                write!(f, "the mission actor has not answered for {silent_ms} ms")
            }
        }
    }
}

/// The sans-IO health core.
#[derive(Debug, Clone)]
pub struct Health {
    cfg: HealthConfig,
    camera_at: Instant,
    link_at: Instant,
    /// Since when the link has been reported down (None: up).
    link_down_since: Option<Instant>,
    mission_at: Instant,
}

impl Health {
    /// Every actor counts as having reported at `start` (start-up grace).
    pub fn new(cfg: HealthConfig, start: Instant) -> Self {
        Self {
            cfg,
            camera_at: start,
            link_at: start,
            // A link still connecting at start-up gets the same bound.
            link_down_since: Some(start),
            mission_at: start,
        }
    }

    /// The camera thread beat at `at` (a frame, or a failed read it reported).
    pub fn camera_beat(&mut self, at: Instant) {
        self.camera_at = self.camera_at.max(at);
    }

    /// The link actor answered its probe at `now`.
    pub fn link_answered(&mut self, now: Instant, report: LinkReport) {
        self.link_at = now;
        match report {
            LinkReport::Up | LinkReport::VersionMismatch => self.link_down_since = None,
            LinkReport::Down => {
                self.link_down_since.get_or_insert(now);
            }
        }
    }

    /// The mission actor answered its probe at `now`.
    pub fn mission_answered(&mut self, now: Instant) {
        self.mission_at = now;
    }

    /// Every actor that missed its deadline at `now` (empty: healthy).
    pub fn check(&self, now: Instant) -> Vec<Unhealthy> {
        let ms = |t: Instant| now.saturating_duration_since(t);
        let mut bad = Vec::new();
        if ms(self.camera_at) > self.cfg.camera_deadline {
            bad.push(Unhealthy::Camera {
                silent_ms: ms(self.camera_at).as_millis(),
            });
        }
        if ms(self.link_at) > self.cfg.probe_deadline {
            bad.push(Unhealthy::Link {
                silent_ms: ms(self.link_at).as_millis(),
            });
        }
        if let Some(t) = self.link_down_since {
            if ms(t) > self.cfg.link_reconnect_bound {
                bad.push(Unhealthy::LinkDown {
                    down_ms: ms(t).as_millis(),
                });
            }
        }
        if ms(self.mission_at) > self.cfg.probe_deadline {
            bad.push(Unhealthy::Mission {
                silent_ms: ms(self.mission_at).as_millis(),
            });
        }
        bad
    }
}

/// The vision thread's beat: milliseconds since `origin` of its last loop.
#[derive(Debug)]
pub struct Beat {
    origin: Instant,
    ms: AtomicU64,
}

impl Beat {
    pub fn new() -> Arc<Beat> {
        Arc::new(Beat {
            origin: Instant::now(),
            ms: AtomicU64::new(0),
        })
    }

    /// Called by the beating thread on every loop.
    pub fn beat(&self) {
        let ms = self.origin.elapsed().as_millis() as u64;
        self.ms.fetch_max(ms, Ordering::Relaxed);
    }

    pub fn last(&self) -> Instant {
        self.origin + Duration::from_millis(self.ms.load(Ordering::Relaxed))
    }
}

/// Which actor the test-only hook wedges, and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wedge {
    Vision,
    Mission,
    Link,
}

/// `BRITTLESTAR_TEST_WEDGE=<actor>@<ms>`, if set and well-formed.
pub fn test_wedge() -> Option<(Wedge, Duration)> {
    let v = std::env::var("BRITTLESTAR_TEST_WEDGE").ok()?;
    let (actor, ms) = v.split_once('@')?;
    let ms: u64 = ms.trim().parse().ok()?;
    let w = match actor.trim() {
        "vision" => Wedge::Vision,
        "mission" => Wedge::Mission,
        "link" => Wedge::Link,
        _ => return None,
    };
    tracing::warn!(
        "TEST HOOK BRITTLESTAR_TEST_WEDGE: the {actor} actor will be wedged after {ms} ms"
    );
    Some((w, Duration::from_millis(ms)))
}

/// What the shell probes.
pub struct Probes {
    pub link: crate::link::LinkHandle,
    pub control: crate::control::ControlHandle,
    pub camera: Arc<Beat>,
}

/// Starts [`run`] on a thread of its own, with its own single-threaded runtime,
/// and returns what resolves when it has ended (after `cancel`).
///
/// Not a task on the daemon's runtime: an actor that wedges blocks the worker
/// thread it runs on, and a task woken by it (the watchdog, whose probe it had
/// just answered) can sit in that worker's LIFO slot, which other workers never
/// steal. The watchdog would then stop pinging without having logged which actor
/// failed or sent its all-off. Its probes are channel round trips, which work
/// across runtimes.
pub fn spawn(
    cfg: HealthConfig,
    probes: Probes,
    period: Duration,
    notify: impl Fn() + Send + 'static,
    cancel: tokio_util::sync::CancellationToken,
) -> std::io::Result<tokio::sync::oneshot::Receiver<()>> {
    let (done, ended) = tokio::sync::oneshot::channel();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()?;
    std::thread::Builder::new()
        .name("health".into())
        .spawn(move || {
            rt.block_on(run(cfg, probes, period, notify, cancel));
            let _ = done.send(());
        })?;
    Ok(ended)
}

/// Runs the health loop: pings `notify` every `period` while healthy. On
/// the first unhealthy verdict: all-off, an error log, no more pings.
pub async fn run(
    cfg: HealthConfig,
    probes: Probes,
    period: Duration,
    notify: impl Fn(),
    cancel: tokio_util::sync::CancellationToken,
) {
    let mut health = Health::new(cfg, Instant::now());
    let mut tick = tokio::time::interval(period);
    let deadline = cfg.probe_deadline;
    loop {
        tokio::select! {
            () = cancel.cancelled() => return,
            _ = tick.tick() => {}
        }
        health.camera_beat(probes.camera.last());
        let (link, mission) = tokio::join!(
            tokio::time::timeout(deadline, probes.link.robot_status()),
            tokio::time::timeout(deadline, probes.control.primitives()),
        );
        let now = Instant::now();
        match link {
            Ok(Ok(_)) => health.link_answered(now, LinkReport::Up),
            Ok(Err(_)) => {
                let state = probes.link.status().borrow().state;
                let report = if state == crate::link::LinkState::VersionMismatch {
                    LinkReport::VersionMismatch
                } else if state == crate::link::LinkState::Up {
                    // Up, but this one request failed (a lost frame): alive.
                    LinkReport::Up
                } else {
                    LinkReport::Down
                };
                health.link_answered(now, report);
            }
            Err(_) => {}
        }
        if matches!(mission, Ok(Ok(_))) {
            health.mission_answered(now);
        }
        let bad = health.check(now);
        if bad.is_empty() {
            notify();
            continue;
        }
        for b in &bad {
            tracing::error!("health: {b}; watchdog pings stop (systemd restarts the daemon)");
        }
        match tokio::time::timeout(Duration::from_millis(500), probes.link.all_off()).await {
            Ok(Ok(_)) => tracing::info!("health: all-off acknowledged before the watchdog lapses"),
            Ok(Err(e)) => tracing::warn!("health: all-off: {e}"),
            Err(_) => tracing::warn!("health: all-off: no answer"),
        }
        // Never ping again: the daemon is restarted by systemd.
        cancel.cancelled().await;
        return;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> HealthConfig {
        HealthConfig {
            camera_deadline: Duration::from_secs(5),
            probe_deadline: Duration::from_secs(3),
            link_reconnect_bound: Duration::from_secs(30),
        }
    }

    fn s(n: u64) -> Duration {
        Duration::from_secs(n)
    }

    #[test]
    fn healthy_while_every_actor_reports() {
        let t0 = Instant::now();
        let mut h = Health::new(cfg(), t0);
        for i in 1..100 {
            let now = t0 + s(i);
            h.camera_beat(now);
            h.link_answered(now, LinkReport::Up);
            h.mission_answered(now);
            assert!(h.check(now).is_empty());
        }
    }

    #[test]
    fn each_silent_actor_is_named_after_its_deadline() {
        let t0 = Instant::now();
        let mut h = Health::new(cfg(), t0);
        h.link_answered(t0, LinkReport::Up);
        let now = t0 + s(3);
        assert!(h.check(now).is_empty(), "deadlines are inclusive");
        for t in 1..=6 {
            h.link_answered(t0 + s(t), LinkReport::Up);
            h.mission_answered(t0 + s(t));
        }
        assert_eq!(
            h.check(t0 + s(6)),
            vec![Unhealthy::Camera { silent_ms: 6000 }]
        );
        let mut h = Health::new(cfg(), t0);
        h.camera_beat(t0 + s(4));
        h.mission_answered(t0 + s(4));
        h.link_answered(t0 + s(1), LinkReport::Up);
        assert_eq!(h.check(t0 + s(4)), vec![]);
        assert_eq!(
            h.check(t0 + s(5)),
            vec![Unhealthy::Link { silent_ms: 4000 }]
        );
        h.camera_beat(t0 + s(8));
        h.link_answered(t0 + s(8), LinkReport::Up);
        assert_eq!(
            h.check(t0 + s(8)),
            vec![Unhealthy::Mission { silent_ms: 4000 }]
        );
    }

    #[test]
    fn a_link_down_is_healthy_only_within_the_reconnect_bound() {
        let t0 = Instant::now();
        let mut h = Health::new(cfg(), t0);
        h.link_answered(t0 + s(1), LinkReport::Up);
        for t in 2..=40 {
            let now = t0 + s(t);
            h.camera_beat(now);
            h.mission_answered(now);
            h.link_answered(now, LinkReport::Down);
            let bad = h.check(now);
            if t - 2 <= 30 {
                assert!(bad.is_empty(), "{t}: {bad:?}");
            } else {
                assert_eq!(
                    bad,
                    vec![Unhealthy::LinkDown {
                        down_ms: (t - 2) as u128 * 1000
                    }]
                );
            }
        }
        // Reconnected: healthy again.
        h.link_answered(t0 + s(41), LinkReport::Up);
        h.camera_beat(t0 + s(41));
        h.mission_answered(t0 + s(41));
        assert!(h.check(t0 + s(41)).is_empty());
    }

    #[test]
    fn a_link_that_never_came_up_gets_the_same_bound_and_a_mismatch_is_honest() {
        let t0 = Instant::now();
        let mut h = Health::new(cfg(), t0);
        h.camera_beat(t0 + s(31));
        h.mission_answered(t0 + s(31));
        h.link_answered(t0 + s(31), LinkReport::Down);
        assert_eq!(
            h.check(t0 + s(31)),
            vec![Unhealthy::LinkDown { down_ms: 31000 }]
        );
        h.link_answered(t0 + s(31), LinkReport::VersionMismatch);
        assert!(h.check(t0 + s(31)).is_empty());
    }

    #[test]
    fn a_beat_from_the_past_never_moves_the_camera_back() {
        let t0 = Instant::now();
        let mut h = Health::new(cfg(), t0);
        h.camera_beat(t0 + s(4));
        h.camera_beat(t0 + s(1));
        h.link_answered(t0 + s(9), LinkReport::Up);
        h.mission_answered(t0 + s(9));
        assert!(h.check(t0 + s(9)).is_empty());
    }
}
