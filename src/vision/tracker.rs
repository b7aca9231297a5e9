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

use opencv::core::{Mat, CV_8UC3};
use opencv::prelude::*;
use serde::Serialize;

use crate::vision::config::{ColorClassConfig, TrackerConfig};

mod annotate;
mod lut;
pub use lut::{bgr_to_hsv, ColorLut};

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

/// Moments accumulated by the flood fill, in integers, so a blob's moments plainly
/// do not depend on the order its runs were filled in (which depends on where the
/// search seeded it: a track's region or the full grid), and a replay that searched
/// differently gets the same bits. (A 1280x720 frame's largest sum, `sxx`, is about
/// 5e11.)
#[derive(Debug, Clone, Copy)]
struct Moments {
    n: u64,
    sx: i64,
    sy: i64,
    sxx: i64,
    syy: i64,
    sxy: i64,
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl Default for Moments {
    fn default() -> Self {
        Self {
            n: 0,
            sx: 0,
            sy: 0,
            sxx: 0,
            syy: 0,
            sxy: 0,
            x0: i32::MAX,
            y0: i32::MAX,
            x1: i32::MIN,
            y1: i32::MIN,
        }
    }
}

impl Moments {
    /// Adds the pixels `xl..=xr` of row `y` in closed form.
    #[inline]
    fn add_run(&mut self, xl: i32, xr: i32, y: i32) {
        let (a, b, fy) = (i64::from(xl), i64::from(xr), i64::from(y));
        let n = b - a + 1;
        // (a + b) * n is always even.
        let sx = (a + b) * n / 2;
        // sum of j^2 for j in 0..=k
        let s2 = |k: i64| k * (k + 1) * (2 * k + 1) / 6;
        self.n += n as u64;
        self.sx += sx;
        self.sy += fy * n;
        self.sxx += s2(b) - s2(a - 1);
        self.syy += fy * fy * n;
        self.sxy += fy * sx;
        self.x0 = self.x0.min(xl);
        self.x1 = self.x1.max(xr);
        self.y0 = self.y0.min(y);
        self.y1 = self.y1.max(y);
    }

    fn bbox(&self) -> Option<PixelBox> {
        (self.n > 0).then_some(PixelBox {
            x0: self.x0,
            y0: self.y0,
            x1: self.x1,
            y1: self.y1,
        })
    }

