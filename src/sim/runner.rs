//! The one primitive runner of the headless tools (`characterize`, `sim-bench`,
//! the pilot core's `seek`, the learner and fit-sim): each primitive is played by
//! the daemon's own [`ExecutorCore`] through the daemon's own [`SafetySupervisor`],
//! driven here on simulated milliseconds (no runtime, no wall clock), so simulated
//! time runs as fast as the physics can step. Each mask the core asks to send is
//! handed to the simulated robot after the physics was stepped to the host clock,
//! so the robot receives the supervisor's output (clipped or not) at the times the
//! executor decides, and the cooling wait happens in simulated time.
//!
//! A simulated camera marks the pose as seen every frame period (the headless
//! robot is always in view) and the link as heard whenever the robot sent a
//! frame, stepping the physics meanwhile; after the executor's final all-off the
//! runner waits out the primitive's settle tail, as the pilot does before it
//! measures.
//!
//! It owns the host clock, the supervisor and the simulator; it must not play a
//! schedule itself or decide anything the executor or the supervisor decides.
//! Ground truth comes out only as the [`PrimitiveOutcome`]'s poses, for measuring.

use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use brittlestar_protocol::{AckResult, HostMsg, Mask, Trip, TripReason as RobotTrip};

use super::headless::{HeadlessSim, PrimitiveOutcome};
use super::SimConfig;
use crate::geometry::Pose2;
use crate::primitives::executor::{
    ExecutionReport, ExecutorConfig, ExecutorCore, Next, Outgoing, SinkAck, SinkError,
};
use crate::primitives::Primitive;
use crate::safety::{SafetyConfig, SafetyStatus, SafetySupervisor};
use crate::tank::TankConfig;

/// How long the robot may take to acknowledge a command (simulated ms).
const ACK_TIMEOUT_MS: u64 = 100;
/// The camera's frame period: how often the pose is marked as seen.
const FRAME_MS: u64 = 33;

/// Why the runner could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error("simulator: {0}")]
    Sim(#[from] super::device::SimError),
}

fn lock(sim: &Mutex<HeadlessSim>) -> MutexGuard<'_, HeadlessSim> {
    sim.lock().unwrap_or_else(|e| e.into_inner())
}

/// One mask as the simulated robot received it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Delivered {
    /// Simulated time it was applied (ms since the simulator started).
    pub t_ms: u64,
    /// What the executor sent (the supervisor's output).
    pub mask: Mask,
    pub lease_ms: u32,
    /// Springs conducting right after the robot applied it (from the physics).
    pub conducting: Mask,
}

/// What one primitive run did.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Poses (truth), duration from the first command to the end of the settle
    /// tail, the robot's refusals and its trips other than the host's all-offs.
    pub outcome: PrimitiveOutcome,
    /// From the call to the end of the settle tail, every wait included (s).
    pub cycle_s: f64,
    /// The executor's cooling wait before the first command (s).
    pub cooling_wait_s: f64,
    /// The executor's own report (requested and sent masks, trips, outcome).
    pub execution: ExecutionReport,
}

/// What the executor did with one primitive (up to its closing all-off).
#[derive(Debug, Clone)]
pub struct Executed {
    /// The executor's own report (requested and sent masks, trips, outcome).
    pub execution: ExecutionReport,
    /// SMAs the robot refused while it ran (its own limits).
    pub refused: Mask,
    start: Pose2,
    t_call: u64,
    trips_before: usize,
}

impl Executed {
    /// Commands the host supervisor clipped (sent differs from requested).
    pub fn clips(&self) -> usize {
        self.execution
            .commands
            .iter()
            .filter(|c| c.sent != c.requested)
            .count()
    }
}

/// The simulated camera: the next frame's time and the robot frames heard so far.
#[derive(Debug, Clone, Copy)]
struct Camera {
    next_ms: u64,
    heard: u64,
}

/// The headless simulator driven by the daemon's executor core and supervisor.
pub struct SimRunner {
    sim: Mutex<HeadlessSim>,
    safety: SafetySupervisor,
    config: ExecutorConfig,
    /// Simulated ms at the supervisor's epoch.
    epoch_ms: u64,
    /// The host's clock (the executor's and the supervisor's), simulated ms since
    /// the simulator started. The physics may be ahead of it (a command runs the
    /// robot until its ack), never behind it after a step of the runner.
    now_ms: u64,
    camera: Camera,
    log: Vec<Delivered>,
}

