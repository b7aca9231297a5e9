//! The renderer's drawing primitives on a BGR canvas lit by an illumination map:
//! analytically anti-aliased conics (discs, spheres), fiducial tags from their bits,
//! bent limbs as chains, and the floor's value-noise texture. Each draws what it is
//! given in image coordinates; none of them knows the scene or the simulator.

use super::*;

/// A BGR target with its illumination map.
pub(super) struct Canvas<'a> {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) data: &'a mut [u8],
    pub(super) light: &'a [u16],
}

impl Canvas<'_> {
    #[inline]
    pub(super) fn blend(&mut self, u: usize, v: usize, bgr: [f32; 3], alpha: f32) {
        let i = v * self.w + u;
        let l = self.light[i] as f32 / 256.0;
        let px = &mut self.data[i * 3..i * 3 + 3];
        for c in 0..3 {
            let target = (bgr[c] * l).min(255.0);
            let cur = px[c] as f32;
            px[c] = (cur + (target - cur) * alpha).round().clamp(0.0, 255.0) as u8;
        }
    }

    pub(super) fn clip_box(
        &self,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
    ) -> Option<(usize, usize, usize, usize)> {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return None;
        }
        let x0 = x0.floor().max(0.0);
        let y0 = y0.floor().max(0.0);
        let x1 = x1.ceil().min(self.w as f64 - 1.0);
        let y1 = y1.ceil().min(self.h as f64 - 1.0);
        if x0 > x1 || y0 > y1 {
            return None;
        }
        Some((x0 as usize, y0 as usize, x1 as usize, y1 as usize))
    }
}

pub(super) fn bgr_f(c: [u8; 3]) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

/// Coverage of a pixel from the conic's value and gradient there.
#[inline]
pub(super) fn conic_coverage(q: &Matrix3<f64>, u: f64, v: f64) -> (f64, f64) {
    let p0 = q[(0, 0)] * u + q[(0, 1)] * v + q[(0, 2)];
    let p1 = q[(1, 0)] * u + q[(1, 1)] * v + q[(1, 2)];
    let p2 = q[(2, 0)] * u + q[(2, 1)] * v + q[(2, 2)];
    let val = u * p0 + v * p1 + p2;
    let g = 2.0 * p0.hypot(p1);
    if g <= 0.0 {
        return (if val < 0.0 { 1.0 } else { 0.0 }, val);
    }
    ((0.5 - val / g).clamp(0.0, 1.0), val)
}

pub(super) fn draw_conic(
    canvas: &mut Canvas,
    q: &Matrix3<f64>,
    bbox: (f64, f64, f64, f64),
    bgr: [u8; 3],
    shade: Option<&dyn Fn(f64, f64) -> f32>,
) {
    let Some((x0, y0, x1, y1)) = canvas.clip_box(bbox.0, bbox.1, bbox.2, bbox.3) else {
        return;
    };
    let color = bgr_f(bgr);
    for v in y0..=y1 {
        for u in x0..=x1 {
            let (cov, _) = conic_coverage(q, u as f64, v as f64);
            if cov <= 0.0 {
                continue;
            }
            let c = match shade {
                Some(f) => {
                    let s = f(u as f64, v as f64);
                    [color[0] * s, color[1] * s, color[2] * s]
                }
                None => color,
            };
            canvas.blend(u, v, c, cov as f32);
        }
    }
}

/// Bounding box of projected points around a horizontal circle, padded.
pub(super) fn circle_bbox(
    cam: &PinholeCamera,
    c: Vec2,
    r: f64,
    h: f64,
) -> Option<(f64, f64, f64, f64)> {
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for k in 0..24 {
        let p = c + Vec2::from_angle(k as f64 * std::f64::consts::PI / 12.0) * (r * 1.05);
        let (u, v) = cam.project([p.x, p.y, h])?;
        b = (b.0.min(u), b.1.min(v), b.2.max(u), b.3.max(v));
    }
    Some((b.0 - 2.0, b.1 - 2.0, b.2 + 2.0, b.3 + 2.0))
}

pub(super) fn draw_disc(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    d: &PaintedDisc,
    shade: Option<&dyn Fn(f64, f64) -> f32>,
) {
    let (Some(q), Some(bbox)) = (
        cam.disc_conic(d.center_in_world, d.radius_m, d.height_m),
        circle_bbox(cam, d.center_in_world, d.radius_m, d.height_m),
    ) else {
        return;
    };
    draw_conic(canvas, &q, bbox, d.bgr, shade);
}

/// Paper white and print black of a tag, BGR.
pub(super) const TAG_WHITE: f32 = 235.0;

pub(super) const TAG_BLACK: f32 = 25.0;

