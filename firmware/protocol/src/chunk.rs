//! BLE chunking: the COBS byte stream cut into ATT-payload-sized chunks, each
//! with a one-byte header, and joined again on the other side.
//!
//! This module owns the chunk header (a 6-bit rolling counter, a SYNC and a
//! START flag) and gap detection; it must not buffer frames or know messages.
//! Frames are self-delimiting (COBS + 0x00), so a chunk may carry the end of one
//! frame and the start of the next; the receiver feeds chunk data straight into
//! its [`Decoder`]. A gap in the counter drops the frame in progress before it
//! can fail its CRC: if the chunk after the gap has START, decoding restarts at
//! its first byte ([`Decoder::break_frame`]), otherwise at the next delimiter
//! ([`Decoder::resync`]).
//!
//! Header byte: bit 7 `SYNC` (first chunk since the link came up: the receiver
//! adopts its counter without reporting a gap), bit 6 `START` (the chunk's first
//! data byte begins a frame), bits 5..0 the counter, plus one per chunk modulo 64.
//! A sender starts every connection at a frame boundary.

use crate::codec::{Decoded, Decoder};

/// Smallest ATT payload: the BLE 4.0 default MTU of 23 minus 3.
pub const MIN_ATT_PAYLOAD: usize = 20;
/// Largest ATT payload with data length extension (MTU 247 minus 3).
pub const MAX_ATT_PAYLOAD: usize = 244;
/// Header bytes per chunk.
pub const CHUNK_HEADER_LEN: usize = 1;
/// Header flag: first chunk since the link came up.
pub const CHUNK_SYNC: u8 = 0x80;
/// Header flag: the first data byte begins a frame.
pub const CHUNK_START: u8 = 0x40;
/// Header bits of the counter.
pub const CHUNK_COUNTER: u8 = 0x3F;

/// Clamps an ATT payload size into `MIN_ATT_PAYLOAD..=MAX_ATT_PAYLOAD`.
pub const fn clamp_att_payload(att_payload: usize) -> usize {
    if att_payload < MIN_ATT_PAYLOAD {
        MIN_ATT_PAYLOAD
    } else if att_payload > MAX_ATT_PAYLOAD {
        MAX_ATT_PAYLOAD
    } else {
        att_payload
    }
}

/// The sending side: numbers chunks.
#[derive(Clone, Debug)]
pub struct ChunkTx {
    counter: u8,
    sync: bool,
    /// The last byte sent was a delimiter (or nothing was sent yet).
    at_boundary: bool,
}

impl Default for ChunkTx {
    fn default() -> Self {
        ChunkTx::new()
    }
}

impl ChunkTx {
    /// A sender whose first chunk carries SYNC.
    pub const fn new() -> ChunkTx {
        ChunkTx {
            counter: 0,
            sync: true,
            at_boundary: true,
        }
    }

    /// Call when the link (re)connects: the next chunk carries SYNC; the caller
    /// must then start at a frame boundary (flush its partly sent frame).
    pub fn reset(&mut self) {
        *self = ChunkTx::new();
    }

    /// The header for the next chunk (advances the counter); `start`: its first
    /// data byte begins a frame.
    pub fn next_header(&mut self, start: bool) -> u8 {
        let h = (self.counter & CHUNK_COUNTER)
            | if self.sync { CHUNK_SYNC } else { 0 }
            | if start { CHUNK_START } else { 0 };
        self.sync = false;
        self.counter = (self.counter + 1) & CHUNK_COUNTER;
        h
    }