impl SimRunner {
    /// A robot from `cfg` and `seed` with a fresh supervisor of `safety`.
    pub fn new(
        cfg: &SimConfig,
        tank: &TankConfig,
        safety: &SafetyConfig,
        seed: u64,
    ) -> Result<Self, RunnerError> {
        let sim = HeadlessSim::new(cfg, tank, seed)?;
        Ok(Self::with_sim(sim, safety))
    }

    /// Wraps an existing simulator (its current time becomes the supervisor's epoch).
    pub fn with_sim(sim: HeadlessSim, safety: &SafetyConfig) -> Self {
        let epoch_ms = sim.now_ms();
        Self {
            sim: Mutex::new(sim),
            safety: SafetySupervisor::new(safety.clone()),
            config: ExecutorConfig::default(),
            epoch_ms,
            now_ms: epoch_ms,
            camera: Camera {
                next_ms: epoch_ms + FRAME_MS,
                heard: 0,
            },
            log: Vec::new(),
        }
    }

    fn sim_mut(&mut self) -> &mut HeadlessSim {
        self.sim.get_mut().unwrap_or_else(|e| e.into_inner())
    }

    /// The host clock on the supervisor's time line (since its epoch).
    fn clock(&self) -> Duration {
        Duration::from_millis(self.now_ms - self.epoch_ms)
    }

    /// Lets the host clock run to `t_ms` (simulated ms), the camera's frames on
    /// the way; the physics is stepped to each frame. Never runs back.
    fn advance_to(&mut self, t_ms: u64) {
        while self.camera.next_ms <= t_ms {
            let at = self.camera.next_ms;
            self.now_ms = self.now_ms.max(at);
            let frames = {
                let s = self.sim_mut();
                s.advance_to_ms(at);
                s.frames_received()
            };
            let now = self.clock();
            self.safety.pose_seen(now);
            if frames > self.camera.heard {
                self.camera.heard = frames;
                self.safety.link_heard(now);
            }
            self.camera.next_ms += FRAME_MS;
        }
        self.now_ms = self.now_ms.max(t_ms);
    }

    /// Hands `out` to the simulated robot as the link would, after stepping the
    /// physics to the host clock; the robot's ack.
    fn deliver(&mut self, out: Outgoing) -> Result<SinkAck, SinkError> {
        // What goes out is the supervisor's: only it makes a `SupervisedMask`.
        let (msg, mask, lease_ms) = match out {
            Outgoing::Actuate { mask, .. } => {
                let (mask, lease_ms) = (mask.mask(), mask.lease_ms());
                (HostMsg::Actuate { mask, lease_ms }, mask, lease_ms)
            }
            Outgoing::AllOff => (HostMsg::AllOff, Mask::EMPTY, 0),
        };
        let now = self.now_ms;
        let sim = self.sim_mut();
        sim.advance_to_ms(now);
        let ack = sim
            .command(msg, ACK_TIMEOUT_MS)
            .ok_or(SinkError::Timeout(ACK_TIMEOUT_MS as u32))?;
        let conducting = sim
            .core()
            .robot()
            .currents_a()
            .iter()
            .enumerate()
            .filter(|(_, a)| **a > 0.0)
            .fold(Mask::EMPTY, |m, (i, _)| m.with(i));
        self.log.push(Delivered {
            t_ms: now,
            mask,
            lease_ms,
            conducting,
        });
        match ack.result {
            AckResult::Ok | AckResult::Partial => Ok(SinkAck {
                applied: ack.applied,
                refused: ack.refused,
            }),
            other => Err(SinkError::Rejected(format!("{other:?}"))),
        }
    }

