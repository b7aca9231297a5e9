//! The pilot's tokio shell: the mission actor. It feeds the synchronous
//! [`PilotCore`] (camera samples, link changes, commands, the executor's reports,
//! a 50 ms tick, each with the time it read once from the clock) and performs
//! what the core asks: a launched primitive goes to the executor on a task of
//! its own (`executor::Player`: through the safety supervisor to the link, its
//! first mask carrying the decision basis), an abort cancels it, records go to the recorder, the
//! learned estimate to its file. After every turn it publishes the status
//! document; a command's reply goes out after that, so the caller's next
//! `GET /status` already shows it.
//!
//! It decides nothing itself: every rule of the loop is the core's. At shutdown
//! it cancels the primitive in flight, commands an acknowledged all-off and
//! closes the recorder. It must not touch the port or the camera; its only files
//! are the library it reloads and the learned estimate (both through their
//! stores).

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;
use tracing::{error, info, warn};

mod commands;
mod faults;
mod publish;

use faults::on_fault_hook;
pub use faults::FaultHook;

use super::learned_store::LearnedStore;
use super::vision_thread::VisionSample;
use crate::config::Config;
use crate::control::ControlCmd;
use crate::link::{LinkError, LinkEvent, LinkHandle, LinkState};
use crate::metrics::Metrics;
use crate::pilot::{FlightEnd, Input, Output, PilotCore, PilotSettings, Sample};
use crate::planner;
use crate::primitives::executor::{
    Busy, ExecutionReport, Executor, ExecutorConfig, Player, RunOutcome,
};
use crate::primitives::validate::PrimitiveStore;
use crate::recorder::{RecordEvent, RecorderHandle};
use crate::safety::SafetyHandle;
use crate::status::StatusSnapshot;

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
    pub faults: mpsc::Receiver<FaultHook>,
    pub cancel: CancellationToken,
}

/// The mission actor.
pub struct Pilot {
    core: PilotCore,
    store: PrimitiveStore,
    planner_config: planner::PlannerConfig,
    /// Where the learned estimate persists (`learned` planner only).
    learned: Option<LearnedStore>,
    player: Player<LinkHandle>,
    parts: Parts,
    last_sample: Option<Arc<VisionSample>>,
    port: String,
    tank: crate::geometry::Rect,
    camera_timeout: Duration,
    started: Instant,
}

