//! What measures `characterize`'s poses ([`PoseSource`]): the simulated camera read
//! back by the daemon's own vision pipeline ([`CameraPoseSource`], the default), or
//! the simulator's ground truth ([`SimTruth`]); a robot the camera does not see is
//! `None`, never an invented pose. They see only the scene's snapshot; they must
//! not touch the simulator or decide what a trial is.

use super::*;

/// A measurement that could not be made at all (as opposed to a robot that was
/// simply not seen, which [`PoseSource::measure`] reports as `Ok(None)`).
#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    #[error("simulated camera: {0}")]
    Camera(#[from] CameraError),
    #[error("the vision pipeline could not read a frame: {0}")]
    Frame(String),
    #[error(
        "no floor calibration after {frames} frames ({reason}); check the [vision.calibration] \
         markers against the [camera] view (`brittlestar track` on a snapshot shows what is found)"
    )]
    Calibration { frames: usize, reason: String },
}

/// How a pose is measured.
pub trait PoseSource {
    /// `"sim-truth"` or `"camera"`, reported in the output.
    fn source(&self) -> &'static str;
    /// Whether this source *is* the simulator's ground truth (then comparing it
    /// with the truth says nothing).
    fn is_ground_truth(&self) -> bool {
        false
    }
    /// The robot's pose in the world as this source sees `scene`; `Ok(None)` when
    /// it does not see the robot (occluded, out of view, markers not found).
    fn measure(&mut self, scene: &SceneSnapshot) -> Result<Option<Pose2>, MeasureError>;
    /// Frame counts and calibration, for the report.
    fn stats(&self) -> SourceStats {
        SourceStats::default()
    }
}

/// What a source did besides giving poses.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SourceStats {
    /// Frames averaged per measured pose (0: not frame based).
    pub frames_per_measurement: usize,
    /// Frames processed for measurements (calibration frames not included).
    pub frames: usize,
    /// Of those, frames in which the robot was not detected.
    pub frames_lost: usize,
    /// RMS reprojection error of the floor calibration in use (mm).
    pub calibration_error_mm: Option<f64>,
    /// Frames spent on the floor calibration.
    pub calibration_frames: usize,
}

/// The simulator's ground truth.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimTruth;

impl PoseSource for SimTruth {
    fn source(&self) -> &'static str {
        "sim-truth"
    }
    fn is_ground_truth(&self) -> bool {
        true
    }
    fn measure(&mut self, scene: &SceneSnapshot) -> Result<Option<Pose2>, MeasureError> {
        Ok(Some(scene.robot_in_world))
    }
}

/// Frames the camera source tries before giving up on the floor calibration.
pub(super) const CALIBRATION_ATTEMPTS: usize = 10;

/// The camera: each measurement renders the scene a few times (fresh sensor
/// noise per frame), runs every frame through the [`VisionPipeline`], and averages
/// the poses of the frames in which the robot was *detected* (a pose the pipeline
/// only predicted is not a measurement). The floor is calibrated once, from the
/// markers in the first frames, and held: camera and tank do not move during a
/// characterization.
pub struct CameraPoseSource {
    renderer: Renderer,
    pipeline: VisionPipeline,
    frames_per_measurement: usize,
    frame_period_s: f64,
    seq: u64,
    last_t_s: Option<f64>,
    stats: SourceStats,
}

impl CameraPoseSource {
    /// The config's simulated camera (`[camera]`, noise as configured) and vision
    /// pipeline (`[vision]`).
    pub fn new(config: &Config, frames_per_measurement: usize) -> Result<Self, MeasureError> {
        Self::with_camera(
            &config.camera,
            RenderScene::from_config(config)?,
            &config.vision,
            frames_per_measurement,
        )
    }

