//! The one primitive runner of the headless tools (`characterize`, `sim-bench`):
//! each primitive is played by the daemon's own [`Executor`] through the daemon's
//! own [`SafetySupervisor`] (a [`SafetyHandle`]), on a current-thread tokio runtime
//! whose clock is paused, so simulated time runs as fast as the physics can step.
//! The executor's sink ([`HeadlessSink`]) steps the physics to the runtime's
//! virtual `now` before it applies each mask, so the simulated robot receives the
//! supervisor's output (clipped or not) at the times the executor sends it, and
//! the executor's cooling wait happens in simulated time.
//!
//! A "camera" task marks the pose as seen every frame period (the headless robot
//! is always in view) and the link as heard whenever the robot sent a frame, and
//! steps the physics meanwhile; after the executor's final all-off the runner
//! waits out the primitive's settle tail, as the pilot does before it measures.
//!
//! It owns the runtime, the supervisor and the simulator; it must not play a
//! schedule itself or decide anything the executor or the supervisor decides.
//! Ground truth comes out only as the [`PrimitiveOutcome`]'s poses, for measuring.

use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use brittlestar_protocol::{AckResult, HostMsg, Mask, Trip, TripReason as RobotTrip};
use tokio_util::sync::CancellationToken;

use super::headless::{HeadlessSim, PrimitiveOutcome};
use super::SimConfig;
use crate::geometry::Pose2;
use crate::primitives::executor::{
    ExecutionReport, Executor, ExecutorConfig, MaskSink, SinkAck, SinkError,
};
use crate::primitives::Primitive;
use crate::safety::{SafetyConfig, SafetyHandle, SafetySupervisor, SupervisedMask};
use crate::tank::TankConfig;

/// How long the sink lets the robot take to acknowledge a command (simulated ms).
const ACK_TIMEOUT_MS: u64 = 100;
/// The camera's frame period: how often the pose is marked as seen.
const FRAME_MS: u64 = 33;

/// Why the runner could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error("simulator: {0}")]
    Sim(#[from] super::device::SimError),
    #[error("could not build the simulated clock's runtime: {0}")]
    Runtime(#[from] std::io::Error),
}

fn lock(sim: &Mutex<HeadlessSim>) -> MutexGuard<'_, HeadlessSim> {
    sim.lock().unwrap_or_else(|e| e.into_inner())
}

/// The simulator's clock against the supervisor's: simulated ms at the
/// supervisor's epoch.
#[derive(Debug, Clone)]
struct Clock {
    safety: SafetyHandle,
    epoch_ms: u64,
}

