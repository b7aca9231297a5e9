//! Accuracy of the vision pipeline on rendered frames with known ground truth, at
//! 640x480 and 1280x720, several tilts and noise levels: centroid error (px), world
//! position error (mm), theta error (deg); clutter; occluded and departed dots.

use crate::vision_common::*;
use brittlestar::geometry::{Pose2, Vec2};
use brittlestar::sim::scene::Occluder;
use brittlestar::vision::capture::Frame;
use brittlestar::vision::pose::Quality;
use brittlestar::vision::VisionPipeline;

#[derive(Debug, Default)]
struct Stats {
    centroid_px: Vec<f64>,
    world: WorldErrors,
    calib_mm: Vec<f64>,
    frames: usize,
    robot_detected: usize,
}

fn run(w: u32, h: u32, tilt: f64, noise: f64, frames: usize, clutter: bool) -> Stats {
    let cam = camera(w, h, tilt, noise);
    let cfg = config_for(&cam);
    let mut r = renderer(&cfg, clutter);
    let mut pipe = VisionPipeline::new(&cfg.vision);
    let mut s = Stats::default();
    for (i, (pose, goal)) in poses(frames).into_iter().enumerate() {
        let snap = snapshot(i as f64 / 30.0, pose, Some(goal));
        let img = r.render(&snap).expect("render");
        let out = pipe.process(&Frame::new(img, i as u64, snap.t_s));
        assert!(out.frame_error.is_none());
        s.frames += 1;
        for (class, (tx, ty)) in truth(&r, &cfg.vision, &snap) {
            let dets = out.detections.get(&class);
            let best = dets
                .iter()
                .map(|d| (d.x_px - tx).hypot(d.y_px - ty))
                .fold(f64::INFINITY, f64::min);
            assert!(best < 2.0, "{w}x{h} tilt {tilt} noise {noise} frame {i}: {class} at ({tx:.2}, {ty:.2}) not found: {dets:?}");
            s.centroid_px.push(best);
        }
        if let Some(e) = out.world_from_image_error_mm {
            s.calib_mm.push(e);
        }
        if s.world.add(&out, pose, goal) {
            s.robot_detected += 1;
        }
    }
    eprintln!(
        "{w}x{h} tilt {tilt:>4} noise {noise}: centroid mean {:.3} max {:.3} px | robot mean {:.2} max {:.2} mm | theta mean {:.2} max {:.2} deg | goal mean {:.2} mm | calib {:.2} mm | robot detected {}/{}",
        mean(&s.centroid_px),
        max(&s.centroid_px),
        mean(&s.world.robot_mm),
        max(&s.world.robot_mm),
        mean(&s.world.theta_deg),
        max(&s.world.theta_deg),
        mean(&s.world.goal_mm),
        mean(&s.calib_mm),
        s.robot_detected,
        s.frames
    );
    s
}

#[test]
fn done_when_1280x720_noise_free_lens_is_sub_pixel_and_millimetre() {
    for tilt in [0.0, 15.0, 30.0] {
        for noise in [0.0, 2.0] {
            let s = run(1280, 720, tilt, noise, 12, true);
            assert_eq!(s.robot_detected, s.frames, "robot always detected");
            assert!(
                mean(&s.centroid_px) <= 0.15,
                "tilt {tilt} noise {noise}: mean centroid {:.3} px",
                mean(&s.centroid_px)
            );
            assert!(
                max(&s.world.robot_mm) <= 2.0,
                "tilt {tilt} noise {noise}: robot error {:.2} mm",
                max(&s.world.robot_mm)
            );
            assert!(
                max(&s.world.goal_mm) <= 2.0,
                "tilt {tilt} noise {noise}: goal error {:.2} mm",
                max(&s.world.goal_mm)
            );
            assert!(
                max(&s.world.theta_deg) <= 1.5,
                "tilt {tilt} noise {noise}: theta error {:.2} deg",
                max(&s.world.theta_deg)
            );
            assert!(
                mean(&s.calib_mm) <= 1.0,
                "calibration error {:.2} mm",
                mean(&s.calib_mm)
            );
        }
    }
}

