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

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

pub use brittlestar_safety::{
    Decision, SafetyConfig, SafetyStatus, SafetySupervisor, SupervisedMask, Trip, TripReason,
};

/// One pull of the e-stop line, numbered from 1 in the order the pulls were made.
pub type Pull = u64;

/// The e-stop line: pulled by the direct path (without waiting for the pilot's
/// queue), read by the pilot before every mask it lets through its supervisor
/// and by the link actor before every mask it sends (one let through just
/// before the pull is refused there), released by the pilot when a resume is
/// accepted.
///
/// Each pull is numbered, and a resume releases the line only up to the last
/// pull whose stop the pilot has taken ([`Self::take`]). A resume queued behind
/// a busy pilot *before* a newer stop therefore leaves the newer pull in force:
/// the line stays pulled until a resume that comes after that stop, and no mask
/// goes out in between. It carries nothing but the pulls.
#[derive(Debug, Clone, Default)]
pub struct EstopLatch(Arc<Line>);

#[derive(Debug, Default)]
struct Line {
    /// The number of the latest pull (0: never pulled).
    pulled: AtomicU64,
    /// The latest pull whose stop the pilot has taken.
    taken: AtomicU64,
    /// Pulls up to this one are released.
    released: AtomicU64,
}

impl EstopLatch {
    pub fn new() -> Self {
        Self::default()
    }

    /// Pulls the line: every mask from now on is refused until a resume that
    /// follows this pull's stop. Its number, for the stop the pilot takes.
    pub fn trip(&self) -> Pull {
        self.0.pulled.fetch_add(1, Ordering::SeqCst) + 1
    }

    /// Whether the line is pulled (a pull not yet released).
    pub fn is_tripped(&self) -> bool {
        self.0.pulled.load(Ordering::SeqCst) > self.0.released.load(Ordering::SeqCst)
    }

    /// The pilot has taken the stop of `pull`: a resume it accepts from now on
    /// may release the line up to it.
    pub fn take(&self, pull: Pull) {
        self.0.taken.fetch_max(pull, Ordering::SeqCst);
    }

    /// Releases the line up to the last pull taken (a resume the pilot
    /// accepted); whether it is free now. `false`: a newer stop pulled it and
    /// waits in the pilot's queue, so the line stays pulled for it.
    pub fn release(&self) -> bool {
        let taken = self.0.taken.load(Ordering::SeqCst);
        self.0.released.fetch_max(taken, Ordering::SeqCst);
        !self.is_tripped()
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
        let pull = direct.trip();
        assert!(pilot.is_tripped());
        pilot.take(pull);
        assert!(pilot.release());
        assert!(!direct.is_tripped());
    }

    /// A resume the pilot takes before a newer stop (both queued behind a busy
    /// turn) releases only the pull it follows: the newer one keeps the line
    /// pulled until a resume after its own stop.
    #[test]
    fn a_resume_queued_before_a_newer_stop_leaves_the_line_pulled() {
        let line = EstopLatch::new();
        let first = line.trip();
        line.take(first);
        // The pilot is busy: a resume is queued, then a stop pulls the line again.
        let second = line.trip();
        assert!(second > first);
        // The resume is taken first: the older pull goes, the newer stays.
        assert!(!line.release());
        assert!(line.is_tripped());
        // Then the newer stop, then a resume after it.
        line.take(second);
        assert!(line.is_tripped(), "taking a stop releases nothing");
        assert!(line.release());
        assert!(!line.is_tripped());
        // A resume with nothing pulled is harmless, and a pull after it holds.
        assert!(line.release());
        let third = line.trip();
        assert!(!line.release(), "a pull not yet taken is not released");
        line.take(third);
        assert!(line.release());
    }

    /// A resume before any stop was taken releases nothing.
    #[test]
    fn a_pull_whose_stop_was_never_taken_stays() {
        let line = EstopLatch::new();
        assert!(!line.is_tripped());
        line.trip();
        assert!(!line.release());
        assert!(line.is_tripped());
    }
}
