//! The recorder: every run (from goal set to reached, cleared or stopped; or one
//! primitive run by hand) written as it happens to its own directory under the
//! configured root: `run.mcap` and `trajectory.csv`. The MCAP file carries the raw
//! camera frames and what Foxglove's panels place (Foxglove's well-known schemas from
//! its SDK, protobuf: image, calibration, transforms, robot pose, scene, image
//! annotations) beside brittlestar's own typed JSON channels (run lifecycle, poses,
//! goal, primitives, masks, link and safety events, per-frame vision results); the
//! channel list is in [`channels`] and `docs/recording.md`. Both files are flushed at
//! least every `flush_interval_ms`, on whole MCAP records, so a SIGKILL loses at most
//! that much and what remains still reads. Old runs are rotated by count and total
//! size.
//!
//! It only writes what it is told; it must never block or slow the control loop
//! (events arrive on a bounded channel with `try_send`; overflow is counted and
//! dropped; image encoding happens on its own thread) and must not decide anything.
//! This module holds the thread, its handle and rotation's file side; what the
//! thread does when (a run opened, replaced or ended, a flush due, which old
//! runs go) is decided by [`lifecycle`], a sans-IO core on the time it is
//! given; one run's files are written by [`writer`], frames are copied and
//! encoded by [`image`].

pub mod channels;
mod image;
mod lifecycle;
mod writer;
pub use image::encode_image;
use lifecycle::{plan_rotation, Lifecycle, Step};
use writer::RunWriter;

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mcap::write::NoSeek;
use serde::{Deserialize, Serialize};
use serde_json::json;
use tokio::sync::oneshot;
use tracing::{debug, info, warn};

use crate::geometry::Rect;
use crate::vision::config::IntrinsicsConfig;
use channels::{Blob, FloorMarker, Topic};

/// How recorded camera frames are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    /// Lossless: `replay` sees the very pixels the daemon saw (exact replay).
    #[default]
    Png,
    /// Smaller; `replay` then tracks the decoded JPEG, not the camera's pixels.
    Jpeg,
}

impl ImageFormat {
    /// The `foxglove.CompressedImage` format name (and OpenCV's extension).
    pub fn name(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg => "jpeg",
        }
    }
}

/// The `[recorder]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Turn recording off entirely.
    pub enabled: bool,
    /// Root directory of the runs (relative paths resolve against the config file).
    pub dir: PathBuf,
    /// Raw camera frames stored per second (0 stores none; at or above the camera's
    /// rate, every frame).
    pub frame_rate_hz: f64,
    /// `png` (lossless, default) or `jpeg` for the recorded frames.
    pub image_format: ImageFormat,
    /// JPEG quality 1..=100 (with `image_format = "jpeg"`).
    pub jpeg_quality: u8,
    /// Longest time between two flushes to disk, ms (what a SIGKILL may lose).
    pub flush_interval_ms: u64,
    /// Keep at most this many runs (oldest removed first; 0: no limit).
    pub keep_runs: usize,
    /// Keep the runs' total size under this, MiB (oldest removed first; 0: no limit).
    pub max_total_mib: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: PathBuf::from("recordings"),
            frame_rate_hz: 2.0,
            image_format: ImageFormat::Png,
            jpeg_quality: 90,
            flush_interval_ms: 1000,
            keep_runs: 50,
            max_total_mib: 2048,
        }
    }
}

impl RecorderConfig {
    /// Problems with the section, as `(key, message)`.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !self.frame_rate_hz.is_finite() || self.frame_rate_hz < 0.0 {
            return Err(("frame_rate_hz", "must be a finite number >= 0".into()));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(("jpeg_quality", "must be between 1 and 100".into()));
        }
        if !(10..=60_000).contains(&self.flush_interval_ms) {
            return Err(("flush_interval_ms", "must be between 10 and 60000".into()));
        }
        Ok(())
    }
}

/// What a run's scene holds besides the robot: written once per run (and the
/// vision config, so `replay` re-runs a recording with its own settings).
#[derive(Debug, Clone, Default)]
pub struct RunScene {
    pub tank: Option<Rect>,
    pub markers: Vec<FloorMarker>,
    pub intrinsics: Option<IntrinsicsConfig>,
    /// The `[vision]` section as JSON (MCAP metadata `brittlestar.vision`).
    pub vision_config: Option<serde_json::Value>,
}

