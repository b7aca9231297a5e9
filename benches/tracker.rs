//! `cargo bench --bench tracker`: our tracker against the OpenCV pipeline a lab would
//! write (cvtColor to HSV, inRange per class, connectedComponentsWithStats) and
//! against a read-only pass over the frame, on one fixed set of rendered frames with
//! clutter, single-threaded, at 640x480 and 1280x720; plus both methods' centroid
//! error against the renderer's ground truth, and the renderer's own frame time.
//!
//! The frames are drawn through a wide-angle lens (k1 = -0.25, k2 = 0.08), and both
//! timed paths end the way the pipeline does: every centroid undistorted with
//! OpenCV's `undistortPoints` (`vision::lens`). A last line gives both methods'
//! accuracy, misses and false detections under the realistic light preset.
//!
//! Then the floor tags (`[vision.floor_tags]`, AprilTag 36h11 through OpenCV's
//! aruco module, `vision::fiducials`): tag detection per frame against the HSV
//! tracker on the same frames (six 5 cm tags on the floor), as a ratio.

#[path = "../tests/it/vision_common.rs"]
mod vision_common;

use std::hint::black_box;
use std::time::Instant;

use brittlestar::geometry::Vec2;
use brittlestar::sim::LightPreset;
use brittlestar::vision::config::{FloorTagConfig, TagDictionary};
use brittlestar::vision::fiducials::TagDetector;
use brittlestar::vision::lens::Lens;
use brittlestar::vision::tracker::Tracker;
use opencv::core::{self, Mat};
use opencv::imgproc;
use opencv::prelude::*;
use vision_common::*;

const FRAMES: usize = 24;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// One pass that only reads the frame buffer.
fn read_floor(data: &[u8]) -> u64 {
    let mut acc = [0u64; 4];
    let mut chunks = data.chunks_exact(32);
    for c in &mut chunks {
        for k in 0..4 {
            let mut w = [0u8; 8];
            w.copy_from_slice(&c[k * 8..k * 8 + 8]);
            acc[k] = acc[k].wrapping_add(u64::from_le_bytes(w));
        }
    }
    let rest: u64 = chunks.remainder().iter().map(|b| *b as u64).sum();
    acc.iter().fold(rest, |a, b| a.wrapping_add(*b))
}

fn stats(mut e: Vec<f64>) -> (f64, f64) {
    if e.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    e.sort_by(|a, b| a.total_cmp(b));
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    let p95 = e[((e.len() as f64 * 0.95).ceil() as usize).min(e.len()) - 1];
    (mean, p95)
}

