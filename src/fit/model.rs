//! The replay model of the fit: a point of the search space as the simulator's
//! [`RobotParams`], each recording replayed on it primitive after primitive from its
//! recorded start ([`replay`]), and the weighted residuals the search minimises.
//! It owns only the mapping and the replay; it must not change the physics, only set
//! [`RobotParams`] fields.

use super::*;

/// The robot at point `x` of the search space, on top of `base`: written-down
/// strengths and drift, and no spring drawn: each spring's resistance and
/// stroke as `x` carries them past [`PARAMS`] (the springs stage), else as the
/// base writes them, else 1 (the fitted strengths then carry each limb's
/// springs).
pub fn params_at(base: &RobotParams, x: &[f64]) -> RobotParams {
    let mut p = base.clone();
    let g = |i: usize| x.get(i).copied().unwrap_or(0.0);
    p.limb_strengths = Some(normalised([g(0), g(1), g(2), g(3), g(4)]));
    p.sweep_gain_rad = g(5);
    p.sma.convection_w_m2_k = g(6);
    p.friction_mu = g(7);
    p.drift_bias_rad_per_m = Some(g(8));
    p.spring_spread = 0.0;
    p.resistance_spread = 0.0;
    // The springs' resistances and strokes, when the point carries them (the
    // springs stage of [`super::fit`]); otherwise the base's (written down, or
    // all 1).
    for part in SpringPart::ALL {
        let at = part.base();
        if let Some(Ok(v)) = x.get(at..at + SPRINGS).map(<[f64; SPRINGS]>::try_from) {
            *part.field_mut(&mut p) = Some(v);
        }
    }
    p
}

/// Strengths scaled to a mean of 1, as the simulator draws them: the limbs'
/// overall scale and the sweep gain multiply each other in every stroke, so the
/// displacements pin only their product, which the gain carries (the recordings
/// show it as a flat direction: see [`fit`]).
pub fn normalised(s: [f64; 5]) -> [f64; 5] {
    let mean = s.iter().sum::<f64>() / 5.0;
    if mean > 0.0 && mean.is_finite() {
        s.map(|v| v / mean)
    } else {
        s
    }
}

/// Writes the strengths of the point `x` (its first five coordinates) at a
/// mean of 1, as [`params_at`] reads them.
pub(super) fn normalise_point(x: &mut [f64]) {
    let st = normalised([x[0], x[1], x[2], x[3], x[4]]);
    x[..5].copy_from_slice(&st);
}

/// The point of `base` itself (its strengths 1 when not written down).
pub fn point_of(base: &RobotParams) -> Vec<f64> {
    let s = normalised(base.limb_strengths.unwrap_or([1.0; 5]));
    vec![
        s[0],
        s[1],
        s[2],
        s[3],
        s[4],
        base.sweep_gain_rad,
        base.sma.convection_w_m2_k,
        base.friction_mu,
        base.drift_bias_rad_per_m.unwrap_or(0.0),
    ]
}

/// Replays one recording on the robot `params`: each primitive from its recorded
/// start, the gaps between them waited out. The noise is held at its mean unless
/// `noise_seed` is given. Returns each primitive's displacement (start's body
/// frame) and heading change.
pub fn replay(
    params: &RobotParams,
    floor: Rect,
    rec: &Recording,
    noise_seed: Option<u64>,
) -> Vec<(Vec2, f64)> {
    let Some(first) = rec.trials.first() else {
        return Vec::new();
    };
    let mut robot = RobotSim::new(params.clone(), floor, first.start, noise_seed.unwrap_or(0));
    robot.set_noise_at_mean(noise_seed.is_none());
    let mut out = Vec::with_capacity(rec.trials.len());
    let mut cursor_s: Option<f64> = None;
    for trial in &rec.trials {
        if let Some(c) = cursor_s {
            let mut left_ms = ((trial.t_s - c) * 1000.0).clamp(0.0, MAX_GAP_S * 1000.0);
            while left_ms > 1e-6 {
                // Off and at rest only heat leaves: a longer step is exact enough.
                let h = if robot.is_at_rest() { 20.0 } else { STEP_MS }.min(left_ms);
                robot.step(h / 1000.0, 0);
                left_ms -= h;
            }
        }
        robot.set_pose(trial.start);
        let start = robot.pose();
        let (mut t, mut k, mut on, mut off_at) = (0.0f64, 0usize, 0u32, f64::INFINITY);
        let masks = &trial.masks;
        while t < trial.span_ms - 1e-6 {
            while k < masks.len() && masks[k].t_ms <= t + 1e-6 {
                on = masks[k].applied;
                off_at = if on == 0 {
                    f64::INFINITY
                } else {
                    masks[k].t_ms + f64::from(masks[k].lease_ms)
                };
                k += 1;
            }
            if on != 0 && t >= off_at - 1e-6 {
                on = 0;
            }
            let mut next = (t + STEP_MS).min(trial.span_ms);
            if let Some(m) = masks.get(k) {
                next = next.min(m.t_ms.max(t + 1e-3));
            }
            if on != 0 {
                next = next.min(off_at.max(t + 1e-3));
            }
            robot.step((next - t) / 1000.0, on);
            t = next;
        }
        // The recorded start may sit inside the walls' clearance: the replay's
        // robot started where the walls let it, so measure from there.
        out.push(body_delta(start, robot.pose()));
        cursor_s = Some(trial.t_s + trial.span_ms / 1000.0);
    }
    out
}

/// Everything the replay needs.
pub struct Model<'a> {
    pub base: RobotParams,
    pub floor: Rect,
    pub recordings: &'a [Recording],
}

impl Model<'_> {
    /// Each primitive's predicted (displacement, rotation), recordings in order.
    pub fn predict(&self, x: &[f64]) -> Vec<(Vec2, f64)> {
        let p = params_at(&self.base, x);
        self.recordings
            .par_iter()
            .map(|r| replay(&p, self.floor, r, None))
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect()
    }

    /// [`Model::predict`] with the noise on, from `seed` (one stream per recording).
    pub fn predict_noisy(&self, x: &[f64], seed: u64) -> Vec<(Vec2, f64)> {
        let p = params_at(&self.base, x);
        self.recordings
            .par_iter()
            .enumerate()
            .map(|(i, r)| replay(&p, self.floor, r, Some(seed * 1000 + i as u64)))
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect()
    }

    pub(super) fn measured(&self) -> Vec<(Vec2, f64)> {
        self.recordings
            .iter()
            .flat_map(|r| r.trials.iter().map(|t| t.measured()))
            .collect()
    }
}

pub(super) fn residual_vector(
    meas: &[(Vec2, f64)],
    pred: &[(Vec2, f64)],
    opts: &Options,
) -> Vec<f64> {
    let mut r = Vec::with_capacity(3 * meas.len());
    for ((dm, rm), (dp, rp)) in meas.iter().zip(pred) {
        r.push((dm.x - dp.x) / opts.sigma_d_m);
        r.push((dm.y - dp.y) / opts.sigma_d_m);
        r.push(crate::geometry::wrap_angle(rm - rp) / opts.sigma_rot_rad);
    }
    r
}
