//! Shared by the vision tests and the tracker benchmark: rendered scenes with known
//! ground truth (robot pose, goal, marker and dot centroids), and clutter.
#![allow(dead_code)]

use brittlestar::config::{Config, TankConfig};
use brittlestar::geometry::{Pose2, Vec2};
use brittlestar::sim::scene::{LimbShape, SceneSnapshot, LIMBS};
use brittlestar::sim::{CameraConfig, Clutter, PaintedDisc, RenderScene, Renderer};
use brittlestar::vision::config::{ColorClassConfig, FloorTagConfig, VisionConfig};
use opencv::core::{self, Mat, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

/// Six 5 cm floor tags where the coloured floor markers would be, at assorted
/// rotations: the tag layout of the vision tests and the tracker benchmark.
pub fn six_floor_tags() -> Vec<FloorTagConfig> {
    [
        (3, -0.40, 0.21, 0.0),
        (7, 0.40, 0.21, 90.0),
        (11, 0.40, -0.21, 30.0),
        (19, -0.40, -0.21, -45.0),
        (23, 0.0, 0.255, 180.0),
        (42, 0.0, -0.255, 10.0),
    ]
    .into_iter()
    .map(|(id, x_m, y_m, rotation_deg)| FloorTagConfig {
        id,
        x_m,
        y_m,
        size_m: 0.05,
        rotation_deg,
    })
    .collect()
}

/// A camera variant for a test.
pub fn camera(w: u32, h: u32, tilt_deg: f64, noise: f64) -> CameraConfig {
    let f = 1000.0 * w as f64 / 1280.0;
    CameraConfig {
        width_px: w,
        height_px: h,
        fx_px: f,
        fy_px: f,
        tilt_deg,
        noise_sigma: noise,
        ..CameraConfig::default()
    }
}

/// The vision config matching a camera: intrinsics from it, areas scaled.
pub fn vision_for(cam: &CameraConfig) -> VisionConfig {
    let mut v = VisionConfig {
        intrinsics: Some(brittlestar::vision::config::IntrinsicsConfig {
            k1: cam.lens.k1,
            k2: cam.lens.k2,
            p1: cam.lens.p1,
            p2: cam.lens.p2,
            k3: cam.lens.k3,
            ..brittlestar::vision::config::IntrinsicsConfig::pinhole(
                cam.fx_px,
                cam.fy_px,
                cam.cx(),
                cam.cy(),
            )
        }),
        ..VisionConfig::default()
    };
    if cam.width_px < 1000 {
        v.tracker.grid_step_px = 3;
    }
    v
}

/// A config (defaults) with this camera.
pub fn config_for(cam: &CameraConfig) -> Config {
    let mut c = Config::parse(std::path::Path::new("<test>"), "").expect("defaults parse");
    c.vision = vision_for(cam);
    c.camera = cam.clone();
    c
}

/// Clutter in colours no class takes (pale, dark, grey, lime) and class colours in
/// shapes no marker has (thin strips).
pub fn clutter() -> Vec<Clutter> {
    let disc = |x: f64, y: f64, r: f64, bgr: [u8; 3]| {
        Clutter::Disc(PaintedDisc {
            center_in_world: Vec2::new(x, y),
            radius_m: r,
            height_m: 0.0,
            bgr,
        })
    };
    let strip = |a: (f64, f64), b: (f64, f64), bgr: [u8; 3]| Clutter::Strip {
        from_in_world: Vec2::new(a.0, a.1),
        to_in_world: Vec2::new(b.0, b.1),
        half_width_m: 0.002,
        bgr,
    };
    vec![
        disc(-0.30, 0.05, 0.02, [200, 190, 235]),   // pale pink
        disc(0.30, 0.12, 0.025, [40, 200, 140]),    // lime (hue ~41)
        disc(-0.15, -0.18, 0.02, [20, 30, 45]),     // dark brown
        disc(0.22, -0.15, 0.03, [235, 235, 235]),   // white
        disc(-0.35, -0.05, 0.015, [120, 120, 120]), // grey
        disc(0.33, -0.02, 0.018, [150, 130, 110]),  // slate blue, low saturation
        strip((-0.25, 0.15), (-0.05, 0.17), [40, 40, 210]), // red tape
        strip((0.10, -0.20), (0.25, -0.22), [200, 60, 30]), // blue tape
        strip((0.05, 0.18), (0.15, 0.05), [20, 215, 215]), // yellow rod
    ]
}

pub fn renderer(cfg: &Config, with_clutter: bool) -> Renderer {
    let mut scene =
        RenderScene::from_parts(&TankConfig::default(), &cfg.vision, &cfg.camera).expect("scene");
    if with_clutter {
        scene.clutter = clutter();
    }
    Renderer::new(&cfg.camera, scene).expect("renderer")
}

/// A robot with five gently bent limbs.
pub fn snapshot(t_s: f64, pose: Pose2, goal: Option<Vec2>) -> SceneSnapshot {
    let limbs = (0..LIMBS)
        .map(|i| {
            let a = (90.0 + 72.0 * i as f64).to_radians();
            let bend = 0.15 * ((i as f64) * 1.3 + t_s).sin();
            let pts: Vec<Vec2> = (0..6)
                .map(|k| {
                    let s = 0.04 + 0.1 * k as f64 / 5.0;
                    Vec2::from_angle(a + bend * k as f64 / 5.0) * s
                })
                .collect();
            LimbShape {
                height_m: (0..6).map(|k| 0.006 + 0.002 * k as f64).collect(),
                centerline_in_body: pts,
                half_width_m: 0.009,
            }
        })
        .collect();
    SceneSnapshot {
        t_s,
        robot_in_world: pose,
        hub_radius_m: 0.04,
        limbs,
        goal_in_world: goal,
        occluders: Vec::new(),
    }
}

/// Ground-truth centroids per class name for a snapshot.
pub fn truth(r: &Renderer, v: &VisionConfig, snap: &SceneSnapshot) -> Vec<(String, (f64, f64))> {
    let mut out = Vec::new();
    for m in &v.calibration.markers {
        if let Some(p) = r.disc_centroid_px(Vec2::new(m.x_m, m.y_m), m.radius_m, 0.0) {
            out.push((m.class.clone(), p));
        }
    }
    let rc = &v.robot;
    for (class, off) in [
        (&rc.center_class, rc.center_offset_m),
        (&rc.leg0_class, rc.leg0_offset_m),
    ] {
        let c = snap.robot_in_world.transform(Vec2::new(off[0], off[1]));
        if let Some(p) = r.disc_centroid_px(c, rc.dot_radius_m, rc.dot_height_m) {
            out.push((class.clone(), p));
        }
    }
    if let Some(g) = snap.goal_in_world {
        if let Some(p) = r.sphere_centroid_px([g.x, g.y, v.goal.height_m], v.goal.radius_m) {
            out.push((v.goal.class.clone(), p));
        }
    }
    out
}

/// A fixed, varied set of robot poses and goals inside the tank.
pub fn poses(n: usize) -> Vec<(Pose2, Vec2)> {
    (0..n)
        .map(|i| {
            let k = i as f64;
            let pose = Pose2::new(
                -0.2 + 0.4 * ((k * 0.37) % 1.0),
                -0.1 + 0.2 * ((k * 0.61) % 1.0),
                (k * 47.0).to_radians(),
            );
            let mut goal = Vec2::new(0.25 * (k * 0.9).cos(), 0.12 * (k * 1.7).sin());
            if goal.distance(pose.position) < 0.17 {
                // Keep the ball clear of the limbs.
                goal = Vec2::new(if pose.position.x > 0.0 { -0.32 } else { 0.32 }, goal.y);
            }
            (pose, goal)
        })
        .collect()
}

/// The OpenCV pipeline a lab would write (cvtColor to HSV, inRange per class, then
/// findContours + moments, or with `components` connectedComponentsWithStats), with
/// the same area limits and expected counts as the tracker: per class, centroids.
pub fn opencv_track(
    img: &Mat,
    classes: &[ColorClassConfig],
    hsv: &mut Mat,
    mask: &mut Mat,
    tmp: &mut Mat,
    components: bool,
) -> Vec<Vec<(f64, f64)>> {
    imgproc::cvt_color(img, hsv, imgproc::COLOR_BGR2HSV, 0).unwrap();
    let mut out = Vec::with_capacity(classes.len());
    for c in classes {
        let lo = |h: u8| Scalar::new(h as f64, c.sat_min as f64, c.val_min as f64, 0.0);
        let hi = |h: u8| Scalar::new(h as f64, c.sat_max as f64, c.val_max as f64, 0.0);
        if c.hue_min <= c.hue_max {
            core::in_range(hsv, &lo(c.hue_min), &hi(c.hue_max), mask).unwrap();
        } else {
            core::in_range(hsv, &lo(c.hue_min), &hi(179), mask).unwrap();
            core::in_range(hsv, &lo(0), &hi(c.hue_max), tmp).unwrap();
            let m2 = mask.clone();
            core::bitwise_or(&m2, tmp, mask, &core::no_array()).unwrap();
        }
        let mut blobs = Vec::new();
        if components {
            let (mut labels, mut stats, mut cents) =
                (Mat::default(), Mat::default(), Mat::default());
            let n = imgproc::connected_components_with_stats(
                mask,
                &mut labels,
                &mut stats,
                &mut cents,
                8,
                core::CV_32S,
            )
            .unwrap();
            for i in 1..n {
                let area = *stats.at_2d::<i32>(i, imgproc::CC_STAT_AREA).unwrap() as f64;
                blobs.push((
                    area,
                    *cents.at_2d::<f64>(i, 0).unwrap(),
                    *cents.at_2d::<f64>(i, 1).unwrap(),
                ));
            }
        } else {
            let mut contours = core::Vector::<core::Vector<core::Point>>::new();
            imgproc::find_contours(
                mask,
                &mut contours,
                imgproc::RETR_EXTERNAL,
                imgproc::CHAIN_APPROX_NONE,
                core::Point::new(0, 0),
            )
            .unwrap();
            for cnt in contours.iter() {
                let m = imgproc::moments(&cnt, false).unwrap();
                if m.m00 > 0.0 {
                    blobs.push((m.m00, m.m10 / m.m00, m.m01 / m.m00));
                }
            }
        }
        blobs.retain(|b| b.0 >= c.min_area_px as f64 && b.0 <= c.max_area_px as f64);
        blobs.sort_by(|a, b| b.0.total_cmp(&a.0));
        if c.expected_count > 0 {
            blobs.truncate(c.expected_count);
        }
        out.push(blobs.into_iter().map(|(_, x, y)| (x, y)).collect());
    }
    out
}

/// How well per-class centroids match the truth: every truth within 3 px of a
/// found blob of its class is an error sample, the others are missed; every blob
/// within 3 px of no truth of its class is a false detection.
#[derive(Debug, Default, Clone)]
pub struct Score {
    pub errors_px: Vec<f64>,
    pub missed: usize,
    pub false_detections: usize,
}

impl Score {
    pub fn add(
        &mut self,
        found: &[Vec<(f64, f64)>],
        truth: &[(String, (f64, f64))],
        v: &VisionConfig,
    ) {
        for (class, (tx, ty)) in truth {
            let Some(k) = v.class_index(class) else {
                continue;
            };
            let best = found[k]
                .iter()
                .map(|(x, y)| (x - tx).hypot(y - ty))
                .fold(f64::INFINITY, f64::min);
            if best < 3.0 {
                self.errors_px.push(best);
            } else {
                self.missed += 1;
            }
        }
        for (k, blobs) in found.iter().enumerate() {
            let name = &v.classes[k].name;
            for (x, y) in blobs {
                let near = truth
                    .iter()
                    .any(|(c, (tx, ty))| c == name && (x - tx).hypot(y - ty) < 3.0);
                if !near {
                    self.false_detections += 1;
                }
            }
        }
    }

    pub fn mean_px(&self) -> f64 {
        self.errors_px.iter().sum::<f64>() / self.errors_px.len().max(1) as f64
    }
}

/// The tracker's detections as per-class centroids (the [`opencv_track`] shape).
pub fn centroids(d: &brittlestar::vision::tracker::Detections) -> Vec<Vec<(f64, f64)>> {
    d.classes
        .iter()
        .map(|c| c.blobs.iter().map(|b| (b.x_px, b.y_px)).collect())
        .collect()
}

/// The benchmark's frames: a slowly moving robot and a floating goal, as a real
/// run would give.
pub fn bench_scenes(frames: usize) -> Vec<SceneSnapshot> {
    (0..frames)
        .map(|i| {
            let t = i as f64 / 30.0;
            let pose = Pose2::new(-0.1 + 0.003 * i as f64, 0.02, 0.3 + 0.01 * i as f64);
            snapshot(t, pose, Some(Vec2::new(0.2, -0.05 + 0.002 * i as f64)))
        })
        .collect()
}

/// Mean of samples (0 for none).
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Largest sample (0 for none).
pub fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

/// World errors of the pipeline's robot and goal against the truth, over frames.
#[derive(Debug, Default)]
pub struct WorldErrors {
    pub robot_mm: Vec<f64>,
    pub theta_deg: Vec<f64>,
    pub goal_mm: Vec<f64>,
}

impl WorldErrors {
    /// Adds one frame's output: the robot and the goal where they were detected.
    /// Returns whether the robot was.
    pub fn add(
        &mut self,
        out: &brittlestar::vision::VisionOutput,
        pose: Pose2,
        goal: Vec2,
    ) -> bool {
        use brittlestar::vision::pose::Quality;
        if out.goal.quality == Quality::Detected {
            self.goal_mm
                .push(out.goal.goal_in_world.distance(goal) * 1000.0);
        }
        if out.robot.quality != Quality::Detected {
            return false;
        }
        let p = out.robot.robot_in_world;
        self.robot_mm
            .push(p.position.distance(pose.position) * 1000.0);
        self.theta_deg
            .push(brittlestar::geometry::wrap_deg(p.theta_deg() - pose.theta_deg()).abs());
        true
    }
}
