//! Framing: `encode` turns a [`Frame`] into COBS(body) + 0x00, and the streaming
//! [`Decoder`] turns bytes in any chunking back into frames.
//!
//! This module owns delimiting, the CRC check, the size bound and the drop
//! counters; it must never panic on any input and must never hand out a frame
//! that did not pass every check. It does not interpret messages.

use crate::cobs;
use crate::msg::Frame;
use crate::wire::{self, BodyError, CRC, CRC_LEN, MIN_BODY_LEN};

/// Largest body (kind + seq + payload + CRC) a decoder accepts. Every message of
/// this version fits (the largest, robot `Status`, is
/// [`wire::LARGEST_BODY_LEN`] = 66 bytes); the margin lets later versions add
/// kinds that old decoders count as unknown rather than oversized.
pub const MAX_BODY_LEN: usize = 128;
/// Largest encoded frame on the wire, delimiter included: COBS adds one byte
/// per 254 (one for bodies up to 254 bytes) and the 0x00 delimiter one more.
pub const MAX_FRAME_LEN: usize = cobs::max_encoded_len(MAX_BODY_LEN) + 1;
/// The frame delimiter.
pub const DELIMITER: u8 = 0x00;

/// `encode` could not write the frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EncodeError {
    /// The output buffer is shorter than the encoded frame ([`MAX_FRAME_LEN`]
    /// always suffices).
    BufferTooSmall {
        /// Bytes the frame needs.
        needed: usize,
    },
}

impl core::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EncodeError::BufferTooSmall { needed } => write!(
                f,
                "output buffer too small for frame: needs {needed} bytes (MAX_FRAME_LEN = {MAX_FRAME_LEN})"
            ),
        }
    }
}

/// Bytes `frame` takes on the wire, delimiter included.
pub fn encoded_len(frame: &Frame) -> usize {
    let mut body = [0u8; MAX_BODY_LEN];
    let mut out = [0u8; MAX_FRAME_LEN];
    match wire::write_body(frame, &mut body) {
        Some(n) => cobs::encode(&body[..n], &mut out).map_or(MAX_FRAME_LEN, |n| n + 1),
        None => MAX_FRAME_LEN,
    }
}

/// Encodes `frame` into `out`: COBS(kind, seq, payload, CRC-32) followed by the
/// 0x00 delimiter. Returns the written prefix of `out`.
pub fn encode<'a>(frame: &Frame, out: &'a mut [u8]) -> Result<&'a [u8], EncodeError> {
    let mut body = [0u8; MAX_BODY_LEN];
    let n = wire::write_body(frame, &mut body).ok_or(EncodeError::BufferTooSmall {
        needed: MAX_FRAME_LEN,
    })?;
    let needed = cobs::max_encoded_len(n) + 1;
    let too_small = EncodeError::BufferTooSmall { needed };
    let len = cobs::encode(&body[..n], out).ok_or(too_small)?;
    *out.get_mut(len).ok_or(too_small)? = DELIMITER;
    Ok(&out[..=len])
}

/// Host frames with sequence numbers 0, 1, 2, ... in one buffer, as a host writes
/// a burst in one go (host side).
#[cfg(feature = "std")]
pub fn encode_host_burst(msgs: impl IntoIterator<Item = crate::msg::HostMsg>) -> std::vec::Vec<u8> {
    msgs.into_iter()
        .enumerate()
        .flat_map(|(seq, msg)| encode_vec(&Frame::host(seq as u16, msg)))
        .collect()
}

/// Encodes `frame` into a new `Vec` (host side).
#[cfg(feature = "std")]
pub fn encode_vec(frame: &Frame) -> std::vec::Vec<u8> {
    let mut out = [0u8; MAX_FRAME_LEN];
    match encode(frame, &mut out) {
        Ok(bytes) => bytes.to_vec(),
        // Unreachable: every message fits MAX_FRAME_LEN (tested for each kind).
        Err(_) => std::vec::Vec::new(),
    }
}

/// Why the decoder dropped a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// More than [`MAX_FRAME_LEN`] bytes without a delimiter; bytes up to the
    /// next 0x00 are discarded.
    Oversized,
    /// Not valid COBS (a code byte points past the delimiter).
    Cobs,
    /// Shorter than the smallest body (7 bytes), or cut by a loss the
    /// transport reported ([`Decoder::break_frame`], [`Decoder::resync`]).
    Truncated,
    /// CRC-32 mismatch.
    Crc,
    /// Good CRC, kind code unknown to this version.
    UnknownKind(u8),
    /// Good CRC, but the payload length or a field value is invalid.
    Malformed(BodyError),
}

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            DecodeError::Oversized => write!(f, "frame longer than {MAX_FRAME_LEN} bytes"),
            DecodeError::Cobs => f.write_str("invalid COBS encoding"),
            DecodeError::Truncated => f.write_str("truncated frame"),
            DecodeError::Crc => f.write_str("CRC-32 mismatch"),
            DecodeError::UnknownKind(k) => write!(f, "unknown message kind {k:#04x}"),
            DecodeError::Malformed(BodyError::BadLength { kind, len }) => {
                write!(f, "kind {kind:#04x} with wrong payload length {len}")
            }
            DecodeError::Malformed(BodyError::BadField { kind, offset }) => {
                write!(f, "kind {kind:#04x}: invalid field at byte {offset}")
            }
            DecodeError::Malformed(BodyError::UnknownKind(k)) => {
                write!(f, "unknown message kind {k:#04x}")
            }
        }
    }
}

