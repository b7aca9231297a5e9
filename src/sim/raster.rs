//! The simulated camera's renderer and its `[camera]` section: a pinhole
//! perspective renderer ([`crate::sim::pinhole`]) of the tank into BGR
//! `opencv::core::Mat` frames (CV_8UC3, the type OpenCV capture gives). It draws a
//! textured floor and tank walls, the floor markers (coloured discs, and fiducial
//! tags from their dictionary's bits) and any clutter, the robot's hub,
//! bent limbs and two dots, the goal ball and occluders, under uneven light
//! (vignetting and a gradient; with `preset = "realistic"` or their own tables also
//! moving caustics and specular glints, [`crate::sim::light`]), with optional blur
//! and sensor noise.
//!
//! Shapes are anti-aliased analytically: each disc or sphere is drawn from its exact
//! image conic, and a pixel's coverage comes from its signed distance to the conic,
//! so marker centroids in the image are sub-pixel accurate. The static background
//! (floor, markers, clutter, light) is rendered once; a frame costs a copy, the
//! robot, and a noise pass.
//!
//! It draws only what a [`SceneSnapshot`] says; it must not read simulator state by
//! any other path, and it makes pixels only (`sim::source` hands them out).

use std::collections::BTreeMap;

use opencv::core::{Mat, Scalar, CV_8UC3};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::geometry::{self, Rect, Vec2};
use crate::sim::light::{self, CausticConfig, Caustics, GlintConfig, Glints, LightPreset};
use crate::sim::pinhole::{conic_center, Mount, PinholeCamera};
use crate::sim::scenario::{GoalPath, OccluderSchedule, SplitMix};
use crate::sim::scene::{Occluder, SceneSnapshot};
use crate::sim::SimSections;
use crate::tank::TankConfig;
use crate::vision::config::{IntrinsicsConfig, VisionConfig};
use crate::vision::lens::Lens;
use nalgebra::Matrix3;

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

    fn validate(&self) -> Result<(), CameraError> {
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

/// A disc painted on a horizontal plane.
#[derive(Debug, Clone, PartialEq)]
pub struct PaintedDisc {
    pub center_in_world: Vec2,
    pub radius_m: f64,
    pub height_m: f64,
    pub bgr: [u8; 3],
}

/// Things on the floor that are not markers (tests and benchmarks put them there).
#[derive(Debug, Clone, PartialEq)]
pub enum Clutter {
    Disc(PaintedDisc),
    /// A straight strip (tape, a rod) on the floor.
    Strip {
        from_in_world: Vec2,
        to_in_world: Vec2,
        half_width_m: f64,
        bgr: [u8; 3],
    },
}

/// A fiducial tag printed on white paper lying on the floor: `n x n` cells (the
/// black border included, `true` white) over a black square of side `size_m`, with
/// a white margin of `margin_m` around it.
#[derive(Debug, Clone, PartialEq)]
pub struct PaintedTag {
    pub center_in_world: Vec2,
    pub size_m: f64,
    pub rotation_rad: f64,
    pub n: usize,
    pub cells: Vec<bool>,
    pub margin_m: f64,
}

impl PaintedTag {
    /// The paper's brightness (0 black, 1 white) at a floor point, or `None` off it.
    fn shade_at(&self, p: Vec2) -> Option<f32> {
        let d = p - self.center_in_world;
        let (s, c) = self.rotation_rad.sin_cos();
        // Into the tag's own frame (x right, y up as printed).
        let (x, y) = (c * d.x + s * d.y, -s * d.x + c * d.y);
        let h = self.size_m / 2.0;
        if x.abs() > h + self.margin_m || y.abs() > h + self.margin_m {
            return None;
        }
        if x.abs() >= h || y.abs() >= h {
            return Some(1.0);
        }
        let col = (((x + h) / self.size_m) * self.n as f64).floor() as usize;
        let row = (((h - y) / self.size_m) * self.n as f64).floor() as usize;
        let white = self.cells[row.min(self.n - 1) * self.n + col.min(self.n - 1)];
        Some(if white { 1.0 } else { 0.0 })
    }
}

/// A dot on the robot's hub.
#[derive(Debug, Clone, PartialEq)]
pub struct DotPaint {
    pub offset_in_body: Vec2,
    pub radius_m: f64,
    pub bgr: [u8; 3],
}

/// What is painted in the simulated tank: markers, clutter, robot dots, goal ball.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderScene {
    pub tank: Rect,
    pub markers: Vec<PaintedDisc>,
    /// Fiducial floor tags (`[vision.floor_tags]`).
    pub tags: Vec<PaintedTag>,
    pub clutter: Vec<Clutter>,
    pub center_dot: DotPaint,
    pub leg0_dot: DotPaint,
    /// Height of the hub top and its dots.
    pub dot_height_m: f64,
    pub goal_radius_m: f64,
    pub goal_height_m: f64,
    pub goal_bgr: [u8; 3],
}

