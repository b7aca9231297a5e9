//! The tank's moving light, for the renderer ([`crate::sim::raster`]): the camera
//! section's `preset` (`"clean"` or `"realistic"`) and its two time-varying
//! effects, caustics (bright moving ridges that the rippled surface focuses onto
//! the floor, robot and markers: a multiplicative light field over floor
//! coordinates) and specular glints (small bright, near-white spots where the
//! surface mirrors the lamps: they drift, fade in and out, and wash out whatever
//! they fall on). Vignetting and the static light gradient stay in `raster`.
//!
//! Everything here is a pure function of the seed and the frame's time `t_s`: two
//! renders of the same snapshot are equal. It paints light only; it must not know
//! what is in the scene.

use serde::{Deserialize, Serialize};

use crate::geometry::Vec2;
use crate::sim::scenario::SplitMix;

/// How the camera section's light effects default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LightPreset {
    /// No caustics and no glints (unless configured).
    #[default]
    Clean,
    /// Caustics and glints at their realistic settings (`CausticConfig::realistic`
    /// and `GlintConfig::realistic`, unless configured).
    Realistic,
}

impl LightPreset {
    pub fn as_str(self) -> &'static str {
        match self {
            LightPreset::Clean => "clean",
            LightPreset::Realistic => "realistic",
        }
    }
}

/// `[camera.caustics]`: the moving light network on the floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CausticConfig {
    /// Peak-to-mean brightening of a ridge (0: none; the field's mean is 1).
    pub strength: f64,
    /// Size of one cell of the network on the floor.
    pub cell_m: f64,
    /// How fast the pattern travels over the floor.
    pub speed_m_s: f64,
}

impl CausticConfig {
    pub fn realistic() -> Self {
        Self {
            strength: 0.35,
            cell_m: 0.07,
            speed_m_s: 0.04,
        }
    }
}

impl Default for CausticConfig {
    fn default() -> Self {
        Self::realistic()
    }
}

/// `[camera.glints]`: specular highlights of the water surface, in the image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GlintConfig {
    /// Glints alive at any time (each fades in and out over its lifetime).
    pub count: u32,
    /// Radius of a glint's core (Gaussian sigma is half of it).
    pub radius_px: f64,
    /// Peak blend towards white, 0..1.
    pub intensity: f64,
    /// How long one glint lives.
    pub lifetime_s: f64,
    /// How fast a glint drifts across the image.
    pub speed_px_s: f64,
}

impl GlintConfig {
    pub fn realistic() -> Self {
        Self {
            count: 14,
            radius_px: 3.0,
            intensity: 0.9,
            lifetime_s: 0.5,
            speed_px_s: 40.0,
        }
    }
}

impl Default for GlintConfig {
    fn default() -> Self {
        Self::realistic()
    }
}

/// The effective effects of a camera section: the configured ones, else the preset's.
pub fn effective(
    preset: LightPreset,
    caustics: Option<CausticConfig>,
    glints: Option<GlintConfig>,
) -> (Option<CausticConfig>, Option<GlintConfig>) {
    let (c, g) = match preset {
        LightPreset::Clean => (caustics, glints),
        LightPreset::Realistic => (
            Some(caustics.unwrap_or_else(CausticConfig::realistic)),
            Some(glints.unwrap_or_else(GlintConfig::realistic)),
        ),
    };
    (
        c.filter(|c| c.strength > 0.0),
        g.filter(|g| g.count > 0 && g.intensity > 0.0),
    )
}

/// Checks the values; the message names the key.
pub fn validate(c: Option<&CausticConfig>, g: Option<&GlintConfig>) -> Result<(), String> {
    if let Some(c) = c {
        if !(c.strength.is_finite() && (0.0..=1.0).contains(&c.strength)) {
            return Err("caustics.strength must be within 0..=1".into());
        }
        if !(c.cell_m.is_finite() && c.cell_m >= 0.005) {
            return Err("caustics.cell_m must be >= 0.005 m".into());
        }
        if !(c.speed_m_s.is_finite() && c.speed_m_s >= 0.0) {
            return Err("caustics.speed_m_s must be >= 0".into());
        }
    }
    if let Some(g) = g {
        if g.count > 1000 {
            return Err("glints.count must be <= 1000".into());
        }
        if !(g.radius_px.is_finite() && (0.3..=50.0).contains(&g.radius_px)) {
            return Err("glints.radius_px must be within 0.3..=50".into());
        }
        if !(g.intensity.is_finite() && (0.0..=1.0).contains(&g.intensity)) {
            return Err("glints.intensity must be within 0..=1".into());
        }
        if !(g.lifetime_s.is_finite() && g.lifetime_s >= 0.01) {
            return Err("glints.lifetime_s must be >= 0.01 s".into());
        }
        if !(g.speed_px_s.is_finite() && g.speed_px_s >= 0.0) {
            return Err("glints.speed_px_s must be >= 0".into());
        }
    }
    Ok(())
}

