//! [`DeviceCore`]: the simulated robot (the real onboard logic and the physics) as
//! a synchronous state machine in simulated time, fed host bytes and stepped by the
//! caller; the headless mode drives it directly, [`super::SimDevice`] on its thread.
//! It must not read a clock or do IO.

use super::*;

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
pub(super) type StateKey = (u32, u32, [Option<TripReason>; SMA_COUNT], bool, bool);

pub(super) fn state_key(s: &Status) -> StateKey {
    (
        s.on.bits(),
        s.tripped.bits(),
        s.trip_reasons,
        s.session,
        s.host_silent,
    )
}

/// At most this many state changes wait to be taken ([`DeviceCore::take_changes`]).
pub(super) const MAX_PENDING_CHANGES: usize = 10_000;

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
    pub(super) fn can_answer(&self, pending: usize) -> bool {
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

    pub(super) fn note_change(&mut self, now: u64) {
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
    pub(super) fn physics(&mut self, ms: u64, gates: Mask) {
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
