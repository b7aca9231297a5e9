//! The colour-marker tracker: BGR pixels in, per-class blobs (area, bounding box,
//! sub-pixel centroid, roundness) out.
//!
//! How it is fast: a 3-D lookup table maps a quantised BGR triple straight to a
//! bitmask of every class it belongs to (CMVision's trick, with the HSV boxes of all
//! classes folded into one table at build time), so one read classifies a pixel
//! for all classes at once. The frame is not classified in full: a coarse grid scan
//! (every k-th pixel of every k-th row) finds seeds, and each seed grows by a
//! full-resolution flood fill into its connected component; pixels flooded once
//! are stamped so the other seeds of the same blob cost nothing. Blobs seen in the
//! last frame are looked for first in a region around their last place; the full
//! grid runs only when some class is still short of its expected count.
//!
//! How it is accurate: the centroid weights boundary pixels by their estimated
//! coverage, from a linear mix of the blob's interior colour and the surrounding
//! background colour, so anti-aliased or blurred edges pull it the right way.
//!
//! It must not know where markers are in the world; that is calibration's job.

use opencv::core::{Mat, Point, Rect as CvRect, Scalar, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

use crate::vision::config::{ColorClassConfig, TrackerConfig};

/// A tracker failure (a frame it cannot read).
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    #[error("frame is not 8-bit BGR (type {0}); convert it to CV_8UC3 first")]
    NotBgr(i32),
    #[error("frame is empty")]
    Empty,
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// An axis-aligned pixel rectangle (inclusive `x0..=x1`, `y0..=y1`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PixelBox {
    pub x0: i32,
    pub y0: i32,
    pub x1: i32,
    pub y1: i32,
}

impl PixelBox {
    pub fn contains(&self, x: i32, y: i32) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
    pub fn width(&self) -> i32 {
        self.x1 - self.x0 + 1
    }
    pub fn height(&self) -> i32 {
        self.y1 - self.y0 + 1
    }
}

/// One blob of one class.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Detection {
    /// Sub-pixel centroid (integer values are pixel centres, as in OpenCV).
    pub x_px: f64,
    pub y_px: f64,
    /// Pixels classified into the blob.
    pub area_px: u32,
    pub bbox: PixelBox,
    /// 0..1, 1 for a perfect disc (axis ratio times fill ratio of its ellipse).
    pub roundness: f64,
}

/// The blobs of one class in one frame, largest first.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassDetections {
    pub name: String,
    pub blobs: Vec<Detection>,
    /// The configured expected count (0: any).
    pub expected: usize,
}

/// All classes' blobs in one frame, in config order.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Detections {
    pub classes: Vec<ClassDetections>,
    /// Whether this frame needed the full-frame grid search.
    pub full_search: bool,
}

impl Detections {
    pub fn get(&self, name: &str) -> &[Detection] {
        self.classes
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.blobs.as_slice())
            .unwrap_or(&[])
    }

    pub fn total(&self) -> usize {
        self.classes.iter().map(|c| c.blobs.len()).sum()
    }
}

/// BGR -> HSV exactly as OpenCV's 8-bit `cvtColor(COLOR_BGR2HSV)` computes it
/// (same fixed-point tables), H in 0..=179.
pub fn bgr_to_hsv(b: u8, g: u8, r: u8) -> (u8, u8, u8) {
    const SHIFT: i32 = 12;
    let (b, g, r) = (b as i32, g as i32, r as i32);
    let v = b.max(g).max(r);
    let vmin = b.min(g).min(r);
    let diff = v - vmin;
    let sdiv = if v == 0 {
        0
    } else {
        ((255 << SHIFT) as f64 / v as f64).round() as i32
    };
    let hdiv = if diff == 0 {
        0
    } else {
        ((180 << SHIFT) as f64 / (6.0 * diff as f64)).round() as i32
    };
    let s = (diff * sdiv + (1 << (SHIFT - 1))) >> SHIFT;
    let h = if v == r {
        g - b
    } else if v == g {
        b - r + 2 * diff
    } else {
        r - g + 4 * diff
    };
    let mut h = (h * hdiv + (1 << (SHIFT - 1))) >> SHIFT;
    if h < 0 {
        h += 180;
    }
    (h.clamp(0, 255) as u8, s.clamp(0, 255) as u8, v as u8)
}

