//! Fiducial floor tags (AprilTag 36h11) instead of the coloured floor markers, on
//! rendered 1280x720 frames through the wide-angle lens (k1 = -0.25, k2 = 0.08,
//! seeded noise): the renderer's tags are decoded by OpenCV at their projected
//! corners, the floor fit from tag corners survives two of six tags hidden by
//! hands, and one tag alone is refused with the missing tags named.

use crate::vision_common::*;
use brittlestar::config::Config;
use brittlestar::geometry::{Pose2, Vec2};
use brittlestar::sim::scene::Occluder;
use brittlestar::sim::LensDistortion;
use brittlestar::vision::capture::Frame;
use brittlestar::vision::config::{FloorTagConfig, FloorTagsConfig, TagDictionary};
use brittlestar::vision::fiducials::TagDetector;
use brittlestar::vision::lens::Lens;
use brittlestar::vision::{CalibrationStatus, VisionPipeline};

/// Six 5 cm tags where the coloured markers would be, at assorted rotations.
fn tags() -> Vec<FloorTagConfig> {
    six_floor_tags()
}

/// Tags only (no coloured floor markers), the wide-angle lens and its model.
fn tag_config() -> Config {
    let mut cam = camera(1280, 720, 0.0, 2.0);
    cam.lens = LensDistortion {
        k1: -0.25,
        k2: 0.08,
        ..LensDistortion::default()
    };
    let mut cfg = config_for(&cam);
    cfg.vision.calibration.markers.clear();
    cfg.vision.floor_tags = FloorTagsConfig {
        dictionary: TagDictionary::Apriltag36h11,
        tags: tags(),
    };
    cfg.vision.validate().expect("a tags-only config is valid");
    cfg
}

/// A hand (a disc 5 cm above the floor) over a tag.
fn hand_over(t: &FloorTagConfig) -> Occluder {
    Occluder::Disc {
        center_in_world: Vec2::new(t.x_m, t.y_m) * 0.95,
        radius_m: 0.06,
        height_m: 0.05,
    }
}

#[test]
fn rendered_tags_are_decoded_at_their_projected_corners() {
    let cfg = tag_config();
    let mut r = renderer(&cfg, true);
    let snap = snapshot(0.0, Pose2::new(0.0, 0.0, 0.4), Some(Vec2::new(0.2, 0.0)));
    let img = r.render(&snap).expect("render");
    let found = TagDetector::new(TagDictionary::Apriltag36h11)
        .expect("detector")
        .detect(&img)
        .expect("detect");
    let ids: Vec<u32> = found.iter().map(|t| t.id).collect();
    assert_eq!(ids, vec![3, 7, 11, 19, 23, 42], "every tag, no others");
    let mut worst = 0.0f64;
    for t in &found {
        let cfg_tag = tags().into_iter().find(|c| c.id == t.id).expect("known id");
        for (w, p) in cfg_tag.corners_in_world().iter().zip(&t.corners_px) {
            let (u, v) = r.project([w.0, w.1, 0.0]).expect("corner in view");
            worst = worst.max((p.x - u).hypot(p.y - v));
        }
    }
    eprintln!("tags: corner error max {worst:.3} px over 6 tags");
    assert!(worst < 0.5, "corner error {worst:.3} px");
}

/// The fit's world error over the floor: a grid of floor points, through the
/// lens to their pixels, back through the undistortion and the fit.
fn floor_error_mm(cfg: &Config, pipe: &VisionPipeline, r: &brittlestar::sim::Renderer) -> f64 {
    let cal = pipe.calibration().expect("calibrated");
    let lens = Lens::new(cfg.vision.intrinsics.expect("intrinsics")).expect("lens");
    let mut worst = 0.0f64;
    for i in 0..=10 {
        for j in 0..=6 {
            let w = Vec2::new(-0.45 + 0.09 * i as f64, -0.27 + 0.09 * j as f64);
            let (u, v) = r.project([w.x, w.y, 0.0]).expect("in view");
            let ideal = lens.undistort_px(&[Vec2::new(u, v)]).expect("undistort")[0];
            let back = cal.world_from_pixel(ideal).expect("maps");
            worst = worst.max(back.distance(w) * 1000.0);
        }
    }
    worst
}

#[test]
fn target_two_of_six_tags_hidden_still_calibrates_within_two_millimetres() {
    let cfg = tag_config();
    let mut r = renderer(&cfg, false);
    let hidden = [tags()[0].clone(), tags()[4].clone()];
    let mut world = WorldErrors::default();
    let (mut residual, mut floor) = (Vec::new(), Vec::new());
    for i in 0..10 {
        let k = i as f64;
        let pose = Pose2::new(
            -0.2 + 0.4 * ((k * 0.37) % 1.0),
            -0.05 + 0.1 * ((k * 0.61) % 1.0),
            (k * 47.0).to_radians(),
        );
        let goal = Vec2::new(if pose.position.x > 0.0 { -0.25 } else { 0.25 }, 0.0);
        let mut snap = snapshot(k / 30.0, pose, Some(goal));
        snap.occluders = hidden.iter().map(hand_over).collect();
        let mut pipe = VisionPipeline::new(&cfg.vision);
        let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, snap.t_s));
        let CalibrationStatus::Fresh { error_mm } = out.calibration else {
            panic!("frame {i}: {:?}", out.calibration);
        };
        residual.push(error_mm);
        let used = pipe
            .calibration()
            .expect("calibrated")
            .markers_used()
            .join(",");
        for id in [3, 23] {
            assert!(
                !used.contains(&format!("tag {id} ")),
                "hidden tag {id} used: {used}"
            );
        }
        for id in [7, 11, 19, 42] {
            assert!(
                used.contains(&format!("tag {id} c0")),
                "tag {id} not used: {used}"
            );
        }
        floor.push(floor_error_mm(&cfg, &pipe, &r));
        assert!(world.add(&out, pose, goal), "frame {i}: robot not detected");
    }
    eprintln!(
        "tags, 2 of 6 hidden, k1 -0.25, 10 frames: residual max {:.3} mm | floor grid error max {:.3} mm | robot mean {:.3} max {:.3} mm | goal max {:.3} mm | theta max {:.3} deg",
        max(&residual),
        max(&floor),
        mean(&world.robot_mm),
        max(&world.robot_mm),
        max(&world.goal_mm),
        max(&world.theta_deg)
    );
    assert!(max(&residual) <= 2.0, "residual {residual:?}");
    assert!(
        residual.iter().all(|&e| e > 0.0),
        "16 corners over-determine the fit: a real residual, not 0.00"
    );
    assert!(max(&floor) <= 2.0, "floor error {floor:?}");
    assert!(max(&world.robot_mm) <= 2.0, "robot {:?}", world.robot_mm);
    assert!(max(&world.goal_mm) <= 2.0, "goal {:?}", world.goal_mm);
}

#[test]
fn one_tag_alone_is_refused_and_the_hidden_tags_are_named() {
    let cfg = tag_config();
    let mut r = renderer(&cfg, false);
    let mut snap = snapshot(0.0, Pose2::new(0.0, 0.0, 0.0), None);
    snap.occluders = tags()[1..].iter().map(hand_over).collect();
    let mut pipe = VisionPipeline::new(&cfg.vision);
    let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, 0.0));
    let CalibrationStatus::Missing { reason } = out.calibration else {
        panic!("one tag accepted: {:?}", out.calibration);
    };
    assert!(
        reason.contains("tag 3") && reason.contains("tag 42") && reason.contains("one tag alone"),
        "{reason}"
    );
}
