//! The serial link to the central board (or the simulator's pty): the only owner
//! of the port. It opens the port, runs the `Hello` handshake with a version
//! check, keeps both heartbeats going, sends each command with retries until the
//! robot's `Ack` (which carries the applied mask), times round trips, counts every
//! dropped frame, and on unplug, end of file or silence announces a cut-off
//! ([`LinkEvent::Lost`]) and reconnects with backoff. Its state is a `watch` of
//! [`LinkStatus`]; callers hold a cloneable [`LinkHandle`].
//!
//! The parts: `session` holds every protocol rule as a synchronous state machine
//! on an explicit clock (`Session`, crate-private: the handle is the only way
//! to the port); `actor` is the thin tokio shell that owns
//! the port and performs what the session says; `connector` opens streams;
//! `types` holds the config section and the status, event and error types. The
//! handle lives beside its actor (`actor`: [`LinkHandle`]); this root holds
//! [`spawn`].
//!
//! It must not decide what to actuate: it sends exactly the masks it is given
//! (but none while the e-stop line, [`EstopLatch`], is pulled: those it refuses
//! with [`LinkError::Estopped`]), and [`LinkHandle::send`] only takes a
//! [`LinkRequest`], whose mask is a [`SupervisedMask`], which only the safety
//! supervisor makes; plus its own `AllOff` at every session start and at
//! shutdown.

mod actor;
mod connector;
mod session;
mod types;

use std::sync::Arc;

use tokio_util::sync::CancellationToken;

use actor::LinkActor;
pub use actor::{LinkHandle, LinkRequest};
pub use connector::{ChannelConnector, Connector, SerialConnector};
pub use types::{
    DecodeTotals, FrameBasis, LinkConfig, LinkCounters, LinkError, LinkEvent, LinkState, LinkStatus,
};

use crate::metrics::Metrics;
use crate::safety::EstopLatch;

/// Starts the link actor on the current runtime. It runs until `cancel` fires;
/// then, if a session is open, it sends `AllOff` and waits (bounded) for its ack.
pub fn spawn<C: Connector>(
    config: LinkConfig,
    connector: C,
    metrics: Option<Arc<Metrics>>,
    estop: EstopLatch,
    cancel: CancellationToken,
) -> (LinkHandle, tokio::task::JoinHandle<()>) {
    let (actor, handle) = LinkActor::new(config, connector, metrics, estop, cancel);
    (handle, tokio::spawn(actor.run()))
}
