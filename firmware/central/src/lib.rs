//! The central bridge's logic: the USB-serial byte stream on one side, BLE packets
//! on the other; chunking to the MTU, bounded queues, and link-loss behaviour.
//!
//! This crate owns the bridge's rules; it must not touch hardware or read a clock.
//!
//! # What it does
//!
//! * **Host to robot.** Bytes from USB serial are decoded ([`Decoder`]); valid
//!   host-to-robot frames are queued (at most [`TO_ROBOT_QUEUE`] frames) and
//!   cut into BLE chunks of the connection's ATT payload (20..=244 bytes, one
//!   header byte each, see [`brittlestar_protocol::chunk`]). Corrupt frames
//!   never reach the radio. Host-to-central frames ([`CentralCmd`]) are answered
//!   here.
//! * **Robot to host.** BLE chunks are checked (counter gaps drop the frame in
//!   progress), decoded, and valid robot frames queued for USB (at most
//!   [`TO_HOST_QUEUE`] frames, oldest dropped first and counted).
//! * **ALL-OFF wins.** A host `AllOff` jumps the queue and removes the queued
//!   `Actuate`s it overrides.
//! * **BLE lost**: the host gets `CentralMsg::Link { up: false }`; queued
//!   host-to-robot frames are dropped (a stale command is never delivered on a
//!   later connection) and counted. A new connection is announced with
//!   `Link { up: true, att_payload }`.
//! * **Host silent** for `host_silence_ms` (no valid frame of any kind from the
//!   serial side) while the link is up: the central sends `AllOff` to the robot
//!   itself (sequence number [`CENTRAL_SEQ`]) and tells the host
//!   `CentralMsg::HostSilent`, once per silence and once per connection. The
//!   robot's own watchdog (1 s by default) stays the last line; the central's
//!   750 ms default acts first.
//!
//! # Driving it
//!
//! Same clock-passed-in style as the onboard crate: the image calls
//! [`Central::serial_rx`] with USB bytes, [`Central::ble_rx`] with each BLE
//! notification, [`Central::ble_connected`]/[`Central::ble_disconnected`] on
//! link events, [`Central::tick`] every few ms, and drains
//! [`Central::poll_ble`] (write each chunk to the robot) and
//! [`Central::poll_serial`] (write each frame to USB).
#![cfg_attr(not(test), no_std)]
#![warn(missing_docs)]

#[cfg(any(feature = "selftest", test))]
pub mod selftest;

use brittlestar_protocol::chunk::{clamp_att_payload, CHUNK_HEADER_LEN};
use brittlestar_protocol::{
    encode, CentralCmd, CentralMsg, CentralStatus, ChunkRx, ChunkTx, DecodeStats, Decoder, Frame,
    HostMsg, Message, CENTRAL_SEQ, MAX_ATT_PAYLOAD, MAX_FRAME_LEN, PROTOCOL_VERSION,
};
use heapless::{Deque, Vec};

/// Host-to-robot frames queued while BLE drains them.
pub const TO_ROBOT_QUEUE: usize = 8;
/// Robot-to-host frames (and the central's own) queued for USB.
pub const TO_HOST_QUEUE: usize = 16;
/// Default host silence before the central sends `AllOff` itself, ms.
pub const DEFAULT_HOST_SILENCE_MS: u32 = 750;

/// The central's settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CentralConfig {
    /// No valid frame from the host for this long (link up): send `AllOff`.
    pub host_silence_ms: u32,
}

impl Default for CentralConfig {
    fn default() -> Self {
        CentralConfig {
            host_silence_ms: DEFAULT_HOST_SILENCE_MS,
        }
    }
}

/// One encoded frame.
type FrameBuf = Vec<u8, MAX_FRAME_LEN>;

#[derive(Clone, Debug)]
struct Queued {
    bytes: FrameBuf,
    /// An `Actuate` (an `AllOff` queued later overrides it).
    actuate: bool,
}

/// The bridge. See the crate docs.
#[derive(Debug)]
pub struct Central {
    config: CentralConfig,
    now_ms: u64,
    serial: Decoder,
    ble: Decoder,
    chunk_rx: ChunkRx,
    chunk_tx: ChunkTx,
    to_robot: Deque<Queued, TO_ROBOT_QUEUE>,
    /// Bytes of the front `to_robot` frame already sent in chunks.
    sent_of_front: usize,
    to_host: Deque<FrameBuf, TO_HOST_QUEUE>,
    /// ATT payload of the BLE link, when up.
    link: Option<u16>,
    last_host_ms: u64,
    silence_reported: bool,
    tx_seq: u16,
    status: CentralStatus,
}

fn encode_buf(frame: &Frame) -> Option<FrameBuf> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let bytes = encode(frame, &mut buf).ok()?;
    Vec::from_slice(bytes).ok()
}