/// A raw camera frame (BGR, 8 bits per channel, rows packed).
#[derive(Debug, Clone)]
pub struct RawImage {
    pub width: u32,
    pub height: u32,
    pub bgr: Vec<u8>,
}

/// What vision made of one recorded frame.
#[derive(Debug, Clone, Default)]
pub struct FrameVision {
    /// The robot's pose `[x_m, y_m, theta_deg]` and quality, when detected or
    /// predicted; `detected` when its dots were seen in this frame.
    pub robot: Option<([f64; 3], f64)>,
    pub robot_detected: bool,
    pub goal: Option<[f64; 2]>,
    /// The floor calibration's bound on its world error over the tank floor;
    /// `None` when uncalibrated or unverified.
    pub calibration_error_mm: Option<f64>,
    /// Why the floor calibration in use cannot see its own error.
    pub calibration_unverified: Option<String>,
    pub markers_seen: u32,
    /// The camera's extrinsics `(r, t)` (`p_cam = r p_world + t`), when known.
    pub camera_from_world: Option<([[f64; 3]; 3], [f64; 3])>,
    pub blobs: Vec<Blob>,
}

/// One raw frame for the recording, with what vision made of it.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    pub image: RawImage,
    pub seq: u64,
    /// The source's clock (seconds since its stream started), as the pipeline saw it.
    pub timestamp_s: f64,
    pub vision: FrameVision,
}

/// One thing that happened, for the recording.
#[derive(Debug, Clone)]
pub enum RecordEvent {
    /// A run begins (a goal was set, or a primitive is run by hand).
    RunStart {
        label: String,
        goal: serde_json::Value,
    },
    /// The run ends.
    RunEnd { reason: String },
    /// A measured robot pose (world frame).
    Pose {
        x_m: f64,
        y_m: f64,
        theta_deg: f64,
        quality: f64,
        /// Current goal point, if known (for the CSV's distance column).
        goal_m: Option<[f64; 2]>,
        state: &'static str,
    },
    /// The goal (point, or the marker's position when following).
    Goal { x_m: f64, y_m: f64, follow: bool },
    /// A primitive starts: where from, and where its prediction puts its end
    /// (world frame; `[x_m, y_m, theta_deg]`).
    PrimitiveStart {
        name: String,
        start: [f64; 3],
        predicted_end: [f64; 3],
    },
    /// One primitive, with its predicted and measured displacement (world frame).
    Primitive {
        name: String,
        predicted_m: [f64; 2],
        measured_m: Option<[f64; 2]>,
        start: [f64; 3],
        end: Option<[f64; 3]>,
        duration_s: f64,
        outcome: String,
    },
    /// A mask sent to the robot and what its ack said.
    Mask {
        seq: u16,
        mask: u32,
        lease_ms: u32,
        applied: Option<u32>,
        refused: Option<u32>,
        result: brittlestar_protocol::AckResult,
    },
    /// Link up/down, trips, reconnects.
    Link(channels::LinkRecord),
    /// A goal's lifecycle: `started`, `waypoint_reached`, `leg`, `ended` (with
    /// its result), on the run topic of the goal's recording.
    Lifecycle {
        goal_id: u64,
        event: &'static str,
        detail: serde_json::Value,
    },
    /// A raw camera frame and its vision result (taken when [`RecorderHandle::frame_due`]).
    Frame(Box<FrameRecord>),
}

