//! The pilot core playing a trial (`POST /trial`): each iteration of the trial's
//! library as a manual primitive when nothing flies or waits to be measured, its
//! measurement, the trial's end (done, cancelled, or the robot off the tank's
//! safe area) and its view for `GET /trial`. The trial's contract is in
//! [`crate::trial`]; this must not validate a library (the daemon did before the
//! trial began) nor read a clock.

use super::*;

impl PilotCore {
    /// The running trial's next iteration, when nothing flies or waits to be
    /// measured: a manual primitive of the trial's library (the mission shows
    /// `manual`) for `decide` to launch, or the trial's end once every
    /// iteration is measured.
    pub(super) fn trial_next(&mut self, now: Instant) -> Option<Takeoff> {
        if self.flight.is_some() || self.measuring.is_some() {
            return None;
        }
        let t = self.trial.as_mut().filter(|t| t.running())?;
        let Some(index) = t.next() else {
            if t.all_measured() {
                t.end(TrialState::Completed, None, now);
                self.trial_ended("trial completed");
            }
            return None;
        };
        let primitive = t.plan.primitives.get(index).cloned()?;
        if let Err(e) = self.try_mission(Event::BeginManual, now) {
            self.end_trial(
                TrialState::Failed,
                format!("the robot may not move: {e}"),
                now,
            );
            return None;
        }
        let id = self.trial.as_mut().map(|t| {
            t.launched += 1;
            t.id
        })?;
        let before = self.last_pose.map(|p| p.pose).unwrap_or_default();
        Some(Takeoff::manual(primitive, index, before, Some(id), now))
    }

    /// A trial iteration was measured by the camera pose `fix`.
    pub(super) fn trial_measured(
        &mut self,
        f: Flight,
        outcome: String,
        fix: PoseFix,
        now: Instant,
    ) {
        let Some(t) = self
            .trial
            .as_mut()
            .filter(|t| t.running() && f.trial == Some(t.id))
        else {
            return;
        };
        let cycle_s = fix.at.saturating_duration_since(f.started).as_secs_f64();
        let completed = outcome == PrimitiveOutcome::Completed.as_str();
        t.measured(f.index, f.before, fix.pose, cycle_s, outcome.clone());
        if !completed {
            let why = format!(
                "iteration {} did not complete: {outcome}",
                t.iterations.len()
            );
            self.end_trial(TrialState::Failed, why, now);
        }
    }

    /// Ends the running trial (if one runs): the iteration in flight is aborted
    /// (the executor's closing all-off) and the trial's recording ends.
    pub(super) fn end_trial(&mut self, state: TrialState, reason: String, now: Instant) {
        let Some(t) = self.trial.as_mut().filter(|t| t.running()) else {
            return;
        };
        t.end(state, Some(reason.clone()), now);
        if self.flight.is_some_and(|f| f.trial.is_some()) {
            self.out.push(Output::Abort);
        }
        self.trial_ended(&reason);
    }

    pub(super) fn trial_ended(&mut self, reason: &str) {
        if let Some(t) = &self.trial {
            info!(
                trial = t.id,
                measured = t.iterations.len(),
                "trial ended: {reason}"
            );
        }
        self.out.push(Output::Record(RecordEvent::RunEnd {
            reason: reason.to_string(),
        }));
    }

    /// A trial iteration whose measuring pose does not come (the camera lost
    /// the robot) ends the trial.
    pub(super) fn check_trial_pose(&mut self, now: Instant) {
        let late = self.measuring.as_ref().is_some_and(|m| {
            m.flight.trial.is_some()
                && now.saturating_duration_since(m.settled_at)
                    > Duration::from_millis(trial::TRIAL_POSE_WAIT_MS)
        });
        if late {
            self.measuring = None;
            let why = format!(
                "no camera pose of the robot within {} ms of an iteration's end",
                trial::TRIAL_POSE_WAIT_MS
            );
            self.end_trial(TrialState::Failed, why, now);
        }
    }

    /// Whether a trial is running.
    pub fn trial_running(&self) -> bool {
        self.trial.as_ref().is_some_and(|t| t.running())
    }

    /// The current or last trial (`GET /trial`).
    pub fn trial_view(&self, now: Instant) -> Option<TrialView> {
        self.trial.as_ref().map(|t| t.view(now))
    }
}
