//! The daemon: wires the actors (ARCHITECTURE.md, "The daemon's actors") together
//! under one shutdown signal
//! (a `CancellationToken` and a `TaskTracker`): camera thread -> vision pipeline ->
//! pose watch -> mission/planner loop -> executor -> safety -> link; the recorder
//! and the HTTP API beside them. The link's port and the camera come from one call,
//! [`crate::sim::attach()`]: the simulated robot in-process when the link port is
//! `"sim"` (the daemon then learns about it only from its pty and rendered frames).
//!
//! It owns start-up order, fault routing and shutdown (every path ends with the
//! robot commanded all-off and the recorder closed); it must not contain the logic
//! of any actor.

pub mod health;
mod learned_store;
mod pilot;
mod status_view;
mod vision_thread;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::{error, info, warn};

use crate::config::Config;
use crate::control::ControlHandle;
use crate::http::{self, AppState};
use crate::link::{self, SerialConnector};
use crate::metrics::Metrics;
use crate::safety::EstopLatch;
use crate::status::StatusSnapshot;

/// How the daemon ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Asked to stop (SIGTERM, SIGINT, the caller's shutdown future).
    Clean,
    /// An actor panicked or failed; the robot was turned off first.
    Failed(String),
}

/// A started daemon.
pub struct Daemon {
    addr: SocketAddr,
    cancel: CancellationToken,
    link_cancel: CancellationToken,
    link: link::LinkHandle,
    tracker: TaskTracker,
    failed: watch::Receiver<Option<String>>,
    shutdown_done: tokio::sync::oneshot::Receiver<()>,
    sim_path: Option<String>,
    sim_faults: Option<crate::sim::SimFaults>,
    /// Test-only fault hooks for the mission actor (never reachable from the API).
    faults: mpsc::Sender<pilot::FaultHook>,
    foxglove: Option<SocketAddr>,
}

impl Daemon {
    /// Where the live Foxglove server listens (`[foxglove] listen`), if on.
    pub fn foxglove_addr(&self) -> Option<SocketAddr> {
        self.foxglove
    }

    /// Where the HTTP API listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The simulated robot's pty, when the simulator runs in-process.
    pub fn sim_serial_path(&self) -> Option<&str> {
        self.sim_path.as_deref()
    }

    /// Fault injection on the in-process simulated robot (tests).
    pub fn sim_faults(&self) -> Option<&crate::sim::SimFaults> {
        self.sim_faults.as_ref()
    }

    /// Fault injection (tests): the mission actor panics; the daemon must then
    /// turn the robot off and end as [`Outcome::Failed`].
    pub async fn inject_mission_panic(&self) {
        let _ = self.faults.send(pilot::FaultHook::Panic).await;
    }

    /// Fault injection (tests): the mission actor is busy (blocked) for `d`.
    pub async fn inject_mission_stall(&self, d: Duration) {
        let _ = self.faults.send(pilot::FaultHook::Stall(d)).await;
    }

    /// Runs until `shutdown` resolves or an actor fails, then shuts down.
    pub async fn wait(mut self, shutdown: impl Future<Output = ()>) -> Outcome {
        let outcome = tokio::select! {
            () = shutdown => Outcome::Clean,
            r = self.failed.wait_for(Option::is_some) => match r {
                Ok(f) => Outcome::Failed(f.clone().unwrap_or_default()),
                Err(_) => Outcome::Failed("the daemon's supervisor ended".into()),
            },
        };
        info!(?outcome, "shutting down");
        notify(&[sd_notify::NotifyState::Stopping]);
        self.cancel.cancel();
        // The mission actor turns everything off and closes the recorder before it
        // ends; bound the whole shutdown.
        let done = tokio::time::timeout(Duration::from_millis(1800), async {
            let _ = (&mut self.shutdown_done).await;
            // The pilot turned everything off unless it was the actor that failed:
            // either way, one more (idempotent) acknowledged all-off before the link
            // stops.
            match tokio::time::timeout(Duration::from_millis(500), self.link.all_off()).await {
                Ok(Ok(ack)) => info!(applied = ack.applied.bits(), "final all-off acknowledged"),
                Ok(Err(e)) => warn!("final all-off: {e}"),
                Err(_) => warn!("final all-off: no ack in time"),
            }
            self.link_cancel.cancel();
            self.tracker.close();
            self.tracker.wait().await;
        })
        .await;
        if done.is_err() {
            warn!("shutdown did not finish within 1.8 s");
        }
        self.link_cancel.cancel();
        outcome
    }
}

