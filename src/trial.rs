//! A trial of primitives that are not the pilot's own library (rig mode of
//! `learn-primitives`, `POST /trial`): what was asked ([`TrialPlan`]), the
//! iterations the camera measured ([`TrialIteration`]), each primitive's
//! figures over them ([`TrialPrimitive`]: mean displacement, spread, cycle,
//! direction against the trial library's own model, speed along it) and the
//! trial's end ([`TrialState`]), as `GET /trial` serves them ([`TrialView`]).
//!
//! It owns the bookkeeping and the arithmetic only. It must not launch, abort or
//! time anything: the pilot core plays each iteration as a manual primitive
//! through the executor and the safety supervisor (`PilotCore::start_trial`)
//! and reports here what the camera saw. A trial library never becomes the
//! pilot's library.

use std::time::Instant;

use serde::Serialize;
use utoipa::ToSchema;

use crate::geometry::{wrap_angle, Pose2, Vec2};
use crate::primitives::{Primitive, PrimitiveLibrary};
use crate::safety::SafetyConfig;

/// Back-to-back iterations of each primitive a request may ask for.
pub const MAX_TRIAL_ITERATIONS: u32 = 5;
/// Iterations in all of one request (primitives times iterations): a request
/// moves the robot for at most about a minute.
pub const MAX_TRIAL_RUNS: usize = 25;
/// Primitives a trial library may define (its validation is bounded by it).
pub const MAX_TRIAL_PRIMITIVES: usize = 10;
/// A trial iteration whose measuring pose has not come this long after its
/// settle tail ends the trial (the camera lost the robot), milliseconds.
pub const TRIAL_POSE_WAIT_MS: u64 = 5_000;

/// What to run: these primitives (of a validated trial library), each
/// `iterations` times, in turn (`a b c a b c ...`), back to back.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialPlan {
    pub primitives: Vec<Primitive>,
    pub iterations: u32,
}

impl TrialPlan {
    /// Every iteration in order, as indices into `primitives`.
    pub fn order(&self) -> Vec<usize> {
        (0..self.iterations)
            .flat_map(|_| 0..self.primitives.len())
            .collect()
    }
}

/// Where a trial is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TrialState {
    /// Iterations are being played and measured.
    Running,
    /// Every iteration ran and was measured.
    Completed,
    /// `DELETE /trial`, `DELETE /goal` or a new goal ended it.
    Cancelled,
    /// The e-stop ended it (every SMA off, latched).
    Estop,
    /// An iteration did not complete (fault, link, cooling) or the camera lost
    /// the robot; `reason` says which.
    Failed,
}

/// One iteration as the camera measured it (world frame).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialIteration {
    pub primitive: String,
    /// 0-based round.
    pub round: u32,
    /// The camera pose at launch: x, y (m) and heading (deg).
    pub start: [f64; 3],
    /// The first camera pose captured after the settle tail.
    pub end: [f64; 3],
    /// The displacement in the robot's frame at launch (the frame the model's
    /// direction is given in), cm.
    pub displacement_body_cm: [f64; 2],
    /// Its length, cm.
    pub distance_cm: f64,
    /// From the launch to the measuring pose's capture: the primitive, any
    /// cooling wait of the executor, the settle tail and the next frame, s.
    pub cycle_s: f64,
    /// The executor's outcome (`completed`, `cancelled`, `faulted:...`).
    pub outcome: String,
}

/// One primitive's figures over its measured iterations.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialPrimitive {
    pub name: String,
    /// The direction the trial library's model gives it (relative to the
    /// heading), deg.
    pub nominal_phi_deg: f64,
    /// Iterations measured.
    pub measured: usize,
    /// Mean and spread of the distance per iteration, cm.
    pub mean_cm: Option<f64>,
    pub std_cm: Option<f64>,
    /// Mean cycle, s.
    pub cycle_s: Option<f64>,
    /// The mean displacement's direction (robot frame) less `nominal_phi_deg`.
    pub direction_error_deg: Option<f64>,
    /// `mean_cm * cos(direction_error) / cycle_s`: speed along the model's
    /// direction, cm/s.
    pub speed_cm_s: Option<f64>,
}

/// `GET /trial`: the current or last trial.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialView {
    pub id: u64,
    pub state: TrialState,
    /// Why it ended, when not `completed`.
    pub reason: Option<String>,
    /// Iterations asked for, and measured so far.
    pub planned: usize,
    pub measured: usize,
    pub primitives: Vec<TrialPrimitive>,
    pub iterations: Vec<TrialIteration>,
    /// Since the trial started (to its end once ended), s.
    pub elapsed_s: f64,
}

/// A trial in the core: the plan, what was measured, how it ended.
#[derive(Debug, Clone)]
pub(super) struct TrialRun {
    pub id: u64,
    pub plan: TrialPlan,
    order: Vec<usize>,
    /// Iterations launched.
    pub launched: usize,
    pub iterations: Vec<TrialIteration>,
    pub state: TrialState,
    pub reason: Option<String>,
    started: Instant,
    ended: Option<Instant>,
}