#[test]
fn works_at_640x480_and_with_heavy_noise() {
    for tilt in [0.0, 20.0] {
        let s = run(640, 480, tilt, 2.0, 10, true);
        assert_eq!(s.robot_detected, s.frames);
        assert!(
            mean(&s.centroid_px) <= 0.25,
            "640x480 tilt {tilt}: {:.3} px",
            mean(&s.centroid_px)
        );
        assert!(
            max(&s.world.robot_mm) <= 4.0,
            "640x480 tilt {tilt}: {:.2} mm",
            max(&s.world.robot_mm)
        );
        assert!(
            max(&s.world.theta_deg) <= 4.0,
            "640x480 tilt {tilt}: {:.2} deg",
            max(&s.world.theta_deg)
        );
    }
    let s = run(1280, 720, 10.0, 8.0, 8, true);
    assert_eq!(s.robot_detected, s.frames);
    assert!(
        mean(&s.centroid_px) <= 0.3,
        "noise 8: {:.3} px",
        mean(&s.centroid_px)
    );
    assert!(
        max(&s.world.robot_mm) <= 3.0,
        "noise 8: {:.2} mm",
        max(&s.world.robot_mm)
    );
}

#[test]
fn clutter_of_other_colours_gives_no_detections() {
    let cam = camera(1280, 720, 10.0, 2.0);
    let mut cfg = config_for(&cam);
    // No markers, no robot, no goal: only clutter on the floor.
    cfg.vision
        .calibration
        .markers
        .iter_mut()
        .for_each(|m| m.radius_m = 0.0001);
    let mut r = renderer(&cfg, true);
    let mut pipe = VisionPipeline::new(&cfg.vision);
    // The robot is far outside the view.
    let snap = snapshot(0.0, Pose2::new(5.0, 5.0, 0.0), None);
    for i in 0..3 {
        let out = pipe.process(&Frame::new(r.render(&snap).unwrap(), i, i as f64));
        assert_eq!(out.detections.total(), 0, "{:?}", out.detections);
        assert_eq!(out.robot.quality, Quality::Lost);
        assert!(out.world_from_image_error_mm.is_none());
    }
}

#[test]
fn occluded_dot_is_predicted_then_lost_and_a_departed_robot_is_lost() {
    let cam = camera(1280, 720, 0.0, 2.0);
    let cfg = config_for(&cam);
    let mut r = renderer(&cfg, false);
    let mut pipe = VisionPipeline::new(&cfg.vision);
    let dt = 1.0 / 30.0;
    let mut t = 0.0;
    let mut seq = 0;
    let mut step = |r: &mut brittlestar::sim::Renderer,
                    pipe: &mut VisionPipeline,
                    snap: brittlestar::sim::scene::SceneSnapshot| {
        let out = pipe.process(&Frame::new(r.render(&snap).unwrap(), seq, snap.t_s));
        seq += 1;
        out
    };
    // Moving at 1 cm/s along +X.
    for _ in 0..5 {
        let pose = Pose2::new(0.01 * t, 0.0, 0.2);
        let out = step(&mut r, &mut pipe, snapshot(t, pose, None));
        assert_eq!(out.robot.quality, Quality::Detected);
        t += dt;
    }
    // A hand over the leg-0 dot.
    let pose = Pose2::new(0.01 * t, 0.0, 0.2);
    let mut snap = snapshot(t, pose, None);
    snap.occluders.push(Occluder::Disc {
        center_in_world: pose.transform(Vec2::new(0.0, 0.025)),
        radius_m: 0.012,
        height_m: 0.1,
    });
    let out = step(&mut r, &mut pipe, snap.clone());
    assert_eq!(out.robot.quality, Quality::Predicted, "{:?}", out.robot);
    assert!(out.robot.robot_in_world.position.distance(pose.position) < 0.002);
    assert!(out.detections.get("dot_leg0").is_empty());
    // Still hidden well past the prediction horizon: lost.
    snap.t_s = t + 1.0;
    let out = step(&mut r, &mut pipe, snap);
    assert_eq!(out.robot.quality, Quality::Lost);
    // Back in view: detected again.
    let out = step(&mut r, &mut pipe, snapshot(t + 1.1, pose, None));
    assert_eq!(out.robot.quality, Quality::Detected);
    // The robot leaves the frame (far outside the view): lost after the horizon,
    // and the floor calibration still holds.
    let gone = Pose2::new(3.0, 3.0, 0.0);
    let out = step(&mut r, &mut pipe, snapshot(t + 1.2, gone, None));
    assert_eq!(out.robot.quality, Quality::Predicted);
    let out = step(&mut r, &mut pipe, snapshot(t + 2.0, gone, None));
    assert_eq!(out.robot.quality, Quality::Lost);
    assert!(out.world_from_image_error_mm.is_some());
}