impl Clock {
    /// The runtime's virtual `now` in simulated ms (call inside the runtime).
    fn now_ms(&self) -> u64 {
        self.epoch_ms + self.safety.now().as_millis() as u64
    }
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

/// The executor's sink on the headless simulator: steps the physics to `now`,
/// then hands the mask to the simulated robot's onboard logic as the link would.
pub struct HeadlessSink {
    sim: Arc<Mutex<HeadlessSim>>,
    clock: Clock,
    log: Arc<Mutex<Vec<Delivered>>>,
}

impl HeadlessSink {
    fn apply(&mut self, msg: HostMsg, mask: Mask, lease_ms: u32) -> Result<SinkAck, SinkError> {
        let now = self.clock.now_ms();
        let mut sim = lock(&self.sim);
        sim.advance_to_ms(now);
        let ack = sim
            .command(msg, ACK_TIMEOUT_MS)
            .ok_or(SinkError::Timeout(ACK_TIMEOUT_MS as u32))?;
        let currents = sim.core().robot().currents_a();
        let conducting = currents
            .iter()
            .enumerate()
            .filter(|(_, a)| **a > 0.0)
            .fold(Mask::EMPTY, |m, (i, _)| m.with(i));
        drop(sim);
        self.log
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(Delivered {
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
}

impl MaskSink for HeadlessSink {
    fn actuate(
        &mut self,
        supervised: SupervisedMask,
        _basis: Option<crate::primitives::executor::DecisionBasis>,
    ) -> impl Future<Output = Result<SinkAck, SinkError>> + Send {
        // What goes out is the supervisor's: only it can make a `SupervisedMask`.
        let (mask, lease_ms) = (supervised.mask(), supervised.lease_ms());
        let r = self.apply(HostMsg::Actuate { mask, lease_ms }, mask, lease_ms);
        async move { r }
    }

    fn all_off(&mut self) -> impl Future<Output = Result<SinkAck, SinkError>> + Send {
        let r = self.apply(HostMsg::AllOff, Mask::EMPTY, 0);
        async move { r }
    }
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

/// The headless simulator driven by the daemon's executor and supervisor.
pub struct SimRunner {
    rt: tokio::runtime::Runtime,
    sim: Arc<Mutex<HeadlessSim>>,
    clock: Clock,
    executor: Executor<HeadlessSink>,
    log: Arc<Mutex<Vec<Delivered>>>,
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
        Self::with_sim(sim, safety)
    }

    /// Wraps an existing simulator (its current time becomes the supervisor's epoch).
    pub fn with_sim(sim: HeadlessSim, safety: &SafetyConfig) -> Result<Self, RunnerError> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .start_paused(true)
            .build()?;
        let epoch_ms = sim.now_ms();
        let sim = Arc::new(Mutex::new(sim));
        let handle = {
            let _enter = rt.enter();
            SafetyHandle::new(SafetySupervisor::new(safety.clone()))
        };
        let clock = Clock {
            safety: handle.clone(),
            epoch_ms,
        };
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = HeadlessSink {
            sim: sim.clone(),
            clock: clock.clone(),
            log: log.clone(),
        };
        let executor = Executor::new(sink, handle, ExecutorConfig::default());
        {
            let (sim, clock) = (sim.clone(), clock.clone());
            rt.spawn(async move {
                let mut heard = 0u64;
                loop {
                    tokio::time::sleep(Duration::from_millis(FRAME_MS)).await;
                    let now = clock.now_ms();
                    let frames = {
                        let mut s = lock(&sim);
                        s.advance_to_ms(now);
                        s.frames_received()
                    };
                    clock.safety.pose_seen();
                    if frames > heard {
                        heard = frames;
                        clock.safety.link_heard();
                    }
                }
            });
        }
        Ok(Self {
            rt,
            sim,
            clock,
            executor,
            log,
        })
    }

    /// Plays `p` through the executor and supervisor (its cooling wait first) and
    /// returns when the executor did, right after its closing all-off: the
    /// settle tail is the caller's to wait (the pilot core's, or [`Self::run`]).
    pub fn execute(&mut self, p: &Primitive) -> Executed {
        let Self {
            rt,
            sim,
            clock,
            executor,
            ..
        } = self;
        let (t_call, start, trips_before) = {
            let mut s = lock(sim);
            s.clear_refused();
            (s.now_ms(), s.true_pose(), s.trips().len())
        };
        let execution = rt.block_on(async {
            clock.safety.pose_seen();
            clock.safety.link_heard();
            let cancel = CancellationToken::new();
            let report = executor.run(p, &cancel).await;
            lock(sim).advance_to_ms(clock.now_ms());
            report
        });
        let refused = lock(sim).refused();
        Executed {
            execution,
            refused,
            start,
            t_call,
            trips_before,
        }
    }

    /// Plays `p` through the executor and supervisor, then waits out its settle
    /// tail.
    pub fn run(&mut self, p: &Primitive) -> RunResult {
        let Executed {
            execution,
            start,
            t_call,
            trips_before,
            ..
        } = self.execute(p);
        let tail_end = self.clock.epoch_ms + execution.started_ms + u64::from(p.duration_ms());
        let now = self.now_ms();
        if tail_end > now {
            self.idle(tail_end - now);
        }
        let clock = &self.clock;
        let s = lock(&self.sim);
        let t_end = s.now_ms();
        let first_ms = clock.epoch_ms + execution.started_ms;
        let trips: Vec<Trip> = s.trips()[trips_before..]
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
        let Self { rt, sim, clock, .. } = self;
        rt.block_on(async {
            tokio::time::sleep(Duration::from_millis(ms)).await;
            lock(sim).advance_to_ms(clock.now_ms());
        });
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
        let _in_runtime = self.rt.enter();
        self.clock.now_ms()
    }

    /// Simulated seconds since the simulator started.
    pub fn now_s(&self) -> f64 {
        self.sim().now_s()
    }

    /// The supervisor (its trips and counters).
    pub fn safety(&self) -> &SafetyHandle {
        &self.clock.safety
    }

    /// Every mask the robot received so far, in order.
    pub fn delivered(&self) -> Vec<Delivered> {
        self.log.lock().unwrap_or_else(|e| e.into_inner()).clone()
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

    #[test]
    fn the_robot_gets_what_the_executor_sent_at_its_times() {
        let lib = library();
        let mut r = SimRunner::new(
            &SimConfig::default(),
            &TankConfig::default(),
            &SafetyConfig::default(),
            3,
        )
        .expect("runner");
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
        let mut r = SimRunner::new(
            &SimConfig::default(),
            &TankConfig::default(),
            &SafetyConfig::default(),
            7,
        )
        .expect("runner");
        // lead0 then lead2: limb 3's flank role flips, its spring needs min_off.
        r.run(&lib.primitives[0]);
        let t = r.now_s();
        let b = r.run(&lib.primitives[2]);
        assert!(b.cooling_wait_s > 0.0, "{b:?}");
        assert!((r.now_s() - t - b.cycle_s).abs() < 1e-9);
        assert!((b.cycle_s - b.cooling_wait_s - b.outcome.duration_s).abs() < 0.01);
        assert_eq!(r.safety().status().trips.values().sum::<u64>(), 0);
    }

    use crate::primitives::executor::RunOutcome;
}
