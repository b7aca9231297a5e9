//! The byte layout of a frame body: `kind` (u8), `seq` (u16 LE), the kind's fixed
//! payload (little-endian fields), CRC-32 (LE) over everything before it.
//!
//! This module owns offsets, widths, kind codes and field validation; it must not
//! know about COBS, delimiters or streaming (see `codec`). docs/protocol.md
//! mirrors it byte for byte, and a test decodes the examples there.

use crate::limits::Limits;
use crate::mask::{Mask, SMA_COUNT};
use crate::msg::*;

/// CRC-32/ISO-HDLC (the zlib/Ethernet CRC: poly 0x04C11DB7 reflected, init and
/// xorout 0xFFFFFFFF; Python: `zlib.crc32`).
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Bytes before the payload: kind (1) + seq (2).
pub const HEADER_LEN: usize = 3;
/// Bytes of the CRC after the payload.
pub const CRC_LEN: usize = 4;
/// Smallest body: header and CRC around an empty payload.
pub const MIN_BODY_LEN: usize = HEADER_LEN + CRC_LEN;

/// Kind codes: the first body byte. High two bits give the direction:
/// `00` host to robot, `01` robot to host, `10` central to host, `11` host to central.
pub mod kind {
    #![allow(missing_docs)]
    pub const HOST_HELLO: u8 = 0x01;
    pub const HOST_HEARTBEAT: u8 = 0x02;
    pub const HOST_ACTUATE: u8 = 0x03;
    pub const HOST_ALL_OFF: u8 = 0x04;
    pub const HOST_SET_LIMITS: u8 = 0x05;
    pub const HOST_GET_STATUS: u8 = 0x06;
    pub const ROBOT_HELLO: u8 = 0x41;
    pub const ROBOT_HEARTBEAT: u8 = 0x42;
    pub const ROBOT_ACK: u8 = 0x43;
    pub const ROBOT_STATUS: u8 = 0x44;
    pub const ROBOT_TRIP: u8 = 0x45;
    pub const ROBOT_LIMITS: u8 = 0x46;
    pub const CENTRAL_HELLO: u8 = 0x81;
    pub const CENTRAL_LINK: u8 = 0x82;
    pub const CENTRAL_STATUS: u8 = 0x83;
    pub const CENTRAL_HOST_SILENT: u8 = 0x84;
    pub const TO_CENTRAL_HELLO: u8 = 0xC1;
    pub const TO_CENTRAL_GET_STATUS: u8 = 0xC2;
}

/// Payload length of `Limits`.
pub const LIMITS_LEN: usize = 17;
/// Payload length of a robot `Status`.
pub const STATUS_LEN: usize = 4 + 4 + 4 + 1 + 2 + SMA_COUNT + 6 * 4;
/// Payload length of a `CentralMsg::Status`.
pub const CENTRAL_STATUS_LEN: usize = 4 + 1 + 2 + 11 * 4;

/// Payload length of each kind (`None`: unknown kind). `Hello` payloads may be
/// longer in later versions: a decoder reads the version and ignores the rest.
pub const fn payload_len(kind: u8) -> Option<usize> {
    use kind::*;
    Some(match kind {
        HOST_HELLO | TO_CENTRAL_HELLO => 2,
        HOST_HEARTBEAT | HOST_ALL_OFF | HOST_GET_STATUS | TO_CENTRAL_GET_STATUS => 0,
        HOST_ACTUATE => 8,
        HOST_SET_LIMITS => LIMITS_LEN,
        ROBOT_HELLO | CENTRAL_HELLO => 6,
        ROBOT_HEARTBEAT => 12,
        ROBOT_ACK => 11,
        ROBOT_STATUS => STATUS_LEN,
        ROBOT_TRIP => 9,
        ROBOT_LIMITS => 2 * LIMITS_LEN,
        CENTRAL_LINK => 3,
        CENTRAL_STATUS => CENTRAL_STATUS_LEN,
        CENTRAL_HOST_SILENT => 4,
        _ => return None,
    })
}

/// Largest body of any message of this version (robot `Status`): 66 bytes.
pub const LARGEST_BODY_LEN: usize = MIN_BODY_LEN + STATUS_LEN;

/// Why a body with a good CRC was still rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyError {
    /// Kind code this version does not know.
    UnknownKind(u8),
    /// Payload length differs from the kind's layout.
    BadLength {
        /// Kind code.
        kind: u8,
        /// Payload bytes received.
        len: usize,
    },
    /// A field holds a value outside its range (mask bit above 19, unknown enum
    /// code, boolean not 0/1).
    BadField {
        /// Kind code.
        kind: u8,
        /// Byte offset of the field within the body.
        offset: usize,
    },
}

