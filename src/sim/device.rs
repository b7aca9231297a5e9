//! The simulated PATRICK as a device at the far end of a byte stream: the real
//! onboard logic (`brittlestar_onboard::OnboardLink`, the same state machine and
//! safety timers the robot runs) decodes the host's frames and sets the MOSFET
//! gates, and the physics ([`RobotSim`]) moves only by those gates, step by step.
//!
//! [`DeviceCore`] is the synchronous heart, advanced in simulated time (used by
//! the headless mode and by the threaded device). [`SimDevice`] runs it in real
//! time on a dedicated thread behind a pty pair (the daemon opens
//! [`SimDevice::serial_path`] as it would `/dev/ttyACM0`) or an in-memory duplex
//! (`tokio::io::DuplexStream`) for fast tests. Both directions can be impaired
//! ([`LinkConfig`]: latency, dropped and corrupted bytes, seeded).
//!
//! This module must not let the host reach the physics except through the bytes;
//! the snapshot channel is for the renderer, `true_pose` for ground-truth tools.

use std::collections::VecDeque;
use std::io;
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use brittlestar_onboard::{Onboard, OnboardLink};
use brittlestar_protocol::{DecodeStats, Limits, Mask, Status, TripReason, SMA_COUNT};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

use super::robot::RobotSim;
use super::scene::SceneSnapshot;
use super::{LinkConfig, SimConfig};
use crate::geometry::Pose2;
use crate::tank::TankConfig;

/// Why the simulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid simulator config: {0}")]
    Config(String),
    #[error("cannot create the pty pair: {0}")]
    Pty(#[source] io::Error),
    #[error("cannot start the device thread: {0}")]
    Thread(#[source] io::Error),
}

/// Counters of one impaired direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImpairStats {
    pub bytes_in: u64,
    pub dropped: u64,
    pub corrupted: u64,
}

/// One direction of the link: latency and seeded byte loss/corruption.
#[derive(Debug, Clone)]
struct Impaired {
    cfg: LinkConfig,
    rng: ChaCha8Rng,
    queue: VecDeque<(u64, u8)>,
    stats: ImpairStats,
}