impl TrialRun {
    pub fn new(id: u64, plan: TrialPlan, now: Instant) -> Self {
        Self {
            id,
            order: plan.order(),
            plan,
            launched: 0,
            iterations: Vec::new(),
            state: TrialState::Running,
            reason: None,
            started: now,
            ended: None,
        }
    }

    pub fn running(&self) -> bool {
        self.state == TrialState::Running
    }

    /// The next iteration to launch: its index in the plan, when one is left.
    pub fn next(&self) -> Option<usize> {
        self.order.get(self.launched).copied()
    }

    /// Every iteration launched has been measured and none is left.
    pub fn all_measured(&self) -> bool {
        self.iterations.len() >= self.order.len()
    }

    pub fn end(&mut self, state: TrialState, reason: Option<String>, now: Instant) {
        if self.running() {
            self.state = state;
            self.reason = reason;
            self.ended = Some(now);
        }
    }

    /// Records iteration `index` (into the plan) as the camera saw it.
    pub fn measured(
        &mut self,
        index: usize,
        before: Pose2,
        after: Pose2,
        cycle_s: f64,
        outcome: String,
    ) {
        let Some(p) = self.plan.primitives.get(index) else {
            return;
        };
        let round = self
            .iterations
            .iter()
            .filter(|i| i.primitive == p.name)
            .count() as u32;
        let body = before.displacement_in_body(after) * 100.0;
        self.iterations.push(TrialIteration {
            primitive: p.name.clone(),
            round,
            start: before.xy_deg(),
            end: after.xy_deg(),
            displacement_body_cm: [body.x, body.y],
            distance_cm: body.norm(),
            cycle_s,
            outcome,
        });
    }

    pub fn view(&self, now: Instant) -> TrialView {
        let end = self.ended.unwrap_or(now);
        TrialView {
            id: self.id,
            state: self.state,
            reason: self.reason.clone(),
            planned: self.order.len(),
            measured: self.iterations.len(),
            primitives: self
                .plan
                .primitives
                .iter()
                .map(|p| figures(p, &self.iterations))
                .collect(),
            iterations: self.iterations.clone(),
            elapsed_s: end.saturating_duration_since(self.started).as_secs_f64(),
        }
    }
}

/// `p`'s figures over the iterations of it among `iterations`.
pub fn figures(p: &Primitive, iterations: &[TrialIteration]) -> TrialPrimitive {
    let mine: Vec<&TrialIteration> = iterations
        .iter()
        .filter(|i| i.primitive == p.name)
        .collect();
    let dist: Vec<f64> = mine.iter().map(|i| i.distance_cm).collect();
    let cycle: Vec<f64> = mine.iter().map(|i| i.cycle_s).collect();
    let sum = mine.iter().fold(Vec2::new(0.0, 0.0), |s, i| {
        s + Vec2::new(i.displacement_body_cm[0], i.displacement_body_cm[1])
    });
    let some = !mine.is_empty();
    let mean_cm = some.then(|| crate::stats::mean(&dist));
    let cycle_s = some.then(|| crate::stats::mean(&cycle));
    let direction = (some && sum.norm() > 0.0)
        .then(|| wrap_angle(sum.angle() - p.nominal.phi_deg.to_radians()).to_degrees());
    let speed = match (mean_cm, cycle_s) {
        (Some(m), Some(c)) => Some(m * direction.unwrap_or(90.0).to_radians().cos() / c.max(1e-3)),
        _ => None,
    };
    TrialPrimitive {
        name: p.name.clone(),
        nominal_phi_deg: p.nominal.phi_deg,
        measured: mine.len(),
        mean_cm,
        std_cm: some.then(|| crate::stats::std_dev(&dist)),
        cycle_s,
        direction_error_deg: direction,
        speed_cm_s: speed,
    }
}

/// The name a trial library's messages give it (it is no file).
pub const TRIAL_LIBRARY_NAME: &str = "trial library";

/// A trial library's text through the daemon's own loader and safety
/// validation ([`PrimitiveLibrary::parse`], then
/// [`crate::primitives::validate::validate_library`] against `limits`, the
/// daemon's `[safety]`): the library, or the loader's or validation's message
/// (line, primitive, step and the rule it breaks).
pub fn load_library(text: &str, limits: &SafetyConfig) -> Result<PrimitiveLibrary, String> {
    let lib = PrimitiveLibrary::parse(std::path::Path::new(TRIAL_LIBRARY_NAME), text)
        .map_err(|e| e.to_string())?;
    if lib.primitives.len() > MAX_TRIAL_PRIMITIVES {
        return Err(format!(
            "a trial library defines at most {MAX_TRIAL_PRIMITIVES} primitives, this one {}",
            lib.primitives.len()
        ));
    }
    crate::primitives::validate::validate_library(&lib, limits).map_err(|e| e.to_string())?;
    Ok(lib)
}

