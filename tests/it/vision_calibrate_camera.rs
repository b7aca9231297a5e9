//! `calibrate-camera` on rendered chessboard and ChArUco views through a known
//! lens (900 px focal length, off-centre principal point, k1 = -0.25, k2 = 0.08):
//! it must recover the intrinsics and the distortion from 15 views of either.

use crate::daemon_common::temp_dir;
use brittlestar::calibrate_camera::{self, CalibrateCameraArgs};
use brittlestar::geometry::Vec2;
use brittlestar::vision::config::IntrinsicsConfig;
use brittlestar::vision::lens::Lens;
use nalgebra::{Matrix3, Rotation3, Vector3};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;

const W: usize = 1280;
const H: usize = 720;
const COLS: i32 = 9;
const ROWS: i32 = 6;
const SQ: f64 = 0.03;

fn truth() -> IntrinsicsConfig {
    IntrinsicsConfig {
        k1: -0.25,
        k2: 0.08,
        ..IntrinsicsConfig::pinhole(900.0, 905.0, 642.3, 356.8)
    }
}

/// The board point `(x, y)` (metres, board frame) each ideal pixel's ray meets,
/// with the board's point `c_b` at `center` (camera coordinates, metres), rotated
/// by `ax`, `ay` (degrees about the camera's x and y axes).
fn board_mapping(
    k: &IntrinsicsConfig,
    c_b: (f64, f64),
    center: [f64; 3],
    ax: f64,
    ay: f64,
) -> impl Fn(Vec2) -> Option<(f64, f64)> {
    let r = Rotation3::from_euler_angles(ax.to_radians(), ay.to_radians(), 0.0);
    let r: Matrix3<f64> = *r.matrix();
    let t = Vector3::from(center) - r * Vector3::new(c_b.0, c_b.1, 0.0);
    let n = r.column(2).clone_owned();
    let k = *k;
    move |p: Vec2| -> Option<(f64, f64)> {
        let d = Vector3::new((p.x - k.cx_px) / k.fx_px, (p.y - k.cy_px) / k.fy_px, 1.0);
        let den = n.dot(&d);
        if den.abs() < 1e-12 {
            return None;
        }
        let s = n.dot(&t) / den;
        let q = r.transpose() * (d * s - t);
        Some((q.x, q.y))
    }
}

/// A grey frame of `W x H` pixels as a BGR `Mat`.
fn grey_mat(data: &[u8]) -> Mat {
    let bgr: Vec<u8> = data.iter().flat_map(|g| [*g, *g, *g]).collect();
    Mat::new_rows_cols_with_data(H as i32, (W * 3) as i32, &bgr)
        .unwrap()
        .reshape(3, H as i32)
        .unwrap()
        .try_clone()
        .unwrap()
}

/// The chessboard seen at `center` rotated by `ax`, `ay`, drawn through the lens.
/// Each pixel's board point comes from its ideal ray; the checker is box-filtered
/// per axis over the pixel's footprint on the board.
fn render(ideal: &[Vec2], k: &IntrinsicsConfig, center: [f64; 3], ax: f64, ay: f64) -> Mat {
    let c_b = ((COLS - 1) as f64 / 2.0 * SQ, (ROWS - 1) as f64 / 2.0 * SQ);
    let board_of = board_mapping(k, c_b, center, ax, ay);
    // Signed checker value of one axis, box-filtered over a footprint `fw`.
    let axis = |x: f64, fw: f64| -> f64 {
        let u = x / SQ;
        let frac = u - u.floor();
        let sign = if (u.floor() as i64).rem_euclid(2) == 0 {
            1.0
        } else {
            -1.0
        };
        // Distance (in squares) to the nearest edge, signed by side.
        let d = frac.min(1.0 - frac);
        let hw = (fw / SQ / 2.0).max(1e-6);
        sign * (d / hw).min(1.0)
    };
    let mut data = vec![0u8; W * H];
    for v in 0..H {
        for u in 0..W {
            let p = ideal[v * W + u];
            let val = match board_of(p) {
                Some((bx, by)) => {
                    let inside_squares = (-SQ..=COLS as f64 * SQ).contains(&bx)
                        && (-SQ..=ROWS as f64 * SQ).contains(&by);
                    let inside_border = (-2.0 * SQ..=(COLS as f64 + 1.0) * SQ).contains(&bx)
                        && (-2.0 * SQ..=(ROWS as f64 + 1.0) * SQ).contains(&by);
                    if inside_squares {
                        // Footprint of this pixel on the board, from the next pixel.
                        let q = board_of(ideal[v * W + (u + 1).min(W - 1)]).unwrap_or((bx, by));
                        let q2 = board_of(ideal[(v + 1).min(H - 1) * W + u]).unwrap_or((bx, by));
                        let fx = (q.0 - bx).abs() + (q2.0 - bx).abs();
                        let fy = (q.1 - by).abs() + (q2.1 - by).abs();
                        let s = axis(bx + SQ, fx) * axis(by + SQ, fy);
                        127.5 + 110.0 * s
                    } else if inside_border {
                        237.5
                    } else {
                        110.0
                    }
                }
                None => 110.0,
            };
            data[v * W + u] = val.round().clamp(0.0, 255.0) as u8;
        }
    }
    grey_mat(&data)
}

