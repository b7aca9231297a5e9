//! The daemon's side of the host safety supervisor. The rules themselves (max on,
//! min off, duty, simultaneous, leases, stale pose, lost link, e-stop, shutdown)
//! live in the `brittlestar-safety` crate (`safety/`), re-exported here so every
//! `crate::safety::X` path names them. The daemon's one [`SafetySupervisor`] is
//! owned by value by the pilot's shell (`src/daemon/pilot.rs`), which plays each
//! primitive through it; nothing else holds it.
//!
//! This module adds only [`EstopLatch`]: the e-stop line from `POST /stop`'s
//! direct path to that shell, which latches the supervisor at its next turn
//! before it lets any mask out. It must not add a rule of its own, and it must
//! not do I/O.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

pub use brittlestar_safety::{
    Decision, SafetyConfig, SafetyStatus, SafetySupervisor, SupervisedMask, Trip, TripReason,
};

/// The e-stop line: set by the direct path (without waiting for the pilot's
/// queue), read by the pilot before every mask it lets through its supervisor
/// and by the link actor before every mask it sends (one let through just
/// before the pull is refused there), cleared by the pilot when a resume is
/// accepted. It carries nothing but the latch.
#[derive(Debug, Clone, Default)]
pub struct EstopLatch(Arc<AtomicBool>);

impl EstopLatch {
    pub fn new() -> Self {
        Self::default()
    }

    /// Pulls the line: every mask from now on is refused until a resume.
    pub fn trip(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether the line is pulled.
    pub fn is_tripped(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Releases the line (a resume the pilot accepted).
    pub fn release(&self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every clone is the same line: the direct path's trip is what the pilot
    /// reads, and its release is seen by the direct path.
    #[test]
    fn the_latch_is_one_line_across_clones() {
        let direct = EstopLatch::new();
        let pilot = direct.clone();
        assert!(!pilot.is_tripped());
        direct.trip();
        assert!(pilot.is_tripped());
        pilot.release();
        assert!(!direct.is_tripped());
    }
}
