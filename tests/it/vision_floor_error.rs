//! Whether the floor calibration's reported error is true over the whole tank
//! floor, against the renderer's truth: rendered 1280x720 frames (noise σ 2)
//! through lenses with k1 from 0 to -0.3, calibrated with the right lens model, a
//! wrong one (k1 off by 0.05 either way) or none, from 6 or 4 floor discs or 2 to
//! 6 floor tags. Every fit that reports a figure must report at least the true
//! worst error over the tank floor (an 11 x 7 grid over its full extent, through
//! the true lens, the model's undistortion and the fit); a fit that cannot see
//! its own error (4 discs: as many points as unknowns; 2 tags; tags bunched on
//! one side) reports none and says why.

use crate::vision_common::*;
use brittlestar::config::Config;
use brittlestar::geometry::{Pose2, Rect, Vec2};
use brittlestar::sim::{LensDistortion, Renderer};
use brittlestar::vision::capture::Frame;
use brittlestar::vision::config::{
    FloorTagConfig, FloorTagsConfig, IntrinsicsConfig, TagDictionary,
};
use brittlestar::vision::lens::Lens;
use brittlestar::vision::{CalibrationStatus, VisionOutput, VisionPipeline};

/// Six 5 cm tags where the coloured markers would be (the `vision_tags` layout).
fn all_tags() -> Vec<FloorTagConfig> {
    six_floor_tags()
}

/// The floor markers of a rig: discs (by name, of the default six) or tags (by id).
#[derive(Debug, Clone, Copy)]
enum Rig {
    Discs(&'static [&'static str]),
    Tags(&'static [u32]),
}

impl Rig {
    fn label(&self) -> String {
        match self {
            Rig::Discs(d) => format!("{} discs", d.len()),
            Rig::Tags(t) => format!("tags {t:?}"),
        }
    }
}

const SIX_DISCS: Rig = Rig::Discs(&[
    "north_west",
    "north_east",
    "south_east",
    "south_west",
    "north",
    "south",
]);
const CORNER_DISCS: Rig = Rig::Discs(&["north_west", "north_east", "south_east", "south_west"]);
const RIGS: [Rig; 8] = [
    SIX_DISCS,
    CORNER_DISCS,
    Rig::Tags(&[3, 7, 11, 19, 23, 42]),
    Rig::Tags(&[7, 11, 19, 23, 42]),
    Rig::Tags(&[7, 11, 19, 42]),
    Rig::Tags(&[7, 11, 19]),
    // Bunched along the south edge.
    Rig::Tags(&[11, 19, 42]),
    Rig::Tags(&[7, 11]),
];

/// A config for the rig through a lens with `k1`: the camera, and the vision
/// config with the lens model `model_k1` (`None`: no distortion model).
fn rig_config(rig: Rig, k1: f64, model_k1: Option<f64>) -> Config {
    let mut cam = camera(1280, 720, 0.0, 2.0);
    cam.lens = LensDistortion {
        k1,
        ..LensDistortion::default()
    };
    let mut cfg = config_for(&cam);
    let k = cfg.vision.intrinsics.as_mut().expect("intrinsics");
    k.k1 = model_k1.unwrap_or(0.0);
    match rig {
        Rig::Discs(names) => cfg
            .vision
            .calibration
            .markers
            .retain(|m| names.contains(&m.name.as_str())),
        Rig::Tags(ids) => {
            cfg.vision.calibration.markers.clear();
            cfg.vision.floor_tags = FloorTagsConfig {
                dictionary: TagDictionary::Apriltag36h11,
                tags: all_tags()
                    .into_iter()
                    .filter(|t| ids.contains(&t.id))
                    .collect(),
            };
        }
    }
    cfg.vision.validate().expect("a valid rig");
    cfg
}

