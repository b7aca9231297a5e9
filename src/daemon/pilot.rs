//! The pilot's tokio shell: the mission actor. It feeds the synchronous
//! [`PilotCore`] (camera samples, link changes, commands, a 50 ms tick, each
//! with the time it read once from the clock) and performs what the core asks:
//! a launched primitive is played here, on this task, by the executor's core
//! through the daemon's one safety supervisor, which this shell owns by value
//! (`flight.rs`: the command out and the next wake are an arm of its
//! `select!`); an abort cancels it; records go to the recorder, the learned
//! estimate to its file. After every turn it publishes the status document; a
//! command's reply goes out after that, so the caller's next `GET /status`
//! already shows it. `POST /stop`'s direct path reaches it through the
//! [`EstopLatch`], which latches the supervisor before the flight is polled.
//!
//! It decides nothing itself: every rule of the loop is the core's, every rule
//! of a primitive's masks the executor core's and the supervisor's. At shutdown
//! it drops the primitive in flight, commands an acknowledged all-off and closes
//! the recorder. It must not touch the port or the camera; its only files are
//! the library it reloads and the learned estimate (both through their stores).

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;
use tracing::warn;

mod commands;
mod faults;
mod flight;
mod outputs;
mod publish;

use faults::on_fault_hook;
pub use faults::FaultHook;
use flight::Flight;

use super::learned_store::LearnedStore;
use super::vision_thread::VisionSample;
use crate::config::Config;
use crate::control::ControlCmd;
use crate::link::{LinkEvent, LinkHandle, LinkState};
use crate::metrics::Metrics;
use crate::pilot::{Input, Output, PilotCore, PilotSettings, Sample};
use crate::planner;
use crate::primitives::validate::PrimitiveStore;
use crate::recorder::{RecordEvent, RecorderHandle};
use crate::safety::{EstopLatch, SafetySupervisor};
use crate::status::StatusSnapshot;

/// Everything the pilot is connected to.
pub struct Parts {
    pub link: LinkHandle,
    /// The e-stop line from `POST /stop`'s direct path.
    pub estop: EstopLatch,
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
    /// The daemon's one supervisor: every mask goes through it, here.
    safety: SafetySupervisor,
    /// The origin of the supervisor's time line.
    epoch: Instant,
    flight: Option<Flight>,
    store: PrimitiveStore,
    planner_config: planner::PlannerConfig,
    /// Where the learned estimate persists (`learned` planner only).
    learned: Option<LearnedStore>,
    parts: Parts,
    last_sample: Option<Arc<VisionSample>>,
    port: String,
    tank: crate::geometry::Rect,
    camera_timeout: Duration,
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
            safety: SafetySupervisor::new(config.safety.clone()),
            epoch: Instant::now(),
            flight: None,
            store,
            planner_config: config.planner.clone(),
            learned,
            parts,
            last_sample: None,
            port,
            tank: config.tank.floor(),
            camera_timeout,
        })
    }

    /// `now` on the supervisor's time line.
    fn books(&self, now: Instant) -> Duration {
        now.saturating_duration_since(self.epoch)
    }

    pub async fn run(mut self) {
        let mut link_status = self.parts.link.status();
        let mut link_open = true;
        let mut link_events = self.parts.link.events();
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                // A stop queued behind a busy turn is taken before the flight's next poll.
                biased;
                () = self.parts.cancel.cancelled() => break,
                cmd = self.parts.control.recv() => match cmd {
                    Some(cmd) => self.on_command(cmd),
                    None => break,
                },
                Some(hook) = self.parts.faults.recv() => on_fault_hook(hook),
                a = Flight::next(&mut self.flight) => self.on_flight(a),
                r = self.parts.vision.changed() => {
                    if r.is_err() { break; }
                    let s = self.parts.vision.borrow_and_update().clone();
                    if let Some(s) = s {
                        let (now, sample) = (Instant::now(), Sample::from(&*s));
                        if sample.robot.is_some() { self.safety.pose_seen(self.books(now)); }
                        self.last_sample = Some(s);
                        self.core.handle(Input::Sample(sample), now);
                    }
                }
                // A link actor that ended publishes no more: the arm goes, or
                // it would be ready on every turn.
                r = link_status.changed(), if link_open => {
                    link_open = r.is_ok();
                    let up = link_open && link_status.borrow_and_update().state == LinkState::Up;
                    let now = Instant::now();
                    if up { self.safety.link_heard(self.books(now)); }
                    self.core.handle(Input::Link { up }, now);
                }
                ev = link_events.recv() => match ev {
                    Ok(ev) => self.on_link_event(ev),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        warn!(missed = n, "link events missed: the recording lacks them");
                    }
                    Err(broadcast::error::RecvError::Closed) => {}
                },
                _ = tick.tick() => self.core.handle(Input::Tick, Instant::now()),
            }
            self.perform();
            self.publish();
        }
        self.shutdown().await;
    }

    fn on_link_event(&mut self, ev: LinkEvent) {
        if let LinkEvent::Lost { .. } = ev {
            // Safety cut-off: the primitive is abandoned; the robot's watchdog
            // and the next session's AllOff turn the SMAs off.
            let now = Instant::now();
            self.safety.link_lost(self.books(now));
            self.core.handle(Input::LinkLost, now);
        }
        if let Some(record) = RecordEvent::from_link(&ev) {
            self.parts.recorder.record(record);
        }
    }

    /// Does what the core asked, in order, and plays the flight until it waits
    /// (the robot's answer or its next wake). The flight is polled first, with
    /// the e-stop line read into the supervisor: a latched e-stop or a fault
    /// ends it before any cancel the core asks for.
    fn perform(&mut self) {
        loop {
            let now = Instant::now();
            if self.parts.estop.is_tripped() && !self.safety.is_estopped() {
                self.safety.estop(self.books(now));
            }
            let (safety, link) = (&mut self.safety, &self.parts.link);
            if let Some(report) = Flight::fly(&mut self.flight, safety, link, self.epoch, now) {
                self.flight_ended(report, now);
            }
            let outputs = self.core.drain();
            if outputs.is_empty() {
                return;
            }
            for out in outputs {
                match out {
                    Output::Launch(l) if self.flight.is_none() => {
                        let (guard, books) = (self.store.begin_run(), self.books(now));
                        self.flight = Some(Flight::new(&l.primitive, l.basis, guard, books));
                    }
                    out => self.perform_one(out, now),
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
}
