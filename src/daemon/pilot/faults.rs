//! Fault injection into the mission actor, for the daemon's own tests: a
//! panic (the failure path), a wedge (the health watchdog) and a stall (an
//! e-stop must not wait for the pilot). They come on a channel of their own
//! that only the test hooks of `src/daemon.rs` feed, never from the API, and
//! are not variants of any production command.

use std::time::Duration;

use tracing::warn;

/// Fault injection for tests, on a channel of its own (never from the API).
#[derive(Debug)]
pub enum FaultHook {
    /// The mission actor panics (the daemon's failure path).
    Panic,
    /// The mission actor blocks for good (the health watchdog).
    Wedge,
    /// The mission actor is busy for this long (an e-stop must not wait for it).
    Stall(Duration),
}

/// Does what the hook says, on the mission actor's own task.
pub(super) fn on_fault_hook(hook: FaultHook) {
    match hook {
        FaultHook::Wedge => {
            warn!("TEST HOOK: the mission actor is wedged");
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
        FaultHook::Stall(d) => {
            warn!(
                ms = d.as_millis() as u64,
                "TEST HOOK: the mission actor stalls"
            );
            std::thread::sleep(d);
        }
        FaultHook::Panic => panic!("injected fault: the mission actor panics"),
    }
}
