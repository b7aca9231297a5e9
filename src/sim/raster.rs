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
//! any other path, and it makes pixels only (`sim::source` hands them out). The
//! `[camera]` section is in [`config`], the drawing primitives in [`draw`].

mod config;
mod draw;
pub use config::{CameraConfig, CameraError, LensDistortion};
use draw::*;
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
