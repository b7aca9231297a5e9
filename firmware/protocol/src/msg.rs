//! Every message of the protocol, as Rust types: host to robot ([`HostMsg`]),
//! robot to host ([`RobotMsg`]), central to host ([`CentralMsg`]), host to central
//! ([`CentralCmd`]), and the envelope that travels on the serial line ([`Frame`]).
//!
//! This module owns the meaning of every field; it must not know the byte layout
//! (see `wire`) nor enforce any rule (the onboard and central crates do).

use crate::limits::Limits;
use crate::mask::{Mask, SMA_COUNT};

/// A command from the host to the robot (forwarded unchanged by the central).
///
/// Every `HostMsg` is answered by the robot with a [`RobotMsg::Ack`] that echoes
/// the frame's sequence number and carries the mask applied after it. Any valid
/// host frame also feeds the robot's host watchdog.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum HostMsg {
    /// Opens a session. The robot answers `Ack` (`Ok` or `VersionMismatch`),
    /// its own `Hello` and its `Limits`. `Actuate` is refused (`NoSession`)
    /// until a `Hello` with the robot's version was accepted.
    Hello {
        /// The host's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
    },
    /// Keeps the host watchdog fed; answered by an `Ack` (the host can time it).
    Heartbeat,
    /// Sets the complete desired state: SMAs in `mask` on, all others off.
    ///
    /// Every ON bit gets the same lease: it stays on at most `lease_ms` after this
    /// command unless renewed by another `Actuate` that keeps it on. Renewing
    /// never extends the hard `max_on_ms`, which counts from the moment it turned
    /// on. `lease_ms` must be `1..=max_lease_ms` when `mask` is not empty.
    Actuate {
        /// SMAs to be on.
        mask: Mask,
        /// Lease of every ON bit, in milliseconds.
        lease_ms: u32,
    },
    /// Turns every SMA off. Idempotent; always accepted, also without a session.
    AllOff,
    /// Replaces the effective limits. Accepted only if at least as strict as the
    /// firmware ceiling in every field ([`Limits::is_within`]) and no stricter
    /// than [`Limits::STRICTEST`] ([`Limits::is_usable`]); answered by `Ack`
    /// and `Limits`.
    SetLimits(Limits),
    /// Asks for a `Status` report (after the `Ack`).
    GetStatus,
}

/// A report from the robot to the host.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum RobotMsg {
    /// The robot's side of the handshake, sent after a host `Hello`.
    Hello {
        /// The robot's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
        /// Time since the robot booted, ms (wraps after 49 days).
        uptime_ms: u32,
    },
    /// Sent by the robot on its own every [`crate::ROBOT_HEARTBEAT_MS`].
    Heartbeat {
        /// Time since boot, ms.
        uptime_ms: u32,
        /// SMAs on now.
        on: Mask,
        /// SMAs whose latest event was a trip (see [`Status::tripped`]).
        tripped: Mask,
    },
    /// The answer to every host command.
    Ack(Ack),
    /// The full state, answer to `GetStatus`.
    Status(Status),
    /// Some SMAs were turned off, or refused, by a safety rule. Each event is
    /// reported once.
    Trip(Trip),
    /// The effective limits and the firmware ceiling, after `Hello` and `SetLimits`.
    Limits {
        /// The limits in force.
        effective: Limits,
        /// The strictest-allowed-to-loosen bound (the firmware's built-in limits).
        ceiling: Limits,
    },
}

/// The robot's answer to one host command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Ack {
    /// Sequence number of the host frame this answers.
    pub seq: u16,
    /// What became of it.
    pub result: AckResult,
    /// SMAs on after the command was applied (what the MOSFETs are now).
    pub applied: Mask,
    /// SMAs the command asked to turn on that a rule refused (with a `Trip`).
    pub refused: Mask,
}

