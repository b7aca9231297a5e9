//! The recorder: every run (from goal set to reached, cleared or stopped; or one
//! primitive run by hand) written as it happens to its own directory under the
//! configured root: `run.mcap` (JSON channels with JSON schemas, JPEG frames as
//! `foxglove.CompressedImage`) and `trajectory.csv`. Both are flushed at least every
//! `flush_interval_ms`, on whole MCAP chunks, so a SIGKILL loses at most that much
//! and what remains still reads. Old runs are rotated by count and total size.
//!
//! It only writes what it is told; it must never block or slow the control loop
//! (events arrive on a bounded channel with `try_send`; overflow is counted and
//! dropped) and must not decide anything.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mcap::write::NoSeek;
use serde::{Deserialize, Serialize};
use serde_json::json;
use tokio::sync::oneshot;
use tracing::{debug, info, warn};

/// The `[recorder]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Turn recording off entirely.
    pub enabled: bool,
    /// Root directory of the runs (relative paths resolve against the config file).
    pub dir: PathBuf,
    /// Camera frames stored per second (0 stores none).
    pub frame_rate_hz: f64,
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
        if !(10..=60_000).contains(&self.flush_interval_ms) {
            return Err(("flush_interval_ms", "must be between 10 and 60000".into()));
        }
        Ok(())
    }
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
        result: String,
    },
    /// Link up/down, trips, reconnects.
    Link { kind: String, detail: String },
    /// A goal's lifecycle: `started`, `waypoint_reached`, `leg`, `ended` (with
    /// its result), on the run topic of the goal's recording.
    Lifecycle {
        goal_id: u64,
        event: &'static str,
        detail: serde_json::Value,
    },
    /// What the tracker found in one frame (free-form JSON from vision).
    Detections(serde_json::Value),
    /// An annotated frame, already JPEG-encoded (sampled by the recorder).
    Frame { jpeg: Arc<Vec<u8>>, seq: u64 },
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
    Close(oneshot::Sender<()>),
}

/// The cloneable handle; recording never blocks the caller.
#[derive(Clone, Debug)]
pub struct RecorderHandle {
    tx: std::sync::mpsc::SyncSender<Cmd>,
    stats: Arc<RecorderStats>,
}

impl std::fmt::Debug for Cmd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("recorder command")
    }
}

