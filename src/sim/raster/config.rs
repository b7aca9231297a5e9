//! The simulated camera's `[camera]` section: resolution, frame rate, mount, lens,
//! light, blur and noise, with presets, and its checks ([`CameraConfig::validate`]).
//! It describes the camera; it must not render (the parent does).

use super::*;

/// A failure to set up or run the renderer.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("camera config: {0}")]
    Config(String),
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// The `[camera]` section: the simulated camera and how the scene is painted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    /// Principal point; `None` is the image centre (`(w - 1) / 2`).
    pub cx_px: Option<f64>,
    pub cy_px: Option<f64>,
    /// Height of the camera's centre above the floor.
    pub height_m: f64,
    /// Angle of the optical axis from the vertical.
    pub tilt_deg: f64,
    /// Horizontal direction the camera looks along, from +Y counter-clockwise
    /// (0: it sits on the -Y side and looks towards +Y).
    pub azimuth_deg: f64,
    /// Floor point on the optical axis.
    pub look_at_m: [f64; 2],
    /// Frame rate of the simulated camera (pacing of [`SimCameraSource`]).
    pub fps: f64,
    /// Standard deviation of the per-channel Gaussian sensor noise (grey levels).
    pub noise_sigma: f64,
    /// Fractional darkening at the image corners.
    pub vignetting: f64,
    /// Fractional brightness change across the tank along world X.
    pub light_gradient: f64,
    /// Overall exposure multiplier.
    pub brightness: f64,
    /// Gaussian blur of the optics (0: none).
    pub blur_sigma_px: f64,
    /// `"clean"` (default) or `"realistic"`: the latter adds caustics and glints
    /// with [`CausticConfig::realistic`] / [`GlintConfig::realistic`] wherever
    /// `caustics` / `glints` are not set.
    pub preset: LightPreset,
    /// `[camera.caustics]`: moving light ridges on the floor (`strength = 0`: off).
    pub caustics: Option<CausticConfig>,
    /// `[camera.glints]`: specular highlights of the surface (`count = 0`: off).
    pub glints: Option<GlintConfig>,
    /// Lens distortion drawn into the frames (OpenCV's model; all 0: an ideal
    /// pinhole). The vision side undoes it with the same coefficients in
    /// `[vision.intrinsics]`.
    pub lens: LensDistortion,
    /// Seed of the floor texture, noise and occluder schedule.
    pub seed: u64,
    /// BGR colour of each tracker class as painted in the simulated tank.
    pub paint: BTreeMap<String, [u8; 3]>,
    pub floor_bgr: [u8; 3],
    pub wall_bgr: [u8; 3],
    pub hub_bgr: [u8; 3],
    pub limb_bgr: [u8; 3],
    /// A hand or cable that passes over the tank now and then.
    pub occluder: OccluderSchedule,
    /// The floating goal's path, for the simulator to fill `SceneSnapshot::goal_in_world`.
    pub goal_path: Option<GoalPath>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        let paint = [
            ("marker_red", [40, 40, 210]),
            ("marker_orange", [30, 130, 230]),
            ("goal", [20, 215, 215]),
            ("marker_green", [40, 190, 40]),
            ("dot_leg0", [200, 200, 30]),
            ("marker_blue", [200, 60, 30]),
            ("marker_purple", [200, 30, 130]),
            ("dot_center", [150, 30, 220]),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        Self {
            width_px: 1280,
            height_px: 720,
            fx_px: 1000.0,
            fy_px: 1000.0,
            cx_px: None,
            cy_px: None,
            height_m: 1.0,
            tilt_deg: 0.0,
            azimuth_deg: 0.0,
            look_at_m: [0.0, 0.0],
            fps: 30.0,
            noise_sigma: 2.0,
            vignetting: 0.25,
            light_gradient: 0.15,
            brightness: 1.0,
            blur_sigma_px: 0.0,
            preset: LightPreset::Clean,
            caustics: None,
            glints: None,
            lens: LensDistortion::default(),
            seed: 1,
            paint,
            floor_bgr: [150, 160, 168],
            wall_bgr: [95, 100, 100],
            hub_bgr: [70, 72, 75],
            limb_bgr: [205, 210, 212],
            occluder: OccluderSchedule::default(),
            goal_path: None,
        }
    }
}

/// OpenCV's distortion coefficients of the simulated lens: radial `k1, k2, k3`,
/// tangential `p1, p2`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LensDistortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl LensDistortion {
    pub fn is_ideal(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
            .iter()
            .all(|v| *v == 0.0)
    }
}

impl CameraConfig {
    /// The vision-side intrinsics (with distortion) of this camera.
    pub fn intrinsics(&self) -> IntrinsicsConfig {
        IntrinsicsConfig {
            k1: self.lens.k1,
            k2: self.lens.k2,
            p1: self.lens.p1,
            p2: self.lens.p2,
            k3: self.lens.k3,
            ..IntrinsicsConfig::pinhole(self.fx_px, self.fy_px, self.cx(), self.cy())
        }
    }

    pub fn cx(&self) -> f64 {
        self.cx_px.unwrap_or((self.width_px as f64 - 1.0) / 2.0)
    }
    pub fn cy(&self) -> f64 {
        self.cy_px.unwrap_or((self.height_px as f64 - 1.0) / 2.0)
    }

    /// The caustics and glints this section asks for (the preset's where unset).
    pub fn light_effects(&self) -> (Option<CausticConfig>, Option<GlintConfig>) {
        light::effective(self.preset, self.caustics, self.glints)
    }

    /// The camera's geometry.
    pub fn pinhole(&self) -> PinholeCamera {
        PinholeCamera::mounted(
            self.fx_px,
            self.fy_px,
            self.cx(),
            self.cy(),
            &Mount {
                height_m: self.height_m,
                tilt_deg: self.tilt_deg,
                azimuth_deg: self.azimuth_deg,
                look_at_m: self.look_at_m,
            },
        )
    }

    pub(super) fn validate(&self) -> Result<(), CameraError> {
        let bad = |m: &str| Err(CameraError::Config(m.to_string()));
        if !(16..=8192).contains(&self.width_px) || !(16..=8192).contains(&self.height_px) {
            return bad("width_px and height_px must be within 16..=8192");
        }
        if !(self.fx_px > 0.0 && self.fy_px > 0.0) {
            return bad("fx_px and fy_px must be > 0");
        }
        if self.height_m.is_nan() || self.height_m <= 0.05 {
            return bad("height_m must be above 0.05 m");
        }
        if !(0.0..75.0).contains(&self.tilt_deg.abs()) {
            return bad("tilt_deg must be within -75..75 deg");
        }
        if !(self.noise_sigma >= 0.0 && self.blur_sigma_px >= 0.0 && self.brightness > 0.0) {
            return bad("noise_sigma, blur_sigma_px >= 0 and brightness > 0 are required");
        }
        let l = &self.lens;
        if [l.k1, l.k2, l.p1, l.p2, l.k3]
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 2.0)
        {
            return bad("lens: k1, k2, p1, p2, k3 must be finite and within -2..2");
        }
        light::validate(self.caustics.as_ref(), self.glints.as_ref()).map_err(CameraError::Config)
    }
}
