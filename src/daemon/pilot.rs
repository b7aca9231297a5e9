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
//!
//! Its turn of Algorithm 1 is in [`flight`], its answers to commands in
//! [`commands`], the status document in `status_view` and the learned
//! estimate's file in `learned_store`.

mod commands;
mod flight;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use brittlestar_protocol::{AckResult, Mask};
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use super::learned_store::LearnedStore;
use super::status_view;
use super::vision_thread::VisionSample;
use crate::config::Config;
use crate::control::{
    ControlCmd, ControlError, Effects, Event, GoalOutcome, GoalSpec, HoldReason, Mission,
    MissionLimits,
};
use crate::geometry::{Pose2, Vec2};
use crate::link::{LinkEvent, LinkHandle, LinkState, LinkStatus};
use crate::metrics::Metrics;
use crate::planner::{self, Navigator};
use crate::primitives::executor::{Executor, ExecutorConfig, MaskSink, SinkAck, SinkError};
use crate::primitives::validate::PrimitiveStore;
use crate::primitives::PrimitiveLibrary;
use crate::recorder::{RecordEvent, RecorderHandle};
use crate::safety::SafetyHandle;
use crate::status::{PrimitiveRun, StatusSnapshot};
use flight::{Flight, Measured};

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

/// The executor's sink: the link handle; the first mask of a decision carries
/// the decision's frame basis, so the link times frame-to-mask latency at its write.
pub struct LinkSink {
    link: LinkHandle,
    recorder: RecorderHandle,
    /// Capture time of the frame the current decision was made on and the time of
    /// the decision; taken by the first mask sent after it.
    decided_on: Arc<Mutex<Option<(Instant, Instant)>>>,
}