impl Pilot {
    /// The pilot over `store`'s library, with the config's planner (its
    /// learned estimate from its file: [`LearnedStore::planner_for`]).
    pub fn new(config: &Config, store: PrimitiveStore, parts: Parts) -> anyhow::Result<Self> {
        let library = store.library();
        let (planner, learned) = LearnedStore::planner_for(config, &library)?;
        let settings = PilotSettings::from_config(config);
        let camera_timeout = settings.camera_timeout;
        let core = PilotCore::new(settings, library, planner, learned.is_some());
        let port = parts.link.status().borrow().port.clone();
        Ok(Self {
            core,
            store,
            planner_config: config.planner.clone(),
            learned,
            player: Player::new(Executor::new(
                parts.link.clone(),
                parts.safety.clone(),
                ExecutorConfig::default(),
            )),
            parts,
            last_sample: None,
            port,
            tank: config.tank.floor(),
            camera_timeout,
            started: Instant::now(),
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
                    Some(cmd) => self.on_command(cmd),
                    None => break,
                },
                Some(hook) = self.parts.faults.recv() => on_fault_hook(hook),
                r = self.parts.vision.changed() => {
                    if r.is_err() { break; }
                    let s = self.parts.vision.borrow_and_update().clone();
                    if let Some(s) = s { self.on_sample(s); }
                }
                r = link_status.changed() => {
                    if r.is_ok() {
                        let up = link_status.borrow_and_update().state == LinkState::Up;
                        if up { self.parts.safety.link_heard(); }
                        self.core.handle(Input::Link { up }, Instant::now());
                    }
                }
                ev = link_events.recv() => match ev {
                    Ok(ev) => self.on_link_event(ev),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        warn!(missed = n, "link events missed: the recording lacks them");
                    }
                    Err(broadcast::error::RecvError::Closed) => {}
                },
                r = self.player.ended() => self.on_flight_done(r),
                _ = tick.tick() => self.core.handle(Input::Tick, Instant::now()),
            }
            self.perform();
            self.publish();
        }
        self.shutdown().await;
    }

    fn on_sample(&mut self, s: Arc<VisionSample>) {
        let robot = s.robot.filter(|_| s.robot_detected);
        if robot.is_some() {
            self.parts.safety.pose_seen();
        }
        let sample = Sample {
            captured_at: s.captured_at,
            robot,
            goal: s.goal,
        };
        self.last_sample = Some(s);
        self.core.handle(Input::Sample(sample), Instant::now());
    }

    fn on_link_event(&mut self, ev: LinkEvent) {
        if let LinkEvent::Lost { .. } = ev {
            // Safety cut-off: the primitive is abandoned; the robot's watchdog
            // and the next session's AllOff turn the SMAs off.
            self.parts.safety.link_lost();
            self.core.handle(Input::LinkLost, Instant::now());
        }
        if let Some(record) = RecordEvent::from_link(&ev) {
            self.parts.recorder.record(record);
        }
    }

    fn on_flight_done(&mut self, r: Result<ExecutionReport, tokio::task::JoinError>) {
        match r {
            Ok(report) => {
                self.parts.metrics.primitives_run.inc();
                if report.outcome != RunOutcome::Completed {
                    self.parts.metrics.primitives_aborted.inc();
                }
                let end = FlightEnd {
                    outcome: report.outcome,
                };
                self.core.handle(Input::FlightEnded(end), Instant::now());
            }
            Err(e) => {
                // The executor panicked: that is a daemon fault.
                self.core
                    .fault(format!("the executor failed: {e}"), Instant::now());
                self.perform();
                std::panic::resume_unwind(Box::new(format!("executor task failed: {e}")));
            }
        }
    }

    /// Does what the core asked, in order.
    fn perform(&mut self) {
        for out in self.core.drain() {
            match out {
                Output::Launch(l) => {
                    let cancel = self.parts.cancel.child_token();
                    let guard = self.store.begin_run();
                    if let Err(Busy) = self.player.launch(l.primitive, l.basis, cancel, guard) {
                        error!("a launch while the executor is busy: refused");
                        let end = FlightEnd {
                            outcome: RunOutcome::SinkFailed("the executor is busy".into()),
                        };
                        self.core.handle(Input::FlightEnded(end), Instant::now());
                    }
                }
                // The executor ends with an acknowledged all-off.
                Output::Abort => self.player.abort(),
                Output::AllOff => {
                    let link = self.parts.link.clone();
                    tokio::spawn(async move {
                        match link.all_off().await {
                            // A newer state command (the next launch's first
                            // mask) replaced it before its ack: the robot's
                            // state is that one's, as it should be.
                            Ok(_) | Err(LinkError::Superseded) => {}
                            Err(e) => warn!("all-off: {e}"),
                        }
                    });
                }
                Output::Record(ev) => {
                    // The daemon's log (the headless loops of the bench and
                    // the learner run the same core without it).
                    if let RecordEvent::Lifecycle {
                        goal_id,
                        event: "ended",
                        detail,
                    } = &ev
                    {
                        info!(goal_id, outcome = %detail["outcome"], reason = %detail["reason"], "goal ended");
                    }
                    self.parts.recorder.record(ev)
                }
                Output::SaveLearned(model) => {
                    if let Some(s) = &self.learned {
                        s.save_in_background(model);
                    }
                }
                Output::SetAsideLearned => {
                    if let Some(s) = &self.learned {
                        s.set_aside();
                    }
                }
            }
        }
    }

    /// Performs the command's outputs, publishes, then answers.
    fn reply<T>(&mut self, reply: oneshot::Sender<T>, value: T) {
        self.perform();
        self.publish();
        let _ = reply.send(value);
    }

    async fn shutdown(&mut self) {
        info!("pilot: turning everything off");
        self.player.stop(Duration::from_millis(500)).await;
        self.parts.safety.shutdown();
        match tokio::time::timeout(Duration::from_millis(600), self.parts.link.all_off()).await {
            Ok(Ok(ack)) => info!(applied = ack.applied.bits(), "all off acknowledged"),
            Ok(Err(e)) => warn!("shutdown all-off: {e}"),
            Err(_) => warn!("shutdown all-off: no answer in time"),
        }
        self.core.shutdown(Instant::now());
        // The closing all-off went out above; only the records are left.
        for out in self.core.drain() {
            if let Output::Record(ev) = out {
                self.parts.recorder.record(ev);
            }
        }
        if let (Some(store), Some(model)) = (&self.learned, self.core.learned_model()) {
            store.save_pending(model);
        }
        self.parts.recorder.close().await;
        self.publish();
    }
}