/// A floor tag, anti-aliased by 4x4 samples per pixel mapped back to the floor.
pub(super) fn draw_tag(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    floor_from_image: &Matrix3<f64>,
    t: &PaintedTag,
) {
    let r = (t.size_m / 2.0 + t.margin_m) * std::f64::consts::SQRT_2;
    let Some(bbox) = circle_bbox(cam, t.center_in_world, r, 0.0) else {
        return;
    };
    let Some((x0, y0, x1, y1)) = canvas.clip_box(bbox.0, bbox.1, bbox.2, bbox.3) else {
        return;
    };
    const S: usize = 4;
    for v in y0..=y1 {
        for u in x0..=x1 {
            let (mut sum, mut hits) = (0.0f32, 0usize);
            for j in 0..S {
                for i in 0..S {
                    let q = Vec2::new(
                        u as f64 + (i as f64 + 0.5) / S as f64 - 0.5,
                        v as f64 + (j as f64 + 0.5) / S as f64 - 0.5,
                    );
                    if let Some(shade) =
                        geometry::apply_homography(floor_from_image, q).and_then(|p| t.shade_at(p))
                    {
                        sum += shade;
                        hits += 1;
                    }
                }
            }
            if hits == 0 {
                continue;
            }
            let g = TAG_BLACK + (TAG_WHITE - TAG_BLACK) * sum / hits as f32;
            canvas.blend(u, v, [g, g, g], hits as f32 / (S * S) as f32);
        }
    }
}

pub(super) fn draw_sphere(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    center: [f64; 3],
    r: f64,
    bgr: [u8; 3],
) {
    let Some(q) = cam.sphere_conic(center, r) else {
        return;
    };
    let Some(bbox) = circle_bbox(cam, Vec2::new(center[0], center[1]), r * 1.3, center[2]) else {
        return;
    };
    let Some((cu, cv)) = conic_center(&q) else {
        return;
    };
    let rad_px = ((bbox.2 - bbox.0) / 2.0 / 1.3).max(1.0);
    // Matte ball: darker towards its rim, symmetric so the centroid is unbiased.
    let shade = move |u: f64, v: f64| -> f32 {
        let rho2 = ((u - cu).powi(2) + (v - cv).powi(2)) / (rad_px * rad_px);
        (1.0 - 0.3 * rho2.min(1.0)) as f32
    };
    draw_conic(canvas, &q, bbox, bgr, Some(&shade));
}

/// A chain of capsules through `(point_in_world, height_m)` with a half-width.
pub(super) fn draw_chain(
    canvas: &mut Canvas,
    cam: &PinholeCamera,
    pts: &[(Vec2, f64)],
    half_width_m: f64,
    bgr: [u8; 3],
) {
    let mut img: Vec<(f64, f64, f64)> = Vec::with_capacity(pts.len());
    for (p, h) in pts {
        let c = cam.to_camera([p.x, p.y, *h]);
        if c[2] <= 1e-6 {
            return;
        }
        let Some((u, v)) = cam.project([p.x, p.y, *h]) else {
            return;
        };
        img.push((u, v, half_width_m * cam.fx / c[2]));
    }
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (u, v, r) in &img {
        b = (
            b.0.min(u - r),
            b.1.min(v - r),
            b.2.max(u + r),
            b.3.max(v + r),
        );
    }
    let Some((x0, y0, x1, y1)) = canvas.clip_box(b.0 - 2.0, b.1 - 2.0, b.2 + 2.0, b.3 + 2.0) else {
        return;
    };
    let color = bgr_f(bgr);
    for v in y0..=y1 {
        for u in x0..=x1 {
            let (pu, pv) = (u as f64, v as f64);
            let mut best = f64::MAX;
            for s in img.windows(2) {
                let (a, bb) = (s[0], s[1]);
                let (dx, dy) = (bb.0 - a.0, bb.1 - a.1);
                let l2 = dx * dx + dy * dy;
                let t = if l2 > 0.0 {
                    (((pu - a.0) * dx + (pv - a.1) * dy) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (qx, qy) = (a.0 + t * dx, a.1 + t * dy);
                let r = a.2 + t * (bb.2 - a.2);
                best = best.min((pu - qx).hypot(pv - qy) - r);
            }
            let cov = (0.5 - best).clamp(0.0, 1.0);
            if cov > 0.0 {
                canvas.blend(u, v, color, cov as f32);
            }
        }
    }
}

/// Sand-like floor texture, about 0.8..1.15.
pub(super) fn floor_texture(x: f64, y: f64, seed: u64) -> f64 {
    let coarse = value_noise(x * 12.0, y * 12.0, seed);
    let fine = value_noise(x * 90.0, y * 90.0, seed ^ 0xABCD);
    let grain = hash2((x * 2000.0) as i64, (y * 2000.0) as i64, seed ^ 0x77);
    0.86 + 0.12 * coarse + 0.08 * fine + 0.06 * grain
}

pub(super) fn hash2(x: i64, y: i64, seed: u64) -> f64 {
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in 0..1.
pub(super) fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let a = hash2(xi, yi, seed);
    let b = hash2(xi + 1, yi, seed);
    let c = hash2(xi, yi + 1, seed);
    let d = hash2(xi + 1, yi + 1, seed);
    (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy
}