    /// Plays `p` through the executor core and supervisor (its cooling wait first)
    /// and returns when the executor did, right after its closing all-off: the
    /// settle tail is the caller's to wait (the pilot core's, or [`Self::run`]).
    pub fn execute(&mut self, p: &Primitive) -> Executed {
        let (t_call, start, trips_before) = {
            let s = self.sim_mut();
            s.clear_refused();
            (s.now_ms(), s.true_pose(), s.trips().len())
        };
        let now = self.clock();
        self.safety.pose_seen(now);
        self.safety.link_heard(now);
        let mut core = ExecutorCore::new(p, self.config, now, None);
        loop {
            let now = self.clock();
            match core.poll(&mut self.safety, now) {
                Next::Send(out) => {
                    let result = self.deliver(out);
                    let now = self.clock();
                    core.on_sent(&mut self.safety, now, result);
                }
                Next::WaitUntil(t) => {
                    // The core waits for a later time; whole simulated ms, rounded up.
                    let due = self.epoch_ms + t.as_nanos().div_ceil(1_000_000) as u64;
                    self.advance_to(due.max(self.now_ms + 1));
                }
                Next::Done => break,
            }
        }
        let now = self.now_ms;
        let s = self.sim_mut();
        s.advance_to_ms(now);
        let refused = s.refused();
        Executed {
            execution: core.into_report(),
            refused,
            start,
            t_call,
            trips_before,
        }
    }

    /// Plays `p` through the executor and supervisor, then waits out its
    /// settle tail: the runner's own tests. Every tool lets the pilot core
    /// decide that wait ([`crate::pilot::headless::play`]), as the daemon does.
    #[cfg(test)]
    pub fn run(&mut self, p: &Primitive) -> RunResult {
        let executed = self.execute(p);
        let tail_end = self.epoch_ms + executed.execution.started_ms + u64::from(p.duration_ms());
        let now = self.now_ms();
        if tail_end > now {
            self.idle(tail_end - now);
        }
        self.result(p, executed)
    }

    /// What `p`'s run did, once its settle tail has been waited out: the true
    /// poses, the time from its first command (and from the call) to now, and
    /// the robot's trips since it started other than the host's all-offs.
    pub fn result(&self, p: &Primitive, executed: Executed) -> RunResult {
        let Executed {
            execution,
            start,
            t_call,
            trips_before,
            ..
        } = executed;
        let first_ms = self.epoch_ms + execution.started_ms;
        let s = lock(&self.sim);
        let t_end = s.now_ms();
        let trips: Vec<Trip> = s.trips()[trips_before.min(s.trips().len())..]
            .iter()
            .filter(|t| t.reason != RobotTrip::AllOff)
            .copied()
            .collect();
        RunResult {
            outcome: PrimitiveOutcome {
                name: p.name.clone(),
                start,
                end: s.true_pose(),
                duration_s: t_end.saturating_sub(first_ms) as f64 / 1000.0,
                refused: s.refused(),
                trips,
            },
            cycle_s: t_end.saturating_sub(t_call) as f64 / 1000.0,
            cooling_wait_s: execution.cooling_wait_ms as f64 / 1000.0,
            execution,
        }
    }

    /// Lets `ms` of simulated time pass (a planner's rest), the supervisor's
    /// clock with it.
    pub fn idle(&mut self, ms: u64) {
        self.advance_to(self.now_ms + ms);
        let now = self.now_ms;
        self.sim_mut().advance_to_ms(now);
    }

    /// Waits until every spring has cooled and relaxed, at most `max_ms`;
    /// returns whether it got there.
    pub fn settle(&mut self, max_ms: u64) -> bool {
        let mut waited = 0;
        while !lock(&self.sim).core().robot().is_at_rest() {
            if waited >= max_ms {
                return false;
            }
            self.idle(50);
            waited += 50;
        }
        true
    }

