//! Vision: from camera frames to the robot's and the goal's poses in the world.
//!
//! - [`capture`]: frame sources behind [`capture::FrameSource`] (OpenCV capture,
//!   replay); the simulator's camera implements the same trait in `sim::source`.
//! - [`frame_stream`]: raw frames over a Unix socket, from a simulator in its own
//!   process (`brittlestar sim --frames`).
//! - [`tracker`]: the HSV colour-class tracker (lookup table, coarse grid, flood
//!   fill, sub-pixel centroids), and annotated frames.
//! - [`lens`]: the lens model (OpenCV's distortion); blob centroids are
//!   undistorted before calibration and pose.
//! - [`calibration`]: the floor homography (normalised DLT + RANSAC) from floor
//!   markers and tag corners, with height correction.
//! - [`fiducials`]: ArUco / AprilTag floor tags by OpenCV's aruco module.
//! - [`pose`]: robot pose from its two dots, goal position, quality and prediction.
//! - [`VisionPipeline`]: all of it as one synchronous `process(&Frame)` step the
//!   daemon runs on a blocking thread.
//!
//! It must not know about the simulator's state: it sees only pixels.

pub mod calibration;
pub mod capture;
pub mod config;
pub mod fiducials;
pub mod frame_stream;
pub mod lens;
pub mod pace;
pub mod pose;
pub mod tracker;

use std::time::{Duration, Instant};

use opencv::core::Mat;

use crate::vision::calibration::{Calibration, Calibrator};
use crate::vision::capture::Frame;
use crate::vision::config::{CalibrationMode, VisionConfig};
use crate::vision::pose::{GoalEstimate, GoalEstimator, Quality, RobotEstimate, RobotEstimator};
use crate::vision::tracker::{Detections, Tracker};

/// The state of the floor calibration after a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationStatus {
    /// Fitted on this frame.
    Fresh { error_mm: f64 },
    /// This frame did not give an acceptable fit (or was not tried): the last good
    /// fit is in use. `reason` says why this frame's attempt failed, if it did.
    Held {
        error_mm: f64,
        reason: Option<String>,
    },
    /// No calibration at all; the reason names the markers seen.
    Missing { reason: String },
}

/// Everything vision learned from one frame.
#[derive(Debug)]
pub struct VisionOutput {
    pub seq: u64,
    pub timestamp_s: f64,
    pub captured_at: Instant,
    pub detections: Detections,
    pub calibration: CalibrationStatus,
    /// The calibration in use's bound on its world error over the tank floor
    /// (millimetres; see [`calibration::error`]); `None` when uncalibrated or
    /// when the fit cannot see its own error (then `calibration_unverified`
    /// says why). Never a 0.00 mm from a fit that passes exactly through its
    /// points.
    pub world_from_image_error_mm: Option<f64>,
    /// Why the calibration in use cannot see its own error (`None`: it can, or
    /// there is none).
    pub calibration_unverified: Option<String>,
    pub robot: RobotEstimate,
    pub goal: GoalEstimate,
    /// The annotated frame, when asked for with [`VisionPipeline::set_annotate`].
    pub annotated: Option<Mat>,
    /// A frame the tracker could not read (wrong type, empty); everything else is
    /// then empty or predicted.
    pub frame_error: Option<String>,
    /// Time spent in `process`.
    pub processing: Duration,
}

impl VisionOutput {
    /// The robot's pose when detected or predicted.
    pub fn robot_in_world(&self) -> Option<crate::geometry::Pose2> {
        (self.robot.quality != Quality::Lost).then_some(self.robot.robot_in_world)
    }

    /// The goal's position when detected or predicted.
    pub fn goal_in_world(&self) -> Option<crate::geometry::Vec2> {
        (self.goal.quality != Quality::Lost).then_some(self.goal.goal_in_world)
    }
}

