//! The recorder's decisions as a sans-IO core: when a run opens (a
//! `RunStart`: the open run finished as `replaced`, old runs rotated out first),
//! when it ends (`RunEnd` with its reason, or `shutdown`), which events reach
//! the open run, when its files are flushed (every `flush_interval_ms`, on the
//! `now` it is given) and which old runs rotation removes ([`plan_rotation`]).
//! The recorder thread (`src/recorder.rs`) performs the [`Step`]s it returns.
//!
//! It must not touch a file or read a clock: the thread passes the time of
//! every input, and reports a run it could not open ([`Lifecycle::open_failed`]).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::{RecordEvent, RecorderConfig};

/// What the recorder thread must do, in order.
#[derive(Debug, Clone)]
pub(super) enum Step {
    /// Finish the open run: its `/run` end with `reason`, then its summary.
    Finish { reason: String },
    /// Remove the oldest runs so that at most `keep` remain and their total
    /// stays under `max_total_mib` ([`plan_rotation`] on the runs on disk).
    Rotate { keep: usize, max_total_mib: u64 },
    /// Open a new run: its directory, its `/run` start and the scene.
    Open {
        label: String,
        goal: serde_json::Value,
    },
    /// Write the event into the open run.
    Write(RecordEvent),
    /// Flush the open run's files to disk.
    Flush,
}

/// The recorder's lifecycle: whether a run is open, when the next flush is due.
#[derive(Debug)]
pub(super) struct Lifecycle {
    enabled: bool,
    keep_runs: usize,
    max_total_mib: u64,
    flush_every: Duration,
    last_flush: Instant,
    open: bool,
}

impl Lifecycle {
    pub(super) fn new(config: &RecorderConfig, now: Instant) -> Self {
        Self {
            enabled: config.enabled,
            keep_runs: config.keep_runs,
            max_total_mib: config.max_total_mib,
            flush_every: Duration::from_millis(config.flush_interval_ms),
            last_flush: now,
            open: false,
        }
    }

    /// What `ev` asks for. Nothing when recording is off; an event outside a
    /// run is dropped.
    pub(super) fn event(&mut self, ev: RecordEvent) -> Vec<Step> {
        if !self.enabled {
            return Vec::new();
        }
        match ev {
            RecordEvent::RunStart { label, goal } => {
                let mut steps = Vec::with_capacity(3);
                if self.open {
                    steps.push(Step::Finish {
                        reason: "replaced".into(),
                    });
                }
                // Room for the run about to open.
                steps.push(Step::Rotate {
                    keep: self.keep_runs.saturating_sub(1),
                    max_total_mib: self.max_total_mib,
                });
                steps.push(Step::Open { label, goal });
                self.open = true;
                steps
            }
            RecordEvent::RunEnd { reason } => self.finish(reason).into_iter().collect(),
            other if self.open => vec![Step::Write(other)],
            _ => Vec::new(),
        }
    }

    /// The run [`Step::Open`] asked for could not be opened: none is open.
    pub(super) fn open_failed(&mut self) {
        self.open = false;
    }

    /// Whether a run is open (the camera's frames are then worth copying).
    pub(super) fn recording(&self) -> bool {
        self.open
    }

    /// When the next flush is due.
    pub(super) fn flush_due(&self) -> Instant {
        self.last_flush + self.flush_every
    }

    /// At `now`: a flush of the open run once `flush_interval_ms` has passed
    /// since the last (the next one counted from `now`).
    pub(super) fn tick(&mut self, now: Instant) -> Option<Step> {
        if now < self.flush_due() {
            return None;
        }
        self.last_flush = now;
        self.open.then_some(Step::Flush)
    }

    /// At shutdown: the open run finished.
    pub(super) fn close(&mut self) -> Option<Step> {
        self.finish("shutdown".into())
    }

    fn finish(&mut self, reason: String) -> Option<Step> {
        std::mem::take(&mut self.open).then_some(Step::Finish { reason })
    }
}

