//! The pilot core on the headless simulator: the daemon's loop on a simulated
//! clock, for the tools that measure it: `sim-bench` seeks goals ([`seek`]);
//! `characterize`, and through it the primitive learner's scoring, plays
//! primitives one at a time as `POST /primitives/{name}/run` does ([`play`]).
//! [`seek`] sets a goal on a [`PilotCore`] and performs its outputs as the
//! daemon's actor does: each launch is played by the daemon's executor through
//! the daemon's safety supervisor ([`SimRunner`]), the core is told when the
//! executor ended, and the simulator's clock runs to the
//! next time the core has something due (a settle tail, a rest) before a camera
//! sample goes in. Poses reach the core through a camera model ([`NoisyCamera`]),
//! never as truth; the truth only measures the episode (path length, falls).
//!
//! It must not decide anything the core decides (reached, rests, measurement,
//! giving up) and must not play a schedule itself.

use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Input, Output, PilotCore, Sample};
use crate::control::{ControlError, GoalOutcome, GoalRecord, GoalSpec};
use crate::geometry::{wrap_angle, Pose2, Vec2};
use crate::pilot::FlightEnd;
use crate::recorder::RecordEvent;
use crate::sim::runner::{RunResult, SimRunner};

/// The core's clock on a simulated time line: simulated milliseconds added to
/// an arbitrary origin that is never read again (the core only ever compares
/// instants it was given). One per core, so that its instants stay ordered.
#[derive(Debug, Clone, Copy)]
pub struct SimClock {
    epoch: Instant,
}

impl SimClock {
    pub fn new() -> Self {
        Self {
            epoch: Instant::now(),
        }
    }

    /// The instant `ms` simulated milliseconds after the simulator started.
    pub fn at(&self, ms: u64) -> Instant {
        self.epoch + Duration::from_millis(ms)
    }
}

impl Default for SimClock {
    fn default() -> Self {
        Self::new()
    }
}

/// A camera: the true pose with Gaussian noise on each axis and on the heading.
#[derive(Debug, Clone)]
pub struct NoisyCamera {
    rng: ChaCha8Rng,
    sigma_m: f64,
    sigma_rad: f64,
}

impl NoisyCamera {
    pub fn new(seed: u64, sigma_m: f64, sigma_deg: f64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            sigma_m,
            sigma_rad: sigma_deg.to_radians(),
        }
    }

    pub fn measure(&mut self, truth: Pose2) -> Pose2 {
        let (dx, dy, dt) = (self.gauss(), self.gauss(), self.gauss());
        Pose2 {
            position: truth.position + Vec2::new(dx, dy) * self.sigma_m,
            theta_rad: wrap_angle(truth.theta_rad + dt * self.sigma_rad),
        }
    }

    fn gauss(&mut self) -> f64 {
        let u1: f64 = self.rng.random::<f64>().max(1e-12);
        let u2: f64 = self.rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// The cameras of one episode: one for the pose that measures each primitive,
/// one for the samples between (at the end of a rest), so that resting does not
/// change the noise the measurements get.
#[derive(Debug, Clone)]
pub struct Cameras {
    pub measuring: NoisyCamera,
    pub between: NoisyCamera,
}

impl Cameras {
    pub fn new(seed: u64, sigma_m: f64, sigma_deg: f64) -> Self {
        Self {
            measuring: NoisyCamera::new(seed, sigma_m, sigma_deg),
            between: NoisyCamera::new(seed ^ 0x5eed_be77_ee00, sigma_m, sigma_deg),
        }
    }
}

/// What one goal did on the simulated robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Seek {
    /// The goal's result, as the daemon would report it.
    pub record: GoalRecord,
    /// Primitives the core launched (and the executor played).
    pub primitives: usize,
    /// Simulated time from the goal to its end, every wait included (s).
    pub time_s: f64,
    /// Rests the planner asked for before a primitive.
    pub rests: usize,
    /// True path length (m).
    pub path_m: f64,
    /// Primitives after which the true distance to the goal fell.
    pub falls: usize,
    /// Masks the host supervisor clipped (0 when the executor waits to cool).
    pub clips: u64,
    /// SMAs the robot refused (its own limits).
    pub refusals: u32,
}

