//! `brittlestar replay RUN`: the vision pipeline (tracker, calibration, pose) run
//! again on a recording's raw frames (`/camera/image`), with the recording's own
//! `[vision]` section (MCAP metadata `brittlestar.vision`) or another config's, as
//! fast as possible or at the recorded pace. Each frame's result is compared with
//! the one recorded on `/vision/frame`: with the same config and lossless frames
//! the robot poses are the same, bit for bit (same code, same input). It can write
//! the replayed run as a new recording for `report --compare`, through the
//! recorder's own encoders. The file is streamed ([`stream`]): a replay holds a
//! frame or two in memory, whatever the recording's length.
//!
//! It only reads the recording it is given and writes only under `--out`; it must
//! not touch the daemon, the link or a recording in place.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use foxglove::messages::CompressedImage;
use foxglove::Decode;
use serde::Serialize;
use serde_json::Value;

use crate::recorder::channels::{self, Blob, Topic};
use crate::recorder::FrameVision;
use crate::vision::capture::Frame;
use crate::vision::config::VisionConfig;
use crate::vision::pose::Quality;
use crate::vision::VisionPipeline;
use stream::{Item, McapStream};

pub mod stream;

/// How fast frames are fed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Default)]
pub enum Pace {
    /// The recording's own frame intervals.
    Recorded,
    /// As fast as the pipeline goes.
    #[default]
    Fast,
}

/// `brittlestar replay` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The run directory (or its `run.mcap`).
    pub run: PathBuf,
    /// Use this config's `[vision]` section instead of the recording's own.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write the replayed run here (a run directory `report` reads).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = Pace::Fast)]
    pub pace: Pace,
    /// Print every frame's comparison, not only those that differ.
    #[arg(long)]
    pub verbose: bool,
}

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Recording { path: PathBuf, message: String },
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{path}: cannot write: {message}")]
    Write { path: PathBuf, message: String },
}

/// One robot pose as recorded or replayed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RobotPose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_deg: f64,
    pub quality: f64,
    pub detected: bool,
}

/// One recorded frame: what vision made of it then (its image is replayed and
/// dropped, never kept).
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    pub log_time: u64,
    pub seq: u64,
    pub timestamp_s: f64,
    pub robot: Option<RobotPose>,
    pub blobs: usize,
}

/// A channel's schema: `(name, encoding, data)`.
pub type SchemaParts = Option<(String, String, Vec<u8>)>;

