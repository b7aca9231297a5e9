//! The serial link actor: the only owner of the port to the central board (or the
//! simulator's pty). It opens the port, runs the `Hello` handshake with a version
//! check, keeps both heartbeats going, sends each command with retries until the
//! robot's `Ack` (which carries the applied mask), times round trips, counts every
//! dropped frame, and on unplug, end of file or silence announces a cut-off
//! ([`LinkEvent::Lost`]) and reconnects with backoff. Its state is a `watch` of
//! [`LinkStatus`]; callers hold a cloneable [`LinkHandle`].
//!
//! It must not decide what to actuate: it sends exactly the masks it is given
//! (which passed the safety supervisor) plus its own `AllOff` at every session
//! start and at shutdown.

use std::collections::VecDeque;
use std::future::Future;
use std::io;
use std::sync::Arc;
use std::time::Duration;

use brittlestar_protocol::{
    encode_vec, next_host_seq, Ack, AckResult, CentralMsg, DecodeStats, Decoder, Frame, HostMsg,
    Limits, Mask, Message, RobotMsg, Status, Trip, CENTRAL_SEQ, PROTOCOL_VERSION,
};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::{sleep_until, timeout, Instant};
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, trace, warn};

use crate::metrics::Metrics;

/// The `[link]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Serial device of the central board (`/dev/ttyACM0`, or a
    /// `/dev/serial/by-id/...` path). With `[sim]` enabled the daemon opens the
    /// simulator's pty instead and this is ignored.
    pub port: String,
    pub baud: u32,
    /// Host heartbeat period when no other command was sent, ms.
    pub heartbeat_ms: u64,
    /// Time to wait for an `Ack` before re-sending, ms.
    pub ack_timeout_ms: u64,
    /// Re-sends of an unacknowledged command before it fails.
    pub retries: u32,
    /// No frame at all from the robot for this long: the link is lost, ms.
    pub silence_ms: u64,
    /// Time for the whole `Hello` handshake, ms.
    pub handshake_timeout_ms: u64,
    /// First and largest wait between reconnection attempts, ms.
    pub reconnect_min_ms: u64,
    pub reconnect_max_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyACM0".into(),
            baud: 115_200,
            heartbeat_ms: u64::from(brittlestar_protocol::HOST_HEARTBEAT_MS),
            ack_timeout_ms: 120,
            retries: 2,
            silence_ms: 1000,
            handshake_timeout_ms: 1500,
            reconnect_min_ms: 100,
            reconnect_max_ms: 3000,
        }
    }
}

impl LinkConfig {
    /// Problems with the section, as `(key, message)`.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let watchdog = u64::from(Limits::DEFAULT.host_watchdog_ms);
        if self.heartbeat_ms == 0 || self.heartbeat_ms * 2 > watchdog {
            return Err((
                "heartbeat_ms",
                format!(
                    "must be between 1 and {} (half the robot's {watchdog} ms watchdog)",
                    watchdog / 2
                ),
            ));
        }
        if self.ack_timeout_ms == 0 || self.ack_timeout_ms > 5000 {
            return Err(("ack_timeout_ms", "must be between 1 and 5000".into()));
        }
        if self.silence_ms <= u64::from(brittlestar_protocol::ROBOT_HEARTBEAT_MS) {
            return Err((
                "silence_ms",
                format!(
                    "must exceed the robot's heartbeat period ({} ms)",
                    brittlestar_protocol::ROBOT_HEARTBEAT_MS
                ),
            ));
        }
        if self.reconnect_min_ms == 0 || self.reconnect_max_ms < self.reconnect_min_ms {
            return Err((
                "reconnect_max_ms",
                "reconnect_min_ms must be > 0 and reconnect_max_ms >= reconnect_min_ms".into(),
            ));
        }
        if self.baud == 0 {
            return Err(("baud", "must be > 0".into()));
        }
        Ok(())
    }
}

/// Where the link is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    /// Opening the port.
    Connecting,
    /// Port open, `Hello` exchange under way.
    Handshaking,
    /// Session open: commands flow.
    Up,
    /// Lost or not openable; retrying with backoff.
    Down,
    /// The robot speaks another protocol version: nothing will be actuated.
    VersionMismatch,
}

