//! The link actor and its handle. The actor is a thin tokio shell around
//! [`Session`]: it owns the port (opened by a [`Connector`]), feeds the session
//! the bytes it reads, the commands it receives and the time, performs the
//! session's outputs (writes with a bounded wait, replies, events, metrics, the
//! published status) and reconnects with backoff. [`LinkHandle`] is what every
//! caller holds (mpsc in, oneshot out). A planned primitive's first mask carries
//! its [`FrameBasis`] (capture, decision, hand-over), so the actor times
//! frame-to-mask latency at its write.
//!
//! It must not make protocol decisions (those are the session's) nor decide what
//! to actuate: it forwards exactly the commands its handle gives it, and the
//! handle only takes a [`SupervisedMask`], which only the safety supervisor
//! makes. Every acknowledged command is announced as [`LinkEvent::Acked`] (the
//! recorder's `/link/masks` is written from those).

use std::collections::HashMap;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use brittlestar_protocol::{Ack, HostMsg, Limits, Status};
use tokio::io::{AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::{sleep_until, timeout, Instant};
use tokio_util::sync::CancellationToken;
use tracing::debug;

use super::connector::Connector;
use super::session::{Metric, Output, ReqId, Session, SessionEnd};
use super::types::{FrameBasis, LinkConfig, LinkError, LinkEvent, LinkState, LinkStatus};
use crate::metrics::Metrics;
use crate::safety::{EstopLatch, SupervisedMask};

/// The cloneable handle of the link actor.
#[derive(Clone, Debug)]
pub struct LinkHandle {
    tx: mpsc::Sender<LinkCmd>,
    status: watch::Receiver<LinkStatus>,
    events: broadcast::Sender<LinkEvent>,
}

impl LinkHandle {
    pub(super) fn new(
        tx: mpsc::Sender<LinkCmd>,
        status: watch::Receiver<LinkStatus>,
        events: broadcast::Sender<LinkEvent>,
    ) -> Self {
        Self { tx, status, events }
    }

    /// Hands `request` to the actor at once when its queue has room (the
    /// usual case), so the actor can write it while the caller goes on;
    /// otherwise when the returned future is first polled. The future is the
    /// robot's ack (check `result` and `refused`). A mask decided on a camera
    /// frame carries its `basis`: when its bytes are written to the port the
    /// link observes the frame-to-mask latency ([`FrameBasis::latency`]) in
    /// `brittlestar_frame_to_mask_latency_seconds`.
    pub fn send(
        &self,
        request: LinkRequest,
    ) -> impl Future<Output = Result<Ack, LinkError>> + Send + 'static {
        let (msg, basis) = match request {
            LinkRequest::Actuate { mask, basis } => (
                HostMsg::Actuate {
                    mask: mask.mask(),
                    lease_ms: mask.lease_ms(),
                },
                basis,
            ),
            LinkRequest::AllOff => (HostMsg::AllOff, None),
            LinkRequest::SetLimits(limits) => (HostMsg::SetLimits(limits), None),
        };
        let (reply, rx) = oneshot::channel();
        let waiting = match self.tx.try_send(LinkCmd::Send { msg, reply, basis }) {
            Ok(()) => Ok(None),
            Err(mpsc::error::TrySendError::Full(cmd)) => Ok(Some((self.tx.clone(), cmd))),
            Err(mpsc::error::TrySendError::Closed(_)) => Err(LinkError::Closed),
        };
        async move {
            if let Some((tx, cmd)) = waiting? {
                tx.send(cmd).await.map_err(|_| LinkError::Closed)?;
            }
            rx.await.map_err(|_| LinkError::Closed)?
        }
    }

    /// Sets the complete SMA state (the supervised mask on with its lease, all
    /// others off): [`Self::send`] of [`LinkRequest::Actuate`].
    pub fn actuate(
        &self,
        mask: SupervisedMask,
        basis: Option<FrameBasis>,
    ) -> impl Future<Output = Result<Ack, LinkError>> + Send + 'static {
        self.send(LinkRequest::Actuate { mask, basis })
    }

    /// Every SMA off; the ack's `applied` is empty. Handed over as
    /// [`Self::send`] hands over.
    pub fn all_off(&self) -> impl Future<Output = Result<Ack, LinkError>> + Send + 'static {
        self.send(LinkRequest::AllOff)
    }

    /// Tightens the robot's limits.
    pub async fn set_limits(&self, limits: Limits) -> Result<Ack, LinkError> {
        self.send(LinkRequest::SetLimits(limits)).await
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

/// What a caller may ask the robot to do. A mask to actuate is only ever a
/// [`SupervisedMask`] (which only the safety supervisor makes): there is no
/// way to put an unsupervised mask on the port.
#[derive(Debug)]
pub enum LinkRequest {
    /// The complete SMA state: the mask on with its lease, all others off.
    Actuate {
        mask: SupervisedMask,
        /// The camera frame and the decision it came from, when one did.
        basis: Option<FrameBasis>,
    },
    /// Every SMA off.
    AllOff,
    /// Tightens the robot's limits.
    SetLimits(Limits),
}

/// What the handle asks of the actor.
pub(super) enum LinkCmd {
    Send {
        msg: HostMsg,
        reply: oneshot::Sender<Result<Ack, LinkError>>,
        /// A mask decided on a camera frame: its frame-to-mask latency is
        /// observed when its bytes are written.
        basis: Option<FrameBasis>,
    },
    Status {
        reply: oneshot::Sender<Result<Status, LinkError>>,
    },
}

impl std::fmt::Debug for LinkCmd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkCmd::Send { msg, .. } => write!(f, "Send({msg:?})"),
            LinkCmd::Status { .. } => f.write_str("Status"),
        }
    }
}