    /// Writes one chunk holding a header and as many bytes of `data` as fit in
    /// `att_payload` (clamped to 20..=244) and in `out`. Returns
    /// `(bytes of data consumed, chunk length)`; `(0, 0)` if `data` is empty or
    /// `out` cannot hold a header and one byte.
    pub fn write_chunk(
        &mut self,
        data: &[u8],
        att_payload: usize,
        out: &mut [u8],
    ) -> (usize, usize) {
        let room = clamp_att_payload(att_payload).min(out.len());
        if data.is_empty() || room <= CHUNK_HEADER_LEN {
            return (0, 0);
        }
        let n = data.len().min(room - CHUNK_HEADER_LEN);
        out[0] = self.next_header(self.at_boundary);
        out[CHUNK_HEADER_LEN..CHUNK_HEADER_LEN + n].copy_from_slice(&data[..n]);
        self.at_boundary = data[n - 1] == crate::codec::DELIMITER;
        (n, n + CHUNK_HEADER_LEN)
    }
}

/// What [`ChunkRx::accept`] found in a chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkData<'a> {
    /// The stream bytes it carries.
    pub data: &'a [u8],
    /// Chunks were lost before this one, or it starts a new link: drop any
    /// partial frame before feeding `data`.
    pub restart: bool,
    /// The first byte of `data` begins a frame.
    pub start: bool,
}

/// A chunk that cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChunkError {
    /// Zero bytes (not even a header).
    Empty,
}

/// The receiving side: checks the counter.
#[derive(Clone, Debug, Default)]
pub struct ChunkRx {
    expected: Option<u8>,
    chunks: u32,
    gaps: u32,
    bad: u32,
}

impl ChunkRx {
    /// A receiver expecting a SYNC chunk (or adopting whatever comes first).
    pub const fn new() -> ChunkRx {
        ChunkRx {
            expected: None,
            chunks: 0,
            gaps: 0,
            bad: 0,
        }
    }

    /// Call when the link drops: the next chunk starts afresh.
    pub fn reset(&mut self) {
        self.expected = None;
    }

    /// Chunks accepted.
    pub const fn chunks(&self) -> u32 {
        self.chunks
    }
    /// Counter gaps seen (each means one or more lost chunks).
    pub const fn gaps(&self) -> u32 {
        self.gaps
    }
    /// Chunks rejected (empty).
    pub const fn bad(&self) -> u32 {
        self.bad
    }

