//! The lens model on rendered frames through a wide-angle lens (1280x720,
//! k1 = -0.25, k2 = 0.08, 40 robot poses spread over the floor): world error with
//! the lens model in `[vision.intrinsics]`, without it, and the calibration's
//! honesty about a fit it cannot verify.

use crate::vision_common::*;
use brittlestar::geometry::{Pose2, Vec2};
use brittlestar::sim::LensDistortion;
use brittlestar::vision::capture::Frame;
use brittlestar::vision::pose::Quality;
use brittlestar::vision::{CalibrationStatus, VisionPipeline};

fn wide_angle() -> brittlestar::sim::CameraConfig {
    let mut cam = camera(1280, 720, 0.0, 2.0);
    cam.lens = LensDistortion {
        k1: -0.25,
        k2: 0.08,
        ..LensDistortion::default()
    };
    cam
}

/// 40 poses on a grid over the floor: the robot's centre within 0.30 m x 0.10 m of
/// the middle, as far out as its limbs (0.15 m) can go without covering a floor
/// marker; goals away from it.
fn floor_poses() -> Vec<(Pose2, Vec2)> {
    (0..40)
        .map(|i| {
            let (ix, iy) = (i % 8, i / 8);
            let x = -0.30 + 0.60 * ix as f64 / 7.0;
            let y = -0.10 + 0.20 * iy as f64 / 4.0;
            let pose = Pose2::new(x, y, (i as f64 * 37.0).to_radians());
            let goal = Vec2::new(if x > 0.0 { x - 0.2 } else { x + 0.2 }, -y * 0.8);
            (pose, goal)
        })
        .collect()
}

struct Errors {
    world: WorldErrors,
    statuses: Vec<CalibrationStatus>,
}

fn run(lens_model: bool) -> Errors {
    let cam = wide_angle();
    let mut cfg = config_for(&cam);
    if !lens_model {
        let k = cfg.vision.intrinsics.as_mut().expect("intrinsics");
        (k.k1, k.k2) = (0.0, 0.0);
    }
    let mut r = renderer(&cfg, false);
    let mut e = Errors {
        world: WorldErrors::default(),
        statuses: Vec::new(),
    };
    for (i, (pose, goal)) in floor_poses().into_iter().enumerate() {
        // A fresh pipeline per pose: each frame is calibrated on its own, as the
        // issue's outside frames were.
        let mut pipe = VisionPipeline::new(&cfg.vision);
        let snap = snapshot(i as f64 / 30.0, pose, Some(goal));
        let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, snap.t_s));
        e.statuses.push(out.calibration.clone());
        e.world.add(&out, pose, goal);
    }
    e
}

#[test]
fn target_wide_angle_lens_with_the_lens_model_is_within_a_millimetre() {
    let e = run(true);
    eprintln!(
        "lens model on, k1 -0.25 k2 0.08, 40 poses: robot mean {:.3} max {:.3} mm | goal mean {:.3} max {:.3} mm | theta max {:.3} deg | detected {}/40",
        mean(&e.world.robot_mm),
        max(&e.world.robot_mm),
        mean(&e.world.goal_mm),
        max(&e.world.goal_mm),
        max(&e.world.theta_deg),
        e.world.robot_mm.len()
    );
    assert_eq!(e.world.robot_mm.len(), 40, "robot detected in every frame");
    assert_eq!(e.world.goal_mm.len(), 40, "goal detected in every frame");
    for s in &e.statuses {
        assert!(matches!(s, CalibrationStatus::Fresh { .. }), "{s:?}");
    }
    assert!(
        max(&e.world.robot_mm) <= 1.0,
        "robot max {:.3} mm",
        max(&e.world.robot_mm)
    );
    assert!(
        mean(&e.world.robot_mm) <= 0.5,
        "robot mean {:.3} mm",
        mean(&e.world.robot_mm)
    );
    assert!(
        max(&e.world.goal_mm) <= 1.0,
        "goal max {:.3} mm",
        max(&e.world.goal_mm)
    );
    assert!(
        max(&e.world.theta_deg) <= 0.3,
        "theta max {:.3} deg",
        max(&e.world.theta_deg)
    );
}