impl LinkState {
    pub fn as_str(self) -> &'static str {
        match self {
            LinkState::Connecting => "connecting",
            LinkState::Handshaking => "handshaking",
            LinkState::Up => "up",
            LinkState::Down => "down",
            LinkState::VersionMismatch => "version_mismatch",
        }
    }
}

/// Counters since the actor started (across sessions).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    pub frames_tx: u64,
    pub frames_rx: u64,
    pub retries: u64,
    pub timeouts: u64,
    /// Sessions opened after the first.
    pub reconnects: u64,
    pub sessions: u64,
    pub trips: u64,
    /// Valid frames that made no sense here (host frames echoed, stray acks).
    pub ignored: u64,
    /// Decoder drops, summed over sessions.
    pub decode: DecodeTotals,
}

/// [`DecodeStats`] summed over sessions, in `u64`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeTotals {
    pub bytes: u64,
    pub crc: u64,
    pub cobs: u64,
    pub truncated: u64,
    pub oversized: u64,
    pub unknown: u64,
    pub malformed: u64,
}

impl DecodeTotals {
    fn add(&mut self, s: &DecodeStats) {
        self.bytes += u64::from(s.bytes);
        self.crc += u64::from(s.crc_errors);
        self.cobs += u64::from(s.cobs_errors);
        self.truncated += u64::from(s.truncated);
        self.oversized += u64::from(s.oversized);
        self.unknown += u64::from(s.unknown_kind);
        self.malformed += u64::from(s.malformed);
    }

    fn plus(mut self, s: &DecodeStats) -> Self {
        self.add(s);
        self
    }

    /// Every dropped frame.
    pub fn dropped(&self) -> u64 {
        self.crc + self.cobs + self.truncated + self.oversized + self.unknown + self.malformed
    }

    /// `(kind, count)` for the metrics.
    pub fn by_kind(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("crc", self.crc),
            ("cobs", self.cobs),
            ("truncated", self.truncated),
            ("oversized", self.oversized),
            ("unknown", self.unknown),
            ("malformed", self.malformed),
        ]
    }
}

/// Everything known about the link, published on every change.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkStatus {
    pub state: LinkState,
    /// Why it is not up (or what happened last).
    pub detail: Option<String>,
    pub port: String,
    pub robot_version: Option<u16>,
    pub robot_uptime_ms: Option<u32>,
    /// Latest acknowledged round trip.
    pub rtt: Option<Duration>,
    /// SMAs the robot reports on (latest ack or heartbeat). Empty while the link is
    /// not up: the last report is stale then, and the robot's own host watchdog
    /// turns everything off within `host_watchdog_ms` of losing us.
    pub on: Mask,
    pub tripped: Mask,
    pub limits: Option<Limits>,
    /// The central's BLE link, when a central is in between.
    pub central_link_up: Option<bool>,
    pub counters: LinkCounters,
}

impl LinkStatus {
    fn new(port: String) -> Self {
        Self {
            state: LinkState::Connecting,
            detail: None,
            port,
            robot_version: None,
            robot_uptime_ms: None,
            rtt: None,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
            limits: None,
            central_link_up: None,
            counters: LinkCounters::default(),
        }
    }
}

/// What the rest of the daemon must hear about at once.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    /// A session opened (after handshake and a clean `AllOff`).
    Up { robot_version: u16 },
    /// Safety cut-off: the link was lost. Every primitive in flight must be
    /// abandoned; the robot's own watchdog turns its SMAs off, and the next
    /// session starts with an `AllOff`.
    Lost { reason: String },
    /// The robot turned SMAs off or refused them by a rule.
    Trip(Trip),
    /// The robot acknowledged a command (for the recorder).
    Acked { seq: u16, sent: HostMsg, ack: Ack },
    /// The central reports its BLE link to the robot.
    CentralLink { up: bool },
    /// The central turned the robot off because the host went quiet.
    HostSilent { silent_ms: u32 },
}

/// Why a command did not get its ack.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    #[error("the link to the robot is down: {0}")]
    Down(String),
    #[error("no ack for frame {seq} after {attempts} attempts")]
    Timeout { seq: u16, attempts: u32 },
    #[error("superseded by a newer command before its ack")]
    Superseded,
    #[error("the robot speaks protocol version {robot}, this daemon {host}: update one of them")]
    VersionMismatch { host: u16, robot: u16 },
    #[error("the link actor has stopped")]
    Closed,
}