impl Impaired {
    fn new(cfg: LinkConfig, stream: u64) -> Self {
        Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ (stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))),
            queue: VecDeque::new(),
            stats: ImpairStats::default(),
        }
    }

    fn push(&mut self, now_ms: u64, bytes: &[u8]) {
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
    fn pop_due_frame(&mut self, now_ms: u64, out: &mut Vec<u8>) -> usize {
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

    fn pop_due(&mut self, now_ms: u64, out: &mut Vec<u8>) {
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
struct TxQueue {
    fifo: VecDeque<u8>,
    cap: usize,
    /// Bytes of a frame whose delimiter has not been produced yet.
    partial: Vec<u8>,
    stats: TxStats,
}

impl TxQueue {
    fn new(cap: usize) -> Self {
        Self {
            fifo: VecDeque::new(),
            cap,
            partial: Vec::new(),
            stats: TxStats::default(),
        }
    }

    /// Queues the bytes of whole frames (a frame ends with its 0x00).
    fn push(&mut self, bytes: &[u8]) {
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

    fn is_empty(&self) -> bool {
        self.fifo.is_empty()
    }

    /// Bytes the FIFO can still take.
    fn room(&self) -> usize {
        self.cap
            .saturating_sub(self.fifo.len() + self.partial.len())
    }

    /// Hands the FIFO's bytes to `write` (which returns how many it took, 0
    /// when it takes nothing now) until it is empty or `write` stops taking.
    fn drain_into(&mut self, mut write: impl FnMut(&[u8]) -> io::Result<usize>) -> io::Result<()> {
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

/// The simulated robot (onboard logic + physics) in simulated time. `Clone`
/// gives an independent copy (same state, same random stream): a look-ahead.
#[derive(Clone)]
pub struct DeviceCore {
    link: OnboardLink,
    robot: RobotSim,
    now_ms: u64,
    step_ms: u32,
    to_robot: Impaired,
    to_host: Impaired,
    host_rx: Vec<u8>,
    scratch: Vec<u8>,
    /// Room left in the transmit path behind `host_rx` (`None`: unbounded,
    /// the headless mode): host frames wait while it cannot take one reply.
    tx_room: Option<usize>,
    /// Integral of the gate count over time (SMA-milliseconds), for tests.
    on_ms: u64,
    /// When recording: every change of the robot's state, frame by frame.
    changes: Option<Vec<Status>>,
    last_key: Option<StateKey>,
    changes_lost: u64,
}

/// What makes a change of the robot's state: gates, trips and their reasons,
/// session, host watchdog (not the counters, which every frame moves).
type StateKey = (u32, u32, [Option<TripReason>; SMA_COUNT], bool, bool);

fn state_key(s: &Status) -> StateKey {
    (
        s.on.bits(),
        s.tripped.bits(),
        s.trip_reasons,
        s.session,
        s.host_silent,
    )
}

/// At most this many state changes wait to be taken ([`DeviceCore::take_changes`]).
const MAX_PENDING_CHANGES: usize = 10_000;

impl DeviceCore {
    /// A robot at the config's start pose, its variation and noise from `seed`,
    /// with the stock firmware limits ([`Limits::DEFAULT`]).
    pub fn new(cfg: &SimConfig, tank: &TankConfig, seed: u64) -> Result<Self, SimError> {
        cfg.validate().map_err(SimError::Config)?;
        let robot = RobotSim::new(cfg.robot.clone(), tank.floor(), cfg.start_pose(), seed);
        Ok(Self {
            link: OnboardLink::new(Limits::DEFAULT),
            robot,
            now_ms: 0,
            step_ms: cfg.step_ms,
            to_robot: Impaired::new(cfg.link, 1),
            to_host: Impaired::new(cfg.link, 2),
            host_rx: Vec::new(),
            scratch: Vec::new(),
            tx_room: None,
            on_ms: 0,
            changes: None,
            last_key: None,
            changes_lost: 0,
        })
    }

    /// Simulated time (ms since start).
    pub fn now_ms(&self) -> u64 {
        self.now_ms
    }

    pub fn step_ms(&self) -> u32 {
        self.step_ms
    }

    /// Bytes the host sent now; they reach the robot after the link's latency
    /// (minus what the link drops or corrupts).
    pub fn host_write(&mut self, bytes: &[u8]) {
        self.to_robot.push(self.now_ms, bytes);
    }

    /// Bytes that reached the host side so far (drained).
    pub fn host_read(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.host_rx)
    }

    /// Flow control toward the host: `Some(room)` is what the transmit path
    /// behind [`DeviceCore::host_read`] can still take; while it (less the
    /// replies not yet read) cannot take [`brittlestar_onboard::MAX_REPLY_BYTES`],
    /// host frames wait in the receive buffer instead of being answered.
    /// `None` (the default): unbounded.
    pub fn set_tx_room(&mut self, room: Option<usize>) {
        self.tx_room = room;
    }

    /// Host bytes written but not yet handed to the onboard logic (in flight
    /// on the impaired link, or waiting for transmit room).
    pub fn rx_backlog(&self) -> usize {
        self.to_robot.queue.len()
    }

    /// Whether the transmit path can take the replies to one more host frame.
    fn can_answer(&self, pending: usize) -> bool {
        self.tx_room.is_none_or(|room| {
            let queued = self.to_host.queue.len() + self.host_rx.len() + pending;
            queued + brittlestar_onboard::MAX_REPLY_BYTES <= room
        })
    }

    /// Advances by whole physics steps until at least `dt_ms` have passed.
    pub fn advance(&mut self, dt_ms: u64) {
        let end = self.now_ms + dt_ms;
        while self.now_ms < end {
            self.step();
        }
    }

    /// Advances until `t_ms` (simulated).
    pub fn advance_to(&mut self, t_ms: u64) {
        while self.now_ms < t_ms {
            self.step();
        }
    }

    /// Starts (or stops) recording every change of the robot's own state
    /// (gates, trips and reasons, session, watchdog), checked after each
    /// received frame and each tick, so a change shorter than a physics step
    /// is still seen. Starting records the current state first.
    pub fn record_changes(&mut self, on: bool) {
        self.changes = on.then(Vec::new);
        self.last_key = None;
    }

    /// The state changes recorded since the last call (oldest first).
    pub fn take_changes(&mut self) -> Vec<Status> {
        self.changes
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
    }

    /// Changes not recorded because nobody took them (more than 10,000 waiting).
    pub fn changes_lost(&self) -> u64 {
        self.changes_lost
    }

    fn note_change(&mut self, now: u64) {
        let Some(changes) = self.changes.as_mut() else {
            return;
        };
        let status = self.link.onboard().status(now);
        let key = state_key(&status);
        if self.last_key != Some(key) {
            self.last_key = Some(key);
            if changes.len() < MAX_PENDING_CHANGES {
                changes.push(status);
            } else {
                self.changes_lost += 1;
            }
        }
    }

    /// One physics step: deliver due bytes to the onboard logic (frame by
    /// frame, while the transmit path has room for the replies), then tick its
    /// timers every millisecond of the step, as the robot's 1 ms control loop
    /// does, running the physics with the gates each millisecond held (a
    /// deadline inside the step splits it), so a lease of `L` ms holds its
    /// gate for exactly `L` ms whatever `step_ms` is (docs/protocol.md,
    /// "The clock").
    pub fn step(&mut self) {
        let now = self.now_ms;
        let mut replies: Vec<u8> = Vec::new();
        while self.can_answer(replies.len()) {
            self.scratch.clear();
            if self.to_robot.pop_due_frame(now, &mut self.scratch) == 0 {
                break;
            }
            self.link.receive(now, &self.scratch, &mut |frame: &[u8]| {
                replies.extend_from_slice(frame)
            });
            // The state after each frame, so a change shorter than a physics
            // step is still seen.
            self.note_change(now);
        }
        self.link
            .tick(now, &mut |frame: &[u8]| replies.extend_from_slice(frame));
        self.note_change(now);
        if !replies.is_empty() {
            self.to_host.push(now, &replies);
        }
        let step = self.step_ms as u64;
        let mut held = self.link.gates();
        let mut held_since = 0;
        for k in 1..step {
            replies.clear();
            self.link.tick(now + k, &mut |frame: &[u8]| {
                replies.extend_from_slice(frame)
            });
            self.note_change(now + k);
            if !replies.is_empty() {
                self.to_host.push(now + k, &replies);
            }
            let gates = self.link.gates();
            if gates != held {
                self.physics(k - held_since, held);
                held = gates;
                held_since = k;
            }
        }
        self.physics(step - held_since, held);
        self.now_ms += step;
        self.to_host.pop_due(self.now_ms, &mut self.host_rx);
    }

    /// Runs the physics for `ms` with `gates` on.
    fn physics(&mut self, ms: u64, gates: Mask) {
        self.on_ms += gates.count() as u64 * ms;
        self.robot.step(ms as f64 / 1000.0, gates.bits());
    }

    /// The MOSFET gates now.
    pub fn gates(&self) -> Mask {
        self.link.gates()
    }

    pub fn onboard(&self) -> &Onboard {
        self.link.onboard()
    }

    /// The robot decoder's counters (frames, and the corrupt ones it dropped).
    pub fn robot_decode_stats(&self) -> DecodeStats {
        *self.link.decode_stats()
    }

    /// Counters of the host-to-robot and robot-to-host impairments.
    pub fn impair_stats(&self) -> (ImpairStats, ImpairStats) {
        (self.to_robot.stats, self.to_host.stats)
    }

    /// SMA-milliseconds of gate-on time since start.
    pub fn gate_on_ms(&self) -> u64 {
        self.on_ms
    }

    pub fn robot(&self) -> &RobotSim {
        &self.robot
    }

    /// Ground-truth access for headless tools and tests (never the daemon).
    pub fn robot_mut(&mut self) -> &mut RobotSim {
        &mut self.robot
    }

    pub fn snapshot(&self) -> SceneSnapshot {
        self.robot.snapshot()
    }
}

/// The host end of a device's byte stream as the device thread sees it.
enum Transport {
    Pty { master: std::fs::File },
    Duplex(tokio::io::DuplexStream),
}

impl Transport {
    /// Reads what is available now, without blocking; `Ok(0)` when nothing is.
    fn read_now(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Transport::Pty { master } => {
                use std::io::Read;
                match master.read(buf) {
                    Ok(n) => Ok(n),
                    // EAGAIN: nothing there; EIO: no process has the slave open.
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(0),
                    Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => Ok(0),
                    Err(e) => Err(e),
                }
            }
            Transport::Duplex(s) => {
                let mut cx = Context::from_waker(Waker::noop());
                let mut rb = ReadBuf::new(buf);
                match std::pin::Pin::new(s).poll_read(&mut cx, &mut rb) {
                    Poll::Ready(Ok(())) if rb.filled().is_empty() => Err(io::Error::new(
                        io::ErrorKind::BrokenPipe,
                        "the host end of the duplex was dropped",
                    )),
                    Poll::Ready(Ok(())) => Ok(rb.filled().len()),
                    Poll::Ready(Err(e)) => Err(e),
                    Poll::Pending => Ok(0),
                }
            }
        }
    }

    /// Writes what the transport takes now, without blocking; `Ok(0)` when it
    /// takes nothing (full, or no reader on the pty): the caller keeps the rest.
    fn write_now(&mut self, bytes: &[u8]) -> io::Result<usize> {
        match self {
            Transport::Pty { master } => {
                use std::io::Write;
                match master.write(bytes) {
                    Ok(n) => Ok(n),
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(0),
                    Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => Ok(0),
                    Err(e) => Err(e),
                }
            }
            Transport::Duplex(s) => {
                let mut cx = Context::from_waker(Waker::noop());
                match std::pin::Pin::new(&mut *s).poll_write(&mut cx, bytes) {
                    Poll::Ready(Ok(n)) => Ok(n),
                    Poll::Pending => Ok(0),
                    Poll::Ready(Err(e)) => Err(e),
                }
            }
        }
    }
}

/// What the device thread shares with its handle.
struct Shared {
    snapshot: SceneSnapshot,
    decode: DecodeStats,
    impair: (ImpairStats, ImpairStats),
    gates: Mask,
    /// The onboard logic's own status report (what it would send as `Status`).
    status: brittlestar_protocol::Status,
    tx: TxStats,
    /// Where the robot's state changes go, once someone asked for them.
    events: Option<std::sync::mpsc::SyncSender<Status>>,
    /// State changes the receiver was too slow for.
    events_lost: u64,
    /// A placement asked for through [`SimControl::place`], applied by the
    /// device thread at its next step.
    place: Option<(Placement, tokio::sync::oneshot::Sender<Pose2>)>,
}

/// The simulated robot running in real time on its own thread. Dropping it (or
/// [`SimDevice::shutdown`]) stops the thread.
pub struct SimDevice {
    stop: Arc<AtomicBool>,
    unplugged: Arc<AtomicBool>,
    covered: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    shared: Arc<Mutex<Shared>>,
    snapshots: tokio::sync::watch::Receiver<SceneSnapshot>,
    serial_path: Option<PathBuf>,
    /// Keeps the pty slave open so the line settings stay raw and the master
    /// never sees a hang-up between daemon connections.
    _slave: Option<OwnedFd>,
}

impl SimDevice {
    /// Starts the device behind a pty pair. The daemon opens
    /// [`SimDevice::serial_path`] (e.g. with tokio-serial) as it would a USB port.
    pub fn spawn_pty(cfg: &SimConfig, tank: &TankConfig, seed: u64) -> Result<SimDevice, SimError> {
        let core = DeviceCore::new(cfg, tank, seed)?;
        let pty = nix::pty::openpty(None, None).map_err(|e| SimError::Pty(e.into()))?;
        // Raw line discipline both ways: the protocol is binary (0x00 delimiters).
        for fd in [pty.slave.as_fd(), pty.master.as_fd()] {
            let mut t = nix::sys::termios::tcgetattr(fd).map_err(|e| SimError::Pty(e.into()))?;
            nix::sys::termios::cfmakeraw(&mut t);
            nix::sys::termios::tcsetattr(fd, nix::sys::termios::SetArg::TCSANOW, &t)
                .map_err(|e| SimError::Pty(e.into()))?;
        }
        let path = nix::unistd::ttyname(pty.slave.as_fd()).map_err(|e| SimError::Pty(e.into()))?;
        let flags = nix::fcntl::fcntl(pty.master.as_fd(), nix::fcntl::FcntlArg::F_GETFL)
            .map_err(|e| SimError::Pty(e.into()))?;
        let flags = nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
        nix::fcntl::fcntl(pty.master.as_fd(), nix::fcntl::FcntlArg::F_SETFL(flags))
            .map_err(|e| SimError::Pty(e.into()))?;
        let master = std::fs::File::from(pty.master);
        tracing::info!(path = %path.display(), "simulated robot on a pty");
        let mut dev = Self::spawn(core, Transport::Pty { master })?;
        dev.serial_path = Some(path);
        dev._slave = Some(pty.slave);
        Ok(dev)
    }

    /// Starts the device behind an in-memory duplex; returns the host's end.
    pub fn spawn_duplex(
        cfg: &SimConfig,
        tank: &TankConfig,
        seed: u64,
    ) -> Result<(SimDevice, tokio::io::DuplexStream), SimError> {
        let core = DeviceCore::new(cfg, tank, seed)?;
        let (host, device) = tokio::io::duplex(64 * 1024);
        Ok((Self::spawn(core, Transport::Duplex(device))?, host))
    }

    fn spawn(core: DeviceCore, transport: Transport) -> Result<SimDevice, SimError> {
        let stop = Arc::new(AtomicBool::new(false));
        let unplugged = Arc::new(AtomicBool::new(false));
        let covered = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Mutex::new(Shared {
            snapshot: core.snapshot(),
            decode: core.robot_decode_stats(),
            impair: core.impair_stats(),
            gates: Mask::EMPTY,
            status: core.onboard().status(core.now_ms()),
            tx: TxStats::default(),
            events: None,
            events_lost: 0,
            place: None,
        }));
        let (tx, rx) = tokio::sync::watch::channel(core.snapshot());
        let thread = std::thread::Builder::new()
            .name("sim-device".into())
            .spawn({
                let stop = stop.clone();
                let faults = (unplugged.clone(), covered.clone());
                let shared = shared.clone();
                move || run_device(core, transport, stop, faults, shared, tx)
            })
            .map_err(SimError::Thread)?;
        Ok(SimDevice {
            stop,
            unplugged,
            covered,
            thread: Some(thread),
            shared,
            snapshots: rx,
            serial_path: None,
            _slave: None,
        })
    }

    /// A handle for fault tests: pull the robot's cable and plug it back.
    pub fn faults(&self) -> SimFaults {
        SimFaults {
            unplugged: self.unplugged.clone(),
            covered: self.covered.clone(),
            shared: self.shared.clone(),
        }
    }

    /// The simulator's control port: put the robot somewhere (experiments).
    pub fn control(&self) -> SimControl {
        SimControl {
            shared: self.shared.clone(),
        }
    }

    /// The pty slave path (pty devices only).
    pub fn serial_path(&self) -> Option<&Path> {
        self.serial_path.as_deref()
    }

    /// Latest scene, for the renderer (about every 10 ms).
    pub fn snapshots(&self) -> tokio::sync::watch::Receiver<SceneSnapshot> {
        self.snapshots.clone()
    }

    /// Ground truth (tests and `characterize` only; the daemon uses the camera).
    pub fn true_pose(&self) -> Pose2 {
        self.lock().snapshot.robot_in_world
    }

    /// The gates the onboard logic holds now.
    pub fn gates(&self) -> Mask {
        self.lock().gates
    }

    /// The robot decoder's counters.
    pub fn robot_decode_stats(&self) -> DecodeStats {
        self.lock().decode
    }

    /// The onboard logic's status (gates, trips and their reasons, whether the
    /// host watchdog lapsed), as of the last 10 ms publication.
    pub fn robot_status(&self) -> brittlestar_protocol::Status {
        self.lock().status
    }

    pub fn impair_stats(&self) -> (ImpairStats, ImpairStats) {
        self.lock().impair
    }

    /// The robot's transmit path: frames queued, dropped whole, bytes written.
    pub fn tx_stats(&self) -> TxStats {
        self.lock().tx
    }

    /// Every change of the robot's own state from now on (the first item is
    /// the state at subscription), from the device's event stream: each
    /// received frame and each tick, not a poll. One subscriber; a later call
    /// replaces the earlier one. If the receiver falls more than 4,096 changes
    /// behind, the excess is counted ([`SimDevice::robot_events_lost`]).
    pub fn robot_events(&self) -> std::sync::mpsc::Receiver<Status> {
        let (tx, rx) = std::sync::mpsc::sync_channel(4096);
        self.lock().events = Some(tx);
        rx
    }

    /// State changes lost because the [`SimDevice::robot_events`] receiver
    /// fell behind.
    pub fn robot_events_lost(&self) -> u64 {
        self.lock().events_lost
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        // A poisoned lock only means the device thread panicked mid-update; the
        // data is plain values and still readable.
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stops the device thread and waits for it.
    pub fn shutdown(mut self) {
        self.stop_now();
    }

    fn stop_now(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("the simulated device thread panicked");
            }
        }
    }
}

/// Fault injection on a running [`SimDevice`] (tests only; the daemon never
/// actuates through it). An unplugged robot neither hears the host nor is heard:
/// bytes both ways are lost, as on a pulled cable, and its own watchdog acts.
#[derive(Clone)]
pub struct SimFaults {
    unplugged: Arc<AtomicBool>,
    covered: Arc<AtomicBool>,
    shared: Arc<Mutex<Shared>>,
}

impl SimFaults {
    pub fn unplug(&self) {
        self.unplugged.store(true, Ordering::SeqCst);
    }

    pub fn plug(&self) {
        self.unplugged.store(false, Ordering::SeqCst);
    }

    /// A hand held over the robot (in the scene the camera renders) until
    /// [`SimFaults::uncover`]: the tracker loses the robot's dots.
    pub fn cover_robot(&self) {
        self.covered.store(true, Ordering::SeqCst);
    }

    pub fn uncover(&self) {
        self.covered.store(false, Ordering::SeqCst);
    }

    /// The gates the onboard logic holds now (ground truth).
    pub fn gates(&self) -> Mask {
        self.shared.lock().unwrap_or_else(|p| p.into_inner()).gates
    }
}

/// Where [`SimControl::place`] puts the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// World frame; clamped inside the walls.
    pub pose: Pose2,
    /// Restart the robot's noise stream from this seed (same seed, same trial).
    pub noise_seed: Option<u64>,
    /// The floating goal ball's path from now on (its clock starts at the
    /// placement); `None` takes the ball out of the scene (a configured
    /// `[camera.goal_path]` still draws it).
    pub goal_path: Option<crate::sim::scenario::GoalPath>,
}

/// The simulator's control port (experiments, `POST /sim/reset`): it moves the
/// simulated robot and tells nothing back but where it was put. The daemon's
/// view of the robot still comes only from the camera and the link.
#[derive(Clone)]
pub struct SimControl {
    shared: Arc<Mutex<Shared>>,
}

impl SimControl {
    /// Asks the device thread to put the robot down at rest at `placement`; the
    /// answer is the pose it was put at (clamped inside the walls), sent once
    /// the thread applied it (within one physics step). The gates the onboard
    /// logic holds are not touched: clear the goal first.
    pub fn place(&self, placement: Placement) -> tokio::sync::oneshot::Receiver<Pose2> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        self.shared.lock().unwrap_or_else(|p| p.into_inner()).place = Some((placement, tx));
        rx
    }
}