fn notify(state: &[sd_notify::NotifyState]) {
    if std::env::var_os("NOTIFY_SOCKET").is_some() {
        if let Err(e) = sd_notify::notify(state) {
            warn!("sd_notify: {e}");
        }
    }
}

/// Starts every actor; returns once the HTTP API is bound.
pub async fn start(config: Config, listen: SocketAddr) -> anyhow::Result<Daemon> {
    let token = config.http.effective_token();
    http::check_bind(listen, token.as_deref())?;
    http::check_read_token(&config.http, token.as_deref())?;
    if let Some(a) = config.foxglove.listen {
        let file = config.file.display().to_string();
        crate::foxglove_live::check_bind(&file, a, token.as_deref())?;
    }
    let store = crate::config::primitive_store(&config)?;
    let listener = TcpListener::bind(listen)
        .await
        .with_context(|| format!("cannot listen on {listen}"))?;
    let addr = listener.local_addr()?;

    let cancel = CancellationToken::new();
    // The link outlives the other actors at shutdown: the pilot's all-off goes
    // through it, then it is stopped (and sends its own final AllOff).
    let link_cancel = CancellationToken::new();
    let tracker = TaskTracker::new();
    let metrics = Arc::new(Metrics::new());
    let (failed_tx, failed_rx) = watch::channel(None::<String>);
    let failed_tx = Arc::new(failed_tx);

    // The link's port and the camera: the simulated robot (in-process, behind a
    // pty) and its rendered frames, or the real port and camera.
    let crate::sim::Attachment {
        port_path,
        frames: camera,
        robot: sim_robot,
    } = crate::sim::attach((&config).into(), &config.link.port)?;
    let sim_path = sim_robot.as_ref().map(|r| r.serial_path().to_string());
    let sim_faults = sim_robot.as_ref().map(|r| r.faults());
    let sim_control = sim_robot.as_ref().map(|r| r.control());
    let connector = SerialConnector {
        path: port_path.clone(),
        baud: config.link.baud,
    };
    // The e-stop line: pulled by `POST /stop`'s direct path, read by the
    // pilot before every poll of its flight and by the link before every mask.
    let estop = EstopLatch::new();
    let (link, link_task) = link::spawn(
        config.link.clone(),
        connector,
        Some(metrics.clone()),
        estop.clone(),
        link_cancel.clone(),
    );
    watch_task(&tracker, "link", link_task, failed_tx.clone());

    let (recorder, recorder_thread) = crate::recorder::spawn_with(
        crate::recorder::RecorderConfig {
            dir: config.resolve(&config.recorder.dir),
            ..config.recorder.clone()
        },
        crate::recorder::RunScene {
            tank: Some(config.tank.floor()),
            markers: recorder_markers(&config),
            intrinsics: config.vision.intrinsics,
            vision_config: serde_json::to_value(&config.vision).ok(),
        },
    )?;

    // Camera and vision on their own thread.
    let (frames_tx, frames_rx) = watch::channel(None);
    let (raw_frames_tx, raw_frames_rx) = watch::channel(None);
    let (vision_tx, vision_rx) = watch::channel(None);
    let (recal_tx, recal_rx) = mpsc::channel(4);
    let (retune_tx, retune_rx) = mpsc::channel(4);
    let wedge = health::test_wedge();
    let wedge_after = |w: health::Wedge| wedge.filter(|(x, _)| *x == w).map(|(_, d)| d);
    let camera_beat = health::Beat::new();
    let view = Arc::new(http::view_demand::ViewDemand::default());
    let vision_join = vision_thread::spawn(
        &config,
        camera,
        vision_thread::Outputs {
            vision: vision_tx,
            frames: frames_tx,
            raw_frames: raw_frames_tx,
            recorder: recorder.clone(),
            view: view.clone(),
            metrics: metrics.clone(),
            beat: camera_beat.clone(),
            wedge_after: wedge_after(health::Wedge::Vision),
        },
        recal_rx,
        retune_rx,
        cancel.child_token(),
    )?;

    // The mission actor (planner loop, executor, status).
    let (control_tx, control_rx) = mpsc::channel(32);
    let (status_tx, status_rx) = watch::channel(StatusSnapshot {
        status: status_view::empty_status(&port_path, config.tank.floor()),
        pose_at: None,
        frame_at: None,
        decode_errors: Vec::new(),
        waiting_for: vec!["start-up".into()],
        goals: Vec::new(),
    });
    let control = ControlHandle::new(control_tx).with_estop_path(Arc::new(DirectStop {
        estop: estop.clone(),
        link: link.clone(),
        status: status_tx.clone(),
    }));
    let (shutdown_done_tx, shutdown_done_rx) = tokio::sync::oneshot::channel();
    let (faults_tx, faults_rx) = mpsc::channel(4);
    let pilot = pilot::Pilot::new(
        &config,
        store,
        pilot::Parts {
            link: link.clone(),
            estop,
            recorder: recorder.clone(),
            metrics: metrics.clone(),
            vision: vision_rx,
            recalibrate: recal_tx,
            status: status_tx,
            control: control_rx,
            faults: faults_rx,
            cancel: cancel.clone(),
        },
    )?;
    let pilot_task = tokio::spawn(async move {
        pilot.run().await;
        let _ = shutdown_done_tx.send(());
    });
    watch_task(&tracker, "mission", pilot_task, failed_tx.clone());

    // SIGHUP: reload the primitive library (the pilot refuses while one runs) and
    // the colour thresholds of the config file's [vision] section.
    match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()) {
        Ok(mut hup) => {
            let control = control.clone();
            let c = cancel.clone();
            let mut thresholds = ThresholdReload::new(&config, retune_tx);
            tracker.spawn(async move {
                loop {
                    tokio::select! {
                        () = c.cancelled() => break,
                        got = hup.recv() => {
                            if got.is_none() { break; }
                            match control.reload_primitives().await {
                                Ok(Ok(n)) => info!(primitives = n, "SIGHUP: primitive library reloaded"),
                                Ok(Err(e)) => warn!("SIGHUP: {e}"),
                                Err(e) => warn!("SIGHUP: {e}"),
                            }
                            thresholds.reload().await;
                        }
                    }
                }
            });
        }
        Err(e) => warn!("cannot handle SIGHUP (no primitive reloads): {e}"),
    }

    // Zenoh (src/zenoh.rs): this rig on the network and the fleet it hears; like
    // HTTP it gets the status and frame watches and the control handle.
    let zenoh_inputs = crate::zenoh::RigInputs {
        status: status_rx.clone(),
        frames: frames_rx.clone(),
        view: view.clone(),
        control: control.clone(),
    };
    let fleet = crate::zenoh::start(
        &config.zenoh,
        config.tank.floor(),
        zenoh_inputs,
        cancel.clone(),
    )
    .await
    .inspect_err(|_| {
        cancel.cancel();
        link_cancel.cancel();
    })?
    .map(|(fleet, task)| {
        watch_task(&tracker, "zenoh", task, failed_tx.clone());
        fleet
    });

    // The HTTP API.
    let state = AppState {
        control: control.clone(),
        status: status_rx,
        frame: frames_rx,
        raw_frame: raw_frames_rx,
        view,
        metrics: metrics.clone(),
        token: token.map(Arc::from),
        tank: config.tank.floor(),
        reachable: {
            let (floor, m) = (config.tank.floor(), config.planner.tank_margin_m);
            crate::geometry::Rect {
                min: floor.min + crate::geometry::Vec2::new(m, m),
                max: floor.max - crate::geometry::Vec2::new(m, m),
            }
        },
        tolerance_m: config.planner.tolerance_m,
        body_limit_bytes: config.http.body_limit_bytes,
        read_requires_token: config.http.read_requires_token,
        allowed_hosts: Arc::new(http::guard::AllowedHosts::new(
            addr,
            &config.http.allowed_hosts,
        )),
        limits: config.http.limits(),
        experiment: Arc::default(),
        sim: sim_control,
        fleet,
        trial_limits: Arc::new(config.safety.clone()),
    };
    // The live Foxglove server (`[foxglove] listen`), beside the HTTP API.
    let foxglove_addr = crate::foxglove_live::start(
        &config.foxglove,
        state.token.clone(),
        crate::foxglove_live::Feed {
            status: state.status.clone(),
            control: control.clone(),
            tank: config.tank.floor(),
            markers: recorder_markers(&config),
            config_file: config.file.display().to_string(),
        },
        cancel.clone(),
        &tracker,
    )
    .await
    .inspect_err(|_| {
        // Nothing may outlive a failed start.
        cancel.cancel();
        link_cancel.cancel();
    })?;
    let http_cancel = cancel.clone();
    let http_task = tokio::spawn(async move {
        let stop = async move { http_cancel.cancelled().await };
        if let Err(e) = http::serve(listener, state, stop).await {
            error!("http server: {e}");
        }
    });
    watch_task(&tracker, "http", http_task, failed_tx.clone());

    // Threads (vision, recorder, simulator) are joined at the end; the simulated
    // robot last, once the link has stopped (after the final all-off reached it:
    // when the mission actor panicked, nothing else holds the shutdown back).
    let cancel2 = cancel.clone();
    let link_done = link_cancel.clone();
    let failed2 = failed_tx.clone();
    tracker.spawn(async move {
        cancel2.cancelled().await;
        let joined = tokio::task::spawn_blocking(move || {
            let v = vision_join.join();
            let _ = recorder_thread.join();
            v
        })
        .await;
        if matches!(joined, Ok(Err(_)) | Err(_)) {
            let _ = failed2.send(Some("the vision thread panicked".into()));
        }
        link_done.cancelled().await;
        if let Some(robot) = sim_robot {
            let _ = tokio::task::spawn_blocking(move || robot.shutdown()).await;
        }
    });

    // systemd: ready, and a watchdog fed only while every actor is healthy
    // (src/daemon/health.rs).
    notify(&[sd_notify::NotifyState::Ready]);
    if let Some(wd) = sd_notify::watchdog_enabled() {
        let period = wd / 2;
        let mut cfg = health::HealthConfig::default();
        if let Some(d) = wedge_after(health::Wedge::Link) {
            cfg.link_reconnect_bound = Duration::from_secs(3);
            if let Some(faults) = sim_faults.clone() {
                tracker.spawn(async move {
                    tokio::time::sleep(d).await;
                    warn!("TEST HOOK: the simulated robot is unplugged for good");
                    faults.unplug();
                });
            }
        }
        if let Some(d) = wedge_after(health::Wedge::Mission) {
            let faults = faults_tx.clone();
            tracker.spawn(async move {
                tokio::time::sleep(d).await;
                let _ = faults.send(pilot::FaultHook::Wedge).await;
            });
        }
        let probes = health::Probes {
            link: link.clone(),
            control: control.clone(),
            camera: camera_beat,
        };
        // On its own thread: a wedged actor must not be able to starve it.
        let ended = health::spawn(
            cfg,
            probes,
            period,
            || notify(&[sd_notify::NotifyState::Watchdog]),
            cancel.clone(),
        )
        .context("start the health watchdog's thread")?;
        tracker.spawn(async move {
            let _ = ended.await;
        });
    }
    info!("brittlestar listening on http://{addr}");
    Ok(Daemon {
        addr,
        cancel,
        link_cancel,
        link: link.clone(),
        tracker,
        failed: failed_rx,
        shutdown_done: shutdown_done_rx,
        sim_path,
        sim_faults,
        faults: faults_tx,
        foxglove: foxglove_addr,
    })
}