impl RenderScene {
    /// The scene a config describes: markers where `vision.calibration` says they
    /// are, painted in `camera.paint`'s colour of their class.
    pub fn from_parts(
        tank: &TankConfig,
        vision: &VisionConfig,
        camera: &CameraConfig,
    ) -> Result<Self, CameraError> {
        let paint = |class: &str| -> Result<[u8; 3], CameraError> {
            camera.paint.get(class).copied().ok_or_else(|| {
                CameraError::Config(format!(
                    "camera.paint has no colour for class `{class}` (add `{class} = [B, G, R]`)"
                ))
            })
        };
        let markers = vision
            .calibration
            .markers
            .iter()
            .map(|m| {
                Ok(PaintedDisc {
                    center_in_world: Vec2::new(m.x_m, m.y_m),
                    radius_m: m.radius_m,
                    height_m: 0.0,
                    bgr: paint(&m.class)?,
                })
            })
            .collect::<Result<Vec<_>, CameraError>>()?;
        let dict = vision.floor_tags.dictionary;
        let tags = vision
            .floor_tags
            .tags
            .iter()
            .map(|t| {
                let (n, cells) = crate::vision::fiducials::tag_cells(dict, t.id)
                    .map_err(|e| CameraError::Config(format!("floor tag {}: {e}", t.id)))?;
                Ok(PaintedTag {
                    center_in_world: Vec2::new(t.x_m, t.y_m),
                    size_m: t.size_m,
                    rotation_rad: t.rotation_deg.to_radians(),
                    margin_m: t.size_m / n as f64 * 1.5,
                    n,
                    cells,
                })
            })
            .collect::<Result<Vec<_>, CameraError>>()?;
        let r = &vision.robot;
        Ok(Self {
            tank: tank.floor(),
            markers,
            tags,
            clutter: Vec::new(),
            center_dot: DotPaint {
                offset_in_body: Vec2::new(r.center_offset_m[0], r.center_offset_m[1]),
                radius_m: r.dot_radius_m,
                bgr: paint(&r.center_class)?,
            },
            leg0_dot: DotPaint {
                offset_in_body: Vec2::new(r.leg0_offset_m[0], r.leg0_offset_m[1]),
                radius_m: r.dot_radius_m,
                bgr: paint(&r.leg0_class)?,
            },
            dot_height_m: r.dot_height_m,
            goal_radius_m: vision.goal.radius_m,
            goal_height_m: vision.goal.height_m,
            goal_bgr: paint(&vision.goal.class)?,
        })
    }

    /// [`RenderScene::from_parts`] of a loaded config (`&Config` or its [`SimSections`]).
    pub fn from_config<'a>(config: impl Into<SimSections<'a>>) -> Result<Self, CameraError> {
        let c = config.into();
        Self::from_parts(c.tank, c.vision, c.camera)
    }
}

/// The renderer. Build once per camera and scene; call [`Renderer::render`] per frame.
pub struct Renderer {
    cfg: CameraConfig,
    cam: PinholeCamera,
    scene: RenderScene,
    w: usize,
    h: usize,
    /// Lit background (floor, walls, markers, clutter), BGR.
    background: Vec<u8>,
    /// Illumination per pixel, x256.
    light: Vec<u16>,
    noise: Vec<i16>,
    rng: SplitMix,
    /// With a lens: the distortion step (the geometry above is then the ideal
    /// pinhole's, on a canvas enlarged by the margins so that it covers the
    /// distorted field of view).
    distortion: Option<Distortion>,
    /// The moving light of the realistic preset, over the output frame.
    caustics: Option<Caustics>,
    glints: Option<Glints>,
}

/// Resampling of the ideal (pinhole) canvas into the distorted output frame.
struct Distortion {
    lens: Lens,
    out_w: usize,
    out_h: usize,
    /// Ideal canvas offset of the output's pixel grid.
    margin: (usize, usize),
    /// Per output pixel: the ideal canvas position it shows (bilinear source).
    map: Vec<(f32, f32)>,
}

impl Distortion {
    /// `None` for an ideal lens. For every output pixel the ideal pixel it shows
    /// comes from OpenCV's iterative undistortion.
    fn new(cfg: &CameraConfig) -> Result<Option<Self>, CameraError> {
        if cfg.lens.is_ideal() {
            return Ok(None);
        }
        let lens = Lens::new(cfg.intrinsics())?;
        let (w, h) = (cfg.width_px as usize, cfg.height_px as usize);
        let pts: Vec<Vec2> = (0..h)
            .flat_map(|v| (0..w).map(move |u| Vec2::new(u as f64, v as f64)))
            .collect();
        let ideal = lens.undistort_px(&pts)?;
        if ideal.iter().any(|p| !p.is_finite()) {
            return Err(CameraError::Config(
                "lens: the distortion does not invert over the frame".into(),
            ));
        }
        let (mut x0, mut y0, mut x1, mut y1) = (0.0f64, 0.0f64, (w - 1) as f64, (h - 1) as f64);
        for p in &ideal {
            x0 = x0.min(p.x);
            y0 = y0.min(p.y);
            x1 = x1.max(p.x);
            y1 = y1.max(p.y);
        }
        let mx = ((-x0).max(x1 - (w - 1) as f64).max(0.0).ceil() as usize + 2).min(2 * w);
        let my = ((-y0).max(y1 - (h - 1) as f64).max(0.0).ceil() as usize + 2).min(2 * h);
        let map = ideal
            .iter()
            .map(|p| ((p.x + mx as f64) as f32, (p.y + my as f64) as f32))
            .collect();
        Ok(Some(Self {
            lens,
            out_w: w,
            out_h: h,
            margin: (mx, my),
            map,
        }))
    }

