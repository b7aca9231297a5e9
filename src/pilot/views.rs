//! What the pilot core shows without changing: the library's primitives as
//! `GET /primitives` lists them, the goal's point and ETA, the next time it has
//! something due, and its part of the status document ([`CoreView`]). Nothing
//! here changes the core or reads a clock.

use super::*;

impl PilotCore {
    /// `GET /primitives`.
    pub fn primitive_infos(&self) -> Vec<PrimitiveInfo> {
        self.library
            .primitives
            .iter()
            .map(|p| PrimitiveInfo {
                name: p.name.clone(),
                phi_deg: p.nominal.phi_deg,
                displacement_m: p.nominal.r_m,
                duration_s: f64::from(p.duration_ms()) / 1000.0,
                steps: p.steps.len(),
            })
            .collect()
    }

    pub(super) fn primitive_names(&self) -> Vec<&str> {
        self.library
            .primitives
            .iter()
            .map(|p| p.name.as_str())
            .collect()
    }

    /// The primitive a flight plays: the library's, or the trial's.
    pub(super) fn flown(&self, f: &Flight) -> Option<&Primitive> {
        match f.trial {
            Some(id) => {
                let t = self.trial.as_ref().filter(|t| t.id == id)?;
                t.plan.primitives.get(f.index)
            }
            None => self.library.primitives.get(f.index),
        }
    }

    pub fn library(&self) -> &Arc<PrimitiveLibrary> {
        &self.library
    }

    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    pub fn navigator(&self) -> &Navigator {
        &self.navigator
    }

    /// The learned estimate, when the planner learns.
    pub fn learned_model(&self) -> Option<&LearnedModel> {
        self.navigator.planner().learned_model()
    }

    /// The next time something is due without any input: a rest's end, a
    /// waypoint's dwell, a primitive's settle tail (for a driver on a simulated
    /// clock, which ticks then).
    pub fn next_due(&self) -> Option<Instant> {
        let rest = self.rest.map(|r| r.until);
        let settle = self.measuring.as_ref().map(|m| m.settled_at);
        let dwell = self.mission.dwell_until();
        [rest, settle, dwell].into_iter().flatten().min()
    }

    /// The active point: the goal, the active waypoint, or the followed marker
    /// where it was last seen.
    pub fn goal_point(&self) -> Option<Vec2> {
        self.goal_point_with(self.last_sample.as_ref())
    }

    pub(super) fn goal_point_with(&self, sample: Option<&Sample>) -> Option<Vec2> {
        match self.mission.goal()? {
            GoalSpec::Point { x_m, y_m } => Some(Vec2::new(x_m, y_m)),
            GoalSpec::Follow { .. } => sample.and_then(|s| s.goal),
        }
    }

    /// Time to the active point from the planner's model: distance over the
    /// best primitive's mean step, times the time one primitive takes.
    pub fn eta_s(&self) -> Option<f64> {
        let goal = self.goal_point()?;
        let fix = self.last_pose?;
        let step = self
            .navigator
            .planner()
            .model()
            .iter()
            .map(|e| e.displacement_in_body.norm())
            .fold(0.0_f64, f64::max);
        let gap = (fix.pose.position.distance(goal) - self.mission.tolerance_m()).max(0.0);
        (step > 1e-6).then(|| (gap / step).ceil() * self.settings.planner.primitive_time_s)
    }

    /// What the status document shows, at `now`.
    pub fn view(&self, now: Instant) -> CoreView<'_> {
        CoreView {
            state: self.mission.state(),
            feedback: self.mission.feedback(now, self.eta_s()),
            goals: self.mission.history(),
            goal: self.mission.goal(),
            goal_point: self.goal_point(),
            estop: self.mission.estop(),
            last_pose: self.last_pose,
            primitives_run: self.primitives_run,
            last_primitive: self.last_primitive.as_ref(),
            primitive_running: self.flight.is_some(),
        }
    }
}
