//! `brittlestar track` end to end: frames rendered by the simulator's camera are
//! written as a PNG, a directory of PNGs and an MJPG video (OpenCV VideoWriter);
//! the built binary tracks each and its JSON lines are checked against the truth.

use crate::vision_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use brittlestar::config::Config;
use brittlestar::geometry::{Pose2, Vec2};
use brittlestar::sim::Renderer;
use opencv::core::{Size, Vector};
use opencv::prelude::*;
use opencv::videoio::VideoWriter;

fn sim_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml")
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("brittlestar-track-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn frames() -> Vec<(Pose2, Vec2, opencv::core::Mat)> {
    let cfg = Config::load(&sim_config()).unwrap();
    let mut r = Renderer::from_config(&cfg).unwrap();
    (0..4)
        .map(|i| {
            let pose = Pose2::new(
                -0.1 + 0.02 * i as f64,
                0.05,
                (30.0 + 10.0 * i as f64).to_radians(),
            );
            let goal = Vec2::new(0.25, -0.1);
            let img = r
                .render(&vision_common::snapshot(i as f64 / 30.0, pose, Some(goal)))
                .unwrap();
            (pose, goal, img)
        })
        .collect()
}

fn track(path: &Path, extra: &[&str]) -> (Vec<serde_json::Value>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .arg("track")
        .arg(path)
        .arg("--config")
        .arg(sim_config())
        .args(extra)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "track {} failed: {}\n{stdout}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = stdout
        .lines()
        .map(|l| {
            serde_json::from_str(l)
                .unwrap_or_else(|e| panic!("not one JSON object per line: {e}: {l}"))
        })
        .collect();
    (lines, stdout)
}

fn check(line: &serde_json::Value, frame: u64, pose: Pose2, goal: Vec2, tol_mm: f64) {
    let keys: Vec<&str> = line
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    for k in [
        "frame",
        "detections",
        "world_from_image_error_mm",
        "robot_in_world",
        "goal_in_world",
    ] {
        assert!(keys.contains(&k), "missing {k} in {line}");
    }
    assert_eq!(line["frame"], frame);
    let det = &line["detections"]["marker_orange"];
    assert_eq!(det.as_array().unwrap().len(), 2, "{line}");
    assert!(det[0]["x_px"].is_f64() && det[0]["area_px"].is_u64());
    assert!(line["world_from_image_error_mm"].as_f64().unwrap() < 3.0);
    let r = &line["robot_in_world"];
    let p = Vec2::new(r["x_m"].as_f64().unwrap(), r["y_m"].as_f64().unwrap());
    let err_mm = p.distance(pose.position) * 1000.0;
    assert!(
        err_mm < tol_mm,
        "frame {frame}: robot off by {err_mm:.2} mm: {line}"
    );
    let dth = brittlestar::geometry::wrap_deg(r["theta_deg"].as_f64().unwrap() - pose.theta_deg());
    assert!(dth.abs() < 1.0, "frame {frame}: theta off by {dth:.2} deg");
    let g = &line["goal_in_world"];
    let gp = Vec2::new(g["x_m"].as_f64().unwrap(), g["y_m"].as_f64().unwrap());
    assert!(
        gp.distance(goal) * 1000.0 < tol_mm,
        "goal {gp:?} vs {goal:?}"
    );
}

