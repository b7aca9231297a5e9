//! The pacing of frames that no camera paces: a video file or an image
//! directory replayed at its recorded timing, and the simulator's camera at its
//! frame rate. [`Pacer`] holds the rule (when the next frame is due, from
//! `now`: [`Pacer::due_in`]) and waits through a [`Clock`]: the wall clock in
//! use, a [`ManualClock`] in tests, whose time moves only when something sleeps
//! on it and which keeps what was slept, so a test checks the pacing without
//! reading the time.
//!
//! It must not read or touch frames: the sources do, and each decides which
//! [`Pace`] it has (a live camera has none).

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Where a [`Pacer`] reads the time and waits.
pub trait Clock: Send {
    fn now(&self) -> Instant;
    fn sleep(&mut self, d: Duration);
}

/// The monotonic clock and the thread's sleep.
#[derive(Debug, Clone, Copy, Default)]
pub struct WallClock;

impl Clock for WallClock {
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn sleep(&mut self, d: Duration) {
        std::thread::sleep(d);
    }
}

/// A clock whose time moves only when something sleeps on it, by exactly the
/// sleep; it keeps every sleep. Clones share one time line (hand one to the
/// source, keep one to look at).
#[derive(Debug, Clone)]
pub struct ManualClock {
    inner: Arc<Mutex<(Instant, Vec<Duration>)>>,
}

impl Default for ManualClock {
    fn default() -> Self {
        Self::new()
    }
}

impl ManualClock {
    pub fn new() -> Self {
        Self {
            inner: Arc::new(Mutex::new((Instant::now(), Vec::new()))),
        }
    }

    /// Every sleep so far, in order.
    pub fn slept(&self) -> Vec<Duration> {
        self.inner
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .1
            .clone()
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner).0
    }

    fn sleep(&mut self, d: Duration) {
        let mut inner = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        inner.0 += d;
        inner.1.push(d);
    }
}

/// How a source's frames are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As fast as they are asked for.
    Free,
    /// At most one frame per period: a late frame goes at once, and the next is
    /// due a period after it (a slow consumer is not caught up with a burst).
    Period(Duration),
    /// At the frames' own timestamps, counted from the first frame's.
    Timestamps,
}

/// A [`Pace`] kept on a [`Clock`].
pub struct Pacer {
    pace: Pace,
    clock: Box<dyn Clock>,
    /// The first frame: when it went and its timestamp (`Timestamps`).
    origin: Option<(Instant, f64)>,
    /// When the next frame is due (`Period`).
    next_due: Option<Instant>,
}

impl std::fmt::Debug for Pacer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pacer").field("pace", &self.pace).finish()
    }
}

impl Pacer {
    /// `pace` on the wall clock.
    pub fn new(pace: Pace) -> Self {
        Self {
            pace,
            clock: Box::new(WallClock),
            origin: None,
            next_due: None,
        }
    }

    /// The same pace on `clock`.
    pub fn with_clock(self, clock: impl Clock + 'static) -> Self {
        Self {
            clock: Box::new(clock),
            ..self
        }
    }

    /// How long, at `now`, until the frame stamped `timestamp_s` (seconds on
    /// the source's own clock) is due; it counts as handed out when that wait
    /// is over. `Period` ignores the stamp.
    pub fn due_in(&mut self, now: Instant, timestamp_s: f64) -> Duration {
        match self.pace {
            Pace::Free => Duration::ZERO,
            Pace::Period(period) => {
                let due = self.next_due.unwrap_or(now);
                self.next_due = Some(due.max(now) + period);
                due.saturating_duration_since(now)
            }
            Pace::Timestamps => {
                let (t0, ts0) = *self.origin.get_or_insert((now, timestamp_s));
                // A stamp before the first, not a number, or too far ahead for
                // the clock (a corrupt file's) is due at once.
                Duration::try_from_secs_f64(timestamp_s - ts0)
                    .ok()
                    .and_then(|after| t0.checked_add(after))
                    .map_or(Duration::ZERO, |due| due.saturating_duration_since(now))
            }
        }
    }

    /// The time on the pacer's clock.
    pub fn now(&self) -> Instant {
        self.clock.now()
    }

    /// Waits on the pacer's clock until `at` (at once when it has passed): a
    /// source's other waits (a live camera's reconnect) keep to the same clock.
    pub fn sleep_until(&mut self, at: Instant) {
        let d = at.saturating_duration_since(self.clock.now());
        if !d.is_zero() {
            self.clock.sleep(d);
        }
    }

    /// Waits until the frame stamped `timestamp_s` is due.
    pub fn wait(&mut self, timestamp_s: f64) {
        let d = self.due_in(self.clock.now(), timestamp_s);
        if !d.is_zero() {
            self.clock.sleep(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn free_frames_never_wait() {
        let mut p = Pacer::new(Pace::Free);
        let t = Instant::now();
        assert_eq!(p.due_in(t, 0.0), Duration::ZERO);
        assert_eq!(p.due_in(t, 10.0), Duration::ZERO);
    }

    #[test]
    fn a_period_spaces_frames_and_does_not_catch_up_after_a_late_one() {
        let mut p = Pacer::new(Pace::Period(ms(20)));
        let t = Instant::now();
        assert_eq!(p.due_in(t, 0.0), Duration::ZERO, "the first goes at once");
        assert_eq!(p.due_in(t + ms(5), 0.0), ms(15));
        // Handed out at t + 20; the consumer comes back 50 ms late.
        assert_eq!(p.due_in(t + ms(90), 0.0), Duration::ZERO);
        // The next is a period after the late one, not at t + 60.
        assert_eq!(p.due_in(t + ms(90), 0.0), ms(20));
    }

    #[test]
    fn timestamps_are_kept_from_the_first_frame() {
        let mut p = Pacer::new(Pace::Timestamps);
        let t = Instant::now();
        assert_eq!(p.due_in(t, 2.0), Duration::ZERO, "the first goes at once");
        assert_eq!(p.due_in(t + ms(10), 2.05), ms(40));
        // A slow reader is not slowed further: the stamp's time has passed.
        assert_eq!(p.due_in(t + ms(300), 2.1), Duration::ZERO);
        assert_eq!(p.due_in(t + ms(300), 2.5), ms(200));
        // A stamp before the first's, or not a number, is due at once.
        assert_eq!(p.due_in(t + ms(300), 1.0), Duration::ZERO);
        assert_eq!(p.due_in(t + ms(300), f64::NAN), Duration::ZERO);
        // Nor does a stamp too far ahead for the clock panic: due at once.
        assert_eq!(p.due_in(t + ms(300), 1e30), Duration::ZERO);
        assert_eq!(p.due_in(t + ms(300), f64::INFINITY), Duration::ZERO);
    }

    #[test]
    fn a_manual_clock_moves_by_what_is_slept_on_it() {
        let clock = ManualClock::new();
        let mut p = Pacer::new(Pace::Period(ms(20))).with_clock(clock.clone());
        let t0 = clock.now();
        for _ in 0..4 {
            p.wait(0.0);
        }
        assert_eq!(clock.slept(), vec![ms(20); 3]);
        assert_eq!(clock.now() - t0, ms(60));
    }
}
