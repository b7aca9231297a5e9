//! The camera and vision thread: pulls frames from the source it is given (the
//! simulator's renderer or a real camera, opened by `sim::attach`), runs the synchronous [`VisionPipeline`]
//! on each, and publishes latest-wins: a [`VisionSample`] for the mission, an
//! annotated JPEG for `GET /frame.jpg` (and the raw frame under it for
//! `/tune-colors`), and sampled frames and detections for the
//! recorder.
//!
//! The sample goes out first, as soon as the pose is known: the mission's
//! decision (and so the frame-to-mask latency) never waits for the recorder's
//! copy, the annotation or the JPEG. Those come after it, and the view
//! (annotation, JPEG, raw copy) only while someone asked for it
//! ([`crate::http::view_demand`]).
//!
//! Its inputs are two queues: a recalibration request (`POST /calibrate`) and new
//! colour thresholds ([`Retune`], on SIGHUP).
//!
//! It runs off the async runtime; it must not block on any consumer (every output
//! is a `watch` or a non-blocking recorder queue) and must not decide anything.

use std::sync::Arc;
use std::time::{Duration, Instant};

use opencv::core::{Vector, VectorToVec};
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};

use crate::config::Config;
use crate::geometry::{Pose2, Vec2};
use crate::http::tuning::RawFrame;
use crate::http::view_demand::{view_due, ViewDemand};
use crate::http::JpegFrame;
use crate::metrics::Metrics;
use crate::recorder::{FrameRecord, FrameVision, RawImage, RecordEvent, RecorderHandle};
use crate::vision::calibration::Calibration;
use crate::vision::capture::Frame;
use crate::vision::capture::{CaptureError, FrameSource};
use crate::vision::pose::Quality;
use crate::vision::VisionOutput;
use crate::vision::VisionPipeline;

/// What one frame told the daemon.
#[derive(Debug, Clone)]
pub struct VisionSample {
    pub seq: u64,
    pub captured_at: Instant,
    /// The robot's pose when detected or predicted, and its quality in `[0, 1]`.
    pub robot: Option<(Pose2, f64)>,
    /// The robot's markers were seen in this very frame.
    pub robot_detected: bool,
    pub goal: Option<Vec2>,
    /// The floor calibration's bound on its world error over the tank floor,
    /// millimetres; `None` when uncalibrated or unverified.
    pub calibration_error_mm: Option<f64>,
    /// Why the floor calibration in use cannot see its own error.
    pub calibration_unverified: Option<String>,
    /// Pixels from world metres, when calibrated.
    pub image_from_world: Option<[[f64; 3]; 3]>,
    pub markers_seen: u32,
    pub source: String,
    pub frames: u64,
    pub fps: f64,
}

/// What the pilot's core takes of a sample: the robot's pose only when its
/// markers were seen in this very frame (a predicted pose is not a fix).
impl From<&VisionSample> for crate::pilot::Sample {
    fn from(s: &VisionSample) -> Self {
        Self {
            captured_at: s.captured_at,
            robot: s.robot.filter(|_| s.robot_detected),
            goal: s.goal,
        }
    }
}

/// New colour thresholds for the tracker (on SIGHUP, from the config file).
#[derive(Debug, Clone, PartialEq)]
pub struct Retune {
    pub classes: Vec<crate::vision::config::ColorClassConfig>,
    pub tracker: crate::vision::config::TrackerConfig,
}

/// Where the thread publishes.
pub struct Outputs {
    pub vision: watch::Sender<Option<Arc<VisionSample>>>,
    pub frames: watch::Sender<Option<JpegFrame>>,
    /// The raw frame under each annotated JPEG, for the colour tuning.
    pub raw_frames: watch::Sender<Option<Arc<RawFrame>>>,
    pub recorder: RecorderHandle,
    /// Whether anyone watches: the view is made only then.
    pub view: Arc<ViewDemand>,
    pub metrics: Arc<Metrics>,
    /// Beaten on every loop (frame or failed read), for the health watchdog.
    pub beat: Arc<super::health::Beat>,
    /// Test-only hook (`BRITTLESTAR_TEST_WEDGE=vision@ms`): stop after this.
    pub wedge_after: Option<Duration>,
}

/// Annotated JPEGs per second for the API while it is watched.
const JPEG_RATE_HZ: f64 = 10.0;

fn quality_value(q: Quality) -> f64 {
    match q {
        Quality::Detected => 1.0,
        Quality::Predicted => 0.5,
        Quality::Lost => 0.0,
    }
}