/// Writes fields little-endian into a slice; the caller sized it.
struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl Writer<'_> {
    fn u8(&mut self, v: u8) {
        self.buf[self.pos] = v;
        self.pos += 1;
    }
    fn u16(&mut self, v: u16) {
        self.buf[self.pos..self.pos + 2].copy_from_slice(&v.to_le_bytes());
        self.pos += 2;
    }
    fn u32(&mut self, v: u32) {
        self.buf[self.pos..self.pos + 4].copy_from_slice(&v.to_le_bytes());
        self.pos += 4;
    }
    fn mask(&mut self, m: Mask) {
        self.u32(m.bits());
    }
    fn bool(&mut self, b: bool) {
        self.u8(b as u8);
    }
    fn limits(&mut self, l: &Limits) {
        self.u32(l.max_on_ms);
        self.u32(l.min_off_ms);
        self.u32(l.max_lease_ms);
        self.u32(l.host_watchdog_ms);
        self.u8(l.max_simultaneous);
    }
}

/// The kind code and payload length of a message.
pub fn kind_of(msg: &Message) -> u8 {
    use kind::*;
    match msg {
        Message::Host(m) => match m {
            HostMsg::Hello { .. } => HOST_HELLO,
            HostMsg::Heartbeat => HOST_HEARTBEAT,
            HostMsg::Actuate { .. } => HOST_ACTUATE,
            HostMsg::AllOff => HOST_ALL_OFF,
            HostMsg::SetLimits(_) => HOST_SET_LIMITS,
            HostMsg::GetStatus => HOST_GET_STATUS,
        },
        Message::Robot(m) => match m {
            RobotMsg::Hello { .. } => ROBOT_HELLO,
            RobotMsg::Heartbeat { .. } => ROBOT_HEARTBEAT,
            RobotMsg::Ack(_) => ROBOT_ACK,
            RobotMsg::Status(_) => ROBOT_STATUS,
            RobotMsg::Trip(_) => ROBOT_TRIP,
            RobotMsg::Limits { .. } => ROBOT_LIMITS,
        },
        Message::Central(m) => match m {
            CentralMsg::Hello { .. } => CENTRAL_HELLO,
            CentralMsg::Link { .. } => CENTRAL_LINK,
            CentralMsg::Status(_) => CENTRAL_STATUS,
            CentralMsg::HostSilent { .. } => CENTRAL_HOST_SILENT,
        },
        Message::ToCentral(m) => match m {
            CentralCmd::Hello { .. } => TO_CENTRAL_HELLO,
            CentralCmd::GetStatus => TO_CENTRAL_GET_STATUS,
        },
    }
}

/// Length of the body (header, payload, CRC) of `frame`.
pub fn body_len(frame: &Frame) -> usize {
    // Every kind produced by `kind_of` has a known payload length.
    MIN_BODY_LEN + payload_len(kind_of(&frame.msg)).unwrap_or(0)
}