impl RecordEvent {
    /// The record of a link event: a [`channels::LinkRecord`] on
    /// `/link/events`, or for an acknowledged `Actuate` or `AllOff` its mask
    /// on `/link/masks` (every one the robot answered, the e-stop's and the
    /// session start's all-offs included); `None` for an ack of anything else.
    pub fn from_link(ev: &crate::link::LinkEvent) -> Option<Self> {
        use crate::link::LinkEvent;
        use brittlestar_protocol::HostMsg;
        use channels::LinkRecord;
        Some(match ev {
            LinkEvent::Up { robot_version } => RecordEvent::Link(LinkRecord::Up {
                robot_version: *robot_version,
            }),
            LinkEvent::Lost { reason } => RecordEvent::Link(LinkRecord::Lost {
                reason: reason.clone(),
            }),
            LinkEvent::Trip(t) => RecordEvent::Link(LinkRecord::trip(t)),
            LinkEvent::CentralLink { up } => RecordEvent::Link(LinkRecord::CentralLink { up: *up }),
            LinkEvent::HostSilent { silent_ms } => RecordEvent::Link(LinkRecord::HostSilent {
                silent_ms: *silent_ms,
            }),
            LinkEvent::Acked { seq, sent, ack } => {
                let (mask, lease_ms) = match sent {
                    HostMsg::Actuate { mask, lease_ms } => (mask.bits(), *lease_ms),
                    HostMsg::AllOff => (0, 0),
                    _ => return None,
                };
                RecordEvent::Mask {
                    seq: *seq,
                    mask,
                    lease_ms,
                    applied: Some(ack.applied.bits()),
                    refused: Some(ack.refused.bits()),
                    result: ack.result,
                }
            }
        })
    }
}

/// One run written synchronously, at the times the caller gives, through the
/// recorder's own writer and channels: what a tool on simulated time records
/// (`fit-sim --simulate`), so that its files are the daemon's, message for
/// message. The recorder thread's lifecycle (rotation, flush cadence, a run
/// replaced by the next) is not involved: the caller opens one run in a
/// directory of its choice and finishes it.
pub struct RunFile {
    writer: RunWriter,
    stats: RecorderStats,
}

impl RunFile {
    /// Opens the run in `dir`: its `/run` start (`label`, `goal`, as the
    /// daemon writes it for a goal) and the scene at `at`, which is also the
    /// origin of the run's times (the trajectory's `t_s`).
    pub fn create(
        dir: &Path,
        label: &str,
        goal: serde_json::Value,
        scene: &RunScene,
        at: Instant,
    ) -> Result<Self, RecorderError> {
        let wall0_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
            .unwrap_or(0);
        let mut writer = RunWriter::open(
            dir.to_path_buf(),
            ImageFormat::default(),
            scene,
            wall0_ns,
            at,
        )?;
        let stats = RecorderStats::default();
        writer.write_start(at, label, goal, scene, &stats);
        Ok(Self { writer, stats })
    }

    /// Writes `ev` at `at` as the recorder thread would (a `RunStart` or
    /// `RunEnd` is not a message of the run: this file is one run).
    pub fn record(&mut self, ev: RecordEvent, at: Instant) {
        self.writer.write_event(ev, at, &self.stats);
    }

    /// Ends the run (`/run` end with `reason` at `at`) and writes its summary;
    /// the bytes written. A write that failed on the way is an error here.
    pub fn finish(mut self, reason: &str, at: Instant) -> Result<u64, RecorderError> {
        let end = json!({"event": "end", "reason": reason});
        self.writer
            .write_json(channels::Topic::Run, at, &end, &self.stats);
        let failed = self.stats.write_errors.load(Ordering::Relaxed);
        let dir = self.writer.dir.clone();
        let bytes = self.writer.finish()?;
        if failed > 0 {
            return Err(RecorderError::Io {
                path: dir,
                source: io::Error::other(format!("{failed} message(s) could not be written")),
            });
        }
        Ok(bytes)
    }
}

/// Statistics of the recorder.
#[derive(Debug, Default)]
pub struct RecorderStats {
    pub dropped_events: AtomicU64,
    pub bytes_written: AtomicU64,
    pub runs: AtomicU64,
    pub write_errors: AtomicU64,
}

enum Cmd {
    Event(RecordEvent, Instant),
    /// A raw frame, compressed by the encoder stage (or why it could not be).
    Frame(Box<FrameRecord>, Result<Vec<u8>, String>, Instant),
    Close(oneshot::Sender<()>),
}

/// A raw frame on its way to the encoder stage, stamped when it was handed over.
type RawFrame = (Box<FrameRecord>, Instant);

/// When the next frame is wanted: only while a run records, at `frame_rate_hz`,
/// and while fewer than [`FRAMES_IN_FLIGHT`] frames wait for the recorder (a slow
/// disk or encoder drops frames instead of queueing megabytes of pixels).
#[derive(Debug)]
struct FrameGate {
    period: Option<Duration>,
    recording: AtomicBool,
    last: Mutex<Option<Instant>>,
    in_flight: AtomicUsize,
}

