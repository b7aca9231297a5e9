//! The link's protocol rules as a synchronous state machine on an explicit clock:
//! the `Hello` handshake with its version check, sequence numbers and ack
//! matching, retries (the same frame, which the robot recognises as a duplicate)
//! and timeouts, a newer command superseding the older ones of its class in
//! flight (so at most `MAX_OUTSTANDING` commands are, the flow-control window
//! of docs/protocol.md), the host heartbeat, robot silence, a robot restart, the clean `AllOff`
//! at every session start and the bounded `AllOff` at shutdown. It also owns the
//! published [`LinkStatus`] and its counters (decode drops included).
//!
//! Inputs are the bytes received, the commands, stream ends and `now`; outputs
//! ([`Output`], taken with [`Session::poll_output`]) are bytes to write, replies,
//! events, metric observations and the end of a session, plus
//! [`Session::next_deadline`]. It must not do I/O, sleep, read a clock or know
//! about tokio: the actor (`link/actor.rs`) performs what it says. It sends
//! exactly the masks it is given (which passed the safety supervisor) plus its
//! own `AllOff`s.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use brittlestar_protocol::{
    encode_vec, next_host_seq, Ack, AckResult, CentralMsg, Decoder, Frame, HostMsg, Message,
    RobotMsg, Status, TripReason, CENTRAL_SEQ, PROTOCOL_VERSION,
};
use tracing::{debug, info, trace, warn};

use super::types::{
    DecodeTotals, FrameBasis, LinkConfig, LinkError, LinkEvent, LinkState, LinkStatus,
};

mod handshake;

/// Names a caller's request; the actor maps it to the caller's reply channel.
pub type ReqId = u64;

/// How a session ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SessionEnd {
    /// Shut down on request (after the shutdown `AllOff`, if a session was open).
    Cancelled,
    /// Lost: end of file, a failed read or write, silence, no handshake, a robot
    /// restart. A [`LinkEvent::Lost`] was emitted.
    Lost(String),
    /// The robot speaks this other protocol version.
    VersionMismatch(u16),
}

/// A measurement for the metrics registry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// A new `Actuate` went out (re-sends not counted).
    MaskSent,
    /// An acknowledged round trip (from the latest send of the frame).
    Rtt(Duration),
    /// The robot tripped by one of its own rules.
    SafetyTrip,
}

/// What the actor must do, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// Write these bytes to the port, then call [`Session::on_written`] (or
    /// [`Session::on_io_error`] if it failed).
    Write(Vec<u8>),
    /// [`Output::Write`] of a command decided on a camera frame
    /// ([`Session::command`] with a basis): its frame-to-mask latency ends when these
    /// bytes are written. Retries of it are plain writes.
    TimedWrite {
        bytes: Vec<u8>,
        basis: FrameBasis,
    },
    /// The answer to [`Session::command`].
    Reply {
        id: ReqId,
        result: Result<Ack, LinkError>,
    },
    /// The answer to [`Session::status_request`].
    StatusReply {
        id: ReqId,
        result: Result<Status, LinkError>,
    },
    Event(LinkEvent),
    Metric(Metric),
    /// The session is over; the status says why. The next [`Session::open`]
    /// starts a fresh one.
    Ended(SessionEnd),
}

/// One command waiting for its ack.
#[derive(Debug)]
struct Pending {
    seq: u16,
    msg: HostMsg,
    bytes: Vec<u8>,
    first_sent: Instant,
    last_sent: Instant,
    attempts: u32,
    /// `None`: the session's own heartbeat, all-off or status query.
    waiter: Option<ReqId>,
}

fn is_state_command(msg: &HostMsg) -> bool {
    matches!(msg, HostMsg::Actuate { .. } | HostMsg::AllOff)
}

/// Which commands a newer `msg` makes moot: an older state command (re-sending
/// it after the newer could turn SMAs back on), older limits (re-sending them
/// could undo the newer ones), an older heartbeat (the newer proves the same).
/// One command of each class at most is outstanding, plus one `GetStatus`
/// (shared by every status request): never more than
/// [`brittlestar_protocol::MAX_OUTSTANDING`], the flow-control window of
/// docs/protocol.md.
fn supersedes(newer: &HostMsg, older: &HostMsg) -> bool {
    match newer {
        HostMsg::Actuate { .. } | HostMsg::AllOff => is_state_command(older),
        HostMsg::SetLimits(_) => matches!(older, HostMsg::SetLimits(_)),
        HostMsg::Heartbeat => matches!(older, HostMsg::Heartbeat),
        HostMsg::Hello { .. } | HostMsg::GetStatus => false,
    }
}

#[derive(Debug)]
struct Handshake {
    hello_seq: u16,
    deadline: Instant,
    retry_at: Instant,
    acked: bool,
    robot_version: Option<u16>,
    robot_uptime: Option<u32>,
}

#[derive(Debug)]
struct Open {
    last_rx: Instant,
    last_tx: Instant,
    last_uptime: Option<u32>,
}

#[derive(Debug)]
struct ShuttingDown {
    seq: u16,
    until: Instant,
    /// `AllOff` sends still allowed after the current one.
    sends_left: u32,
}

#[derive(Debug)]
enum Phase {
    /// No stream.
    Idle,
    Handshake(Handshake),
    Open(Open),
    ShuttingDown(ShuttingDown),
}

/// The link's state machine. One lives as long as the actor; every
/// [`Session::open`] (a new stream) starts a fresh protocol session, while the
/// sequence numbers and the counters carry on.
#[derive(Debug)]
pub struct Session {
    config: LinkConfig,
    phase: Phase,
    seq: u16,
    decoder: Decoder,
    /// Decoder drops of finished sessions.
    totals: DecodeTotals,
    pending: VecDeque<Pending>,
    status_waiters: Vec<ReqId>,
    status: LinkStatus,
    out: VecDeque<Output>,
}

