//! `cargo bench --bench tracker`: our tracker against the OpenCV pipeline a lab would
//! write (cvtColor to HSV, inRange per class, connectedComponentsWithStats) and
//! against a read-only pass over the frame, on one fixed set of rendered frames with
//! clutter, single-threaded, at 640x480 and 1280x720; plus both methods' centroid
//! error against the renderer's ground truth, and the renderer's own frame time.

#[path = "../tests/it/vision_common.rs"]
mod vision_common;

use std::hint::black_box;
use std::time::Instant;

use brittlestar::geometry::{Pose2, Vec2};
use brittlestar::vision::config::{ColorClassConfig, VisionConfig};
use brittlestar::vision::tracker::Tracker;
use opencv::core::{self, Mat, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use vision_common::*;

const FRAMES: usize = 24;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// `components`: connectedComponentsWithStats; otherwise findContours + moments.
fn opencv_track(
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

fn errors(
    found: &[Vec<(f64, f64)>],
    truth: &[(String, (f64, f64))],
    v: &VisionConfig,
    errs: &mut Vec<f64>,
    missed: &mut usize,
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
            errs.push(best);
        } else {
            *missed += 1;
        }
    }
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
        let cam = camera(w, h, 10.0, 2.0);
        let cfg = config_for(&cam);
        let v = cfg.vision.clone();
        let mut r = renderer(&cfg, true);
        // A slowly moving robot and a floating goal, as a real run would give.
        let scenes: Vec<_> = (0..FRAMES)
            .map(|i| {
                let t = i as f64 / 30.0;
                let pose = Pose2::new(-0.1 + 0.003 * i as f64, 0.02, 0.3 + 0.01 * i as f64);
                snapshot(t, pose, Some(Vec2::new(0.2, -0.05 + 0.002 * i as f64)))
            })
            .collect();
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
                black_box(ours.process_bgr(b, w as i32, h as i32));
            }
            let a = per_frame(t);
            let t = Instant::now();
            for b in &bytes {
                full.reset();
                black_box(full.process_bgr(b, w as i32, h as i32));
            }
            let a_full = per_frame(t);
            let t = Instant::now();
            for b in &bytes {
                black_box(read_floor(black_box(b)));
            }
            let c = per_frame(t);
            let t = Instant::now();
            for f in &frames {
                black_box(opencv_track(
                    f, &v.classes, &mut hsv, &mut mask, &mut tmp, false,
                ));
            }
            let b = per_frame(t);
            let t = Instant::now();
            if round % 4 == 0 {
                for f in &frames {
                    black_box(opencv_track(
                        f, &v.classes, &mut hsv, &mut mask, &mut tmp, true,
                    ));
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

        // Accuracy on the same frames.
        let mut acc = Tracker::new(&v.classes, &v.tracker);
        let (mut e_ours, mut e_cv) = (Vec::new(), Vec::new());
        let (mut miss_ours, mut miss_cv) = (0, 0);
        for (i, f) in frames.iter().enumerate() {
            let d = acc.process_bgr(bytes[i], w as i32, h as i32);
            let ours_found: Vec<Vec<(f64, f64)>> = d
                .classes
                .iter()
                .map(|c| c.blobs.iter().map(|b| (b.x_px, b.y_px)).collect())
                .collect();
            errors(&ours_found, &truths[i], &v, &mut e_ours, &mut miss_ours);
            let cv_found = opencv_track(f, &v.classes, &mut hsv, &mut mask, &mut tmp, false);
            errors(&cv_found, &truths[i], &v, &mut e_cv, &mut miss_cv);
        }
        let (om, op) = stats(e_ours);
        let (cm, cp) = stats(e_cv);
        println!(
            "tracker {w}x{h}: ours {ours_ms:.3} ms, opencv {cv_ms:.3} ms, read-floor {floor_ms:.3} ms, speedup B/A = {:.1}, ours/floor = {:.2}",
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
        println!("  {w}x{h} opencv cvtColor(BGR2HSV) alone: {cvt_ms:.3} ms");
        println!(
            "  renderer {w}x{h}: {render_ms:.2} ms/frame ({:.0} fps, with noise and clutter)",
            1000.0 / render_ms
        );
    }
}