/// Outcome of a host command, in [`Ack::result`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[repr(u8)]
pub enum AckResult {
    /// Applied in full.
    Ok = 0,
    /// Applied, but the SMAs in `refused` were kept off by a rule (cooling, too
    /// many on); a `Trip` names the rule.
    Partial = 1,
    /// `Actuate` before an accepted `Hello`: nothing changed. Send `Hello`.
    NoSession = 2,
    /// `Hello` with another protocol version: no session. The robot's `Hello`
    /// that follows carries its version.
    VersionMismatch = 3,
    /// `Actuate` with a non-empty mask and a lease of 0 or above `max_lease_ms`:
    /// nothing changed.
    LeaseOutOfRange = 4,
    /// `SetLimits` would loosen a limit beyond the firmware ceiling, or set one
    /// stricter than [`Limits::STRICTEST`] (a robot that could do nothing):
    /// nothing changed.
    LimitsLooser = 5,
}

impl AckResult {
    /// The wire code.
    pub const fn code(self) -> u8 {
        self as u8
    }
    /// The result for a wire code, if known.
    pub const fn from_code(code: u8) -> Option<AckResult> {
        Some(match code {
            0 => AckResult::Ok,
            1 => AckResult::Partial,
            2 => AckResult::NoSession,
            3 => AckResult::VersionMismatch,
            4 => AckResult::LeaseOutOfRange,
            5 => AckResult::LimitsLooser,
            _ => return None,
        })
    }
}

/// Why SMAs were turned off or refused, in [`Trip::reason`] and
/// [`Status::trip_reasons`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[repr(u8)]
pub enum TripReason {
    /// The lease of its last `Actuate` ran out.
    LeaseExpired = 1,
    /// It was on continuously for `max_on_ms`.
    MaxOnTime = 2,
    /// An ON arrived during its cooling time (`min_off_ms`): refused.
    CoolingRefused = 3,
    /// Turning it on would exceed `max_simultaneous`: refused.
    TooManyOn = 4,
    /// No valid host frame for `host_watchdog_ms`: everything off.
    HostWatchdog = 5,
    /// An `AllOff` command (from the host, or from the central when the host
    /// went silent: then the frame's sequence number is [`crate::CENTRAL_SEQ`]).
    AllOff = 6,
    /// `SetLimits` lowered `max_simultaneous` below the number on: all off.
    LimitsChanged = 7,
}

impl TripReason {
    /// The wire code (never 0; 0 means "no trip" in [`Status::trip_reasons`]).
    pub const fn code(self) -> u8 {
        self as u8
    }
    /// The reason for a wire code, if known.
    pub const fn from_code(code: u8) -> Option<TripReason> {
        Some(match code {
            1 => TripReason::LeaseExpired,
            2 => TripReason::MaxOnTime,
            3 => TripReason::CoolingRefused,
            4 => TripReason::TooManyOn,
            5 => TripReason::HostWatchdog,
            6 => TripReason::AllOff,
            7 => TripReason::LimitsChanged,
            _ => return None,
        })
    }
}

/// One safety event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Trip {
    /// The SMAs it concerned (turned off, or refused). May be empty only for
    /// `HostWatchdog` (the host went quiet while nothing was on).
    pub mask: Mask,
    /// Why.
    pub reason: TripReason,
    /// Robot uptime when it happened, ms.
    pub uptime_ms: u32,
}

/// The robot's full state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Status {
    /// Time since boot, ms.
    pub uptime_ms: u32,
    /// SMAs on now.
    pub on: Mask,
    /// SMAs whose latest event was a trip or refusal (cleared when that SMA is
    /// next turned on).
    pub tripped: Mask,
    /// A session is open (a `Hello` with the right version was accepted).
    pub session: bool,
    /// The host watchdog has lapsed and no host frame arrived since.
    pub host_silent: bool,
    /// Battery voltage, mV, if the board measures it.
    pub battery_mv: Option<u16>,
    /// Per SMA, the reason of its latest trip (`None`: not tripped).
    pub trip_reasons: [Option<TripReason>; SMA_COUNT],
    /// Counters since boot.
    pub counters: RobotCounters,
}

/// The robot's counters since boot (all wrap at `u32::MAX`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RobotCounters {
    /// Valid host frames received.
    pub rx_frames: u32,
    /// Frames dropped by the robot's decoder (corrupt, truncated, oversized,
    /// unknown, malformed).
    pub rx_errors: u32,
    /// Host commands handled (= `Ack`s sent).
    pub commands: u32,
    /// SMA-ON requests refused (cooling, too many), counted per SMA.
    pub refused: u32,
    /// SMAs turned off by a safety rule, counted per SMA.
    pub trips: u32,
    /// Host watchdog lapses.
    pub watchdog_trips: u32,
}

