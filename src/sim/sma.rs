//! Thermal and phase model of one SMA spring: Joule heating while its MOSFET is on,
//! convective cooling into the water, and the martensite-austenite transformation
//! with hysteresis, giving the spring's contraction fraction.
//!
//! It owns only the wire's state (temperature, austenite fraction); it must not know
//! about limbs, masks or time other than the step it is given.
//!
//! # Model
//!
//! Lumped (one temperature per spring), energy balance per step:
//!
//! `m c dT/dt = I^2 R(xi) - h A (T - T_water) - m L_latent dxi/dt`
//!
//! with `xi` the austenite fraction (0 = martensite, relaxed; 1 = austenite, fully
//! contracted). Transformation kinetics are the cosine model of Liang and Rogers
//! (1990) with separate heating and cooling curves (hysteresis): on heating `xi`
//! can only grow, toward `xi_A(T) = (1 - cos(pi (T - As)/(Af - As)))/2` between As
//! and Af; on cooling it can only shrink, toward `xi_M(T)` between Mf and Ms.
//! Between the two curves `xi` holds (the minor hysteresis loops of a partial
//! stroke). The latent heat is absorbed on heating and released on cooling.
//!
//! # Parameters (0.008-inch, 90 C "HT" Flexinol actuator spring)
//!
//! | quantity | value | source |
//! |---|---|---|
//! | wire diameter | 0.203 mm (0.008 in) | paper; Dynalloy F1140 |
//! | resistivity martensite / austenite | 80 / 100 uOhm cm | Dynalloy F1140 (Technical Characteristics of Flexinol) |
//! | resistance per length | 24.7 / 30.9 Ohm/m (0.63 / 0.78 Ohm/in) | derived (rho / area); Dynalloy lists 0.8 Ohm/in for 0.008 in |
//! | density | 6450 kg/m^3 | Dynalloy F1140 |
//! | specific heat | 837 J/(kg K) (0.2 cal/g C) | Dynalloy F1140 |
//! | latent heat of transformation | 24.2 kJ/kg (5.78 cal/g) | Dynalloy F1140 |
//! | As, Af (heating) | 88, 98 C | Dynalloy F1140, HT alloy curve (assumed read-off) |
//! | Ms, Mf (cooling) | 72, 62 C | Dynalloy F1140, HT alloy curve (assumed read-off) |
//! | recommended current in air | 610 mA (1 s contraction) | Dynalloy F1140 table |
//! | wire length per spring | 0.20 m | assumed: ~55 coils of 1.17 mm mean diameter (0.054 in outer, paper), an 11 mm closed coil that the limb stretches to a few cm |
//! | drive | 11.4 V pack (charged 3S), 0.12 Ohm pack, 0.10 Ohm MOSFET + wiring per spring | paper (BETAFPV 11.1 V 300 mAh 45C, SQ23xx MOSFETs: tens of mOhm on-resistance); pack and lead resistances assumed |
//! | convection coefficient | 1000 W/(m^2 K) effective | natural convection in still water, Churchill and Chu (1975) for a horizontal cylinder ([`churchill_chu_w_m2_k`]) taken on the coil's envelope (0.054 in, paper) at the wire's mean excess of ~90 K (film ~65 C): ~2600 W/(m^2 K) on the envelope, ~975 spread over the closed coil's wire surface (envelope / wire area 0.374); the ribbed cutouts leave the springs in water ("the water helps ... cooling it faster", paper). A bare 0.2 mm wire would get ~5000 |
//!
//! What set the choice: the paper's gait is sustained, 2.31 cm per iteration at
//! 2.52 s per iteration with every wait, so a spring switched off at the end of
//! one primitive must be relaxed (below Mf, latent heat released) before the
//! next one, ~0.5 s later. With the coefficient above the thermal time constant
//! `m c / (h A)` is ~0.27 s and a spring relaxes in ~0.43 s after even the
//! gait's longest (1.3 s) stroke. The earlier 450 W/(m^2 K) (time constant
//! 0.6 s, relaxing in ~0.9 s) left the springs of the last primitive contracted
//! and made a chained primitive move ~30 % less than one from rest, which the
//! paper's sustained figures contradict.
//!
//! At ~1.9 A (martensite, 4.9 Ohm, eight springs on the pack) the wire dissipates
//! ~18 W; its steady temperature in 20 C water would be ~110 K above the water,
//! enough to pass Af (and its latent heat) in ~0.35 s; the pack then delivers
//! ~15 A, inside its 75C burst rating (22 A). The drive is derived from these
//! parts, not limited: the MOSFETs switch a spring straight onto the pack, and at
//! the 1.0 A an early protocol budget assumed the wire would settle near 60 C,
//! below As, and never contract. docs/protocol.md ("Current budget") quotes the
//! same figures, and `characterize` reports them for any library
//! ([`super::drive`]).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