/// Tracker, calibration and pose in one synchronous stage.
pub struct VisionPipeline {
    cfg: VisionConfig,
    tracker: Tracker,
    calibrator: Calibrator,
    calibration: Option<Calibration>,
    robot: RobotEstimator,
    goal: GoalEstimator,
    annotate: bool,
    /// Set when the intrinsics carry distortion.
    lens: Option<lens::Lens>,
    /// Set when `[vision.floor_tags]` lists tags.
    tags: Option<fiducials::TagDetector>,
    /// Frame time of the last fit attempt (`refit_interval_ms` counts from it).
    last_fit_s: Option<f64>,
}

impl VisionPipeline {
    pub fn new(cfg: &VisionConfig) -> Self {
        Self {
            tracker: Tracker::new(&cfg.classes, &cfg.tracker),
            calibrator: Calibrator::new(&cfg.calibration, cfg.intrinsics)
                .with_tags(&cfg.floor_tags.tags),
            calibration: None,
            robot: RobotEstimator::new(&cfg.robot),
            goal: GoalEstimator::new(&cfg.goal),
            annotate: false,
            lens: cfg
                .intrinsics
                .filter(|k| k.has_distortion())
                .and_then(|k| lens::Lens::new(k).ok()),
            tags: if cfg.floor_tags.tags.is_empty() {
                None
            } else {
                fiducials::TagDetector::new(cfg.floor_tags.dictionary)
                    .map_err(|e| tracing::warn!("floor tags: no detector: {e}"))
                    .ok()
            },
            cfg: cfg.clone(),
            last_fit_s: None,
        }
    }

    /// Whether outputs carry an annotated frame.
    pub fn set_annotate(&mut self, on: bool) {
        self.annotate = on;
    }

    /// `frame` with `output`'s detections drawn and labelled (what
    /// [`Self::set_annotate`] puts in the output), made after the fact so a
    /// caller can publish the poses first; `None` for a frame the tracker could
    /// not read or a drawing failure.
    pub fn annotate(&self, frame: &Frame, output: &VisionOutput) -> Option<Mat> {
        if output.frame_error.is_some() {
            return None;
        }
        self.tracker.annotate(&frame.image, &output.detections).ok()
    }

    /// Bounds each fit's error over this tank floor (world frame) instead of
    /// the markers' surroundings.
    pub fn with_floor(mut self, floor: crate::geometry::Rect) -> Self {
        self.calibrator = self.calibrator.with_floor(floor);
        self
    }

    /// New colour classes and tracker tuning (a live reload): the tracker is made
    /// anew from them; the floor calibration and the pose filters stay.
    pub fn retune(
        &mut self,
        classes: &[crate::vision::config::ColorClassConfig],
        tracker: &crate::vision::config::TrackerConfig,
    ) {
        self.tracker = Tracker::new(classes, tracker);
        self.cfg.classes = classes.to_vec();
        self.cfg.tracker = tracker.clone();
    }