/// 15 poses: a 3x3 grid over the image (corners included) and six tilted views.
fn poses() -> Vec<([f64; 3], f64, f64)> {
    let mut v = Vec::new();
    for (iy, y) in [-0.16, 0.0, 0.16].iter().enumerate() {
        for (ix, x) in [-0.33, 0.0, 0.33].iter().enumerate() {
            let tilt = 12.0 * ((ix + iy) as f64 - 2.0);
            v.push(([*x, *y, 0.75], tilt, -tilt * 0.7));
        }
    }
    for (k, (ax, ay)) in [
        (30.0, 0.0),
        (-30.0, 0.0),
        (0.0, 30.0),
        (0.0, -30.0),
        (22.0, 22.0),
        (-22.0, 20.0),
    ]
    .iter()
    .enumerate()
    {
        v.push((
            [0.04 * k as f64 - 0.1, 0.0, 0.6 + 0.05 * k as f64],
            *ax,
            *ay,
        ));
    }
    v
}

/// The ideal pinhole pixel each output pixel shows, through the lens's
/// undistortion.
fn ideal_pixels(lens: &Lens) -> Vec<Vec2> {
    let pixels: Vec<Vec2> = (0..H)
        .flat_map(|v| (0..W).map(move |u| Vec2::new(u as f64, v as f64)))
        .collect();
    lens.undistort_px(&pixels).unwrap()
}

/// The ChArUco board: squares across and down, square and marker sides.
const CH_COLS: i32 = 11;
const CH_ROWS: i32 = 8;
const CH_MARKER: f64 = 0.023;

/// The ChArUco board as OpenCV prints it (`CharucoBoard::draw`, 4 px per mm),
/// blurred so that one bilinear sample per pixel is anti-aliased, seen like
/// [`render`]'s chessboard: each pixel mapped to the board through the lens, on
/// white paper one square wide.
fn render_charuco(
    ideal: &[Vec2],
    k: &IntrinsicsConfig,
    print: &Mat,
    ppm: f64,
    center: [f64; 3],
    ax: f64,
    ay: f64,
) -> Mat {
    let (bw, bh) = (CH_COLS as f64 * SQ, CH_ROWS as f64 * SQ);
    let board_of = board_mapping(k, (bw / 2.0, bh / 2.0), center, ax, ay);
    let (pw, ph) = (print.cols() as usize, print.rows() as usize);
    let px = print.data_bytes().unwrap();
    let sample = |x: f64, y: f64| -> f64 {
        if !(-SQ..=bw + SQ).contains(&x) || !(-SQ..=bh + SQ).contains(&y) {
            return 110.0;
        }
        let (fx, fy) = (x * ppm - 0.5, y * ppm - 0.5);
        if fx < 0.0 || fy < 0.0 || fx >= (pw - 1) as f64 || fy >= (ph - 1) as f64 {
            return 237.5;
        }
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
        let at = |xx: usize, yy: usize| px[yy * pw + xx] as f64;
        let g = (1.0 - ay) * ((1.0 - ax) * at(x0, y0) + ax * at(x0 + 1, y0))
            + ay * ((1.0 - ax) * at(x0, y0 + 1) + ax * at(x0 + 1, y0 + 1));
        17.5 + 220.0 * g / 255.0
    };
    let data: Vec<u8> = ideal
        .iter()
        .map(|p| {
            let g = board_of(*p).map(|(x, y)| sample(x, y)).unwrap_or(110.0);
            g.round().clamp(0.0, 255.0) as u8
        })
        .collect();
    grey_mat(&data)
}