/// The floor markers, for the recorder's and the live server's scene.
fn recorder_markers(config: &Config) -> Vec<crate::recorder::channels::FloorMarker> {
    config
        .vision
        .calibration
        .markers
        .iter()
        .map(|m| crate::recorder::channels::FloorMarker {
            name: m.name.clone(),
            x_m: m.x_m,
            y_m: m.y_m,
            radius_m: m.radius_m,
        })
        .collect()
}

/// SIGHUP's second half: the config file read again, and its colour classes and
/// tracker tuning handed to the vision thread when they changed (the thresholds
/// the tuning panel proposes, without a restart). Other `[vision]` changes are
/// named as needing a restart; a file that no longer loads keeps the thresholds
/// in use, with the error (file, line, key) in the log.
struct ThresholdReload {
    file: std::path::PathBuf,
    vision: crate::vision::config::VisionConfig,
    retune: mpsc::Sender<vision_thread::Retune>,
}

impl ThresholdReload {
    fn new(config: &Config, retune: mpsc::Sender<vision_thread::Retune>) -> Self {
        Self {
            file: config.file.clone(),
            vision: config.vision.clone(),
            retune,
        }
    }

    async fn reload(&mut self) {
        if self.file.as_os_str().is_empty() {
            return;
        }
        let new = match Config::load(&self.file) {
            Ok(c) => c.vision,
            Err(e) => {
                warn!("SIGHUP: {e}; the colour thresholds in use stay");
                return;
            }
        };
        let mut rest = new.clone();
        rest.classes = self.vision.classes.clone();
        rest.tracker = self.vision.tracker.clone();
        if rest != self.vision {
            warn!(
                "SIGHUP: [vision] changes other than its colour classes and [vision.tracker] \
                 need a restart; they are not applied"
            );
        }
        if new.classes == self.vision.classes && new.tracker == self.vision.tracker {
            return;
        }
        let retune = vision_thread::Retune {
            classes: new.classes.clone(),
            tracker: new.tracker.clone(),
        };
        match self.retune.send(retune).await {
            Ok(()) => {
                info!(
                    classes = new.classes.len(),
                    "SIGHUP: [vision] colour thresholds reloaded"
                );
                self.vision.classes = new.classes;
                self.vision.tracker = new.tracker;
            }
            Err(_) => warn!("SIGHUP: the vision thread is gone; thresholds not reloaded"),
        }
    }
}