/// Physical parameters of one spring (see the module table for sources).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmaParams {
    pub diameter_m: f64,
    pub wire_length_m: f64,
    pub resistivity_martensite_ohm_m: f64,
    pub resistivity_austenite_ohm_m: f64,
    pub density_kg_m3: f64,
    pub specific_heat_j_kg_k: f64,
    pub latent_heat_j_kg: f64,
    pub convection_w_m2_k: f64,
    pub as_c: f64,
    pub af_c: f64,
    pub ms_c: f64,
    pub mf_c: f64,
}

impl Default for SmaParams {
    fn default() -> Self {
        Self::flexinol_008_ht()
    }
}

impl SmaParams {
    /// 0.008-inch (0.203 mm) 90 C Flexinol, as in PATRICK's springs.
    pub fn flexinol_008_ht() -> Self {
        Self {
            diameter_m: 0.203e-3,
            wire_length_m: 0.20,
            resistivity_martensite_ohm_m: 80e-8,
            resistivity_austenite_ohm_m: 100e-8,
            density_kg_m3: 6450.0,
            specific_heat_j_kg_k: 837.0,
            latent_heat_j_kg: 24.2e3,
            convection_w_m2_k: 1000.0,
            as_c: 88.0,
            af_c: 98.0,
            ms_c: 72.0,
            mf_c: 62.0,
        }
    }

    pub fn area_m2(&self) -> f64 {
        PI * self.diameter_m * self.diameter_m / 4.0
    }

    pub fn mass_kg(&self) -> f64 {
        self.density_kg_m3 * self.area_m2() * self.wire_length_m
    }

    /// Heat capacity of the wire, J/K.
    pub fn heat_capacity_j_k(&self) -> f64 {
        self.mass_kg() * self.specific_heat_j_kg_k
    }

    /// Convective conductance to the water, W/K.
    pub fn conductance_w_k(&self) -> f64 {
        self.convection_w_m2_k * PI * self.diameter_m * self.wire_length_m
    }

    /// Electrical resistance at austenite fraction `xi`, ohms.
    pub fn resistance_ohm(&self, xi: f64) -> f64 {
        let rho = self.resistivity_martensite_ohm_m
            + xi.clamp(0.0, 1.0)
                * (self.resistivity_austenite_ohm_m - self.resistivity_martensite_ohm_m);
        rho * self.wire_length_m / self.area_m2()
    }

    /// Whether the numbers make a usable model (positive, ordered temperatures).
    pub fn is_valid(&self) -> bool {
        let pos = [
            self.diameter_m,
            self.wire_length_m,
            self.resistivity_martensite_ohm_m,
            self.resistivity_austenite_ohm_m,
            self.density_kg_m3,
            self.specific_heat_j_kg_k,
            self.convection_w_m2_k,
        ];
        pos.iter().all(|v| v.is_finite() && *v > 0.0)
            && self.latent_heat_j_kg.is_finite()
            && self.latent_heat_j_kg >= 0.0
            && self.mf_c < self.ms_c
            && self.as_c < self.af_c
            && self.mf_c < self.as_c
    }

    /// Austenite fraction the heating curve reaches at `t_c`.
    fn xi_heating(&self, t_c: f64) -> f64 {
        cosine_ramp(t_c, self.as_c, self.af_c)
    }