impl Drop for SimDevice {
    fn drop(&mut self) {
        self.stop_now();
    }
}

fn run_device(
    mut core: DeviceCore,
    mut transport: Transport,
    stop: Arc<AtomicBool>,
    (unplugged, covered): (Arc<AtomicBool>, Arc<AtomicBool>),
    shared: Arc<Mutex<Shared>>,
    snapshots: tokio::sync::watch::Sender<SceneSnapshot>,
) {
    let step = Duration::from_millis(core.step_ms() as u64);
    let start = Instant::now();
    let mut buf = [0u8; 4096];
    let mut last_publish = 0u64;
    let mut host_gone = false;
    let mut tx = TxQueue::new(TX_QUEUE_BYTES);
    let mut recording = false;
    // The floating goal's path set by a placement, and its start (sim seconds).
    let mut goal: Option<(crate::sim::scenario::GoalPath, f64)> = None;
    while !stop.load(Ordering::SeqCst) {
        if !recording
            && shared
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .events
                .is_some()
        {
            core.record_changes(true);
            recording = true;
        }
        let place = shared
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .place
            .take();
        if let Some((at, done)) = place {
            core.robot_mut().place_at_rest(at.pose, at.noise_seed);
            goal = at.goal_path.map(|p| (p, core.robot().time_s()));
            tracing::info!(pose = ?core.robot().pose(), "sim device: robot placed");
            let _ = done.send(core.robot().pose());
            // Publish the new scene at once.
            last_publish = 0;
        }
        if !host_gone {
            // Read ahead only as far as the receive buffer goes: the rest waits
            // in the transport (flow control, see TX_QUEUE_BYTES).
            loop {
                let free = RX_BUFFER_BYTES.saturating_sub(core.rx_backlog());
                if free == 0 {
                    break;
                }
                let want = free.min(buf.len());
                match transport.read_now(&mut buf[..want]) {
                    Ok(0) => break,
                    Ok(n) if unplugged.load(Ordering::SeqCst) => {
                        tracing::trace!(bytes = n, "sim device: unplugged, host bytes lost");
                    }
                    Ok(n) => core.host_write(&buf[..n]),
                    Err(e) => {
                        // The host end is gone for good: the robot keeps running
                        // on its own (its watchdog turns everything off).
                        tracing::debug!("sim device: host end closed: {e}");
                        host_gone = true;
                        break;
                    }
                }
            }
        }
        // Catch up with wall time, but never more than 100 ms in one go (after a
        // stall the simulation slips rather than jumps).
        let target = start.elapsed().as_millis() as u64;
        let target = target.min(core.now_ms() + 100);
        // Replies go to the FIFO unless nobody can hear them (then they are
        // lost like bytes on a pulled cable, and need no room).
        let heard = !host_gone && !unplugged.load(Ordering::SeqCst);
        core.set_tx_room(heard.then(|| tx.room()));
        core.advance_to(target);
        if recording {
            let changes = core.take_changes();
            if !changes.is_empty() {
                let mut s = shared.lock().unwrap_or_else(|p| p.into_inner());
                for c in changes {
                    let full = match &s.events {
                        Some(events) => events.try_send(c).is_err(),
                        None => false,
                    };
                    if full {
                        s.events_lost += 1;
                    }
                }
            }
        }
        let out = core.host_read();
        if !out.is_empty() && !host_gone && !unplugged.load(Ordering::SeqCst) {
            tx.push(&out);
        }
        if !host_gone && !tx.is_empty() {
            if let Err(e) = tx.drain_into(|b| transport.write_now(b)) {
                tracing::debug!("sim device: write failed: {e}");
            }
        }
        if core.now_ms() >= last_publish + 10 {
            last_publish = core.now_ms();
            let mut snap = core.snapshot();
            if let Some((path, t0)) = &goal {
                snap.goal_in_world = Some(path.goal_at(snap.t_s - t0));
            }
            if covered.load(Ordering::SeqCst) {
                snap.occluders.push(crate::sim::scene::Occluder::Disc {
                    center_in_world: snap.robot_in_world.position,
                    radius_m: 0.06,
                    height_m: 0.15,
                });
            }
            {
                let mut s = shared.lock().unwrap_or_else(|p| p.into_inner());
                s.snapshot = snap.clone();
                s.decode = core.robot_decode_stats();
                s.impair = core.impair_stats();
                s.gates = core.gates();
                s.status = core.onboard().status(core.now_ms());
                s.tx = tx.stats;
            }
            snapshots.send_replace(snap);
        }
        if let Transport::Pty { master } = &transport {
            // Wake on host bytes or after one step, whichever comes first.
            // A waiting reply frame also wakes it when the host can take more.
            // Host bytes only wake it while it would read them.
            let mut flags = nix::poll::PollFlags::empty();
            if core.rx_backlog() < RX_BUFFER_BYTES {
                flags |= nix::poll::PollFlags::POLLIN;
            }
            if !tx.is_empty() {
                flags |= nix::poll::PollFlags::POLLOUT;
            }
            let mut fds = [nix::poll::PollFd::new(master.as_fd(), flags)];
            let ms = step.as_millis().min(u16::MAX as u128) as u16;
            let _ = nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(ms));
        } else {
            std::thread::sleep(step);
        }
    }
    // The state the robot was left in, for whoever asks after the stop.
    let mut s = shared.lock().unwrap_or_else(|p| p.into_inner());
    s.gates = core.gates();
    s.status = core.onboard().status(core.now_ms());
    s.tx = tx.stats;
}