#[test]
fn target_without_the_lens_model_the_calibration_refuses_and_names_the_rejected_markers() {
    let e = run(false);
    let refused: Vec<&String> = e
        .statuses
        .iter()
        .filter_map(|s| match s {
            CalibrationStatus::Missing { reason } => Some(reason),
            _ => None,
        })
        .collect();
    let fresh: Vec<f64> = e
        .statuses
        .iter()
        .filter_map(|s| match s {
            CalibrationStatus::Fresh { error_mm } => Some(*error_mm),
            _ => None,
        })
        .collect();
    eprintln!(
        "lens model off: {} of 40 frames refused ({:?}); accepted fits' errors {fresh:?}; robot mean {:.2} max {:.2} mm, theta max {:.2} deg over {} frames",
        refused.len(),
        refused.first(),
        mean(&e.world.robot_mm),
        max(&e.world.robot_mm),
        max(&e.world.theta_deg),
        e.world.robot_mm.len()
    );
    // Never a 0.00 mm claim on frames whose markers the fit cannot explain.
    assert!(
        fresh.iter().all(|&f| f >= 0.005),
        "a fit claimed {fresh:?} mm"
    );
    assert_eq!(refused.len(), 40, "every frame's fit is refused");
    for r in refused {
        assert!(
            r.contains("north") && r.contains("south") && r.contains("mm"),
            "the rejected mid-side markers are named: {r}"
        );
    }
}

/// Without the lens model, what would the world error be if the fit were taken
/// anyway (a generous limit lets it through): the figure the issue reports.
#[test]
fn without_the_lens_model_the_world_error_is_large_and_reported() {
    let cam = wide_angle();
    let mut cfg = config_for(&cam);
    let k = cfg.vision.intrinsics.as_mut().expect("intrinsics");
    (k.k1, k.k2) = (0.0, 0.0);
    cfg.vision.calibration.max_error_mm = 100.0;
    let mut r = renderer(&cfg, false);
    let (mut robot, mut calib, mut unverified) = (Vec::new(), Vec::new(), Vec::new());
    for (i, (pose, goal)) in floor_poses().into_iter().enumerate() {
        let mut pipe = VisionPipeline::new(&cfg.vision);
        let snap = snapshot(i as f64 / 30.0, pose, Some(goal));
        let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, snap.t_s));
        assert!(
            pipe.calibration().is_some(),
            "pose {i}: the forced fit is taken"
        );
        match (&out.calibration_unverified, out.world_from_image_error_mm) {
            (Some(why), e) => {
                assert_eq!(e, None, "an unverified fit gives no figure");
                unverified.push(why.clone());
            }
            (None, Some(c)) => calib.push(c),
            (None, None) => panic!("pose {i}: a verified fit without a figure"),
        }
        if out.robot.quality == Quality::Detected {
            robot.push(out.robot.robot_in_world.position.distance(pose.position) * 1000.0);
        }
    }
    eprintln!(
        "lens model off (fit forced): robot mean {:.2} max {:.2} mm; {} of 40 fits unverified ({:?}); the others report {calib:?} mm",
        mean(&robot),
        max(&robot),
        unverified.len(),
        unverified.first(),
    );
    assert!(max(&robot) > 2.0, "the lens matters: {:.2} mm", max(&robot));
    // RANSAC keeps the four corner discs, which fit exactly: such a fit cannot
    // see its error, and says so instead of a small figure.
    assert!(
        calib.iter().all(|&c| c > max(&robot)),
        "a figure, when given, bounds the error: {calib:?}"
    );
    assert_eq!(calib.len() + unverified.len(), 40);
}

/// `continuous` refits once per `refit_interval_ms` of frame time and holds the
/// fit in between (issue 31, finding 12: it could only refit on every frame); 0,
/// the default, refits on every frame.
#[test]
fn continuous_calibration_refits_once_per_interval() {
    let cam = wide_angle();
    let mut cfg = config_for(&cam);
    let mut r = renderer(&cfg, false);
    let fresh_of = |cfg: &brittlestar::config::Config, r: &mut brittlestar::sim::Renderer| {
        let mut pipe = VisionPipeline::new(&cfg.vision);
        let mut fresh = Vec::new();
        for (i, (pose, goal)) in floor_poses().into_iter().enumerate() {
            let snap = snapshot(i as f64 / 30.0, pose, Some(goal));
            let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, snap.t_s));
            match out.calibration {
                CalibrationStatus::Fresh { .. } => fresh.push(i),
                CalibrationStatus::Held { .. } => {}
                other => panic!("frame {i}: {other:?}"),
            }
            assert_eq!(
                out.robot.quality,
                Quality::Detected,
                "frame {i}: the held fit still maps"
            );
        }
        fresh
    };
    assert_eq!(cfg.vision.calibration.refit_interval_ms, 0, "the default");
    assert_eq!(fresh_of(&cfg, &mut r), (0..40).collect::<Vec<_>>());
    cfg.vision.calibration.refit_interval_ms = 1000;
    assert_eq!(fresh_of(&cfg, &mut r), vec![0, 30], "40 frames at 30 fps");
}