impl Session {
    /// A session machine for `port` (its name in the status), not connected.
    pub fn new(config: LinkConfig, port: String) -> Self {
        Self {
            config,
            phase: Phase::Idle,
            seq: 0,
            decoder: Decoder::new(),
            totals: DecodeTotals::default(),
            pending: VecDeque::new(),
            status_waiters: Vec::new(),
            status: LinkStatus::new(port),
            out: VecDeque::new(),
        }
    }

    /// The status to publish.
    pub fn status(&self) -> &LinkStatus {
        &self.status
    }

    /// The next output to perform, oldest first.
    pub fn poll_output(&mut self) -> Option<Output> {
        self.out.pop_front()
    }

    /// When [`Session::tick`] must run next (`None`: nothing timed is pending).
    pub fn next_deadline(&self) -> Option<Instant> {
        match &self.phase {
            Phase::Idle => None,
            Phase::Handshake(h) => Some(h.retry_at),
            Phase::Open(o) => {
                let ack_timeout = ms(self.config.ack_timeout_ms);
                let retry = self.pending.iter().map(|p| p.last_sent + ack_timeout).min();
                let heartbeat = o.last_tx + ms(self.config.heartbeat_ms);
                let silence = o.last_rx + ms(self.config.silence_ms);
                Some(retry.map_or(heartbeat, |r| r.min(heartbeat)).min(silence))
            }
            Phase::ShuttingDown(s) => Some(s.until),
        }
    }

    /// Whether commands are taken now (a session is open). Before that they wait.
    pub fn accepts_commands(&self) -> bool {
        matches!(self.phase, Phase::Open(_))
    }

    /// Whether a stream is attached (handshake, session or shutdown under way).
    pub fn is_active(&self) -> bool {
        !matches!(self.phase, Phase::Idle)
    }

    /// The actor is opening the port.
    pub fn connecting(&mut self) {
        self.set_state(LinkState::Connecting, None);
    }

    /// The link is down (the port did not open, or a backoff after a loss).
    /// A version mismatch stays shown as such.
    pub fn down(&mut self, why: String) {
        if self.status.state != LinkState::VersionMismatch {
            self.set_state(LinkState::Down, Some(why));
        }
    }

    /// The actor stopped.
    pub fn stopped(&mut self) {
        self.set_state(LinkState::Down, Some("shut down".into()));
    }

    /// Why a command cannot be sent now: the link's own account, else "no session".
    fn down_error(&self) -> LinkError {
        let why = self.status.detail.clone();
        LinkError::Down(why.unwrap_or_else(|| "no session".into()))
    }

    /// A caller's command `msg` at `now`; answered by an [`Output::Reply`] with
    /// `id`. A mask decided on a camera frame gives its `basis`: its first write
    /// is then an [`Output::TimedWrite`] carrying it.
    pub fn command(&mut self, now: Instant, id: ReqId, msg: HostMsg, basis: Option<FrameBasis>) {
        if !self.accepts_commands() {
            let result = Err(self.down_error());
            self.out.push_back(Output::Reply { id, result });
            return;
        }
        self.supersede(&msg);
        let actuate = matches!(msg, HostMsg::Actuate { .. });
        self.send_new(now, msg, Some(id), 1, basis);
        if actuate {
            self.out.push_back(Output::Metric(Metric::MaskSent));
        }
    }

    /// Drops the pending commands `msg` makes moot (see [`supersedes`]); their
    /// callers learn it ([`LinkError::Superseded`]). The robot never sees a
    /// retry of an older command after a newer one of its class.
    fn supersede(&mut self, msg: &HostMsg) {
        let mut kept = VecDeque::with_capacity(self.pending.len());
        for p in self.pending.drain(..) {
            if supersedes(msg, &p.msg) {
                if let Some(id) = p.waiter {
                    self.out.push_back(Output::Reply {
                        id,
                        result: Err(LinkError::Superseded),
                    });
                }
            } else {
                kept.push_back(p);
            }
        }
        self.pending = kept;
    }

    /// A caller asks for the robot's status report at `now`; answered by an
    /// [`Output::StatusReply`] with `id`. A `GetStatus` already in flight
    /// answers this request too (its `Status` goes to every waiter).
    pub fn status_request(&mut self, now: Instant, id: ReqId) {
        if !self.accepts_commands() {
            let result = Err(self.down_error());
            self.out.push_back(Output::StatusReply { id, result });
            return;
        }
        self.status_waiters.push(id);
        if !self
            .pending
            .iter()
            .any(|p| matches!(p.msg, HostMsg::GetStatus))
        {
            self.send_new(now, HostMsg::GetStatus, None, 1, None);
        }
    }

    /// Time passed: handshake re-sends, silence, retries, timeouts, heartbeat.
    pub fn tick(&mut self, now: Instant) {
        match &self.phase {
            Phase::Idle => {}
            Phase::Handshake(h) => {
                if now < h.retry_at {
                    return;
                }
                if now >= h.deadline {
                    let why = format!(
                        "no handshake within {} ms (is the robot powered and the right port open?)",
                        self.config.handshake_timeout_ms
                    );
                    self.end(SessionEnd::Lost(why));
                    return;
                }
                let seq = self.send_hello();
                if let Phase::Handshake(h) = &mut self.phase {
                    h.hello_seq = seq;
                }
                self.set_hello_retry(now);
            }
            Phase::Open(o) => {
                if now >= o.last_rx + ms(self.config.silence_ms) {
                    self.fail_all("silence");
                    let why = format!("no frame from the robot for {} ms", self.config.silence_ms);
                    self.end(SessionEnd::Lost(why));
                    return;
                }
                self.retries(now);
                let Phase::Open(o) = &self.phase else {
                    return;
                };
                if now >= o.last_tx + ms(self.config.heartbeat_ms) {
                    // Heartbeats are not retried: the next one follows soon
                    // and makes an unanswered older one moot.
                    let attempts = self.config.retries + 1;
                    self.supersede(&HostMsg::Heartbeat);
                    self.send_new(now, HostMsg::Heartbeat, None, attempts, None);
                }
            }
            Phase::ShuttingDown(s) => {
                if now < s.until {
                    return;
                }
                if s.sends_left == 0 {
                    warn!("link: no ack for the shutdown all-off; the robot's watchdog will turn it off");
                    self.finish_shutdown();
                    return;
                }
                let sends_left = s.sends_left - 1;
                self.send_shutdown_all_off(now, sends_left);
            }
        }
    }