/// Raw frames handed over but not yet written, at most.
const FRAMES_IN_FLIGHT: usize = 2;

impl FrameGate {
    /// A frame was written or dropped: the camera may hand over the next one.
    fn release(&self) {
        let _ = self
            .in_flight
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| {
                Some(n.saturating_sub(1))
            });
    }
}

/// The cloneable handle; recording never blocks the caller.
#[derive(Clone, Debug)]
pub struct RecorderHandle {
    tx: std::sync::mpsc::SyncSender<Cmd>,
    /// Raw frames go to the encoder stage first (PNG takes ~0.3 s a frame on a
    /// loaded machine: on the recorder's own thread it would hold back the flushes).
    frames: std::sync::mpsc::SyncSender<RawFrame>,
    stats: Arc<RecorderStats>,
    gate: Arc<FrameGate>,
}

impl std::fmt::Debug for Cmd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("recorder command")
    }
}

impl RecorderHandle {
    /// Queues an event; when the queue is full it is dropped and counted.
    pub fn record(&self, ev: RecordEvent) {
        match ev {
            RecordEvent::Frame(f) => {
                if self.frames.try_send((f, Instant::now())).is_err() {
                    self.stats.dropped_events.fetch_add(1, Ordering::Relaxed);
                    self.gate.release();
                }
            }
            ev => {
                if self.tx.try_send(Cmd::Event(ev, Instant::now())).is_err() {
                    self.stats.dropped_events.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Whether the camera should hand over the frame it has now (a run is being
    /// recorded and a frame period has passed); a `true` takes the slot. Callers
    /// copy pixels only then.
    pub fn frame_due(&self, now: Instant) -> bool {
        let Some(period) = self.gate.period else {
            return false;
        };
        if !self.gate.recording.load(Ordering::Relaxed)
            || self.gate.in_flight.load(Ordering::Relaxed) >= FRAMES_IN_FLIGHT
        {
            return false;
        }
        let Ok(mut last) = self.gate.last.lock() else {
            return false;
        };
        // A little slack so a frame rate equal to the camera's takes every frame.
        if last.is_some_and(|t| now.saturating_duration_since(t) < period.mul_f64(0.9)) {
            return false;
        }
        *last = Some(now);
        self.gate.in_flight.fetch_add(1, Ordering::Relaxed);
        true
    }

    /// Ends the current run (if any), flushes and closes the files; waits for it.
    pub async fn close(&self) {
        let (tx, rx) = oneshot::channel();
        let mut cmd = Cmd::Close(tx);
        // The queue may be momentarily full: retry without blocking the runtime.
        loop {
            match self.tx.try_send(cmd) {
                Ok(()) => break,
                Err(std::sync::mpsc::TrySendError::Full(c)) => {
                    cmd = c;
                    tokio::time::sleep(Duration::from_millis(2)).await;
                }
                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => return,
            }
        }
        let _ = rx.await;
    }

    pub fn stats(&self) -> &Arc<RecorderStats> {
        &self.stats
    }
}

/// Recorder errors.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("cannot create the recordings directory {}: {source}", dir.display())]
    Dir { dir: PathBuf, source: io::Error },
    #[error("cannot write {}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// [`spawn_with`] without a scene (no tank, markers, intrinsics or vision config).
pub fn spawn(
    config: RecorderConfig,
) -> Result<(RecorderHandle, std::thread::JoinHandle<()>), RecorderError> {
    spawn_with(config, RunScene::default())
}

/// Starts the recorder on a blocking thread (disk writes stay off the runtime).
/// Returns the handle and the thread's join handle (ends after [`RecorderHandle::close`]
/// or when every handle is dropped).
pub fn spawn_with(
    config: RecorderConfig,
    scene: RunScene,
) -> Result<(RecorderHandle, std::thread::JoinHandle<()>), RecorderError> {
    if config.enabled {
        fs::create_dir_all(&config.dir).map_err(|source| RecorderError::Dir {
            dir: config.dir.clone(),
            source,
        })?;
    }
    let (tx, rx) = std::sync::mpsc::sync_channel(4096);
    let stats = Arc::new(RecorderStats::default());
    let gate = Arc::new(FrameGate {
        period: (config.enabled && config.frame_rate_hz > 0.0)
            .then(|| Duration::from_secs_f64(1.0 / config.frame_rate_hz)),
        recording: AtomicBool::new(false),
        last: Mutex::new(None),
        in_flight: AtomicUsize::new(0),
    });
    let (frames_tx, frames_rx) = std::sync::mpsc::sync_channel::<RawFrame>(FRAMES_IN_FLIGHT);
    let handle = RecorderHandle {
        tx: tx.clone(),
        frames: frames_tx,
        stats: stats.clone(),
        gate: gate.clone(),
    };
    let (format, quality) = (config.image_format, config.jpeg_quality);
    let (enc_stats, enc_gate) = (stats.clone(), gate.clone());
    // The encoder stage: compresses raw frames and hands them to the recorder
    // thread; it ends when every handle is dropped (then the recorder's queue
    // disconnects too).
    std::thread::Builder::new()
        .name("recorder-encode".into())
        .spawn(move || {
            while let Ok((f, at)) = frames_rx.recv() {
                let data = encode_image(&f.image, format, quality);
                if tx.try_send(Cmd::Frame(f, data, at)).is_err() {
                    enc_stats.dropped_events.fetch_add(1, Ordering::Relaxed);
                    enc_gate.release();
                }
            }
        })
        .map_err(|source| RecorderError::Io {
            path: PathBuf::from("<recorder encoder thread>"),
            source,
        })?;
    let thread = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || run_thread(config, scene, rx, stats, gate))
        .map_err(|source| RecorderError::Io {
            path: PathBuf::from("<recorder thread>"),
            source,
        })?;
    Ok((handle, thread))
}

fn run_thread(
    config: RecorderConfig,
    scene: RunScene,
    rx: std::sync::mpsc::Receiver<Cmd>,
    stats: Arc<RecorderStats>,
    gate: Arc<FrameGate>,
) {
    use std::sync::mpsc::RecvTimeoutError;
    let mut life = Lifecycle::new(&config, Instant::now());
    let mut run: Option<RunWriter> = None;
    let perform =
        |steps: Vec<Step>, at: Instant, run: &mut Option<RunWriter>, life: &mut Lifecycle| {
            for step in steps {
                perform_step(step, at, &config, &scene, run, life, &stats);
            }
        };
    loop {
        let wait = life.flush_due().saturating_duration_since(Instant::now());
        match rx.recv_timeout(wait) {
            Ok(Cmd::Event(ev, at)) => {
                let steps = life.event(ev);
                perform(steps, at, &mut run, &mut life);
                gate.recording.store(life.recording(), Ordering::Relaxed);
            }
            Ok(Cmd::Frame(f, data, at)) => {
                if let Some(r) = run.as_mut() {
                    r.write_frame(*f, data, at, &stats);
                }
                // Written (or dropped): the camera may hand over the next one.
                gate.release();
            }
            Ok(Cmd::Close(reply)) => {
                let steps = life.close().into_iter().collect();
                perform(steps, Instant::now(), &mut run, &mut life);
                let _ = reply.send(());
                return;
            }
            Err(RecvTimeoutError::Disconnected) => {
                let steps = life.close().into_iter().collect();
                perform(steps, Instant::now(), &mut run, &mut life);
                return;
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
        let now = Instant::now();
        let steps = life.tick(now).into_iter().collect();
        perform(steps, now, &mut run, &mut life);
    }
}

/// Performs one of the lifecycle's steps at `at` (the time of the input that
/// asked for it).
fn perform_step(
    step: Step,
    at: Instant,
    config: &RecorderConfig,
    scene: &RunScene,
    run: &mut Option<RunWriter>,
    life: &mut Lifecycle,
    stats: &RecorderStats,
) {
    match step {
        Step::Finish { reason } => {
            if let Some(r) = run.take() {
                finish(r, &reason, at, stats);
            }
        }
        Step::Rotate {
            keep,
            max_total_mib,
        } => rotate(&config.dir, keep, max_total_mib),
        Step::Open { label, goal } => match RunWriter::create(config, scene, &label) {
            Ok(mut r) => {
                info!(dir = %r.dir.display(), "recording a run");
                stats.runs.fetch_add(1, Ordering::Relaxed);
                r.write_start(at, &label, goal, scene, stats);
                *run = Some(r);
            }
            Err(e) => {
                life.open_failed();
                stats.write_errors.fetch_add(1, Ordering::Relaxed);
                warn!("recorder: cannot start a run: {e}");
            }
        },
        Step::Write(ev) => {
            if let Some(r) = run.as_mut() {
                r.write_event(ev, at, stats);
            }
        }
        Step::Flush => {
            if let Some(r) = run.as_mut() {
                if let Err(e) = r.flush() {
                    stats.write_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("recorder: flush failed: {e}");
                }
                stats
                    .bytes_written
                    .store(r.bytes_total(), Ordering::Relaxed);
            }
        }
    }
}

fn finish(mut r: RunWriter, reason: &str, at: Instant, stats: &RecorderStats) {
    r.write_json(
        Topic::Run,
        at,
        &json!({"event": "end", "reason": reason}),
        stats,
    );
    let dir = r.dir.clone();
    match r.finish() {
        Ok(bytes) => {
            stats.bytes_written.store(bytes, Ordering::Relaxed);
            info!(dir = %dir.display(), reason, "run recorded");
        }
        Err(e) => {
            stats.write_errors.fetch_add(1, Ordering::Relaxed);
            warn!(dir = %dir.display(), "recorder: closing the run failed: {e}");
        }
    }
}

/// Removes the oldest run directories so that at most `keep` remain and their total
/// size stays under `max_total_mib` (0 disables either rule).
pub fn rotate(root: &Path, keep: usize, max_total_mib: u64) {
    let Ok(entries) = fs::read_dir(root) else {
        return;
    };
    let runs: Vec<(PathBuf, u64)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter(|e| e.file_name().to_string_lossy().starts_with("run-"))
        .map(|e| {
            let p = e.path();
            let size = dir_size(&p);
            (p, size)
        })
        .collect();
    for path in plan_rotation(runs, keep, max_total_mib) {
        match fs::remove_dir_all(&path) {
            Ok(()) => debug!(dir = %path.display(), "recorder: rotated out an old run"),
            Err(e) => warn!(dir = %path.display(), "recorder: cannot remove an old run: {e}"),
        }
    }
}

fn dir_size(p: &Path) -> u64 {
    fs::read_dir(p)
        .map(|it| {
            it.filter_map(Result::ok)
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

/// `YYYYMMDDTHHMMSSZ` for a UNIX time in seconds (UTC): humantime's RFC 3339
/// without its separators. Past the year 9999 (which RFC 3339 cannot write) it
/// gives 9999-12-31T23:59:59.
pub fn utc_stamp(unix_s: u64) -> String {
    const LAST_RFC3339_S: u64 = 253_402_300_799;
    let at = UNIX_EPOCH + Duration::from_secs(unix_s.min(LAST_RFC3339_S));
    humantime::format_rfc3339_seconds(at)
        .to_string()
        .replace(['-', ':'], "")
}

/// Standard base64 with padding (what Foxglove's JSON `bytes` fields expect).
pub fn base64(data: &[u8]) -> String {
    use ::base64::Engine as _;
    ::base64::engine::general_purpose::STANDARD.encode(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        assert_eq!(utc_stamp(951_782_400), "20000229T000000Z");
        assert_eq!(utc_stamp(1_796_990_706), "20261211T120506Z"); // `date -u -d @1796990706`
    }

    #[test]
    fn rotation_keeps_the_newest_by_count_and_size() {
        let root = std::env::temp_dir().join(format!("bs-rot-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        for i in 0..5 {
            let d = root.join(format!("run-2026010{i}T000000Z-x"));
            fs::create_dir_all(&d).unwrap();
            fs::write(d.join("run.mcap"), vec![0u8; 600 * 1024]).unwrap();
        }
        fs::create_dir_all(root.join("not-a-run")).unwrap();
        rotate(&root, 3, 0);
        let mut left: Vec<String> = fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(
            left,
            [
                "not-a-run",
                "run-20260102T000000Z-x",
                "run-20260103T000000Z-x",
                "run-20260104T000000Z-x"
            ]
        );
        rotate(&root, 0, 1); // 1 MiB: only one 600 KiB run fits
        let runs = fs::read_dir(&root).unwrap().count();
        assert_eq!(runs, 2, "one run and the foreign directory");
        assert!(root.join("run-20260104T000000Z-x").exists());
        let _ = fs::remove_dir_all(&root);
    }
}