impl MaskSink for LinkSink {
    async fn actuate(
        &mut self,
        supervised: crate::safety::SupervisedMask,
    ) -> Result<SinkAck, SinkError> {
        let (mask, lease_ms): (Mask, u32) = (supervised.mask(), supervised.lease_ms());
        let taken = self.decided_on.lock().map(|mut g| g.take()).unwrap_or(None);
        let r = match taken {
            Some((captured, decided)) => {
                let basis = crate::link::FrameBasis {
                    captured,
                    decided,
                    handed: Instant::now(),
                };
                self.link.actuate_timed(supervised, basis).await
            }
            None => self.link.actuate(supervised).await,
        };
        if let Ok(ack) = &r {
            self.recorder.record(RecordEvent::Mask {
                seq: ack.seq,
                mask: mask.bits(),
                lease_ms,
                applied: Some(ack.applied.bits()),
                refused: Some(ack.refused.bits()),
                result: ack.result,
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
                result: ack.result,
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

/// The mission actor.
pub struct Pilot {
    mission: Mission,
    store: PrimitiveStore,
    library: Arc<PrimitiveLibrary>,
    navigator: Navigator,
    /// Planners switched away from (`PUT /planner`), each with what it learned.
    parked: Vec<(planner::PlannerKind, Box<dyn planner::Planner>)>,
    planner_config: planner::PlannerConfig,
    /// Where the learned estimate persists (`learned` planner only).
    learned_state: Option<LearnedStore>,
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
    /// The planner chose to rest before this primitive (the mission times the
    /// rest): launch it when the rest is over. With the capture time of the
    /// frame it was chosen on and the time of the choice: the rest is a
    /// deliberate wait, left out of the frame-to-mask latency.
    resting: Option<(planner::Choice, Instant, Instant)>,
}

impl Pilot {
    /// The pilot over `store`'s library. With the `learned` planner and a
    /// `learned_state_file`, the estimate starts from that file (the nominal
    /// prior if there is none yet); a file that does not fit the library stops
    /// the start-up rather than being overwritten.
    pub fn new(config: &Config, store: PrimitiveStore, parts: Parts) -> anyhow::Result<Self> {
        let library = store.library();
        let nominal = library.nominal_models();
        let learned_state = LearnedStore::for_config(config);
        let learned_start = match &learned_state {
            Some(store) => Some(store.load_or_prior(&nominal, &config.planner.learned)?),
            None => None,
        };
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
            recorder: parts.recorder.clone(),
            decided_on: decided_on.clone(),
        };
        let executor = Executor::new(sink, parts.safety.clone(), ExecutorConfig::default());
        let port = parts.link.status().borrow().port.clone();
        let floor = config.tank.floor();
        let m = config.planner.tank_margin_m;
        let reachable = crate::geometry::Rect {
            min: floor.min + Vec2::new(m, m),
            max: floor.max - Vec2::new(m, m),
        };
        let limits = MissionLimits {
            reachable: Some(reachable),
            tolerance_m: config.planner.tolerance_m,
            ..MissionLimits::default()
        };
        Ok(Self {
            mission: Mission::with_limits(limits),
            store,
            library,
            navigator,
            parked: Vec::new(),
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
            resting: None,
        })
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
                        let _ = self.decide(Event::Hold(HoldReason::LinkDown, !up)).await;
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
                    let _ = self.decide(Event::Tick).await;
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
        let manual = self.mission.manual_running();
        match self.mission.decide(Event::Shutdown, Instant::now()) {
            Ok(fx) if fx.goal_ended.is_some() => self.record_effects(&fx),
            _ if manual => self.parts.recorder.record(RecordEvent::RunEnd {
                reason: "shutdown".into(),
            }),
            _ => {}
        }
        self.save_learned_now();
        self.parts.recorder.close().await;
        self.publish();
    }

    async fn on_link_event(&mut self, ev: LinkEvent) {
        use crate::recorder::channels::LinkRecord;
        let record = match &ev {
            LinkEvent::Up { robot_version } => LinkRecord::Up {
                robot_version: *robot_version,
            },
            LinkEvent::Lost { reason } => {
                // Safety cut-off: abandon the primitive; the robot's watchdog and the
                // next session's AllOff turn the SMAs off.
                self.parts.safety.link_lost();
                if let Some(f) = &self.flight {
                    f.cancel.cancel();
                }
                LinkRecord::Lost {
                    reason: reason.clone(),
                }
            }
            LinkEvent::Trip(t) => LinkRecord::trip(t),
            LinkEvent::CentralLink { up } => LinkRecord::CentralLink { up: *up },
            LinkEvent::HostSilent { silent_ms } => LinkRecord::HostSilent {
                silent_ms: *silent_ms,
            },
            LinkEvent::Acked { .. } => return,
        };
        self.parts.recorder.record(RecordEvent::Link(record));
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
                    state: self.mission.state().as_str(),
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
            if on != before && self.mission.goal().is_some() {
                if on {
                    warn!("holding the robot: {}", reason.as_str());
                } else {
                    info!("resuming: {} cleared", reason.as_str());
                }
            }
            if on != before {
                let _ = self.decide(Event::Hold(reason, on)).await;
            }
        }
    }

    /// Feeds `event` to the mission at the current time and applies its effects.
    pub(super) async fn decide(&mut self, event: Event) -> Result<(), ControlError> {
        let fx = self.mission.decide(event, Instant::now())?;
        self.apply(fx).await;
        Ok(())
    }

    /// Records a transition's lifecycle: the end of a goal (and its run), the
    /// start of a goal (a new run), a new leg, a reached waypoint.
    fn record_effects(&self, fx: &Effects) {
        if let Some(rec) = &fx.goal_ended {
            let reason = match (rec.outcome, rec.reason) {
                (GoalOutcome::Aborted, Some(r)) => format!("aborted:{}", r.as_str()),
                (o, _) => serde_json::to_value(o)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default(),
            };
            match rec.outcome {
                GoalOutcome::Reached => info!(id = rec.id, "goal reached"),
                _ => info!(id = rec.id, %reason, "goal ended"),
            }
            self.parts.recorder.record(RecordEvent::Lifecycle {
                goal_id: rec.id,
                event: "ended",
                detail: serde_json::to_value(rec).unwrap_or_default(),
            });
            self.parts.recorder.record(RecordEvent::RunEnd { reason });
        }
        if let Some(st) = &fx.goal_started {
            let mut goal = match &st.plan {
                crate::control::GoalPlan::Goal { goal } => {
                    serde_json::to_value(goal).unwrap_or_default()
                }
                crate::control::GoalPlan::Mission { .. } => serde_json::json!({}),
            };
            if let Some(obj) = goal.as_object_mut() {
                obj.insert("goal_id".into(), st.id.into());
                obj.insert(
                    "plan".into(),
                    serde_json::to_value(&st.plan).unwrap_or_default(),
                );
            }
            self.parts.recorder.record(RecordEvent::RunStart {
                label: st.label.clone(),
                goal,
            });
            self.parts.recorder.record(RecordEvent::Lifecycle {
                goal_id: st.id,
                event: "started",
                detail: serde_json::to_value(&st.plan).unwrap_or_default(),
            });
        }
        let id = self.mission.goal_id().unwrap_or(0);
        if let Some(i) = fx.waypoint_reached {
            self.parts.recorder.record(RecordEvent::Lifecycle {
                goal_id: id,
                event: "waypoint_reached",
                detail: serde_json::json!({ "waypoint": i }),
            });
        }
        if let Some(p) = fx.leg_started.and_then(|g| g.point()) {
            self.parts.recorder.record(RecordEvent::Goal {
                x_m: p.x,
                y_m: p.y,
                follow: false,
            });
        }
    }

    /// Applies a transition's effects.
    async fn apply(&mut self, fx: Effects) {
        self.record_effects(&fx);
        if fx.all_off {
            self.resting = None;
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
        if fx.leg_started.is_some() {
            self.navigator.restart();
            self.resting = None;
        }
        if fx.rest_over {
            if let (Some((choice, captured, decided)), Some((pose, _, _))) =
                (self.resting.take(), self.last_pose)
            {
                // Timed from the frame the choice was made on; the rest between
                // the choice and this launch is deliberate, so not counted.
                self.launch_planned(&choice, pose, captured, decided);
            }
        }
    }

    /// Time to the active point from the planner's model: distance over the
    /// best primitive's mean step, times the time one primitive takes.
    fn eta_s(&self) -> Option<f64> {
        let goal = self.goal_point()?;
        let (pose, _, _) = self.last_pose?;
        let step = self
            .navigator
            .planner()
            .model()
            .iter()
            .map(|e| e.displacement_in_body.norm())
            .fold(0.0_f64, f64::max);
        let gap = (pose.position.distance(goal) - self.mission.tolerance_m()).max(0.0);
        (step > 1e-6).then(|| (gap / step).ceil() * self.planner_config.primitive_time_s)
    }

    fn publish(&self) {
        let link: LinkStatus = self.parts.link.status().borrow().clone();
        let safety_trips: u64 = self.parts.safety.status().trips.values().sum();
        let now = Instant::now();
        let view = status_view::PilotView {
            feedback: self.mission.feedback(now, self.eta_s()),
            goals: self.mission.history(),
            state: self.mission.state(),
            goal: self.mission.goal(),
            goal_point: self.goal_point(),
            estop: self.mission.estop(),
            link: &link,
            safety_trips,
            sample: self.last_sample.as_deref(),
            last_pose: self.last_pose,
            primitives_run: self.primitives_run,
            last_primitive: self.last_primitive.as_ref(),
            port: &self.port,
            tank: self.tank,
            started: self.started,
            camera_timeout: self.camera_timeout,
        };
        self.parts
            .status
            .send_replace(status_view::snapshot(&view, now));
    }
}