/// Writes the body of `frame` into `out[..body_len(frame)]` and returns that
/// length, or `None` if `out` is shorter.
pub fn write_body(frame: &Frame, out: &mut [u8]) -> Option<usize> {
    let len = body_len(frame);
    if out.len() < len {
        return None;
    }
    let mut w = Writer {
        buf: &mut out[..len],
        pos: 0,
    };
    w.u8(kind_of(&frame.msg));
    w.u16(frame.seq);
    match &frame.msg {
        Message::Host(m) => match m {
            HostMsg::Hello { protocol_version } => w.u16(*protocol_version),
            HostMsg::Heartbeat | HostMsg::AllOff | HostMsg::GetStatus => {}
            HostMsg::Actuate { mask, lease_ms } => {
                w.mask(*mask);
                w.u32(*lease_ms);
            }
            HostMsg::SetLimits(l) => w.limits(l),
        },
        Message::Robot(m) => match m {
            RobotMsg::Hello {
                protocol_version,
                uptime_ms,
            } => {
                w.u16(*protocol_version);
                w.u32(*uptime_ms);
            }
            RobotMsg::Heartbeat {
                uptime_ms,
                on,
                tripped,
            } => {
                w.u32(*uptime_ms);
                w.mask(*on);
                w.mask(*tripped);
            }
            RobotMsg::Ack(a) => {
                w.u16(a.seq);
                w.u8(a.result.code());
                w.mask(a.applied);
                w.mask(a.refused);
            }
            RobotMsg::Status(s) => {
                w.u32(s.uptime_ms);
                w.mask(s.on);
                w.mask(s.tripped);
                w.u8((s.session as u8) | ((s.host_silent as u8) << 1));
                w.u16(s.battery_mv.unwrap_or(0));
                for r in &s.trip_reasons {
                    w.u8(r.map_or(0, TripReason::code));
                }
                let c = &s.counters;
                for v in [
                    c.rx_frames,
                    c.rx_errors,
                    c.commands,
                    c.refused,
                    c.trips,
                    c.watchdog_trips,
                ] {
                    w.u32(v);
                }
            }
            RobotMsg::Trip(t) => {
                w.mask(t.mask);
                w.u8(t.reason.code());
                w.u32(t.uptime_ms);
            }
            RobotMsg::Limits { effective, ceiling } => {
                w.limits(effective);
                w.limits(ceiling);
            }
        },
        Message::Central(m) => match m {
            CentralMsg::Hello {
                protocol_version,
                uptime_ms,
            } => {
                w.u16(*protocol_version);
                w.u32(*uptime_ms);
            }
            CentralMsg::Link { up, att_payload } => {
                w.bool(*up);
                w.u16(*att_payload);
            }
            CentralMsg::Status(s) => {
                w.u32(s.uptime_ms);
                w.bool(s.link_up);
                w.u16(s.att_payload);
                for v in [
                    s.serial_rx_frames,
                    s.serial_rx_errors,
                    s.ble_rx_frames,
                    s.ble_rx_errors,
                    s.ble_tx_chunks,
                    s.ble_rx_chunks,
                    s.ble_rx_gaps,
                    s.to_robot_dropped,
                    s.to_host_dropped,
                    s.link_losses,
                    s.host_silences,
                ] {
                    w.u32(v);
                }
            }
            CentralMsg::HostSilent { silent_ms } => w.u32(*silent_ms),
        },
        Message::ToCentral(m) => match m {
            CentralCmd::Hello { protocol_version } => w.u16(*protocol_version),
            CentralCmd::GetStatus => {}
        },
    }
    let crc = CRC.checksum(&w.buf[..w.pos]);
    w.u32(crc);
    Some(len)
}

/// Reads fields little-endian; every read is bounds-checked by construction
/// (the payload length was checked against the kind first).
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    kind: u8,
}

impl Reader<'_> {
    fn bad(&self, offset: usize) -> BodyError {
        BodyError::BadField {
            kind: self.kind,
            offset,
        }
    }
    fn take<const N: usize>(&mut self) -> Result<[u8; N], BodyError> {
        let at = self.pos;
        let bytes = self
            .buf
            .get(at..at + N)
            .and_then(|s| <[u8; N]>::try_from(s).ok())
            .ok_or(BodyError::BadLength {
                kind: self.kind,
                len: self.buf.len().saturating_sub(MIN_BODY_LEN),
            })?;
        self.pos += N;
        Ok(bytes)
    }
    fn u8(&mut self) -> Result<u8, BodyError> {
        Ok(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, BodyError> {
        Ok(u16::from_le_bytes(self.take()?))
    }
    fn u32(&mut self) -> Result<u32, BodyError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn mask(&mut self) -> Result<Mask, BodyError> {
        let at = self.pos;
        let v = self.u32()?;
        Mask::from_bits(v).ok_or(self.bad(at))
    }
    fn bool(&mut self) -> Result<bool, BodyError> {
        let at = self.pos;
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(self.bad(at)),
        }
    }
    fn limits(&mut self) -> Result<Limits, BodyError> {
        Ok(Limits {
            max_on_ms: self.u32()?,
            min_off_ms: self.u32()?,
            max_lease_ms: self.u32()?,
            host_watchdog_ms: self.u32()?,
            max_simultaneous: self.u8()?,
        })
    }
}