/// A message of another channel, kept for `--out`.
#[derive(Debug, Clone)]
pub struct OtherMessage {
    pub topic: String,
    pub schema: SchemaParts,
    pub encoding: String,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// What a replay read of a recording: its frames' recorded results and the
/// messages `--out` copies (the run's lifecycle, goals and primitives).
#[derive(Debug, Default)]
pub struct Recording {
    pub frames: Vec<RecordedFrame>,
    /// Messages of the channels in [`COPIED_TOPICS`], for `--out`.
    pub others: Vec<OtherMessage>,
    /// Why the file ended early (a torn tail or a damaged record), if it did.
    pub truncated: Option<String>,
}

/// The comparison over the whole replay.
#[derive(Debug, Default, Clone, Serialize)]
pub struct ReplaySummary {
    pub frames: usize,
    /// Frames whose robot pose was detected both in the recording and the replay.
    pub poses_compared: usize,
    /// Of those, bit-for-bit equal (x, y, theta).
    pub poses_identical: usize,
    pub max_pose_change_mm: f64,
    pub mean_pose_change_mm: f64,
    pub max_theta_change_deg: f64,
    /// Frames detected in the replay but not in the recording, and the reverse.
    pub detections_gained: usize,
    pub detections_lost: usize,
    /// Frames with a different number of blobs.
    pub blob_count_changed: usize,
    pub config: String,
    /// Why the recording ended early (a run killed mid-write): the frames before
    /// it were replayed. Absent for a complete file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truncated: Option<String>,
}

/// The channels `--out` copies into the replayed run.
pub const COPIED_TOPICS: [Topic; 4] = [
    Topic::Run,
    Topic::Goal,
    Topic::Primitive,
    Topic::PrimitiveStart,
];

fn mcap_err(path: &Path, e: impl std::fmt::Display) -> ReplayError {
    ReplayError::Recording {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn robot_of(v: &Value) -> Option<RobotPose> {
    let r = v.get("robot")?;
    Some(RobotPose {
        x_m: r.get("x_m")?.as_f64()?,
        y_m: r.get("y_m")?.as_f64()?,
        theta_deg: r.get("theta_deg")?.as_f64()?,
        quality: r.get("quality")?.as_f64()?,
        detected: r.get("detected")?.as_bool()?,
    })
}

/// The `run.mcap` of a run directory, or the file itself.
pub fn run_file(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("run.mcap")
    } else {
        path.to_path_buf()
    }
}

/// The recording's own `[vision]` section (metadata `brittlestar.vision`), read
/// by streaming the file; `None` when it has none.
pub fn recorded_vision(file: &Path) -> Result<Option<Value>, ReplayError> {
    for item in McapStream::open(file)? {
        if let Item::Metadata(m) = item? {
            if m.name == "brittlestar" {
                if let Some(v) = m.metadata.get("vision") {
                    return Ok(serde_json::from_str(v).ok());
                }
            }
        }
    }
    Ok(None)
}

/// One replayed frame.
#[derive(Debug, Clone)]
pub struct ReplayedFrame {
    pub log_time: u64,
    pub seq: u64,
    pub timestamp_s: f64,
    pub robot: Option<RobotPose>,
    pub blobs: usize,
    pub detections: Vec<Blob>,
    pub goal: Option<[f64; 2]>,
}

fn quality_value(q: Quality) -> f64 {
    match q {
        Quality::Detected => 1.0,
        Quality::Predicted => 0.5,
        Quality::Lost => 0.0,
    }
}

/// Replays a recording as it streams from `file`: each raw frame
/// (`/camera/image`) is paired with its recorded result (`/vision/frame`, the same
/// log time), run through the pipeline and dropped, so memory holds a frame or
/// two, never the file. `on_frame` sees each result as it comes.
pub fn replay_file(
    file: &Path,
    vision: &VisionConfig,
    pace: Pace,
    mut on_frame: impl FnMut(&RecordedFrame, &ReplayedFrame),
) -> Result<(Recording, Vec<ReplayedFrame>), ReplayError> {
    let mut pipeline = VisionPipeline::new(vision);
    let mut rec = Recording::default();
    let mut out = Vec::new();
    let mut prev: Option<u64> = None;
    // The two halves of a frame waiting for each other (the recorder writes the
    // image just before its result; a half older than the other kind's newest
    // never pairs, and is dropped).
    let mut images: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    let mut results: BTreeMap<u64, Value> = BTreeMap::new();
    let image_topic = Topic::Image.topic();
    let frame_topic = Topic::VisionFrame.topic();
    let mut stream = McapStream::open(file)?;
    for item in stream.by_ref() {
        let Item::Message(msg) = item? else {
            continue;
        };
        let topic = msg.channel.topic.as_str();
        let t = msg.log_time;
        let pair = if topic == image_topic {
            let img = CompressedImage::decode(&msg.data[..])
                .map_err(|e| mcap_err(file, format!("{topic} at {t}: {e}")))?;
            results.retain(|&k, _| k >= t);
            match results.remove(&t) {
                Some(v) => Some((img.data.to_vec(), v)),
                None => {
                    images.insert(t, img.data.to_vec());
                    None
                }
            }
        } else if topic == frame_topic {
            images.retain(|&k, _| k >= t);
            match serde_json::from_slice::<Value>(&msg.data) {
                Ok(v) => match images.remove(&t) {
                    Some(image) => Some((image, v)),
                    None => {
                        results.insert(t, v);
                        None
                    }
                },
                Err(_) => None,
            }
        } else {
            if COPIED_TOPICS.iter().any(|c| c.topic() == topic) {
                let c = &msg.channel;
                rec.others.push(OtherMessage {
                    topic: topic.to_string(),
                    schema: c.schema.clone(),
                    encoding: c.message_encoding.clone(),
                    log_time: t,
                    data: msg.data,
                });
            }
            None
        };
        let Some((image, v)) = pair else {
            continue;
        };
        let f = RecordedFrame {
            log_time: t,
            seq: v.get("seq").and_then(Value::as_u64).unwrap_or(0),
            timestamp_s: v.get("timestamp_s").and_then(Value::as_f64).unwrap_or(0.0),
            robot: robot_of(&v),
            blobs: v
                .get("detections")
                .and_then(Value::as_array)
                .map_or(0, Vec::len),
        };
        if pace == Pace::Recorded {
            if let Some(p) = prev {
                std::thread::sleep(Duration::from_nanos(t.saturating_sub(p)));
            }
            prev = Some(t);
        }
        let r = replay_one(&mut pipeline, &f, &image)?;
        on_frame(&f, &r);
        rec.frames.push(f);
        out.push(r);
    }
    rec.truncated = stream.truncated().map(str::to_string);
    if rec.frames.is_empty() {
        return Err(mcap_err(
            file,
            "no raw frames (/camera/image with /vision/frame): was [recorder] frame_rate_hz 0?",
        ));
    }
    Ok((rec, out))
}

/// One recorded frame's image through the pipeline.
fn replay_one(
    pipeline: &mut VisionPipeline,
    f: &RecordedFrame,
    image: &[u8],
) -> Result<ReplayedFrame, ReplayError> {
    use opencv::core::Vector;
    let buf = Vector::<u8>::from_slice(image);
    let image =
        opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR).map_err(|e| {
            ReplayError::Recording {
                path: PathBuf::from(format!("frame {}", f.seq)),
                message: format!("image does not decode: {e}"),
            }
        })?;
    let output = pipeline.process(&Frame::new(image, f.seq, f.timestamp_s));
    let robot = output.robot_in_world().map(|p| RobotPose {
        x_m: p.position.x,
        y_m: p.position.y,
        theta_deg: p.theta_deg(),
        quality: quality_value(output.robot.quality),
        detected: output.robot.quality == Quality::Detected,
    });
    let dets = channels::blobs_of(&output.detections);
    Ok(ReplayedFrame {
        log_time: f.log_time,
        seq: f.seq,
        timestamp_s: f.timestamp_s,
        robot,
        blobs: dets.len(),
        detections: dets,
        goal: output.goal_in_world().map(|g| [g.x, g.y]),
    })
}

/// The pose change of one frame (mm, deg), when both were detected.
fn pose_change(a: &RobotPose, b: &RobotPose) -> (f64, f64) {
    let d = ((a.x_m - b.x_m).powi(2) + (a.y_m - b.y_m).powi(2)).sqrt() * 1000.0;
    let mut th = (a.theta_deg - b.theta_deg) % 360.0;
    if th > 180.0 {
        th -= 360.0;
    } else if th < -180.0 {
        th += 360.0;
    }
    (d, th.abs())
}

/// Compares replayed frames with the recorded ones.
pub fn summarize(rec: &Recording, replayed: &[ReplayedFrame], config: &str) -> ReplaySummary {
    let mut s = ReplaySummary {
        frames: replayed.len(),
        config: config.into(),
        truncated: rec.truncated.clone(),
        ..ReplaySummary::default()
    };
    let mut sum_mm = 0.0;
    for (f, r) in rec.frames.iter().zip(replayed) {
        let a = f.robot.filter(|p| p.detected);
        let b = r.robot.filter(|p| p.detected);
        match (a, b) {
            (Some(a), Some(b)) => {
                s.poses_compared += 1;
                if a.x_m == b.x_m && a.y_m == b.y_m && a.theta_deg == b.theta_deg {
                    s.poses_identical += 1;
                }
                let (mm, deg) = pose_change(&a, &b);
                sum_mm += mm;
                s.max_pose_change_mm = s.max_pose_change_mm.max(mm);
                s.max_theta_change_deg = s.max_theta_change_deg.max(deg);
            }
            (None, Some(_)) => s.detections_gained += 1,
            (Some(_), None) => s.detections_lost += 1,
            (None, None) => {}
        }
        if f.blobs != r.blobs {
            s.blob_count_changed += 1;
        }
    }
    if s.poses_compared > 0 {
        s.mean_pose_change_mm = sum_mm / s.poses_compared as f64;
    }
    s
}

/// One line for a frame: recorded vs replayed.
pub fn frame_line(f: &RecordedFrame, r: &ReplayedFrame) -> Option<String> {
    let show = |p: Option<RobotPose>| match p {
        Some(p) => format!(
            "({:.5}, {:.5}, {:.3} deg{})",
            p.x_m,
            p.y_m,
            p.theta_deg,
            if p.detected { "" } else { ", predicted" }
        ),
        None => "lost".into(),
    };
    let a = f.robot;
    let b = r.robot;
    let same = a == b && f.blobs == r.blobs;
    let change = match (a.filter(|p| p.detected), b.filter(|p| p.detected)) {
        (Some(a), Some(b)) => {
            let (mm, deg) = pose_change(&a, &b);
            format!(" change {mm:.3} mm {deg:.3} deg")
        }
        _ => String::new(),
    };
    (!same).then(|| {
        format!(
            "frame {} t={:.3}s: recorded {} blobs {} -> replayed {} blobs {}{change}",
            f.seq,
            f.timestamp_s,
            show(a),
            f.blobs,
            show(b),
            r.blobs
        )
    })
}

/// Writes the replayed run as a recording `report` reads: the run's own lifecycle,
/// goal and primitive messages copied, and the replayed poses on `/robot/pose` and
/// `/vision/frame` (images are not copied).
pub fn write_run(
    out: &Path,
    rec: &Recording,
    replayed: &[ReplayedFrame],
) -> Result<(), ReplayError> {
    let werr = |message: String| ReplayError::Write {
        path: out.to_path_buf(),
        message,
    };
    std::fs::create_dir_all(out).map_err(|e| werr(e.to_string()))?;
    let file = std::fs::File::create(out.join("run.mcap")).map_err(|e| werr(e.to_string()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(std::io::BufWriter::new(file))
        .map_err(|e| werr(e.to_string()))?;
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    let mut channel = |w: &mut mcap::Writer<std::io::BufWriter<std::fs::File>>,
                       topic: &str,
                       schema: SchemaParts,
                       encoding: &str|
     -> Result<u16, ReplayError> {
        if let Some(&c) = channels.get(topic) {
            return Ok(c);
        }
        let sid = match schema {
            Some((name, enc, data)) => w
                .add_schema(&name, &enc, &data)
                .map_err(|e| werr(e.to_string()))?,
            None => 0,
        };
        let c = w
            .add_channel(sid, topic, encoding, &BTreeMap::new())
            .map_err(|e| werr(e.to_string()))?;
        channels.insert(topic.to_string(), c);
        Ok(c)
    };
    let spec = |t: Topic| {
        let s = t.spec();
        (
            Some((s.schema_name, s.schema_encoding, s.schema)),
            s.message_encoding,
        )
    };
    let mut msgs: Vec<OtherMessage> = rec
        .others
        .iter()
        .filter(|o| COPIED_TOPICS.iter().any(|t| t.topic() == o.topic))
        .cloned()
        .collect();
    let mut csv = String::from(
        "t_s,unix_time_s,x_m,y_m,theta_deg,quality,goal_x_m,goal_y_m,distance_m,state\n",
    );
    let t0 = rec.frames.first().map_or(0, |f| f.log_time);
    for r in replayed {
        let (schema, enc) = spec(Topic::VisionFrame);
        let vision = FrameVision {
            robot: r.robot.map(|p| ([p.x_m, p.y_m, p.theta_deg], p.quality)),
            robot_detected: r.robot.is_some_and(|p| p.detected),
            goal: r.goal,
            calibration_error_mm: None,
            calibration_unverified: None,
            markers_seen: 0,
            camera_from_world: None,
            blobs: r.detections.clone(),
        };
        msgs.push(OtherMessage {
            topic: Topic::VisionFrame.topic().into(),
            schema,
            encoding: enc,
            log_time: r.log_time,
            data: channels::vision_frame_json(r.seq, r.timestamp_s, &vision),
        });
        if let Some(p) = r.robot.filter(|p| p.detected) {
            let (schema, enc) = spec(Topic::Pose);
            msgs.push(OtherMessage {
                topic: Topic::Pose.topic().into(),
                schema,
                encoding: enc,
                log_time: r.log_time,
                data: channels::pose_json(p.x_m, p.y_m, p.theta_deg, p.quality, "replayed"),
            });
            let t = r.log_time.saturating_sub(t0) as f64 / 1e9;
            csv.push_str(&format!(
                "{t:.4},{:.4},{:.5},{:.5},{:.3},{:.3},,,,replayed\n",
                r.log_time as f64 / 1e9,
                p.x_m,
                p.y_m,
                p.theta_deg,
                p.quality
            ));
        }
    }
    msgs.sort_by_key(|m| m.log_time);
    for (seq, m) in msgs.into_iter().enumerate() {
        let (t, data) = (m.log_time, m.data);
        let channel_id = channel(&mut w, &m.topic, m.schema, &m.encoding)?;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: u32::try_from(seq + 1).unwrap_or(u32::MAX),
                log_time: t,
                publish_time: t,
            },
            &data,
        )
        .map_err(|e| werr(e.to_string()))?;
    }
    w.finish().map_err(|e| werr(e.to_string()))?;
    std::fs::File::create(out.join("trajectory.csv"))
        .and_then(|mut f| f.write_all(csv.as_bytes()))
        .map_err(|e| werr(e.to_string()))?;
    Ok(())
}

/// The command: prints differing frames and a summary (the last line, JSON).
pub fn run(args: &ReplayArgs) -> Result<ReplaySummary, ReplayError> {
    let file = run_file(&args.run);
    let (vision, config_name) = match &args.config {
        Some(path) => (
            crate::config::Config::load(path)?.vision,
            path.display().to_string(),
        ),
        None => {
            let v = recorded_vision(&file)?.ok_or_else(|| ReplayError::Recording {
                path: args.run.clone(),
                message: "the recording has no vision config (metadata brittlestar.vision): pass --config".into(),
            })?;
            let cfg: VisionConfig =
                serde_json::from_value(v).map_err(|e| ReplayError::Recording {
                    path: args.run.clone(),
                    message: format!("its recorded vision config does not read: {e}"),
                })?;
            (cfg, "recorded".to_string())
        }
    };
    let verbose = args.verbose;
    let (rec, replayed) = replay_file(&file, &vision, args.pace, |f, r| {
        if let Some(line) = frame_line(f, r) {
            println!("{line}");
        } else if verbose {
            println!("frame {} t={:.3}s: identical", f.seq, f.timestamp_s);
        }
    })?;
    if let Some(why) = &rec.truncated {
        eprintln!(
            "{}: the recording ends early ({why}); the {} frames before that were replayed",
            file.display(),
            rec.frames.len()
        );
    }
    let summary = summarize(&rec, &replayed, &config_name);
    if let Some(out) = &args.out {
        write_run(out, &rec, &replayed)?;
    }
    println!(
        "replayed {} frames with the {} config: {} poses compared, {} identical, max change {:.3} mm / {:.3} deg (mean {:.3} mm), detections gained {} lost {}, {} frames with a different blob count",
        summary.frames,
        summary.config,
        summary.poses_compared,
        summary.poses_identical,
        summary.max_pose_change_mm,
        summary.max_theta_change_deg,
        summary.mean_pose_change_mm,
        summary.detections_gained,
        summary.detections_lost,
        summary.blob_count_changed
    );
    println!(
        "{}",
        serde_json::to_string(&summary).unwrap_or_else(|_| "{}".into())
    );
    Ok(summary)
}