/// The plan of `names` (all of `lib`'s primitives when `None`) at
/// `iterations` each, or why it cannot run (an unknown or repeated name, the
/// bounds).
pub fn plan(
    lib: &PrimitiveLibrary,
    names: Option<&[String]>,
    iterations: u32,
) -> Result<TrialPlan, String> {
    if !(1..=MAX_TRIAL_ITERATIONS).contains(&iterations) {
        return Err(format!(
            "iterations must be 1 to {MAX_TRIAL_ITERATIONS}, got {iterations}"
        ));
    }
    let primitives = match names {
        None => lib.primitives.clone(),
        Some([]) => return Err("primitives: name at least one (or leave it out for all)".into()),
        Some(names) => {
            let mut out: Vec<Primitive> = Vec::with_capacity(names.len());
            for n in names {
                if out.iter().any(|p| &p.name == n) {
                    return Err(format!("primitives: `{n}` is named twice"));
                }
                let p = lib.get(n).ok_or_else(|| {
                    let known: Vec<&str> = lib.primitives.iter().map(|p| p.name.as_str()).collect();
                    format!(
                        "primitives: the trial library has no `{n}`; it has {}",
                        known.join(", ")
                    )
                })?;
                out.push(p.clone());
            }
            out
        }
    };
    let runs = primitives.len() * iterations as usize;
    if runs > MAX_TRIAL_RUNS {
        return Err(format!(
            "{} primitives x {iterations} iterations = {runs} iterations; a trial runs at most              {MAX_TRIAL_RUNS} (split it)",
            primitives.len()
        ));
    }
    Ok(TrialPlan {
        primitives,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn library() -> PrimitiveLibrary {
        PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml")).expect("library")
    }

    #[test]
    fn iterations_come_in_turn_and_are_measured_in_the_robot_frame() {
        let lib = library();
        let plan = TrialPlan {
            primitives: lib.primitives[..2].to_vec(),
            iterations: 2,
        };
        assert_eq!(plan.order(), vec![0, 1, 0, 1]);
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut t = TrialRun::new(3, plan, at(0.0));
        assert_eq!(t.next(), Some(0));
        let phi = lib.primitives[0].nominal.phi_deg.to_radians();
        // Heading 90 deg, 2 cm along the model's direction in the robot frame.
        let theta = std::f64::consts::FRAC_PI_2;
        let before = Pose2::new(0.1, 0.0, theta);
        let step = Vec2::new(phi.cos(), phi.sin()).rotated(theta) * 0.02;
        let after = Pose2::new(0.1 + step.x, step.y, theta);
        for _ in 0..2 {
            t.launched += 1;
            t.measured(0, before, after, 2.0, "completed".into());
            t.launched += 1;
        }
        let v = t.view(at(5.0));
        let f = &v.primitives[0];
        assert_eq!((f.measured, v.measured, v.planned), (2, 2, 4));
        assert!((f.mean_cm.unwrap() - 2.0).abs() < 1e-9, "{f:?}");
        assert!(f.direction_error_deg.unwrap().abs() < 1e-6, "{f:?}");
        assert!((f.speed_cm_s.unwrap() - 1.0).abs() < 1e-9, "{f:?}");
        assert_eq!(v.iterations[1].round, 1);
        assert_eq!(v.primitives[1].mean_cm, None);
        assert_eq!(v.state, TrialState::Running);
        t.end(TrialState::Estop, Some("e-stop".into()), at(6.0));
        t.end(TrialState::Completed, None, at(7.0));
        let v = t.view(at(9.0));
        assert_eq!(v.state, TrialState::Estop, "the first end stands");
        assert!((v.elapsed_s - 6.0).abs() < 1e-9);
    }

    /// The paper's gait with every time scaled by 0.4 breaks the 70 % duty
    /// limit: refused with the validation's own message, like at start-up.
    #[test]
    fn a_trial_library_goes_through_the_daemons_checks() {
        // The shipped `[safety]` is the default one.
        let limits = SafetyConfig::default();
        let text = std::fs::read_to_string("config/primitives.toml").expect("library");
        let lib = load_library(&text, &limits).expect("the paper's gait passes");
        let fast = crate::primitives::scaled_text(&text, 0.4);
        let e = load_library(&fast, &limits).unwrap_err();
        assert!(
            e.contains("max_duty_percent") && e.contains(TRIAL_LIBRARY_NAME),
            "{e}"
        );
        let bad = load_library("[[primitives]]\nname = 3\n", &limits).unwrap_err();
        assert!(bad.contains(TRIAL_LIBRARY_NAME), "{bad}");
        let names = ["lead0".to_string(), "lead2".to_string()];
        let p = plan(&lib, Some(&names), 3).expect("a plan");
        assert_eq!(p.order(), vec![0, 1, 0, 1, 0, 1]);
        assert_eq!(p.primitives[1].name, "lead2");
        for (names, it, needle) in [
            (Some(&["nope".to_string()][..]), 1, "no `nope`"),
            (
                Some(&["lead0".to_string(), "lead0".to_string()][..]),
                1,
                "twice",
            ),
            (Some(&[][..]), 1, "at least one"),
            (None, 0, "iterations"),
            (None, 6, "iterations"),
        ] {
            let e = plan(&lib, names, it).unwrap_err();
            assert!(e.contains(needle), "{e}");
        }
        assert_eq!(plan(&lib, None, 5).map(|p| p.order().len()), Ok(25));
    }
}