#[cfg(test)]
mod tests {
    use super::*;
    use brittlestar_protocol::{encode_vec, Frame, HostMsg, Message, RobotMsg, PROTOCOL_VERSION};

    fn frame(len: usize) -> Vec<u8> {
        let mut f = vec![7u8; len - 1];
        f.push(0);
        f
    }

    #[test]
    fn a_full_fifo_drops_whole_frames_and_counts_them() {
        let mut q = TxQueue::new(10);
        q.push(&frame(4));
        q.push(&frame(4));
        q.push(&frame(4)); // 12 > 10: dropped whole
        assert_eq!(q.stats.frames_queued, 2);
        assert_eq!(q.stats.frames_dropped, 1);
        // The reader takes 3 bytes now, then nothing: the rest waits.
        let mut taken = Vec::new();
        let mut budget = 3;
        q.drain_into(|b| {
            let n = b.len().min(budget);
            budget -= n;
            taken.extend_from_slice(&b[..n]);
            Ok(n)
        })
        .unwrap();
        assert_eq!(taken.len(), 3);
        assert_eq!(q.stats.queued_bytes, 5);
        q.push(&frame(4)); // 5 + 4 fits now
        q.drain_into(|b| {
            taken.extend_from_slice(b);
            Ok(b.len())
        })
        .unwrap();
        assert!(q.is_empty());
        // What the reader got is exactly three whole frames.
        assert_eq!(taken, [frame(4), frame(4), frame(4)].concat());
        assert_eq!(q.stats.bytes_written, 12);
        assert_eq!(q.stats.frames_dropped, 1);
    }