    /// Bilinear resampling of `ideal` (`iw x ih` BGR) into `out`.
    fn remap(&self, ideal: &[u8], iw: usize, ih: usize, out: &mut [u8]) {
        for (k, &(x, y)) in self.map.iter().enumerate() {
            if k * 3 + 3 > out.len() {
                break;
            }
            let (xf, yf) = (x.floor(), y.floor());
            let (x0, y0) = (xf as isize, yf as isize);
            let (fx, fy) = (x - xf, y - yf);
            let at = |xx: isize, yy: isize, c: usize| -> f32 {
                let xx = xx.clamp(0, iw as isize - 1) as usize;
                let yy = yy.clamp(0, ih as isize - 1) as usize;
                ideal[(yy * iw + xx) * 3 + c] as f32
            };
            for c in 0..3 {
                let v = (1.0 - fy) * ((1.0 - fx) * at(x0, y0, c) + fx * at(x0 + 1, y0, c))
                    + fy * ((1.0 - fx) * at(x0, y0 + 1, c) + fx * at(x0 + 1, y0 + 1, c));
                out[k * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Output pixel of an ideal canvas pixel.
    fn to_output(&self, p: (f64, f64)) -> (f64, f64) {
        let q = self.lens.distort_px(Vec2::new(
            p.0 - self.margin.0 as f64,
            p.1 - self.margin.1 as f64,
        ));
        (q.x, q.y)
    }
}

impl Renderer {
    pub fn new(cfg: &CameraConfig, scene: RenderScene) -> Result<Self, CameraError> {
        cfg.validate()?;
        let distortion = Distortion::new(cfg)?;
        let inner = match &distortion {
            Some(d) => CameraConfig {
                width_px: cfg.width_px + 2 * d.margin.0 as u32,
                height_px: cfg.height_px + 2 * d.margin.1 as u32,
                cx_px: Some(cfg.cx() + d.margin.0 as f64),
                cy_px: Some(cfg.cy() + d.margin.1 as f64),
                ..cfg.clone()
            },
            None => cfg.clone(),
        };
        let cam = inner.pinhole();
        let (w, h) = (inner.width_px as usize, inner.height_px as usize);
        let mut r = Self {
            distortion,
            cfg: cfg.clone(),
            cam,
            scene,
            w,
            h,
            background: vec![0; w * h * 3],
            light: vec![256; w * h],
            noise: Vec::new(),
            rng: SplitMix(cfg.seed ^ 0xD1B5_4A32_D192_ED03),
            caustics: None,
            glints: None,
        };
        let (caustics, glints) = cfg.light_effects();
        let (ow, oh) = r.output_size();
        r.caustics = caustics.map(|c| {
            let floor = geometry::try_inverse3(&r.cam.image_from_plane(0.0));
            let ideal = |u: f64, v: f64| -> (f64, f64) {
                match &r.distortion {
                    Some(d) => {
                        let (ui, vi) = (u.min(ow as f64 - 1.0), v.min(oh as f64 - 1.0));
                        let m = d.map[vi as usize * ow + ui as usize];
                        (m.0 as f64, m.1 as f64)
                    }
                    None => (u, v),
                }
            };
            Caustics::new(c, ow, oh, cfg.seed, |u, v| {
                let (x, y) = ideal(u, v);
                if !r.cam.ray_goes_down(x, y) {
                    return None;
                }
                floor
                    .as_ref()
                    .and_then(|f| geometry::apply_homography(f, Vec2::new(x, y)))
            })
        });
        r.glints = glints.map(|g| Glints::new(g, cfg.seed));
        r.build_light();
        r.build_background();
        r.build_noise();
        Ok(r)
    }

    /// A renderer for a loaded config (`&Config` or its [`SimSections`]).
    pub fn from_config<'a>(config: impl Into<SimSections<'a>>) -> Result<Self, CameraError> {
        let c = config.into();
        Self::new(c.camera, RenderScene::from_config(c)?)
    }

    pub fn camera(&self) -> &PinholeCamera {
        &self.cam
    }

    pub fn scene(&self) -> &RenderScene {
        &self.scene
    }

    pub fn config(&self) -> &CameraConfig {
        &self.cfg
    }

    pub fn size(&self) -> (usize, usize) {
        (self.w, self.h)
    }

    /// Pixel of a world point `[x_m, y_m, z_m]` in the output frame (through the
    /// lens, when there is one).
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        self.output_px(self.cam.project(p)?)
    }

    /// An ideal canvas pixel in the output frame.
    fn output_px(&self, p: (f64, f64)) -> Option<(f64, f64)> {
        Some(match &self.distortion {
            Some(d) => d.to_output(p),
            None => p,
        })
    }

    /// The exact image centroid of a horizontal disc (ground truth for trackers;
    /// under perspective it differs slightly from the projected centre).
    pub fn disc_centroid_px(
        &self,
        center: Vec2,
        radius_m: f64,
        height_m: f64,
    ) -> Option<(f64, f64)> {
        self.output_px(conic_center(
            &self.cam.disc_conic(center, radius_m, height_m)?,
        )?)
    }

    /// The exact image centroid of a sphere's silhouette.
    pub fn sphere_centroid_px(&self, center: [f64; 3], radius_m: f64) -> Option<(f64, f64)> {
        self.output_px(conic_center(&self.cam.sphere_conic(center, radius_m)?)?)
    }

    fn build_light(&mut self) {
        let floor = geometry::try_inverse3(&self.cam.image_from_plane(0.0));
        let (cx, cy) = (self.cam.cx, self.cam.cy);
        let rmax2 = cx.max(self.w as f64 - cx).powi(2) + cy.max(self.h as f64 - cy).powi(2);
        let half = ((self.scene.tank.max.x - self.scene.tank.min.x) / 2.0).max(1e-3);
        let mid = (self.scene.tank.max.x + self.scene.tank.min.x) / 2.0;
        for v in 0..self.h {
            for u in 0..self.w {
                let r2 = (u as f64 - cx).powi(2) + (v as f64 - cy).powi(2);
                let mut l = self.cfg.brightness * (1.0 - self.cfg.vignetting * r2 / rmax2);
                if let Some(Vec2 { x, .. }) = floor
                    .as_ref()
                    .and_then(|f| geometry::apply_homography(f, Vec2::new(u as f64, v as f64)))
                {
                    l *= 1.0 + self.cfg.light_gradient * ((x - mid) / half).clamp(-1.5, 1.5) * 0.5;
                }
                self.light[v * self.w + u] = (l.clamp(0.0, 4.0) * 256.0).round() as u16;
            }
        }
    }

    #[allow(clippy::needless_range_loop)]
    fn build_background(&mut self) {
        let floor_from_image = geometry::try_inverse3(&self.cam.image_from_plane(0.0));
        let tank = self.scene.tank;
        let seed = self.cfg.seed;
        let (fb, wb) = (self.cfg.floor_bgr, self.cfg.wall_bgr);
        for v in 0..self.h {
            for u in 0..self.w {
                let i = v * self.w + u;
                let p = floor_from_image.as_ref().and_then(|f| {
                    // Only rays that go down meet the floor.
                    if self.cam.ray_goes_down(u as f64, v as f64) {
                        geometry::apply_homography(f, Vec2::new(u as f64, v as f64))
                    } else {
                        None
                    }
                });
                let (base, tex) = match p {
                    Some(q) if tank.contains(q) => (fb, floor_texture(q.x, q.y, seed)),
                    Some(Vec2 { x, y }) => {
                        (wb, 0.9 + 0.1 * value_noise(x * 40.0, y * 40.0, seed ^ 7))
                    }
                    None => (wb, 0.6),
                };
                let l = self.light[i] as f32 / 256.0 * tex as f32;
                for c in 0..3 {
                    self.background[i * 3 + c] =
                        (base[c] as f32 * l).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        let markers = self.scene.markers.clone();
        let clutter = self.scene.clutter.clone();
        let mut canvas = Canvas {
            w: self.w,
            h: self.h,
            data: &mut self.background,
            light: &self.light,
        };
        for c in &clutter {
            match c {
                Clutter::Disc(d) => draw_disc(&mut canvas, &self.cam, d, None),
                Clutter::Strip {
                    from_in_world,
                    to_in_world,
                    half_width_m,
                    bgr,
                } => draw_chain(
                    &mut canvas,
                    &self.cam,
                    &[(*from_in_world, 0.0005), (*to_in_world, 0.0005)],
                    *half_width_m,
                    *bgr,
                ),
            }
        }
        for m in &markers {
            draw_disc(&mut canvas, &self.cam, m, None);
        }
        for t in &self.scene.tags {
            if let Some(f) = &floor_from_image {
                draw_tag(&mut canvas, &self.cam, f, t);
            }
        }
    }

    fn build_noise(&mut self) {
        let sigma = self.cfg.noise_sigma;
        if sigma <= 0.0 {
            return;
        }
        let mut rng = SplitMix(self.cfg.seed ^ 0x5851_F42D_4C95_7F2D);
        self.noise = (0..65536)
            .map(|_| {
                // Box-Muller.
                let u1 = rng.next_f64().max(1e-12);
                let u2 = rng.next_f64();
                let n = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
                (n * sigma).round().clamp(-127.0, 127.0) as i16
            })
            .collect();
    }

    /// Renders one frame of the snapshot into a new BGR `Mat` (CV_8UC3).
    pub fn render(&mut self, snap: &SceneSnapshot) -> Result<Mat, CameraError> {
        let (ow, oh) = self.output_size();
        let mut mat =
            Mat::new_rows_cols_with_default(oh as i32, ow as i32, CV_8UC3, Scalar::all(0.0))?;
        {
            let data = mat.data_bytes_mut()?;
            self.render_into(snap, data);
        }
        if self.cfg.blur_sigma_px > 0.0 {
            let mut blurred = Mat::default();
            opencv::imgproc::gaussian_blur(
                &mat,
                &mut blurred,
                opencv::core::Size::new(0, 0),
                self.cfg.blur_sigma_px,
                self.cfg.blur_sigma_px,
                opencv::core::BORDER_REPLICATE,
            )?;
            mat = blurred;
        }
        if !self.noise.is_empty() {
            let data = mat.data_bytes_mut()?;
            self.add_noise(data);
        }
        Ok(mat)
    }

    /// Width and height of the frames (the configured ones).
    pub fn output_size(&self) -> (usize, usize) {
        match &self.distortion {
            Some(d) => (d.out_w, d.out_h),
            None => (self.w, self.h),
        }
    }

    /// Renders the noise-free, unblurred frame into `out` (`w * h * 3` BGR bytes
    /// of the output size), through the lens when there is one, under the moving
    /// light (caustics, then glints) at the snapshot's time.
    pub fn render_into(&self, snap: &SceneSnapshot, out: &mut [u8]) {
        match &self.distortion {
            Some(d) => {
                let mut ideal = vec![0u8; self.w * self.h * 3];
                self.render_ideal_into(snap, &mut ideal);
                d.remap(&ideal, self.w, self.h, out);
            }
            None => self.render_ideal_into(snap, out),
        }
        let (ow, oh) = self.output_size();
        if out.len() < ow * oh * 3 {
            return;
        }
        if let Some(c) = &self.caustics {
            c.apply(out, ow, oh, snap.t_s);
        }
        if let Some(g) = &self.glints {
            g.apply(out, ow, oh, snap.t_s);
        }
    }

    /// The ideal pinhole frame of the (possibly enlarged) canvas.
    fn render_ideal_into(&self, snap: &SceneSnapshot, out: &mut [u8]) {
        let n = out.len().min(self.background.len());
        out[..n].copy_from_slice(&self.background[..n]);
        let mut canvas = Canvas {
            w: self.w,
            h: self.h,
            data: out,
            light: &self.light,
        };
        let pose = snap.robot_in_world;
        // Limbs, lowest first.
        let mut limbs: Vec<_> = snap.limbs.iter().collect();
        limbs.sort_by(|a, b| {
            let ha = a.height_m.iter().cloned().fold(0.0, f64::max);
            let hb = b.height_m.iter().cloned().fold(0.0, f64::max);
            ha.total_cmp(&hb)
        });
        for limb in limbs {
            let pts: Vec<(Vec2, f64)> = limb
                .centerline_in_body
                .iter()
                .zip(limb.height_m.iter().chain(std::iter::repeat(&0.0)))
                .map(|(p, h)| (pose.transform(*p), *h))
                .collect();
            if pts.len() >= 2 {
                let hw = if limb.half_width_m > 0.0 {
                    limb.half_width_m
                } else {
                    0.008
                };
                draw_chain(&mut canvas, &self.cam, &pts, hw, self.cfg.limb_bgr);
            }
        }
        if snap.hub_radius_m > 0.0 {
            let hub = PaintedDisc {
                center_in_world: pose.position,
                radius_m: snap.hub_radius_m,
                height_m: self.scene.dot_height_m,
                bgr: self.cfg.hub_bgr,
            };
            draw_disc(&mut canvas, &self.cam, &hub, None);
        }
        for dot in [&self.scene.center_dot, &self.scene.leg0_dot] {
            let d = PaintedDisc {
                center_in_world: pose.transform(dot.offset_in_body),
                radius_m: dot.radius_m,
                height_m: self.scene.dot_height_m,
                bgr: dot.bgr,
            };
            draw_disc(&mut canvas, &self.cam, &d, None);
        }
        if let Some(g) = snap.goal_in_world {
            draw_sphere(
                &mut canvas,
                &self.cam,
                [g.x, g.y, self.scene.goal_height_m],
                self.scene.goal_radius_m,
                self.scene.goal_bgr,
            );
        }
        let scheduled = self
            .cfg
            .occluder
            .occluder_at(snap.t_s, &self.scene.tank, self.cfg.seed);
        for occ in snap.occluders.iter().chain(scheduled.iter()) {
            match occ {
                Occluder::Disc {
                    center_in_world,
                    radius_m,
                    height_m,
                } => {
                    let d = PaintedDisc {
                        center_in_world: *center_in_world,
                        radius_m: *radius_m,
                        height_m: *height_m,
                        bgr: [150, 170, 190],
                    };
                    draw_disc(&mut canvas, &self.cam, &d, None);
                }
                Occluder::Cable {
                    from_in_world,
                    to_in_world,
                    half_width_m,
                    height_m,
                } => draw_chain(
                    &mut canvas,
                    &self.cam,
                    &[(*from_in_world, *height_m), (*to_in_world, *height_m)],
                    *half_width_m,
                    [28, 28, 30],
                ),
            }
        }
    }

    fn add_noise(&mut self, data: &mut [u8]) {
        let table = &self.noise;
        let mut chunks = data.chunks_exact_mut(4);
        for chunk in &mut chunks {
            let r = self.rng.next_u64();
            for (k, b) in chunk.iter_mut().enumerate() {
                let n = table[((r >> (16 * k)) & 0xFFFF) as usize];
                *b = (*b as i16 + n).clamp(0, 255) as u8;
            }
        }
        let r = self.rng.next_u64();
        for (k, b) in chunks.into_remainder().iter_mut().enumerate() {
            let n = table[((r >> (16 * k)) & 0xFFFF) as usize];
            *b = (*b as i16 + n).clamp(0, 255) as u8;
        }
    }
}

/// A BGR target with its illumination map.
struct Canvas<'a> {
    w: usize,
    h: usize,
    data: &'a mut [u8],
    light: &'a [u16],
}

impl Canvas<'_> {
    #[inline]
    fn blend(&mut self, u: usize, v: usize, bgr: [f32; 3], alpha: f32) {
        let i = v * self.w + u;
        let l = self.light[i] as f32 / 256.0;
        let px = &mut self.data[i * 3..i * 3 + 3];
        for c in 0..3 {
            let target = (bgr[c] * l).min(255.0);
            let cur = px[c] as f32;
            px[c] = (cur + (target - cur) * alpha).round().clamp(0.0, 255.0) as u8;
        }
    }

    fn clip_box(&self, x0: f64, y0: f64, x1: f64, y1: f64) -> Option<(usize, usize, usize, usize)> {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return None;
        }
        let x0 = x0.floor().max(0.0);
        let y0 = y0.floor().max(0.0);
        let x1 = x1.ceil().min(self.w as f64 - 1.0);
        let y1 = y1.ceil().min(self.h as f64 - 1.0);
        if x0 > x1 || y0 > y1 {
            return None;
        }
        Some((x0 as usize, y0 as usize, x1 as usize, y1 as usize))
    }
}

fn bgr_f(c: [u8; 3]) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

/// Coverage of a pixel from the conic's value and gradient there.
#[inline]
fn conic_coverage(q: &Matrix3<f64>, u: f64, v: f64) -> (f64, f64) {
    let p0 = q[(0, 0)] * u + q[(0, 1)] * v + q[(0, 2)];
    let p1 = q[(1, 0)] * u + q[(1, 1)] * v + q[(1, 2)];
    let p2 = q[(2, 0)] * u + q[(2, 1)] * v + q[(2, 2)];
    let val = u * p0 + v * p1 + p2;
    let g = 2.0 * p0.hypot(p1);
    if g <= 0.0 {
        return (if val < 0.0 { 1.0 } else { 0.0 }, val);
    }
    ((0.5 - val / g).clamp(0.0, 1.0), val)
}

fn draw_conic(
    canvas: &mut Canvas,
    q: &Matrix3<f64>,
    bbox: (f64, f64, f64, f64),
    bgr: [u8; 3],
    shade: Option<&dyn Fn(f64, f64) -> f32>,
) {
    let Some((x0, y0, x1, y1)) = canvas.clip_box(bbox.0, bbox.1, bbox.2, bbox.3) else {
        return;
    };
    let color = bgr_f(bgr);
    for v in y0..=y1 {
        for u in x0..=x1 {
            let (cov, _) = conic_coverage(q, u as f64, v as f64);
            if cov <= 0.0 {
                continue;
            }
            let c = match shade {
                Some(f) => {
                    let s = f(u as f64, v as f64);
                    [color[0] * s, color[1] * s, color[2] * s]
                }
                None => color,
            };
            canvas.blend(u, v, c, cov as f32);
        }
    }
}

/// Bounding box of projected points around a horizontal circle, padded.
fn circle_bbox(cam: &PinholeCamera, c: Vec2, r: f64, h: f64) -> Option<(f64, f64, f64, f64)> {
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for k in 0..24 {
        let p = c + Vec2::from_angle(k as f64 * std::f64::consts::PI / 12.0) * (r * 1.05);
        let (u, v) = cam.project([p.x, p.y, h])?;
        b = (b.0.min(u), b.1.min(v), b.2.max(u), b.3.max(v));
    }
    Some((b.0 - 2.0, b.1 - 2.0, b.2 + 2.0, b.3 + 2.0))
}

fn draw_disc(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    d: &PaintedDisc,
    shade: Option<&dyn Fn(f64, f64) -> f32>,
) {
    let (Some(q), Some(bbox)) = (
        cam.disc_conic(d.center_in_world, d.radius_m, d.height_m),
        circle_bbox(cam, d.center_in_world, d.radius_m, d.height_m),
    ) else {
        return;
    };
    draw_conic(canvas, &q, bbox, d.bgr, shade);
}

/// Paper white and print black of a tag, BGR.
const TAG_WHITE: f32 = 235.0;
const TAG_BLACK: f32 = 25.0;

/// A floor tag, anti-aliased by 4x4 samples per pixel mapped back to the floor.
fn draw_tag(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    floor_from_image: &Matrix3<f64>,
    t: &PaintedTag,
) {
    let r = (t.size_m / 2.0 + t.margin_m) * std::f64::consts::SQRT_2;
    let Some(bbox) = circle_bbox(cam, t.center_in_world, r, 0.0) else {
        return;
    };
    let Some((x0, y0, x1, y1)) = canvas.clip_box(bbox.0, bbox.1, bbox.2, bbox.3) else {
        return;
    };
    const S: usize = 4;
    for v in y0..=y1 {
        for u in x0..=x1 {
            let (mut sum, mut hits) = (0.0f32, 0usize);
            for j in 0..S {
                for i in 0..S {
                    let q = Vec2::new(
                        u as f64 + (i as f64 + 0.5) / S as f64 - 0.5,
                        v as f64 + (j as f64 + 0.5) / S as f64 - 0.5,
                    );
                    if let Some(shade) =
                        geometry::apply_homography(floor_from_image, q).and_then(|p| t.shade_at(p))
                    {
                        sum += shade;
                        hits += 1;
                    }
                }
            }
            if hits == 0 {
                continue;
            }
            let g = TAG_BLACK + (TAG_WHITE - TAG_BLACK) * sum / hits as f32;
            canvas.blend(u, v, [g, g, g], hits as f32 / (S * S) as f32);
        }
    }
}

fn draw_sphere(canvas: &mut Canvas, cam: &PinholeCamera, center: [f64; 3], r: f64, bgr: [u8; 3]) {
    let Some(q) = cam.sphere_conic(center, r) else {
        return;
    };
    let Some(bbox) = circle_bbox(cam, Vec2::new(center[0], center[1]), r * 1.3, center[2]) else {
        return;
    };
    let Some((cu, cv)) = conic_center(&q) else {
        return;
    };
    let rad_px = ((bbox.2 - bbox.0) / 2.0 / 1.3).max(1.0);
    // Matte ball: darker towards its rim, symmetric so the centroid is unbiased.
    let shade = move |u: f64, v: f64| -> f32 {
        let rho2 = ((u - cu).powi(2) + (v - cv).powi(2)) / (rad_px * rad_px);
        (1.0 - 0.3 * rho2.min(1.0)) as f32
    };
    draw_conic(canvas, &q, bbox, bgr, Some(&shade));
}

/// A chain of capsules through `(point_in_world, height_m)` with a half-width.
fn draw_chain(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    pts: &[(Vec2, f64)],
    half_width_m: f64,
    bgr: [u8; 3],
) {
    let mut img: Vec<(f64, f64, f64)> = Vec::with_capacity(pts.len());
    for (p, h) in pts {
        let c = cam.to_camera([p.x, p.y, *h]);
        if c[2] <= 1e-6 {
            return;
        }
        let Some((u, v)) = cam.project([p.x, p.y, *h]) else {
            return;
        };
        img.push((u, v, half_width_m * cam.fx / c[2]));
    }
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (u, v, r) in &img {
        b = (
            b.0.min(u - r),
            b.1.min(v - r),
            b.2.max(u + r),
            b.3.max(v + r),
        );
    }
    let Some((x0, y0, x1, y1)) = canvas.clip_box(b.0 - 2.0, b.1 - 2.0, b.2 + 2.0, b.3 + 2.0) else {
        return;
    };
    let color = bgr_f(bgr);
    for v in y0..=y1 {
        for u in x0..=x1 {
            let (pu, pv) = (u as f64, v as f64);
            let mut best = f64::MAX;
            for s in img.windows(2) {
                let (a, bb) = (s[0], s[1]);
                let (dx, dy) = (bb.0 - a.0, bb.1 - a.1);
                let l2 = dx * dx + dy * dy;
                let t = if l2 > 0.0 {
                    (((pu - a.0) * dx + (pv - a.1) * dy) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (qx, qy) = (a.0 + t * dx, a.1 + t * dy);
                let r = a.2 + t * (bb.2 - a.2);
                best = best.min((pu - qx).hypot(pv - qy) - r);
            }
            let cov = (0.5 - best).clamp(0.0, 1.0);
            if cov > 0.0 {
                canvas.blend(u, v, color, cov as f32);
            }
        }
    }
}

/// Sand-like floor texture, about 0.8..1.15.
fn floor_texture(x: f64, y: f64, seed: u64) -> f64 {
    let coarse = value_noise(x * 12.0, y * 12.0, seed);
    let fine = value_noise(x * 90.0, y * 90.0, seed ^ 0xABCD);
    let grain = hash2((x * 2000.0) as i64, (y * 2000.0) as i64, seed ^ 0x77);
    0.86 + 0.12 * coarse + 0.08 * fine + 0.06 * grain
}

fn hash2(x: i64, y: i64, seed: u64) -> f64 {
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in 0..1.
fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let a = hash2(xi, yi, seed);
    let b = hash2(xi + 1, yi, seed);
    let c = hash2(xi, yi + 1, seed);
    let d = hash2(xi + 1, yi + 1, seed);
    (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;

    fn quiet(mut c: CameraConfig) -> CameraConfig {
        c.noise_sigma = 0.0;
        c
    }

    fn scene(markers: bool, c: &CameraConfig) -> RenderScene {
        let mut s =
            RenderScene::from_parts(&TankConfig::default(), &VisionConfig::default(), c).unwrap();
        if !markers {
            s.markers.clear();
        }
        s
    }

    /// Coverage-weighted centroid of where two renders differ, in a window.
    fn diff_centroid(a: &[u8], b: &[u8], w: usize, around: (f64, f64), half: usize) -> (f64, f64) {
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        let x0 = (around.0 as usize).saturating_sub(half);
        let y0 = (around.1 as usize).saturating_sub(half);
        for y in y0..y0 + 2 * half {
            for x in x0..x0 + 2 * half {
                let i = (y * w + x) * 3;
                let d: f64 = (0..3)
                    .map(|c| (a[i + c] as f64 - b[i + c] as f64).abs())
                    .sum();
                sw += d;
                sx += d * x as f64;
                sy += d * y as f64;
            }
        }
        (sx / sw, sy / sw)
    }

    #[test]
    fn markers_render_within_half_a_pixel_of_their_projection() {
        for (w, h, f, tilt) in [
            (640, 480, 520.0, 0.0),
            (1280, 720, 1000.0, 20.0),
            (1280, 720, 1000.0, 35.0),
        ] {
            let c = quiet(CameraConfig {
                width_px: w,
                height_px: h,
                fx_px: f,
                fy_px: f,
                tilt_deg: tilt,
                ..CameraConfig::default()
            });
            let with = Renderer::new(&c, scene(true, &c)).unwrap();
            let without = Renderer::new(&c, scene(false, &c)).unwrap();
            let snap = SceneSnapshot::default();
            let mut a = vec![0; (w * h * 3) as usize];
            let mut b = a.clone();
            with.render_into(&snap, &mut a);
            without.render_into(&snap, &mut b);
            for m in &with.scene().markers {
                let p = with
                    .project([m.center_in_world.x, m.center_in_world.y, 0.0])
                    .unwrap();
                let got = diff_centroid(&a, &b, w as usize, p, 30);
                let err = (got.0 - p.0).hypot(got.1 - p.1);
                assert!(
                    err < 0.5,
                    "{w}x{h} tilt {tilt}: marker at {p:?} rendered at {got:?} ({err:.3} px)"
                );
            }
        }
    }

    #[test]
    fn conic_centre_is_the_projection_at_nadir() {
        let c = quiet(CameraConfig::default());
        let r = Renderer::new(&c, scene(true, &c)).unwrap();
        let p = r.project([0.1, 0.05, 0.0]).unwrap();
        let q = r
            .disc_centroid_px(Vec2::new(0.1, 0.05), 0.015, 0.0)
            .unwrap();
        assert!(
            (p.0 - q.0).abs() < 0.05 && (p.1 - q.1).abs() < 0.05,
            "{p:?} {q:?}"
        );
        // World +Y is image up, +X is image right.
        let up = r.project([0.0, 0.1, 0.0]).unwrap();
        let right = r.project([0.1, 0.0, 0.0]).unwrap();
        let o = r.project([0.0, 0.0, 0.0]).unwrap();
        assert!(up.1 < o.1 && right.0 > o.0);
    }

    #[test]
    fn robot_and_goal_change_the_frame_and_noise_is_seeded() {
        let c = CameraConfig::default();
        let mut r1 = Renderer::new(&c, scene(true, &c)).unwrap();
        let mut r2 = Renderer::new(&c, scene(true, &c)).unwrap();
        let snap = SceneSnapshot {
            robot_in_world: Pose2::new(0.1, 0.0, 0.3),
            hub_radius_m: 0.04,
            goal_in_world: Some(Vec2::new(-0.2, 0.1)),
            ..Default::default()
        };
        let a = r1.render(&snap).unwrap();
        let b = r2.render(&snap).unwrap();
        assert_eq!(a.data_bytes().unwrap(), b.data_bytes().unwrap());
        let empty = r1.render(&SceneSnapshot::default()).unwrap();
        assert_ne!(a.data_bytes().unwrap(), empty.data_bytes().unwrap());
        assert_eq!(a.typ(), CV_8UC3);
    }
}
