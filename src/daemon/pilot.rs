//! The pilot: the mission actor. It owns the [`Mission`] state machine, the planner
//! ([`Navigator`]) and the executor, and runs Algorithm 1's loop on fresh poses:
//! measure, choose, execute (through safety to the link), re-measure, learn. It
//! answers the HTTP API's commands, holds the robot (all-off) when the camera, the
//! pose or the link is lost, publishes the status document, and feeds the recorder.
//!
//! It swaps in a reloaded primitive library (SIGHUP, through the
//! [`PrimitiveStore`], refused while a primitive runs) and persists the learned
//! planner's estimate after every measured primitive, so the next run starts
//! from it.
//!
//! At shutdown it cancels the primitive in flight, commands all-off through the
//! link (acknowledged) and closes the recorder. It must not touch the port or
//! the camera; its only files are the library it reloads and the learned
//! estimate.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use brittlestar_protocol::{AckResult, Mask};
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use super::mission::{
    ControlCmd, ControlError, GoalSpec, HoldReason, Mission, MissionState, PrimitiveInfo,
};
use super::vision_thread::VisionSample;
use crate::config::Config;
use crate::geometry::{Pose2, Vec2};
use crate::http::api::{
    CalibrationView, CameraView, LinkView, PoseView, PrimitiveRun, SafetyView, Status, TankView,
};
use crate::http::metrics::Metrics;
use crate::http::StatusSnapshot;
use crate::link::{LinkEvent, LinkHandle, LinkState, LinkStatus};
use crate::planner::{self, LearnedModel, Navigator, Next, NominalModel, PlannerKind};
use crate::primitives::executor::{
    ExecutionReport, Executor, ExecutorConfig, MaskSink, RunOutcome, SinkAck, SinkError,
};
use crate::primitives::validate::{PrimitiveStore, ReloadError, RunGuard};
use crate::primitives::{Primitive, PrimitiveLibrary};
use crate::recorder::{RecordEvent, RecorderHandle};
use crate::safety::SafetyHandle;

/// Everything the pilot is connected to.
pub struct Parts {
    pub link: LinkHandle,
    pub safety: SafetyHandle,
    pub recorder: RecorderHandle,
    pub metrics: Arc<Metrics>,
    pub vision: watch::Receiver<Option<Arc<VisionSample>>>,
    pub recalibrate: mpsc::Sender<()>,
    pub status: watch::Sender<StatusSnapshot>,
    pub control: mpsc::Receiver<ControlCmd>,
    pub cancel: CancellationToken,
}

/// The executor's sink: the link handle, timing frame-to-mask latency.
pub struct LinkSink {
    link: LinkHandle,
    metrics: Arc<Metrics>,
    recorder: RecorderHandle,
    /// Capture time of the frame the current decision was made on and the time of
    /// the decision; taken by the first acknowledged mask.
    decided_on: Arc<Mutex<Option<(Instant, Instant)>>>,
}

impl MaskSink for LinkSink {
    async fn actuate(
        &mut self,
        supervised: crate::safety::SupervisedMask,
    ) -> Result<SinkAck, SinkError> {
        let (mask, lease_ms): (Mask, u32) = (supervised.mask(), supervised.lease_ms());
        let sent = Instant::now();
        let r = self.link.actuate(supervised).await;
        if let Ok(ack) = &r {
            let taken = self.decided_on.lock().map(|mut g| g.take()).unwrap_or(None);
            if let Some((captured, decided)) = taken {
                // Frame capture to decision, plus the mask's send to ack: the
                // pipeline's latency, without the executor's deliberate cooling wait.
                let latency = decided.saturating_duration_since(captured) + sent.elapsed();
                self.metrics.frame_to_mask.observe(latency);
            }
            self.recorder.record(RecordEvent::Mask {
                seq: ack.seq,
                mask: mask.bits(),
                lease_ms,
                applied: Some(ack.applied.bits()),
                refused: Some(ack.refused.bits()),
                result: format!("{:?}", ack.result),
            });
        }
        map_ack(r)
    }

    async fn all_off(&mut self) -> Result<SinkAck, SinkError> {
        let r = self.link.all_off().await;
        if let Ok(ack) = &r {
            self.recorder.record(RecordEvent::Mask {
                seq: ack.seq,
                mask: 0,
                lease_ms: 0,
                applied: Some(ack.applied.bits()),
                refused: Some(ack.refused.bits()),
                result: format!("{:?}", ack.result),
            });
        }
        map_ack(r)
    }
}

