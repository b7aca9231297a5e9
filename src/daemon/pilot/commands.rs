//! The pilot's answers to the commands HTTP (and SIGHUP) send through the
//! [`crate::control::ControlHandle`]: goal, stop and resume, a manual primitive,
//! recalibration, the primitive list, and the library reload. Each asks the
//! [`crate::control::Mission`] first and applies its effects; the reply goes out
//! after the status is published, so the caller's next `GET /status` shows it.
//!
//! It must not time masks or touch the link beyond an all-off (the executor
//! and the safety supervisor do the rest).

use tracing::{info, warn};

use super::Pilot;
use std::time::Instant;

use crate::control::{ControlCmd, ControlError, Effects, Event, PrimitiveInfo};
use crate::link::LinkState;
use crate::planner::{self, LearnedModel, Navigator, PlannerKind};
use crate::primitives::validate::ReloadError;
use crate::recorder::RecordEvent;

impl Pilot {
    fn primitive_infos(&self) -> Vec<PrimitiveInfo> {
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

    pub(super) async fn on_command(&mut self, cmd: ControlCmd) {
        self.handle_command(cmd).await;
    }

    /// Publishes the status, then answers: the caller's next `GET /status` (and the
    /// command's own answer) already shows the command's effect.
    fn reply<T>(&self, reply: tokio::sync::oneshot::Sender<T>, value: T) {
        self.publish();
        let _ = reply.send(value);
    }

    async fn handle_command(&mut self, cmd: ControlCmd) {
        match cmd {
            ControlCmd::SetGoal(goal, tag, reply) => {
                let r = self
                    .decide(Event::SetGoal(goal, tag))
                    .await
                    .map(|()| self.mission.goal_id().unwrap_or(0));
                if let Ok(id) = r {
                    info!(?goal, id, "goal set");
                }
                self.reply(reply, r);
            }
            ControlCmd::SetMission(m, reply) => {
                let n = m.waypoints.len();
                let r = self
                    .decide(Event::SetMission {
                        waypoints: m.waypoints,
                        looped: m.looped,
                        tag: m.tag,
                    })
                    .await
                    .map(|()| self.mission.goal_id().unwrap_or(0));
                if let Ok(id) = r {
                    info!(waypoints = n, id, "mission set");
                }
                self.reply(reply, r);
            }
            ControlCmd::ClearGoal(reply) => {
                let r = self.decide(Event::Cancel).await;
                self.reply(reply, r);
            }
            ControlCmd::Stop(reply) => {
                warn!("e-stop");
                self.parts.safety.estop();
                match self.mission.decide(Event::Stop, Instant::now()) {
                    Ok(fx) if self.flight.is_some() => self.apply(fx).await,
                    // The direct all-off below is enough.
                    Ok(fx) => {
                        self.apply(Effects {
                            all_off: false,
                            ..fx
                        })
                        .await
                    }
                    Err(e) => warn!("e-stop: {e}"),
                }
                // Straight to the link too: the fastest path to all-off.
                let link = self.parts.link.clone();
                tokio::spawn(async move {
                    if let Err(e) = link.all_off().await {
                        warn!("e-stop all-off: {e}");
                    }
                });
                self.reply(reply, Ok(()));
            }
            ControlCmd::Resume(reply) => {
                let r = self.decide(Event::Resume).await.map(|()| {
                    self.parts.safety.resume();
                    info!("e-stop released");
                });
                self.reply(reply, r);
            }
            ControlCmd::RunPrimitive(name, reply) => {
                let Some(index) = self.library.primitives.iter().position(|p| p.name == name)
                else {
                    let known: Vec<&str> = self
                        .library
                        .primitives
                        .iter()
                        .map(|p| p.name.as_str())
                        .collect();
                    self.reply(
                        reply,
                        Err(ControlError::UnknownPrimitive {
                            name,
                            known: known.join(", "),
                        }),
                    );
                    return;
                };
                if self.flight.is_some() {
                    self.reply(reply, Err(ControlError::Busy));
                    return;
                }
                if self.parts.link.status().borrow().state != LinkState::Up {
                    self.reply(
                        reply,
                        Err(ControlError::Unavailable(
                            "the link to the robot is down".into(),
                        )),
                    );
                    return;
                }
                if let Err(e) = self.mission.decide(Event::BeginManual, Instant::now()) {
                    self.reply(reply, Err(e));
                    return;
                }
                self.parts.recorder.record(RecordEvent::RunStart {
                    label: format!("manual-{name}"),
                    goal: serde_json::Value::Null,
                });
                let before = self.last_pose.map(|p| p.0).unwrap_or_default();
                self.launch(index, before, before);
                self.reply(reply, Ok(()));
            }
            ControlCmd::Calibrate(reply) => {
                let r = self.parts.recalibrate.try_send(()).map_err(|_| {
                    ControlError::Unavailable("a recalibration is already pending".into())
                });
                self.reply(reply, r);
            }
            ControlCmd::ListPrimitives(reply) => {
                self.reply(reply, self.primitive_infos());
            }
            ControlCmd::InjectWedge => {
                // The health watchdog must notice (test hook only).
                tracing::warn!("TEST HOOK: the mission actor is wedged");
                loop {
                    std::thread::sleep(std::time::Duration::from_secs(1));
                }
            }
            ControlCmd::InjectStall(d) => {
                tracing::warn!(
                    ms = d.as_millis() as u64,
                    "TEST HOOK: the mission actor stalls"
                );
                std::thread::sleep(d);
            }
            ControlCmd::InjectPanic => {
                // The daemon's supervisor must take the all-off shutdown path.
                panic!("injected fault: the mission actor panics");
            }
            ControlCmd::Planner(kind, reply) => {
                let r = match kind {
                    Some(k) => self.switch_planner(k),
                    None => Ok(self.planner_config.kind),
                };
                self.reply(reply, r);
            }
            ControlCmd::ReloadPrimitives(reply) => {
                let r = self.reload();
                if r.is_ok() {
                    // The planner may have changed under the goal: its leg starts afresh.
                    let _ = self.decide(Event::Reload).await;
                }
                self.reply(reply, r);
            }
        }
    }

    /// Switches the planner (planners A/B). Refused while a goal is set or a
    /// primitive runs. The planner switched away from is kept, with what it
    /// learned, for when it is chosen again; the oracle (simulator truth) is
    /// never available to the daemon.
    fn switch_planner(&mut self, kind: PlannerKind) -> Result<PlannerKind, ControlError> {
        let now = self.planner_config.kind;
        if kind == now {
            return Ok(now);
        }
        if self.mission.goal_id().is_some() || self.flight.is_some() {
            return Err(ControlError::Unavailable(format!(
                "the planner can change only with no goal set and nothing running (planner is \
                 {}); DELETE /goal first",
                now.as_str()
            )));
        }
        let planner = match self.parked.iter().position(|(k, _)| *k == kind) {
            Some(i) => self.parked.swap_remove(i).1,
            None => {
                let nominal = self.library.nominal_models();
                let learned_start = match (&self.learned_state, kind) {
                    (Some(store), PlannerKind::Learned) => store
                        .load_or_prior(&nominal, &self.planner_config.learned)
                        .map(Some)
                        .map_err(|e| ControlError::Unavailable(format!("{e:#}")))?,
                    _ => None,
                };
                planner::build(kind, &nominal, &self.planner_config, learned_start, None)
                    .map_err(ControlError::Unreachable)?
            }
        };
        let mut config = self.planner_config.clone();
        config.kind = kind;
        let old = std::mem::replace(
            &mut self.navigator,
            Navigator::new(planner, &config, self.tank),
        );
        self.parked.push((now, old.into_planner()));
        self.planner_config = config;
        info!(from = now.as_str(), to = kind.as_str(), "planner switched");
        Ok(kind)
    }

    /// Re-reads the library; refused while a primitive runs. When the nominal
    /// models changed, the planner starts again from them (a learned estimate of
    /// the old primitives no longer applies: its file is kept aside, not lost).
    fn reload(&mut self) -> Result<usize, ReloadError> {
        if self.flight.is_some() {
            self.parts.metrics.reloads_refused.inc();
            return Err(ReloadError::Busy);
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
        self.parts.metrics.reloads_applied.inc();
        let (old, new) = (self.library.nominal_models(), lib.nominal_models());
        self.library = lib;
        if old != new {
            // Planners kept from an A/B switch know the old primitives only.
            self.parked.clear();
            if let Some(store) = &self.learned_state {
                store.set_aside();
            }
            let learned_start = (self.planner_config.kind == PlannerKind::Learned)
                .then(|| LearnedModel::new(&new, &self.planner_config.learned));
            match planner::build(
                self.planner_config.kind,
                &new,
                &self.planner_config,
                learned_start,
                None,
            ) {
                Ok(p) => {
                    self.navigator = Navigator::new(p, &self.planner_config, self.tank);
                    info!("planner restarted from the new nominal models");
                }
                Err(e) => warn!("planner kept: {e}"),
            }
        }
        Ok(self.library.primitives.len())
    }
}
