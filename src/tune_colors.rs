//! `brittlestar tune-colors SNAPSHOT.png --box x,y,w,h --class NAME`: proposes the
//! HSV thresholds of a colour class from a box drawn around one marker on a
//! snapshot: the hue range (circular, with a margin), saturation and value
//! minimums, and the expected area, printed as the `[[vision.classes]]` TOML lines
//! to paste.
//!
//! The same [`propose`] (and [`pixel`], one pixel's HSV) serve the page's colour
//! tuning through `POST /tune-colors` and `GET /tune-colors/pixel`
//! (`http::tuning`), on the daemon's latest raw camera frame: one implementation
//! for the command and the endpoint.
//!
//! It reads pixels and proposes; it must not write configs or touch devices.

use std::path::PathBuf;

use anyhow::{bail, Context};
use opencv::prelude::*;

use crate::vision::config::{ColorClassConfig, TrackerConfig};
use crate::vision::tracker::{bgr_to_hsv, Tracker};

/// Arguments of `brittlestar tune-colors`.
#[derive(clap::Args, Debug, Clone)]
pub struct TuneColorsArgs {
    /// A snapshot of the tank (PNG, JPEG, ...), in the light of use.
    pub snapshot: PathBuf,
    /// The box around one marker: x,y,w,h in pixels.
    #[arg(long = "box")]
    pub bbox: String,
    /// Name of the class to propose.
    #[arg(long = "class")]
    pub class: String,
    /// Hue margin added on both sides of the range seen (OpenCV hue units, 2 deg).
    #[arg(long, default_value_t = 4)]
    pub hue_margin: u8,
}

/// Why no proposal (or no pixel) came out of a box: the box or the image, never
/// a fault of the program.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TuneError {
    #[error("the box {x},{y},{w},{h} leaves the {width}x{height} image")]
    BoxOutside {
        x: i32,
        y: i32,
        w: i32,
        h: i32,
        width: i32,
        height: i32,
    },
    #[error("the box {x},{y},{w},{h} is empty: give w, h > 0 and x, y >= 0")]
    EmptyBox { x: i32, y: i32, w: i32, h: i32 },
    #[error("the pixel ({x}, {y}) is outside the {width}x{height} image")]
    PixelOutside {
        x: i32,
        y: i32,
        width: i32,
        height: i32,
    },
    #[error(
        "only {0} saturated pixels (S >= 60, V >= 40) in the box: draw it around a \
         coloured marker"
    )]
    TooFewSaturated(usize),
    #[error("the proposal accepts no blob in the box")]
    NoBlob,
    #[error(
        "class name `{0}`: use 1 to 64 letters, digits, `_`, `-` or `.` (it is pasted \
         into the config)"
    )]
    BadName(String),
    #[error("the pixel buffer holds {got} bytes, a {width}x{height} BGR image needs {need}")]
    BadImage {
        got: usize,
        need: usize,
        width: i32,
        height: i32,
    },
}

/// Checks a class name for the `[[vision.classes]]` lines (it is quoted there).
pub fn check_class_name(name: &str) -> Result<(), TuneError> {
    let ok = (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if ok {
        Ok(())
    } else {
        Err(TuneError::BadName(name.to_string()))
    }
}

fn check_image(bgr: &[u8], w: i32, h: i32) -> Result<(), TuneError> {
    let need = (w.max(0) as usize) * (h.max(0) as usize) * 3;
    if bgr.len() < need || w <= 0 || h <= 0 {
        return Err(TuneError::BadImage {
            got: bgr.len(),
            need,
            width: w,
            height: h,
        });
    }
    Ok(())
}

/// One pixel: its BGR and its HSV as the tracker sees it (OpenCV's 8-bit
/// convention: H 0..179 in 2 deg units, S and V 0..255).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelHsv {
    pub bgr: [u8; 3],
    pub hsv: [u8; 3],
}

/// The pixel at `(x, y)` of `bgr` (packed, `w x h`).
pub fn pixel(bgr: &[u8], w: i32, h: i32, x: i32, y: i32) -> Result<PixelHsv, TuneError> {
    check_image(bgr, w, h)?;
    if x < 0 || y < 0 || x >= w || y >= h {
        return Err(TuneError::PixelOutside {
            x,
            y,
            width: w,
            height: h,
        });
    }
    let i = ((y * w + x) * 3) as usize;
    let (b, g, r) = (bgr[i], bgr[i + 1], bgr[i + 2]);
    let (hh, s, v) = bgr_to_hsv(b, g, r);
    Ok(PixelHsv {
        bgr: [b, g, r],
        hsv: [hh, s, v],
    })
}

