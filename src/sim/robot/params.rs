//! The robot's parameters, `[sim.robot]`: geometry, limb and spring mechanics,
//! friction, drag, noise and the drive, each with the default the calibration
//! to the paper rests on, and the checks a config's values must pass (each
//! refusal names its key).
//!
//! It must not simulate anything: [`super::RobotSim`] reads these.

use serde::{Deserialize, Serialize};

use crate::sim::robot::SPRINGS;
use crate::sim::scene::LIMBS;
use crate::sim::sma::SmaParams;

/// Mechanical, electrical and noise parameters of the robot (`[sim.robot]`).
/// Every field has a documented default; the calibration of the default
/// primitives to the paper's numbers rests on them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotParams {
    /// Hub radius: the paper's robot is 25 cm across with 10 cm limbs.
    pub hub_radius_m: f64,
    pub limb_length_m: f64,
    /// Half the limb's 1.9 cm width (paper).
    pub limb_half_width_m: f64,
    /// In-plane bend angle of a limb of strength 1 with one flank spring fully
    /// contracted (rad).
    pub sweep_gain_rad: f64,
    /// Vertical bend of a fully contracted lift spring (rad, tip up).
    pub lift_gain_rad: f64,
    /// Vertical bend of a fully contracted press spring (rad, tip down) that the
    /// floor turns into normal force.
    pub press_gain_rad: f64,
    /// Normal force per radian of downward bend (N/rad).
    pub press_stiffness_n_per_rad: f64,
    /// Lag of the silicone limb behind its springs (s): elastic, damped by water.
    pub limb_tau_s: f64,
    /// Apparent weight (weight minus buoyancy) carried by each resting tip (N).
    pub tip_rest_normal_n: f64,
    /// Apparent weight carried by the hub (N). The paper's 140 g robot is close to
    /// neutrally buoyant (foam on top); a few grams of apparent mass remain.
    pub hub_normal_n: f64,
    /// Friction coefficient of silicone on the wet tank floor.
    pub friction_mu: f64,
    /// Relative spread (log-normal sigma) of a tip's friction at each touchdown
    /// and of the hub's as it travels: the floor is not uniform.
    pub friction_spread: f64,
    /// Linear water drag on the body (N s/m).
    pub drag_n_s_per_m: f64,
    /// Rotational water drag (N m s/rad).
    pub rot_drag_n_m_s: f64,
    /// Spread (sigma, relative) of limb strength between limbs (manufacturing).
    /// Drawn per seed and normalised to a mean of 1 (the robot's overall gain is a
    /// calibrated constant; the spread is between limbs).
    pub limb_strength_spread: f64,
    /// Spread (sigma, relative) of each spring's stroke (how far its contraction
    /// bends the limb: spring pitch, anchoring in the silicone).
    pub spring_spread: f64,
    /// Spread (sigma, relative) of each spring's electrical resistance (wire
    /// length and crimp resistance); small, but it shifts the heating time.
    pub resistance_spread: f64,
    /// Rotation drift: sigma of the per-robot bias, rad per metre travelled.
    pub drift_rad_per_m: f64,
    /// Process noise on the body velocity, relative to its magnitude.
    pub velocity_noise: f64,
    /// Nominal open-circuit battery voltage (paper: 11.1 V 3S LiPo).
    pub supply_v: f64,
    /// Slow random variation of the pack voltage (sigma, V; time constant 5 s).
    pub supply_noise_v: f64,
    /// Pack internal resistance (ohm).
    pub pack_resistance_ohm: f64,
    /// MOSFET, connector and lead resistance in series with each spring (ohm).
    pub series_resistance_ohm: f64,
    /// Water temperature (C).
    pub water_c: f64,
    /// How far the body centre stays from a tank wall (the limbs hit it first).
    pub wall_clearance_m: f64,
    pub sma: SmaParams,
    /// Each limb's strength written down (a fitted robot, `brittlestar fit-sim`):
    /// used as given instead of the seed's draw with `limb_strength_spread` (not
    /// normalised). Absent (the default): drawn from the seed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limb_strengths: Option<[f64; LIMBS]>,
    /// The robot's own rotation drift (rad per metre travelled) written down.
    /// Absent (the default): drawn from the seed with sigma `drift_rad_per_m`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drift_bias_rad_per_m: Option<f64>,
    /// Each spring's stroke written down, in protocol order (spring `4 limb +
    /// role`, roles lift, press, ccw, cw): how far its contraction bends the
    /// limb, times the limb's strength; used instead of the seed's draw with
    /// `spring_spread`. Absent (the default): drawn.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spring_strokes: Option<[f64; SPRINGS]>,
    /// Each spring's resistance factor written down (times the wire's own, in
    /// protocol order as `spring_strokes`): used instead of the seed's draw
    /// with `resistance_spread`. Absent (the default): drawn.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spring_resistances: Option<[f64; SPRINGS]>,
}