/// BGR -> class bitmask lookup table with `bits` bits per channel.
#[derive(Debug, Clone)]
pub struct ColorLut {
    bits: u32,
    shift: u32,
    table: Vec<u16>,
}

impl ColorLut {
    /// Folds the HSV boxes of all classes into one table; each cell is classified
    /// by the colour at its centre.
    pub fn build(classes: &[ColorClassConfig], bits: u32) -> Self {
        let bits = bits.clamp(4, 8);
        let shift = 8 - bits;
        let n = 1usize << bits;
        let half = if shift > 0 { 1u32 << (shift - 1) } else { 0 };
        let center = |q: usize| ((q as u32) << shift | half).min(255) as u8;
        let mut table = vec![0u16; n * n * n];
        for bq in 0..n {
            for gq in 0..n {
                for rq in 0..n {
                    let (h, s, v) = bgr_to_hsv(center(bq), center(gq), center(rq));
                    let mut m = 0u16;
                    for (k, c) in classes.iter().enumerate().take(16) {
                        if c.contains_hsv(h, s, v) {
                            m |= 1 << k;
                        }
                    }
                    table[(bq << (2 * bits)) | (gq << bits) | rq] = m;
                }
            }
        }
        Self { bits, shift, table }
    }

    #[inline(always)]
    pub fn classify(&self, b: u8, g: u8, r: u8) -> u16 {
        let i = ((b as usize >> self.shift) << (2 * self.bits))
            | ((g as usize >> self.shift) << self.bits)
            | (r as usize >> self.shift);
        // The table has exactly 2^(3 bits) entries, so `i` is always in range.
        self.table[i]
    }
}

/// Moments accumulated by the flood fill.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: u64,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
    bbox: Option<PixelBox>,
}

impl Moments {
    #[inline]
    fn add(&mut self, x: i32, y: i32) {
        let (fx, fy) = (x as f64, y as f64);
        self.n += 1;
        self.sx += fx;
        self.sy += fy;
        self.sxx += fx * fx;
        self.syy += fy * fy;
        self.sxy += fx * fy;
        self.bbox = Some(match self.bbox {
            None => PixelBox {
                x0: x,
                y0: y,
                x1: x,
                y1: y,
            },
            Some(b) => PixelBox {
                x0: b.x0.min(x),
                y0: b.y0.min(y),
                x1: b.x1.max(x),
                y1: b.y1.max(y),
            },
        });
    }

    /// Axis ratio times fill ratio of the equivalent ellipse.
    fn roundness(&self) -> f64 {
        let n = self.n as f64;
        if n < 1.0 {
            return 0.0;
        }
        let (mx, my) = (self.sx / n, self.sy / n);
        // Each pixel is a unit square: add its own variance 1/12.
        let cxx = self.sxx / n - mx * mx + 1.0 / 12.0;
        let cyy = self.syy / n - my * my + 1.0 / 12.0;
        let cxy = self.sxy / n - mx * my;
        let tr = cxx + cyy;
        let dis = ((cxx - cyy).powi(2) + 4.0 * cxy * cxy).sqrt();
        let (l1, l2) = ((tr + dis) / 2.0, ((tr - dis) / 2.0).max(1e-12));
        let axis = (l2 / l1).sqrt();
        let fill = n / (4.0 * std::f64::consts::PI * (l1 * l2).sqrt());
        axis * fill.min(1.0 / fill)
    }
}

/// A borrowed BGR frame.
#[derive(Clone, Copy)]
struct Img<'a> {
    data: &'a [u8],
    w: i32,
    h: i32,
}