    /// Drops the calibration; the next frames fit a new one.
    pub fn recalibrate(&mut self) {
        self.calibration = None;
    }

    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibration.as_ref()
    }

    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// Processes one frame.
    pub fn process(&mut self, frame: &Frame) -> VisionOutput {
        let started = Instant::now();
        let t = frame.timestamp_s;
        let (detections, frame_error) = match self.tracker.process(&frame.image) {
            Ok(d) => (d, None),
            Err(e) => (Detections::default(), Some(e.to_string())),
        };
        // Calibration and pose work on ideal pinhole pixels; the output keeps the
        // image's own (distorted) pixels, which is where annotations belong.
        let ideal = match &self.lens {
            Some(lens) => undistort_detections(lens, &detections),
            None => None,
        };
        let geo = ideal.as_ref().unwrap_or(&detections);
        let refit_due = self.last_fit_s.is_none_or(|t0| {
            // A clock that went back (a new source, a replay) refits at once.
            t < t0 || (t - t0) * 1000.0 >= self.cfg.calibration.refit_interval_ms as f64
        });
        let try_fit = frame_error.is_none()
            && (self.calibration.is_none()
                || (self.cfg.calibration.mode == CalibrationMode::Continuous && refit_due));
        if try_fit {
            self.last_fit_s = Some(t);
        }
        let calibration = if try_fit {
            let tags = self.detect_tags(&frame.image);
            match self.calibrator.calibrate_with_tags(geo, &tags) {
                Ok(c) => {
                    let error_mm = c.error_mm;
                    self.calibration = Some(c);
                    CalibrationStatus::Fresh { error_mm }
                }
                Err(e) => match &self.calibration {
                    Some(c) => CalibrationStatus::Held {
                        error_mm: c.error_mm,
                        reason: Some(e.to_string()),
                    },
                    None => CalibrationStatus::Missing {
                        reason: e.to_string(),
                    },
                },
            }
        } else {
            match &self.calibration {
                Some(c) => CalibrationStatus::Held {
                    error_mm: c.error_mm,
                    reason: frame_error.clone(),
                },
                None => CalibrationStatus::Missing {
                    reason: frame_error
                        .clone()
                        .unwrap_or_else(|| "not calibrated".into()),
                },
            }
        };
        let cal = self.calibration.as_ref();
        let rc = &self.cfg.robot;
        let robot = self
            .robot
            .update(t, geo.get(&rc.center_class), geo.get(&rc.leg0_class), cal);
        let goal = self.goal.update(t, geo.get(&self.cfg.goal.class), cal);
        tracing::trace!(
            seq = frame.seq,
            blobs = detections.total(),
            robot = ?robot.quality,
            goal = ?goal.quality,
            "vision frame"
        );
        let annotated = if self.annotate && frame_error.is_none() {
            self.tracker.annotate(&frame.image, &detections).ok()
        } else {
            None
        };
        VisionOutput {
            seq: frame.seq,
            timestamp_s: t,
            captured_at: frame.captured_at,
            world_from_image_error_mm: cal.and_then(Calibration::floor_error_mm),
            calibration_unverified: cal.and_then(|c| c.unverified().map(str::to_owned)),
            detections,
            calibration,
            robot,
            goal,
            annotated,
            frame_error,
            processing: started.elapsed(),
        }
    }
}

impl VisionPipeline {
    /// The floor tags in a frame, their corners on ideal pixels (none without
    /// configured tags; a detection failure is logged and sees none).
    fn detect_tags(&mut self, image: &Mat) -> Vec<fiducials::TagDetection> {
        let Some(det) = self.tags.as_mut() else {
            return Vec::new();
        };
        let mut tags = match det.detect(image) {
            Ok(t) => t,
            Err(e) => {
                tracing::debug!("floor tags: {e}");
                return Vec::new();
            }
        };
        if let Some(lens) = &self.lens {
            let pts: Vec<crate::geometry::Vec2> = tags.iter().flat_map(|t| t.corners_px).collect();
            if let Ok(ideal) = lens.undistort_px(&pts) {
                for (t, c) in tags.iter_mut().zip(ideal.chunks_exact(4)) {
                    t.corners_px = [c[0], c[1], c[2], c[3]];
                }
            }
        }
        tags
    }
}

/// A copy of `dets` with every centroid moved to its ideal pinhole pixel (`None`
/// when OpenCV fails, which it does not for finite points: then the raw pixels are
/// used).
fn undistort_detections(lens: &lens::Lens, dets: &Detections) -> Option<Detections> {
    let pts: Vec<crate::geometry::Vec2> = dets
        .classes
        .iter()
        .flat_map(|c| c.blobs.iter())
        .map(|d| crate::geometry::Vec2::new(d.x_px, d.y_px))
        .collect();
    let ideal = lens.undistort_px(&pts).ok()?;
    let mut out = dets.clone();
    for (d, p) in out
        .classes
        .iter_mut()
        .flat_map(|c| c.blobs.iter_mut())
        .zip(ideal)
    {
        d.x_px = p.x;
        d.y_px = p.y;
    }
    Some(out)
}
