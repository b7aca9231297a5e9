//! `brittlestar track PATH [--config FILE] [--json]`: runs capture, tracker,
//! calibration and pose over an image file, a directory of images or a video file
//! and prints one line per frame (one JSON object per line with `--json`). This is
//! how a user checks and tunes HSV ranges on a snapshot of their tank. A config
//! with colour classes alone (no robot, goal or floor markers) is enough: `track`
//! says on stderr what it skips (calibration, world coordinates, poses).
//!
//! It must only read: no devices, no robot, no writes except `--annotate-dir`.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;

use crate::config::Config;
use crate::vision::capture::{
    is_image_path, CaptureError, CaptureSpec, FrameSource, ImageSequence, OpenCvCapture,
};
use crate::vision::config::{ReplayTiming, VisionConfig};
use crate::vision::pose::Quality;
use crate::vision::tracker::Detections;
use crate::vision::{CalibrationStatus, VisionOutput, VisionPipeline};

/// Arguments of `brittlestar track`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrackArgs {
    /// An image file, a directory of images (name order), or a video file.
    pub path: PathBuf,
    /// Configuration file (default: config/sim.toml, or built-in defaults if absent).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// One JSON object per frame and line.
    #[arg(long)]
    pub json: bool,
    /// Write each annotated frame as a PNG into this directory.
    #[arg(long)]
    pub annotate_dir: Option<PathBuf>,
    /// Replay at the recorded pace instead of as fast as possible.
    #[arg(long)]
    pub realtime: bool,
}

const DEFAULT_CONFIG: &str = "config/sim.toml";

fn load_config(path: Option<&Path>) -> anyhow::Result<(Config, Vec<String>)> {
    match path {
        Some(p) => load_for_tracking(p),
        None if Path::new(DEFAULT_CONFIG).exists() => load_for_tracking(Path::new(DEFAULT_CONFIG)),
        None => {
            tracing::warn!("{DEFAULT_CONFIG} not found; using built-in defaults");
            Ok((Config::parse(Path::new("<defaults>"), "")?, Vec::new()))
        }
    }
}

/// The strict load; failing that, a file whose `[vision]` has colour classes but
/// leaves out the robot, goal or floor markers ([`VisionConfig::for_tracking`]):
/// `track` then only looks at blobs, and returns what it skips. Any other error
/// is the strict load's.
fn load_for_tracking(path: &Path) -> anyhow::Result<(Config, Vec<String>)> {
    let strict = match Config::load(path) {
        Ok(c) => return Ok((c, Vec::new())),
        Err(e) => e,
    };
    let lenient = || -> Option<(VisionConfig, Vec<String>)> {
        let text = std::fs::read_to_string(path).ok()?;
        let table: toml::Table = text.parse().ok()?;
        let vision = match table.get("vision") {
            Some(toml::Value::Table(t)) => t.clone(),
            _ => return None,
        };
        let (v, skipped) = VisionConfig::for_tracking(&vision).ok()?;
        (!skipped.is_empty()).then_some((v, skipped))
    };
    let Some((vision, skipped)) = lenient() else {
        return Err(strict.into());
    };
    let mut config = Config::parse(path, "")?;
    config.vision = vision;
    Ok((config, skipped))
}

/// Opens the right source for a path.
pub fn open_path(
    path: &Path,
    config: &Config,
    realtime: bool,
) -> anyhow::Result<Box<dyn FrameSource>> {
    let timing = if realtime {
        ReplayTiming::Original
    } else {
        ReplayTiming::Fast
    };
    if path.is_dir() {
        return Ok(Box::new(ImageSequence::from_dir(
            path,
            config.vision.capture.fps,
            timing,
        )?));
    }
    if !path.exists() {
        bail!("{}: no such file or directory", path.display());
    }
    if is_image_path(path) {
        return Ok(Box::new(ImageSequence::single(path)));
    }
    Ok(Box::new(OpenCvCapture::open(
        CaptureSpec::File(path.to_path_buf()),
        &config.vision.capture,
        timing,
    )?))
}

#[derive(Serialize)]
struct JsonDetection {
    x_px: f64,
    y_px: f64,
    area_px: u32,
}

struct JsonDetections<'a>(&'a Detections);

impl Serialize for JsonDetections<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.classes.len()))?;
        for c in &self.0.classes {
            let v: Vec<JsonDetection> = c
                .blobs
                .iter()
                .map(|d| JsonDetection {
                    x_px: round(d.x_px, 3),
                    y_px: round(d.y_px, 3),
                    area_px: d.area_px,
                })
                .collect();
            m.serialize_entry(&c.name, &v)?;
        }
        m.end()
    }
}

#[derive(Serialize)]
struct JsonRobot {
    x_m: f64,
    y_m: f64,
    theta_deg: f64,
}

#[derive(Serialize)]
struct JsonGoal {
    x_m: f64,
    y_m: f64,
}

#[derive(Serialize)]
struct JsonFrame<'a> {
    frame: u64,
    detections: JsonDetections<'a>,
    /// The bound on the world error over the tank floor; null when uncalibrated
    /// or unverified.
    world_from_image_error_mm: Option<f64>,
    /// `fresh` (fitted on this frame), `held` (this frame's fit refused or not
    /// tried; an earlier fit in use) or `uncalibrated`.
    calibration_state: &'static str,
    /// A fit is in use and it can see its own error.
    calibration_verified: bool,
    /// Why the fit in use cannot see its own error.
    calibration_unverified: Option<&'a str>,
    /// Why this frame gave no fit (refused, or the frame unreadable).
    calibration_refused: Option<&'a str>,
    robot_in_world: Option<JsonRobot>,
    goal_in_world: Option<JsonGoal>,
}