/// A proposal and what it accepts on the snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    pub class: ColorClassConfig,
    /// Pixels of the marker in the box (the largest accepted blob).
    pub area_px: u32,
    /// Centroid of that blob on the snapshot.
    pub x_px: f64,
    pub y_px: f64,
}

/// Parses `x,y,w,h`.
pub fn parse_box(s: &str) -> anyhow::Result<(i32, i32, i32, i32)> {
    let v: Vec<i32> = s
        .split(',')
        .map(|p| p.trim().parse::<i32>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--box `{s}`: give x,y,w,h in pixels"))?;
    if v.len() != 4 || v[2] <= 0 || v[3] <= 0 || v[0] < 0 || v[1] < 0 {
        bail!("--box `{s}`: give x,y,w,h in pixels with w, h > 0");
    }
    Ok((v[0], v[1], v[2], v[3]))
}

/// Proposes a class from the pixels of `bgr` (packed, `w x h`) inside the box.
/// The marker's pixels are the saturated ones (S >= 60, V >= 40) of the box; its
/// hue range is the central 96 % of their hues around the circular mean, widened
/// by `hue_margin`; S and V minimums sit below the marker's 2nd percentiles.
pub fn propose(
    bgr: &[u8],
    w: i32,
    h: i32,
    bbox: (i32, i32, i32, i32),
    name: &str,
    hue_margin: u8,
) -> Result<Proposal, TuneError> {
    let (bx, by, bw, bh) = bbox;
    check_class_name(name)?;
    check_image(bgr, w, h)?;
    if bw <= 0 || bh <= 0 || bx < 0 || by < 0 {
        return Err(TuneError::EmptyBox {
            x: bx,
            y: by,
            w: bw,
            h: bh,
        });
    }
    if bx.saturating_add(bw) > w || by.saturating_add(bh) > h {
        return Err(TuneError::BoxOutside {
            x: bx,
            y: by,
            w: bw,
            h: bh,
            width: w,
            height: h,
        });
    }
    let mut hsv = Vec::new();
    for y in by..by + bh {
        for x in bx..bx + bw {
            let i = ((y * w + x) * 3) as usize;
            let (hh, s, v) = bgr_to_hsv(bgr[i], bgr[i + 1], bgr[i + 2]);
            if s >= 60 && v >= 40 {
                hsv.push((hh, s, v));
            }
        }
    }
    if hsv.len() < 8 {
        return Err(TuneError::TooFewSaturated(hsv.len()));
    }
    // Circular mean of hue (0..180 is 0..360 deg).
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for (hh, _, _) in &hsv {
        let a = (*hh as f64) * 2.0f64.to_radians();
        sx += a.cos();
        sy += a.sin();
    }
    let mean = (sy.atan2(sx).to_degrees() / 2.0).rem_euclid(180.0);
    let mut dev: Vec<f64> = hsv
        .iter()
        .map(|(hh, _, _)| {
            let d = *hh as f64 - mean;
            (d + 90.0).rem_euclid(180.0) - 90.0
        })
        .collect();
    dev.sort_by(f64::total_cmp);
    let pct = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let lo = pct(&dev, 0.02) - hue_margin as f64;
    let hi = pct(&dev, 0.98) + hue_margin as f64;
    let wrap = |x: f64| (x.round() as i32).rem_euclid(180) as u8;
    let (hue_min, hue_max) = (wrap(mean + lo), wrap(mean + hi));
    let mut s: Vec<f64> = hsv.iter().map(|p| p.1 as f64).collect();
    let mut v: Vec<f64> = hsv.iter().map(|p| p.2 as f64).collect();
    s.sort_by(f64::total_cmp);
    v.sort_by(f64::total_cmp);
    let sat_min = (pct(&s, 0.02) - 25.0).clamp(30.0, 255.0) as u8;
    let val_min = (pct(&v, 0.02) - 30.0).clamp(30.0, 255.0) as u8;
    let mut class = ColorClassConfig::new(name, hue_min, hue_max, 1);
    class.sat_min = sat_min;
    class.val_min = val_min;
    class.min_roundness = 0.0;
    class.min_area_px = 1;
    class.max_area_px = u32::MAX;
    // What the proposal accepts in the box: its largest blob.
    let mut crop = Vec::with_capacity((bw * bh * 3) as usize);
    for y in by..by + bh {
        let i = ((y * w + bx) * 3) as usize;
        crop.extend_from_slice(&bgr[i..i + (bw * 3) as usize]);
    }
    let cfg = TrackerConfig {
        grid_step_px: 1,
        lut_bits: 8,
        ..TrackerConfig::default()
    };
    let mut t = Tracker::new(std::slice::from_ref(&class), &cfg);
    let d = t.process_bgr(&crop, bw, bh);
    let Some(blob) = d.get(name).first().cloned() else {
        return Err(TuneError::NoBlob);
    };
    class.min_area_px = (blob.area_px / 3).max(4);
    class.max_area_px = blob.area_px.saturating_mul(3).max(class.min_area_px + 1);
    class.min_roundness = 0.55;
    Ok(Proposal {
        class,
        area_px: blob.area_px,
        x_px: blob.x_px + bx as f64,
        y_px: blob.y_px + by as f64,
    })
}

impl Proposal {
    /// The `[[vision.classes]]` lines to paste.
    pub fn to_toml(&self) -> String {
        let c = &self.class;
        format!(
            "# tune-colors: marker of {} px at ({:.1}, {:.1})\n\
             [[vision.classes]]\n\
             name = \"{}\"\n\
             hue_min = {}\nhue_max = {}\nsat_min = {}\nval_min = {}\n\
             min_area_px = {}\nmax_area_px = {}\nmin_roundness = {}\nexpected_count = 1\n",
            self.area_px,
            self.x_px,
            self.y_px,
            c.name,
            c.hue_min,
            c.hue_max,
            c.sat_min,
            c.val_min,
            c.min_area_px,
            c.max_area_px,
            c.min_roundness
        )
    }
}

/// The command.
pub fn cli(args: &TuneColorsArgs) -> anyhow::Result<Proposal> {
    let bbox = parse_box(&args.bbox)?;
    check_class_name(&args.class)?;
    let img = opencv::imgcodecs::imread(
        &args.snapshot.to_string_lossy(),
        opencv::imgcodecs::IMREAD_COLOR,
    )?;
    if img.empty() {
        bail!("{}: not an image OpenCV can read", args.snapshot.display());
    }
    let img = if img.is_continuous() {
        img
    } else {
        img.try_clone()?
    };
    let p = propose(
        img.data_bytes()?,
        img.cols(),
        img.rows(),
        bbox,
        &args.class,
        args.hue_margin,
    )?;
    print!("{}", p.to_toml());
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_is_parsed_and_checked() {
        assert_eq!(parse_box("1, 2,30,40").unwrap(), (1, 2, 30, 40));
        assert!(parse_box("1,2,30").is_err());
        assert!(parse_box("1,2,0,4").is_err());
        assert!(parse_box("a,2,3,4").is_err());
    }

    #[test]
    fn a_red_disc_gets_a_range_through_red() {
        // A red disc (hue about 178..2) on sand: the range must wrap.
        let (w, h) = (40, 40);
        let mut px = vec![0u8; (w * h * 3) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                let inside = (x - 20) * (x - 20) + (y - 20) * (y - 20) <= 64;
                let c: [u8; 3] = if !inside {
                    [150, 160, 168]
                } else if x % 2 == 0 {
                    [40, 30, 210]
                } else {
                    [30, 40, 210]
                };
                px[i..i + 3].copy_from_slice(&c);
            }
        }
        let p = propose(&px, w, h, (5, 5, 30, 30), "red", 4).unwrap();
        assert!(p.class.hue_min > p.class.hue_max, "{:?}", p.class);
        assert!(p.class.contains_hsv(0, 200, 200) && p.class.contains_hsv(178, 200, 200));
        assert!(!p.class.contains_hsv(90, 200, 200));
        assert!((p.x_px - 20.0).abs() < 0.5, "{p:?}");
        let e = propose(&px, w, h, (0, 0, 8, 8), "red", 4).unwrap_err();
        assert!(e.to_string().contains("saturated"), "{e}");
        assert_eq!(e, TuneError::TooFewSaturated(0));
        // The box, the name and the pixel are checked, never a panic.
        for (b, want) in [((30, 30, 20, 5), "leaves"), ((0, 0, 0, 5), "empty")] {
            let e = propose(&px, w, h, b, "red", 4).unwrap_err();
            assert!(e.to_string().contains(want), "{e}");
        }
        let e = propose(&px, w, h, (5, 5, 30, 30), "red\"x", 4).unwrap_err();
        assert!(matches!(e, TuneError::BadName(_)), "{e}");
        let e = propose(&px[..10], w, h, (5, 5, 30, 30), "red", 4).unwrap_err();
        assert!(matches!(e, TuneError::BadImage { .. }), "{e}");
        let p = pixel(&px, w, h, 20, 20).unwrap();
        assert_eq!(p.bgr, [40, 30, 210]);
        assert_eq!(p.hsv, [178, 219, 210], "{p:?}");
        assert!(matches!(
            pixel(&px, w, h, 40, 0),
            Err(TuneError::PixelOutside { .. })
        ));
    }
}
