//! Who is watching the camera: `GET /frame.jpg` and the colour tuning mark
//! demand in a [`ViewDemand`]; the vision thread annotates, JPEG-encodes and
//! copies the raw frame for them only while a request came within
//! [`ViewDemand::WINDOW`] ([`view_due`] says which frames), so an unwatched
//! daemon spends nothing on pictures nobody fetches. A request after a quiet
//! spell waits briefly for a fresh picture ([`fresh`]) instead of being handed
//! an old one.
//!
//! It owns only the demand's clock; it must not encode or decide anything about
//! the robot.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::watch;

/// The time of the last request for the camera view, shared by HTTP and the
/// vision thread (lock-free).
#[derive(Debug)]
pub struct ViewDemand {
    epoch: Instant,
    /// Microseconds after `epoch` of the last request plus one; 0: never.
    last_us: AtomicU64,
}

impl Default for ViewDemand {
    fn default() -> Self {
        Self::new(Instant::now())
    }
}

impl ViewDemand {
    /// A request keeps the pictures coming for this long.
    pub const WINDOW: Duration = Duration::from_secs(2);

    pub fn new(epoch: Instant) -> Self {
        Self {
            epoch,
            last_us: AtomicU64::new(0),
        }
    }

    fn stamp(&self, at: Instant) -> u64 {
        let us = at.saturating_duration_since(self.epoch).as_micros();
        u64::try_from(us).unwrap_or(u64::MAX - 1) + 1
    }

    /// Whether someone asked within [`Self::WINDOW`] before `now`.
    pub fn wanted_at(&self, now: Instant) -> bool {
        match self.last_us.load(Ordering::Relaxed) {
            0 => false,
            last => self.stamp(now).saturating_sub(last) <= Self::WINDOW.as_micros() as u64,
        }
    }

    /// A request at `now`; whether the view was already wanted before it (then
    /// the latest picture is at most one picture period old).
    pub fn want_at(&self, now: Instant) -> bool {
        let was = self.wanted_at(now);
        self.last_us.fetch_max(self.stamp(now), Ordering::Relaxed);
        was
    }
}

/// Whether the vision thread makes the view (annotation, JPEG, raw copy) of the
/// frame at `now`: only while it is wanted, and at most once per `period`.
pub fn view_due(last: Option<Instant>, now: Instant, wanted: bool, period: Duration) -> bool {
    wanted && last.is_none_or(|t| now.saturating_duration_since(t) >= period)
}

/// The latest picture of `rx` for a request now. When nobody had asked within
/// the window (so the thread made none lately) or there is none yet, it waits up
/// to `wait` for the next one; on a timeout (camera lost) it is what there is.
pub async fn fresh<T: Clone>(
    rx: &watch::Receiver<Option<T>>,
    demand: &ViewDemand,
    wait: Duration,
) -> Option<T> {
    let was_wanted = demand.want_at(Instant::now());
    let mut rx = rx.clone();
    let current = rx.borrow_and_update().clone();
    if was_wanted && current.is_some() {
        return current;
    }
    match tokio::time::timeout(wait, rx.changed()).await {
        Ok(Ok(())) => rx.borrow().clone().or(current),
        _ => current,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn nobody_asked_nothing_is_wanted() {
        let t0 = Instant::now();
        let d = ViewDemand::new(t0);
        assert!(!d.wanted_at(t0));
        assert!(!d.wanted_at(t0 + ms(10_000)));
    }

    #[test]
    fn a_request_keeps_the_view_wanted_for_the_window_only() {
        let t0 = Instant::now();
        let d = ViewDemand::new(t0);
        assert!(!d.want_at(t0 + ms(100)), "the first request finds it idle");
        assert!(d.wanted_at(t0 + ms(100)));
        assert!(d.wanted_at(t0 + ms(100) + ViewDemand::WINDOW));
        assert!(!d.wanted_at(t0 + ms(101) + ViewDemand::WINDOW));
        // A poller every 500 ms keeps it wanted; each request finds it active.
        for k in 1..10 {
            assert!(d.want_at(t0 + ms(100 + 500 * k)));
        }
        assert!(!d.want_at(t0 + ms(100 + 500 * 9) + ms(2_500)));
    }

    #[test]
    fn a_late_request_never_moves_the_demand_back() {
        let t0 = Instant::now();
        let d = ViewDemand::new(t0);
        d.want_at(t0 + ms(5_000));
        d.want_at(t0 + ms(1_000)); // another thread's older stamp, stored late
        assert!(d.wanted_at(t0 + ms(6_500)));
    }

    #[test]
    fn the_view_is_made_at_its_rate_while_wanted_only() {
        let t0 = Instant::now();
        let p = ms(100);
        assert!(!view_due(None, t0, false, p), "unwatched: never");
        assert!(view_due(None, t0, true, p), "the first one at once");
        assert!(!view_due(Some(t0), t0 + ms(99), true, p));
        assert!(view_due(Some(t0), t0 + ms(100), true, p));
        assert!(!view_due(Some(t0), t0 + ms(5_000), false, p));
    }

    #[tokio::test]
    async fn a_request_after_a_quiet_spell_waits_for_a_fresh_picture() {
        let d = ViewDemand::default();
        let (tx, rx) = watch::channel(Some(1u32));
        let sender = tokio::spawn(async move {
            tokio::time::sleep(ms(20)).await;
            tx.send_replace(Some(2));
            tx
        });
        // Idle before: the stale 1 is not served, the next picture is.
        assert_eq!(fresh(&rx, &d, ms(5_000)).await, Some(2));
        let tx = sender.await.unwrap();
        // Now wanted: the latest is served at once.
        assert_eq!(fresh(&rx, &d, ms(5_000)).await, Some(2));
        drop(tx);
    }

    #[tokio::test]
    async fn without_a_new_picture_the_request_gets_what_there_is() {
        let d = ViewDemand::default();
        let (_tx, rx) = watch::channel(Some(7u32));
        assert_eq!(fresh(&rx, &d, ms(10)).await, Some(7));
        let (_tx, none) = watch::channel(None::<u32>);
        assert_eq!(fresh(&none, &ViewDemand::default(), ms(10)).await, None);
    }
}