impl RecorderHandle {
    /// Queues an event; when the queue is full it is dropped and counted.
    pub fn record(&self, ev: RecordEvent) {
        if self.tx.try_send(Cmd::Event(ev, Instant::now())).is_err() {
            self.stats.dropped_events.fetch_add(1, Ordering::Relaxed);
        }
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

/// Starts the recorder on a blocking thread (disk writes stay off the runtime).
/// Returns the handle and the thread's join handle (ends after [`RecorderHandle::close`]
/// or when every handle is dropped).
pub fn spawn(
    config: RecorderConfig,
) -> Result<(RecorderHandle, std::thread::JoinHandle<()>), RecorderError> {
    if config.enabled {
        fs::create_dir_all(&config.dir).map_err(|source| RecorderError::Dir {
            dir: config.dir.clone(),
            source,
        })?;
    }
    let (tx, rx) = std::sync::mpsc::sync_channel(4096);
    let stats = Arc::new(RecorderStats::default());
    let handle = RecorderHandle {
        tx,
        stats: stats.clone(),
    };
    let thread = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || run_thread(config, rx, stats))
        .map_err(|source| RecorderError::Io {
            path: PathBuf::from("<recorder thread>"),
            source,
        })?;
    Ok((handle, thread))
}

fn run_thread(
    config: RecorderConfig,
    rx: std::sync::mpsc::Receiver<Cmd>,
    stats: Arc<RecorderStats>,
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
                    handle_event(&config, &mut run, ev, at, &stats);
                }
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
            match RunWriter::create(&config.dir, &label, config.frame_rate_hz) {
                Ok(mut r) => {
                    info!(dir = %r.dir.display(), "recording a run");
                    stats.runs.fetch_add(1, Ordering::Relaxed);
                    let g = json!({"label": label, "goal": goal, "event": "start"});
                    r.write_json(Topic::Run, at, &g, stats);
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

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Topic {
    Run,
    Pose,
    Goal,
    Primitive,
    Mask,
    Link,
    Detections,
    Frame,
}

impl Topic {
    const ALL: [Topic; 8] = [
        Topic::Run,
        Topic::Pose,
        Topic::Goal,
        Topic::Primitive,
        Topic::Mask,
        Topic::Link,
        Topic::Detections,
        Topic::Frame,
    ];

    fn topic(self) -> &'static str {
        match self {
            Topic::Run => "/run",
            Topic::Pose => "/robot/pose",
            Topic::Goal => "/goal",
            Topic::Primitive => "/primitives",
            Topic::Mask => "/link/masks",
            Topic::Link => "/link/events",
            Topic::Detections => "/vision/detections",
            Topic::Frame => "/camera/annotated",
        }
    }

    fn schema(self) -> (&'static str, serde_json::Value) {
        let num = json!({"type": "number"});
        let obj = |props: serde_json::Value| json!({"type": "object", "properties": props});
        match self {
            Topic::Run => (
                "brittlestar.RunEvent",
                obj(
                    json!({"event": {"type": "string"}, "label": {"type": "string"},
                           "goal": {}, "reason": {"type": "string"},
                           "goal_id": {"type": "integer"}, "detail": {}}),
                ),
            ),
            Topic::Pose => (
                "brittlestar.Pose",
                obj(
                    json!({"x_m": num, "y_m": num, "theta_deg": num, "quality": num,
                           "state": {"type": "string"}}),
                ),
            ),
            Topic::Goal => (
                "brittlestar.Goal",
                obj(json!({"x_m": num, "y_m": num, "follow": {"type": "boolean"}})),
            ),
            Topic::Primitive => (
                "brittlestar.Primitive",
                obj(json!({"name": {"type": "string"},
                           "predicted_m": {"type": "array", "items": num},
                           "measured_m": {"type": ["array", "null"], "items": num},
                           "predicted_norm_m": num, "measured_norm_m": {"type": ["number", "null"]},
                           "start": {"type": "array", "items": num},
                           "end": {"type": ["array", "null"], "items": num},
                           "duration_s": num, "outcome": {"type": "string"}})),
            ),
            Topic::Mask => (
                "brittlestar.Mask",
                obj(
                    json!({"seq": {"type": "integer"}, "mask": {"type": "integer"},
                           "lease_ms": {"type": "integer"},
                           "applied": {"type": ["integer", "null"]},
                           "refused": {"type": ["integer", "null"]},
                           "result": {"type": "string"}}),
                ),
            ),
            Topic::Link => (
                "brittlestar.LinkEvent",
                obj(json!({"kind": {"type": "string"}, "detail": {"type": "string"}})),
            ),
            Topic::Detections => ("brittlestar.Detections", json!({"type": "object"})),
            Topic::Frame => (
                "foxglove.CompressedImage",
                obj(json!({
                    "timestamp": obj(json!({"sec": {"type": "integer"}, "nsec": {"type": "integer"}})),
                    "frame_id": {"type": "string"},
                    "data": {"type": "string", "contentEncoding": "base64"},
                    "format": {"type": "string"}
                })),
            ),
        }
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
    frame_period: Option<Duration>,
    last_frame: Option<Instant>,
    goal_m: Option<[f64; 2]>,
}

impl RunWriter {
    fn create(root: &Path, label: &str, frame_rate_hz: f64) -> Result<RunWriter, RecorderError> {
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
            let (name, schema) = t.schema();
            let data = serde_json::to_vec(&schema).unwrap_or_default();
            let sid = mcap.add_schema(name, "jsonschema", &data)?;
            let cid = mcap.add_channel(sid, t.topic(), "json", &BTreeMap::new())?;
            channels.insert(t, cid);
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
        let frame_period =
            (frame_rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / frame_rate_hz));
        Ok(RunWriter {
            dir,
            mcap: Some(mcap),
            csv,
            channels,
            seq: 0,
            wall0_ns,
            t0: Instant::now(),
            frame_period,
            last_frame: None,
            goal_m: None,
        })
    }

    fn log_time(&self, at: Instant) -> u64 {
        let d = at.saturating_duration_since(self.t0);
        self.wall0_ns
            .saturating_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    }

    fn write_json(
        &mut self,
        topic: Topic,
        at: Instant,
        value: &serde_json::Value,
        stats: &RecorderStats,
    ) {
        let Some(&channel_id) = self.channels.get(&topic) else {
            return;
        };
        let data = serde_json::to_vec(value).unwrap_or_default();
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
        if let Err(e) = mcap.write_to_known_channel(&header, &data) {
            stats.write_errors.fetch_add(1, Ordering::Relaxed);
            warn!("recorder: mcap write failed: {e}");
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
                self.write_json(
                    Topic::Pose,
                    at,
                    &json!({"x_m": x_m, "y_m": y_m, "theta_deg": theta_deg,
                            "quality": quality, "state": state}),
                    stats,
                );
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
                self.write_json(
                    Topic::Goal,
                    at,
                    &json!({"x_m": x_m, "y_m": y_m, "follow": follow}),
                    stats,
                );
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
                self.write_json(
                    Topic::Primitive,
                    at,
                    &json!({"name": name, "predicted_m": predicted_m, "measured_m": measured_m,
                            "predicted_norm_m": norm(predicted_m),
                            "measured_norm_m": measured_m.map(norm),
                            "start": start, "end": end, "duration_s": duration_s,
                            "outcome": outcome}),
                    stats,
                );
            }
            RecordEvent::Mask {
                seq,
                mask,
                lease_ms,
                applied,
                refused,
                result,
            } => self.write_json(
                Topic::Mask,
                at,
                &json!({"seq": seq, "mask": mask, "lease_ms": lease_ms, "applied": applied,
                        "refused": refused, "result": result}),
                stats,
            ),
            RecordEvent::Link { kind, detail } => self.write_json(
                Topic::Link,
                at,
                &json!({"kind": kind, "detail": detail}),
                stats,
            ),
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
            RecordEvent::Detections(v) => self.write_json(Topic::Detections, at, &v, stats),
            RecordEvent::Frame { jpeg, seq } => {
                let Some(period) = self.frame_period else {
                    return;
                };
                if self
                    .last_frame
                    .is_some_and(|t| at.saturating_duration_since(t) < period)
                {
                    return;
                }
                self.last_frame = Some(at);
                let t = self.log_time(at);
                let v = json!({
                    "timestamp": {"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000},
                    "frame_id": format!("camera/{seq}"),
                    "data": base64(&jpeg),
                    "format": "jpeg",
                });
                self.write_json(Topic::Frame, at, &v, stats);
            }
        }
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