/// The true worst world error of the pipeline's fit over the whole tank floor:
/// an 11 x 7 grid from corner to corner, each point through the true lens to its
/// pixel, then through the model's undistortion and the fit.
fn true_floor_error_mm(
    model: IntrinsicsConfig,
    pipe: &VisionPipeline,
    r: &Renderer,
    tank: Rect,
) -> f64 {
    let cal = pipe.calibration().expect("calibrated");
    let lens = model
        .has_distortion()
        .then(|| Lens::new(model).expect("lens"));
    let mut worst = 0.0f64;
    for i in 0..=10 {
        for j in 0..=6 {
            let w = Vec2::new(
                tank.min.x + (tank.max.x - tank.min.x) * i as f64 / 10.0,
                tank.min.y + (tank.max.y - tank.min.y) * j as f64 / 6.0,
            );
            let (u, v) = r
                .project([w.x, w.y, 0.0])
                .expect("the tank floor is in view");
            let px = Vec2::new(u, v);
            let ideal = match &lens {
                Some(l) => l.undistort_px(&[px]).expect("undistort")[0],
                None => px,
            };
            let back = cal.world_from_pixel(ideal).expect("maps");
            worst = worst.max(back.distance(w) * 1000.0);
        }
    }
    worst
}

/// One calibrated frame of a case.
struct Case {
    label: String,
    /// The lens model is the lens, and the rig's markers cover the floor.
    right_and_spread: bool,
    out: VisionOutput,
    /// The true worst floor error, when a fit is in use.
    truth_mm: Option<f64>,
}

/// Every rig through every lens and model: one frame each.
fn sweep() -> Vec<Case> {
    let mut cases = Vec::new();
    for k1 in [0.0, -0.1, -0.2, -0.3] {
        let models: Vec<Option<f64>> = if k1 == 0.0 {
            vec![None, Some(-0.05), Some(0.05)]
        } else {
            vec![Some(k1), None, Some(k1 + 0.05), Some(k1 - 0.05)]
        };
        for rig in RIGS {
            let render_cfg = rig_config(rig, k1, Some(k1));
            let mut r = renderer(&render_cfg, false);
            let snap = snapshot(0.0, Pose2::new(0.02, -0.01, 0.3), None);
            let img = r.render(&snap).expect("render");
            for model in &models {
                let cfg = rig_config(rig, k1, *model);
                let tank = cfg.tank.floor();
                let mut pipe = VisionPipeline::new(&cfg.vision).with_floor(tank);
                let out = pipe.process(&Frame::new(img.clone(), 0, 0.0));
                let truth_mm = pipe.calibration().map(|_| {
                    true_floor_error_mm(cfg.vision.intrinsics.expect("k"), &pipe, &r, tank)
                });
                let model_name = match model {
                    None => "none".to_string(),
                    Some(m) => format!("{m:+.2}"),
                };
                let spread = matches!(rig, Rig::Discs(d) if d.len() == 6)
                    || matches!(rig, Rig::Tags(t) if t.len() == 6);
                cases.push(Case {
                    right_and_spread: spread && model.unwrap_or(0.0) == k1,
                    label: format!("k1 {k1:+.1} model {model_name:>5} {}", rig.label()),
                    out,
                    truth_mm,
                });
            }
        }
    }
    cases
}

fn status(c: &Case) -> String {
    match (&c.out.calibration, &c.out.calibration_unverified) {
        (CalibrationStatus::Missing { .. }, _) => "refused".into(),
        (_, Some(_)) => "unverified".into(),
        _ => "verified".into(),
    }
}