/// How the actor opens its byte stream; tests hand out in-memory duplexes.
pub trait Connector: Send + Sync + 'static {
    type Stream: AsyncRead + AsyncWrite + Unpin + Send + 'static;
    /// Opens the stream (the port); may wait.
    fn connect(&mut self) -> impl Future<Output = io::Result<Self::Stream>> + Send;
    /// What is being opened, for logs and status.
    fn describe(&self) -> String;
}

/// Opens a serial port (USB CDC of the central, or a pty) with tokio-serial.
#[derive(Debug, Clone)]
pub struct SerialConnector {
    pub path: String,
    pub baud: u32,
}

impl Connector for SerialConnector {
    type Stream = tokio_serial::SerialStream;

    fn connect(&mut self) -> impl Future<Output = io::Result<Self::Stream>> + Send {
        let (path, baud) = (self.path.clone(), self.baud);
        async move {
            use tokio_serial::SerialPortBuilderExt;
            tokio_serial::new(&path, baud)
                .timeout(Duration::from_millis(50))
                .open_native_async()
                .map_err(|e| io::Error::other(format!("cannot open {path}: {e}")))
        }
    }

    fn describe(&self) -> String {
        format!("{} @ {} baud", self.path, self.baud)
    }
}

/// Hands out the streams sent on a channel, one per connection (tests, and the
/// in-process simulator when it reconnects).
pub struct ChannelConnector<S> {
    rx: mpsc::Receiver<S>,
    name: String,
}

impl<S> ChannelConnector<S> {
    pub fn new(rx: mpsc::Receiver<S>, name: impl Into<String>) -> Self {
        Self {
            rx,
            name: name.into(),
        }
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send + 'static> Connector for ChannelConnector<S> {
    type Stream = S;

    async fn connect(&mut self) -> io::Result<S> {
        self.rx
            .recv()
            .await
            .ok_or_else(|| io::Error::new(io::ErrorKind::NotConnected, "no more streams"))
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}

enum LinkCmd {
    Send {
        msg: HostMsg,
        reply: oneshot::Sender<Result<Ack, LinkError>>,
    },
    Status {
        reply: oneshot::Sender<Result<Status, LinkError>>,
    },
}

/// The cloneable handle of the link actor.
#[derive(Clone, Debug)]
pub struct LinkHandle {
    tx: mpsc::Sender<LinkCmd>,
    status: watch::Receiver<LinkStatus>,
    events: broadcast::Sender<LinkEvent>,
}

impl std::fmt::Debug for LinkCmd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkCmd::Send { msg, .. } => write!(f, "Send({msg:?})"),
            LinkCmd::Status { .. } => f.write_str("Status"),
        }
    }
}