/// Starts the thread on an opened frame source.
pub fn spawn(
    config: &Config,
    mut source: Box<dyn FrameSource>,
    out: Outputs,
    mut recalibrate: mpsc::Receiver<()>,
    mut retune: mpsc::Receiver<Retune>,
    cancel: CancellationToken,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let mut pipeline = VisionPipeline::new(&config.vision).with_floor(config.tank.floor());
    let name = source.describe();
    info!(source = %name, "camera open");
    let thread = std::thread::Builder::new()
        .name("vision".into())
        .spawn(move || {
            let jpeg_period = Duration::from_secs_f64(1.0 / JPEG_RATE_HZ);
            let mut last_jpeg: Option<Instant> = None;
            let mut frames = 0u64;
            let mut fps = 0.0;
            let mut window = (Instant::now(), 0u64);
            let started = Instant::now();
            while !cancel.is_cancelled() {
                if out.wedge_after.is_some_and(|d| started.elapsed() >= d) {
                    // The test hook: a wedged thread (no beat, no frames).
                    warn!("TEST HOOK: the vision thread is wedged");
                    while !cancel.is_cancelled() {
                        std::thread::sleep(Duration::from_millis(50));
                    }
                    break;
                }
                out.beat.beat();
                if recalibrate.try_recv().is_ok() {
                    info!("recalibrating the floor homography");
                    pipeline.recalibrate();
                }
                if let Ok(r) = retune.try_recv() {
                    pipeline.retune(&r.classes, &r.tracker);
                    info!(
                        classes = r.classes.len(),
                        "colour thresholds reloaded into the tracker"
                    );
                }
                let frame = match source.next_frame() {
                    Ok(f) => f,
                    Err(CaptureError::EndOfStream) => {
                        warn!(source = %name, "camera: end of stream");
                        break;
                    }
                    Err(e) => {
                        debug!("camera: {e}");
                        std::thread::sleep(Duration::from_millis(50));
                        continue;
                    }
                };
                let output = pipeline.process(&frame);
                frames += 1;
                out.metrics.frames.inc();
                out.metrics.vision_processing.observe(output.processing);
                window.1 += 1;
                let el = window.0.elapsed();
                if el >= Duration::from_secs(1) {
                    fps = window.1 as f64 / el.as_secs_f64();
                    window = (Instant::now(), 0);
                }
                let robot = output
                    .robot_in_world()
                    .map(|p| (p, quality_value(output.robot.quality)));
                let robot_detected = output.robot.quality == Quality::Detected;
                if !robot_detected {
                    out.metrics.frames_without_pose.inc();
                }
                let markers_seen = pipeline
                    .calibration()
                    .map(|c| c.markers.len() as u32)
                    .unwrap_or(0);
                let sample = Arc::new(VisionSample {
                    seq: output.seq,
                    captured_at: output.captured_at,
                    robot,
                    robot_detected,
                    goal: output.goal_in_world(),
                    calibration_error_mm: output.world_from_image_error_mm,
                    calibration_unverified: output.calibration_unverified.clone(),
                    image_from_world: pipeline.calibration().map(|c| c.image_from_world.to_rows()),
                    markers_seen,
                    source: name.clone(),
                    frames,
                    fps,
                });
                tracing::trace!(seq = sample.seq, ?robot, "vision sample");
                // First the mission's sample; everything below is for onlookers.
                out.vision.send_replace(Some(sample.clone()));
                out.metrics
                    .capture_to_sample
                    .observe(output.captured_at.elapsed());
                let now = Instant::now();
                if out.recorder.frame_due(now) {
                    record_frame(
                        &out.recorder,
                        &frame,
                        &output,
                        &sample,
                        pipeline.calibration(),
                    );
                }
                if view_due(last_jpeg, now, out.view.wanted_at(now), jpeg_period) {
                    last_jpeg = Some(now);
                    publish_view(&out, &pipeline, &frame, &output);
                }
            }
            info!("vision thread stopped");
        })?;
    Ok(thread)
}

/// The view of a frame for `GET /frame.jpg` and `/tune-colors`: the raw pixels
/// and the annotated JPEG, under the frame's sequence number.
fn publish_view(out: &Outputs, pipeline: &VisionPipeline, frame: &Frame, output: &VisionOutput) {
    let Some(img) = pipeline.annotate(frame, output) else {
        return;
    };
    match RawImage::from_mat(&frame.image) {
        Ok(image) => {
            out.raw_frames.send_replace(Some(Arc::new(RawFrame {
                image,
                seq: output.seq,
            })));
        }
        Err(e) => debug!("raw frame for the tuning not kept: {e}"),
    }
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, 80]);
    match opencv::imgcodecs::imencode(".jpg", &img, &mut buf, &params) {
        Ok(true) => {
            out.frames.send_replace(Some(JpegFrame {
                bytes: buf.to_vec().into(),
                seq: output.seq,
            }));
        }
        Ok(false) => debug!("jpeg encoding refused the frame"),
        Err(e) => debug!("jpeg encoding failed: {e}"),
    }
}

/// Hands the recorder this frame's raw pixels and what vision made of them.
fn record_frame(
    recorder: &RecorderHandle,
    frame: &Frame,
    output: &VisionOutput,
    sample: &VisionSample,
    calibration: Option<&Calibration>,
) {
    let image = match RawImage::from_mat(&frame.image) {
        Ok(i) => i,
        Err(e) => {
            debug!("recorder: frame {} not recorded: {e}", frame.seq);
            return;
        }
    };
    let blobs = crate::recorder::channels::blobs_of(&output.detections);
    let vision = FrameVision {
        robot: sample.robot.map(|(p, q)| (p.xy_deg(), q)),
        robot_detected: sample.robot_detected,
        goal: sample.goal.map(|g| [g.x, g.y]),
        calibration_error_mm: sample.calibration_error_mm,
        calibration_unverified: sample.calibration_unverified.clone(),
        markers_seen: sample.markers_seen,
        camera_from_world: calibration.and_then(Calibration::camera_from_world),
        blobs,
    };
    recorder.record(RecordEvent::Frame(Box::new(FrameRecord {
        image,
        seq: frame.seq,
        timestamp_s: frame.timestamp_s,
        vision,
    })));
}