impl Default for RobotParams {
    fn default() -> Self {
        Self {
            hub_radius_m: 0.025,
            limb_length_m: 0.10,
            limb_half_width_m: 0.0095,
            sweep_gain_rad: 0.71,
            lift_gain_rad: 0.6,
            press_gain_rad: 0.5,
            press_stiffness_n_per_rad: 0.6,
            limb_tau_s: 0.08,
            tip_rest_normal_n: 0.004,
            hub_normal_n: 0.05,
            friction_mu: 0.6,
            friction_spread: 0.35,
            drag_n_s_per_m: 0.05,
            rot_drag_n_m_s: 0.0005,
            limb_strength_spread: 0.12,
            spring_spread: 0.04,
            resistance_spread: 0.015,
            drift_rad_per_m: 0.3,
            velocity_noise: 0.25,
            supply_v: 11.4,
            supply_noise_v: 0.2,
            pack_resistance_ohm: 0.12,
            series_resistance_ohm: 0.10,
            water_c: 20.0,
            wall_clearance_m: 0.10,
            sma: SmaParams::flexinol_008_ht(),
            limb_strengths: None,
            drift_bias_rad_per_m: None,
            spring_strokes: None,
            spring_resistances: None,
        }
    }
}

impl RobotParams {
    /// Checks the numbers; the message names the key (`sim.robot.<key>`).
    pub fn validate(&self) -> Result<(), String> {
        self.check().map_err(|(_, m)| m)
    }

    /// [`RobotParams::validate`] with the key within `[sim]` (`robot.<key>`) apart,
    /// for the config's file, line and key.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let pos = [
            ("robot.hub_radius_m", self.hub_radius_m),
            ("robot.limb_length_m", self.limb_length_m),
            ("robot.limb_tau_s", self.limb_tau_s),
            ("robot.friction_mu", self.friction_mu),
            ("robot.hub_normal_n", self.hub_normal_n),
            ("robot.supply_v", self.supply_v),
        ];
        for (k, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err((k, format!("sim.{k} = {v} must be positive")));
            }
        }
        let nonneg = [
            ("robot.sweep_gain_rad", self.sweep_gain_rad),
            ("robot.lift_gain_rad", self.lift_gain_rad),
            ("robot.press_gain_rad", self.press_gain_rad),
            (
                "robot.press_stiffness_n_per_rad",
                self.press_stiffness_n_per_rad,
            ),
            ("robot.tip_rest_normal_n", self.tip_rest_normal_n),
            ("robot.friction_spread", self.friction_spread),
            ("robot.drag_n_s_per_m", self.drag_n_s_per_m),
            ("robot.rot_drag_n_m_s", self.rot_drag_n_m_s),
            ("robot.limb_strength_spread", self.limb_strength_spread),
            ("robot.spring_spread", self.spring_spread),
            ("robot.resistance_spread", self.resistance_spread),
            ("robot.drift_rad_per_m", self.drift_rad_per_m),
            ("robot.velocity_noise", self.velocity_noise),
            ("robot.supply_noise_v", self.supply_noise_v),
            ("robot.pack_resistance_ohm", self.pack_resistance_ohm),
            ("robot.series_resistance_ohm", self.series_resistance_ohm),
            ("robot.wall_clearance_m", self.wall_clearance_m),
        ];
        for (k, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err((k, format!("sim.{k} = {v} must be finite and >= 0")));
            }
        }
        // Per-limb and per-spring factors written down: one rule, (0, 3].
        for (key, values, what) in [
            (
                "robot.limb_strengths",
                self.limb_strengths.as_ref().map(|v| &v[..]),
                "1 is the calibrated limb; one value per limb, limb 0 first",
            ),
            (
                "robot.spring_strokes",
                self.spring_strokes.as_ref().map(|v| &v[..]),
                "1 is the calibrated spring; 20 values, spring 4 limb + role",
            ),
            (
                "robot.spring_resistances",
                self.spring_resistances.as_ref().map(|v| &v[..]),
                "1 is the calibrated spring; 20 values, spring 4 limb + role",
            ),
        ] {
            if let Some((k, v)) = values
                .into_iter()
                .flatten()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v > 0.0 && **v <= MAX_LIMB_STRENGTH))
            {
                return Err((
                    key,
                    format!("sim.{key}[{k}] = {v} must be in (0, {MAX_LIMB_STRENGTH}] ({what})"),
                ));
            }
        }
        if let Some(v) = self.drift_bias_rad_per_m {
            if !v.is_finite() || v.abs() > 10.0 {
                return Err((
                    "robot.drift_bias_rad_per_m",
                    format!("sim.robot.drift_bias_rad_per_m = {v} must be finite, within +-10"),
                ));
            }
        }
        if !self.water_c.is_finite() || self.water_c >= self.sma.mf_c {
            return Err((
                "robot.water_c",
                "sim.robot.water_c must be below the wire's Mf".into(),
            ));
        }
        if !self.sma.is_valid() {
            return Err((
                "robot.sma",
                "sim.robot.sma: parameters must be positive with Mf < Ms, As < Af, Mf < As".into(),
            ));
        }
        Ok(())
    }
}

/// The strongest limb `limb_strengths` accepts (times the calibrated limb).
pub const MAX_LIMB_STRENGTH: f64 = 3.0;