fn map_ack(
    r: Result<brittlestar_protocol::Ack, crate::link::LinkError>,
) -> Result<SinkAck, SinkError> {
    use crate::link::LinkError as E;
    match r {
        Ok(ack) => match ack.result {
            AckResult::Ok | AckResult::Partial => Ok(SinkAck {
                applied: ack.applied,
                refused: ack.refused,
            }),
            other => Err(SinkError::Rejected(format!("{other:?}"))),
        },
        Err(E::Timeout { .. }) => Err(SinkError::Timeout(0)),
        Err(E::Superseded) => Err(SinkError::Rejected("superseded".into())),
        Err(_) => Err(SinkError::LinkDown),
    }
}

struct Flight {
    task: tokio::task::JoinHandle<(Executor<LinkSink>, ExecutionReport)>,
    cancel: CancellationToken,
    primitive: usize,
    before: Pose2,
    predicted: Pose2,
    manual: bool,
    started: Instant,
    /// Keeps library reloads out while the primitive runs.
    _guard: Option<RunGuard>,
}

struct Measured {
    primitive: usize,
    before: Pose2,
    predicted: Pose2,
    ended: Instant,
    outcome: String,
    duration_s: f64,
}

/// The mission actor.
pub struct Pilot {
    mission: Mission,
    store: PrimitiveStore,
    library: Arc<PrimitiveLibrary>,
    navigator: Navigator,
    planner_config: planner::PlannerConfig,
    /// Where the learned estimate persists (`learned` planner only).
    learned_state: Option<PathBuf>,
    executor: Option<Executor<LinkSink>>,
    decided_on: Arc<Mutex<Option<(Instant, Instant)>>>,
    flight: Option<Flight>,
    awaiting_measure: Option<Measured>,
    parts: Parts,
    tank: crate::geometry::Rect,
    pose_timeout: Duration,
    camera_timeout: Duration,
    last_pose: Option<(Pose2, f64, Instant)>,
    last_sample: Option<Arc<VisionSample>>,
    primitives_run: u64,
    last_primitive: Option<PrimitiveRun>,
    port: String,
    started: Instant,
    tolerance_m: f64,
    /// The planner chose to rest before this primitive: launch it then.
    resting: Option<(planner::Choice, Instant)>,
}

/// The status document before anything is known.
pub fn empty_status(port: &str, tank: crate::geometry::Rect) -> Status {
    Status {
        state: MissionState::Idle,
        pose: None,
        goal: None,
        distance_m: None,
        primitives_run: 0,
        last_primitive: None,
        link: LinkView {
            state: "connecting".into(),
            port: port.to_string(),
            ..LinkView::default()
        },
        camera: CameraView {
            state: "starting".into(),
            ..CameraView::default()
        },
        calibration: CalibrationView {
            state: "uncalibrated".into(),
            ..CalibrationView::default()
        },
        safety: SafetyView::default(),
        tank: TankView {
            min_m: [tank.min.x, tank.min.y],
            max_m: [tank.max.x, tank.max.y],
        },
    }
}