/// Parses a body whose CRC was already checked (`body` includes the CRC).
pub fn read_body(body: &[u8]) -> Result<Frame, BodyError> {
    use kind::*;
    let Some(&kind) = body.first() else {
        return Err(BodyError::BadLength { kind: 0, len: 0 });
    };
    let expected = payload_len(kind).ok_or(BodyError::UnknownKind(kind))?;
    let payload = body.len().saturating_sub(MIN_BODY_LEN);
    let is_hello = matches!(
        kind,
        HOST_HELLO | ROBOT_HELLO | CENTRAL_HELLO | TO_CENTRAL_HELLO
    );
    // Hello payloads may grow in later versions; everything else is exact.
    if body.len() < MIN_BODY_LEN || payload < expected || (payload > expected && !is_hello) {
        return Err(BodyError::BadLength { kind, len: payload });
    }
    let mut r = Reader {
        buf: &body[..body.len() - CRC_LEN],
        pos: 1,
        kind,
    };
    let seq = r.u16()?;
    let msg = match kind {
        HOST_HELLO => Message::Host(HostMsg::Hello {
            protocol_version: r.u16()?,
        }),
        HOST_HEARTBEAT => Message::Host(HostMsg::Heartbeat),
        HOST_ACTUATE => Message::Host(HostMsg::Actuate {
            mask: r.mask()?,
            lease_ms: r.u32()?,
        }),
        HOST_ALL_OFF => Message::Host(HostMsg::AllOff),
        HOST_SET_LIMITS => Message::Host(HostMsg::SetLimits(r.limits()?)),
        HOST_GET_STATUS => Message::Host(HostMsg::GetStatus),
        ROBOT_HELLO => Message::Robot(RobotMsg::Hello {
            protocol_version: r.u16()?,
            uptime_ms: r.u32()?,
        }),
        ROBOT_HEARTBEAT => Message::Robot(RobotMsg::Heartbeat {
            uptime_ms: r.u32()?,
            on: r.mask()?,
            tripped: r.mask()?,
        }),
        ROBOT_ACK => {
            let seq = r.u16()?;
            let at = r.pos;
            let result = AckResult::from_code(r.u8()?).ok_or(r.bad(at))?;
            Message::Robot(RobotMsg::Ack(Ack {
                seq,
                result,
                applied: r.mask()?,
                refused: r.mask()?,
            }))
        }
        ROBOT_STATUS => {
            let uptime_ms = r.u32()?;
            let on = r.mask()?;
            let tripped = r.mask()?;
            let at = r.pos;
            let flags = r.u8()?;
            if flags & !0b11 != 0 {
                return Err(r.bad(at));
            }
            let battery = r.u16()?;
            let mut trip_reasons = [None; SMA_COUNT];
            for slot in trip_reasons.iter_mut() {
                let at = r.pos;
                let code = r.u8()?;
                *slot = match code {
                    0 => None,
                    c => Some(TripReason::from_code(c).ok_or(r.bad(at))?),
                };
            }
            let counters = RobotCounters {
                rx_frames: r.u32()?,
                rx_errors: r.u32()?,
                commands: r.u32()?,
                refused: r.u32()?,
                trips: r.u32()?,
                watchdog_trips: r.u32()?,
            };
            Message::Robot(RobotMsg::Status(Status {
                uptime_ms,
                on,
                tripped,
                session: flags & 1 != 0,
                host_silent: flags & 2 != 0,
                battery_mv: if battery == 0 { None } else { Some(battery) },
                trip_reasons,
                counters,
            }))
        }
        ROBOT_TRIP => {
            let mask = r.mask()?;
            let at = r.pos;
            let reason = TripReason::from_code(r.u8()?).ok_or(r.bad(at))?;
            Message::Robot(RobotMsg::Trip(Trip {
                mask,
                reason,
                uptime_ms: r.u32()?,
            }))
        }
        ROBOT_LIMITS => Message::Robot(RobotMsg::Limits {
            effective: r.limits()?,
            ceiling: r.limits()?,
        }),
        CENTRAL_HELLO => Message::Central(CentralMsg::Hello {
            protocol_version: r.u16()?,
            uptime_ms: r.u32()?,
        }),
        CENTRAL_LINK => Message::Central(CentralMsg::Link {
            up: r.bool()?,
            att_payload: r.u16()?,
        }),
        CENTRAL_STATUS => Message::Central(CentralMsg::Status(CentralStatus {
            uptime_ms: r.u32()?,
            link_up: r.bool()?,
            att_payload: r.u16()?,
            serial_rx_frames: r.u32()?,
            serial_rx_errors: r.u32()?,
            ble_rx_frames: r.u32()?,
            ble_rx_errors: r.u32()?,
            ble_tx_chunks: r.u32()?,
            ble_rx_chunks: r.u32()?,
            ble_rx_gaps: r.u32()?,
            to_robot_dropped: r.u32()?,
            to_host_dropped: r.u32()?,
            link_losses: r.u32()?,
            host_silences: r.u32()?,
        })),
        CENTRAL_HOST_SILENT => Message::Central(CentralMsg::HostSilent {
            silent_ms: r.u32()?,
        }),
        TO_CENTRAL_HELLO => Message::ToCentral(CentralCmd::Hello {
            protocol_version: r.u16()?,
        }),
        TO_CENTRAL_GET_STATUS => Message::ToCentral(CentralCmd::GetStatus),
        other => return Err(BodyError::UnknownKind(other)),
    };
    Ok(Frame { seq, msg })
}