#[test]
fn tracks_a_png_a_directory_and_a_video() {
    let frames = frames();
    let dir = temp_dir("inputs");
    // One PNG.
    let png = dir.join("one.png");
    assert!(
        opencv::imgcodecs::imwrite(&png.to_string_lossy(), &frames[0].2, &Vector::new()).unwrap()
    );
    let (lines, _) = track(&png, &["--json"]);
    assert_eq!(lines.len(), 1);
    check(&lines[0], 0, frames[0].0, frames[0].1, 2.0);

    // A directory of PNGs.
    let seq = dir.join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    for (i, (_, _, img)) in frames.iter().enumerate() {
        let p = seq.join(format!("f{i:03}.png"));
        assert!(opencv::imgcodecs::imwrite(&p.to_string_lossy(), img, &Vector::new()).unwrap());
    }
    std::fs::write(seq.join("notes.txt"), "not an image").unwrap();
    let annotated = dir.join("annotated");
    let (lines, _) = track(
        &seq,
        &["--json", "--annotate-dir", annotated.to_str().unwrap()],
    );
    assert_eq!(lines.len(), frames.len());
    for (i, (pose, goal, _)) in frames.iter().enumerate() {
        check(&lines[i], i as u64, *pose, *goal, 2.0);
    }
    assert_eq!(std::fs::read_dir(&annotated).unwrap().count(), frames.len());

    // An MJPG video written by OpenCV.
    let avi = dir.join("clip.avi");
    let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let size = Size::new(frames[0].2.cols(), frames[0].2.rows());
    let mut w = VideoWriter::new(&avi.to_string_lossy(), fourcc, 30.0, size, true).unwrap();
    assert!(w.is_opened().unwrap());
    for (_, _, img) in &frames {
        w.write(img).unwrap();
    }
    w.release().unwrap();
    let (lines, _) = track(&avi, &["--json"]);
    assert_eq!(lines.len(), frames.len());
    for (i, (pose, goal, _)) in frames.iter().enumerate() {
        // JPEG compression blurs chroma: a little looser.
        check(&lines[i], i as u64, *pose, *goal, 4.0);
    }

    // The human output: one line per frame.
    let (_, text) = {
        let out = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
            .args([
                "track",
                seq.to_str().unwrap(),
                "--config",
                sim_config().to_str().unwrap(),
            ])
            .output()
            .unwrap();
        (
            Vec::<serde_json::Value>::new(),
            String::from_utf8_lossy(&out.stdout).to_string(),
        )
    };
    assert_eq!(text.lines().count(), frames.len());
    assert!(
        text.lines()
            .all(|l| l.starts_with("frame ") && l.contains("robot (")),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_path_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .args(["track", "/nonexistent/frames", "--json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/frames"), "{err}");
}

#[test]
fn colour_classes_alone_are_enough_and_track_says_what_it_skips() {
    let (pose, goal, img) = frames().remove(0);
    let cfg = Config::load(&sim_config()).unwrap();
    let r = Renderer::from_config(&cfg).unwrap();
    let dir = temp_dir("classes-only");
    let png = dir.join("snapshot.png");
    assert!(opencv::imgcodecs::imwrite(&png.to_string_lossy(), &img, &Vector::new()).unwrap());
    // Only colour classes: the goal's yellow and a class named like no default.
    let toml = dir.join("classes.toml");
    std::fs::write(
        &toml,
        r#"[[vision.classes]]
name = "ball"
hue_min = 24
hue_max = 36
expected_count = 1

[[vision.classes]]
name = "cyan_dot"
hue_min = 80
hue_max = 100
"#,
    )
    .unwrap();
    let track_with = |toml: &Path| {
        Command::new(env!("CARGO_BIN_EXE_brittlestar"))
            .arg("track")
            .arg(&png)
            .arg("--config")
            .arg(toml)
            .arg("--json")
            .output()
            .unwrap()
    };
    let out = track_with(&toml);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "track refused: {stderr}\n{stdout}");
    for what in [
        "[vision.calibration]",
        "[vision.robot]",
        "[vision.goal]",
        "no robot pose",
    ] {
        assert!(
            stderr.contains(what),
            "stderr does not say `{what}`: {stderr}"
        );
    }
    let line: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert!(line["robot_in_world"].is_null() && line["goal_in_world"].is_null());
    let ball = &line["detections"]["ball"];
    let (tx, ty) = r
        .sphere_centroid_px(
            [goal.x, goal.y, cfg.vision.goal.height_m],
            cfg.vision.goal.radius_m,
        )
        .unwrap();
    let (x, y) = (
        ball[0]["x_px"].as_f64().unwrap(),
        ball[0]["y_px"].as_f64().unwrap(),
    );
    assert!(
        (x - tx).hypot(y - ty) < 1.0,
        "ball at ({x}, {y}), truth ({tx}, {ty})"
    );
    // The robot's cyan dot is found as a plain blob too.
    let c = cfg.vision.robot.leg0_offset_m;
    let dot = pose.transform(Vec2::new(c[0], c[1]));
    let (dx, dy) = r
        .disc_centroid_px(
            dot,
            cfg.vision.robot.dot_radius_m,
            cfg.vision.robot.dot_height_m,
        )
        .unwrap();
    let found = line["detections"]["cyan_dot"]
        .as_array()
        .unwrap()
        .iter()
        .any(|d| (d["x_px"].as_f64().unwrap() - dx).hypot(d["y_px"].as_f64().unwrap() - dy) < 1.0);
    assert!(found, "cyan dot at ({dx}, {dy}) not in {line}");
    // A config that really is wrong is still refused, with the strict error.
    std::fs::write(
        &toml,
        "[[vision.classes]]\nname = \"x\"\nhue_min = 200\nhue_max = 10\n",
    )
    .unwrap();
    let out = track_with(&toml);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("hue_min"));
    let _ = std::fs::remove_dir_all(&dir);
}