impl Central {
    /// A bridge at boot (time 0): link down, its `Hello` queued for the host.
    pub fn new(config: CentralConfig) -> Central {
        let mut c = Central {
            config,
            now_ms: 0,
            serial: Decoder::new(),
            ble: Decoder::new(),
            chunk_rx: ChunkRx::new(),
            chunk_tx: ChunkTx::new(),
            to_robot: Deque::new(),
            sent_of_front: 0,
            to_host: Deque::new(),
            link: None,
            last_host_ms: 0,
            silence_reported: false,
            tx_seq: 0,
            status: CentralStatus::default(),
        };
        c.say_hello();
        c
    }

    /// Whether the BLE link is up.
    pub const fn link_up(&self) -> bool {
        self.link.is_some()
    }

    /// The serial-side decoder's counters.
    pub const fn serial_stats(&self) -> &DecodeStats {
        self.serial.stats()
    }

    /// The BLE-side decoder's counters.
    pub const fn ble_stats(&self) -> &DecodeStats {
        self.ble.stats()
    }

    /// Frames waiting for BLE.
    pub fn to_robot_len(&self) -> usize {
        self.to_robot.len()
    }

    /// Frames waiting for USB.
    pub fn to_host_len(&self) -> usize {
        self.to_host.len()
    }

    /// The central's state and counters.
    pub fn status(&self) -> CentralStatus {
        let s = self.serial.stats();
        let b = self.ble.stats();
        CentralStatus {
            uptime_ms: self.now_ms as u32,
            link_up: self.link.is_some(),
            att_payload: self.link.unwrap_or(0),
            serial_rx_frames: s.frames,
            serial_rx_errors: s.errors(),
            ble_rx_frames: b.frames,
            ble_rx_errors: b.errors(),
            ble_rx_chunks: self.chunk_rx.chunks(),
            ble_rx_gaps: self.chunk_rx.gaps(),
            ..self.status
        }
    }

    fn clock(&mut self, now_ms: u64) {
        self.now_ms = self.now_ms.max(now_ms);
    }

    fn queue_for_host(&mut self, bytes: FrameBuf) {
        if self.to_host.is_full() {
            self.to_host.pop_front();
            self.status.to_host_dropped = self.status.to_host_dropped.wrapping_add(1);
        }
        // Cannot fail: a slot was freed above if needed.
        let _ = self.to_host.push_back(bytes);
    }

    fn say(&mut self, msg: CentralMsg) {
        let frame = Frame::central(self.tx_seq, msg);
        self.tx_seq = self.tx_seq.wrapping_add(1);
        if let Some(bytes) = encode_buf(&frame) {
            self.queue_for_host(bytes);
        }
    }