/// The runs to remove, oldest first, so that at most `keep` of `runs` remain
/// and their total size stays under `max_total_mib` (0 disables either rule).
/// `runs` are (directory, bytes); their names start with a UTC stamp, so name
/// order is age order.
pub(super) fn plan_rotation(
    mut runs: Vec<(PathBuf, u64)>,
    keep: usize,
    max_total_mib: u64,
) -> Vec<PathBuf> {
    runs.sort();
    let max_bytes = max_total_mib.saturating_mul(1024 * 1024);
    let mut total: u64 = runs.iter().map(|r| r.1).sum();
    let mut count = runs.len();
    let mut out = Vec::new();
    for (path, size) in runs {
        let too_many = keep > 0 && count > keep;
        let too_big = max_bytes > 0 && total > max_bytes;
        if !too_many && !too_big {
            break;
        }
        out.push(path);
        total = total.saturating_sub(size);
        count -= 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> RecorderConfig {
        RecorderConfig {
            flush_interval_ms: 1000,
            keep_runs: 5,
            max_total_mib: 100,
            ..RecorderConfig::default()
        }
    }

    fn start(label: &str) -> RecordEvent {
        RecordEvent::RunStart {
            label: label.into(),
            goal: serde_json::json!({"x_m": 0.1}),
        }
    }

    fn pose() -> RecordEvent {
        RecordEvent::Goal {
            x_m: 0.1,
            y_m: 0.2,
            follow: false,
        }
    }

    fn names(steps: &[Step]) -> Vec<&'static str> {
        steps
            .iter()
            .map(|s| match s {
                Step::Finish { .. } => "finish",
                Step::Rotate { .. } => "rotate",
                Step::Open { .. } => "open",
                Step::Write(_) => "write",
                Step::Flush => "flush",
            })
            .collect()
    }

    /// A run opens on its start (rotation first, leaving room for it), takes
    /// events while open, ends with the reason its end gives; events outside a
    /// run are dropped.
    #[test]
    fn a_run_opens_takes_events_and_ends_with_its_reason() {
        let t0 = Instant::now();
        let mut life = Lifecycle::new(&config(), t0);
        assert!(life.event(pose()).is_empty(), "no run: dropped");
        let steps = life.event(start("goal 1"));
        assert_eq!(names(&steps), ["rotate", "open"]);
        assert!(matches!(
            steps[0],
            Step::Rotate {
                keep: 4,
                max_total_mib: 100
            }
        ));
        assert!(matches!(&steps[1], Step::Open { label, .. } if label == "goal 1"));
        assert!(life.recording());
        assert_eq!(names(&life.event(pose())), ["write"]);
        let end = life.event(RecordEvent::RunEnd {
            reason: "reached".into(),
        });
        assert!(matches!(&end[..], [Step::Finish { reason }] if reason == "reached"));
        assert!(!life.recording());
        assert!(life.event(pose()).is_empty());
        assert!(life
            .event(RecordEvent::RunEnd {
                reason: "again".into()
            })
            .is_empty());
    }

    /// A start while a run is open finishes that one as `replaced` first.
    #[test]
    fn a_new_start_replaces_the_open_run() {
        let mut life = Lifecycle::new(&config(), Instant::now());
        life.event(start("a"));
        let steps = life.event(start("b"));
        assert_eq!(names(&steps), ["finish", "rotate", "open"]);
        assert!(matches!(&steps[0], Step::Finish { reason } if reason == "replaced"));
    }

    /// Flushes come every `flush_interval_ms` of the time given, only while a
    /// run is open, the next counted from the last tick that was due.
    #[test]
    fn flushes_follow_the_interval_on_the_time_given() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut life = Lifecycle::new(&config(), t0);
        assert_eq!(life.flush_due(), ms(1000));
        assert!(life.tick(ms(1000)).is_none(), "due, but no run open");
        assert_eq!(life.flush_due(), ms(2000));
        life.event(start("a"));
        assert!(life.tick(ms(1999)).is_none());
        assert!(matches!(life.tick(ms(2300)), Some(Step::Flush)));
        assert_eq!(life.flush_due(), ms(3300));
        assert!(life.tick(ms(3299)).is_none());
    }

    /// A run that could not be opened is not open; shutdown finishes the open
    /// run (and nothing when none is); with recording off nothing happens.
    #[test]
    fn a_failed_open_shutdown_and_recording_off() {
        let mut life = Lifecycle::new(&config(), Instant::now());
        life.event(start("a"));
        life.open_failed();
        assert!(!life.recording());
        assert!(life.event(pose()).is_empty());
        assert!(life.close().is_none());
        life.event(start("b"));
        assert!(matches!(life.close(), Some(Step::Finish { reason }) if reason == "shutdown"));
        let off = RecorderConfig {
            enabled: false,
            ..config()
        };
        let mut life = Lifecycle::new(&off, Instant::now());
        assert!(life.event(start("c")).is_empty());
        assert!(!life.recording());
    }

    /// Rotation removes the oldest first, by count and by total size; 0
    /// disables a rule.
    #[test]
    fn rotation_removes_the_oldest_by_count_and_size() {
        let mib = 1024 * 1024;
        let runs = |n: usize| -> Vec<(PathBuf, u64)> {
            (0..n)
                .rev()
                .map(|i| (PathBuf::from(format!("run-2026010{i}T000000Z")), mib))
                .collect()
        };
        let old = |i: usize| PathBuf::from(format!("run-2026010{i}T000000Z"));
        assert_eq!(plan_rotation(runs(5), 3, 0), [old(0), old(1)]);
        assert_eq!(plan_rotation(runs(5), 0, 2), [old(0), old(1), old(2)]);
        assert_eq!(plan_rotation(runs(5), 4, 2), [old(0), old(1), old(2)]);
        assert!(plan_rotation(runs(5), 0, 0).is_empty());
        assert!(plan_rotation(runs(2), 3, 10).is_empty());
    }
}