impl Img<'_> {
    #[inline(always)]
    fn px(&self, x: i32, y: i32) -> [u8; 3] {
        let i = (y as usize * self.w as usize + x as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// The tracker: build once from the classes; call [`Tracker::process`] per frame.
pub struct Tracker {
    classes: Vec<ColorClassConfig>,
    cfg: TrackerConfig,
    lut: ColorLut,
    /// Detections of the previous frame, per class (the regions searched first).
    last: Vec<Vec<Detection>>,
    frames: u64,
    /// Per pixel: the flood generation that last visited it.
    stamps: Vec<u32>,
    gen: u32,
    /// Class of each generation since `frame_gen0`.
    gen_class: Vec<u8>,
    frame_gen0: u32,
    stack: Vec<(i32, i32)>,
    size: (i32, i32),
}

impl Tracker {
    pub fn new(classes: &[ColorClassConfig], cfg: &TrackerConfig) -> Self {
        Self {
            lut: ColorLut::build(classes, cfg.lut_bits),
            classes: classes.to_vec(),
            cfg: cfg.clone(),
            last: vec![Vec::new(); classes.len()],
            frames: 0,
            stamps: Vec::new(),
            gen: 0,
            gen_class: Vec::new(),
            frame_gen0: 0,
            stack: Vec::new(),
            size: (0, 0),
        }
    }

    pub fn classes(&self) -> &[ColorClassConfig] {
        &self.classes
    }

    pub fn lut(&self) -> &ColorLut {
        &self.lut
    }

    /// Forgets the last positions: the next frame is searched in full.
    pub fn reset(&mut self) {
        for l in &mut self.last {
            l.clear();
        }
    }

    /// Tracks one BGR frame.
    pub fn process(&mut self, image: &Mat) -> Result<Detections, TrackerError> {
        if image.empty() {
            return Err(TrackerError::Empty);
        }
        if image.typ() != CV_8UC3 {
            return Err(TrackerError::NotBgr(image.typ()));
        }
        let (w, h) = (image.cols(), image.rows());
        if image.is_continuous() {
            Ok(self.process_bgr(image.data_bytes()?, w, h))
        } else {
            let c = image.try_clone()?;
            Ok(self.process_bgr(c.data_bytes()?, w, h))
        }
    }

    /// Tracks a packed BGR buffer of `w * h * 3` bytes.
    pub fn process_bgr(&mut self, data: &[u8], w: i32, h: i32) -> Detections {
        let img = Img { data, w, h };
        if data.len() < (w.max(0) as usize) * (h.max(0) as usize) * 3 || w <= 0 || h <= 0 {
            return self.empty_detections(true);
        }
        if self.size != (w, h) {
            self.size = (w, h);
            self.stamps = vec![0; (w * h) as usize];
            self.gen = 0;
            self.reset();
        }
        if self.gen > u32::MAX - 1_000_000 {
            self.stamps.iter_mut().for_each(|s| *s = 0);
            self.gen = 0;
        }
        self.frame_gen0 = self.gen + 1;
        self.gen_class.clear();
        self.frames += 1;

        let n = self.classes.len();
        let mut found: Vec<Vec<Detection>> = vec![Vec::new(); n];
        let mut seen: Vec<Vec<PixelBox>> = vec![Vec::new(); n];

        // 1. Regions around the last known blobs.
        let forced = self.cfg.full_search_every_n_frames > 0
            && self.frames % self.cfg.full_search_every_n_frames as u64 == 0;
        let had_last = self.last.iter().any(|l| !l.is_empty());
        if had_last && !forced {
            let step = (self.cfg.grid_step_px as i32 / 2).max(1);
            let margin = self.cfg.roi_margin_px as i32;
            let last = std::mem::take(&mut self.last);
            for (c, dets) in last.iter().enumerate() {
                for d in dets {
                    let roi = PixelBox {
                        x0: (d.bbox.x0 - margin).max(0),
                        y0: (d.bbox.y0 - margin).max(0),
                        x1: (d.bbox.x1 + margin).min(w - 1),
                        y1: (d.bbox.y1 + margin).min(h - 1),
                    };
                    self.scan(img, roi, step, 1u16 << c, &mut found, &mut seen);
                }
            }
            self.last = last;
        }

        // 2. The full grid for every class still short of its count.
        let mut need = 0u16;
        for (c, cls) in self.classes.iter().enumerate() {
            if cls.expected_count == 0 || found[c].len() < cls.expected_count || !had_last || forced
            {
                need |= 1 << c;
            }
        }
        let full = need != 0;
        if full {
            let k = self.cfg.grid_step_px.max(1) as i32;
            let all = PixelBox {
                x0: k / 2,
                y0: k / 2,
                x1: w - 1,
                y1: h - 1,
            };
            self.scan(img, all, k, need, &mut found, &mut seen);
        }

        // 3. Expected counts: keep the largest.
        for (c, cls) in self.classes.iter().enumerate() {
            found[c].sort_by_key(|d| std::cmp::Reverse(d.area_px));
            if cls.expected_count > 0 {
                found[c].truncate(cls.expected_count);
            }
        }
        self.last = found.clone();
        Detections {
            classes: self
                .classes
                .iter()
                .zip(found)
                .map(|(cls, blobs)| ClassDetections {
                    name: cls.name.clone(),
                    blobs,
                    expected: cls.expected_count,
                })
                .collect(),
            full_search: full,
        }
    }

    fn empty_detections(&self, full: bool) -> Detections {
        Detections {
            classes: self
                .classes
                .iter()
                .map(|c| ClassDetections {
                    name: c.name.clone(),
                    blobs: Vec::new(),
                    expected: c.expected_count,
                })
                .collect(),
            full_search: full,
        }
    }

    /// Scans `area` every `step` pixels for seeds of the classes in `mask`.
    fn scan(
        &mut self,
        img: Img,
        area: PixelBox,
        step: i32,
        mask: u16,
        found: &mut [Vec<Detection>],
        seen: &mut [Vec<PixelBox>],
    ) {
        let w = img.w as usize;
        let mut y = area.y0;
        while y <= area.y1 {
            let row = &img.data[y as usize * w * 3..(y as usize + 1) * w * 3];
            let mut x = area.x0;
            while x <= area.x1 {
                let i = x as usize * 3;
                let m = self.lut.classify(row[i], row[i + 1], row[i + 2]) & mask;
                if m != 0 {
                    self.seed(img, x, y, m, found, seen);
                }
                x += step;
            }
            y += step;
        }
    }

    #[cold]
    fn seed(
        &mut self,
        img: Img,
        x: i32,
        y: i32,
        mut m: u16,
        found: &mut [Vec<Detection>],
        seen: &mut [Vec<PixelBox>],
    ) {
        while m != 0 {
            let c = m.trailing_zeros() as usize;
            m &= m - 1;
            let st = self.stamps[(y * img.w + x) as usize];
            if st >= self.frame_gen0
                && self.gen_class.get((st - self.frame_gen0) as usize) == Some(&(c as u8))
            {
                continue;
            }
            if seen[c].iter().any(|b| b.contains(x, y)) {
                continue;
            }
            let (mom, gen) = self.flood(img, x, y, c);
            let Some(bbox) = mom.bbox else { continue };
            seen[c].push(bbox);
            let cls = &self.classes[c];
            let area = mom.n.min(u32::MAX as u64) as u32;
            if area < cls.min_area_px || area > cls.max_area_px {
                continue;
            }
            let roundness = mom.roundness();
            if roundness < cls.min_roundness {
                continue;
            }
            let (cx, cy) = if self.cfg.subpixel {
                self.coverage_centroid(img, &mom, bbox, gen)
            } else {
                (mom.sx / mom.n as f64, mom.sy / mom.n as f64)
            };
            found[c].push(Detection {
                x_px: cx,
                y_px: cy,
                area_px: area,
                bbox,
                roundness,
            });
        }
    }

    /// 8-connected flood fill of class `c` from `(x, y)`, stamping visited pixels.
    fn flood(&mut self, img: Img, x: i32, y: i32, c: usize) -> (Moments, u32) {
        self.gen += 1;
        let gen = self.gen;
        self.gen_class.push(c as u8);
        let bit = 1u16 << c;
        let (w, h) = (img.w, img.h);
        let mut mom = Moments::default();
        self.stack.clear();
        self.stamps[(y * w + x) as usize] = gen;
        self.stack.push((x, y));
        while let Some((px, py)) = self.stack.pop() {
            mom.add(px, py);
            for dy in -1..=1 {
                let ny = py + dy;
                if ny < 0 || ny >= h {
                    continue;
                }
                for dx in -1..=1 {
                    let nx = px + dx;
                    if nx < 0 || nx >= w || (dx == 0 && dy == 0) {
                        continue;
                    }
                    let i = (ny * w + nx) as usize;
                    if self.stamps[i] == gen {
                        continue;
                    }
                    let [b, g, r] = img.px(nx, ny);
                    if self.lut.classify(b, g, r) & bit != 0 {
                        self.stamps[i] = gen;
                        self.stack.push((nx, ny));
                    }
                }
            }
        }
        (mom, gen)
    }

    /// Centroid with boundary pixels weighted by their estimated coverage.
    fn coverage_centroid(&self, img: Img, mom: &Moments, bbox: PixelBox, gen: u32) -> (f64, f64) {
        let binary = (mom.sx / mom.n as f64, mom.sy / mom.n as f64);
        let (w, h) = (img.w, img.h);
        let pad = 2;
        let b = PixelBox {
            x0: (bbox.x0 - pad).max(0),
            y0: (bbox.y0 - pad).max(0),
            x1: (bbox.x1 + pad).min(w - 1),
            y1: (bbox.y1 + pad).min(h - 1),
        };
        let inside = |x: i32, y: i32| -> bool {
            x >= 0 && y >= 0 && x < w && y < h && self.stamps[(y * w + x) as usize] == gen
        };
        let mut interior = [0f64; 3];
        let mut n_interior = 0usize;
        let mut all = [0f64; 3];
        let mut ring = [0f64; 3];
        let mut n_ring = 0usize;
        let mut edges: Vec<(i32, i32, [u8; 3])> = Vec::with_capacity(64);
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for y in b.y0..=b.y1 {
            for x in b.x0..=b.x1 {
                let p = img.px(x, y);
                if inside(x, y) {
                    for c in 0..3 {
                        all[c] += p[c] as f64;
                    }
                    if inside(x - 1, y) && inside(x + 1, y) && inside(x, y - 1) && inside(x, y + 1)
                    {
                        for c in 0..3 {
                            interior[c] += p[c] as f64;
                        }
                        n_interior += 1;
                        sx += x as f64;
                        sy += y as f64;
                        sw += 1.0;
                    } else {
                        edges.push((x, y, p));
                    }
                } else {
                    let on_frame = x == b.x0 || x == b.x1 || y == b.y0 || y == b.y1;
                    if on_frame {
                        for c in 0..3 {
                            ring[c] += p[c] as f64;
                        }
                        n_ring += 1;
                    }
                    let near = (-1..=1).any(|dy| (-1..=1).any(|dx| inside(x + dx, y + dy)));
                    if near {
                        edges.push((x, y, p));
                    }
                }
            }
        }
        if n_ring == 0 {
            return binary;
        }
        let m = if n_interior >= 3 {
            interior.map(|v| v / n_interior as f64)
        } else {
            all.map(|v| v / mom.n as f64)
        };
        let bg = ring.map(|v| v / n_ring as f64);
        let dir = [m[0] - bg[0], m[1] - bg[1], m[2] - bg[2]];
        let den = dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2];
        if den < 400.0 {
            // Too little contrast to unmix: the binary centroid is the honest answer.
            return binary;
        }
        for (x, y, p) in edges {
            let f = ((p[0] as f64 - bg[0]) * dir[0]
                + (p[1] as f64 - bg[1]) * dir[1]
                + (p[2] as f64 - bg[2]) * dir[2])
                / den;
            let f = f.clamp(0.0, 1.0);
            sx += f * x as f64;
            sy += f * y as f64;
            sw += f;
        }
        if sw <= 0.0 {
            return binary;
        }
        (sx / sw, sy / sw)
    }

    /// A copy of `image` with every detection drawn and labelled.
    pub fn annotate(&self, image: &Mat, dets: &Detections) -> Result<Mat, TrackerError> {
        let mut out = image.try_clone()?;
        for cls in &dets.classes {
            let color = self
                .classes
                .iter()
                .position(|c| c.name == cls.name)
                .map(label_color)
                .unwrap_or(Scalar::new(255.0, 255.0, 255.0, 0.0));
            for d in &cls.blobs {
                let c = Point::new(d.x_px.round() as i32, d.y_px.round() as i32);
                let r = ((d.area_px as f64 / std::f64::consts::PI).sqrt() + 4.0) as i32;
                imgproc::circle(&mut out, c, r, Scalar::all(0.0), 3, imgproc::LINE_AA, 0)?;
                imgproc::circle(&mut out, c, r, color, 1, imgproc::LINE_AA, 0)?;
                imgproc::line(
                    &mut out,
                    Point::new(c.x - 3, c.y),
                    Point::new(c.x + 3, c.y),
                    color,
                    1,
                    imgproc::LINE_8,
                    0,
                )?;
                imgproc::line(
                    &mut out,
                    Point::new(c.x, c.y - 3),
                    Point::new(c.x, c.y + 3),
                    color,
                    1,
                    imgproc::LINE_8,
                    0,
                )?;
                imgproc::rectangle(
                    &mut out,
                    CvRect::new(d.bbox.x0, d.bbox.y0, d.bbox.width(), d.bbox.height()),
                    color,
                    1,
                    imgproc::LINE_8,
                    0,
                )?;
                let label = format!("{} ({:.1}, {:.1})", cls.name, d.x_px, d.y_px);
                let org = Point::new(c.x + r + 3, c.y + 4);
                imgproc::put_text(
                    &mut out,
                    &label,
                    org,
                    imgproc::FONT_HERSHEY_SIMPLEX,
                    0.4,
                    Scalar::all(0.0),
                    3,
                    imgproc::LINE_AA,
                    false,
                )?;
                imgproc::put_text(
                    &mut out,
                    &label,
                    org,
                    imgproc::FONT_HERSHEY_SIMPLEX,
                    0.4,
                    color,
                    1,
                    imgproc::LINE_AA,
                    false,
                )?;
            }
        }
        Ok(out)
    }
}

fn label_color(k: usize) -> Scalar {
    const C: [[f64; 3]; 8] = [
        [255.0, 255.0, 255.0],
        [0.0, 255.0, 255.0],
        [255.0, 255.0, 0.0],
        [255.0, 0.0, 255.0],
        [0.0, 255.0, 0.0],
        [255.0, 128.0, 0.0],
        [0.0, 128.0, 255.0],
        [128.0, 255.0, 128.0],
    ];
    let c = C[k % C.len()];
    Scalar::new(c[0], c[1], c[2], 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::config::default_classes;
    use opencv::core::{Vec3b, CV_8UC3};

    #[test]
    fn hsv_matches_opencv_exactly() {
        let mut colors = Vec::new();
        for b in (0..=255).step_by(15) {
            for g in (0..=255).step_by(17) {
                for r in (0..=255).step_by(13) {
                    colors.push(Vec3b::from([b as u8, g as u8, r as u8]));
                }
            }
        }
        let src = Mat::from_slice(&colors).unwrap().try_clone().unwrap();
        let mut hsv = Mat::default();
        imgproc::cvt_color(&src, &mut hsv, imgproc::COLOR_BGR2HSV, 0).unwrap();
        let want = hsv.data_typed::<Vec3b>().unwrap();
        for (c, w) in colors.iter().zip(want) {
            let got = bgr_to_hsv(c[0], c[1], c[2]);
            assert_eq!([got.0, got.1, got.2], w.0, "bgr {:?}", c.0);
        }
    }

    #[test]
    fn lut_agrees_with_the_classes() {
        let classes = default_classes();
        let lut = ColorLut::build(&classes, 8);
        for (b, g, r) in [
            (40, 40, 210),
            (20, 215, 215),
            (200, 60, 30),
            (150, 160, 168),
            (150, 30, 220),
        ] {
            let (h, s, v) = bgr_to_hsv(b, g, r);
            let m = lut.classify(b, g, r);
            for (k, c) in classes.iter().enumerate() {
                assert_eq!(
                    m & (1 << k) != 0,
                    c.contains_hsv(h, s, v),
                    "{} at {b},{g},{r}",
                    c.name
                );
            }
        }
        assert_eq!(lut.classify(150, 160, 168), 0, "the sand floor is no class");
    }

    fn disc_frame(w: i32, h: i32, discs: &[(f64, f64, f64, [u8; 3])]) -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::new(150.0, 160.0, 168.0, 0.0))
                .unwrap();
        for (x, y, r, c) in discs {
            imgproc::circle(
                &mut m,
                Point::new((*x * 16.0) as i32, (*y * 16.0) as i32),
                (*r * 16.0) as i32,
                Scalar::new(c[0] as f64, c[1] as f64, c[2] as f64, 0.0),
                -1,
                imgproc::LINE_AA,
                4,
            )
            .unwrap();
        }
        m
    }

    #[test]
    fn finds_discs_rejects_lines_and_keeps_expected_counts() {
        let classes = default_classes();
        let mut t = Tracker::new(&classes, &TrackerConfig::default());
        let mut m = disc_frame(
            320,
            240,
            &[
                (50.5, 60.25, 8.0, [40, 40, 210]),
                (200.0, 100.0, 6.0, [20, 215, 215]),
                (250.0, 200.0, 3.0, [20, 215, 215]),
            ],
        );
        // A red line: wrong shape.
        imgproc::line(
            &mut m,
            Point::new(100, 200),
            Point::new(200, 220),
            Scalar::new(40.0, 40.0, 210.0, 0.0),
            3,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        let d = t.process(&m).unwrap();
        let red = d.get("marker_red");
        assert_eq!(red.len(), 1, "{d:?}");
        assert!(
            (red[0].x_px - 50.5).abs() < 0.2 && (red[0].y_px - 60.25).abs() < 0.2,
            "{:?}",
            red[0]
        );
        let goal = d.get("goal");
        assert_eq!(goal.len(), 1, "expected count 1 keeps the largest");
        assert!((goal[0].x_px - 200.0).abs() < 0.2);
        // Second frame: found from the regions, same answer.
        let d2 = t.process(&m).unwrap();
        assert!(!d2.full_search || d2.get("marker_blue").is_empty());
        assert_eq!(d2.get("marker_red"), red);
    }

    #[test]
    fn rejects_non_bgr() {
        let mut t = Tracker::new(&default_classes(), &TrackerConfig::default());
        let grey = Mat::new_rows_cols_with_default(10, 10, opencv::core::CV_8UC1, Scalar::all(0.0))
            .unwrap();
        assert!(matches!(t.process(&grey), Err(TrackerError::NotBgr(_))));
        assert!(matches!(
            t.process(&Mat::default()),
            Err(TrackerError::Empty)
        ));
    }
}