    fn retries(&mut self, now: Instant) {
        let ack_timeout = ms(self.config.ack_timeout_ms);
        let mut i = 0;
        while i < self.pending.len() {
            let p = &mut self.pending[i];
            if now < p.last_sent + ack_timeout {
                i += 1;
                continue;
            }
            if p.attempts > self.config.retries {
                if let Some(p) = self.pending.remove(i) {
                    self.status.counters.timeouts += 1;
                    warn!(seq = p.seq, msg = ?p.msg, "link: no ack after {} attempts", p.attempts);
                    if let Some(id) = p.waiter {
                        self.out.push_back(Output::Reply {
                            id,
                            result: Err(LinkError::Timeout {
                                seq: p.seq,
                                attempts: p.attempts,
                            }),
                        });
                    }
                }
                continue;
            }
            p.attempts += 1;
            p.last_sent = now;
            let (seq, bytes) = (p.seq, p.bytes.clone());
            self.write(bytes);
            if let Phase::Open(o) = &mut self.phase {
                o.last_tx = now;
            }
            self.status.counters.retries += 1;
            debug!(seq, "link: re-sent an unacknowledged frame");
            i += 1;
        }
    }

    /// The daemon shuts down at `now`: with a session open, `AllOff` until it is
    /// acknowledged (bounded), so the robot is known off; then
    /// [`SessionEnd::Cancelled`].
    pub fn shutdown(&mut self, now: Instant) {
        match self.phase {
            Phase::Idle | Phase::ShuttingDown(_) => {}
            Phase::Handshake(_) => self.end(SessionEnd::Cancelled),
            Phase::Open(_) => {
                let sends_left = self.config.retries.max(2);
                self.send_shutdown_all_off(now, sends_left);
            }
        }
    }

    fn send_shutdown_all_off(&mut self, now: Instant, sends_left: u32) {
        let seq = self.next_seq();
        self.write(encode_vec(&Frame::host(seq, HostMsg::AllOff)));
        self.phase = Phase::ShuttingDown(ShuttingDown {
            seq,
            until: now + ms(self.config.ack_timeout_ms),
            sends_left,
        });
    }

    fn finish_shutdown(&mut self) {
        self.fail_all("the daemon is shutting down");
        self.end(SessionEnd::Cancelled);
    }