    /// Axis ratio times fill ratio of the equivalent ellipse.
    fn roundness(&self) -> f64 {
        let n = self.n as f64;
        if n < 1.0 {
            return 0.0;
        }
        let (mx, my) = (self.sx as f64 / n, self.sy as f64 / n);
        // Each pixel is a unit square: add its own variance 1/12.
        let cxx = self.sxx as f64 / n - mx * mx + 1.0 / 12.0;
        let cyy = self.syy as f64 / n - my * my + 1.0 / 12.0;
        let cxy = self.sxy as f64 / n - mx * my;
        let tr = cxx + cyy;
        let dis = ((cxx - cyy).powi(2) + 4.0 * cxy * cxy).sqrt();
        let (l1, l2) = ((tr + dis) / 2.0, ((tr - dis) / 2.0).max(1e-12));
        let axis = (l2 / l1).sqrt();
        let fill = n / (4.0 * std::f64::consts::PI * (l1 * l2).sqrt());
        axis * fill.min(1.0 / fill)
    }
}

/// Summed per-channel variance above which the background around an edge pixel
/// is not flat (sensor noise of sigma 5 gives 75).
const LOCAL_BG_MAX_VAR: f64 = 300.0;

/// Whether a blob found in a track's region agrees with the track's last blob:
/// area within a factor of two (or 12 px, for small blobs) and roundness within 0.3.
fn agrees_with_track(found: &Detection, last: &Detection) -> bool {
    let (a, b) = (found.area_px as f64, last.area_px as f64);
    let area_ok = (a - b).abs() <= 12.0 || (a / b.max(1.0) >= 0.5 && a / b.max(1.0) <= 2.0);
    area_ok && (found.roundness - last.roundness).abs() <= 0.3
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
    stack: Vec<u32>,
    /// Scratch membership window of the coverage step.
    window: Vec<u8>,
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
            window: Vec::new(),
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
        // Blobs found in a region that do not agree with their track.
        let mut doubtful: Vec<Vec<Detection>> = vec![Vec::new(); n];

        // 1. Regions around the last known blobs.
        let forced = self.cfg.full_search_every_n_frames > 0
            && self
                .frames
                .is_multiple_of(self.cfg.full_search_every_n_frames as u64);
        let had_last = self.last.iter().any(|l| !l.is_empty());
        if had_last && !forced {
            // The same grid step as the full search: a blob that was found by the
            // grid is still wide enough for it; only the area shrinks.
            let step = (self.cfg.grid_step_px as i32).max(1);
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
                    let before = found[c].len();
                    self.scan(img, roi, step, 1u16 << c, &mut found, &mut seen);
                    // A blob in the region must look like the track it continues
                    // (size and shape); one that does not is set aside and the
                    // class gets a full search this frame, so a small decoy near
                    // the old place cannot hold the track.
                    let mut k = before;
                    while k < found[c].len() {
                        if agrees_with_track(&found[c][k], d) {
                            k += 1;
                        } else {
                            doubtful[c].push(found[c].swap_remove(k));
                        }
                    }
                }
            }
            self.last = last;
        }

        // 2. The full grid for every class still short of its count.
        let mut need = 0u16;
        for (c, cls) in self.classes.iter().enumerate() {
            if cls.expected_count == 0
                || found[c].len() < cls.expected_count
                || !doubtful[c].is_empty()
                || !had_last
                || forced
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

        // 3. Expected counts: keep the largest. Doubtful blobs still compete (a
        // marker that really shrank, e.g. half occluded, is still the marker when
        // the full search finds nothing better).
        for (c, cls) in self.classes.iter().enumerate() {
            found[c].append(&mut doubtful[c]);
            // Largest first; ties by position, so the order (and every sum over
            // it downstream, e.g. the calibration's fit) does not depend on where
            // the search started: a replay of one frame gives the same bits.
            found[c].sort_by(|a, b| {
                b.area_px
                    .cmp(&a.area_px)
                    .then(a.y_px.total_cmp(&b.y_px))
                    .then(a.x_px.total_cmp(&b.x_px))
            });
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
            let Some(bbox) = mom.bbox() else { continue };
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
                (mom.sx as f64 / mom.n as f64, mom.sy as f64 / mom.n as f64)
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
    /// Span filling: each row run is extended left and right, and only the rows
    /// above and below the run (one pixel wider, for 8-connectivity) are searched for
    /// new runs, so a pixel is classified about once and stamp-checked about thrice.
    fn flood(&mut self, img: Img, x: i32, y: i32, c: usize) -> (Moments, u32) {
        self.gen += 1;
        let gen = self.gen;
        self.gen_class.push(c as u8);
        let bit = 1u16 << c;
        let (w, h) = (img.w, img.h);
        let wu = w as usize;
        let data = img.data;
        let lut = &self.lut;
        let stamps = &mut self.stamps;
        let is_class = |i: usize| -> bool {
            let d = &data[i * 3..i * 3 + 3];
            lut.classify(d[0], d[1], d[2]) & bit != 0
        };
        let mut mom = Moments::default();
        let mut stack = std::mem::take(&mut self.stack);
        stack.clear();
        stack.push((y as usize * wu + x as usize) as u32);
        while let Some(seed) = stack.pop() {
            let seed = seed as usize;
            if stamps[seed] == gen {
                continue;
            }
            let (sx, py) = ((seed % wu) as i32, (seed / wu) as i32);
            let row = py as usize * wu;
            let mut xl = sx;
            while xl > 0 && stamps[row + xl as usize - 1] != gen && is_class(row + xl as usize - 1)
            {
                xl -= 1;
            }
            let mut xr = sx;
            while xr < w - 1
                && stamps[row + xr as usize + 1] != gen
                && is_class(row + xr as usize + 1)
            {
                xr += 1;
            }
            for s in &mut stamps[row + xl as usize..=row + xr as usize] {
                *s = gen;
            }
            mom.add_run(xl, xr, py);
            for ny in [py - 1, py + 1] {
                if ny < 0 || ny >= h {
                    continue;
                }
                let nrow = ny as usize * wu;
                let mut nx = (xl - 1).max(0);
                let end = (xr + 1).min(w - 1);
                while nx <= end {
                    let i = nrow + nx as usize;
                    if stamps[i] != gen && is_class(i) {
                        stack.push(i as u32);
                        // Skip the rest of this run: its seed will extend over it.
                        nx += 1;
                        while nx <= end
                            && stamps[nrow + nx as usize] != gen
                            && is_class(nrow + nx as usize)
                        {
                            nx += 1;
                        }
                    }
                    nx += 1;
                }
            }
        }
        self.stack = stack;
        (mom, gen)
    }

    /// Centroid with boundary pixels weighted by their estimated coverage: interior
    /// pixels count 1; blob pixels on its edge and outside pixels touching it count
    /// their unmixed fraction of the blob colour against the background ring.
    fn coverage_centroid(
        &mut self,
        img: Img,
        mom: &Moments,
        bbox: PixelBox,
        gen: u32,
    ) -> (f64, f64) {
        let binary = (mom.sx as f64 / mom.n as f64, mom.sy as f64 / mom.n as f64);
        let (w, h) = (img.w, img.h);
        let pad = 2;
        let b = PixelBox {
            x0: (bbox.x0 - pad).max(0),
            y0: (bbox.y0 - pad).max(0),
            x1: (bbox.x1 + pad).min(w - 1),
            y1: (bbox.y1 + pad).min(h - 1),
        };
        // Membership of the window with a 1-pixel zero border: 1 in the blob.
        let (bw, bh) = (b.width() as usize + 2, b.height() as usize + 2);
        let mut win = std::mem::take(&mut self.window);
        win.clear();
        win.resize(bw * bh, 0);
        for y in b.y0..=b.y1 {
            let row = y as usize * w as usize;
            let wrow = (y - b.y0 + 1) as usize * bw + 1;
            for x in b.x0..=b.x1 {
                if self.stamps[row + x as usize] == gen {
                    win[wrow + (x - b.x0) as usize] = 1;
                }
            }
        }
        let mut interior = [0f64; 3];
        let mut n_interior = 0usize;
        let mut all = [0f64; 3];
        let mut ring = [0f64; 3];
        let mut n_ring = 0usize;
        let (mut ix, mut iy) = (0.0, 0.0);
        // First pass: colour statistics.
        for y in b.y0..=b.y1 {
            let wy = (y - b.y0 + 1) as usize;
            for x in b.x0..=b.x1 {
                let k = wy * bw + (x - b.x0 + 1) as usize;
                let p = img.px(x, y);
                if win[k] == 1 {
                    for c in 0..3 {
                        all[c] += p[c] as f64;
                    }
                    if win[k - 1] != 0 && win[k + 1] != 0 && win[k - bw] != 0 && win[k + bw] != 0 {
                        win[k] = 2; // interior
                        for c in 0..3 {
                            interior[c] += p[c] as f64;
                        }
                        n_interior += 1;
                        ix += x as f64;
                        iy += y as f64;
                    }
                } else if x == b.x0 || x == b.x1 || y == b.y0 || y == b.y1 {
                    for c in 0..3 {
                        ring[c] += p[c] as f64;
                    }
                    n_ring += 1;
                }
            }
        }
        let result = (|| {
            if n_ring == 0 {
                return binary;
            }
            let m = if n_interior >= 3 {
                interior.map(|v| v / n_interior as f64)
            } else {
                all.map(|v| v / mom.n as f64)
            };
            let ring_bg = ring.map(|v| v / n_ring as f64);
            // Outside pixels touching the blob are marked 3; the rest (0) are the
            // unmixed background.
            for y in b.y0..=b.y1 {
                let wy = (y - b.y0 + 1) as usize;
                for x in b.x0..=b.x1 {
                    let k = wy * bw + (x - b.x0 + 1) as usize;
                    if win[k] == 0 {
                        let touch = [k - bw - 1, k - bw, k - bw + 1, k - 1, k + 1]
                            .into_iter()
                            .chain([k + bw - 1, k + bw, k + bw + 1])
                            .any(|j| win[j] == 1 || win[j] == 2);
                        if touch {
                            win[k] = 3;
                        }
                    }
                }
            }
            let (mut sx, mut sy, mut sw) = (ix, iy, n_interior as f64);
            // Second pass: edge pixels (blob edge, and outside pixels touching the
            // blob), each unmixed against the background around it, not the whole
            // ring's mean: over a dark-to-light edge of the floor that mean is wrong
            // on both sides. Where the local background is not flat either, the
            // pixel counts by membership (the binary centroid's rule).
            for y in b.y0..=b.y1 {
                let wy = (y - b.y0 + 1) as usize;
                for x in b.x0..=b.x1 {
                    let k = wy * bw + (x - b.x0 + 1) as usize;
                    let member = match win[k] {
                        1 => 1.0,
                        3 => 0.0,
                        _ => continue,
                    };
                    let (mut acc, mut acc2, mut cnt) = ([0f64; 3], 0f64, 0usize);
                    for yy in (y - 2).max(b.y0)..=(y + 2).min(b.y1) {
                        let wyy = (yy - b.y0 + 1) as usize;
                        for xx in (x - 2).max(b.x0)..=(x + 2).min(b.x1) {
                            if win[wyy * bw + (xx - b.x0 + 1) as usize] != 0 {
                                continue;
                            }
                            let q = img.px(xx, yy);
                            for c in 0..3 {
                                acc[c] += q[c] as f64;
                                acc2 += (q[c] as f64) * (q[c] as f64);
                            }
                            cnt += 1;
                        }
                    }
                    let (bg, flat) = if cnt >= 2 {
                        let bg = acc.map(|v| v / cnt as f64);
                        let var = acc2 / cnt as f64 - bg.iter().map(|v| v * v).sum::<f64>();
                        (bg, var <= LOCAL_BG_MAX_VAR)
                    } else {
                        (ring_bg, true)
                    };
                    let dir = [m[0] - bg[0], m[1] - bg[1], m[2] - bg[2]];
                    let den = dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2];
                    let f = if flat && den >= 400.0 {
                        let p = img.px(x, y);
                        (((p[0] as f64 - bg[0]) * dir[0]
                            + (p[1] as f64 - bg[1]) * dir[1]
                            + (p[2] as f64 - bg[2]) * dir[2])
                            / den)
                            .clamp(0.0, 1.0)
                    } else {
                        // Too little contrast to unmix, or no flat background to
                        // unmix against: membership is the honest answer.
                        member
                    };
                    sx += f * x as f64;
                    sy += f * y as f64;
                    sw += f;
                }
            }
            if sw <= 0.0 {
                return binary;
            }
            (sx / sw, sy / sw)
        })();
        self.window = win;
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::config::default_classes;
    use opencv::core::{Point, Scalar, Vec3b, CV_8UC3};
    use opencv::imgproc;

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
    fn span_fill_matches_opencv_components_on_awkward_shapes() {
        let mut m = disc_frame(200, 160, &[]);
        let red = Scalar::new(40.0, 40.0, 210.0, 0.0);
        // A U, a ring and a diagonal staircase (8-connected only).
        let pts: Vec<Point> = vec![
            Point::new(20, 20),
            Point::new(20, 120),
            Point::new(80, 120),
            Point::new(80, 20),
        ];
        let poly: opencv::core::Vector<Point> = pts.into_iter().collect();
        imgproc::polylines(&mut m, &poly, false, red, 7, imgproc::LINE_8, 0).unwrap();
        imgproc::circle(&mut m, Point::new(140, 60), 25, red, 6, imgproc::LINE_8, 0).unwrap();
        for k in 0..30 {
            let p = Point::new(100 + k, 130 + k / 2);
            imgproc::line(&mut m, p, p, red, 1, imgproc::LINE_8, 0).unwrap();
        }
        let mut classes = default_classes();
        classes[0].min_roundness = 0.0;
        classes[0].expected_count = 0;
        classes[0].min_area_px = 1;
        let cfg = TrackerConfig {
            lut_bits: 8,
            grid_step_px: 1,
            subpixel: false,
            ..TrackerConfig::default()
        };
        let mut t = Tracker::new(&classes, &cfg);
        let d = t.process(&m).unwrap();
        let mut ours: Vec<(u32, f64, f64)> = d
            .get("marker_red")
            .iter()
            .map(|b| (b.area_px, b.x_px, b.y_px))
            .collect();
        // The reference: OpenCV's 8-connected components of the same class mask.
        let bytes = m.data_bytes().unwrap();
        let mask_v: Vec<u8> = bytes
            .chunks_exact(3)
            .map(|p| {
                if t.lut().classify(p[0], p[1], p[2]) & 1 != 0 {
                    255
                } else {
                    0
                }
            })
            .collect();
        let mask = Mat::new_rows_cols_with_data(160, 200, &mask_v).unwrap();
        let (mut labels, mut stats, mut cents) = (Mat::default(), Mat::default(), Mat::default());
        let n = imgproc::connected_components_with_stats(
            &mask,
            &mut labels,
            &mut stats,
            &mut cents,
            8,
            opencv::core::CV_32S,
        )
        .unwrap();
        let mut want: Vec<(u32, f64, f64)> = (1..n)
            .map(|i| {
                (
                    *stats.at_2d::<i32>(i, imgproc::CC_STAT_AREA).unwrap() as u32,
                    *cents.at_2d::<f64>(i, 0).unwrap(),
                    *cents.at_2d::<f64>(i, 1).unwrap(),
                )
            })
            .collect();
        ours.sort_by_key(|b| b.0);
        want.sort_by_key(|b| b.0);
        assert_eq!(ours.len(), want.len(), "{ours:?} vs {want:?}");
        for (a, b) in ours.iter().zip(&want) {
            assert_eq!(a.0, b.0);
            assert!(
                (a.1 - b.1).abs() < 1e-9 && (a.2 - b.2).abs() < 1e-9,
                "{a:?} vs {b:?}"
            );
        }
    }

    /// A frame drawn by 16x16 supersampling: each sub-sample takes the colour of
    /// the first disc that covers it, else the background at its position.
    fn supersampled(
        w: i32,
        h: i32,
        background: impl Fn(f64, f64) -> [u8; 3],
        discs: &[(f64, f64, f64, [u8; 3])],
    ) -> Mat {
        let mut data = vec![0u8; (w * h * 3) as usize];
        const N: i32 = 16;
        for y in 0..h {
            for x in 0..w {
                let near = discs.iter().any(|(cx, cy, r, _)| {
                    (x as f64 - cx).abs() <= r + 1.0 && (y as f64 - cy).abs() <= r + 1.0
                });
                let mut acc = [0f64; 3];
                let samples = if near { N } else { 1 };
                for j in 0..samples {
                    for i in 0..samples {
                        let (sx, sy) = if near {
                            (
                                x as f64 - 0.5 + (i as f64 + 0.5) / N as f64,
                                y as f64 - 0.5 + (j as f64 + 0.5) / N as f64,
                            )
                        } else {
                            (x as f64, y as f64)
                        };
                        let c = discs
                            .iter()
                            .find(|(cx, cy, r, _)| (sx - cx).powi(2) + (sy - cy).powi(2) <= r * r)
                            .map(|d| d.3)
                            .unwrap_or_else(|| background(sx, sy));
                        for k in 0..3 {
                            acc[k] += c[k] as f64;
                        }
                    }
                }
                let i = ((y * w + x) * 3) as usize;
                for k in 0..3 {
                    data[i + k] = (acc[k] / (samples * samples) as f64).round() as u8;
                }
            }
        }
        Mat::new_rows_cols_with_data(h, w * 3, &data)
            .unwrap()
            .reshape(3, h)
            .unwrap()
            .try_clone()
            .unwrap()
    }

    /// A tracker of the default classes, a grey floor and the goal's yellow.
    /// A background colour at a pixel.
    type Paint = fn(f64, f64) -> [u8; 3];

    fn goal_scene() -> (Tracker, Paint, [u8; 3]) {
        let t = Tracker::new(&default_classes(), &TrackerConfig::default());
        (t, |_, _| [150, 160, 168], [20, 215, 215])
    }

    #[test]
    fn a_small_decoy_in_the_region_does_not_hold_the_track() {
        // The case: a large yellow disc at (100, 100); then three frames with
        // a small yellow disc (r = 4 px) at (112, 100), near the old place, and the
        // real large disc at (300, 200). The goal class expects one blob.
        let (mut t, floor, yellow) = goal_scene();
        let first = supersampled(400, 300, floor, &[(100.0, 100.0, 12.7, yellow)]);
        let d = t.process(&first).unwrap();
        let g = d.get("goal");
        assert_eq!(g.len(), 1);
        assert!((g[0].x_px - 100.0).abs() < 0.1, "{g:?}");
        let next = supersampled(
            400,
            300,
            floor,
            &[(112.0, 100.0, 4.0, yellow), (300.0, 200.0, 12.7, yellow)],
        );
        for k in 0..3 {
            let d = t.process(&next).unwrap();
            let g = d.get("goal");
            assert_eq!(g.len(), 1, "frame {k}: {g:?}");
            assert!(
                (g[0].x_px - 300.0).abs() < 0.1 && (g[0].y_px - 200.0).abs() < 0.1,
                "frame {k}: the decoy held the track: {g:?}"
            );
            assert!(g[0].area_px > 450, "frame {k}: {g:?}");
        }
        // Once the track is on the real disc, the region search keeps it (no full
        // search needed).
        let d = t.process(&next).unwrap();
        assert!((d.get("goal")[0].x_px - 300.0).abs() < 0.1);
    }

    #[test]
    fn a_marker_that_really_shrinks_is_still_found() {
        let (mut t, floor, yellow) = goal_scene();
        t.process(&supersampled(
            300,
            200,
            floor,
            &[(100.0, 100.0, 12.0, yellow)],
        ))
        .unwrap();
        let d = t
            .process(&supersampled(
                300,
                200,
                floor,
                &[(102.0, 100.0, 5.0, yellow)],
            ))
            .unwrap();
        assert!(
            d.full_search,
            "a blob that does not agree forces a full search"
        );
        let g = d.get("goal");
        assert_eq!(g.len(), 1, "{g:?}");
        assert!((g[0].x_px - 102.0).abs() < 0.1, "{g:?}");
    }

    #[test]
    fn a_background_edge_under_a_marker_does_not_bias_its_centroid() {
        // The case: a disc of r = 10 px at x = 100.3 over a dark-to-light
        // edge of the floor at x = 100 (was found at 100.68).
        let classes = default_classes();
        let red = [40u8, 40, 210];
        for (name, bg) in [
            (
                "edge",
                Box::new(|x: f64, _: f64| {
                    if x < 100.0 {
                        [45u8, 50, 55]
                    } else {
                        [190, 200, 205]
                    }
                }) as Box<dyn Fn(f64, f64) -> [u8; 3]>,
            ),
            (
                "edge light-to-dark",
                Box::new(|x: f64, _: f64| {
                    if x < 100.0 {
                        [190u8, 200, 205]
                    } else {
                        [45, 50, 55]
                    }
                }),
            ),
            ("uniform", Box::new(|_: f64, _: f64| [150u8, 160, 168])),
        ] {
            for (cx, cy) in [(100.3, 80.0), (99.6, 80.4), (100.0, 79.75)] {
                let mut t = Tracker::new(&classes, &TrackerConfig::default());
                let m = supersampled(200, 160, &bg, &[(cx, cy, 10.0, red)]);
                let d = t.process(&m).unwrap();
                let r = d.get("marker_red");
                assert_eq!(r.len(), 1, "{name}: {r:?}");
                let e = (r[0].x_px - cx).hypot(r[0].y_px - cy);
                let limit = if name == "uniform" { 0.02 } else { 0.08 };
                assert!(
                    e <= limit,
                    "{name} at ({cx}, {cy}): found ({:.3}, {:.3}), error {e:.3} px",
                    r[0].x_px,
                    r[0].y_px
                );
            }
        }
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