    /// Checks one chunk's header.
    pub fn accept<'a>(&mut self, chunk: &'a [u8]) -> Result<ChunkData<'a>, ChunkError> {
        let Some((&h, data)) = chunk.split_first() else {
            self.bad = self.bad.wrapping_add(1);
            return Err(ChunkError::Empty);
        };
        let counter = h & CHUNK_COUNTER;
        let restart = if h & CHUNK_SYNC != 0 {
            true
        } else {
            match self.expected {
                Some(e) if e == counter => false,
                Some(_) => {
                    self.gaps = self.gaps.wrapping_add(1);
                    true
                }
                None => true,
            }
        };
        self.expected = Some((counter + 1) & CHUNK_COUNTER);
        self.chunks = self.chunks.wrapping_add(1);
        Ok(ChunkData {
            data,
            restart,
            start: h & CHUNK_START != 0,
        })
    }

    /// Checks `chunk` and feeds its data to `decoder`: after a gap or on SYNC
    /// the partial frame is dropped first, and decoding restarts at the chunk's
    /// first byte (START) or at the next delimiter. Drive the returned iterator
    /// to the end.
    pub fn feed<'d, 'b>(&mut self, chunk: &'b [u8], decoder: &'d mut Decoder) -> Decoded<'d, 'b> {
        match self.accept(chunk) {
            Ok(c) => {
                if c.restart {
                    if c.start {
                        decoder.break_frame();
                    } else {
                        decoder.resync();
                    }
                }
                decoder.push(c.data)
            }
            Err(ChunkError::Empty) => decoder.push(&[]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_sync_and_gaps() {
        let mut tx = ChunkTx::new();
        let mut rx = ChunkRx::new();
        let data: Vec<u8> = (1..=100).collect();
        let mut out = [0u8; 64];
        let mut sent = 0;
        let mut got = Vec::new();
        let mut restarts = 0;
        while sent < data.len() {
            let (n, len) = tx.write_chunk(&data[sent..], 20, &mut out);
            assert!(len <= 20 && n == len - 1);
            sent += n;
            let c = rx.accept(&out[..len]).unwrap();
            restarts += c.restart as u32;
            got.extend_from_slice(c.data);
        }
        assert_eq!(got, data);
        assert_eq!(restarts, 1, "only the SYNC chunk restarts");
        assert_eq!(rx.gaps(), 0);
        // Lose one chunk: the next one reports a restart.
        let _lost = tx.write_chunk(&[1, 2, 3], 20, &mut out);
        let (_, len) = tx.write_chunk(&[4, 5], 20, &mut out);
        assert!(rx.accept(&out[..len]).unwrap().restart);
        assert_eq!(rx.gaps(), 1);
        assert_eq!(rx.accept(&[]), Err(ChunkError::Empty));
        assert_eq!(rx.bad(), 1);
    }

    #[test]
    fn counter_wraps_at_64() {
        let mut tx = ChunkTx::new();
        let mut rx = ChunkRx::new();
        let mut out = [0u8; 20];
        for _ in 0..200 {
            let (_, len) = tx.write_chunk(&[7], 244, &mut out);
            rx.accept(&out[..len]).unwrap();
        }
        assert_eq!(rx.gaps(), 0);
        assert_eq!(rx.chunks(), 200);
    }

    #[test]
    fn att_payload_is_clamped() {
        let mut tx = ChunkTx::new();
        let mut out = [0u8; 300];
        let data = [9u8; 300];
        assert_eq!(tx.write_chunk(&data, 5, &mut out), (19, 20));
        assert_eq!(tx.write_chunk(&data, 1000, &mut out), (243, 244));
        assert_eq!(tx.write_chunk(&[], 100, &mut out), (0, 0));
        assert_eq!(tx.write_chunk(&data, 100, &mut out[..1]), (0, 0));
    }

    #[test]
    fn reset_starts_a_new_link_with_sync_and_counter_zero() {
        let mut tx = ChunkTx::new();
        assert_eq!(tx.next_header(true), CHUNK_SYNC | CHUNK_START);
        assert_eq!(tx.next_header(false), 1);
        assert_eq!(tx.next_header(false), 2);
        tx.reset();
        assert_eq!(tx.next_header(false), CHUNK_SYNC);
        assert_eq!(tx.next_header(false), 1);
        // Mid-frame (no delimiter sent last), then a reset: the next chunk starts
        // a frame.
        let mut out = [0u8; 20];
        tx.write_chunk(&[5, 6], 20, &mut out);
        tx.write_chunk(&[8], 20, &mut out);
        assert_eq!(out[0] & CHUNK_START, 0);
        tx.reset();
        tx.write_chunk(&[7], 20, &mut out);
        assert_eq!(out[0], CHUNK_SYNC | CHUNK_START);
    }

    #[test]
    fn rx_reset_adopts_the_next_counter_without_a_gap() {
        let mut rx = ChunkRx::new();
        assert!(rx.accept(&[CHUNK_SYNC | 5, 1]).unwrap().restart);
        assert!(!rx.accept(&[6, 2]).unwrap().restart);
        // The link dropped: whatever counter comes next starts afresh (a restart),
        // and it is not a lost chunk.
        rx.reset();
        assert!(rx.accept(&[40, 3]).unwrap().restart);
        assert_eq!(rx.gaps(), 0);
        assert!(!rx.accept(&[41, 4]).unwrap().restart);
        // Without a reset the same jump is a gap.
        assert!(rx.accept(&[10, 5]).unwrap().restart);
        assert_eq!(rx.gaps(), 1);
        assert_eq!(rx.chunks(), 5);
        assert_eq!(rx.bad(), 0);
        assert_eq!(rx.accept(&[]), Err(ChunkError::Empty));
        assert_eq!(rx.accept(&[]), Err(ChunkError::Empty));
        assert_eq!((rx.bad(), rx.chunks()), (2, 5));
    }
}