    /// Austenite fraction the cooling curve allows at `t_c`.
    fn xi_cooling(&self, t_c: f64) -> f64 {
        cosine_ramp(t_c, self.mf_c, self.ms_c)
    }
}

/// Natural-convection coefficient of a horizontal cylinder of diameter `d_m`
/// whose surface is `excess_k` above still water at `water_c`, W/(m^2 K):
/// Churchill and Chu (1975), `Nu = (0.6 + 0.387 Ra^(1/6) / (1 + (0.559/Pr)^(9/16))^(8/27))^2`,
/// with water's properties at the film temperature (fits to tabulated values,
/// 20-80 C, within a few per cent).
pub fn churchill_chu_w_m2_k(d_m: f64, excess_k: f64, water_c: f64) -> f64 {
    let film = water_c + 0.5 * excess_k;
    let k = 0.569 + 0.00188 * film - 7.2e-6 * film * film;
    let nu = 1.79e-6 / (1.0 + 0.0337 * film + 0.000221 * film * film);
    let pr = 7.0 * (-0.0205 * (film - 20.0)).exp();
    let beta = 2.07e-4 + 7.2e-6 * (film - 20.0);
    let alpha = nu / pr;
    let ra = 9.81 * beta * excess_k.max(0.0) * d_m.powi(3) / (nu * alpha);
    let nu_d = (0.6
        + 0.387 * ra.powf(1.0 / 6.0) / (1.0 + (0.559 / pr).powf(9.0 / 16.0)).powf(8.0 / 27.0))
    .powi(2);
    nu_d * k / d_m
}

fn cosine_ramp(t: f64, lo: f64, hi: f64) -> f64 {
    if t <= lo {
        0.0
    } else if t >= hi {
        1.0
    } else {
        0.5 * (1.0 - (PI * (t - lo) / (hi - lo)).cos())
    }
}

/// The state of one spring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmaWire {
    pub temperature_c: f64,
    /// Austenite fraction = contraction fraction of the spring's full stroke.
    pub austenite: f64,
}

impl SmaWire {
    /// A relaxed spring at water temperature.
    pub fn at_rest(water_c: f64) -> Self {
        Self {
            temperature_c: water_c,
            austenite: 0.0,
        }
    }

    /// Contraction fraction (0 relaxed, 1 fully contracted).
    pub fn contraction(&self) -> f64 {
        self.austenite
    }