/// Output pixels between two nodes of the caustic grid.
const GRID_PX: usize = 8;

/// The caustic field, sampled on a coarse grid of the output frame and
/// interpolated bilinearly (its ridges are tens of pixels wide).
pub struct Caustics {
    cfg: CausticConfig,
    /// Floor point of each grid node (`None`: off the floor, unlit by caustics).
    nodes: Vec<Option<Vec2>>,
    nw: usize,
    nh: usize,
    /// Wave directions and phases of the two interfering fields.
    waves: [[(Vec2, f64); 3]; 2],
    /// Mean of the raw field, so that the light's mean stays 1.
    mean: f64,
}

impl Caustics {
    /// `floor_of(u, v)`: the floor point an output pixel sees.
    pub fn new(
        cfg: CausticConfig,
        w: usize,
        h: usize,
        seed: u64,
        floor_of: impl Fn(f64, f64) -> Option<Vec2>,
    ) -> Self {
        let nw = w.div_ceil(GRID_PX) + 1;
        let nh = h.div_ceil(GRID_PX) + 1;
        let nodes = (0..nh)
            .flat_map(|j| (0..nw).map(move |i| (i, j)))
            .map(|(i, j)| floor_of((i * GRID_PX) as f64, (j * GRID_PX) as f64))
            .collect();
        let mut rng = SplitMix(seed ^ 0xC4A5_71C5_0F1E_1D00);
        let mut wave = || {
            let a = rng.next_f64() * std::f64::consts::TAU;
            (Vec2::from_angle(a), rng.next_f64() * std::f64::consts::TAU)
        };
        let waves = [[wave(), wave(), wave()], [wave(), wave(), wave()]];
        let mut c = Self {
            cfg,
            nodes,
            nw,
            nh,
            waves,
            mean: 0.0,
        };
        // The raw field's mean over a patch of floor and a few instants.
        let (mut s, mut n) = (0.0, 0usize);
        for k in 0..4096 {
            let p = Vec2::new((k % 64) as f64 * 0.011, (k / 64) as f64 * 0.013);
            s += c.raw(p, (k % 7) as f64 * 0.37);
            n += 1;
        }
        c.mean = s / n as f64;
        c
    }

    /// The raw field in 0..1 at a floor point: bright thin ridges where either of
    /// two interfering wave sums crosses zero.
    fn raw(&self, p: Vec2, t: f64) -> f64 {
        let k = std::f64::consts::TAU / self.cfg.cell_m;
        let omega = k * self.cfg.speed_m_s;
        let mut best = 0.0f64;
        for (f, field) in self.waves.iter().enumerate() {
            let mut s = 0.0;
            for (i, (d, ph)) in field.iter().enumerate() {
                // Slightly different wavelengths and speeds per wave, so the
                // network changes shape as it moves.
                let kk = k * (0.8 + 0.15 * i as f64 + 0.1 * f as f64);
                s += (kk * (d.x * p.x + d.y * p.y) - omega * (1.0 + 0.3 * i as f64) * t + ph).sin();
            }
            let ridge = (1.0 - (s / 3.0).abs()).powi(6);
            best = best.max(ridge);
        }
        best
    }

    /// Multiplies the BGR frame `out` (`w x h`, the size given to `new`) by the
    /// light at time `t_s`.
    pub fn apply(&self, out: &mut [u8], w: usize, h: usize, t_s: f64) {
        let gain: Vec<f32> = self
            .nodes
            .iter()
            .map(|n| match n {
                Some(p) => (1.0 + self.cfg.strength * (self.raw(*p, t_s) - self.mean) * 2.0)
                    .max(0.2) as f32,
                None => 1.0,
            })
            .collect();
        let mut row = vec![0f32; self.nw];
        for v in 0..h {
            let j = (v / GRID_PX).min(self.nh - 2);
            let fy = (v - j * GRID_PX) as f32 / GRID_PX as f32;
            for (i, r) in row.iter_mut().enumerate() {
                let a = gain[j * self.nw + i];
                let b = gain[(j + 1) * self.nw + i];
                *r = a + (b - a) * fy;
            }
            let line = &mut out[v * w * 3..(v + 1) * w * 3];
            for (u, px) in line.chunks_exact_mut(3).enumerate() {
                let i = (u / GRID_PX).min(self.nw - 2);
                let fx = (u - i * GRID_PX) as f32 / GRID_PX as f32;
                let g = row[i] + (row[i + 1] - row[i]) * fx;
                for c in px.iter_mut() {
                    *c = (*c as f32 * g).round().min(255.0) as u8;
                }
            }
        }
    }
}

/// The glints: `count` slots, each living `lifetime_s` at a seeded place and
/// drift, then reborn elsewhere; slots are staggered in time.
pub struct Glints {
    cfg: GlintConfig,
    seed: u64,
}

impl Glints {
    pub fn new(cfg: GlintConfig, seed: u64) -> Self {
        Self {
            cfg,
            seed: seed ^ 0x6E11_75EE_D5A1_7000,
        }
    }

