//! The simulator that stands in for PATRICK, its tank and the camera: physics of the
//! SMA-driven limbs and body ([`robot`], [`sma`]; [`drive`]: its currents, temperatures and energy), the simulated device speaking the
//! wire protocol through the real onboard logic ([`device`]), the fast headless
//! mode for benchmarks ([`headless`]), the camera ([`scenario`]: the goal's path
//! and occluders; [`pinhole`]: camera maths; [`raster`]: the renderer and its
//! `[camera]` section; [`light`]: its caustics, glints and light preset;
//! [`source`]: frames as a capture source), the daemon's one
//! entry point ([`attach`]), and the simulator as a process of its own
//! ([`standalone`], `brittlestar sim`).
//!
//! It must not offer the daemon any path to its state other than the byte stream
//! (link) and rendered frames (camera), both handed over by [`attach()`]; ground
//! truth is available only to headless benchmarks and `characterize` (which says
//! so: `"source":"sim-truth"`).

pub mod attach;
pub mod device;
pub mod drive;
pub mod headless;
pub mod light;
pub mod pinhole;
pub mod raster;
pub mod robot;
pub mod runner;
pub mod scenario;
pub mod scene;
pub mod sma;
pub mod source;
pub mod standalone;

use serde::{Deserialize, Serialize};

pub use attach::{attach, AttachError, Attachment, SimRobot, SIM_PORT};
pub use device::{Placement, SimControl, SimFaults};
pub use light::{CausticConfig, GlintConfig, LightPreset};
pub use raster::{
    CameraConfig, CameraError, Clutter, DotPaint, LensDistortion, PaintedDisc, PaintedTag,
    RenderScene, Renderer,
};
pub use robot::{RobotParams, RobotSim};
pub use scenario::{GoalPath, OccluderKind, OccluderSchedule};
pub use source::{device_camera, SceneFeed, SimCameraSource};

/// The config sections the simulator reads, borrowed from a loaded config
/// (`impl From<&Config>` is in [`crate::config`]): the simulator takes these, never
/// the whole `Config`, so `config` can hold the simulator's sections without a cycle.
#[derive(Debug, Clone, Copy)]
pub struct SimSections<'a> {
    pub sim: &'a SimConfig,
    pub tank: &'a crate::tank::TankConfig,
    pub vision: &'a crate::vision::config::VisionConfig,
    pub camera: &'a raster::CameraConfig,
}

/// The `[sim]` section of the config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of the simulated robot (its limb strengths) and of its noise.
    pub seed: u64,
    /// Physics step (ms); the onboard logic is ticked every millisecond within
    /// it, as on the robot (a gate edge inside a step splits the physics).
    pub step_ms: u32,
    /// Where the robot starts: `[x_m, y_m]` and heading.
    pub start_m: [f64; 2],
    pub start_theta_deg: f64,
    /// The byte link between host and simulated robot.
    pub link: LinkConfig,
    pub robot: RobotParams,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            step_ms: 2,
            start_m: [0.0, 0.0],
            start_theta_deg: 0.0,
            link: LinkConfig::default(),
            robot: RobotParams::default(),
        }
    }
}

/// Impairments of the simulated link (`[sim.link]`), for fault tests.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// One-way latency added to every byte, each direction (ms).
    pub latency_ms: u32,
    /// Fraction of bytes dropped, each direction (0..1).
    pub drop_fraction: f64,
    /// Fraction of bytes corrupted (one bit flipped), each direction (0..1).
    pub corrupt_fraction: f64,
    /// Seed of the impairments.
    pub seed: u64,
}

impl SimConfig {
    /// Checks the numbers; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        self.check().map_err(|(_, m)| m)
    }

    /// [`SimConfig::validate`] with the key within `[sim]` apart (for the config's
    /// file, line and key).
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(1..=20).contains(&self.step_ms) {
            return Err((
                "step_ms",
                format!("sim.step_ms = {} must be in 1..=20", self.step_ms),
            ));
        }
        let l = &self.link;
        for (k, v) in [
            ("link.drop_fraction", l.drop_fraction),
            ("link.corrupt_fraction", l.corrupt_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err((k, format!("sim.{k} = {v} must be in 0..=1")));
            }
        }
        if l.latency_ms > 10_000 {
            return Err((
                "link.latency_ms",
                "sim.link.latency_ms must be at most 10000".into(),
            ));
        }
        if !(self.start_m.iter().all(|v| v.is_finite()) && self.start_theta_deg.is_finite()) {
            return Err((
                "start_m",
                "sim.start_m and sim.start_theta_deg must be finite".into(),
            ));
        }
        self.robot.check()
    }

    pub fn start_pose(&self) -> crate::geometry::Pose2 {
        crate::geometry::Pose2::new(
            self.start_m[0],
            self.start_m[1],
            self.start_theta_deg.to_radians(),
        )
    }
}