impl LinkHandle {
    async fn send(&self, msg: HostMsg) -> Result<Ack, LinkError> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(LinkCmd::Send { msg, reply })
            .await
            .map_err(|_| LinkError::Closed)?;
        rx.await.map_err(|_| LinkError::Closed)?
    }

    /// Sets the complete SMA state (`mask` on with `lease_ms`, all others off) and
    /// returns the robot's ack (check `result` and `refused`).
    pub async fn actuate(&self, mask: Mask, lease_ms: u32) -> Result<Ack, LinkError> {
        self.send(HostMsg::Actuate { mask, lease_ms }).await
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
    let actor = LinkActor {
        config,
        connector,
        metrics,
        cancel,
        rx,
        status: status_tx,
        events: events.clone(),
        seq: 0,
        totals: DecodeTotals::default(),
    };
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

struct LinkActor<C> {
    config: LinkConfig,
    connector: C,
    metrics: Option<Arc<Metrics>>,
    cancel: CancellationToken,
    rx: mpsc::Receiver<LinkCmd>,
    status: watch::Sender<LinkStatus>,
    events: broadcast::Sender<LinkEvent>,
    seq: u16,
    /// Decoder drops of finished sessions.
    totals: DecodeTotals,
}

enum SessionEnd {
    Cancelled,
    Lost(String),
    VersionMismatch(u16),
}

#[derive(Debug)]
enum Waiter {
    /// A caller waits for the ack.
    Reply(oneshot::Sender<Result<Ack, LinkError>>),
    /// The actor's own heartbeat or all-off: nobody waits.
    Internal,
}

struct Pending {
    seq: u16,
    msg: HostMsg,
    bytes: Vec<u8>,
    first_sent: Instant,
    last_sent: Instant,
    attempts: u32,
    waiter: Waiter,
}

impl Pending {
    fn is_state_command(&self) -> bool {
        matches!(self.msg, HostMsg::Actuate { .. } | HostMsg::AllOff)
    }
}

impl<C: Connector> LinkActor<C> {
    fn next_seq(&mut self) -> u16 {
        self.seq = next_host_seq(self.seq);
        if self.seq == CENTRAL_SEQ {
            self.seq = next_host_seq(self.seq);
        }
        self.seq
    }

    fn set_state(&self, state: LinkState, detail: Option<String>) {
        self.status.send_modify(|s| {
            s.state = state;
            s.detail = detail;
            if state != LinkState::Up {
                s.rtt = None;
                s.on = Mask::EMPTY;
            }
        });
    }

    fn emit(&self, ev: LinkEvent) {
        let _ = self.events.send(ev);
    }

    async fn run(mut self) {
        let min = Duration::from_millis(self.config.reconnect_min_ms);
        let max = Duration::from_millis(self.config.reconnect_max_ms);
        let mut backoff = min;
        let name = self.connector.describe();
        loop {
            if self.cancel.is_cancelled() {
                break;
            }
            self.set_state(LinkState::Connecting, None);
            let opened = tokio::select! {
                () = self.cancel.cancelled() => break,
                r = self.connector.connect() => r,
            };
            let wait = match opened {
                Ok(stream) => {
                    debug!(port = %name, "link: port open");
                    match self.session(stream).await {
                        SessionEnd::Cancelled => break,
                        SessionEnd::Lost(reason) => {
                            backoff = min;
                            reason
                        }
                        SessionEnd::VersionMismatch(robot) => {
                            let e = LinkError::VersionMismatch {
                                host: PROTOCOL_VERSION,
                                robot,
                            };
                            error!(port = %name, "link: {e}");
                            self.set_state(LinkState::VersionMismatch, Some(e.to_string()));
                            backoff = max;
                            e.to_string()
                        }
                    }
                }
                Err(e) => {
                    let reason = format!("cannot open {name}: {e}");
                    debug!("link: {reason}");
                    reason
                }
            };
            if self.status.borrow().state != LinkState::VersionMismatch {
                self.set_state(LinkState::Down, Some(wait.clone()));
            }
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
        self.set_state(LinkState::Down, Some("shut down".into()));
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
            Ok(Ok(())) => {
                self.status.send_modify(|s| s.counters.frames_tx += 1);
                Ok(())
            }
            Ok(Err(e)) => Err(format!("write failed: {e}")),
            Err(_) => Err("write timed out (is the other end reading?)".into()),
        }
    }

    async fn session(&mut self, stream: C::Stream) -> SessionEnd {
        let (mut rd, mut wr) = tokio::io::split(stream);
        let mut decoder = Decoder::new();
        let end = self.session_inner(&mut rd, &mut wr, &mut decoder).await;
        self.totals.add(decoder.stats());
        let totals = self.totals;
        self.status.send_modify(|s| s.counters.decode = totals);
        if let SessionEnd::Lost(reason) = &end {
            if self.status.borrow().state == LinkState::Up {
                warn!("link lost: {reason}; safety cut-off and reconnect");
            }
            self.emit(LinkEvent::Lost {
                reason: reason.clone(),
            });
        }
        end
    }

    async fn session_inner<R, W>(
        &mut self,
        rd: &mut R,
        wr: &mut W,
        decoder: &mut Decoder,
    ) -> SessionEnd
    where
        R: AsyncRead + Unpin,
        W: AsyncWrite + Unpin,
    {
        self.set_state(LinkState::Handshaking, None);
        let mut buf = vec![0u8; 4096];
        // --- Handshake: Hello until Ack + robot Hello (the robot may just be booting).
        let deadline = Instant::now() + Duration::from_millis(self.config.handshake_timeout_ms);
        let resend = Duration::from_millis(self.config.ack_timeout_ms.max(50) * 2);
        // A leading delimiter flushes any partial frame in the robot's decoder.
        if let Err(e) = self.write_frame(wr, &[0]).await {
            return SessionEnd::Lost(e);
        }
        let mut hello_seq;
        let mut acked = false;
        let mut robot_version: Option<u16> = None;
        let mut robot_uptime = None;
        'hello: loop {
            hello_seq = self.next_seq();
            let bytes = encode_vec(&Frame::host(
                hello_seq,
                HostMsg::Hello {
                    protocol_version: PROTOCOL_VERSION,
                },
            ));
            if let Err(e) = self.write_frame(wr, &bytes).await {
                return SessionEnd::Lost(e);
            }
            let retry_at = (Instant::now() + resend).min(deadline);
            loop {
                let n = tokio::select! {
                    () = self.cancel.cancelled() => return SessionEnd::Cancelled,
                    () = sleep_until(retry_at) => {
                        if Instant::now() >= deadline {
                            return SessionEnd::Lost(format!(
                                "no handshake within {} ms (is the robot powered and the right port open?)",
                                self.config.handshake_timeout_ms
                            ));
                        }
                        continue 'hello;
                    }
                    r = rd.read(&mut buf) => match r {
                        Ok(0) => return SessionEnd::Lost("end of file during handshake".into()),
                        Ok(n) => n,
                        Err(e) => return SessionEnd::Lost(format!("read failed: {e}")),
                    },
                };
                for frame in decoder.push(&buf[..n]).flatten() {
                    self.status.send_modify(|s| s.counters.frames_rx += 1);
                    match frame.msg {
                        Message::Robot(RobotMsg::Ack(ack)) if ack.seq == hello_seq => {
                            if ack.result == AckResult::VersionMismatch {
                                // The robot's Hello that follows names its version.
                                acked = true;
                                robot_version.get_or_insert(0);
                            } else {
                                acked = true;
                            }
                        }
                        Message::Robot(RobotMsg::Hello {
                            protocol_version,
                            uptime_ms,
                        }) => {
                            robot_version = Some(protocol_version);
                            robot_uptime = Some(uptime_ms);
                        }
                        Message::Robot(RobotMsg::Limits { effective, .. }) => {
                            self.status.send_modify(|s| s.limits = Some(effective));
                        }
                        Message::Central(c) => self.on_central(c),
                        _ => {}
                    }
                }
                if acked {
                    if let Some(v) = robot_version {
                        if v != PROTOCOL_VERSION {
                            if v == 0 {
                                // Mismatch acked; wait a little for the robot's Hello.
                                continue;
                            }
                            return SessionEnd::VersionMismatch(v);
                        }
                        break 'hello;
                    }
                }
            }
        }
        let Some(version) = robot_version else {
            return SessionEnd::Lost("handshake ended without the robot's Hello".into());
        };
        let reconnect = {
            let s = self.status.borrow();
            s.counters.sessions > 0
        };
        self.status.send_modify(|s| {
            s.robot_version = Some(version);
            s.robot_uptime_ms = robot_uptime;
            s.counters.sessions += 1;
            if reconnect {
                s.counters.reconnects += 1;
            }
        });

        // --- Session.
        let ack_timeout = Duration::from_millis(self.config.ack_timeout_ms);
        let heartbeat = Duration::from_millis(self.config.heartbeat_ms);
        let silence = Duration::from_millis(self.config.silence_ms);
        let mut pending: VecDeque<Pending> = VecDeque::new();
        let mut status_waiters: Vec<oneshot::Sender<Result<Status, LinkError>>> = Vec::new();
        let mut last_rx = Instant::now();
        let mut last_tx = Instant::now();
        let mut last_uptime = robot_uptime;

        // A clean start: whatever the robot had on from before, off.
        let seq = self.next_seq();
        let bytes = encode_vec(&Frame::host(seq, HostMsg::AllOff));
        if let Err(e) = self.write_frame(wr, &bytes).await {
            return SessionEnd::Lost(e);
        }
        let now = Instant::now();
        pending.push_back(Pending {
            seq,
            msg: HostMsg::AllOff,
            bytes,
            first_sent: now,
            last_sent: now,
            attempts: 1,
            waiter: Waiter::Internal,
        });
        self.set_state(LinkState::Up, None);
        info!(robot_version = version, "link up");
        self.emit(LinkEvent::Up {
            robot_version: version,
        });

        loop {
            let next_retry = pending
                .iter()
                .map(|p| p.last_sent + ack_timeout)
                .min()
                .unwrap_or_else(|| Instant::now() + heartbeat);
            let next_heartbeat = last_tx + heartbeat;
            let silence_at = last_rx + silence;
            let wake = next_retry.min(next_heartbeat).min(silence_at);
            tokio::select! {
                biased;
                () = self.cancel.cancelled() => {
                    self.shutdown_all_off(rd, wr, decoder).await;
                    fail_all(&mut pending, &mut status_waiters, "the daemon is shutting down");
                    return SessionEnd::Cancelled;
                }
                r = rd.read(&mut buf) => {
                    let n = match r {
                        Ok(0) => {
                            fail_all(&mut pending, &mut status_waiters, "end of file");
                            return SessionEnd::Lost("end of file: the port was closed or unplugged".into());
                        }
                        Ok(n) => n,
                        Err(e) => {
                            fail_all(&mut pending, &mut status_waiters, "read failed");
                            return SessionEnd::Lost(format!("read failed: {e}"));
                        }
                    };
                    let mut frames = Vec::new();
                    for r in decoder.push(&buf[..n]) {
                        match r {
                            Ok(f) => frames.push(f),
                            Err(e) => trace!("link: dropped a frame: {e}"),
                        }
                    }
                    let totals = self.totals.plus(decoder.stats());
                    self.status.send_modify(|s| s.counters.decode = totals);
                    if !frames.is_empty() {
                        last_rx = Instant::now();
                    }
                    for frame in frames {
                        if let Some(reason) = self.on_frame(frame, &mut pending, &mut status_waiters, &mut last_uptime) {
                            fail_all(&mut pending, &mut status_waiters, &reason);
                            return SessionEnd::Lost(reason);
                        }
                    }
                }
                cmd = self.rx.recv() => {
                    let Some(cmd) = cmd else {
                        return SessionEnd::Cancelled;
                    };
                    let (msg, waiter) = match cmd {
                        LinkCmd::Send { msg, reply } => (msg, Waiter::Reply(reply)),
                        LinkCmd::Status { reply } => {
                            status_waiters.push(reply);
                            (HostMsg::GetStatus, Waiter::Internal)
                        }
                    };
                    let seq = self.next_seq();
                    let bytes = encode_vec(&Frame::host(seq, msg));
                    if matches!(msg, HostMsg::Actuate { .. } | HostMsg::AllOff) {
                        // A newer complete state makes older unacked ones moot; re-sending
                        // them after it could turn SMAs back on.
                        let mut i = 0;
                        while i < pending.len() {
                            if pending[i].is_state_command() {
                                if let Some(p) = pending.remove(i) {
                                    if let Waiter::Reply(r) = p.waiter {
                                        let _ = r.send(Err(LinkError::Superseded));
                                    }
                                }
                            } else {
                                i += 1;
                            }
                        }
                    }
                    if let Err(e) = self.write_frame(wr, &bytes).await {
                        if let Waiter::Reply(r) = waiter {
                            let _ = r.send(Err(LinkError::Down(e.clone())));
                        }
                        fail_all(&mut pending, &mut status_waiters, &e);
                        return SessionEnd::Lost(e);
                    }
                    if let Some(m) = &self.metrics {
                        if matches!(msg, HostMsg::Actuate { .. }) {
                            m.masks_sent.inc();
                        }
                    }
                    let now = Instant::now();
                    last_tx = now;
                    pending.push_back(Pending { seq, msg, bytes, first_sent: now, last_sent: now, attempts: 1, waiter });
                }
                () = sleep_until(wake) => {
                    let now = Instant::now();
                    if now >= silence_at {
                        fail_all(&mut pending, &mut status_waiters, "silence");
                        return SessionEnd::Lost(format!("no frame from the robot for {} ms", self.config.silence_ms));
                    }
                    // Retries and timeouts.
                    let mut i = 0;
                    while i < pending.len() {
                        if now < pending[i].last_sent + ack_timeout {
                            i += 1;
                            continue;
                        }
                        if pending[i].attempts > self.config.retries {
                            if let Some(p) = pending.remove(i) {
                                self.status.send_modify(|s| s.counters.timeouts += 1);
                                warn!(seq = p.seq, msg = ?p.msg, "link: no ack after {} attempts", p.attempts);
                                if let Waiter::Reply(r) = p.waiter {
                                    let _ = r.send(Err(LinkError::Timeout { seq: p.seq, attempts: p.attempts }));
                                }
                            }
                            continue;
                        }
                        let bytes = pending[i].bytes.clone();
                        if let Err(e) = self.write_frame(wr, &bytes).await {
                            fail_all(&mut pending, &mut status_waiters, &e);
                            return SessionEnd::Lost(e);
                        }
                        pending[i].attempts += 1;
                        pending[i].last_sent = Instant::now();
                        last_tx = Instant::now();
                        self.status.send_modify(|s| s.counters.retries += 1);
                        debug!(seq = pending[i].seq, "link: re-sent an unacknowledged frame");
                        i += 1;
                    }
                    if Instant::now() >= last_tx + heartbeat {
                        let seq = self.next_seq();
                        let bytes = encode_vec(&Frame::host(seq, HostMsg::Heartbeat));
                        if let Err(e) = self.write_frame(wr, &bytes).await {
                            fail_all(&mut pending, &mut status_waiters, &e);
                            return SessionEnd::Lost(e);
                        }
                        let now = Instant::now();
                        last_tx = now;
                        // Heartbeats are not retried: the next one follows soon.
                        pending.push_back(Pending { seq, msg: HostMsg::Heartbeat, bytes, first_sent: now, last_sent: now, attempts: self.config.retries + 1, waiter: Waiter::Internal });
                    }
                }
            }
        }
    }

    /// Handles one robot/central frame; `Some(reason)` ends the session.
    fn on_frame(
        &mut self,
        frame: Frame,
        pending: &mut VecDeque<Pending>,
        status_waiters: &mut Vec<oneshot::Sender<Result<Status, LinkError>>>,
        last_uptime: &mut Option<u32>,
    ) -> Option<String> {
        self.status.send_modify(|s| s.counters.frames_rx += 1);
        match frame.msg {
            Message::Robot(RobotMsg::Ack(ack)) => {
                if ack.seq == CENTRAL_SEQ {
                    warn!("link: the central turned the robot off (host silence)");
                    self.status.send_modify(|s| s.on = ack.applied);
                    return None;
                }
                let Some(i) = pending.iter().position(|p| p.seq == ack.seq) else {
                    // A late ack of a superseded or timed-out frame.
                    self.status.send_modify(|s| {
                        s.counters.ignored += 1;
                        s.on = ack.applied;
                    });
                    return None;
                };
                let p = pending.remove(i)?;
                let rtt = p.last_sent.elapsed();
                trace!(seq = ack.seq, ?rtt, first_try_rtt = ?p.first_sent.elapsed(), "link: ack");
                if let Some(m) = &self.metrics {
                    m.link_rtt.observe(rtt);
                }
                self.status.send_modify(|s| {
                    s.rtt = Some(rtt);
                    s.on = ack.applied;
                });
                if !matches!(p.msg, HostMsg::Heartbeat) {
                    self.emit(LinkEvent::Acked {
                        seq: ack.seq,
                        sent: p.msg,
                        ack,
                    });
                }
                if let Waiter::Reply(r) = p.waiter {
                    let _ = r.send(Ok(ack));
                }
                if ack.result == AckResult::NoSession {
                    return Some("the robot has no session (it rebooted?); re-opening".into());
                }
            }
            Message::Robot(RobotMsg::Heartbeat {
                uptime_ms,
                on,
                tripped,
            }) => {
                if last_uptime.is_some_and(|u| uptime_ms < u) {
                    return Some(format!(
                        "the robot restarted (uptime went from {} to {uptime_ms} ms)",
                        last_uptime.unwrap_or(0)
                    ));
                }
                *last_uptime = Some(uptime_ms);
                self.status.send_modify(|s| {
                    s.robot_uptime_ms = Some(uptime_ms);
                    s.on = on;
                    s.tripped = tripped;
                });
            }
            Message::Robot(RobotMsg::Trip(trip)) => {
                // An AllOff the host asked for is reported as a "trip" by the robot;
                // only the robot's own rules count as safety trips.
                let commanded = trip.reason == brittlestar_protocol::TripReason::AllOff;
                if commanded {
                    debug!(mask = trip.mask.bits(), "robot: commanded all-off");
                } else {
                    info!(mask = trip.mask.bits(), reason = ?trip.reason, "robot trip");
                    self.status.send_modify(|s| {
                        s.counters.trips += 1;
                        s.tripped = s.tripped.union(trip.mask);
                    });
                    if let Some(m) = &self.metrics {
                        m.safety_trips.inc();
                    }
                }
                self.emit(LinkEvent::Trip(trip));
            }
            Message::Robot(RobotMsg::Status(st)) => {
                self.status.send_modify(|s| {
                    s.on = st.on;
                    s.tripped = st.tripped;
                    s.robot_uptime_ms = Some(st.uptime_ms);
                });
                for w in status_waiters.drain(..) {
                    let _ = w.send(Ok(st));
                }
            }
            Message::Robot(RobotMsg::Limits { effective, .. }) => {
                self.status.send_modify(|s| s.limits = Some(effective));
            }
            Message::Robot(RobotMsg::Hello { .. }) => {}
            Message::Central(c) => self.on_central(c),
            Message::Host(_) | Message::ToCentral(_) => {
                self.status.send_modify(|s| s.counters.ignored += 1);
            }
        }
        None
    }

    fn on_central(&self, c: CentralMsg) {
        match c {
            CentralMsg::Link { up, .. } => {
                info!(up, "central: BLE link to the robot");
                self.status.send_modify(|s| s.central_link_up = Some(up));
                self.emit(LinkEvent::CentralLink { up });
            }
            CentralMsg::HostSilent { silent_ms } => {
                warn!(
                    silent_ms,
                    "central: host was silent; it turned the robot off"
                );
                self.emit(LinkEvent::HostSilent { silent_ms });
            }
            CentralMsg::Hello { .. } | CentralMsg::Status(_) => {}
        }
    }

    /// At shutdown: `AllOff` until acknowledged (bounded), so the robot is known off.
    async fn shutdown_all_off<R, W>(&mut self, rd: &mut R, wr: &mut W, decoder: &mut Decoder)
    where
        R: AsyncRead + Unpin,
        W: AsyncWrite + Unpin,
    {
        let ack_timeout = Duration::from_millis(self.config.ack_timeout_ms);
        let mut buf = [0u8; 1024];
        for _ in 0..=self.config.retries.max(2) {
            let seq = self.next_seq();
            let bytes = encode_vec(&Frame::host(seq, HostMsg::AllOff));
            if self.write_frame(wr, &bytes).await.is_err() {
                return;
            }
            let until = Instant::now() + ack_timeout;
            loop {
                let n = tokio::select! {
                    () = sleep_until(until) => break,
                    r = rd.read(&mut buf) => match r {
                        Ok(0) | Err(_) => return,
                        Ok(n) => n,
                    },
                };
                for f in decoder.push(&buf[..n]).flatten() {
                    if let Message::Robot(RobotMsg::Ack(ack)) = f.msg {
                        if ack.seq == seq {
                            info!(
                                applied = ack.applied.bits(),
                                "link: all off acknowledged at shutdown"
                            );
                            self.status.send_modify(|s| s.on = ack.applied);
                            return;
                        }
                    }
                }
            }
        }
        warn!("link: no ack for the shutdown all-off; the robot's watchdog will turn it off");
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

fn fail_all(
    pending: &mut VecDeque<Pending>,
    status_waiters: &mut Vec<oneshot::Sender<Result<Status, LinkError>>>,
    why: &str,
) {
    for p in pending.drain(..) {
        if let Waiter::Reply(r) = p.waiter {
            let _ = r.send(Err(LinkError::Down(why.to_string())));
        }
    }
    for w in status_waiters.drain(..) {
        let _ = w.send(Err(LinkError::Down(why.to_string())));
    }
}