#[test]
fn target_calibrate_camera_recovers_a_wide_angle_lens_from_15_charuco_views() {
    let k = truth();
    let lens = Lens::new(k).unwrap();
    let ideal = ideal_pixels(&lens);
    let spec = format!("charuco:{CH_COLS}x{CH_ROWS}:{CH_MARKER}:aruco4x4_50");
    let Ok(calibrate_camera::Pattern::Charuco(c)) = calibrate_camera::Pattern::parse(&spec, SQ)
    else {
        panic!("{spec} parses as a ChArUco board");
    };
    let mut board = c.board().unwrap();
    let ppm = 4000.0;
    let (pw, ph) = (
        (CH_COLS as f64 * SQ * ppm).round() as i32,
        (CH_ROWS as f64 * SQ * ppm).round() as i32,
    );
    let mut print = Mat::default();
    board
        .draw(opencv::core::Size::new(pw, ph), &mut print, 0, 1)
        .unwrap();
    assert_eq!((print.cols(), print.rows()), (pw, ph));
    let mut soft = Mat::default();
    opencv::imgproc::gaussian_blur(
        &print,
        &mut soft,
        opencv::core::Size::new(0, 0),
        2.0,
        2.0,
        opencv::core::BORDER_REPLICATE,
    )
    .unwrap();
    let dir = temp_dir("calibrate-camera-charuco");
    std::fs::create_dir_all(&dir).unwrap();
    for (i, (c, ax, ay)) in poses().into_iter().enumerate() {
        let img = render_charuco(&ideal, &k, &soft, ppm, c, ax, ay);
        let path = dir.join(format!("view{i:02}.png"));
        assert!(opencv::imgcodecs::imwrite(&path.to_string_lossy(), &img, &Vector::new()).unwrap());
    }
    let cal = calibrate_camera::run(&CalibrateCameraArgs {
        path: Some(dir.clone()),
        device: None,
        board: spec,
        square_m: SQ,
        min_views: 10,
        max_views: 30,
        every: 1,
        out: None,
    })
    .expect("calibration");
    check_recovered("ChArUco", &cal, &k);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The targets: fx, fy, cx, cy within 0.5 %, k1 within 0.02, RMS <= 0.3 px,
/// the board in all 15 views.
fn check_recovered(what: &str, cal: &calibrate_camera::CameraCalibration, k: &IntrinsicsConfig) {
    let g = cal.intrinsics;
    eprintln!(
        "calibrate-camera ({what}), {} views: fx {:.2} ({:.2}) fy {:.2} ({:.2}) cx {:.2} ({:.2}) cy {:.2} ({:.2}) k1 {:.4} ({:.4}) k2 {:.4} ({:.4}) rms {:.3} px",
        cal.views, g.fx_px, k.fx_px, g.fy_px, k.fy_px, g.cx_px, k.cx_px, g.cy_px, k.cy_px, g.k1, k.k1, g.k2, k.k2, cal.rms_px
    );
    assert_eq!(cal.views, 15, "the board is found in every view");
    for (name, got, want) in [
        ("fx", g.fx_px, k.fx_px),
        ("fy", g.fy_px, k.fy_px),
        ("cx", g.cx_px, k.cx_px),
        ("cy", g.cy_px, k.cy_px),
    ] {
        assert!(
            (got - want).abs() <= 0.005 * want,
            "{name}: {got:.2} vs {want:.2}"
        );
    }
    assert!((g.k1 - k.k1).abs() <= 0.02, "k1 {:.4}", g.k1);
    assert!(cal.rms_px <= 0.3, "rms {:.3} px", cal.rms_px);
}

#[test]
fn target_calibrate_camera_recovers_a_wide_angle_lens_from_15_views() {
    let k = truth();
    let lens = Lens::new(k).unwrap();
    let ideal = ideal_pixels(&lens);
    let dir = temp_dir("calibrate-camera");
    std::fs::create_dir_all(&dir).unwrap();
    for (i, (c, ax, ay)) in poses().into_iter().enumerate() {
        let img = render(&ideal, &k, c, ax, ay);
        let path = dir.join(format!("view{i:02}.png"));
        assert!(opencv::imgcodecs::imwrite(&path.to_string_lossy(), &img, &Vector::new()).unwrap());
    }
    let out = dir.join("intrinsics.toml");
    let args = CalibrateCameraArgs {
        path: Some(dir.clone()),
        device: None,
        board: format!("{COLS}x{ROWS}"),
        square_m: SQ,
        min_views: 10,
        max_views: 30,
        every: 1,
        out: Some(out.clone()),
    };
    let cal = calibrate_camera::run(&args).expect("calibration");
    check_recovered("chessboard", &cal, &k);
    let g = cal.intrinsics;
    // The TOML snippet parses back as the intrinsics section.
    let text = std::fs::read_to_string(&out).unwrap();
    #[derive(serde::Deserialize)]
    struct V {
        vision: W2,
    }
    #[derive(serde::Deserialize)]
    struct W2 {
        intrinsics: IntrinsicsConfig,
    }
    let back: V = toml::from_str(&text).expect("the snippet is TOML");
    assert!((back.vision.intrinsics.k1 - g.k1).abs() < 1e-5);
    // Too few views are refused with a message.
    let few = temp_dir("calibrate-camera-few");
    std::fs::create_dir_all(&few).unwrap();
    for i in 0..3 {
        std::fs::copy(
            dir.join(format!("view{i:02}.png")),
            few.join(format!("v{i}.png")),
        )
        .unwrap();
    }
    let e = calibrate_camera::run(&CalibrateCameraArgs {
        path: Some(few.clone()),
        out: None,
        ..args
    })
    .unwrap_err();
    assert!(e.to_string().contains("at least 10"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&few);
}

/// `tune-colors` on a rendered snapshot: a box around the goal ball yields a
/// class that, alone, tracks the ball.
#[test]
fn tune_colors_box_yields_thresholds_that_track_the_marker() {
    use crate::vision_common::*;
    use brittlestar::geometry::Pose2;
    use brittlestar::vision::config::TrackerConfig;
    use brittlestar::vision::tracker::Tracker;
    let cam = camera(1280, 720, 10.0, 2.0);
    let cfg = config_for(&cam);
    let mut r = renderer(&cfg, true);
    let goal = Vec2::new(0.2, 0.05);
    let snap = snapshot(0.0, Pose2::new(-0.1, 0.0, 0.4), Some(goal));
    let img = r.render(&snap).unwrap();
    let (gx, gy) = r
        .sphere_centroid_px(
            [goal.x, goal.y, cfg.vision.goal.height_m],
            cfg.vision.goal.radius_m,
        )
        .unwrap();
    let dir = temp_dir("tune-colors");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("snapshot.png");
    assert!(opencv::imgcodecs::imwrite(&path.to_string_lossy(), &img, &Vector::new()).unwrap());
    let p = brittlestar::tune_colors::cli(&brittlestar::tune_colors::TuneColorsArgs {
        snapshot: path,
        bbox: format!("{},{},{},{}", gx as i32 - 30, gy as i32 - 30, 60, 60),
        class: "ball".into(),
        hue_margin: 4,
    })
    .unwrap();
    eprintln!("tune-colors proposal: {}", p.to_toml());
    let mut t = Tracker::new(std::slice::from_ref(&p.class), &TrackerConfig::default());
    let d = t.process(&img).unwrap();
    let b = d.get("ball");
    assert_eq!(b.len(), 1, "{b:?}");
    assert!(
        (b[0].x_px - gx).hypot(b[0].y_px - gy) < 0.5,
        "{b:?} vs ({gx}, {gy})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