    /// Where each glint is at `t_s` and how bright: `(u, v, peak blend)`.
    pub fn at(&self, t_s: f64, w: usize, h: usize) -> Vec<(f64, f64, f64)> {
        let life = self.cfg.lifetime_s;
        (0..self.cfg.count as u64)
            .filter_map(|k| {
                let stagger = k as f64 / self.cfg.count as f64 * life;
                let age_total = t_s + stagger;
                let epoch = (age_total / life).floor();
                let age = age_total - epoch * life;
                let mut rng = SplitMix(
                    self.seed
                        ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                        ^ (epoch as i64 as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93),
                );
                let u0 = rng.next_f64() * w as f64;
                let v0 = rng.next_f64() * h as f64;
                let dir = Vec2::from_angle(rng.next_f64() * std::f64::consts::TAU);
                let peak = self.cfg.intensity * (0.5 + 0.5 * rng.next_f64());
                let env = (std::f64::consts::PI * age / life).sin().max(0.0);
                let a = peak * env * env;
                (a > 0.02).then_some((
                    u0 + dir.x * self.cfg.speed_px_s * age,
                    v0 + dir.y * self.cfg.speed_px_s * age,
                    a,
                ))
            })
            .collect()
    }

    /// Blends each glint towards white into the BGR frame `out` (`w x h`).
    pub fn apply(&self, out: &mut [u8], w: usize, h: usize, t_s: f64) {
        let sigma = self.cfg.radius_px / 2.0;
        let reach = (sigma * 3.0).ceil() as isize;
        for (gu, gv, a) in self.at(t_s, w, h) {
            let (cu, cv) = (gu.round() as isize, gv.round() as isize);
            for y in (cv - reach).max(0)..=(cv + reach).min(h as isize - 1) {
                for x in (cu - reach).max(0)..=(cu + reach).min(w as isize - 1) {
                    let d2 = (x as f64 - gu).powi(2) + (y as f64 - gv).powi(2);
                    let f = (a * (-d2 / (2.0 * sigma * sigma)).exp()) as f32;
                    if f < 0.004 {
                        continue;
                    }
                    let i = (y as usize * w + x as usize) * 3;
                    for c in &mut out[i..i + 3] {
                        let cur = *c as f32;
                        *c = (cur + (255.0 - cur) * f).round().min(255.0) as u8;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_preset_fills_only_what_is_not_configured() {
        assert_eq!(effective(LightPreset::Clean, None, None), (None, None));
        let (c, g) = effective(LightPreset::Realistic, None, None);
        assert_eq!(c, Some(CausticConfig::realistic()));
        assert_eq!(g, Some(GlintConfig::realistic()));
        let off = CausticConfig {
            strength: 0.0,
            ..CausticConfig::realistic()
        };
        let (c, g) = effective(LightPreset::Realistic, Some(off), None);
        assert_eq!(c, None, "strength 0 turns caustics off");
        assert!(g.is_some());
        let (c, _) = effective(LightPreset::Clean, Some(CausticConfig::realistic()), None);
        assert!(c.is_some(), "configured caustics apply without the preset");
    }

    #[test]
    fn caustics_move_keep_their_mean_and_are_seeded() {
        let (w, h) = (160, 120);
        let floor = |u: f64, v: f64| Some(Vec2::new(u * 0.002, v * 0.002));
        let a = Caustics::new(CausticConfig::realistic(), w, h, 3, floor);
        let b = Caustics::new(CausticConfig::realistic(), w, h, 3, floor);
        let grey = vec![100u8; w * h * 3];
        let (mut f0, mut f1, mut g0) = (grey.clone(), grey.clone(), grey.clone());
        a.apply(&mut f0, w, h, 0.0);
        a.apply(&mut f1, w, h, 0.5);
        b.apply(&mut g0, w, h, 0.0);
        assert_eq!(f0, g0, "same seed, same light");
        assert_ne!(f0, f1, "the pattern moves");
        let mean = f0.iter().map(|v| *v as f64).sum::<f64>() / f0.len() as f64;
        assert!((mean - 100.0).abs() < 12.0, "mean light {mean}");
        let (lo, hi) = (f0.iter().min().unwrap(), f0.iter().max().unwrap());
        assert!(*hi >= 125 && *lo <= 95, "ridges and troughs: {lo}..{hi}");
    }

    #[test]
    fn glints_fade_drift_and_wash_out_to_white() {
        let g = Glints::new(GlintConfig::realistic(), 9);
        let (w, h) = (320, 240);
        let now = g.at(0.2, w, h);
        assert!(!now.is_empty() && now.len() <= 14);
        assert_ne!(now, g.at(0.25, w, h), "they move");
        assert_eq!(now, g.at(0.2, w, h), "and are a function of time");
        let mut f = vec![40u8; w * h * 3];
        g.apply(&mut f, w, h, 0.2);
        assert!(*f.iter().max().unwrap() > 180, "a bright core");
    }
}
