//! `OnboardLink`: bytes in, bytes out around an [`Onboard`]: decodes host frames
//! (from a byte stream or from BLE chunks), hands them to the state machine, and
//! encodes its replies with the robot's own sequence numbers.
//!
//! This module owns the robot's decoder, chunk receiver and transmit sequence
//! number; it must not decide anything about SMAs (that is `Onboard`'s job) and
//! must not touch hardware.

use crate::onboard::Onboard;
use brittlestar_protocol::{
    encode, ChunkRx, DecodeStats, Decoder, Frame, Limits, Mask, Message, RobotMsg, MAX_FRAME_LEN,
};

/// Robot messages one handling can produce: an Ack, up to nine `Trip`s
/// (three time rules before the command, three of its own, three its limits
/// fire) and two reports (`Hello` + `Limits`, or `Status`); a tick produces
/// fewer (three trips and a `Heartbeat`).
const MAX_REPLIES: usize = 12;

/// The most bytes [`OnboardLink::receive`] sends to `out` for input holding at
/// most one frame delimiter, including the [`OnboardLink::tick`] it runs
/// first (and the most one `tick` sends alone). A transmit path that keeps
/// this much room before handing the link each frame never has to drop a
/// reply: the simulator does that (`src/sim/device.rs`).
pub const MAX_REPLY_BYTES: usize = 2 * MAX_REPLIES * MAX_FRAME_LEN;

/// An [`Onboard`] behind the wire protocol. `out` callbacks receive one complete
/// encoded frame (delimiter included) per call, ready for the serial line, a pty,
/// or a [`brittlestar_protocol::ChunkTx`].
#[derive(Clone, Debug)]
pub struct OnboardLink {
    onboard: Onboard,
    decoder: Decoder,
    chunks: ChunkRx,
    tx_seq: u16,
    /// Valid frames that were not host-to-robot commands (ignored).
    ignored: u32,
}

impl OnboardLink {
    /// A link around `Onboard::new(ceiling)`.
    pub fn new(ceiling: Limits) -> OnboardLink {
        OnboardLink {
            onboard: Onboard::new(ceiling),
            decoder: Decoder::new(),
            chunks: ChunkRx::new(),
            tx_seq: 0,
            ignored: 0,
        }
    }

    /// The state machine.
    pub const fn onboard(&self) -> &Onboard {
        &self.onboard
    }

    /// The state machine, for `set_battery_mv` and the like.
    pub fn onboard_mut(&mut self) -> &mut Onboard {
        &mut self.onboard
    }

    /// The robot decoder's counters.
    pub const fn decode_stats(&self) -> &DecodeStats {
        self.decoder.stats()
    }

    /// Valid frames received that were not host commands (robot, central or
    /// host-to-central frames echoed into the robot's stream), ignored.
    pub const fn ignored(&self) -> u32 {
        self.ignored
    }

    /// What the MOSFET gates must be now (see [`Onboard::gates`]).
    pub fn gates(&self) -> Mask {
        self.onboard.gates()
    }

    /// Call when the BLE link (re)connects or drops: the partial frame is
    /// dropped and the next chunk starts a new chunk sequence.
    pub fn link_reset(&mut self) {
        self.chunks.reset();
        self.decoder.break_frame();
    }

    /// Feeds raw stream bytes (any chunking) that arrived at `now_ms`; every
    /// complete host frame is handled at once and its replies sent to `out`.
    /// Also advances the clock first, exactly like [`OnboardLink::tick`].
    pub fn receive(&mut self, now_ms: u64, bytes: &[u8], out: &mut impl FnMut(&[u8])) {
        self.tick(now_ms, out);
        for &b in bytes {
            if let Some(Ok(frame)) = self.decoder.push_byte(b) {
                self.dispatch(now_ms, &frame, out);
            }
        }
    }

    /// Feeds one BLE chunk (header byte + stream bytes) that arrived at `now_ms`.
    pub fn receive_chunk(&mut self, now_ms: u64, chunk: &[u8], out: &mut impl FnMut(&[u8])) {
        self.tick(now_ms, out);
        // An empty chunk (no header) is counted by the chunk receiver and ignored.
        if let Ok(c) = self.chunks.accept(chunk) {
            if c.restart {
                if c.start {
                    self.decoder.break_frame();
                } else {
                    self.decoder.resync();
                }
            }
            self.receive(now_ms, c.data, out);
        }
    }

    /// Advances the clock (see [`Onboard::tick`]).
    pub fn tick(&mut self, now_ms: u64, out: &mut impl FnMut(&[u8])) {
        self.sync_counters();
        let mut replies = Replies::new();
        self.onboard.tick(now_ms, &mut |m| replies.push(m));
        self.send(&replies, out);
    }

    fn sync_counters(&mut self) {
        let s = *self.decoder.stats();
        self.onboard.set_link_counters(s.frames, s.errors());
    }

    fn dispatch(&mut self, now_ms: u64, frame: &Frame, out: &mut impl FnMut(&[u8])) {
        let Message::Host(msg) = &frame.msg else {
            self.ignored = self.ignored.wrapping_add(1);
            return;
        };
        self.sync_counters();
        let mut replies = Replies::new();
        self.onboard
            .handle(now_ms, frame.seq, msg, &mut |m| replies.push(m));
        self.send(&replies, out);
    }

    fn send(&mut self, replies: &Replies, out: &mut impl FnMut(&[u8])) {
        for m in replies.iter() {
            let frame = Frame::robot(self.tx_seq, *m);
            self.tx_seq = self.tx_seq.wrapping_add(1);
            let mut buf = [0u8; MAX_FRAME_LEN];
            // Every message fits MAX_FRAME_LEN (tested for every kind).
            if let Ok(bytes) = encode(&frame, &mut buf) {
                out(bytes);
            }
        }
    }
}

/// The replies to one command or tick (see [`MAX_REPLIES`]).
struct Replies {
    msgs: [Option<RobotMsg>; MAX_REPLIES],
    len: usize,
}

impl Replies {
    fn new() -> Replies {
        Replies {
            msgs: [None; MAX_REPLIES],
            len: 0,
        }
    }
    fn push(&mut self, m: RobotMsg) {
        if let Some(slot) = self.msgs.get_mut(self.len) {
            *slot = Some(m);
            self.len += 1;
        }
    }
    fn iter(&self) -> impl Iterator<Item = &RobotMsg> {
        self.msgs[..self.len].iter().flatten()
    }
}