pub(super) struct LinkActor<C> {
    config: LinkConfig,
    connector: C,
    metrics: Option<Arc<Metrics>>,
    cancel: CancellationToken,
    rx: mpsc::Receiver<LinkCmd>,
    status: watch::Sender<LinkStatus>,
    events: broadcast::Sender<LinkEvent>,
    session: Session,
    next_id: ReqId,
    replies: HashMap<ReqId, oneshot::Sender<Result<Ack, LinkError>>>,
    status_replies: HashMap<ReqId, oneshot::Sender<Result<Status, LinkError>>>,
    /// The e-stop line: while it is pulled, no `Actuate` reaches the session.
    estop: EstopLatch,
}

/// The session clock: tokio's (so paused test time works), as a std instant.
fn now() -> std::time::Instant {
    Instant::now().into_std()
}

impl<C: Connector> LinkActor<C> {
    /// The actor and the handle its callers hold (the command queue, the
    /// status `watch` and the events `broadcast` between them).
    pub(super) fn new(
        config: LinkConfig,
        connector: C,
        metrics: Option<Arc<Metrics>>,
        estop: EstopLatch,
        cancel: CancellationToken,
    ) -> (Self, LinkHandle) {
        let (tx, rx) = mpsc::channel(64);
        let (status, status_rx) = watch::channel(LinkStatus::new(connector.describe()));
        let (events, _) = broadcast::channel(256);
        let handle = LinkHandle::new(tx, status_rx, events.clone());
        let session = Session::new(config.clone(), connector.describe());
        let actor = Self {
            config,
            connector,
            metrics,
            cancel,
            rx,
            status,
            events,
            session,
            next_id: 0,
            replies: HashMap::new(),
            status_replies: HashMap::new(),
            estop,
        };
        (actor, handle)
    }

    fn publish(&self) {
        let current = self.session.status();
        self.status.send_if_modified(|s| {
            if s == current {
                false
            } else {
                s.clone_from(current);
                true
            }
        });
    }

    pub(super) async fn run(mut self) {
        let min = Duration::from_millis(self.config.reconnect_min_ms);
        let max = Duration::from_millis(self.config.reconnect_max_ms);
        let mut backoff = min;
        let name = self.connector.describe();
        loop {
            if self.cancel.is_cancelled() {
                break;
            }
            self.session.connecting();
            self.publish();
            let opened = tokio::select! {
                () = self.cancel.cancelled() => break,
                r = self.connector.connect() => r,
            };
            let wait = match opened {
                Ok(stream) => {
                    debug!(port = %name, "link: port open");
                    match self.run_stream(stream).await {
                        SessionEnd::Cancelled => break,
                        SessionEnd::Lost(reason) => {
                            backoff = min;
                            reason
                        }
                        SessionEnd::VersionMismatch(robot) => {
                            backoff = max;
                            LinkError::VersionMismatch {
                                host: brittlestar_protocol::PROTOCOL_VERSION,
                                robot,
                            }
                            .to_string()
                        }
                    }
                }
                Err(e) => {
                    let reason = format!("cannot open {name}: {e}");
                    debug!("link: {reason}");
                    reason
                }
            };
            self.session.down(wait.clone());
            self.publish();
            // Wait out the backoff, refusing commands meanwhile.
            let until = Instant::now() + backoff;
            loop {
                tokio::select! {
                    () = self.cancel.cancelled() => return,
                    () = sleep_until(until) => break,
                    cmd = self.rx.recv() => match cmd {
                        Some(cmd) => refuse(cmd, &wait),
                        None => return,
                    },
                }
            }
            backoff = (backoff * 2).min(max);
        }
        self.session.stopped();
        self.publish();
    }