/// The e-stop's direct path ([`crate::control::EstopPath`]): `POST /stop` pulls
/// the e-stop line (the pilot latches its supervisor on it before it polls the
/// primitive in flight again, so no mask is let through from then on), hands the link
/// an all-off at once, ahead of whatever the mission actor is doing, and marks the
/// published status as e-stopped (the pilot, too, shows the latch until it has
/// taken the stop), so that the answer and the next `GET /status` say so; the
/// actor's own stop follows through its queue.
#[derive(Debug)]
struct DirectStop {
    estop: EstopLatch,
    link: link::LinkHandle,
    status: watch::Sender<StatusSnapshot>,
}

impl crate::control::EstopPath for DirectStop {
    fn trip(&self) -> crate::safety::Pull {
        let pull = self.estop.trip();
        self.status.send_modify(|s| {
            s.status.state = crate::control::MissionState::Estop;
            s.status.safety.estop = true;
        });
        // Queued to the link here, ahead of the pilot's stop; its ack is
        // watched on a task.
        let off = self.link.all_off();
        match tokio::runtime::Handle::try_current() {
            Ok(rt) => {
                rt.spawn(async move {
                    if let Err(e) = off.await {
                        warn!("e-stop all-off (direct): {e}");
                    }
                });
            }
            Err(_) => warn!("e-stop: no runtime to watch the direct all-off's ack"),
        }
        pull
    }
}

