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
//! ([`LinkConfig`]: latency, dropped and corrupted bytes, seeded). The core is in
//! [`machine`], the impairments and the transmit FIFO in [`wire`].
//!
//! This module must not let the host reach the physics except through the bytes;
//! the snapshot channel is for the renderer, `true_pose` for ground-truth tools.

mod machine;
mod wire;
pub use machine::DeviceCore;
use std::collections::VecDeque;
use std::io;
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
pub use wire::{ImpairStats, TxStats, RX_BUFFER_BYTES, TX_QUEUE_BYTES};
use wire::{Impaired, TxQueue};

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

/// A pty master's read or write without blocking: EAGAIN (nothing there, or no
/// room) and EIO (no process has the slave open) are `Ok(0)`.
fn not_now_is_zero(r: io::Result<usize>) -> io::Result<usize> {
    match r {
        Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(0),
        Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => Ok(0),
        r => r,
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
            Transport::Pty { master } => not_now_is_zero(std::io::Read::read(master, buf)),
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
            Transport::Pty { master } => not_now_is_zero(std::io::Write::write(master, bytes)),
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
    use brittlestar_protocol::{HostMsg, RobotMsg, PROTOCOL_VERSION};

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
        brittlestar_protocol::encode_host_burst(msgs)
    }

    fn robot_msgs(dec: &mut brittlestar_protocol::Decoder, bytes: &[u8]) -> Vec<RobotMsg> {
        dec.push_robot_msgs(bytes)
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
        let on = HostMsg::Actuate {
            mask: sma0,
            lease_ms: 500,
        };
        let hello = HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        };
        // The second ON is refused (cooling): SMA 0 stays tripped, for another reason.
        let bytes = host_frames([hello, on, HostMsg::AllOff, on]);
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