fn main() {
    core::set_num_threads(1).unwrap();
    let quick = std::env::args().any(|a| a == "--quick");
    let iters = if quick { 4 } else { 24 };
    for (w, h) in [(640u32, 480u32), (1280, 720)] {
        let mut cam = camera(w, h, 10.0, 2.0);
        cam.lens.k1 = -0.25;
        cam.lens.k2 = 0.08;
        let cfg = config_for(&cam);
        let v = cfg.vision.clone();
        let lens = Lens::new(v.intrinsics.expect("intrinsics")).unwrap();
        let undistort = |found: &[Vec<(f64, f64)>]| {
            let pts: Vec<Vec2> = found
                .iter()
                .flatten()
                .map(|(x, y)| Vec2::new(*x, *y))
                .collect();
            lens.undistort_px(&pts).unwrap()
        };
        let mut r = renderer(&cfg, true);
        let scenes = bench_scenes(FRAMES);
        let t_render = Instant::now();
        let frames: Vec<Mat> = scenes.iter().map(|s| r.render(s).unwrap()).collect();
        let render_ms = t_render.elapsed().as_secs_f64() * 1000.0 / FRAMES as f64;
        let truths: Vec<_> = scenes.iter().map(|s| truth(&r, &v, s)).collect();
        let bytes: Vec<&[u8]> = frames.iter().map(|f| f.data_bytes().unwrap()).collect();

        // The machine may be shared: every round times each method once, back to
        // back, so they see the same load; figures are medians over rounds and the
        // ratios are medians of per-round ratios.
        let mut ours = Tracker::new(&v.classes, &v.tracker);
        let mut full = Tracker::new(&v.classes, &v.tracker);
        let (mut hsv, mut mask, mut tmp) = (Mat::default(), Mat::default(), Mat::default());
        let per_frame = |t: Instant| t.elapsed().as_secs_f64() * 1000.0 / FRAMES as f64;
        let mut rounds: Vec<[f64; 5]> = Vec::new();
        for round in 0..=iters {
            let t = Instant::now();
            for b in &bytes {
                black_box(undistort(&centroids(
                    &ours.process_bgr(b, w as i32, h as i32),
                )));
            }
            let a = per_frame(t);
            let t = Instant::now();
            for b in &bytes {
                full.reset();
                black_box(undistort(&centroids(
                    &full.process_bgr(b, w as i32, h as i32),
                )));
            }
            let a_full = per_frame(t);
            let t = Instant::now();
            for b in &bytes {
                black_box(read_floor(black_box(b)));
            }
            let c = per_frame(t);
            let t = Instant::now();
            for f in &frames {
                black_box(undistort(&opencv_track(
                    f, &v.classes, &mut hsv, &mut mask, &mut tmp, false,
                )));
            }
            let b = per_frame(t);
            let t = Instant::now();
            if round % 4 == 0 {
                for f in &frames {
                    black_box(undistort(&opencv_track(
                        f, &v.classes, &mut hsv, &mut mask, &mut tmp, true,
                    )));
                }
            }
            let b_cc = if round % 4 == 0 {
                per_frame(t)
            } else {
                f64::NAN
            };
            if round > 0 {
                rounds.push([a, a_full, b, c, b_cc]);
            }
        }
        let col = |k: usize| {
            median(
                rounds
                    .iter()
                    .map(|r| r[k])
                    .filter(|v| v.is_finite())
                    .collect(),
            )
        };
        let ratio = |num: usize, den: usize| {
            median(
                rounds
                    .iter()
                    .map(|r| r[num] / r[den])
                    .filter(|v| v.is_finite())
                    .collect(),
            )
        };
        let (ours_ms, full_ms, cv_ms, floor_ms, cc_ms) = (col(0), col(1), col(2), col(3), col(4));
        let mut cvt_v = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            for f in &frames {
                imgproc::cvt_color(f, &mut hsv, imgproc::COLOR_BGR2HSV, 0).unwrap();
                black_box(&hsv);
            }
            cvt_v.push(per_frame(t));
        }
        let cvt_ms = median(cvt_v);

        // Accuracy on the same frames, and on the same scenes under realistic light.
        let accuracy = |frames: &[Mat], truths: &[Vec<(String, (f64, f64))>]| {
            let mut acc = Tracker::new(&v.classes, &v.tracker);
            let (mut hsv, mut mask, mut tmp) = (Mat::default(), Mat::default(), Mat::default());
            let (mut ours, mut cv) = (Score::default(), Score::default());
            for (f, t) in frames.iter().zip(truths) {
                ours.add(&centroids(&acc.process(f).unwrap()), t, &v);
                cv.add(
                    &opencv_track(f, &v.classes, &mut hsv, &mut mask, &mut tmp, false),
                    t,
                    &v,
                );
            }
            (ours, cv)
        };
        let (s_ours, s_cv) = accuracy(&frames, &truths);
        let (om, op) = stats(s_ours.errors_px.clone());
        let (cm, cp) = stats(s_cv.errors_px.clone());
        let (miss_ours, miss_cv) = (s_ours.missed, s_cv.missed);
        let mut real_cfg = cfg.clone();
        real_cfg.camera.preset = LightPreset::Realistic;
        let mut rr = renderer(&real_cfg, true);
        let real_frames: Vec<Mat> = scenes.iter().map(|s| rr.render(s).unwrap()).collect();
        let (real_ours, real_cv) = accuracy(&real_frames, &truths);
        println!(
            "tracker {w}x{h} (+ undistortPoints): ours {ours_ms:.3} ms, opencv {cv_ms:.3} ms, read-floor {floor_ms:.3} ms, speedup B/A = {:.1}, ours/floor = {:.2}",
            ratio(2, 0),
            ratio(0, 3)
        );
        println!(
            "  {w}x{h} ours with a full-frame search every frame: {full_ms:.3} ms (speedup {:.1}, /floor {:.2})",
            ratio(2, 1),
            ratio(1, 3)
        );
        println!(
            "  {w}x{h} opencv with connectedComponentsWithStats instead of findContours+moments: {cc_ms:.3} ms (speedup over it {:.1})",
            ratio(4, 0)
        );
        println!(
            "  {w}x{h} centroid error vs ground truth: ours mean {om:.3} px p95 {op:.3} px (missed {miss_ours}); opencv mean {cm:.3} px p95 {cp:.3} px (missed {miss_cv})"
        );
        println!(
            "  {w}x{h} realistic light (caustics, glints): ours mean {:.3} px (missed {}, false {}); opencv mean {:.3} px (missed {}, false {})",
            real_ours.mean_px(),
            real_ours.missed,
            real_ours.false_detections,
            real_cv.mean_px(),
            real_cv.missed,
            real_cv.false_detections
        );
        println!("  {w}x{h} opencv cvtColor(BGR2HSV) alone: {cvt_ms:.3} ms");
        println!(
            "  renderer {w}x{h}: {render_ms:.2} ms/frame ({:.0} fps, with noise and clutter)",
            1000.0 / render_ms
        );
    }
    tags(iters);
}