/// A message from the central bridge itself to the host.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum CentralMsg {
    /// Sent at central boot and in answer to [`CentralCmd::Hello`].
    Hello {
        /// The central's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
        /// Time since the central booted, ms.
        uptime_ms: u32,
    },
    /// The BLE link to the robot came up or went down.
    Link {
        /// Whether it is up now.
        up: bool,
        /// Usable ATT payload per BLE packet (MTU - 3), bytes; 0 when down.
        att_payload: u16,
    },
    /// The central's counters, answer to [`CentralCmd::GetStatus`].
    Status(CentralStatus),
    /// No valid host frame arrived for `silent_ms`: the central sent `AllOff`
    /// (sequence number [`crate::CENTRAL_SEQ`]) to the robot.
    HostSilent {
        /// How long the host had been silent, ms.
        silent_ms: u32,
    },
}

/// The central's state and counters since boot (wrapping `u32`s).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CentralStatus {
    /// Time since boot, ms.
    pub uptime_ms: u32,
    /// BLE link to the robot is up.
    pub link_up: bool,
    /// ATT payload bytes per BLE packet (0 when down).
    pub att_payload: u16,
    /// Valid frames from the host (serial).
    pub serial_rx_frames: u32,
    /// Frames from the host dropped by the decoder.
    pub serial_rx_errors: u32,
    /// Valid frames from the robot (BLE).
    pub ble_rx_frames: u32,
    /// Frames from the robot dropped by the decoder.
    pub ble_rx_errors: u32,
    /// BLE chunks sent to the robot.
    pub ble_tx_chunks: u32,
    /// BLE chunks received from the robot.
    pub ble_rx_chunks: u32,
    /// Gaps in the robot's chunk counter (lost chunks).
    pub ble_rx_gaps: u32,
    /// Host-to-robot frames dropped (queue full or link down).
    pub to_robot_dropped: u32,
    /// Robot-to-host frames dropped (queue full).
    pub to_host_dropped: u32,
    /// BLE link losses.
    pub link_losses: u32,
    /// Host-silence episodes (each sent one `AllOff`).
    pub host_silences: u32,
}

/// A command from the host to the central bridge itself (not forwarded).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum CentralCmd {
    /// Asks for the central's `Hello` (and a `Link` report).
    Hello {
        /// The host's [`crate::PROTOCOL_VERSION`].
        protocol_version: u16,
    },
    /// Asks for a `CentralMsg::Status`.
    GetStatus,
}

/// Any message, tagged by who sends it to whom.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Message {
    /// Host to robot.
    Host(HostMsg),
    /// Robot to host.
    Robot(RobotMsg),
    /// Central to host.
    Central(CentralMsg),
    /// Host to central.
    ToCentral(CentralCmd),
}

/// What one frame carries: the sender's sequence number and a message.
///
/// Each sender (host, robot, central) numbers its own frames, wrapping; the host
/// skips [`crate::CENTRAL_SEQ`] (use [`next_host_seq`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Frame {
    /// Sender's sequence number.
    pub seq: u16,
    /// The message.
    pub msg: Message,
}

impl Frame {
    /// A host-to-robot frame.
    pub const fn host(seq: u16, msg: HostMsg) -> Frame {
        Frame {
            seq,
            msg: Message::Host(msg),
        }
    }
    /// A robot-to-host frame.
    pub const fn robot(seq: u16, msg: RobotMsg) -> Frame {
        Frame {
            seq,
            msg: Message::Robot(msg),
        }
    }
    /// A central-to-host frame.
    pub const fn central(seq: u16, msg: CentralMsg) -> Frame {
        Frame {
            seq,
            msg: Message::Central(msg),
        }
    }
    /// A host-to-central frame.
    pub const fn to_central(seq: u16, msg: CentralCmd) -> Frame {
        Frame {
            seq,
            msg: Message::ToCentral(msg),
        }
    }
}

/// The host's next sequence number after `seq`: wraps, skipping
/// [`crate::CENTRAL_SEQ`].
pub const fn next_host_seq(seq: u16) -> u16 {
    let n = seq.wrapping_add(1);
    if n == crate::CENTRAL_SEQ {
        0
    } else {
        n
    }
}
