//! The PATRICK wire protocol: every message exchanged between the host daemon,
//! the central USB-to-BLE bridge and the onboard robot firmware, and its framing.
//!
//! This crate owns the byte-level contract (see `docs/protocol.md`, which a test
//! keeps in step with the code); it must not know about clocks, hardware, or what
//! the messages mean to either side (the onboard and central crates do).
//!
//! # Layout in one paragraph
//!
//! A frame on the serial line (and inside the BLE stream) is
//! `COBS(kind u8, seq u16 LE, payload, CRC-32 LE) 0x00`. Every field is a fixed
//! width little-endian integer; each kind has a fixed payload (see [`wire`]).
//! The CRC is CRC-32/ISO-HDLC (zlib's `crc32`) over kind, seq and payload.
//! A hand-written fixed layout was chosen over postcard because every field then
//! sits at a fixed offset: a client in Python is `struct.unpack("<BHI...")` plus
//! `zlib.crc32`, with no varint or serde-model knowledge, and the frame sizes are
//! known constants (the largest, robot `Status`, is 66 bytes of body, 68 on the
//! wire). CRC-32 rather than CRC-16: frames are at most 128 bytes, where CRC-32
//! detects all bursts up to 32 bits and leaves a 2^-32 chance for random
//! corruption, and it is one call in every language's standard library.
//!
//! # Using it
//!
//! ```
//! use brittlestar_protocol::*;
//! let mut buf = [0u8; MAX_FRAME_LEN];
//! let frame = Frame::host(7, HostMsg::Actuate { mask: Mask::limb(0).unwrap(), lease_ms: 500 });
//! let bytes = encode(&frame, &mut buf).unwrap();
//! let mut decoder = Decoder::new();
//! let got: Option<Frame> = decoder.push(bytes).flatten().next();
//! assert_eq!(got, Some(frame));
//! ```
#![cfg_attr(not(any(feature = "std", test)), no_std)]
#![warn(missing_docs)]

pub mod chunk;
pub mod cobs;
pub mod codec;
pub mod limits;
pub mod mask;
pub mod msg;
#[cfg(any(feature = "selftest", test))]
pub mod selftest;
pub mod wire;

pub use chunk::{ChunkRx, ChunkTx, MAX_ATT_PAYLOAD, MIN_ATT_PAYLOAD};
pub use codec::{
    encode, encoded_len, DecodeError, DecodeStats, Decoded, Decoder, EncodeError, MAX_BODY_LEN,
    MAX_FRAME_LEN,
};
#[cfg(feature = "std")]
pub use codec::{encode_host_burst, encode_vec};
pub use limits::Limits;
pub use mask::{Mask, MaskOutOfRange, LIMB_COUNT, SMA_COUNT, SPRINGS_PER_LIMB};
pub use msg::{
    next_host_seq, Ack, AckResult, CentralCmd, CentralMsg, CentralStatus, Frame, HostMsg, Message,
    RobotCounters, RobotMsg, Status, Trip, TripReason,
};

/// Protocol version carried by every `Hello`. Bumped on any change of layout or
/// meaning; peers with different versions refuse to open a session.
pub const PROTOCOL_VERSION: u16 = 1;

/// Sequence number the central uses for the `AllOff` it sends on its own when
/// the host went silent; the host never uses it (see [`next_host_seq`]).
pub const CENTRAL_SEQ: u16 = 0xFFFF;

/// Period of the robot's own `Heartbeat`, ms.
pub const ROBOT_HEARTBEAT_MS: u32 = 250;

/// Recommended period of the host's `Heartbeat`, ms (a fifth of the default
/// host watchdog).
pub const HOST_HEARTBEAT_MS: u32 = 200;

/// Most host-to-robot commands a host may have outstanding (sent, `Ack` not
/// yet seen) through a central: the bridge queues 8 host frames and 16 robot
/// frames and the robot buffers 1024 bytes of replies, which hold the replies
/// to 4 commands of any kind with room for the robot's own frames
/// (docs/protocol.md, "Flow control"). Beyond it frames may be dropped,
/// each counted where it was dropped.
pub const MAX_OUTSTANDING: usize = 4;