    /// One stream, from the handshake to the end of its session.
    async fn run_stream(&mut self, stream: C::Stream) -> SessionEnd {
        let (mut rd, mut wr) = tokio::io::split(stream);
        let mut buf = vec![0u8; 4096];
        self.session.open(now());
        loop {
            // A cancellation that came while the actor was not waiting below
            // (writing, say) is taken here: the select's arm only sees one
            // that comes while it waits. The session's shutdown is idempotent.
            if self.cancel.is_cancelled() {
                self.session.shutdown(now());
            }
            if let Some(end) = self.perform(&mut wr).await {
                return end;
            }
            let wake = self.session.next_deadline().map_or_else(
                || Instant::now() + Duration::from_secs(3600),
                Instant::from_std,
            );
            let shutting_down = self.cancel.is_cancelled();
            let commands = self.session.accepts_commands() && !shutting_down;
            tokio::select! {
                biased;
                () = self.cancel.cancelled(), if !shutting_down => self.session.shutdown(now()),
                r = rd.read(&mut buf) => match r {
                    Ok(0) => self.session.on_eof(),
                    Ok(n) => self.session.on_bytes(now(), &buf[..n]),
                    Err(e) => self.session.on_io_error(format!("read failed: {e}")),
                },
                cmd = self.rx.recv(), if commands => {
                    // Every handle is gone: nothing can be asked any more.
                    let Some(cmd) = cmd else {
                        return SessionEnd::Cancelled;
                    };
                    self.next_id += 1;
                    let id = self.next_id;
                    match cmd {
                        // Taken in queue order: a mask queued after the
                        // e-stop's all-off was queued after the line was
                        // pulled, so it never supersedes that all-off.
                        LinkCmd::Send { msg: HostMsg::Actuate { .. }, reply, .. }
                            if self.estop.is_tripped() =>
                        {
                            debug!("a mask after the e-stop: refused");
                            let _ = reply.send(Err(LinkError::Estopped));
                        }
                        LinkCmd::Send { msg, reply, basis } => {
                            self.replies.insert(id, reply);
                            self.session.command(now(), id, msg, basis);
                        }
                        LinkCmd::Status { reply } => {
                            self.status_replies.insert(id, reply);
                            self.session.status_request(now(), id);
                        }
                    }
                }
                () = sleep_until(wake) => self.session.tick(now()),
            }
        }
    }

    /// Performs the session's outputs; the session's end, once it ended.
    async fn perform<W: AsyncWrite + Unpin>(&mut self, wr: &mut W) -> Option<SessionEnd> {
        let mut ended = None;
        while let Some(out) = self.session.poll_output() {
            // Whoever hears of an event or a reply sees the status it left.
            self.publish();
            match out {
                Output::Write(bytes) => match self.write_frame(wr, &bytes).await {
                    Ok(()) => self.session.on_written(),
                    Err(e) => self.session.on_io_error(e),
                },
                Output::TimedWrite { bytes, basis } => match self.write_frame(wr, &bytes).await {
                    Ok(()) => {
                        // The wall clock, as the vision thread's capture times are.
                        self.observe_latency(&basis, std::time::Instant::now());
                        self.session.on_written();
                    }
                    Err(e) => self.session.on_io_error(e),
                },
                Output::Reply { id, result } => {
                    if let Some(r) = self.replies.remove(&id) {
                        let _ = r.send(result);
                    }
                }
                Output::StatusReply { id, result } => {
                    if let Some(r) = self.status_replies.remove(&id) {
                        let _ = r.send(result);
                    }
                }
                Output::Event(ev) => {
                    let _ = self.events.send(ev);
                }
                Output::Metric(m) => {
                    if let Some(metrics) = &self.metrics {
                        match m {
                            Metric::MaskSent => metrics.masks_sent.inc(),
                            Metric::Rtt(rtt) => metrics.link_rtt.observe(rtt),
                            Metric::SafetyTrip => metrics.safety_trips.inc(),
                        }
                    }
                }
                Output::Ended(end) => ended = Some(end),
            }
        }
        self.publish();
        ended
    }

    /// A timed mask's bytes were written at `written`: its frame-to-mask
    /// latency and the parts of it.
    fn observe_latency(&self, basis: &FrameBasis, written: std::time::Instant) {
        if let Some(m) = &self.metrics {
            m.frame_to_mask.observe(basis.latency(written));
            m.frame_to_decision
                .observe(basis.decided.saturating_duration_since(basis.captured));
            m.handed_to_written
                .observe(written.saturating_duration_since(basis.handed));
        }
    }

    async fn write_frame<W: AsyncWrite + Unpin>(
        &self,
        w: &mut W,
        bytes: &[u8],
    ) -> Result<(), String> {
        let limit = Duration::from_millis(self.config.ack_timeout_ms.max(200));
        match timeout(limit, async {
            w.write_all(bytes).await?;
            w.flush().await
        })
        .await
        {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(format!("write failed: {e}")),
            Err(_) => Err("write timed out (is the other end reading?)".into()),
        }
    }
}

fn refuse(cmd: LinkCmd, why: &str) {
    match cmd {
        LinkCmd::Send { reply, .. } => {
            let _ = reply.send(Err(LinkError::Down(why.to_string())));
        }
        LinkCmd::Status { reply } => {
            let _ = reply.send(Err(LinkError::Down(why.to_string())));
        }
    }
}
