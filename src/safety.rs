//! The daemon's side of the host safety supervisor: [`SafetyHandle`] shares one
//! [`SafetySupervisor`] between the executor, the link and HTTP, on tokio's clock
//! (so `tokio::time::pause` drives it in tests).
//!
//! The rules themselves (max on, min off, duty, simultaneous, leases, stale pose,
//! lost link, e-stop, shutdown) live in the `brittlestar-safety` crate (`safety/`),
//! re-exported here so every `crate::safety::X` path names them; this module owns
//! only the sharing and the clock. It must not add a rule of its own, and it must
//! not do I/O: the caller sends what [`Decision`] says.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use brittlestar_protocol::Mask;
pub use brittlestar_safety::{
    Decision, SafetyConfig, SafetyStatus, SafetySupervisor, SupervisedMask, Trip, TripReason,
};

/// A [`SafetySupervisor`] shared by the executor, the link and HTTP, with the
/// clock they agree on (tokio's, so `tokio::time::pause` drives it in tests).
/// The lock is never held across an `.await`.
#[derive(Debug, Clone)]
pub struct SafetyHandle {
    inner: Arc<Mutex<SafetySupervisor>>,
    epoch: tokio::time::Instant,
}

impl SafetyHandle {
    pub fn new(supervisor: SafetySupervisor) -> Self {
        Self {
            inner: Arc::new(Mutex::new(supervisor)),
            epoch: tokio::time::Instant::now(),
        }
    }

    /// Time since this handle's epoch.
    pub fn now(&self) -> Duration {
        tokio::time::Instant::now().saturating_duration_since(self.epoch)
    }

    /// The tokio instant `t` after this handle's epoch (where to sleep until a
    /// time on the supervisor's clock).
    pub fn instant_at(&self, t: Duration) -> tokio::time::Instant {
        self.epoch + t
    }

    /// Runs `f` on the supervisor with the current time. A panic elsewhere that
    /// poisoned the lock does not stop safety: the state is used as it is.
    pub fn with<R>(&self, f: impl FnOnce(&mut SafetySupervisor, Duration) -> R) -> R {
        let now = self.now();
        let mut guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut guard, now)
    }

    pub fn filter(&self, requested: Mask, lease_ms: u32) -> Decision {
        self.with(|s, now| s.filter(now, requested, lease_ms))
    }
    pub fn tick(&self) -> Option<Decision> {
        self.with(|s, now| s.tick(now))
    }
    pub fn pose_seen(&self) {
        self.with(|s, now| s.pose_seen(now))
    }
    pub fn link_heard(&self) {
        self.with(|s, now| s.link_heard(now))
    }
    pub fn link_lost(&self) -> Decision {
        self.with(|s, now| s.link_lost(now))
    }
    pub fn estop(&self) -> Decision {
        self.with(|s, now| s.estop(now))
    }
    pub fn resume(&self) -> bool {
        self.with(|s, _| s.resume())
    }
    pub fn shutdown(&self) -> Decision {
        self.with(|s, now| s.shutdown(now))
    }
    pub fn status(&self) -> SafetyStatus {
        self.with(|s, now| s.status(now))
    }
    pub fn active_fault(&self) -> Option<TripReason> {
        self.with(|s, now| s.active_fault(now))
    }
    pub fn cooling_wait(&self, needs: &[(usize, Duration)]) -> Duration {
        self.with(|s, now| s.cooling_wait(now, needs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The handle's clock is tokio's: paused time drives the supervisor's rules.
    #[tokio::test(start_paused = true)]
    async fn the_handle_runs_the_rules_on_tokio_time() {
        let h = SafetyHandle::new(SafetySupervisor::new(SafetyConfig::default()));
        h.pose_seen();
        h.link_heard();
        let d = h.filter(Mask::from_bits_truncate(1), 300);
        assert_eq!((d.mask(), d.lease_ms()), (Mask::from_bits_truncate(1), 300));
        tokio::time::advance(Duration::from_millis(1001)).await;
        assert_eq!(h.now(), Duration::from_millis(1001));
        h.link_heard();
        // No pose for 1001 ms: stale, so nothing may turn on.
        assert_eq!(h.active_fault(), Some(TripReason::StalePose));
        assert!(h.filter(Mask::from_bits_truncate(1), 300).is_all_off());
        assert!(h.status().pose_stale);
        assert!(h.estop().is_all_off());
        assert!(h.status().estop);
        assert!(h.resume());
    }
}