    fn say_hello(&mut self) {
        self.say(CentralMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
            uptime_ms: self.now_ms as u32,
        });
    }

    fn say_link(&mut self) {
        self.say(CentralMsg::Link {
            up: self.link.is_some(),
            att_payload: self.link.unwrap_or(0),
        });
    }

    fn drop_to_robot(&mut self, n: usize) {
        self.status.to_robot_dropped = self.status.to_robot_dropped.wrapping_add(n as u32);
    }

    /// Queues a host-to-robot frame; `AllOff` goes first and removes the queued
    /// `Actuate`s (never the frame whose chunks are partly sent).
    fn queue_for_robot(&mut self, frame: &Frame) {
        if self.link.is_none() {
            self.drop_to_robot(1);
            return;
        }
        let Some(bytes) = encode_buf(frame) else {
            return;
        };
        let (all_off, actuate) = match frame.msg {
            Message::Host(HostMsg::AllOff) => (true, false),
            Message::Host(HostMsg::Actuate { .. }) => (false, true),
            _ => (false, false),
        };
        let item = Queued { bytes, actuate };
        // The front frame stays put while it is half sent.
        let pinned = if self.sent_of_front > 0 {
            self.to_robot.pop_front()
        } else {
            None
        };
        if all_off {
            let before = self.to_robot.len();
            self.to_robot.retain(|q| !q.actuate);
            let removed = before - self.to_robot.len();
            self.drop_to_robot(removed);
            if self.to_robot.len() + usize::from(pinned.is_some()) >= TO_ROBOT_QUEUE {
                // Still full of non-actuation frames: the newest gives way.
                self.to_robot.pop_back();
                self.drop_to_robot(1);
            }
            let _ = self.to_robot.push_front(item);
        } else {
            if self.to_robot.len() + usize::from(pinned.is_some()) >= TO_ROBOT_QUEUE {
                // Latest wins: drop the oldest frame not yet started.
                self.to_robot.pop_front();
                self.drop_to_robot(1);
            }
            let _ = self.to_robot.push_back(item);
        }
        if let Some(p) = pinned {
            let _ = self.to_robot.push_front(p);
        }
    }

    /// Bytes that arrived from the host on USB serial at `now_ms`.
    pub fn serial_rx(&mut self, now_ms: u64, bytes: &[u8]) {
        self.clock(now_ms);
        for &b in bytes {
            let Some(Ok(frame)) = self.serial.push_byte(b) else {
                continue;
            };
            match frame.msg {
                Message::Host(_) => {
                    self.host_alive();
                    self.queue_for_robot(&frame);
                }
                Message::ToCentral(cmd) => {
                    self.host_alive();
                    match cmd {
                        CentralCmd::Hello { .. } => {
                            self.say_hello();
                            self.say_link();
                        }
                        CentralCmd::GetStatus => {
                            let s = self.status();
                            self.say(CentralMsg::Status(s));
                        }
                    }
                }
                // Robot or central frames on the host side: an echo, ignored.
                Message::Robot(_) | Message::Central(_) => {}
            }
        }
    }

    fn host_alive(&mut self) {
        self.last_host_ms = self.now_ms;
        self.silence_reported = false;
    }

    /// One BLE notification (a chunk) from the robot at `now_ms`.
    pub fn ble_rx(&mut self, now_ms: u64, chunk: &[u8]) {
        self.clock(now_ms);
        // An empty notification (no header) is counted by the chunk receiver.
        let Ok(c) = self.chunk_rx.accept(chunk) else {
            return;
        };
        if c.restart {
            if c.start {
                self.ble.break_frame();
            } else {
                self.ble.resync();
            }
        }
        for &b in c.data {
            if let Some(Ok(f)) = self.ble.push_byte(b) {
                // Only robot frames travel to the host.
                if matches!(f.msg, Message::Robot(_)) {
                    self.forward_to_host(&f);
                }
            }
        }
    }

    fn forward_to_host(&mut self, frame: &Frame) {
        if let Some(bytes) = encode_buf(frame) {
            self.queue_for_host(bytes);
        }
    }

    /// The BLE link to the robot came up with this ATT payload size (MTU - 3;
    /// clamped to 20..=244).
    pub fn ble_connected(&mut self, now_ms: u64, att_payload: u16) {
        self.clock(now_ms);
        let att = clamp_att_payload(usize::from(att_payload)) as u16;
        self.reset_link_state();
        self.link = Some(att);
        // A silent host gets its AllOff on this connection too.
        self.silence_reported = false;
        self.say_link();
    }

    /// The BLE link to the robot went down (reported to the host once; a
    /// repeated call changes nothing).
    pub fn ble_disconnected(&mut self, now_ms: u64) {
        self.clock(now_ms);
        let was_up = self.link.take().is_some();
        self.reset_link_state();
        if was_up {
            self.status.link_losses = self.status.link_losses.wrapping_add(1);
            self.say_link();
        }
    }

    fn reset_link_state(&mut self) {
        let stale = self.to_robot.len();
        self.drop_to_robot(stale);
        self.to_robot.clear();
        self.sent_of_front = 0;
        self.chunk_tx.reset();
        self.chunk_rx.reset();
        self.ble.break_frame();
    }

    /// Advances the clock: the host-silence rule.
    pub fn tick(&mut self, now_ms: u64) {
        self.clock(now_ms);
        let silent = self.now_ms.saturating_sub(self.last_host_ms);
        if self.link.is_some()
            && !self.silence_reported
            && silent >= u64::from(self.config.host_silence_ms)
        {
            self.silence_reported = true;
            self.status.host_silences = self.status.host_silences.wrapping_add(1);
            self.queue_for_robot(&Frame::host(CENTRAL_SEQ, HostMsg::AllOff));
            self.say(CentralMsg::HostSilent {
                silent_ms: silent.min(u64::from(u32::MAX)) as u32,
            });
        }
    }

    /// The next chunk to write to the robot (into `out`, at least the ATT
    /// payload long), or `None` when nothing is queued or the link is down.
    /// Several small frames share one chunk; a large one spans several.
    pub fn poll_ble(&mut self, out: &mut [u8]) -> Option<usize> {
        let att = usize::from(self.link?);
        let room = att.min(out.len()).min(MAX_ATT_PAYLOAD);
        if room <= CHUNK_HEADER_LEN || self.to_robot.is_empty() {
            return None;
        }
        let mut data = [0u8; MAX_ATT_PAYLOAD];
        let mut n = 0;
        while n < room - CHUNK_HEADER_LEN {
            let Some(front) = self.to_robot.front() else {
                break;
            };
            let rest = &front.bytes[self.sent_of_front..];
            let take = rest.len().min(room - CHUNK_HEADER_LEN - n);
            data[n..n + take].copy_from_slice(&rest[..take]);
            n += take;
            self.sent_of_front += take;
            if self.sent_of_front == front.bytes.len() {
                self.to_robot.pop_front();
                self.sent_of_front = 0;
            }
        }
        let (_, len) = self.chunk_tx.write_chunk(&data[..n], att, out);
        if len > 0 {
            self.status.ble_tx_chunks = self.status.ble_tx_chunks.wrapping_add(1);
            Some(len)
        } else {
            None
        }
    }

    /// The next frame to write to the host on USB (into `out`, at least
    /// [`MAX_FRAME_LEN`] long), or `None`. A too-short `out` leaves it queued.
    pub fn poll_serial(&mut self, out: &mut [u8]) -> Option<usize> {
        let len = self.to_host.front()?.len();
        let dst = out.get_mut(..len)?;
        let bytes = self.to_host.pop_front()?;
        dst.copy_from_slice(&bytes);
        Some(len)
    }
}
