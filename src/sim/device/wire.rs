//! The byte stream between host and simulated robot, as the device sees it: each
//! direction's impairment (latency, seeded drops and corruption, [`LinkConfig`]) and
//! the robot's transmit FIFO that drops only whole frames it sends on its own. Both
//! sans-IO, advanced by the caller's clock; they must not touch the physics.

use super::*;

/// Counters of one impaired direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImpairStats {
    pub bytes_in: u64,
    pub dropped: u64,
    pub corrupted: u64,
}

/// One direction of the link: latency and seeded byte loss/corruption.
#[derive(Debug, Clone)]
pub(super) struct Impaired {
    pub(super) cfg: LinkConfig,
    pub(super) rng: ChaCha8Rng,
    pub(super) queue: VecDeque<(u64, u8)>,
    pub(super) stats: ImpairStats,
}

impl Impaired {
    pub(super) fn new(cfg: LinkConfig, stream: u64) -> Self {
        Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ (stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))),
            queue: VecDeque::new(),
            stats: ImpairStats::default(),
        }
    }

    pub(super) fn push(&mut self, now_ms: u64, bytes: &[u8]) {
        let due = now_ms + self.cfg.latency_ms as u64;
        for &b in bytes {
            self.stats.bytes_in += 1;
            if self.cfg.drop_fraction > 0.0 && self.rng.random::<f64>() < self.cfg.drop_fraction {
                self.stats.dropped += 1;
                continue;
            }
            let mut b = b;
            if self.cfg.corrupt_fraction > 0.0
                && self.rng.random::<f64>() < self.cfg.corrupt_fraction
            {
                b ^= 1 << self.rng.random_range(0..8u32);
                self.stats.corrupted += 1;
            }
            self.queue.push_back((due, b));
        }
    }

    /// Pops the due bytes up to and including the first frame delimiter (all
    /// due bytes if none is due): at most one frame's end per call.
    pub(super) fn pop_due_frame(&mut self, now_ms: u64, out: &mut Vec<u8>) -> usize {
        let mut n = 0;
        while let Some(&(due, b)) = self.queue.front() {
            if due > now_ms {
                break;
            }
            out.push(b);
            self.queue.pop_front();
            n += 1;
            if b == 0 {
                break;
            }
        }
        n
    }

    pub(super) fn pop_due(&mut self, now_ms: u64, out: &mut Vec<u8>) {
        while let Some(&(due, b)) = self.queue.front() {
            if due > now_ms {
                break;
            }
            out.push(b);
            self.queue.pop_front();
        }
    }
}

/// The robot's transmit FIFO toward the host, in bytes.
///
/// What the reader has not taken yet waits here. The device hands the onboard
/// logic a host frame only while the FIFO (with the replies still on their
/// way to it) has room for the most one frame can produce
/// ([`brittlestar_onboard::MAX_REPLY_BYTES`]); otherwise the frame waits in the
/// receive buffer, and once that is full the device stops reading, so the
/// host's writes wait in the pty: flow control, as on a UART with RTS/CTS or
/// USB CDC, and no reply is ever dropped because the host reads slowly. A
/// frame the robot sends on its own (`Heartbeat`, a timer's `Trip`) that
/// finds the FIFO full (a host that never reads) is dropped whole and counted
/// ([`TxStats::frames_dropped`]), never part of one.
pub const TX_QUEUE_BYTES: usize = 32 * 1024;

/// The robot's receive buffer: host bytes read from the transport but not yet
/// handed to the onboard logic (see [`TX_QUEUE_BYTES`]). At most this many are
/// read ahead; the rest stay in the pty until the host's replies are taken.
pub const RX_BUFFER_BYTES: usize = 4096;

/// Counters of the robot's transmit path ([`SimDevice::tx_stats`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TxStats {
    /// Reply frames taken into the FIFO.
    pub frames_queued: u64,
    /// Robot frames dropped whole because the FIFO was full (only frames the
    /// robot sends on its own: replies wait for room, see [`TX_QUEUE_BYTES`]).
    pub frames_dropped: u64,
    /// Bytes the transport took.
    pub bytes_written: u64,
    /// Bytes waiting in the FIFO now.
    pub queued_bytes: u64,
}

/// The transmit FIFO (sans-IO): frames in (split at their 0x00 delimiter),
/// bytes out to whatever the transport takes; a frame that does not fit is
/// dropped whole, so the host never sees a cut frame from back-pressure.
#[derive(Debug)]
pub(super) struct TxQueue {
    pub(super) fifo: VecDeque<u8>,
    pub(super) cap: usize,
    /// Bytes of a frame whose delimiter has not been produced yet.
    pub(super) partial: Vec<u8>,
    pub(super) stats: TxStats,
}

impl TxQueue {
    pub(super) fn new(cap: usize) -> Self {
        Self {
            fifo: VecDeque::new(),
            cap,
            partial: Vec::new(),
            stats: TxStats::default(),
        }
    }

    /// Queues the bytes of whole frames (a frame ends with its 0x00).
    pub(super) fn push(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.partial.push(b);
            if b == 0 || self.partial.len() > self.cap {
                if self.fifo.len() + self.partial.len() <= self.cap {
                    self.fifo.extend(self.partial.iter().copied());
                    self.stats.frames_queued += 1;
                } else {
                    self.stats.frames_dropped += 1;
                }
                self.partial.clear();
            }
        }
        self.stats.queued_bytes = self.fifo.len() as u64;
    }

    pub(super) fn is_empty(&self) -> bool {
        self.fifo.is_empty()
    }

    /// Bytes the FIFO can still take.
    pub(super) fn room(&self) -> usize {
        self.cap
            .saturating_sub(self.fifo.len() + self.partial.len())
    }

    /// Hands the FIFO's bytes to `write` (which returns how many it took, 0
    /// when it takes nothing now) until it is empty or `write` stops taking.
    pub(super) fn drain_into(
        &mut self,
        mut write: impl FnMut(&[u8]) -> io::Result<usize>,
    ) -> io::Result<()> {
        let result = loop {
            let (front, _) = self.fifo.as_slices();
            if front.is_empty() {
                break Ok(());
            }
            match write(front) {
                Ok(0) => break Ok(()),
                Ok(n) => {
                    let n = n.min(front.len());
                    self.fifo.drain(..n);
                    self.stats.bytes_written += n as u64;
                }
                Err(e) => break Err(e),
            }
        };
        self.stats.queued_bytes = self.fifo.len() as u64;
        result
    }
}