/// What the decoder has seen, by outcome. All counters wrap.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DecodeStats {
    /// Bytes pushed in.
    pub bytes: u32,
    /// Frames decoded and handed out.
    pub frames: u32,
    /// Dropped: CRC mismatch.
    pub crc_errors: u32,
    /// Dropped: invalid COBS.
    pub cobs_errors: u32,
    /// Dropped: too short, or cut by a chunk gap.
    pub truncated: u32,
    /// Dropped: longer than [`MAX_FRAME_LEN`].
    pub oversized: u32,
    /// Dropped: unknown kind.
    pub unknown_kind: u32,
    /// Dropped: wrong length or field value for the kind.
    pub malformed: u32,
}

impl DecodeStats {
    /// Frames dropped for any reason.
    pub const fn errors(&self) -> u32 {
        self.crc_errors
            .wrapping_add(self.cobs_errors)
            .wrapping_add(self.truncated)
            .wrapping_add(self.oversized)
            .wrapping_add(self.unknown_kind)
            .wrapping_add(self.malformed)
    }

    fn count(&mut self, e: &DecodeError) {
        let c = match e {
            DecodeError::Oversized => &mut self.oversized,
            DecodeError::Cobs => &mut self.cobs_errors,
            DecodeError::Truncated => &mut self.truncated,
            DecodeError::Crc => &mut self.crc_errors,
            DecodeError::UnknownKind(_) | DecodeError::Malformed(BodyError::UnknownKind(_)) => {
                &mut self.unknown_kind
            }
            DecodeError::Malformed(_) => &mut self.malformed,
        };
        *c = c.wrapping_add(1);
    }
}

/// Streaming frame decoder: push bytes in any chunking, get frames out.
///
/// Bytes accumulate until a 0x00 delimiter; then the frame is COBS-decoded,
/// CRC-checked and parsed. Anything wrong drops that frame (counted in
/// [`DecodeStats`]) and decoding resumes after the delimiter, so garbage costs
/// at most the frame it touches. Empty frames (consecutive 0x00) are ignored:
/// a sender may start with a 0x00 to flush a receiver's partial frame. Fixed
/// memory ([`MAX_FRAME_LEN`] bytes), no allocation, no panics.
#[derive(Clone, Debug)]
pub struct Decoder {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    skip: Skip,
    stats: DecodeStats,
}

/// Whether the decoder is discarding bytes up to the next delimiter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Skip {
    /// Collecting a frame.
    No,
    /// The frame overflowed (already counted as oversized).
    Oversized,
    /// Resynchronising after lost bytes; `counted`: the loss was already
    /// counted as one truncated frame.
    Resync { counted: bool, discarded: bool },
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::new()
    }
}

impl Decoder {
    /// An empty decoder.
    pub const fn new() -> Decoder {
        Decoder {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            skip: Skip::No,
            stats: DecodeStats {
                bytes: 0,
                frames: 0,
                crc_errors: 0,
                cobs_errors: 0,
                truncated: 0,
                oversized: 0,
                unknown_kind: 0,
                malformed: 0,
            },
        }
    }

    /// The counters so far.
    pub const fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// Whether bytes of an unfinished frame are buffered (or being skipped).
    pub const fn has_partial(&self) -> bool {
        self.len > 0 || !matches!(self.skip, Skip::No)
    }

    /// Drops the unfinished frame, if any (counted as truncated); the next byte
    /// starts a new frame. Call when the transport knows the next bytes begin a
    /// frame after a loss (a BLE chunk with the START flag after a gap, a new
    /// connection).
    pub fn break_frame(&mut self) {
        if self.len > 0 && matches!(self.skip, Skip::No | Skip::Resync { counted: false, .. }) {
            self.stats.count(&DecodeError::Truncated);
        }
        self.len = 0;
        self.skip = Skip::No;
    }