impl Seek {
    pub fn reached(&self) -> bool {
        self.record.outcome == GoalOutcome::Reached
    }
}

/// Why a seek could not run.
#[derive(Debug, thiserror::Error)]
pub enum SeekError {
    #[error("the goal was refused: {0}")]
    Refused(#[from] ControlError),
    #[error("the pilot stopped asking for anything before the goal ended")]
    Stuck,
    #[error("the goal did not end within {0} loop turns")]
    Runaway(usize),
}

/// Loop turns after which a seek is a runaway (a primitive or a sample each; the
/// navigator's `max_primitives` ends a goal long before).
const MAX_TURNS: usize = 100_000;

/// Sets `goal` on `core` with the robot as `runner` has it, and runs the loop
/// until the goal ends. The core must be idle (no goal, nothing in flight).
pub fn seek(
    core: &mut PilotCore,
    runner: &mut SimRunner,
    cameras: &mut Cameras,
    goal: Vec2,
) -> Result<Seek, SeekError> {
    let clock = SimClock::new();
    let at = |ms: u64| clock.at(ms);
    let t0 = runner.now_ms();
    let mut truth = runner.sim().true_pose();
    core.handle(Input::Link { up: true }, at(t0));
    let seen = cameras.measuring.measure(truth);
    core.handle(Input::Sample(sample(seen, at(t0))), at(t0));
    let id = core.set_goal(
        GoalSpec::Point {
            x_m: goal.x,
            y_m: goal.y,
        },
        None,
        at(t0),
    )?;
    let mut out = Seek {
        record: GoalRecord {
            id,
            plan: crate::control::GoalPlan::Goal {
                goal: GoalSpec::Point {
                    x_m: goal.x,
                    y_m: goal.y,
                },
            },
            outcome: GoalOutcome::Aborted,
            reason: None,
            primitives: 0,
            elapsed_s: 0.0,
            waypoints_reached: 0,
            final_distance_m: None,
            tag: None,
        },
        primitives: 0,
        time_s: 0.0,
        rests: 0,
        path_m: 0.0,
        falls: 0,
        clips: 0,
        refusals: 0,
    };
    let mut counted_rest = false;
    for _ in 0..MAX_TURNS {
        let mut launch = None;
        for o in core.drain() {
            if let Output::Launch(l) = o {
                launch = Some(l);
            }
        }
        if let Some(l) = launch {
            let done = runner.execute(&l.primitive);
            out.primitives += 1;
            out.clips += done.clips() as u64;
            out.refusals += done.refused.count();
            let now = runner.now_ms();
            core.handle(
                Input::FlightEnded(FlightEnd {
                    outcome: done.execution.outcome.clone(),
                }),
                at(now),
            );
            // The truth after it is read once its settle tail ran (below).
            counted_rest = false;
            continue;
        }
        if let Some(rec) = ended(core, id) {
            out.record = rec;
            out.time_s = (runner.now_ms() - t0) as f64 / 1000.0;
            return Ok(out);
        }
        let Some(due) = core.next_due() else {
            return Err(SeekError::Stuck);
        };
        let now = runner.now_ms();
        let due_ms = now + due.saturating_duration_since(at(now)).as_millis() as u64;
        if due_ms > now {
            runner.idle(due_ms - now);
        }
        let now = runner.now_ms();
        let measuring = core.measuring();
        if core.resting() && !counted_rest {
            out.rests += 1;
            counted_rest = true;
        }
        let after = runner.sim().true_pose();
        if measuring {
            out.path_m += after.position.distance(truth.position);
            if after.position.distance(goal) < truth.position.distance(goal) {
                out.falls += 1;
            }
            truth = after;
        }
        let camera = if measuring {
            &mut cameras.measuring
        } else {
            &mut cameras.between
        };
        let seen = camera.measure(after);
        core.handle(Input::Sample(sample(seen, at(now))), at(now));
    }
    Err(SeekError::Runaway(MAX_TURNS))
}

/// A core over `library` for [`play`]: the config's settings, the greedy
/// planner (a manual primitive plans nothing), the link up.
pub fn manual_core(
    config: &crate::config::Config,
    library: &crate::primitives::PrimitiveLibrary,
    clock: &SimClock,
    runner: &SimRunner,
) -> Result<PilotCore, String> {
    let planner = crate::planner::build(
        crate::planner::PlannerKind::Greedy,
        &library.nominal_models(),
        &config.planner,
        None,
        None,
    )?;
    let mut core = PilotCore::new(
        super::PilotSettings::from_config(config),
        std::sync::Arc::new(library.clone()),
        planner,
        false,
    );
    core.handle(Input::Link { up: true }, clock.at(runner.now_ms()));
    core.drain();
    Ok(core)
}

/// Why a primitive could not be played.
#[derive(Debug, thiserror::Error)]
pub enum PlayError {
    #[error("the pilot refused the primitive: {0}")]
    Refused(#[from] ControlError),
    #[error("the pilot launched nothing for primitive {0}")]
    NotLaunched(String),
}

/// What the core asked to record, each with the simulated instant it did.
pub type Records = Vec<(Instant, RecordEvent)>;

/// A primitive [`play`]ed: the runner's result and what the core recorded on
/// the way (its start and, as the daemon would write them, the poses it was
/// given).
#[derive(Debug)]
pub struct Played {
    pub run: RunResult,
    pub records: Records,
}

/// Plays the core's primitive `name` as `POST /primitives/{name}/run` does: `seen`
/// (the camera's pose before it, `None` when the robot was not seen) goes in as
/// a sample, the core launches the primitive, the daemon's executor plays it
/// through the daemon's supervisor, the core is told it ended, and the
/// simulator's clock runs to the end of the settle tail the core waits for.
/// The caller then measures the robot and hands that pose over with
/// [`seen_after`], from which the core measures the primitive. The core must be
/// idle, with the link up.
pub fn play(
    core: &mut PilotCore,
    runner: &mut SimRunner,
    clock: &SimClock,
    name: &str,
    seen: Option<Pose2>,
) -> Result<Played, PlayError> {
    let now = runner.now_ms();
    if let Some(pose) = seen {
        core.handle(Input::Sample(sample(pose, clock.at(now))), clock.at(now));
    }
    core.run_primitive(name, clock.at(now))?;
    let mut records = Records::new();
    let mut launch = None;
    for o in core.drain() {
        match o {
            Output::Launch(l) => launch = Some(l),
            Output::Record(r) => records.push((clock.at(now), r)),
            _ => {}
        }
    }
    let Some(l) = launch else {
        return Err(PlayError::NotLaunched(name.to_string()));
    };
    let done = runner.execute(&l.primitive);
    let now = runner.now_ms();
    core.handle(
        Input::FlightEnded(FlightEnd {
            outcome: done.execution.outcome.clone(),
        }),
        clock.at(now),
    );
    if let Some(due) = core.next_due() {
        let wait = due.saturating_duration_since(clock.at(now)).as_millis() as u64;
        if wait > 0 {
            runner.idle(wait);
        }
    }
    records.extend(recorded(core, clock.at(now)));
    Ok(Played {
        run: runner.result(&l.primitive, done),
        records,
    })
}

/// The camera's pose after a [`play`]ed primitive (`None`: not seen), from
/// which the core measures it; what the core recorded on it (the pose, the
/// primitive with its measured displacement).
pub fn seen_after(
    core: &mut PilotCore,
    runner: &SimRunner,
    clock: &SimClock,
    seen: Option<Pose2>,
) -> Records {
    let now = clock.at(runner.now_ms());
    if let Some(pose) = seen {
        core.handle(Input::Sample(sample(pose, now)), now);
    }
    recorded(core, now)
}

/// The core's records since the last drain, at `at`; its other outputs have
/// nothing to do on the simulator (no launch is pending between turns).
fn recorded(core: &mut PilotCore, at: Instant) -> Records {
    core.drain()
        .into_iter()
        .filter_map(|o| match o {
            Output::Record(r) => Some((at, r)),
            _ => None,
        })
        .collect()
}

fn sample(pose: Pose2, at: Instant) -> Sample {
    Sample {
        captured_at: at,
        robot: Some((pose, 1.0)),
        goal: None,
    }
}

/// The goal's result once it ended.
fn ended(core: &PilotCore, id: u64) -> Option<GoalRecord> {
    core.mission()
        .history()
        .iter()
        .rev()
        .find(|r| r.id == id)
        .cloned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::primitives::executor::RunOutcome;

    /// A manual primitive through the core on the simulated clock: launched
    /// by the core, played to its closing all-off, its settle tail waited out
    /// as the core asked (the time from its first command is the library's
    /// duration), then measured by the core from the pose handed over after it;
    /// a second one while the first still flies is impossible by construction
    /// (play returns idle), and an unknown name is the core's refusal.
    #[test]
    fn play_runs_a_manual_primitive_through_the_core_and_waits_its_tail() {
        let config =
            crate::config::Config::load(std::path::Path::new("config/sim.toml")).expect("config");
        let library = crate::config::load_checked(&config).expect("library");
        let mut runner = SimRunner::new(&config.sim, &config.tank, &config.safety, 3)
            .expect("the simulated robot");
        let clock = SimClock::new();
        let mut core = manual_core(&config, &library, &clock, &runner).expect("core");
        let p = &library.primitives[0];
        let before = runner.sim().true_pose();
        let played = play(&mut core, &mut runner, &clock, &p.name, Some(before)).expect("played");
        assert!(played.records.iter().any(
            |(_, r)| matches!(r, RecordEvent::PrimitiveStart { name, .. } if *name == p.name)
        ));
        let out = played.run;
        assert_eq!(out.execution.outcome, RunOutcome::Completed);
        assert!(out.execution.all_off_acked);
        assert!(out.outcome.trips.is_empty(), "{:?}", out.outcome.trips);
        assert!(
            (out.outcome.duration_s - f64::from(p.duration_ms()) / 1000.0).abs() < 0.06,
            "from the first command to the end of the tail: {} s against {} ms",
            out.outcome.duration_s,
            p.duration_ms()
        );
        assert!(!core.primitive_running());
        assert!(core.measuring(), "the core waits for the pose after it");
        let after = runner.sim().true_pose();
        let records = seen_after(&mut core, &runner, &clock, Some(after));
        assert!(records.iter().any(|(_, r)| matches!(
            r,
            RecordEvent::Primitive {
                measured_m: Some(_),
                ..
            }
        )));
        assert!(!core.measuring());
        let view = core.view(clock.at(runner.now_ms()));
        let last = view.last_primitive.expect("the core recorded it");
        assert_eq!(last.name, p.name);
        let measured = last.measured_m.expect("measured from the pose after it");
        let moved = after.position - before.position;
        assert!((measured[0] - moved.x).abs() < 1e-9 && (measured[1] - moved.y).abs() < 1e-9);
        assert!(
            moved.norm() > 0.005,
            "the primitive moved the robot {moved:?}"
        );
        assert!(matches!(
            play(&mut core, &mut runner, &clock, "no-such", None),
            Err(PlayError::Refused(ControlError::UnknownPrimitive { .. }))
        ));
    }
}