#[test]
fn a_hidden_floor_marker_keeps_a_calibration_and_too_many_hidden_name_them() {
    let cam = camera(1280, 720, 0.0, 2.0);
    let cfg = config_for(&cam);
    let mut r = renderer(&cfg, false);
    let mut pipe = VisionPipeline::new(&cfg.vision);
    let hide = |names: &[&str]| -> Vec<Occluder> {
        cfg.vision
            .calibration
            .markers
            .iter()
            .filter(|m| names.contains(&m.name.as_str()))
            .map(|m| Occluder::Disc {
                center_in_world: Vec2::new(m.x_m, m.y_m),
                radius_m: 0.03,
                height_m: 0.05,
            })
            .collect()
    };
    let mut snap = snapshot(0.0, Pose2::new(0.0, 0.0, 0.0), None);
    snap.occluders = hide(&["north_west", "south"]);
    let out = pipe.process(&Frame::new(r.render(&snap).unwrap(), 0, 0.0));
    assert!(
        matches!(
            out.calibration,
            brittlestar::vision::CalibrationStatus::Fresh { .. }
        ),
        "{:?}",
        out.calibration
    );
    assert_eq!(pipe.calibration().unwrap().markers_used().len(), 4);
    pipe.recalibrate();
    snap.occluders = hide(&["north_west", "south", "north", "south_east"]);
    let out = pipe.process(&Frame::new(r.render(&snap).unwrap(), 1, 0.1));
    match &out.calibration {
        brittlestar::vision::CalibrationStatus::Missing { reason } => {
            assert!(
                reason.contains("north_east") && reason.contains("missing"),
                "{reason}"
            );
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    // Without a calibration the robot is not measured (only briefly predicted).
    assert_ne!(out.robot.quality, Quality::Detected);
}

#[test]
fn dot_height_correction_matters_under_tilt() {
    // Dots 2 cm above the floor, camera tilted 30 deg: mapping them as floor points
    // is off by millimetres; with the intrinsics the pipeline corrects it.
    let cam = camera(1280, 720, 30.0, 0.0);
    let cfg = config_for(&cam);
    let mut no_k = cfg.vision.clone();
    no_k.intrinsics = None;
    let mut r = renderer(&cfg, false);
    let mut with = VisionPipeline::new(&cfg.vision);
    let mut without = VisionPipeline::new(&no_k);
    let pose = Pose2::new(0.15, 0.1, 0.4);
    let img = r.render(&snapshot(0.0, pose, None)).unwrap();
    let a = with.process(&Frame::new(img.clone(), 0, 0.0));
    let b = without.process(&Frame::new(img, 0, 0.0));
    let ea = a.robot.robot_in_world.position.distance(pose.position) * 1000.0;
    let eb = b.robot.robot_in_world.position.distance(pose.position) * 1000.0;
    assert!(ea < 0.5, "corrected {ea:.2} mm");
    assert!(eb > 3.0, "uncorrected {eb:.2} mm");
}