    /// Advances by `dt_s` with `current_a` through the wire (0 when off).
    pub fn step(&mut self, p: &SmaParams, dt_s: f64, current_a: f64, water_c: f64) {
        let c = p.heat_capacity_j_k();
        let g = p.conductance_w_k();
        let power_w = current_a * current_a * p.resistance_ohm(self.austenite);
        // Exact exponential update of the sensible part (stable for any dt).
        let t_inf = water_c + power_w / g;
        let t_old = self.temperature_c;
        let t_new = t_inf + (t_old - t_inf) * (-dt_s.max(0.0) * g / c).exp();
        let xi0 = self.austenite;
        let heating = t_new >= t_old;
        // A fully transformed wire cannot go further the same way (heating a
        // pure austenite, cooling a pure martensite): skip the curve (the result
        // is the same, `max(1, x <= 1)` / `min(0, x >= 0)`).
        let saturated = (heating && xi0 >= 1.0) || (!heating && xi0 <= 0.0);
        let xi_at = |t: f64| {
            if saturated {
                xi0
            } else if heating {
                xi0.max(p.xi_heating(t))
            } else {
                xi0.min(p.xi_cooling(t))
            }
        };
        // Latent heat: the transformation absorbs (heating) or releases (cooling)
        // `L m dxi`, so the end temperature solves `T = t_new - k (xi(T) - xi0)`.
        // The residual is monotone in T between t_old and t_new: bisect.
        let k = p.latent_heat_j_kg * p.mass_kg() / c;
        let xi_new = xi_at(t_new);
        let (t, xi) = if xi_new == xi0 || k == 0.0 {
            (t_new, xi_new)
        } else {
            let (mut lo, mut hi) = if heating {
                (t_old, t_new)
            } else {
                (t_new, t_old)
            };
            // Safeguarded Newton: the residual is smooth inside the ramp and
            // monotone; fall back to bisection whenever a step leaves the bracket.
            let slope = |t: f64| {
                let (a, b) = if heating {
                    (p.as_c, p.af_c)
                } else {
                    (p.mf_c, p.ms_c)
                };
                let on_curve = if heating {
                    p.xi_heating(t) > xi0
                } else {
                    p.xi_cooling(t) < xi0
                };
                if on_curve && t > a && t < b {
                    0.5 * PI / (b - a) * (PI * (t - a) / (b - a)).sin()
                } else {
                    0.0
                }
            };
            let mut t = t_new;
            for _ in 0..30 {
                let r = t - t_new + k * (xi_at(t) - xi0);
                if r.abs() < 1e-9 {
                    break;
                }
                if r > 0.0 {
                    hi = t;
                } else {
                    lo = t;
                }
                let newton = t - r / (1.0 + k * slope(t));
                t = if newton > lo && newton < hi {
                    newton
                } else {
                    0.5 * (lo + hi)
                };
                if hi - lo < 1e-7 {
                    break;
                }
            }
            (t, xi_at(t))
        };
        self.temperature_c = t;
        self.austenite = xi.clamp(0.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WATER: f64 = 20.0;
    const I_ON: f64 = 1.9;

    fn run(w: &mut SmaWire, p: &SmaParams, secs: f64, current: f64) {
        let dt = 0.002;
        for _ in 0..(secs / dt).round() as usize {
            w.step(p, dt, current, WATER);
        }
    }

    #[test]
    fn parameters_match_the_datasheet_orders_of_magnitude() {
        let p = SmaParams::flexinol_008_ht();
        assert!(p.is_valid());
        let r_per_m = p.resistance_ohm(1.0) / p.wire_length_m;
        assert!((r_per_m - 30.9).abs() < 0.5, "{r_per_m}");
        // 0.8 ohm/inch (Dynalloy table) within 5 %.
        assert!((r_per_m * 0.0254 - 0.8).abs() < 0.04);
        let tau = p.heat_capacity_j_k() / p.conductance_w_k();
        assert!(tau > 0.2 && tau < 0.35, "{tau}");
    }

    /// The default convection is the correlation on the coil's envelope spread
    /// over the closed coil's wire surface, at the wire's working excess.
    #[test]
    fn convection_is_churchill_chu_on_the_coil() {
        let p = SmaParams::flexinol_008_ht();
        let outer = 0.054 * 0.0254;
        let mean_coil = outer - p.diameter_m;
        let area_ratio = outer / (PI * mean_coil);
        for excess in [80.0, 100.0] {
            let h = churchill_chu_w_m2_k(outer, excess, WATER) * area_ratio;
            assert!(
                (h / p.convection_w_m2_k - 1.0).abs() < 0.1,
                "{excess} K: {h}"
            );
        }
        // A bare wire in water: several thousand.
        let bare = churchill_chu_w_m2_k(p.diameter_m, 90.0, WATER);
        assert!(bare > 4000.0 && bare < 6500.0, "{bare}");
        // It grows with the excess temperature.
        assert!(
            churchill_chu_w_m2_k(outer, 20.0, WATER) < churchill_chu_w_m2_k(outer, 90.0, WATER)
        );
    }

    /// Switched off after the gait's longest stroke (1.3 s), a spring is relaxed
    /// (below Mf) within the settle tail (0.52 s) that separates two primitives.
    #[test]
    fn relaxes_between_back_to_back_primitives() {
        let p = SmaParams::flexinol_008_ht();
        // In the circuit the current falls to ~1.5 A once the wire is austenite
        // (9.6 V over 6.2 + 0.1 Ohm); 1.6 A is a little hotter than that.
        let mut w = SmaWire::at_rest(WATER);
        run(&mut w, &p, 1.3, 1.6);
        assert_eq!(w.austenite, 1.0);
        run(&mut w, &p, 0.52, 0.0);
        assert_eq!(w.austenite, 0.0, "{w:?}");
        // And the gait's shortest stroke (0.7 s) contracts it fully.
        let mut w = SmaWire::at_rest(WATER);
        run(&mut w, &p, 0.7, I_ON);
        assert!((w.austenite - 1.0).abs() < 1e-9, "{w:?}");
    }

    #[test]
    fn heats_contracts_cools_and_relaxes() {
        let p = SmaParams::flexinol_008_ht();
        let mut w = SmaWire::at_rest(WATER);
        run(&mut w, &p, 0.1, I_ON);
        assert!(w.temperature_c > 40.0 && w.austenite == 0.0, "{w:?}");
        run(&mut w, &p, 1.3, I_ON);
        assert!(w.temperature_c > p.af_c, "{w:?}");
        assert!((w.austenite - 1.0).abs() < 1e-9, "{w:?}");
        run(&mut w, &p, 2.0, 0.0);
        assert!(w.temperature_c < p.mf_c, "{w:?}");
        assert_eq!(w.austenite, 0.0);
        run(&mut w, &p, 10.0, 0.0);
        assert!((w.temperature_c - WATER).abs() < 0.5);
    }

    #[test]
    fn no_current_never_contracts() {
        let p = SmaParams::flexinol_008_ht();
        let mut w = SmaWire::at_rest(WATER);
        run(&mut w, &p, 30.0, 0.0);
        assert_eq!(w, SmaWire::at_rest(WATER));
    }

    #[test]
    fn hysteresis_heating_and_cooling_take_different_paths() {
        // Force the temperature along a ramp: at the same temperature between the
        // two transformation ranges, a spring that came from cold is relaxed and one
        // that came from hot is still contracted.
        let p = SmaParams {
            latent_heat_j_kg: 0.0,
            ..SmaParams::flexinol_008_ht()
        };
        let mid = 80.0; // Ms < 80 < As
        let mut from_cold = SmaWire::at_rest(WATER);
        // Heat to exactly `mid` by a water bath at `mid`.
        for _ in 0..5000 {
            from_cold.step(&p, 0.002, 0.0, mid);
        }
        let mut from_hot = SmaWire {
            temperature_c: 110.0,
            austenite: 1.0,
        };
        for _ in 0..5000 {
            from_hot.step(&p, 0.002, 0.0, mid);
        }
        assert!((from_cold.temperature_c - mid).abs() < 0.1);
        assert!((from_hot.temperature_c - mid).abs() < 0.1);
        assert_eq!(from_cold.austenite, 0.0);
        assert_eq!(from_hot.austenite, 1.0);
        // Sweep a partial loop at 93 C (inside As..Af) from cold: partly contracted,
        // then cool to 75 C (above Ms): it keeps that fraction.
        let mut w = SmaWire::at_rest(WATER);
        for _ in 0..5000 {
            w.step(&p, 0.002, 0.0, 93.0);
        }
        let partial = w.austenite;
        assert!(partial > 0.2 && partial < 0.8, "{partial}");
        for _ in 0..5000 {
            w.step(&p, 0.002, 0.0, 75.0);
        }
        assert!((w.austenite - partial).abs() < 1e-12);
        for _ in 0..5000 {
            w.step(&p, 0.002, 0.0, 64.0);
        }
        assert!(w.austenite < partial);
    }

    #[test]
    fn latent_heat_slows_the_transformation() {
        let with = SmaParams::flexinol_008_ht();
        let without = SmaParams {
            latent_heat_j_kg: 0.0,
            ..with
        };
        let time_to_full = |p: &SmaParams| {
            let mut w = SmaWire::at_rest(WATER);
            let mut t = 0.0;
            while w.austenite < 0.99 && t < 5.0 {
                w.step(p, 0.001, I_ON, WATER);
                t += 0.001;
            }
            t
        };
        let a = time_to_full(&with);
        let b = time_to_full(&without);
        assert!(a > b + 0.05, "{a} vs {b}");
        assert!(a < 1.5, "{a}");
    }
}