/// Watches an actor's task: a panic (or an end before shutdown) is a failure that
/// takes the whole daemon down the shutdown path.
fn watch_task(
    tracker: &TaskTracker,
    name: &'static str,
    task: tokio::task::JoinHandle<()>,
    failed: Arc<watch::Sender<Option<String>>>,
) {
    tracker.spawn(async move {
        match task.await {
            Ok(()) => {}
            Err(e) if e.is_panic() => {
                error!("the {name} actor panicked");
                let _ = failed.send(Some(format!("the {name} actor panicked")));
            }
            Err(e) => {
                let _ = failed.send(Some(format!("the {name} actor ended: {e}")));
            }
        }
    });
}

/// `brittlestar run`: start, serve until `shutdown`, shut down.
pub async fn run(
    config: Config,
    listen: SocketAddr,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<Outcome> {
    let daemon = start(config, listen).await?;
    Ok(daemon.wait(shutdown).await)
}

// `sim::attach`'s tests load the whole config, so they live here: `sim` itself
// must not import `config` (see scripts/module-graph.py).
#[cfg(test)]
mod sim_attach_tests {
    use crate::config::Config;
    use crate::sim::attach::*;
    use crate::vision::config::CaptureSourceConfig;
    use opencv::prelude::*;
    use std::path::Path;

    fn config(port: &str) -> Config {
        let mut c = Config::load(Path::new("config/sim.toml")).expect("config/sim.toml loads");
        c.link.port = port.into();
        c.camera.width_px = 160;
        c.camera.height_px = 120;
        c.camera.fx_px = 130.0;
        c.camera.fy_px = 130.0;
        c.camera.fps = 0.0;
        c
    }

    #[test]
    fn sim_port_starts_the_robot_behind_a_pty_and_renders_its_scene() {
        let a = attach((&config(SIM_PORT)).into(), SIM_PORT).unwrap();
        let robot = a.robot.as_ref().expect("the in-process robot");
        assert_eq!(a.port_path, robot.serial_path());
        assert!(Path::new(&a.port_path).exists(), "{}", a.port_path);
        let mut frames = a.frames;
        let f = frames.next_frame().unwrap();
        assert_eq!((f.image.cols(), f.image.rows()), (160, 120));
        assert!(frames.describe().contains("simulated camera 160x120"));
        if let Some(r) = a.robot {
            r.shutdown();
        }
    }

    #[test]
    fn the_simulated_camera_without_the_simulated_robot_is_refused() {
        let e = match attach((&config("/dev/ttyACM-absent")).into(), "/dev/ttyACM-absent") {
            Err(e) => e,
            Ok(_) => panic!("a sim camera without the sim robot was accepted"),
        };
        assert!(matches!(e, AttachError::NoSimulator), "{e}");
        assert!(e.to_string().contains("[link] port = \"sim\""), "{e}");
    }

    #[test]
    fn a_real_port_and_camera_are_passed_through() {
        let dir = std::env::temp_dir().join(format!("bs-attach-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let img = opencv::core::Mat::new_rows_cols_with_default(
            48,
            64,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(90.0),
        )
        .unwrap();
        let file = dir.join("0001.png");
        assert!(opencv::imgcodecs::imwrite(
            file.to_str().unwrap(),
            &img,
            &opencv::core::Vector::new()
        )
        .unwrap());
        let mut c = config("/dev/ttyACM-absent");
        c.vision.capture.source = CaptureSourceConfig::Images {
            dir: dir.display().to_string(),
            timing: Default::default(),
        };
        let a = attach((&c).into(), &c.link.port).unwrap();
        assert_eq!(a.port_path, "/dev/ttyACM-absent");
        assert!(a.robot.is_none());
        let mut frames = a.frames;
        let f = frames.next_frame().unwrap();
        assert_eq!((f.image.cols(), f.image.rows()), (64, 48));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
