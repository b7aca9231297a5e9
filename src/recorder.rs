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

pub mod channels;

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
    let flush_every = Duration::from_millis(config.flush_interval_ms);
    let mut run: Option<RunWriter> = None;
    let mut last_flush = Instant::now();
    loop {
        let wait = (last_flush + flush_every).saturating_duration_since(Instant::now());
        match rx.recv_timeout(wait) {
            Ok(Cmd::Event(ev, at)) => {
                if config.enabled {
                    handle_event(&config, &scene, &mut run, ev, at, &stats);
                    gate.recording.store(run.is_some(), Ordering::Relaxed);
                }
            }
            Ok(Cmd::Frame(f, data, at)) => {
                if let Some(r) = run.as_mut() {
                    r.write_frame(*f, data, at, &stats);
                }
                // Written (or dropped): the camera may hand over the next one.
                gate.release();
            }
            Ok(Cmd::Close(reply)) => {
                if let Some(r) = run.take() {
                    finish(r, "shutdown", &stats);
                }
                let _ = reply.send(());
                return;
            }
            Err(RecvTimeoutError::Disconnected) => {
                if let Some(r) = run.take() {
                    finish(r, "shutdown", &stats);
                }
                return;
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
        if last_flush.elapsed() >= flush_every {
            if let Some(r) = run.as_mut() {
                if let Err(e) = r.flush() {
                    stats.write_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("recorder: flush failed: {e}");
                }
                stats
                    .bytes_written
                    .store(r.bytes_total(), Ordering::Relaxed);
            }
            last_flush = Instant::now();
        }
    }
}

fn handle_event(
    config: &RecorderConfig,
    scene: &RunScene,
    run: &mut Option<RunWriter>,
    ev: RecordEvent,
    at: Instant,
    stats: &RecorderStats,
) {
    match ev {
        RecordEvent::RunStart { label, goal } => {
            if let Some(r) = run.take() {
                finish(r, "replaced", stats);
            }
            rotate(
                &config.dir,
                config.keep_runs.saturating_sub(1),
                config.max_total_mib,
            );
            match RunWriter::create(config, scene, &label) {
                Ok(mut r) => {
                    info!(dir = %r.dir.display(), "recording a run");
                    stats.runs.fetch_add(1, Ordering::Relaxed);
                    let g = json!({"label": label, "goal": goal, "event": "start"});
                    r.write_json(Topic::Run, at, &g, stats);
                    r.write_scene(at, scene, stats);
                    *run = Some(r);
                }
                Err(e) => {
                    stats.write_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("recorder: cannot start a run: {e}");
                }
            }
        }
        RecordEvent::RunEnd { reason } => {
            if let Some(r) = run.take() {
                finish(r, &reason, stats);
            }
        }
        other => {
            if let Some(r) = run.as_mut() {
                r.write_event(other, at, stats);
            }
        }
    }
}

fn finish(mut r: RunWriter, reason: &str, stats: &RecorderStats) {
    let at = Instant::now();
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
    let mut runs: Vec<(PathBuf, u64)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter(|e| e.file_name().to_string_lossy().starts_with("run-"))
        .map(|e| {
            let p = e.path();
            let size = dir_size(&p);
            (p, size)
        })
        .collect();
    // Names start with a UTC timestamp, so name order is age order.
    runs.sort();
    let max_bytes = max_total_mib.saturating_mul(1024 * 1024);
    let mut total: u64 = runs.iter().map(|r| r.1).sum();
    let mut count = runs.len();
    for (path, size) in runs {
        let too_many = keep > 0 && count > keep;
        let too_big = max_bytes > 0 && total > max_bytes;
        if !too_many && !too_big {
            break;
        }
        match fs::remove_dir_all(&path) {
            Ok(()) => debug!(dir = %path.display(), "recorder: rotated out an old run"),
            Err(e) => warn!(dir = %path.display(), "recorder: cannot remove an old run: {e}"),
        }
        total = total.saturating_sub(size);
        count -= 1;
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

/// The MCAP file behind the writer: records are held in memory between flushes;
/// each flush writes them in one call at the end of the committed data, followed
/// by a provisional end (`DataEnd` + a `Footer` without summary + the magic), which
/// the next flush overwrites. So the file on disk is at every moment a complete
/// MCAP file a reader opens (linearly, as it has no index) holding everything up
/// to the last flush; only [`McapFile::finish`] ends it with the real summary.
struct McapFile {
    file: File,
    path: PathBuf,
    committed: u64,
    pending: Vec<u8>,
    finished: bool,
}

/// DataEnd (crc 0: not computed), Footer (no summary), magic.
fn provisional_end() -> Vec<u8> {
    let mut v = Vec::with_capacity(9 + 4 + 9 + 20 + 8);
    v.push(0x0F);
    v.extend_from_slice(&4u64.to_le_bytes());
    v.extend_from_slice(&0u32.to_le_bytes());
    v.push(0x02);
    v.extend_from_slice(&20u64.to_le_bytes());
    v.extend_from_slice(&0u64.to_le_bytes()); // summary_start: none
    v.extend_from_slice(&0u64.to_le_bytes()); // summary_offset_start: none
    v.extend_from_slice(&0u32.to_le_bytes()); // summary_crc
    v.extend_from_slice(b"\x89MCAP0\r\n");
    v
}

impl McapFile {
    fn commit(&mut self, with_tail: bool) -> io::Result<()> {
        use std::io::{Seek, SeekFrom};
        let mut out = std::mem::take(&mut self.pending);
        let body = out.len() as u64;
        if with_tail {
            out.extend_from_slice(&provisional_end());
        }
        self.file.seek(SeekFrom::Start(self.committed))?;
        self.file.write_all(&out)?;
        self.file.set_len(self.committed + out.len() as u64)?;
        self.committed += body;
        Ok(())
    }

    /// Writes what is pending with no provisional end (after `Writer::finish`).
    fn finish(&mut self) -> io::Result<()> {
        self.finished = true;
        self.commit(false)
    }
}

impl Write for McapFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        if self.finished {
            return self.commit(false);
        }
        self.commit(true)
    }
}

/// A writer that counts the bytes passing through it.
struct Counting<W> {
    inner: W,
    bytes: u64,
}

impl<W: Write> Write for Counting<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// One run's open files.
struct RunWriter {
    dir: PathBuf,
    mcap: Option<mcap::Writer<NoSeek<McapFile>>>,
    csv: Counting<BufWriter<File>>,
    channels: BTreeMap<Topic, u16>,
    seq: u32,
    /// Wall clock at `t0`, ns since the UNIX epoch; log times are `wall0 + (at - t0)`.
    wall0_ns: u64,
    t0: Instant,
    image_format: ImageFormat,
    intrinsics: Option<IntrinsicsConfig>,
    goal_m: Option<[f64; 2]>,
    last_pose: Option<[f64; 2]>,
    /// The springs on by the last ack and trips (`/robot/smas`, `/robot/limbs`).
    sma_state: u32,
}

impl RunWriter {
    fn create(
        config: &RecorderConfig,
        scene: &RunScene,
        label: &str,
    ) -> Result<RunWriter, RecorderError> {
        let root = config.dir.as_path();
        let now = SystemTime::now();
        let wall0_ns = now
            .duration_since(UNIX_EPOCH)
            .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
            .unwrap_or(0);
        let safe: String = label
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .take(40)
            .collect();
        let base = format!("run-{}-{safe}", utc_stamp(wall0_ns / 1_000_000_000));
        let mut dir = root.join(&base);
        let mut n = 1;
        while dir.exists() {
            n += 1;
            dir = root.join(format!("{base}-{n}"));
        }
        fs::create_dir_all(&dir).map_err(|source| RecorderError::Io {
            path: dir.clone(),
            source,
        })?;
        let open = |name: &str| -> Result<Counting<BufWriter<File>>, RecorderError> {
            let path = dir.join(name);
            let f = File::create(&path).map_err(|source| RecorderError::Io { path, source })?;
            Ok(Counting {
                inner: BufWriter::with_capacity(256 * 1024, f),
                bytes: 0,
            })
        };
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(format!("brittlestar {}", env!("CARGO_PKG_VERSION")))
            .disable_seeking(true)
            .chunk_size(Some(512 * 1024));
        let mcap_path = dir.join("run.mcap");
        let file = File::create(&mcap_path).map_err(|source| RecorderError::Io {
            path: mcap_path.clone(),
            source,
        })?;
        let mut mcap = opts.create(NoSeek::new(McapFile {
            file,
            path: mcap_path,
            committed: 0,
            pending: Vec::new(),
            finished: false,
        }))?;
        let mut channels = BTreeMap::new();
        for t in Topic::ALL {
            let spec = t.spec();
            let sid = mcap.add_schema(&spec.schema_name, &spec.schema_encoding, &spec.schema)?;
            let cid =
                mcap.add_channel(sid, spec.topic, &spec.message_encoding, &BTreeMap::new())?;
            channels.insert(t, cid);
        }
        if let Some(v) = &scene.vision_config {
            let mut m = BTreeMap::new();
            m.insert("vision".to_string(), v.to_string());
            m.insert(
                "image_format".to_string(),
                config.image_format.name().to_string(),
            );
            mcap.write_metadata(&mcap::records::Metadata {
                name: "brittlestar".into(),
                metadata: m,
            })?;
        }
        let mut csv = open("trajectory.csv")?;
        writeln!(
            csv,
            "t_s,unix_time_s,x_m,y_m,theta_deg,quality,goal_x_m,goal_y_m,distance_m,state"
        )
        .map_err(|source| RecorderError::Io {
            path: dir.join("trajectory.csv"),
            source,
        })?;
        // Headers on disk at once: even a run killed in its first second opens.
        mcap.flush()?;
        csv.flush().map_err(|source| RecorderError::Io {
            path: dir.join("trajectory.csv"),
            source,
        })?;
        Ok(RunWriter {
            dir,
            mcap: Some(mcap),
            csv,
            channels,
            seq: 0,
            wall0_ns,
            t0: Instant::now(),
            image_format: config.image_format,
            intrinsics: scene.intrinsics,
            goal_m: None,
            last_pose: None,
            sma_state: 0,
        })
    }

    fn log_time(&self, at: Instant) -> u64 {
        let d = at.saturating_duration_since(self.t0);
        self.wall0_ns
            .saturating_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    }

    /// The springs' state, on `/robot/smas` (a number per spring) and
    /// `/robot/limbs` (the limbs coloured by it), written when it changes.
    fn write_sma_state(&mut self, at: Instant, state: u32, stats: &RecorderStats) {
        if state == self.sma_state {
            return;
        }
        self.sma_state = state;
        self.write_bytes(Topic::Smas, at, &channels::sma_states_json(state), stats);
        let t = self.log_time(at);
        self.write_bytes(Topic::Limbs, at, &channels::limbs_scene(t, state), stats);
    }

    fn write_json(
        &mut self,
        topic: Topic,
        at: Instant,
        value: &serde_json::Value,
        stats: &RecorderStats,
    ) {
        self.write_bytes(topic, at, &channels::json_bytes(value), stats);
    }

    fn write_bytes(&mut self, topic: Topic, at: Instant, data: &[u8], stats: &RecorderStats) {
        let Some(&channel_id) = self.channels.get(&topic) else {
            return;
        };
        self.seq = self.seq.wrapping_add(1);
        let t = self.log_time(at);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.seq,
            log_time: t,
            publish_time: t,
        };
        let Some(mcap) = self.mcap.as_mut() else {
            return;
        };
        if let Err(e) = mcap.write_to_known_channel(&header, data) {
            stats.write_errors.fetch_add(1, Ordering::Relaxed);
            warn!("recorder: mcap write failed: {e}");
        }
    }

    /// The tank and the floor markers, once at the start of the run.
    fn write_scene(&mut self, at: Instant, scene: &RunScene, stats: &RecorderStats) {
        if let Some(tank) = scene.tank {
            let msg = channels::scene_fixed(self.log_time(at), tank, &scene.markers);
            self.write_bytes(Topic::Scene, at, &msg, stats);
        }
    }

    fn write_goal_scene(
        &mut self,
        at: Instant,
        predicted_end: Option<[f64; 2]>,
        stats: &RecorderStats,
    ) {
        if let Some(goal) = self.goal_m {
            let msg = channels::scene_goal(self.log_time(at), goal, self.last_pose, predicted_end);
            self.write_bytes(Topic::Scene, at, &msg, stats);
        }
    }

    fn write_event(&mut self, ev: RecordEvent, at: Instant, stats: &RecorderStats) {
        match ev {
            RecordEvent::RunStart { .. } | RecordEvent::RunEnd { .. } => {}
            RecordEvent::Pose {
                x_m,
                y_m,
                theta_deg,
                quality,
                goal_m,
                state,
            } => {
                if goal_m.is_some() {
                    self.goal_m = goal_m;
                }
                let first = self.last_pose.is_none();
                self.last_pose = Some([x_m, y_m]);
                let msg = channels::pose_json(x_m, y_m, theta_deg, quality, state);
                self.write_bytes(Topic::Pose, at, &msg, stats);
                let (pose, tf) = channels::robot_pose(self.log_time(at), x_m, y_m, theta_deg);
                self.write_bytes(Topic::PoseInFrame, at, &pose, stats);
                self.write_bytes(Topic::Tf, at, &tf, stats);
                if first {
                    self.write_goal_scene(at, None, stats);
                }
                let t = at.saturating_duration_since(self.t0).as_secs_f64();
                let unix = self.log_time(at) as f64 / 1e9;
                let (gx, gy, dist) = match self.goal_m {
                    Some([gx, gy]) => {
                        let d = ((gx - x_m).powi(2) + (gy - y_m).powi(2)).sqrt();
                        (format!("{gx:.5}"), format!("{gy:.5}"), format!("{d:.5}"))
                    }
                    None => (String::new(), String::new(), String::new()),
                };
                if let Err(e) = writeln!(
                    self.csv,
                    "{t:.4},{unix:.4},{x_m:.5},{y_m:.5},{theta_deg:.3},{quality:.3},{gx},{gy},{dist},{state}"
                ) {
                    stats.write_errors.fetch_add(1, Ordering::Relaxed);
                    warn!("recorder: csv write failed: {e}");
                }
            }
            RecordEvent::Goal { x_m, y_m, follow } => {
                self.goal_m = Some([x_m, y_m]);
                let msg = channels::goal_json(x_m, y_m, follow);
                self.write_bytes(Topic::Goal, at, &msg, stats);
                self.write_goal_scene(at, None, stats);
            }
            RecordEvent::PrimitiveStart {
                name,
                start,
                predicted_end,
            } => {
                let predicted_m = [predicted_end[0] - start[0], predicted_end[1] - start[1]];
                self.write_json(
                    Topic::PrimitiveStart,
                    at,
                    &json!({"name": name, "start": start, "predicted_m": predicted_m,
                            "predicted_end": predicted_end}),
                    stats,
                );
                self.last_pose = Some([start[0], start[1]]);
                self.write_goal_scene(at, Some([predicted_end[0], predicted_end[1]]), stats);
            }
            RecordEvent::Primitive {
                name,
                predicted_m,
                measured_m,
                start,
                end,
                duration_s,
                outcome,
            } => {
                let norm = |v: [f64; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
                let t_end = at.saturating_duration_since(self.t0).as_secs_f64();
                self.write_json(
                    Topic::Primitive,
                    at,
                    &json!({"name": name, "predicted_m": predicted_m, "measured_m": measured_m,
                            "predicted_norm_m": norm(predicted_m),
                            "measured_norm_m": measured_m.map(norm),
                            "t_start_s": (t_end - duration_s).max(0.0),
                            "start": start, "end": end, "duration_s": duration_s,
                            "outcome": outcome}),
                    stats,
                );
                if let Some(e) = end {
                    self.last_pose = Some([e[0], e[1]]);
                }
                self.write_goal_scene(at, None, stats);
            }
            RecordEvent::Mask {
                seq,
                mask,
                lease_ms,
                applied,
                refused,
                result,
            } => {
                let on = channels::smas_on(mask);
                if let Some(r) = refused.filter(|&r| r != 0) {
                    self.write_json(
                        Topic::Safety,
                        at,
                        &json!({"kind": "mask_refused",
                                "detail": {"seq": seq, "mask": mask, "refused": r,
                                           "smas_refused": channels::smas_on(r),
                                           "result": result}}),
                        stats,
                    );
                }
                self.write_json(
                    Topic::Mask,
                    at,
                    &json!({"seq": seq, "mask": mask, "lease_ms": lease_ms, "smas_on": on,
                            "applied": applied, "refused": refused, "result": result}),
                    stats,
                );
                // What the springs do: the robot's answer when it gave one, else
                // the command less what it refused.
                self.write_sma_state(at, applied.unwrap_or(mask & !refused.unwrap_or(0)), stats);
            }
            RecordEvent::Link(ev) => {
                match &ev {
                    channels::LinkRecord::RobotTrip { mask, .. }
                    | channels::LinkRecord::CommandedOff { mask, .. } => {
                        self.write_sma_state(at, self.sma_state & !mask, stats);
                    }
                    // The central switched the robot off.
                    channels::LinkRecord::HostSilent { .. } => self.write_sma_state(at, 0, stats),
                    _ => {}
                }
                let msg = serde_json::to_value(&ev).unwrap_or_default();
                if let Some(k) = ev.safety_kind() {
                    self.write_json(
                        Topic::Safety,
                        at,
                        &json!({"kind": k, "detail": msg["detail"]}),
                        stats,
                    );
                }
                self.write_json(Topic::Link, at, &msg, stats);
            }
            RecordEvent::Lifecycle {
                goal_id,
                event,
                detail,
            } => self.write_json(
                Topic::Run,
                at,
                &json!({"event": event, "goal_id": goal_id, "detail": detail}),
                stats,
            ),
            // Frames reach the recorder thread encoded, as `Cmd::Frame`.
            RecordEvent::Frame(_) => {}
        }
    }

    /// The raw image (compressed here, off the camera's thread), its calibration,
    /// the world→camera transform, the detections and the per-frame vision result.
    fn write_frame(
        &mut self,
        f: FrameRecord,
        encoded: Result<Vec<u8>, String>,
        at: Instant,
        stats: &RecorderStats,
    ) {
        let t = self.log_time(at);
        match encoded {
            Ok(data) => {
                let msg = channels::image(t, data, self.image_format.name());
                self.write_bytes(Topic::Image, at, &msg, stats);
            }
            Err(e) => {
                stats.write_errors.fetch_add(1, Ordering::Relaxed);
                warn!("recorder: cannot encode frame {}: {e}", f.seq);
            }
        }
        if let Some(k) = self.intrinsics {
            let msg = channels::calibration(t, &k, f.image.width, f.image.height);
            self.write_bytes(Topic::Calibration, at, &msg, stats);
        }
        let v = &f.vision;
        if let Some((r, tr)) = &v.camera_from_world {
            let msg = channels::camera_transform(t, r, tr);
            self.write_bytes(Topic::Tf, at, &msg, stats);
        }
        let msg = channels::annotations(t, &v.blobs);
        self.write_bytes(Topic::Annotations, at, &msg, stats);
        let msg = channels::vision_frame_json(f.seq, f.timestamp_s, v);
        self.write_bytes(Topic::VisionFrame, at, &msg, stats);
    }

    fn flush(&mut self) -> Result<(), RecorderError> {
        if let Some(m) = self.mcap.as_mut() {
            m.flush()?;
        }
        self.csv.flush().map_err(|source| RecorderError::Io {
            path: self.dir.join("trajectory.csv"),
            source,
        })
    }

    fn bytes_total(&self) -> u64 {
        self.csv.bytes
    }

    fn finish(mut self) -> Result<u64, RecorderError> {
        if let Some(mut m) = self.mcap.take() {
            m.finish()?;
            let mut file = m.into_inner().into_inner();
            file.finish().map_err(|source| RecorderError::Io {
                path: file.path.clone(),
                source,
            })?;
        }
        self.csv.flush().map_err(|source| RecorderError::Io {
            path: self.dir.join("trajectory.csv"),
            source,
        })?;
        Ok(dir_size(&self.dir))
    }
}

impl RawImage {
    /// A copy of an 8-bit BGR `Mat`'s pixels.
    pub fn from_mat(img: &opencv::core::Mat) -> Result<RawImage, String> {
        use opencv::prelude::*;
        if img.typ() != opencv::core::CV_8UC3 || img.empty() {
            return Err("only non-empty 8-bit BGR frames are recorded".into());
        }
        let row_bytes = img.cols() as usize * 3;
        let mut bgr = Vec::with_capacity(row_bytes * img.rows() as usize);
        if img.is_continuous() {
            let data = img.data_bytes().map_err(|e| e.to_string())?;
            bgr.extend_from_slice(&data[..row_bytes * img.rows() as usize]);
        } else {
            for r in 0..img.rows() {
                let row = img
                    .row(r)
                    .and_then(|r| r.try_clone())
                    .map_err(|e| e.to_string())?;
                bgr.extend_from_slice(&row.data_bytes().map_err(|e| e.to_string())?[..row_bytes]);
            }
        }
        Ok(RawImage {
            width: img.cols() as u32,
            height: img.rows() as u32,
            bgr,
        })
    }

    /// The pixels as an 8-bit BGR `Mat` (one copy).
    pub fn to_mat(&self) -> Result<opencv::core::Mat, String> {
        use opencv::prelude::*;
        if self.bgr.len() != self.width as usize * self.height as usize * 3 {
            return Err(format!(
                "{} bytes for a {}x{} BGR frame",
                self.bgr.len(),
                self.width,
                self.height
            ));
        }
        let h = i32::try_from(self.height).map_err(|e| e.to_string())?;
        let w = i32::try_from(self.width).map_err(|e| e.to_string())?;
        let mut mat = opencv::core::Mat::new_rows_cols_with_default(
            h,
            w,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(0.0),
        )
        .map_err(|e| e.to_string())?;
        mat.data_bytes_mut()
            .map_err(|e| e.to_string())?
            .copy_from_slice(&self.bgr);
        Ok(mat)
    }
}

/// PNG (fastest compression level) or JPEG of a raw BGR frame.
pub fn encode_image(
    img: &RawImage,
    format: ImageFormat,
    jpeg_quality: u8,
) -> Result<Vec<u8>, String> {
    use opencv::core::{Vector, VectorToVec};
    let mat = img.to_mat()?;
    let (ext, params) = match format {
        ImageFormat::Png => (".png", [opencv::imgcodecs::IMWRITE_PNG_COMPRESSION, 1]),
        ImageFormat::Jpeg => (
            ".jpg",
            [
                opencv::imgcodecs::IMWRITE_JPEG_QUALITY,
                i32::from(jpeg_quality),
            ],
        ),
    };
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&params);
    match opencv::imgcodecs::imencode(ext, &mat, &mut buf, &params) {
        Ok(true) => Ok(buf.to_vec()),
        Ok(false) => Err("the encoder refused the frame".into()),
        Err(e) => Err(e.to_string()),
    }
}

/// `YYYYMMDDTHHMMSSZ` for a UNIX time in seconds (UTC, proleptic Gregorian).
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let rem = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// Standard base64 with padding (what Foxglove's JSON `bytes` fields expect).
pub fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18u32, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                out.push(T[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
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