    #[test]
    fn a_frame_split_across_pushes_stays_whole() {
        let mut q = TxQueue::new(100);
        let f = frame(6);
        q.push(&f[..2]);
        assert!(q.is_empty(), "no part of a frame before its delimiter");
        q.push(&f[2..]);
        let mut got = Vec::new();
        q.drain_into(|b| {
            got.extend_from_slice(b);
            Ok(b.len())
        })
        .unwrap();
        assert_eq!(got, f);
    }

    fn host_frames(msgs: impl IntoIterator<Item = HostMsg>) -> Vec<u8> {
        let mut bytes = Vec::new();
        for (seq, msg) in msgs.into_iter().enumerate() {
            bytes.extend_from_slice(&encode_vec(&Frame::host(seq as u16, msg)));
        }
        bytes
    }

    fn robot_msgs(dec: &mut brittlestar_protocol::Decoder, bytes: &[u8]) -> Vec<RobotMsg> {
        dec.push_vec(bytes)
            .into_iter()
            .filter_map(|f| match f.msg {
                Message::Robot(m) => Some(m),
                _ => None,
            })
            .collect()
    }

    /// Flow control: with room for fewer replies than the burst needs, the
    /// frames wait in the receive buffer (none is answered into a full
    /// transmit path) and every one is answered once the host reads.
    #[test]
    fn host_frames_wait_for_transmit_room_and_all_are_answered() {
        const N: usize = 200;
        const ROOM: usize = 10_000;
        let mut core =
            DeviceCore::new(&SimConfig::default(), &TankConfig::default(), 1).expect("core");
        core.set_tx_room(Some(ROOM));
        core.host_write(&host_frames(std::iter::repeat_n(HostMsg::GetStatus, N)));
        let mut dec = brittlestar_protocol::Decoder::new();
        let (mut acks, mut statuses, mut reads) = (0, 0, 0);
        let mut paused = false;
        while acks < N && reads < 1000 {
            core.advance(core.step_ms() as u64);
            let bytes = core.host_read();
            assert!(
                bytes.len() <= ROOM,
                "{} bytes into {ROOM} of room",
                bytes.len()
            );
            paused |= core.rx_backlog() > 0;
            for m in robot_msgs(&mut dec, &bytes) {
                match m {
                    RobotMsg::Ack(_) => acks += 1,
                    RobotMsg::Status(_) => statuses += 1,
                    _ => {}
                }
            }
            reads += 1;
        }
        assert!(
            paused,
            "the burst needs more than {ROOM} bytes: some frames waited"
        );
        assert_eq!((acks, statuses), (N, N));
        assert_eq!(core.rx_backlog(), 0);
        assert_eq!(core.onboard().counters().commands, N as u32);
    }