    /// Drops the unfinished frame, if any, and discards bytes up to the next
    /// delimiter (counting the loss as one truncated frame). Call when bytes
    /// were lost and the next ones are from the middle of a frame.
    pub fn resync(&mut self) {
        let counted = self.len > 0;
        if counted {
            self.stats.count(&DecodeError::Truncated);
        }
        self.len = 0;
        self.skip = match self.skip {
            Skip::Resync {
                counted: c,
                discarded,
            } => Skip::Resync {
                counted: c || counted,
                discarded,
            },
            _ => Skip::Resync {
                counted,
                discarded: false,
            },
        };
    }

    /// Feeds one byte; returns a decoded frame or the reason one was dropped
    /// when this byte completed a frame.
    pub fn push_byte(&mut self, byte: u8) -> Option<Result<Frame, DecodeError>> {
        self.stats.bytes = self.stats.bytes.wrapping_add(1);
        if byte != DELIMITER {
            match &mut self.skip {
                Skip::No => {}
                Skip::Oversized => return None,
                Skip::Resync { discarded, .. } => {
                    *discarded = true;
                    return None;
                }
            }
            if self.len >= MAX_FRAME_LEN - 1 {
                self.skip = Skip::Oversized;
                self.len = 0;
                self.stats.count(&DecodeError::Oversized);
                return Some(Err(DecodeError::Oversized));
            }
            self.buf[self.len] = byte;
            self.len += 1;
            return None;
        }
        match core::mem::replace(&mut self.skip, Skip::No) {
            Skip::No => {}
            // The oversized frame was already reported when it overflowed.
            Skip::Oversized => return None,
            Skip::Resync { counted, discarded } => {
                if discarded && !counted {
                    self.stats.count(&DecodeError::Truncated);
                    return Some(Err(DecodeError::Truncated));
                }
                return None;
            }
        }
        if self.len == 0 {
            return None;
        }
        let len = core::mem::take(&mut self.len);
        let result = Self::finish(&mut self.buf[..len]);
        match &result {
            Ok(_) => self.stats.frames = self.stats.frames.wrapping_add(1),
            Err(e) => self.stats.count(e),
        }
        Some(result)
    }

    fn finish(encoded: &mut [u8]) -> Result<Frame, DecodeError> {
        let n = cobs::decode_in_place(encoded).map_err(|_| DecodeError::Cobs)?;
        let body = &encoded[..n];
        if n < MIN_BODY_LEN {
            return Err(DecodeError::Truncated);
        }
        let (data, crc) = body.split_at(n - CRC_LEN);
        let mut crc_bytes = [0u8; CRC_LEN];
        crc_bytes.copy_from_slice(crc);
        if CRC.checksum(data) != u32::from_le_bytes(crc_bytes) {
            return Err(DecodeError::Crc);
        }
        wire::read_body(body).map_err(|e| match e {
            BodyError::UnknownKind(k) => DecodeError::UnknownKind(k),
            other => DecodeError::Malformed(other),
        })
    }

    /// Feeds `bytes`; the returned iterator yields each completed frame (or the
    /// reason it was dropped) in order. Bytes are consumed only as the iterator
    /// advances: drive it to the end (`for`, or `.flatten()` for frames only).
    pub fn push<'d, 'b>(&'d mut self, bytes: &'b [u8]) -> Decoded<'d, 'b> {
        Decoded {
            decoder: self,
            bytes,
        }
    }

    /// Feeds `bytes` and calls `on_frame` for every valid frame; drops are only
    /// counted.
    pub fn push_with(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Frame)) {
        for frame in self.push(bytes).flatten() {
            on_frame(frame);
        }
    }

    /// Feeds `bytes` and collects the valid frames (host side).
    #[cfg(feature = "std")]
    pub fn push_vec(&mut self, bytes: &[u8]) -> std::vec::Vec<Frame> {
        self.push(bytes).flatten().collect()
    }

    /// Feeds `bytes` and collects the robot's messages in them (host side; a
    /// frame of another direction is skipped, as a host's reader skips it).
    #[cfg(feature = "std")]
    pub fn push_robot_msgs(&mut self, bytes: &[u8]) -> std::vec::Vec<crate::msg::RobotMsg> {
        self.push(bytes)
            .flatten()
            .filter_map(|f| match f.msg {
                crate::msg::Message::Robot(m) => Some(m),
                _ => None,
            })
            .collect()
    }
}

/// Iterator returned by [`Decoder::push`].
#[derive(Debug)]
#[must_use = "bytes are decoded only as the iterator is driven: loop over it, or use `.flatten()` or `Decoder::push_with`"]
pub struct Decoded<'d, 'b> {
    decoder: &'d mut Decoder,
    bytes: &'b [u8],
}

impl Iterator for Decoded<'_, '_> {
    type Item = Result<Frame, DecodeError>;
    fn next(&mut self) -> Option<Self::Item> {
        while let Some((&b, rest)) = self.bytes.split_first() {
            self.bytes = rest;
            if let Some(r) = self.decoder.push_byte(b) {
                return Some(r);
            }
        }
        None
    }
}