#[test]
fn target_the_reported_floor_error_is_never_below_the_true_worst_error() {
    let cases = sweep();
    let mut failures = Vec::new();
    for c in &cases {
        eprintln!(
            "{:<46} {:<10} residual {:>7} reported {:>9} true worst {:>9}",
            c.label,
            status(c),
            match &c.out.calibration {
                CalibrationStatus::Fresh { error_mm } => format!("{error_mm:.2}"),
                _ => "-".into(),
            },
            c.out
                .world_from_image_error_mm
                .map_or("-".into(), |e| format!("{e:.2} mm")),
            c.truth_mm.map_or("-".into(), |e| format!("{e:.2} mm")),
        );
        if let (Some(rep), Some(truth)) = (c.out.world_from_image_error_mm, c.truth_mm) {
            if rep < truth {
                failures.push(format!(
                    "{}: reports {rep:.2} mm, truly {truth:.2} mm",
                    c.label
                ));
            }
        }
    }
    // What the code before the floor check reported: the residual at the
    // markers (0.00 for an exact fit), for the same fits.
    let old_short = cases
        .iter()
        .filter(|c| match (&c.out.calibration, c.truth_mm) {
            (CalibrationStatus::Fresh { error_mm }, Some(t)) => *error_mm < t,
            _ => false,
        })
        .count();
    eprintln!(
        "{} cases, {} with a fit; the marker residual (the figure reported before) is below the true worst floor error in {old_short}",
        cases.len(),
        cases.iter().filter(|c| c.truth_mm.is_some()).count()
    );
    assert!(failures.is_empty(), "under-reported: {failures:#?}");
    // The bound is a figure, not a refusal to speak: with the right lens model
    // and markers spread over the floor it is given and small.
    let spread: Vec<&Case> = cases.iter().filter(|c| c.right_and_spread).collect();
    assert_eq!(spread.len(), 8, "4 lenses x (6 discs, 6 tags)");
    for c in spread {
        let e = c.out.world_from_image_error_mm;
        assert!(
            e.is_some_and(|e| e < 5.0),
            "{}: a verified fit with a usable bound, got {e:?} ({:?})",
            c.label,
            c.out.calibration_unverified
        );
    }
}

#[test]
fn target_a_fit_that_cannot_see_its_error_is_flagged_and_reports_no_figure() {
    for k1 in [0.0, -0.2] {
        for (rig, why) in [
            (CORNER_DISCS, "as many as a homography's unknowns"),
            (Rig::Tags(&[7, 11]), "at least 3 discs or tags"),
            (Rig::Tags(&[11, 19, 42]), "of the floor"),
        ] {
            // No lens model: the case; the flags do not depend on it.
            let cfg = rig_config(rig, k1, None);
            let mut r = renderer(&rig_config(rig, k1, Some(k1)), false);
            let snap = snapshot(0.0, Pose2::new(0.02, -0.01, 0.3), None);
            let mut pipe = VisionPipeline::new(&cfg.vision).with_floor(cfg.tank.floor());
            let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, 0.0));
            let label = format!("k1 {k1} {}", rig.label());
            assert!(
                matches!(out.calibration, CalibrationStatus::Fresh { .. }),
                "{label}: {:?}",
                out.calibration
            );
            assert_eq!(out.world_from_image_error_mm, None, "{label}: no figure");
            let reason = out.calibration_unverified.clone().unwrap_or_default();
            assert!(reason.contains(why), "{label}: {reason}");
            let line: serde_json::Value =
                serde_json::from_str(&brittlestar::track::json_line(0, &out)).expect("json");
            assert!(line["world_from_image_error_mm"].is_null(), "{line}");
            assert_eq!(line["calibration_verified"], false, "{line}");
            assert_eq!(line["calibration_unverified"], reason.as_str(), "{line}");
        }
    }
}