    /// Without flow control (the headless mode) the whole burst is answered
    /// in one step, as before.
    #[test]
    fn without_a_transmit_limit_a_burst_is_answered_at_once() {
        let mut core =
            DeviceCore::new(&SimConfig::default(), &TankConfig::default(), 1).expect("core");
        core.host_write(&host_frames(std::iter::repeat_n(HostMsg::GetStatus, 500)));
        core.advance(core.step_ms() as u64);
        let mut dec = brittlestar_protocol::Decoder::new();
        let acks = robot_msgs(&mut dec, &core.host_read())
            .iter()
            .filter(|m| matches!(m, RobotMsg::Ack(_)))
            .count();
        assert_eq!(acks, 500);
    }

    /// The clock: a lease of `L` ms holds its gate for exactly `L` ms of
    /// simulated current, odd `L` included, whatever the physics step (it
    /// ran `L` + 1 ms at 2 ms steps when the logic was ticked once a step),
    /// and its Trip is stamped `t_cmd + L`.
    #[test]
    fn a_lease_holds_its_gate_exactly_its_length_at_any_step() {
        for (step_ms, lease_ms) in [(2, 801), (2, 800), (5, 7), (1, 3), (20, 333)] {
            let cfg = SimConfig {
                step_ms,
                ..SimConfig::default()
            };
            let mut core = DeviceCore::new(&cfg, &TankConfig::default(), 1).expect("core");
            core.host_write(&host_frames([
                HostMsg::Hello {
                    protocol_version: PROTOCOL_VERSION,
                },
                HostMsg::Actuate {
                    mask: Mask::EMPTY.with(0),
                    lease_ms,
                },
            ]));
            core.advance(lease_ms as u64 + 40);
            assert_eq!(
                core.gate_on_ms(),
                lease_ms as u64,
                "step {step_ms} ms, lease {lease_ms}"
            );
            let mut dec = brittlestar_protocol::Decoder::new();
            let trips: Vec<_> = robot_msgs(&mut dec, &core.host_read())
                .into_iter()
                .filter_map(|m| match m {
                    RobotMsg::Trip(t) => Some((t.reason, t.uptime_ms)),
                    _ => None,
                })
                .collect();
            assert_eq!(
                trips,
                [(TripReason::LeaseExpired, lease_ms)],
                "step {step_ms}"
            );
        }
    }

