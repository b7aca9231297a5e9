//! The link's plain data: the `[link]` config section, the published
//! [`LinkStatus`] with its counters, the [`LinkEvent`]s and the [`LinkError`]s.
//!
//! It owns no behaviour beyond validating the config and summing counters: it
//! must not do I/O or know about tokio, so the session, the actor and HTTP can all
//! depend on it.

use std::time::{Duration, Instant};

use brittlestar_protocol::{Ack, DecodeStats, HostMsg, Limits, Mask, Trip};
use serde::{Deserialize, Serialize};

/// What a caller knows of a mask's frame-to-mask latency when it hands the mask
/// to the link: when the camera frame whose pose the decision used was
/// captured, when the decision was made, and when the mask was handed over.
/// The link adds its own part when it has written the mask's bytes to the port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameBasis {
    pub captured: Instant,
    pub decided: Instant,
    pub handed: Instant,
}

impl FrameBasis {
    /// Frame-to-mask latency with the mask's bytes written at `written`: capture
    /// to decision plus hand-over to the write. The time between the decision
    /// and the hand-over is left out: that is the executor's deliberate wait
    /// (a rest, a cooling gap before a later phase), not the pipeline's.
    pub fn latency(&self, written: Instant) -> Duration {
        self.decided.saturating_duration_since(self.captured)
            + written.saturating_duration_since(self.handed)
    }
}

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
    pub(crate) fn add(&mut self, s: &DecodeStats) {
        self.bytes += u64::from(s.bytes);
        self.crc += u64::from(s.crc_errors);
        self.cobs += u64::from(s.cobs_errors);
        self.truncated += u64::from(s.truncated);
        self.oversized += u64::from(s.oversized);
        self.unknown += u64::from(s.unknown_kind);
        self.malformed += u64::from(s.malformed);
    }

    pub(crate) fn plus(mut self, s: &DecodeStats) -> Self {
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
    pub(crate) fn new(port: String) -> Self {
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
    /// A mask asked for while the e-stop line was pulled: refused, unsent.
    #[error("refused: the e-stop line is pulled")]
    Estopped,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_to_mask_latency_leaves_the_deliberate_wait_out() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        // Captured at 0, decided at 3 ms, the executor cooled 400 ms before it
        // handed the mask over at 403 ms, the bytes were written at 404.5 ms.
        let basis = FrameBasis {
            captured: at(0),
            decided: at(3),
            handed: at(403),
        };
        let written = at(404) + Duration::from_micros(500);
        assert_eq!(basis.latency(written), Duration::from_micros(4_500));
        // A clock read out of order never makes it negative.
        let odd = FrameBasis {
            captured: at(5),
            decided: at(3),
            handed: at(10),
        };
        assert_eq!(odd.latency(at(9)), Duration::ZERO);
    }
}