impl Pilot {
    /// The pilot over `store`'s library. With the `learned` planner and a
    /// `learned_state_file`, the estimate starts from that file (the nominal
    /// prior if there is none yet); a file that does not fit the library stops
    /// the start-up rather than being overwritten.
    pub fn new(config: &Config, store: PrimitiveStore, parts: Parts) -> anyhow::Result<Self> {
        let library = store.library();
        let nominal = nominal_of(&library);
        let learned_state = match (config.planner.kind, &config.planner.learned_state_file) {
            (PlannerKind::Learned, Some(f)) => Some(config.resolve(f)),
            _ => None,
        };
        let learned_start = match &learned_state {
            Some(path) => Some(
                LearnedModel::load_or_prior(path, &nominal, &config.planner.learned).map_err(
                    |e| {
                        anyhow::anyhow!(
                            "planner.learned_state_file: {e} (move the file away to start \
                             learning afresh)"
                        )
                    },
                )?,
            ),
            None => None,
        };
        if let (Some(path), Some(m)) = (&learned_state, &learned_start) {
            let seen: u32 = (0..m.len()).map(|i| m.observations(i)).sum();
            info!(file = %path.display(), observations = seen, "learned estimate loaded");
        }
        let planner = planner::build(
            config.planner.kind,
            &nominal,
            &config.planner,
            learned_start,
            None,
        )
        .map_err(|e| anyhow::anyhow!("planner: {e}"))?;
        let navigator = Navigator::new(planner, &config.planner, config.tank.floor());
        let decided_on = Arc::new(Mutex::new(None));
        let sink = LinkSink {
            link: parts.link.clone(),
            metrics: parts.metrics.clone(),
            recorder: parts.recorder.clone(),
            decided_on: decided_on.clone(),
        };
        let executor = Executor::new(sink, parts.safety.clone(), ExecutorConfig::default());
        let port = parts.link.status().borrow().port.clone();
        Ok(Self {
            mission: Mission::new(),
            store,
            library,
            navigator,
            planner_config: config.planner.clone(),
            learned_state,
            executor: Some(executor),
            decided_on,
            flight: None,
            awaiting_measure: None,
            tank: config.tank.floor(),
            pose_timeout: Duration::from_millis(u64::from(config.safety.pose_timeout_ms)),
            camera_timeout: Duration::from_millis(
                u64::from(config.safety.pose_timeout_ms).max(500),
            ),
            parts,
            last_pose: None,
            last_sample: None,
            primitives_run: 0,
            last_primitive: None,
            port,
            started: Instant::now(),
            tolerance_m: config.planner.tolerance_m,
            resting: None,
        })
    }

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

