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
//! `types` holds the config section and the status, event and error types. This
//! root holds the handle and [`spawn`].
//!
//! It must not decide what to actuate: it sends exactly the masks it is given,
//! and [`LinkHandle::actuate`] only takes a [`SupervisedMask`], which only the
//! safety supervisor makes; plus its own `AllOff` at every session start and at
//! shutdown.

mod actor;
mod connector;
mod session;
mod types;

use std::sync::Arc;
use std::time::Duration;

use brittlestar_protocol::{Ack, HostMsg, Limits, Status};
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::timeout;
use tokio_util::sync::CancellationToken;

use actor::{LinkActor, LinkCmd};
pub use connector::{ChannelConnector, Connector, SerialConnector};
pub use types::{
    DecodeTotals, FrameBasis, LinkConfig, LinkCounters, LinkError, LinkEvent, LinkState, LinkStatus,
};

use crate::metrics::Metrics;
use crate::safety::SupervisedMask;

/// The cloneable handle of the link actor.
#[derive(Clone, Debug)]
pub struct LinkHandle {
    tx: mpsc::Sender<LinkCmd>,
    status: watch::Receiver<LinkStatus>,
    events: broadcast::Sender<LinkEvent>,
}

impl LinkHandle {
    async fn send(&self, msg: HostMsg) -> Result<Ack, LinkError> {
        self.send_timed(msg, None).await
    }

    async fn send_timed(&self, msg: HostMsg, basis: Option<FrameBasis>) -> Result<Ack, LinkError> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(LinkCmd::Send { msg, reply, basis })
            .await
            .map_err(|_| LinkError::Closed)?;
        rx.await.map_err(|_| LinkError::Closed)?
    }

    /// Sets the complete SMA state (the supervised mask on with its lease, all
    /// others off) and returns the robot's ack (check `result` and `refused`).
    pub async fn actuate(&self, mask: SupervisedMask) -> Result<Ack, LinkError> {
        self.send(HostMsg::Actuate {
            mask: mask.mask(),
            lease_ms: mask.lease_ms(),
        })
        .await
    }

    /// [`LinkHandle::actuate`] for a mask decided on a camera frame: when its
    /// bytes are written to the port the link observes the frame-to-mask
    /// latency ([`FrameBasis::latency`]) in `brittlestar_frame_to_mask_latency_seconds`.
    pub async fn actuate_timed(
        &self,
        mask: SupervisedMask,
        basis: FrameBasis,
    ) -> Result<Ack, LinkError> {
        self.send_timed(
            HostMsg::Actuate {
                mask: mask.mask(),
                lease_ms: mask.lease_ms(),
            },
            Some(basis),
        )
        .await
    }

    /// Every SMA off; returns the ack (its `applied` is empty).
    pub async fn all_off(&self) -> Result<Ack, LinkError> {
        self.send(HostMsg::AllOff).await
    }

    /// Tightens the robot's limits.
    pub async fn set_limits(&self, limits: Limits) -> Result<Ack, LinkError> {
        self.send(HostMsg::SetLimits(limits)).await
    }

    /// The robot's full status report.
    pub async fn robot_status(&self) -> Result<Status, LinkError> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(LinkCmd::Status { reply })
            .await
            .map_err(|_| LinkError::Closed)?;
        rx.await.map_err(|_| LinkError::Closed)?
    }

    /// The link's state, updated on every change.
    pub fn status(&self) -> watch::Receiver<LinkStatus> {
        self.status.clone()
    }

    /// Cut-offs, trips and acks as they happen.
    pub fn events(&self) -> broadcast::Receiver<LinkEvent> {
        self.events.subscribe()
    }

    /// Waits until the link is up (or `deadline` passes).
    pub async fn wait_up(&self, within: Duration) -> bool {
        let mut rx = self.status.clone();
        timeout(within, rx.wait_for(|s| s.state == LinkState::Up))
            .await
            .is_ok_and(|r| r.is_ok())
    }
}

/// Starts the link actor on the current runtime. It runs until `cancel` fires;
/// then, if a session is open, it sends `AllOff` and waits (bounded) for its ack.
pub fn spawn<C: Connector>(
    config: LinkConfig,
    connector: C,
    metrics: Option<Arc<Metrics>>,
    cancel: CancellationToken,
) -> (LinkHandle, tokio::task::JoinHandle<()>) {
    let (tx, rx) = mpsc::channel(64);
    let (status_tx, status_rx) = watch::channel(LinkStatus::new(connector.describe()));
    let (events, _) = broadcast::channel(256);
    let actor = LinkActor::new(
        config,
        connector,
        metrics,
        cancel,
        rx,
        status_tx,
        events.clone(),
    );
    let task = tokio::spawn(actor.run());
    (
        LinkHandle {
            tx,
            status: status_rx,
            events,
        },
        task,
    )
}
