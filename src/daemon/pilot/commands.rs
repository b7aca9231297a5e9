//! The pilot shell's commands: each [`ControlCmd`] from the HTTP, Zenoh and
//! Foxglove handles goes to the core with the time it came, and its reply goes
//! out after the core's outputs were performed and the status published (so
//! the caller's next `GET /status` already shows it). The two commands that
//! touch a file, a planner switch to `learned` (its estimate) and a library
//! reload, read it here, through their stores.
//!
//! It decides nothing the core decides: the rules (goal checks, busy, refused
//! while running) are the core's; this file only carries them out.

use std::time::Instant;

use tracing::info;

use super::Pilot;
use crate::control::{ControlCmd, ControlError};
use crate::metrics::Metrics;
use crate::planner::PlannerKind;
use crate::primitives::validate::ReloadError;

impl Pilot {
    pub(super) fn on_command(&mut self, cmd: ControlCmd) {
        let now = Instant::now();
        match cmd {
            ControlCmd::SetGoal(goal, tag, reply) => {
                let r = self.core.set_goal(goal, tag, now);
                if let Ok(id) = r {
                    info!(?goal, id, "goal set");
                }
                self.reply(reply, r);
            }
            ControlCmd::SetMission(m, reply) => {
                let n = m.waypoints.len();
                let r = self.core.set_mission(m, now);
                if let Ok(id) = r {
                    info!(waypoints = n, id, "mission set");
                }
                self.reply(reply, r);
            }
            ControlCmd::ClearGoal(reply) => {
                let r = self.core.clear_goal(now);
                self.reply(reply, r);
            }
            ControlCmd::Stop(pull, reply) => {
                // The handle's direct path has pulled the e-stop line and sent
                // all-off already (`pull`); without one the line is pulled here.
                // The supervisor latches at the flight's next poll (in
                // `perform`, before the core's abort is carried out).
                let pull = pull.unwrap_or_else(|| self.parts.estop.trip());
                self.parts.estop.take(pull);
                self.core.stop(now);
                self.reply(reply, Ok(()));
            }
            ControlCmd::Resume(reply) => {
                let r = self.core.resume(now);
                // Only the pulls whose stops were taken are released: a newer
                // stop, still queued behind this resume, keeps the line pulled
                // and the supervisor latched until a resume after it.
                if r.is_ok() && self.parts.estop.release() {
                    self.safety.resume();
                }
                self.reply(reply, r);
            }
            ControlCmd::RunPrimitive(name, reply) => {
                let r = self.core.run_primitive(&name, now);
                self.reply(reply, r);
            }
            ControlCmd::Calibrate(reply) => {
                let r = self.parts.recalibrate.try_send(()).map_err(|_| {
                    ControlError::Unavailable("a recalibration is already pending".into())
                });
                self.reply(reply, r);
            }
            ControlCmd::ListPrimitives(reply) => {
                let list = self.core.primitive_infos();
                self.reply(reply, list);
            }
            ControlCmd::Planner(kind, reply) => {
                let r = match kind {
                    Some(k) => self.switch_planner(k),
                    None => Ok(self.core.planner_kind()),
                };
                self.reply(reply, r);
            }
            ControlCmd::ReloadPrimitives(reply) => {
                let r = self.reload(now);
                self.reply(reply, r);
            }
            ControlCmd::StartTrial(plan, reply) => {
                let r = self.core.start_trial(plan, now);
                self.reply(reply, r);
            }
            ControlCmd::TrialStatus(reply) => {
                let v = self.core.trial_view(now);
                self.reply(reply, v);
            }
            ControlCmd::CancelTrial(reply) => {
                let v = self.core.cancel_trial(now);
                self.reply(reply, v);
            }
        }
    }

    /// Planners A/B: the learned planner, new, starts from its file.
    fn switch_planner(&mut self, kind: PlannerKind) -> Result<PlannerKind, ControlError> {
        if let Some(e) = self.core.planner_switch_refused() {
            return Err(e);
        }
        let learned_start = match (&self.learned, kind) {
            (Some(store), PlannerKind::Learned) if !self.core.has_parked(kind) => Some(
                store
                    .load_or_prior(
                        &self.core.library().nominal_models(),
                        &self.planner_config.learned,
                    )
                    .map_err(|e| ControlError::Unavailable(format!("{e:#}")))?,
            ),
            _ => None,
        };
        self.core.switch_planner(kind, learned_start)
    }

    /// Re-reads the library; refused while a primitive runs (the old one stays).
    fn reload(&mut self, now: Instant) -> Result<usize, ReloadError> {
        let refused = |m: &Metrics| {
            m.reloads_refused.inc();
            Err(ReloadError::Busy)
        };
        if self.core.primitive_running() {
            return refused(&self.parts.metrics);
        }
        let lib = match self.store.reload_default() {
            Ok(lib) => lib,
            Err(e) => {
                match e {
                    ReloadError::Busy => self.parts.metrics.reloads_refused.inc(),
                    ReloadError::Invalid(_) => self.parts.metrics.reloads_invalid.inc(),
                }
                return Err(e);
            }
        };
        match self.core.install_library(lib, now) {
            Ok(n) => {
                self.parts.metrics.reloads_applied.inc();
                Ok(n)
            }
            Err(_) => refused(&self.parts.metrics),
        }
    }
}