    /// A camera and scene of the caller's choosing (tests: noise off, blur on).
    pub fn with_camera(
        camera: &CameraConfig,
        scene: RenderScene,
        vision: &VisionConfig,
        frames_per_measurement: usize,
    ) -> Result<Self, MeasureError> {
        let renderer = Renderer::new(camera, scene)?;
        let mut vision = vision.clone();
        vision.calibration.mode = CalibrationMode::Once;
        let frames_per_measurement = frames_per_measurement.max(1);
        let fps = if camera.fps > 0.0 { camera.fps } else { 30.0 };
        Ok(Self {
            renderer,
            pipeline: VisionPipeline::new(&vision),
            frames_per_measurement,
            frame_period_s: 1.0 / fps,
            seq: 0,
            last_t_s: None,
            stats: SourceStats {
                frames_per_measurement,
                ..SourceStats::default()
            },
        })
    }

    /// Renders `scene` once and runs the frame through the pipeline. Frame times
    /// follow the scene's clock, one camera period apart when the scene stands still.
    pub(super) fn frame(&mut self, scene: &SceneSnapshot) -> Result<VisionOutput, MeasureError> {
        let t = match self.last_t_s {
            Some(last) => scene.t_s.max(last + self.frame_period_s),
            None => scene.t_s,
        };
        self.last_t_s = Some(t);
        let image = self.renderer.render(scene)?;
        let out = self.pipeline.process(&Frame::new(image, self.seq, t));
        self.seq += 1;
        match out.frame_error {
            Some(e) => Err(MeasureError::Frame(e)),
            None => Ok(out),
        }
    }

    /// Fits the floor homography from the markers, trying a few frames.
    pub(super) fn calibrate(&mut self, scene: &SceneSnapshot) -> Result<(), MeasureError> {
        let mut reason = String::from("no frame tried");
        for _ in 0..CALIBRATION_ATTEMPTS {
            let out = self.frame(scene)?;
            self.stats.calibration_frames += 1;
            match out.calibration {
                CalibrationStatus::Fresh { error_mm }
                | CalibrationStatus::Held { error_mm, .. } => {
                    self.stats.calibration_error_mm = Some(error_mm);
                    tracing::debug!(error_mm, "characterize: floor calibrated");
                    return Ok(());
                }
                CalibrationStatus::Missing { reason: r } => reason = r,
            }
        }
        Err(MeasureError::Calibration {
            frames: CALIBRATION_ATTEMPTS,
            reason,
        })
    }

    /// The pipeline (for its calibration and configuration).
    pub fn pipeline(&self) -> &VisionPipeline {
        &self.pipeline
    }
}

impl PoseSource for CameraPoseSource {
    fn source(&self) -> &'static str {
        "camera"
    }

    fn measure(&mut self, scene: &SceneSnapshot) -> Result<Option<Pose2>, MeasureError> {
        if self.pipeline.calibration().is_none() {
            self.calibrate(scene)?;
        }
        let mut poses = Vec::with_capacity(self.frames_per_measurement);
        for _ in 0..self.frames_per_measurement {
            let out = self.frame(scene)?;
            self.stats.frames += 1;
            if out.robot.quality == Quality::Detected {
                poses.push(out.robot.robot_in_world);
            } else {
                self.stats.frames_lost += 1;
                tracing::trace!(seq = out.seq, quality = ?out.robot.quality, "robot not detected");
            }
        }
        Ok(mean_pose(&poses))
    }

    fn stats(&self) -> SourceStats {
        self.stats.clone()
    }
}

/// Mean position and circular mean heading; `None` for no poses.
pub fn mean_pose(poses: &[Pose2]) -> Option<Pose2> {
    if poses.is_empty() {
        return None;
    }
    let n = poses.len() as f64;
    let (mut p, mut s, mut c) = (Vec2::ZERO, 0.0, 0.0);
    for q in poses {
        p = p + q.position;
        s += q.theta_rad.sin();
        c += q.theta_rad.cos();
    }
    Some(Pose2::new(p.x / n, p.y / n, s.atan2(c)))
}