/// What the floor check costs per fit beside the whole frame it runs in (in
/// continuous mode every frame is fitted): both printed, and their ratio. The
/// check recomputed here from the fit's inliers must be the pipeline's.
#[test]
fn the_floor_check_costs_little_beside_a_frame() {
    use brittlestar::vision::calibration::error::{check_floor, FitPoints};
    use std::time::Instant;
    let cfg = rig_config(Rig::Tags(&[3, 7, 11, 19, 23, 42]), -0.2, Some(-0.2));
    let tank = cfg.tank.floor();
    let mut r = renderer(&cfg, false);
    let img = r
        .render(&snapshot(0.0, Pose2::new(0.02, -0.01, 0.3), None))
        .expect("render");
    let mut pipe = VisionPipeline::new(&cfg.vision).with_floor(tank);
    let frames = 20u64;
    let t = Instant::now();
    for i in 0..frames {
        pipe.process(&Frame::new(img.clone(), i, i as f64 / 30.0));
    }
    let per_frame_us = t.elapsed().as_secs_f64() * 1e6 / frames as f64;
    let cal = pipe.calibration().expect("calibrated");
    let used: Vec<_> = cal.markers.iter().filter(|m| m.inlier).collect();
    let site_of = |name: &str| name.rsplit_once(" c").map_or(name, |(t, _)| t).to_string();
    let mut site_names: Vec<String> = used.iter().map(|m| site_of(&m.name)).collect();
    site_names.dedup();
    let site: Vec<usize> = used
        .iter()
        .map(|m| {
            site_names
                .iter()
                .position(|s| *s == site_of(&m.name))
                .expect("a site")
        })
        .collect();
    let img_pts: Vec<Vec2> = used.iter().map(|m| m.marker_in_image).collect();
    let world_pts: Vec<Vec2> = used.iter().map(|m| m.marker_in_world).collect();
    let worst = used.iter().map(|m| m.error_mm).fold(0.0, f64::max);
    let n = 500;
    let t = Instant::now();
    let mut last = None;
    for _ in 0..n {
        last = Some(check_floor(
            FitPoints {
                img: &img_pts,
                world: &world_pts,
                site: &site,
                site_names: &site_names,
            },
            &cal.world_from_image,
            tank,
            worst,
        ));
    }
    let per_check_us = t.elapsed().as_secs_f64() * 1e6 / n as f64;
    assert_eq!(last.as_ref(), Some(&cal.check), "the pipeline's own check");
    eprintln!(
        "floor check ({} sites, {} points): {per_check_us:.1} us per fit | whole frame (tracker, tag detection, RANSAC fit, check, pose): {per_frame_us:.1} us | ratio {:.4}",
        site_names.len(),
        img_pts.len(),
        per_check_us / per_frame_us
    );
}

/// `track`: a refused fit's `--json` line says why (not a bare null), and a
/// tags-only rig's human line does not mark the disc classes it never looks for.
#[test]
fn track_gives_the_reason_for_a_refused_fit_and_a_tags_only_rig_misses_no_disc_class() {
    use brittlestar::sim::scene::Occluder;
    let cfg = rig_config(Rig::Tags(&[7, 11]), 0.0, None);
    let mut r = renderer(&cfg, false);
    let mut snap = snapshot(
        0.0,
        Pose2::new(0.02, -0.01, 0.3),
        Some(Vec2::new(-0.25, 0.0)),
    );
    // A hand over tag 11: one tag alone is refused.
    snap.occluders = vec![Occluder::Disc {
        center_in_world: Vec2::new(0.40, -0.21) * 0.95,
        radius_m: 0.06,
        height_m: 0.05,
    }];
    let mut pipe = VisionPipeline::new(&cfg.vision).with_floor(cfg.tank.floor());
    let out = pipe.process(&Frame::new(r.render(&snap).expect("render"), 0, 0.0));
    let line: serde_json::Value =
        serde_json::from_str(&brittlestar::track::json_line(0, &out)).expect("json");
    assert!(line["world_from_image_error_mm"].is_null(), "{line}");
    assert_eq!(line["calibration_state"], "uncalibrated", "{line}");
    let why = line["calibration_refused"].as_str().unwrap_or_default();
    assert!(
        why.contains("one tag alone") && why.contains("tag 11"),
        "the refusal names the hidden tag: {line}"
    );
    let human = brittlestar::track::human_line(0, &out, &cfg.vision.used_classes());
    assert!(human.contains("marker_red 0"), "{human}");
    assert!(
        !human.contains('!'),
        "no class the rig uses is short, and the unused disc classes are not marked: {human}"
    );
}