fn round(v: f64, digits: i32) -> f64 {
    let k = 10f64.powi(digits);
    (v * k).round() / k
}

/// The `--json` line of one frame. Only detected (this frame) poses are reported.
pub fn json_line(frame: u64, out: &VisionOutput) -> String {
    let robot = (out.robot.quality == Quality::Detected).then(|| JsonRobot {
        x_m: round(out.robot.robot_in_world.position.x, 6),
        y_m: round(out.robot.robot_in_world.position.y, 6),
        theta_deg: round(out.robot.robot_in_world.theta_deg(), 3),
    });
    let goal = (out.goal.quality == Quality::Detected).then(|| JsonGoal {
        x_m: round(out.goal.goal_in_world.x, 6),
        y_m: round(out.goal.goal_in_world.y, 6),
    });
    let (calibration_state, refused) = match &out.calibration {
        CalibrationStatus::Fresh { .. } => ("fresh", None),
        CalibrationStatus::Held { reason, .. } => ("held", reason.as_deref()),
        CalibrationStatus::Missing { reason } => ("uncalibrated", Some(reason.as_str())),
    };
    let j = JsonFrame {
        frame,
        detections: JsonDetections(&out.detections),
        world_from_image_error_mm: out.world_from_image_error_mm.map(|e| round(e, 4)),
        calibration_state,
        calibration_verified: calibration_state != "uncalibrated"
            && out.calibration_unverified.is_none(),
        calibration_unverified: out.calibration_unverified.as_deref(),
        calibration_refused: refused,
        robot_in_world: robot,
        goal_in_world: goal,
    };
    serde_json::to_string(&j).unwrap_or_else(|e| format!("{{\"frame\":{frame},\"error\":\"{e}\"}}"))
}

/// The human line of one frame. A class is marked `!` when fewer blobs than
/// expected were found and something uses it (`used`: the classes of the floor
/// markers, the robot's dots and the goal), so a tags-only config does not flag
/// the disc classes it never looks for.
pub fn human_line(frame: u64, out: &VisionOutput, used: &BTreeSet<&str>) -> String {
    let figure = match (&out.calibration_unverified, out.world_from_image_error_mm) {
        (Some(why), _) => format!("calib unverified ({why})"),
        (None, Some(e)) => format!("calib <= {e:.2} mm over the floor"),
        (None, None) => "calib".to_string(),
    };
    let cal = match &out.calibration {
        CalibrationStatus::Fresh { .. } => figure,
        CalibrationStatus::Held { reason, .. } => format!(
            "{figure} (held{})",
            reason
                .as_ref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        ),
        CalibrationStatus::Missing { reason } => format!("no calibration: {reason}"),
    };
    let robot = match out.robot.quality {
        Quality::Lost => "robot lost".to_string(),
        q => {
            let p = out.robot.robot_in_world;
            format!(
                "robot ({:.4}, {:.4}) m {:.1} deg {:?}",
                p.position.x,
                p.position.y,
                p.theta_deg(),
                q
            )
        }
    };
    let goal = match out.goal.quality {
        Quality::Lost => "goal lost".to_string(),
        q => format!(
            "goal ({:.4}, {:.4}) m {:?}",
            out.goal.goal_in_world.x, out.goal.goal_in_world.y, q
        ),
    };
    let counts: Vec<String> = out
        .detections
        .classes
        .iter()
        .map(|c| {
            let mark =
                if c.expected > 0 && c.blobs.len() < c.expected && used.contains(c.name.as_str()) {
                    "!"
                } else {
                    ""
                };
            format!("{} {}{mark}", c.name, c.blobs.len())
        })
        .collect();
    format!(
        "frame {frame}: {cal} | {robot} | {goal} | {}",
        counts.join(", ")
    )
}

/// Runs the command; returns the number of frames that could not be read.
pub fn run(args: &TrackArgs) -> anyhow::Result<usize> {
    let (config, skipped) = load_config(args.config.as_deref())?;
    for s in &skipped {
        eprintln!("track: skipping: {s}");
    }
    let mut source = open_path(&args.path, &config, args.realtime)?;
    let mut pipeline = VisionPipeline::new(&config.vision).with_floor(config.tank.floor());
    let used = config.vision.used_classes();
    if let Some(dir) = &args.annotate_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        pipeline.set_annotate(true);
    }
    tracing::info!("tracking {}", source.describe());
    let stdout = std::io::stdout();
    let mut lock = stdout.lock();
    let mut frame_no = 0u64;
    let mut failed = 0usize;
    loop {
        let frame = match source.next_frame() {
            Ok(f) => f,
            Err(CaptureError::EndOfStream) => break,
            Err(CaptureError::Read(e)) => {
                eprintln!("frame {frame_no}: {e}");
                failed += 1;
                frame_no += 1;
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        let out = pipeline.process(&frame);
        if let Some(e) = &out.frame_error {
            eprintln!("frame {frame_no}: {e}");
            failed += 1;
        }
        let line = if args.json {
            json_line(frame_no, &out)
        } else {
            human_line(frame_no, &out, &used)
        };
        writeln!(lock, "{line}")?;
        if let (Some(dir), Some(img)) = (&args.annotate_dir, &out.annotated) {
            let p = dir.join(format!("frame_{frame_no:06}.png"));
            let ok =
                opencv::imgcodecs::imwrite(&p.to_string_lossy(), img, &opencv::core::Vector::new())
                    .with_context(|| format!("writing {}", p.display()))?;
            if !ok {
                bail!("could not write {}", p.display());
            }
        }
        frame_no += 1;
    }
    if frame_no == 0 {
        bail!("{}: no frames", args.path.display());
    }
    Ok(failed)
}
