//! The fast headless simulator: physics and the real onboard logic in simulated
//! time, no rendering, no threads, for benchmarks (`sim-bench`) and
//! `characterize`. A host side inside it speaks the wire protocol to the device:
//! a `Hello` handshake, heartbeats whenever it would otherwise be silent, and each
//! primitive's [`Primitive::schedule`] as encoded `Actuate` frames at their times,
//! so the robot's safety timers (leases, maximum on-time, cooling, watchdog)
//! apply exactly as on the rig.
//!
//! It owns the simulated clock; it must not be used by the daemon (which talks to
//! a [`super::device::SimDevice`] through the link). Ground truth ([`true_pose`])
//! is offered for measuring only. The tools (`characterize`, `sim-bench`) do not
//! play schedules here: they run each primitive through the daemon's executor and
//! safety supervisor ([`super::runner::SimRunner`]), which drives this simulator
//! with [`HeadlessSim::command`] and [`HeadlessSim::advance_to_ms`].
//! [`HeadlessSim::run_primitive`] (the raw schedule, no host supervisor) is kept
//! for device-level tests of the robot's own timers.
//!
//! [`true_pose`]: HeadlessSim::true_pose

use brittlestar_protocol::{
    encode_vec, next_host_seq, Ack, AckResult, Decoder, Frame, HostMsg, Mask, Message, RobotMsg,
    Trip, HOST_HEARTBEAT_MS, PROTOCOL_VERSION,
};

use super::device::{DeviceCore, SimError};
use super::scene::SceneSnapshot;
use super::SimConfig;
use crate::geometry::Pose2;
use crate::primitives::Primitive;
use crate::tank::TankConfig;

/// What one primitive did.
#[derive(Debug, Clone, PartialEq)]
pub struct PrimitiveOutcome {
    pub name: String,
    pub start: Pose2,
    pub end: Pose2,
    /// Simulated time from its first command to the end of its settle tail (s).
    pub duration_s: f64,
    /// SMAs the robot refused to turn on (cooling, too many), over the primitive.
    pub refused: Mask,
    /// Safety events the robot reported during the primitive.
    pub trips: Vec<Trip>,
}

/// Physics + onboard device + an in-process host, in simulated time. `Clone`
/// forks the whole simulation (state and random streams): an oracle can try a
/// primitive on a copy without touching the original.
#[derive(Clone)]
pub struct HeadlessSim {
    core: DeviceCore,
    seq: u16,
    decoder: Decoder,
    last_sent_ms: u64,
    session: bool,
    trips: Vec<Trip>,
    refused: Mask,
    rejected: u32,
    /// The last acknowledgement the robot sent.
    last_ack: Option<Ack>,
    /// Robot frames decoded so far (the link is alive while this grows).
    frames_received: u64,
}

impl HeadlessSim {
    /// A robot at the config's start pose, variation and noise from `seed`,
    /// with its session opened (`Hello` answered).
    pub fn new(cfg: &SimConfig, tank: &TankConfig, seed: u64) -> Result<Self, SimError> {
        let core = DeviceCore::new(cfg, tank, seed)?;
        let mut sim = Self {
            core,
            seq: 0,
            decoder: Decoder::new(),
            last_sent_ms: 0,
            session: false,
            trips: Vec::new(),
            refused: Mask::EMPTY,
            rejected: 0,
            last_ack: None,
            frames_received: 0,
        };
        sim.hello();
        Ok(sim)
    }

    /// (Re)opens the session: sends `Hello` and waits for its answer.
    pub fn hello(&mut self) {
        self.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        let deadline = self.core.now_ms() + 200;
        while !self.session && self.core.now_ms() < deadline {
            self.core.step();
            self.pump();
        }
    }

    /// Whether the robot accepted our `Hello`.
    pub fn has_session(&self) -> bool {
        self.session
    }

    /// Sends one host message now.
    pub fn send(&mut self, msg: HostMsg) {
        let bytes = encode_vec(&Frame::host(self.seq, msg));
        self.seq = next_host_seq(self.seq);
        self.core.host_write(&bytes);
        self.last_sent_ms = self.core.now_ms();
    }

    /// Sends raw bytes (tests: garbage, truncated frames).
    pub fn send_raw(&mut self, bytes: &[u8]) {
        self.core.host_write(bytes);
    }

    /// Lets `ms` of simulated time pass, heartbeating like a live host.
    pub fn idle(&mut self, ms: u64) {
        let end = self.core.now_ms() + ms;
        self.run_until(end, true);
    }

    /// Lets time pass *without* heartbeats (a dead host), for watchdog tests.
    pub fn idle_silent(&mut self, ms: u64) {
        let end = self.core.now_ms() + ms;
        self.run_until(end, false);
    }

    fn run_until(&mut self, t_ms: u64, heartbeat: bool) {
        while self.core.now_ms() < t_ms {
            if heartbeat && self.core.now_ms() >= self.last_sent_ms + HOST_HEARTBEAT_MS as u64 {
                self.send(HostMsg::Heartbeat);
            }
            self.core.step();
            self.pump();
        }
    }

