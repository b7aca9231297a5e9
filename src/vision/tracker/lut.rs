//! The tracker's pixel classifier: OpenCV's exact 8-bit BGR -> HSV, and the
//! 3-D lookup table that maps a quantised BGR triple to the bitmask of every
//! colour class it belongs to (CMVision's trick: one read classifies a pixel
//! for all classes at once).
//!
//! It must not find blobs: [`super::Tracker`] does, with this table.

use crate::vision::config::ColorClassConfig;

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