    /// A state that lasts less than one physics step, and a change of trip
    /// reason alone, are both recorded (the `brittlestar sim` lines use these).
    #[test]
    fn short_states_and_reason_only_changes_are_recorded() {
        let mut core =
            DeviceCore::new(&SimConfig::default(), &TankConfig::default(), 1).expect("core");
        core.record_changes(true);
        core.advance(core.step_ms() as u64);
        let first = core.take_changes();
        assert_eq!(first.len(), 1, "the state at the start: {first:?}");
        let sma0 = Mask::EMPTY.with(0);
        let mut bytes = Vec::new();
        for (seq, msg) in [
            HostMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
            HostMsg::Actuate {
                mask: sma0,
                lease_ms: 500,
            },
            HostMsg::AllOff,
            // Cooling: refused, so SMA 0 stays tripped, for another reason.
            HostMsg::Actuate {
                mask: sma0,
                lease_ms: 500,
            },
        ]
        .into_iter()
        .enumerate()
        {
            bytes.extend_from_slice(&encode_vec(&Frame::host(seq as u16, msg)));
        }
        core.host_write(&bytes);
        core.advance(20);
        let changes = core.take_changes();
        let on: Vec<_> = changes.iter().map(|s| s.on).collect();
        assert!(on.contains(&sma0), "the short ON is seen: {changes:?}");
        assert_eq!(core.gates(), Mask::EMPTY);
        let reasons: Vec<_> = changes
            .iter()
            .filter(|s| s.tripped == sma0)
            .map(|s| s.trip_reasons[0])
            .collect();
        assert_eq!(
            reasons,
            [Some(TripReason::AllOff), Some(TripReason::CoolingRefused)],
            "{changes:?}"
        );
        assert_eq!(core.changes_lost(), 0);
    }
}