    /// Handles one robot/central frame of an open session; `Some(reason)` ends it.
    fn on_frame(&mut self, now: Instant, frame: Frame) -> Option<String> {
        self.status.counters.frames_rx += 1;
        match frame.msg {
            Message::Robot(RobotMsg::Ack(ack)) => {
                if ack.seq == CENTRAL_SEQ {
                    warn!("link: the central turned the robot off (host silence)");
                    self.status.on = ack.applied;
                    return None;
                }
                let Some(i) = self.pending.iter().position(|p| p.seq == ack.seq) else {
                    // A late ack of a superseded or timed-out frame.
                    self.status.counters.ignored += 1;
                    self.status.on = ack.applied;
                    return None;
                };
                let p = self.pending.remove(i)?;
                let rtt = now.saturating_duration_since(p.last_sent);
                trace!(seq = ack.seq, ?rtt, first_try_rtt = ?now.saturating_duration_since(p.first_sent), "link: ack");
                self.out.push_back(Output::Metric(Metric::Rtt(rtt)));
                self.status.rtt = Some(rtt);
                self.status.on = ack.applied;
                if !matches!(p.msg, HostMsg::Heartbeat) {
                    self.emit(LinkEvent::Acked {
                        seq: ack.seq,
                        sent: p.msg,
                        ack,
                    });
                }
                if let Some(id) = p.waiter {
                    self.out.push_back(Output::Reply {
                        id,
                        result: Ok(ack),
                    });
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
                let Phase::Open(o) = &mut self.phase else {
                    return None;
                };
                if let Some(before) = o.last_uptime.filter(|&u| uptime_ms < u) {
                    return Some(format!(
                        "the robot restarted (uptime went from {before} to {uptime_ms} ms)"
                    ));
                }
                o.last_uptime = Some(uptime_ms);
                self.status.robot_uptime_ms = Some(uptime_ms);
                self.status.on = on;
                self.status.tripped = tripped;
            }
            Message::Robot(RobotMsg::Trip(trip)) => {
                // An AllOff the host asked for is reported as a "trip" by the robot;
                // only the robot's own rules count as safety trips.
                if trip.reason == TripReason::AllOff {
                    debug!(mask = trip.mask.bits(), "robot: commanded all-off");
                } else {
                    info!(mask = trip.mask.bits(), reason = ?trip.reason, "robot trip");
                    self.status.counters.trips += 1;
                    self.status.tripped = self.status.tripped.union(trip.mask);
                    self.out.push_back(Output::Metric(Metric::SafetyTrip));
                }
                self.emit(LinkEvent::Trip(trip));
            }
            Message::Robot(RobotMsg::Status(st)) => {
                self.status.on = st.on;
                self.status.tripped = st.tripped;
                self.status.robot_uptime_ms = Some(st.uptime_ms);
                for id in self.status_waiters.drain(..) {
                    self.out
                        .push_back(Output::StatusReply { id, result: Ok(st) });
                }
            }
            Message::Robot(RobotMsg::Limits { effective, .. }) => {
                self.status.limits = Some(effective);
            }
            Message::Robot(RobotMsg::Hello { .. }) => {}
            Message::Central(c) => self.on_central(c),
            Message::Host(_) | Message::ToCentral(_) => {
                self.status.counters.ignored += 1;
            }
        }
        None
    }

    fn on_central(&mut self, c: CentralMsg) {
        match c {
            CentralMsg::Link { up, .. } => {
                info!(up, "central: BLE link to the robot");
                self.status.central_link_up = Some(up);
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

    /// Sends `msg` with a new sequence number and waits for its ack.
    fn send_new(
        &mut self,
        now: Instant,
        msg: HostMsg,
        waiter: Option<ReqId>,
        attempts: u32,
        basis: Option<FrameBasis>,
    ) {
        let seq = self.next_seq();
        let bytes = encode_vec(&Frame::host(seq, msg));
        match basis {
            Some(basis) => self.out.push_back(Output::TimedWrite {
                bytes: bytes.clone(),
                basis,
            }),
            None => self.write(bytes.clone()),
        }
        if let Phase::Open(o) = &mut self.phase {
            o.last_tx = now;
        }
        self.pending.push_back(Pending {
            seq,
            msg,
            bytes,
            first_sent: now,
            last_sent: now,
            attempts,
            waiter,
        });
    }

    fn write(&mut self, bytes: Vec<u8>) {
        self.out.push_back(Output::Write(bytes));
    }

    fn next_seq(&mut self) -> u16 {
        self.seq = next_host_seq(self.seq);
        if self.seq == CENTRAL_SEQ {
            self.seq = next_host_seq(self.seq);
        }
        self.seq
    }

    fn set_state(&mut self, state: LinkState, detail: Option<String>) {
        self.status.state = state;
        self.status.detail = detail;
        if state != LinkState::Up {
            self.status.rtt = None;
            self.status.on = brittlestar_protocol::Mask::EMPTY;
        }
    }

    fn emit(&mut self, ev: LinkEvent) {
        self.out.push_back(Output::Event(ev));
    }

    /// Every caller still waiting gets `Down(why)`.
    fn fail_all(&mut self, why: &str) {
        for p in self.pending.drain(..) {
            if let Some(id) = p.waiter {
                self.out.push_back(Output::Reply {
                    id,
                    result: Err(LinkError::Down(why.to_string())),
                });
            }
        }
        for id in self.status_waiters.drain(..) {
            self.out.push_back(Output::StatusReply {
                id,
                result: Err(LinkError::Down(why.to_string())),
            });
        }
    }

    fn end(&mut self, end: SessionEnd) {
        let was_up = self.status.state == LinkState::Up;
        self.phase = Phase::Idle;
        self.totals.add(self.decoder.stats());
        self.decoder = Decoder::new();
        self.status.counters.decode = self.totals;
        match &end {
            SessionEnd::Lost(reason) => {
                if was_up {
                    warn!("link lost: {reason}; safety cut-off and reconnect");
                }
                self.emit(LinkEvent::Lost {
                    reason: reason.clone(),
                });
                self.set_state(LinkState::Down, Some(reason.clone()));
            }
            SessionEnd::VersionMismatch(robot) => {
                let e = LinkError::VersionMismatch {
                    host: PROTOCOL_VERSION,
                    robot: *robot,
                };
                tracing::error!(port = %self.status.port, "link: {e}");
                self.set_state(LinkState::VersionMismatch, Some(e.to_string()));
            }
            SessionEnd::Cancelled => {}
        }
        self.out.push_back(Output::Ended(end));
    }
}

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

#[cfg(test)]
mod tests {
    //! Every rule on a fake clock (a fixed base instant plus simulated
    //! milliseconds), against the real onboard firmware logic as the robot.

    use brittlestar_onboard::OnboardLink;
    use brittlestar_protocol::{Limits, Mask};

    use super::*;

    fn config() -> LinkConfig {
        LinkConfig {
            port: "test".into(),
            heartbeat_ms: 50,
            ack_timeout_ms: 60,
            retries: 2,
            silence_ms: 400,
            handshake_timeout_ms: 800,
            ..LinkConfig::default()
        }
    }

    fn limb0() -> Mask {
        Mask::limb(0).expect("limb 0 exists")
    }

    fn actuate(mask: Mask, lease_ms: u32) -> HostMsg {
        HostMsg::Actuate { mask, lease_ms }
    }

    /// The session, a robot running the onboard logic, and a wire between them
    /// that can be cut either way.
    struct Rig {
        s: Session,
        robot: OnboardLink,
        t0: Instant,
        ms: u64,
        robot_hears: bool,
        host_hears: bool,
        /// Host `Actuate` frames to lose on the way before letting them through.
        drop_actuates: usize,
        host_rx: Decoder,
        /// Every host frame written, with its time (ms).
        sent: Vec<(u64, Frame)>,
        /// When a timed write went out, with its basis.
        timed: Vec<(u64, FrameBasis)>,
        replies: Vec<(ReqId, Result<Ack, LinkError>)>,
        status_replies: Vec<(ReqId, Result<Status, LinkError>)>,
        events: Vec<LinkEvent>,
        metrics: Vec<Metric>,
        ended: Vec<(u64, SessionEnd)>,
    }

    impl Rig {
        fn new() -> Self {
            Self {
                s: Session::new(config(), "test".into()),
                robot: OnboardLink::new(Limits::DEFAULT),
                t0: Instant::now(),
                ms: 0,
                robot_hears: true,
                host_hears: true,
                drop_actuates: 0,
                host_rx: Decoder::new(),
                sent: Vec::new(),
                timed: Vec::new(),
                replies: Vec::new(),
                status_replies: Vec::new(),
                events: Vec::new(),
                metrics: Vec::new(),
                ended: Vec::new(),
            }
        }

        /// A rig whose session is up (handshake done, start-up `AllOff` acked).
        fn up() -> Self {
            let mut r = Self::new();
            r.open();
            assert_eq!(r.s.status().state, LinkState::Up, "{:?}", r.s.status());
            r
        }

        fn now(&self) -> Instant {
            self.t0 + Duration::from_millis(self.ms)
        }

        fn open(&mut self) {
            self.s.open(self.now());
            self.pump();
        }

        /// Performs the session's outputs; the robot's answers come back at once.
        fn pump(&mut self) {
            loop {
                let mut back = Vec::new();
                while let Some(o) = self.s.poll_output() {
                    match o {
                        Output::TimedWrite { bytes, basis } => {
                            self.timed.push((self.ms, basis));
                            self.written(&bytes, &mut back);
                        }
                        Output::Write(bytes) => self.written(&bytes, &mut back),
                        Output::Reply { id, result } => self.replies.push((id, result)),
                        Output::StatusReply { id, result } => {
                            self.status_replies.push((id, result))
                        }
                        Output::Event(e) => self.events.push(e),
                        Output::Metric(m) => self.metrics.push(m),
                        Output::Ended(e) => self.ended.push((self.ms, e)),
                    }
                }
                if back.is_empty() || !self.host_hears {
                    return;
                }
                let now = self.now();
                self.s.on_bytes(now, &back);
            }
        }

        /// The bytes reached the port: the robot hears them (unless the test
        /// says otherwise) and its answers go to `back`.
        fn written(&mut self, bytes: &[u8], back: &mut Vec<u8>) {
            self.s.on_written();
            for f in self.host_rx.push(bytes).flatten() {
                self.sent.push((self.ms, f));
                if !self.robot_hears {
                    continue;
                }
                if matches!(f.msg, Message::Host(HostMsg::Actuate { .. })) && self.drop_actuates > 0
                {
                    self.drop_actuates -= 1;
                    continue;
                }
                self.robot
                    .receive(self.ms, &encode_vec(&f), &mut |b| back.extend_from_slice(b));
            }
        }

        /// Bytes from the robot's side, written by the test.
        fn inject(&mut self, bytes: &[u8]) {
            let now = self.now();
            self.s.on_bytes(now, bytes);
            self.pump();
        }

        /// Lets `ms` milliseconds pass, one at a time.
        fn advance(&mut self, ms: u64) {
            for _ in 0..ms {
                self.ms += 1;
                let mut back = Vec::new();
                self.robot.tick(self.ms, &mut |b| back.extend_from_slice(b));
                let now = self.now();
                if self.host_hears && !back.is_empty() {
                    self.s.on_bytes(now, &back);
                }
                if self.s.next_deadline().is_some_and(|d| d <= now) {
                    self.s.tick(now);
                }
                self.pump();
            }
        }

        fn command(&mut self, id: ReqId, msg: HostMsg) -> u16 {
            let now = self.now();
            self.s.command(now, id, msg, None);
            self.pump();
            self.last_sent_seq()
        }

        fn last_sent_seq(&self) -> u16 {
            self.sent
                .last()
                .map(|(_, f)| f.seq)
                .expect("something was sent")
        }

        fn reply(&self, id: ReqId) -> Option<&Result<Ack, LinkError>> {
            self.replies.iter().find(|(i, _)| *i == id).map(|(_, r)| r)
        }

        /// Times and sequence numbers of the host frames matching `pick`.
        fn sent_where(&self, pick: impl Fn(&HostMsg) -> bool) -> Vec<(u64, u16)> {
            self.sent
                .iter()
                .filter_map(|(t, f)| match &f.msg {
                    Message::Host(m) if pick(m) => Some((*t, f.seq)),
                    _ => None,
                })
                .collect()
        }
    }

    fn robot_frame(msg: RobotMsg) -> Vec<u8> {
        encode_vec(&Frame::robot(7, msg))
    }

    fn ack(seq: u16, result: AckResult) -> Vec<u8> {
        robot_frame(RobotMsg::Ack(Ack {
            seq,
            result,
            applied: Mask::EMPTY,
            refused: Mask::EMPTY,
        }))
    }

    #[test]
    fn handshake_opens_the_session_with_a_clean_all_off() {
        let r = Rig::up();
        let st = r.s.status();
        assert_eq!(st.robot_version, Some(PROTOCOL_VERSION));
        assert_eq!((st.counters.sessions, st.counters.reconnects), (1, 0));
        assert!(r.events.contains(&LinkEvent::Up {
            robot_version: PROTOCOL_VERSION
        }));
        // The delimiter, the Hello, then the start-up AllOff, acknowledged.
        assert!(matches!(
            r.sent[0].1.msg,
            Message::Host(HostMsg::Hello { .. })
        ));
        assert!(matches!(r.sent[1].1.msg, Message::Host(HostMsg::AllOff)));
        assert!(r.s.pending.is_empty(), "the AllOff was acked");
        assert!(r.s.accepts_commands());
    }

    #[test]
    fn version_mismatch_ends_the_session_without_a_loss() {
        let mut r = Rig::new();
        r.robot_hears = false;
        r.open();
        let hello = r.sent_where(|m| matches!(m, HostMsg::Hello { .. }));
        assert_eq!(hello.len(), 1);
        // The robot acks "mismatch" first; its Hello naming the version follows.
        r.inject(&ack(hello[0].1, AckResult::VersionMismatch));
        assert!(r.ended.is_empty(), "it waits for the robot's Hello");
        r.inject(&robot_frame(RobotMsg::Hello {
            protocol_version: PROTOCOL_VERSION + 1,
            uptime_ms: 10,
        }));
        assert_eq!(
            r.ended,
            vec![(0, SessionEnd::VersionMismatch(PROTOCOL_VERSION + 1))]
        );
        assert_eq!(r.s.status().state, LinkState::VersionMismatch);
        assert!(!r.events.iter().any(|e| matches!(e, LinkEvent::Lost { .. })));
        // The actor's later "down" does not hide the mismatch.
        r.s.down("backoff".into());
        assert_eq!(r.s.status().state, LinkState::VersionMismatch);
    }

    #[test]
    fn no_answer_to_hello_gives_up_at_the_handshake_timeout() {
        let mut r = Rig::new();
        r.robot_hears = false;
        r.open();
        r.advance(799);
        assert!(r.ended.is_empty());
        assert_eq!(r.s.status().state, LinkState::Handshaking);
        r.advance(1);
        let [(at, SessionEnd::Lost(why))] = r.ended.as_slice() else {
            panic!("{:?}", r.ended);
        };
        assert_eq!(*at, 800);
        assert!(why.contains("no handshake within 800 ms"), "{why}");
        assert_eq!(r.s.status().state, LinkState::Down);
        // Re-sent every 2 x ack_timeout, each with a new sequence number.
        let hellos = r.sent_where(|m| matches!(m, HostMsg::Hello { .. }));
        let times: Vec<u64> = hellos.iter().map(|h| h.0).collect();
        assert_eq!(times, vec![0, 120, 240, 360, 480, 600, 720]);
        assert!(hellos.windows(2).all(|w| w[0].1 != w[1].1));
        assert!(matches!(r.events.last(), Some(LinkEvent::Lost { .. })));
    }

    #[test]
    fn an_ack_carries_the_applied_mask_and_its_round_trip() {
        let mut r = Rig::up();
        r.advance(10);
        r.command(1, actuate(limb0(), 500));
        let Some(Ok(a)) = r.reply(1) else {
            panic!("{:?}", r.replies);
        };
        assert_eq!(a.applied, limb0());
        assert_eq!(r.robot.gates(), limb0());
        assert_eq!(r.s.status().on, limb0());
        assert_eq!(r.s.status().rtt, Some(Duration::ZERO));
        assert!(r.metrics.contains(&Metric::MaskSent));
        assert!(r.events.iter().any(|e| matches!(
            e,
            LinkEvent::Acked {
                sent: HostMsg::Actuate { .. },
                ..
            }
        )));
    }

    #[test]
    fn an_unacked_command_is_resent_then_fails() {
        let mut r = Rig::up();
        r.robot_hears = false;
        let seq = r.command(1, actuate(limb0(), 500));
        r.advance(59);
        assert_eq!(r.s.status().counters.retries, 0);
        r.advance(1);
        assert_eq!(r.s.status().counters.retries, 1);
        r.advance(60);
        assert_eq!(r.s.status().counters.retries, 2);
        assert!(r.reply(1).is_none());
        r.advance(60);
        assert_eq!(
            r.reply(1),
            Some(&Err(LinkError::Timeout { seq, attempts: 3 }))
        );
        // The same frame (same seq) went out three times, 60 ms apart.
        let sends = r.sent_where(|m| matches!(m, HostMsg::Actuate { .. }));
        assert_eq!(sends, vec![(0, seq), (60, seq), (120, seq)]);
        assert!(r.s.status().counters.timeouts >= 1);
        assert_eq!(
            r.metrics.iter().filter(|m| **m == Metric::MaskSent).count(),
            1,
            "re-sends are not new masks"
        );
    }

    /// A mask decided on a camera frame carries that frame's basis to its
    /// first write (where the link measures frame-to-mask); its retry does not.
    #[test]
    fn a_timed_command_carries_its_basis_to_its_first_write_only() {
        let mut r = Rig::up();
        r.drop_actuates = 1;
        let t = r.now();
        let basis = FrameBasis {
            captured: t,
            decided: t,
            handed: t,
        };
        r.s.command(t, 1, actuate(limb0(), 500), Some(basis));
        r.pump();
        r.advance(60);
        assert!(matches!(r.reply(1), Some(Ok(a)) if a.applied == limb0()));
        assert_eq!(r.s.status().counters.retries, 1, "the first copy was lost");
        assert_eq!(r.timed, vec![(0, basis)]);
        // An untimed command writes no basis.
        r.command(2, HostMsg::AllOff);
        assert_eq!(r.timed.len(), 1);
    }

    #[test]
    fn a_lost_frame_is_recovered_by_the_retry() {
        let mut r = Rig::up();
        r.drop_actuates = 1;
        r.command(1, actuate(limb0(), 500));
        assert!(r.reply(1).is_none());
        r.advance(60);
        assert!(matches!(r.reply(1), Some(Ok(a)) if a.applied == limb0()));
        assert_eq!(r.s.status().counters.retries, 1);
    }

    /// A lost Ack: the retry (same seq, same bytes) reaches a robot that
    /// already applied the Actuate. The robot answers it as the first time
    /// and does not renew the lease: the SMAs go off `lease_ms` after the
    /// first copy (at 500 ms, not 560), as docs/protocol.md's retry rule says.
    #[test]
    fn a_retry_after_a_lost_ack_is_answered_and_applied_once() {
        let mut r = Rig::up();
        r.host_hears = false;
        let seq = r.command(1, actuate(limb0(), 500));
        assert_eq!(r.robot.gates(), limb0(), "the first copy was applied");
        r.host_hears = true;
        r.advance(60);
        let sends = r.sent_where(|m| matches!(m, HostMsg::Actuate { .. }));
        assert_eq!(sends, vec![(0, seq), (60, seq)]);
        assert!(
            matches!(r.reply(1), Some(Ok(a)) if a.result == AckResult::Ok && a.applied == limb0()),
            "{:?}",
            r.replies
        );
        assert_eq!(r.s.status().counters.retries, 1);
        r.advance(439);
        assert_eq!(r.robot.gates(), limb0(), "499 ms after the first copy");
        r.advance(1);
        assert_eq!(
            r.robot.gates(),
            Mask::EMPTY,
            "the retry did not renew the lease"
        );
        let trips: Vec<_> = r
            .events
            .iter()
            .filter_map(|e| match e {
                LinkEvent::Trip(t) => Some((t.reason, t.uptime_ms)),
                _ => None,
            })
            .collect();
        assert_eq!(trips, vec![(TripReason::LeaseExpired, 500)]);
    }

    /// The host keeps within the protocol's flow-control window whatever its
    /// callers do: one command of each class outstanding (state, limits,
    /// heartbeat) plus one `GetStatus` shared by every status request.
    #[test]
    fn outstanding_commands_stay_within_the_window() {
        let mut r = Rig::up();
        r.robot_hears = false;
        let mut id = 10;
        for i in 0..40u32 {
            id += 1;
            r.command(id, actuate(limb0(), 100 + i));
            id += 1;
            r.command(
                id,
                HostMsg::SetLimits(Limits {
                    max_on_ms: 2000 + i,
                    ..Limits::DEFAULT
                }),
            );
            id += 1;
            r.command(id, HostMsg::Heartbeat);
            let now = r.now();
            r.s.status_request(now, id);
            assert!(
                r.s.pending.len() <= brittlestar_protocol::MAX_OUTSTANDING,
                "{:?}",
                r.s.pending
            );
            r.advance(7);
        }
        let gets = r.sent_where(|m| matches!(m, HostMsg::GetStatus));
        assert!(
            gets.len() < 10,
            "status requests share a GetStatus: {gets:?}"
        );
        // With the robot hearing again (and the last unanswered GetStatus
        // timed out), one Status answers every waiter.
        r.robot_hears = true;
        r.advance(61);
        let now = r.now();
        r.s.status_request(now, 1000);
        r.pump();
        r.advance(1);
        assert!(
            r.status_replies.len() >= 2 && r.status_replies.iter().all(|(_, res)| res.is_ok()),
            "{:?}",
            r.status_replies
        );
        assert!(matches!(r.reply(11), Some(Err(LinkError::Superseded))));
        assert!(matches!(r.reply(12), Some(Err(LinkError::Superseded))));
    }

    #[test]
    fn a_newer_state_command_supersedes_the_one_in_flight() {
        let mut r = Rig::up();
        r.robot_hears = false;
        r.command(1, actuate(limb0(), 500));
        r.command(2, HostMsg::SetLimits(Limits::DEFAULT));
        let newer = r.command(3, HostMsg::AllOff);
        assert_eq!(r.reply(1), Some(&Err(LinkError::Superseded)));
        assert!(r.reply(2).is_none(), "SetLimits is not a state command");
        r.robot_hears = true;
        r.advance(60);
        assert!(matches!(r.reply(3), Some(Ok(_))));
        assert!(matches!(r.reply(2), Some(Ok(_))));
        // Only the newer state was re-sent: the old Actuate never went again.
        let actuates = r.sent_where(|m| matches!(m, HostMsg::Actuate { .. }));
        assert_eq!(actuates.len(), 1);
        let all_offs = r.sent_where(|m| matches!(m, HostMsg::AllOff));
        assert_eq!(all_offs.last().map(|a| a.1), Some(newer));
        assert_eq!(r.robot.gates(), Mask::EMPTY);
    }

    #[test]
    fn heartbeats_follow_the_last_frame_sent() {
        let mut r = Rig::up();
        r.advance(200);
        let beats: Vec<u64> = r
            .sent_where(|m| matches!(m, HostMsg::Heartbeat))
            .iter()
            .map(|b| b.0)
            .collect();
        assert_eq!(beats, vec![50, 100, 150, 200]);
        // A command resets the cadence.
        r.advance(20);
        r.command(1, HostMsg::SetLimits(Limits::DEFAULT));
        r.advance(49);
        let beats = r.sent_where(|m| matches!(m, HostMsg::Heartbeat));
        assert_eq!(beats.len(), 4, "none within 50 ms of the command");
        r.advance(1);
        let beats = r.sent_where(|m| matches!(m, HostMsg::Heartbeat));
        assert_eq!(beats.last().map(|b| b.0), Some(270));
        assert_eq!(
            r.s.status().counters.timeouts,
            0,
            "every heartbeat was acked"
        );
    }

    #[test]
    fn robot_silence_takes_the_link_down_and_fails_the_waiters() {
        let mut r = Rig::up();
        r.host_hears = false;
        r.command(1, HostMsg::SetLimits(Limits::DEFAULT));
        let now = r.now();
        r.s.status_request(now, 2);
        r.advance(399);
        assert_eq!(r.s.status().state, LinkState::Up);
        r.advance(1);
        let [(400, SessionEnd::Lost(why))] = r.ended.as_slice() else {
            panic!("{:?}", r.ended);
        };
        assert!(why.contains("no frame from the robot for 400 ms"), "{why}");
        assert_eq!(r.s.status().state, LinkState::Down);
        assert_eq!(r.s.status().on, Mask::EMPTY);
        assert!(matches!(r.events.last(), Some(LinkEvent::Lost { .. })));
        // The SetLimits timed out before; the status query is failed now.
        assert!(matches!(r.reply(1), Some(Err(LinkError::Timeout { .. }))));
        assert!(matches!(
            r.status_replies.as_slice(),
            [(2, Err(LinkError::Down(w)))] if w == "silence"
        ));
        assert!(!r.s.accepts_commands());
        assert_eq!(r.s.next_deadline(), None);
    }

    #[test]
    fn a_corrupt_frame_is_dropped_and_counted() {
        let mut r = Rig::up();
        let before = r.s.status().counters;
        let good = robot_frame(RobotMsg::Heartbeat {
            uptime_ms: 5,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
        });
        let mut bad = good.clone();
        bad[3] = bad[3].wrapping_add(1).max(1);
        let mut bytes = bad;
        bytes.extend_from_slice(&good);
        r.inject(&bytes);
        let after = r.s.status().counters;
        assert_eq!(after.decode.dropped(), before.decode.dropped() + 1);
        assert_eq!(after.frames_rx, before.frames_rx + 1, "the good one counts");
        assert_eq!(r.s.status().robot_uptime_ms, Some(5));
        assert_eq!(r.s.status().state, LinkState::Up);
    }

    #[test]
    fn acks_are_matched_by_sequence_number() {
        let mut r = Rig::up();
        r.robot_hears = false;
        let limits = r.command(1, HostMsg::SetLimits(Limits::DEFAULT));
        let off = r.command(2, HostMsg::AllOff);
        let ignored = r.s.status().counters.ignored;
        r.inject(&ack(off.wrapping_add(100), AckResult::Ok));
        assert!(r.replies.is_empty(), "an ack of nothing in flight");
        assert_eq!(r.s.status().counters.ignored, ignored + 1);
        r.inject(&ack(off, AckResult::Ok));
        assert_eq!(r.replies.len(), 1);
        assert!(matches!(r.reply(2), Some(Ok(a)) if a.seq == off));
        r.inject(&ack(limits, AckResult::Ok));
        assert!(matches!(r.reply(1), Some(Ok(a)) if a.seq == limits));
        // A second ack of the same frame is a stray.
        r.inject(&ack(limits, AckResult::Ok));
        assert_eq!(r.replies.len(), 2);
        assert_eq!(r.s.status().counters.ignored, ignored + 2);
    }

    #[test]
    fn a_robot_restart_or_lost_session_ends_the_session() {
        let mut r = Rig::up();
        r.inject(&robot_frame(RobotMsg::Heartbeat {
            uptime_ms: 1_000_000,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
        }));
        r.inject(&robot_frame(RobotMsg::Heartbeat {
            uptime_ms: 3,
            on: Mask::EMPTY,
            tripped: Mask::EMPTY,
        }));
        assert!(
            matches!(r.ended.as_slice(), [(_, SessionEnd::Lost(w))] if w.contains("restarted")),
            "{:?}",
            r.ended
        );

        let mut r = Rig::up();
        r.robot_hears = false;
        let seq = r.command(1, actuate(limb0(), 500));
        r.inject(&ack(seq, AckResult::NoSession));
        assert!(matches!(r.reply(1), Some(Ok(a)) if a.result == AckResult::NoSession));
        assert!(
            matches!(r.ended.as_slice(), [(_, SessionEnd::Lost(w))] if w.contains("no session"))
        );
    }

    #[test]
    fn end_of_file_then_reconnect_starts_a_fresh_session() {
        let mut r = Rig::up();
        r.robot_hears = false;
        let old = r.command(1, actuate(limb0(), 500));
        r.s.on_eof();
        r.pump();
        assert!(matches!(r.reply(1), Some(Err(LinkError::Down(w))) if w == "end of file"));
        assert!(
            matches!(r.ended.as_slice(), [(_, SessionEnd::Lost(w))] if w.contains("end of file"))
        );
        let dropped = r.s.status().counters.decode;

        // A new robot on a new stream.
        r.robot = OnboardLink::new(Limits::DEFAULT);
        r.robot_hears = true;
        r.advance(100);
        let from = r.sent.len();
        r.open();
        assert_eq!(r.s.status().state, LinkState::Up);
        assert!(matches!(
            r.sent[from].1.msg,
            Message::Host(HostMsg::Hello { .. })
        ));
        assert!(r.sent[from].1.seq > old, "sequence numbers carry on");
        let c = r.s.status().counters;
        assert_eq!((c.sessions, c.reconnects), (2, 1));
        assert_eq!(c.decode.dropped(), dropped.dropped());
        assert!(c.decode.bytes > dropped.bytes, "decode totals carry over");
        assert!(
            r.s.pending.is_empty(),
            "nothing of the old session is retried"
        );
        // A late ack of the old session's frame is a stray.
        r.inject(&ack(old, AckResult::Ok));
        assert_eq!(r.replies.len(), 1);
    }

    #[test]
    fn shutdown_sends_all_off_until_acknowledged() {
        let mut r = Rig::up();
        r.command(1, actuate(limb0(), 1000));
        assert_eq!(r.robot.gates(), limb0());
        r.robot_hears = false;
        r.command(2, HostMsg::SetLimits(Limits::DEFAULT));
        r.robot_hears = true;
        let now = r.now();
        r.s.shutdown(now);
        r.pump();
        assert_eq!(r.ended, vec![(0, SessionEnd::Cancelled)]);
        assert_eq!(r.robot.gates(), Mask::EMPTY);
        assert!(matches!(r.reply(2), Some(Err(LinkError::Down(w))) if w.contains("shutting down")));
    }

    #[test]
    fn an_unanswered_shutdown_all_off_is_bounded() {
        let mut r = Rig::up();
        r.robot_hears = false;
        let now = r.now();
        r.s.shutdown(now);
        r.pump();
        r.advance(1000);
        assert_eq!(r.ended, vec![(180, SessionEnd::Cancelled)]);
        let offs: Vec<u64> = r
            .sent_where(|m| matches!(m, HostMsg::AllOff))
            .iter()
            .map(|o| o.0)
            .skip(1)
            .collect();
        assert_eq!(offs, vec![0, 60, 120], "retries.max(2) + 1 sends");
    }

    #[test]
    fn a_handshake_in_progress_shuts_down_at_once() {
        let mut r = Rig::new();
        r.robot_hears = false;
        r.open();
        let now = r.now();
        r.s.shutdown(now);
        r.pump();
        assert_eq!(r.ended, vec![(0, SessionEnd::Cancelled)]);
        assert!(r.sent_where(|m| matches!(m, HostMsg::AllOff)).is_empty());
    }

    #[test]
    fn robot_trips_are_counted_but_commanded_all_offs_are_not() {
        use brittlestar_protocol::Trip;
        let mut r = Rig::up();
        let trips = r.s.status().counters.trips;
        r.inject(&robot_frame(RobotMsg::Trip(Trip {
            mask: limb0(),
            reason: TripReason::AllOff,
            uptime_ms: 1,
        })));
        assert_eq!(r.s.status().counters.trips, trips);
        r.inject(&robot_frame(RobotMsg::Trip(Trip {
            mask: limb0(),
            reason: TripReason::MaxOnTime,
            uptime_ms: 2,
        })));
        assert_eq!(r.s.status().counters.trips, trips + 1);
        assert_eq!(r.s.status().tripped, limb0());
        assert!(r.metrics.contains(&Metric::SafetyTrip));
    }
}