    /// Decodes what the robot sent: session state, refusals, trips.
    fn pump(&mut self) {
        let bytes = self.core.host_read();
        if bytes.is_empty() {
            return;
        }
        for frame in self.decoder.push_vec(&bytes) {
            let Message::Robot(msg) = frame.msg else {
                continue;
            };
            self.frames_received += 1;
            match msg {
                RobotMsg::Ack(ack) => {
                    self.last_ack = Some(ack);
                    match ack.result {
                        AckResult::Ok | AckResult::Partial => {}
                        AckResult::NoSession | AckResult::VersionMismatch => {
                            self.session = false;
                            self.rejected += 1;
                        }
                        _ => self.rejected += 1,
                    }
                    self.refused = self.refused.union(ack.refused);
                }
                RobotMsg::Hello {
                    protocol_version, ..
                } => self.session = protocol_version == PROTOCOL_VERSION,
                RobotMsg::Trip(t) => self.trips.push(t),
                _ => {}
            }
        }
    }

    /// Lets simulated time run (heartbeating) until `t_ms`; nothing happens when
    /// the simulator is already there.
    pub fn advance_to_ms(&mut self, t_ms: u64) {
        self.run_until(t_ms, true);
    }

    /// Simulated milliseconds since start.
    pub fn now_ms(&self) -> u64 {
        self.core.now_ms()
    }

    /// Robot frames received so far.
    pub fn frames_received(&self) -> u64 {
        self.frames_received
    }

    /// Sends `msg` now and lets the simulation run until the robot acknowledges
    /// it (at most `timeout_ms`); the robot's ack, or `None` when none came.
    pub fn command(&mut self, msg: HostMsg, timeout_ms: u64) -> Option<Ack> {
        if !self.session {
            self.hello();
        }
        let seq = self.seq;
        self.last_ack = None;
        self.send(msg);
        let deadline = self.core.now_ms() + timeout_ms;
        loop {
            if let Some(ack) = self.last_ack.filter(|a| a.seq == seq) {
                return Some(ack);
            }
            if self.core.now_ms() >= deadline {
                return None;
            }
            self.core.step();
            self.pump();
        }
    }

    /// Plays `p` from now, raw: its schedule as `Actuate`/`AllOff` frames at their
    /// times (heartbeats in between), then its settle tail. No host supervisor and
    /// no cooling wait: for device-level tests only (the tools use
    /// [`super::runner::SimRunner`]).
    pub fn run_primitive(&mut self, p: &Primitive) -> PrimitiveOutcome {
        if !self.session {
            self.hello();
        }
        let start = self.true_pose();
        let t0 = self.core.now_ms();
        let trips_before = self.trips.len();
        self.refused = Mask::EMPTY;
        for cmd in p.schedule() {
            self.run_until(t0 + cmd.t_ms as u64, true);
            // The planned end is an ordinary empty `Actuate` (AllOff is the
            // emergency stop and is reported by the robot as a trip).
            self.send(HostMsg::Actuate {
                mask: cmd.mask,
                lease_ms: cmd.lease_ms,
            });
        }
        self.run_until(t0 + p.duration_ms() as u64, true);
        PrimitiveOutcome {
            name: p.name.clone(),
            start,
            end: self.true_pose(),
            duration_s: (self.core.now_ms() - t0) as f64 / 1000.0,
            refused: self.refused,
            trips: self.trips[trips_before..].to_vec(),
        }
    }

    /// Waits (heartbeating) until every spring has cooled and relaxed, at most
    /// `max_ms`; returns whether it got there.
    pub fn settle(&mut self, max_ms: u64) -> bool {
        let end = self.core.now_ms() + max_ms;
        while !self.core.robot().is_at_rest() {
            if self.core.now_ms() >= end {
                return false;
            }
            self.run_until(self.core.now_ms() + 50, true);
        }
        true
    }

    /// Places the robot (a hand in the tank); clamped inside the walls.
    pub fn set_pose(&mut self, pose: Pose2) {
        self.core.robot_mut().set_pose(pose);
    }

    /// Ground truth pose.
    pub fn true_pose(&self) -> Pose2 {
        self.core.robot().pose()
    }

    /// A different robot off the same line: new limb strengths from `seed`.
    pub fn randomize_limb_strengths(&mut self, seed: u64) {
        self.core.robot_mut().randomize_limb_strengths(seed);
    }

    pub fn limb_strengths(&self) -> [f64; 5] {
        self.core.robot().limb_strengths()
    }

    /// Simulated seconds since start.
    pub fn now_s(&self) -> f64 {
        self.core.now_ms() as f64 / 1000.0
    }

    pub fn snapshot(&self) -> SceneSnapshot {
        self.core.snapshot()
    }

    /// SMAs the robot refused since the last [`HeadlessSim::clear_refused`].
    pub fn refused(&self) -> Mask {
        self.refused
    }

    /// Forgets the refusals seen so far (a new primitive starts).
    pub fn clear_refused(&mut self) {
        self.refused = Mask::EMPTY;
    }

    /// Every safety event the robot reported so far.
    pub fn trips(&self) -> &[Trip] {
        &self.trips
    }

    /// Host commands the robot rejected whole (no session, bad lease, ...).
    pub fn rejected(&self) -> u32 {
        self.rejected
    }

    pub fn core(&self) -> &DeviceCore {
        &self.core
    }

    pub fn core_mut(&mut self) -> &mut DeviceCore {
        &mut self.core
    }
}