/// Six 5 cm tags where the coloured floor markers would be (as `tests/it/vision_tags.rs`).
fn floor_tags() -> Vec<FloorTagConfig> {
    vision_common::six_floor_tags()
}

/// Tag detection per frame against the HSV tracker, same frames, same rounds.
fn tags(iters: usize) {
    for (w, h) in [(640u32, 480u32), (1280, 720)] {
        let mut cam = camera(w, h, 10.0, 2.0);
        cam.lens.k1 = -0.25;
        cam.lens.k2 = 0.08;
        let mut cfg = config_for(&cam);
        cfg.vision.calibration.markers.clear();
        cfg.vision.floor_tags.dictionary = TagDictionary::Apriltag36h11;
        cfg.vision.floor_tags.tags = floor_tags();
        let v = cfg.vision.clone();
        let mut r = renderer(&cfg, true);
        let frames: Vec<Mat> = bench_scenes(FRAMES)
            .iter()
            .map(|s| r.render(s).unwrap())
            .collect();
        let bytes: Vec<&[u8]> = frames.iter().map(|f| f.data_bytes().unwrap()).collect();
        let mut detector = TagDetector::new(TagDictionary::Apriltag36h11).unwrap();
        let mut tracker = Tracker::new(&v.classes, &v.tracker);
        let per_frame = |t: Instant| t.elapsed().as_secs_f64() * 1000.0 / FRAMES as f64;
        let mut rounds: Vec<[f64; 2]> = Vec::new();
        let mut seen = 0usize;
        for round in 0..=iters {
            let t = Instant::now();
            for f in &frames {
                let found = detector.detect(f).unwrap();
                if round == 0 {
                    seen += found.len();
                }
                black_box(found);
            }
            let tag_ms = per_frame(t);
            let t = Instant::now();
            for b in &bytes {
                black_box(tracker.process_bgr(b, w as i32, h as i32));
            }
            let hsv_ms = per_frame(t);
            if round > 0 {
                rounds.push([tag_ms, hsv_ms]);
            }
        }
        let tag_ms = median(rounds.iter().map(|r| r[0]).collect());
        let hsv_ms = median(rounds.iter().map(|r| r[1]).collect());
        let ratio = median(rounds.iter().map(|r| r[0] / r[1]).collect());
        println!(
            "tags {w}x{h}: AprilTag 36h11 detection {tag_ms:.3} ms/frame, HSV tracker {hsv_ms:.3} ms/frame, tags/HSV = {ratio:.1} ({:.1} of 6 tags found per frame)",
            seen as f64 / FRAMES as f64
        );
    }
}