    /// The simulator (poses, snapshot, truth; placing the robot by hand).
    pub fn sim(&self) -> MutexGuard<'_, HeadlessSim> {
        lock(&self.sim)
    }

    /// The runner's clock (the executor's and the supervisor's), in simulated ms
    /// since the simulator started; the physics is stepped to it before every
    /// mask and after every wait.
    pub fn now_ms(&self) -> u64 {
        self.now_ms
    }

    /// Simulated seconds since the simulator started.
    pub fn now_s(&self) -> f64 {
        self.sim().now_s()
    }

    /// The supervisor (its books: trips, counters).
    pub fn safety(&self) -> &SafetySupervisor {
        &self.safety
    }

    /// The supervisor's status at the runner's clock.
    pub fn safety_status(&self) -> SafetyStatus {
        self.safety.status(self.clock())
    }

    /// Every mask the robot received so far, in order.
    pub fn delivered(&self) -> Vec<Delivered> {
        self.log.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::primitives::PrimitiveLibrary;

    fn library() -> PrimitiveLibrary {
        PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml"))
            .expect("config/primitives.toml loads")
    }

    /// A runner on the default robot, tank and limits, seeded.
    fn runner(seed: u64) -> SimRunner {
        SimRunner::new(
            &SimConfig::default(),
            &TankConfig::default(),
            &SafetyConfig::default(),
            seed,
        )
        .expect("runner")
    }

    #[test]
    fn the_robot_gets_what_the_executor_sent_at_its_times() {
        let lib = library();
        let mut r = runner(3);
        let p = &lib.primitives[0];
        let out = r.run(p);
        assert_eq!(out.execution.outcome, RunOutcome::Completed);
        let sent: Vec<Mask> = out.execution.commands.iter().map(|c| c.sent).collect();
        let got: Vec<Delivered> = r.delivered();
        // Every executor command, then the closing all-off.
        assert_eq!(got.len(), sent.len() + 1, "{got:?}");
        for (c, d) in out.execution.commands.iter().zip(&got) {
            assert_eq!(d.mask, c.sent);
            assert_eq!(d.conducting, c.sent, "at {} ms", c.planned_ms);
        }
        // Commands at their planned times (simulated ms, to the physics step).
        let t0 = got[0].t_ms;
        for (c, d) in out.execution.commands.iter().zip(&got) {
            assert!(d.t_ms - t0 <= u64::from(c.planned_ms) + 4, "{d:?} vs {c:?}");
            assert!(d.t_ms - t0 + 4 >= u64::from(c.planned_ms), "{d:?} vs {c:?}");
        }
        assert!((out.outcome.duration_s - f64::from(p.duration_ms()) / 1000.0).abs() < 0.02);
        assert!(out.outcome.trips.is_empty(), "{:?}", out.outcome.trips);
        assert!(
            out.outcome
                .start
                .position
                .distance(out.outcome.end.position)
                > 0.005
        );
    }

    /// A supervisor clip reaches the simulated robot as the clipped mask.
    #[test]
    fn a_supervisor_clip_reaches_the_robot_as_clipped() {
        let lib = library();
        let safety = SafetyConfig {
            max_simultaneous: 4,
            ..SafetyConfig::default()
        };
        let mut r = SimRunner::new(&SimConfig::default(), &TankConfig::default(), &safety, 5)
            .expect("runner");
        let out = r.run(&lib.primitives[1]);
        let clipped: Vec<_> = out
            .execution
            .commands
            .iter()
            .filter(|c| c.sent != c.requested)
            .collect();
        assert!(!clipped.is_empty(), "the gait has 8 on at once");
        let got = r.delivered();
        for (c, d) in out.execution.commands.iter().zip(&got) {
            assert_eq!(d.mask, c.sent);
            assert_eq!(d.conducting, c.sent);
            assert!(d.conducting.count() <= 4, "{d:?}");
        }
        let first = clipped[0];
        assert!(first.sent.is_subset(first.requested) && first.sent != first.requested);
    }

    #[test]
    fn back_to_back_runs_wait_for_cooling_in_simulated_time() {
        let lib = library();
        let mut r = runner(7);
        // lead0 then lead2: limb 3's flank role flips, its spring needs min_off.
        r.run(&lib.primitives[0]);
        let t = r.now_s();
        let b = r.run(&lib.primitives[2]);
        assert!(b.cooling_wait_s > 0.0, "{b:?}");
        assert!((r.now_s() - t - b.cycle_s).abs() < 1e-9);
        assert!((b.cycle_s - b.cooling_wait_s - b.outcome.duration_s).abs() < 0.01);
        assert_eq!(r.safety_status().trips.values().sum::<u64>(), 0);
    }

    use crate::primitives::executor::RunOutcome;
}