    pub async fn run(mut self) {
        let mut link_status = self.parts.link.status();
        let mut link_events = self.parts.link.events();
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                () = self.parts.cancel.cancelled() => break,
                cmd = self.parts.control.recv() => match cmd {
                    Some(cmd) => self.on_command(cmd).await,
                    None => break,
                },
                r = self.parts.vision.changed() => {
                    if r.is_err() { break; }
                    let s = self.parts.vision.borrow_and_update().clone();
                    if let Some(s) = s { self.on_sample(s); }
                }
                r = link_status.changed() => {
                    if r.is_ok() {
                        let up = link_status.borrow_and_update().state == LinkState::Up;
                        if up { self.parts.safety.link_heard(); }
                        let fx = self.mission.set_hold(HoldReason::LinkDown, !up);
                        self.apply(fx).await;
                    }
                }
                ev = link_events.recv() => match ev {
                    Ok(ev) => self.on_link_event(ev).await,
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(_) => {}
                },
                r = async { match self.flight.as_mut() { Some(f) => (&mut f.task).await, None => std::future::pending().await } } => {
                    self.on_flight_done(r);
                }
                _ = tick.tick() => {
                    self.check_holds().await;
                }
            }
            self.step().await;
            self.publish();
        }
        self.shutdown().await;
    }

    async fn shutdown(&mut self) {
        info!("pilot: turning everything off");
        if let Some(f) = self.flight.take() {
            f.cancel.cancel();
            let _ = tokio::time::timeout(Duration::from_millis(500), f.task).await;
        }
        self.parts.safety.shutdown();
        match tokio::time::timeout(Duration::from_millis(600), self.parts.link.all_off()).await {
            Ok(Ok(ack)) => info!(applied = ack.applied.bits(), "all off acknowledged"),
            Ok(Err(e)) => warn!("shutdown all-off: {e}"),
            Err(_) => warn!("shutdown all-off: no answer in time"),
        }
        if self.mission.goal().is_some() || self.mission.manual_running() {
            self.parts.recorder.record(RecordEvent::RunEnd {
                reason: "shutdown".into(),
            });
        }
        self.parts.recorder.close().await;
        self.publish();
    }

    async fn on_link_event(&mut self, ev: LinkEvent) {
        let (kind, detail) = match &ev {
            LinkEvent::Up { robot_version } => ("up", format!("robot protocol {robot_version}")),
            LinkEvent::Lost { reason } => {
                // Safety cut-off: abandon the primitive; the robot's watchdog and the
                // next session's AllOff turn the SMAs off.
                self.parts.safety.link_lost();
                if let Some(f) = &self.flight {
                    f.cancel.cancel();
                }
                ("lost", reason.clone())
            }
            LinkEvent::Trip(t) => (
                "robot_trip",
                format!("{:?} mask {:#07x}", t.reason, t.mask.bits()),
            ),
            LinkEvent::CentralLink { up } => ("central_link", format!("up={up}")),
            LinkEvent::HostSilent { silent_ms } => ("host_silent", format!("{silent_ms} ms")),
            LinkEvent::Acked { .. } => return,
        };
        self.parts.recorder.record(RecordEvent::Link {
            kind: kind.into(),
            detail,
        });
    }

    fn on_sample(&mut self, s: Arc<VisionSample>) {
        if s.robot_detected {
            if let Some((pose, q)) = s.robot {
                self.parts.safety.pose_seen();
                self.last_pose = Some((pose, q, s.captured_at));
                let goal = self.goal_point();
                self.parts.recorder.record(RecordEvent::Pose {
                    x_m: pose.position.x,
                    y_m: pose.position.y,
                    theta_deg: pose.theta_deg(),
                    quality: q,
                    goal_m: goal.map(|g| [g.x, g.y]),
                    state: state_str(self.mission.state()),
                });
            }
        }
        self.last_sample = Some(s);
    }

    fn goal_point(&self) -> Option<Vec2> {
        match self.mission.goal()? {
            GoalSpec::Point { x_m, y_m } => Some(Vec2::new(x_m, y_m)),
            GoalSpec::Follow { .. } => self.last_sample.as_ref().and_then(|s| s.goal),
        }
    }

    async fn check_holds(&mut self) {
        let now = Instant::now();
        let camera_lost = self
            .last_sample
            .as_ref()
            .is_none_or(|s| now.saturating_duration_since(s.captured_at) > self.camera_timeout);
        let pose_stale = self
            .last_pose
            .is_none_or(|(_, _, at)| now.saturating_duration_since(at) > self.pose_timeout);
        let goal_unseen = matches!(self.mission.goal(), Some(GoalSpec::Follow { .. }))
            && self.last_sample.as_ref().is_none_or(|s| s.goal.is_none());
        for (reason, on) in [
            (HoldReason::CameraLost, camera_lost),
            (HoldReason::PoseStale, pose_stale && !camera_lost),
            (HoldReason::GoalUnseen, goal_unseen),
        ] {
            let before = self.mission.holds().contains(&reason);
            let fx = self.mission.set_hold(reason, on);
            if on != before && self.mission.goal().is_some() {
                if on {
                    warn!("holding the robot: {}", reason.as_str());
                } else {
                    info!("resuming: {} cleared", reason.as_str());
                }
            }
            self.apply(fx).await;
        }
    }

    /// Applies a transition's effects.
    async fn apply(&mut self, fx: super::mission::Effects) {
        if let Some(end) = fx.run_ended {
            self.parts.recorder.record(RecordEvent::RunEnd {
                reason: format!("{end:?}").to_lowercase(),
            });
        }
        if fx.all_off {
            if let Some(f) = &self.flight {
                // The executor ends with an acknowledged all-off.
                f.cancel.cancel();
            } else if self.parts.link.status().borrow().state == LinkState::Up {
                let link = self.parts.link.clone();
                tokio::spawn(async move {
                    if let Err(e) = link.all_off().await {
                        warn!("all-off: {e}");
                    }
                });
            }
        }
        if let Some(goal) = fx.run_started {
            self.navigator.restart();
            let label = match goal {
                GoalSpec::Point { .. } => "goal".to_string(),
                GoalSpec::Follow { .. } => "follow".to_string(),
            };
            self.parts.recorder.record(RecordEvent::RunStart {
                label,
                goal: serde_json::to_value(goal).unwrap_or_default(),
            });
            if let Some(p) = goal.point() {
                self.parts.recorder.record(RecordEvent::Goal {
                    x_m: p.x,
                    y_m: p.y,
                    follow: false,
                });
            }
        }
    }

    async fn on_command(&mut self, cmd: ControlCmd) {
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
            ControlCmd::SetGoal(goal, reply) => {
                let r = self.mission.set_goal(goal);
                let r = match r {
                    Ok(fx) => {
                        info!(?goal, "goal set");
                        self.apply(fx).await;
                        Ok(())
                    }
                    Err(e) => Err(e),
                };
                self.reply(reply, r);
            }
            ControlCmd::ClearGoal(reply) => {
                let fx = self.mission.clear_goal();
                self.apply(fx).await;
                self.reply(reply, Ok(()));
            }
            ControlCmd::Stop(reply) => {
                warn!("e-stop");
                self.parts.safety.estop();
                let fx = self.mission.stop();
                if self.flight.is_some() {
                    self.apply(fx).await;
                } else {
                    self.apply(super::mission::Effects {
                        all_off: false,
                        ..fx
                    })
                    .await;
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
                let r = self.mission.resume().map(|_| {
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
                if let Err(e) = self.mission.begin_manual() {
                    self.reply(reply, Err(e));
                    return;
                }
                self.parts.recorder.record(RecordEvent::RunStart {
                    label: format!("manual-{name}"),
                    goal: serde_json::Value::Null,
                });
                let before = self.last_pose.map(|p| p.0).unwrap_or_default();
                self.launch(index, before, before, true);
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
            ControlCmd::InjectPanic => {
                // The daemon's supervisor must take the all-off shutdown path.
                panic!("injected fault: the mission actor panics");
            }
            ControlCmd::ReloadPrimitives(reply) => {
                let r = self.reload();
                self.reply(reply, r);
            }
        }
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
        let (old, new) = (nominal_of(&self.library), nominal_of(&lib));
        self.library = lib;
        if old != new {
            if let Some(path) = &self.learned_state {
                if path.exists() {
                    let stamp = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map(|d| d.as_secs())
                        .unwrap_or(0);
                    let mut aside = path.as_os_str().to_owned();
                    aside.push(format!(".before-reload-{stamp}"));
                    match std::fs::rename(path, &aside) {
                        Ok(()) => {
                            info!(kept = %PathBuf::from(&aside).display(), "the learned estimate of the old primitives was set aside")
                        }
                        Err(e) => {
                            warn!(file = %path.display(), "cannot set the old learned estimate aside: {e}")
                        }
                    }
                }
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

    /// Persists the learned estimate (atomically); a failure is logged, the
    /// estimate in memory goes on.
    fn save_learned(&self) {
        let (Some(path), Some(model)) = (
            &self.learned_state,
            self.navigator.planner().learned_model(),
        ) else {
            return;
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if let Err(e) = std::fs::create_dir_all(dir) {
                warn!(dir = %dir.display(), "learned estimate not saved: {e}");
                return;
            }
        }
        match model.save(path) {
            Ok(()) => tracing::debug!(file = %path.display(), "learned estimate saved"),
            Err(e) => warn!("learned estimate not saved: {e}"),
        }
    }

    fn launch(&mut self, index: usize, before: Pose2, predicted: Pose2, manual: bool) {
        let Some(mut exec) = self.executor.take() else {
            return;
        };
        let Some(primitive): Option<Primitive> = self.library.primitives.get(index).cloned() else {
            self.executor = Some(exec);
            return;
        };
        let cancel = self.parts.cancel.child_token();
        let c2 = cancel.clone();
        let task = tokio::spawn(async move {
            let report = exec.run(&primitive, &c2).await;
            (exec, report)
        });
        self.flight = Some(Flight {
            task,
            cancel,
            primitive: index,
            before,
            predicted,
            manual,
            started: Instant::now(),
            _guard: self.store.begin_run(),
        });
    }

    fn on_flight_done(
        &mut self,
        r: Result<(Executor<LinkSink>, ExecutionReport), tokio::task::JoinError>,
    ) {
        let Some(f) = self.flight.take() else {
            return;
        };
        let (exec, report) = match r {
            Ok(v) => v,
            Err(e) => {
                // The executor panicked: that is a daemon fault.
                let fx = self.mission.fault(format!("the executor failed: {e}"));
                let _ = fx;
                std::panic::resume_unwind(Box::new(format!("executor task failed: {e}")));
            }
        };
        self.executor = Some(exec);
        self.primitives_run += 1;
        self.parts.metrics.primitives_run.inc();
        let outcome = match &report.outcome {
            RunOutcome::Completed => "completed".to_string(),
            other => {
                self.parts.metrics.primitives_aborted.inc();
                format!("aborted: {other:?}").to_lowercase()
            }
        };
        let name = self
            .library
            .primitives
            .get(f.primitive)
            .map(|p| p.name.clone())
            .unwrap_or_default();
        let duration_s = f.started.elapsed().as_secs_f64();
        self.last_primitive = Some(PrimitiveRun {
            name,
            predicted_m: [
                f.predicted.position.x - f.before.position.x,
                f.predicted.position.y - f.before.position.y,
            ],
            measured_m: None,
            outcome: outcome.clone(),
            duration_s,
        });
        self.awaiting_measure = Some(Measured {
            primitive: f.primitive,
            before: f.before,
            predicted: f.predicted,
            ended: Instant::now(),
            outcome,
            duration_s,
        });
        if f.manual {
            self.mission.end_manual();
        }
    }

    /// Planner step: measure the last primitive, then choose the next one.
    async fn step(&mut self) {
        if self.flight.is_some() {
            return;
        }
        let Some((pose, _q, at)) = self.last_pose else {
            return;
        };
        if let Some(m) = &self.awaiting_measure {
            if at <= m.ended {
                return; // wait for a frame taken after the primitive ended
            }
            let m = self.awaiting_measure.take().expect("checked above");
            let measured = [
                pose.position.x - m.before.position.x,
                pose.position.y - m.before.position.y,
            ];
            if let Some(lp) = self.last_primitive.as_mut() {
                lp.measured_m = Some(measured);
            }
            let manual = self.mission.goal().is_none();
            if !manual {
                self.navigator.observe(m.primitive, m.before, pose);
                self.save_learned();
            }
            let name = self
                .library
                .primitives
                .get(m.primitive)
                .map(|p| p.name.clone())
                .unwrap_or_default();
            self.parts.recorder.record(RecordEvent::Primitive {
                name,
                predicted_m: [
                    m.predicted.position.x - m.before.position.x,
                    m.predicted.position.y - m.before.position.y,
                ],
                measured_m: Some(measured),
                start: [
                    m.before.position.x,
                    m.before.position.y,
                    m.before.theta_deg(),
                ],
                end: Some([pose.position.x, pose.position.y, pose.theta_deg()]),
                duration_s: m.duration_s,
                outcome: m.outcome.clone(),
            });
            if manual
                && !self.mission.manual_running()
                && self.mission.state() == MissionState::Idle
            {
                self.parts.recorder.record(RecordEvent::RunEnd {
                    reason: "manual primitive done".into(),
                });
            }
        }
        let Some(goal) = self.goal_point() else {
            self.resting = None;
            return;
        };
        if self.mission.state() != MissionState::Seeking {
            self.resting = None;
        }
        match self.mission.state() {
            MissionState::Reached => {
                // A followed goal that moved away: seek again.
                if pose.position.distance(goal) > self.tolerance() * 1.5 {
                    self.mission.mark_unreached();
                }
                return;
            }
            MissionState::Seeking => {}
            _ => return,
        }
        if let Some((choice, not_before)) = self.resting {
            if Instant::now() >= not_before {
                self.resting = None;
                // The latency is from this frame: the rest was chosen, not waited on.
                self.launch_planned(&choice, pose, at);
            }
            return;
        }
        if let Some(GoalSpec::Follow { .. }) = self.mission.goal() {
            self.parts.recorder.record(RecordEvent::Goal {
                x_m: goal.x,
                y_m: goal.y,
                follow: true,
            });
        }
        match self.navigator.next(pose, goal) {
            Next::Reached { distance_m } => {
                info!(distance_m, "goal reached");
                let fx = self.mission.mark_reached();
                self.apply(fx).await;
            }
            Next::Stop(reason) => {
                warn!("giving up on the goal: {reason}");
                let fx = self.mission.clear_goal();
                self.apply(fx).await;
            }
            Next::Execute(choice) => {
                if choice.rest_ms > 0 {
                    let rest = Duration::from_millis(u64::from(choice.rest_ms));
                    self.resting = Some((choice, Instant::now() + rest));
                    return;
                }
                self.launch_planned(&choice, pose, at);
            }
        }
    }

    /// Launches the planner's choice from `pose`, measured on the frame captured
    /// at `captured` (the start of the frame-to-mask latency).
    fn launch_planned(&mut self, choice: &planner::Choice, pose: Pose2, captured: Instant) {
        if let Ok(mut g) = self.decided_on.lock() {
            *g = Some((captured, Instant::now()));
        }
        self.launch(
            choice.primitive,
            pose,
            choice.predicted_robot_in_world,
            false,
        );
    }

    fn tolerance(&self) -> f64 {
        self.tolerance_m
    }

    fn publish(&self) {
        let link: LinkStatus = self.parts.link.status().borrow().clone();
        let safety = self.parts.safety.status();
        let sample = self.last_sample.as_ref();
        let now = Instant::now();
        let camera_state = match sample {
            None if now.duration_since(self.started) < Duration::from_secs(3) => "starting",
            None => "lost",
            Some(s) if now.saturating_duration_since(s.captured_at) > self.camera_timeout => "lost",
            Some(_) => "ok",
        };
        let calib = sample.and_then(|s| s.calibration_error_mm);
        let pose = self.last_pose.map(|(p, q, _)| PoseView {
            x_m: p.position.x,
            y_m: p.position.y,
            theta_deg: p.theta_deg(),
            age_ms: 0,
            quality: q,
        });
        let goal_pt = self.goal_point();
        let distance_m = match (self.last_pose, goal_pt) {
            (Some((p, _, _)), Some(g)) => Some(p.position.distance(g)),
            _ => None,
        };
        let mut waiting_for = Vec::new();
        if link.state != LinkState::Up {
            waiting_for.push(format!("link ({})", link.state.as_str()));
        }
        if camera_state != "ok" {
            waiting_for.push("camera".into());
        }
        if calib.is_none() {
            waiting_for.push("calibration".into());
        }
        let trips: u64 = safety.trips.values().sum::<u64>() + link.counters.trips;
        let status = Status {
            state: self.mission.state(),
            pose,
            goal: self.mission.goal(),
            distance_m,
            primitives_run: self.primitives_run,
            last_primitive: self.last_primitive.clone(),
            link: LinkView {
                state: link.state.as_str().into(),
                detail: link.detail.clone(),
                port: self.port.clone(),
                robot_protocol_version: link.robot_version,
                rtt_ms: link.rtt.map(|d| d.as_secs_f64() * 1000.0),
                reconnects: link.counters.reconnects,
                frames_tx: link.counters.frames_tx,
                frames_rx: link.counters.frames_rx,
                frames_dropped: link.counters.decode.dropped(),
                retries: link.counters.retries,
                timeouts: link.counters.timeouts,
                robot_uptime_ms: link.robot_uptime_ms,
            },
            camera: CameraView {
                state: camera_state.into(),
                source: sample.map(|s| s.source.clone()).unwrap_or_default(),
                frames: sample.map(|s| s.frames).unwrap_or(0),
                fps: sample.map(|s| s.fps).unwrap_or(0.0),
                frame_age_ms: None,
            },
            calibration: CalibrationView {
                state: if calib.is_some() {
                    "ok"
                } else {
                    "uncalibrated"
                }
                .into(),
                error_m: calib.map(|mm| mm / 1000.0),
                markers_seen: sample.map(|s| s.markers_seen).unwrap_or(0),
                image_from_world: sample.and_then(|s| s.image_from_world),
            },
            safety: SafetyView {
                on_mask: link.on.bits(),
                estop: self.mission.estop(),
                trips,
            },
            tank: TankView {
                min_m: [self.tank.min.x, self.tank.min.y],
                max_m: [self.tank.max.x, self.tank.max.y],
            },
        };
        self.parts.status.send_replace(StatusSnapshot {
            status,
            pose_at: self.last_pose.map(|p| p.2),
            frame_at: sample.map(|s| s.captured_at),
            decode_errors: link.counters.decode.by_kind(),
            waiting_for,
        });
    }
}

fn state_str(s: MissionState) -> &'static str {
    match s {
        MissionState::Idle => "idle",
        MissionState::Seeking => "seeking",
        MissionState::Reached => "reached",
        MissionState::Paused => "paused",
        MissionState::Estop => "estop",
        MissionState::Fault => "fault",
    }
}

fn nominal_of(library: &PrimitiveLibrary) -> Vec<NominalModel> {
    library
        .primitives
        .iter()
        .map(|p| NominalModel::from_deg(p.nominal.r_m, p.nominal.phi_deg))
        .collect()
}
