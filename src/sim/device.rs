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
use brittlestar_protocol::{DecodeStats, Limits, Mask};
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
    /// Integral of the gate count over time (SMA-milliseconds), for tests.
    on_ms: u64,
}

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
            on_ms: 0,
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

    /// One physics step: deliver due bytes to the onboard logic, tick its
    /// timers, then run the physics with its gates held for the step.
    pub fn step(&mut self) {
        let now = self.now_ms;
        self.scratch.clear();
        self.to_robot.pop_due(now, &mut self.scratch);
        let mut replies: Vec<u8> = Vec::new();
        {
            let mut out = |frame: &[u8]| replies.extend_from_slice(frame);
            if self.scratch.is_empty() {
                self.link.tick(now, &mut out);
            } else {
                self.link.receive(now, &self.scratch, &mut out);
            }
        }
        if !replies.is_empty() {
            self.to_host.push(now, &replies);
        }
        let gates = self.link.gates();
        self.on_ms += gates.count() as u64 * self.step_ms as u64;
        self.robot.step(self.step_ms as f64 / 1000.0, gates.bits());
        self.now_ms += self.step_ms as u64;
        self.to_host.pop_due(self.now_ms, &mut self.host_rx);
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

    /// Writes as much as the transport takes now; bytes it cannot take are lost
    /// (like a UART whose reader is gone), never blocking the physics.
    fn write_now(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        match self {
            Transport::Pty { master } => {
                use std::io::Write;
                while !bytes.is_empty() {
                    match master.write(bytes) {
                        Ok(0) => break,
                        Ok(n) => bytes = &bytes[n..],
                        Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                        Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => break,
                        Err(e) => return Err(e),
                    }
                }
                Ok(())
            }
            Transport::Duplex(s) => {
                let mut cx = Context::from_waker(Waker::noop());
                while !bytes.is_empty() {
                    match std::pin::Pin::new(&mut *s).poll_write(&mut cx, bytes) {
                        Poll::Ready(Ok(0)) | Poll::Pending => break,
                        Poll::Ready(Ok(n)) => bytes = &bytes[n..],
                        Poll::Ready(Err(e)) => return Err(e),
                    }
                }
                Ok(())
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
    while !stop.load(Ordering::SeqCst) {
        if !host_gone {
            loop {
                match transport.read_now(&mut buf) {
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
        core.advance_to(target);
        let out = core.host_read();
        if !out.is_empty() && !host_gone && !unplugged.load(Ordering::SeqCst) {
            if let Err(e) = transport.write_now(&out) {
                tracing::debug!("sim device: write failed: {e}");
            }
        }
        if core.now_ms() >= last_publish + 10 {
            last_publish = core.now_ms();
            let mut snap = core.snapshot();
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
            }
            snapshots.send_replace(snap);
        }
        if let Transport::Pty { master } = &transport {
            // Wake on host bytes or after one step, whichever comes first.
            let mut fds = [nix::poll::PollFd::new(
                master.as_fd(),
                nix::poll::PollFlags::POLLIN,
            )];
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
}
