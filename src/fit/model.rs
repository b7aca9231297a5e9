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
        self.replay_on(&params_at(&self.base, x), None)
    }

    /// [`Model::predict`] with the noise on, from `seed` (one stream per recording).
    pub fn predict_noisy(&self, x: &[f64], seed: u64) -> Vec<(Vec2, f64)> {
        self.replay_on(&params_at(&self.base, x), Some(seed))
    }

    /// Every recording replayed on the robot `p`, in order: the noise at its
    /// mean, or on from `seed` (one stream per recording).
    pub fn replay_on(&self, p: &RobotParams, seed: Option<u64>) -> Vec<(Vec2, f64)> {
        self.recordings
            .par_iter()
            .enumerate()
            .map(|(i, r)| replay(p, self.floor, r, seed.map(|s| s * 1000 + i as u64)))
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

/// The smallest residual scales [`scales`] measures: about the camera's own
/// error on a displacement (two poses) and a heading change.
pub const MIN_SIGMA_D_M: f64 = 0.001;
pub const MIN_SIGMA_ROT_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// Each recording's residual scales: `opts.sigma_d_m` and
/// `opts.sigma_rot_rad`, or, with `opts.measured_scales`, the recording's own
/// trial-to-trial spread ([`recording_spread`], at least [`MIN_SIGMA_D_M`]
/// and [`MIN_SIGMA_ROT_RAD`]) where it can be measured.
pub fn recording_scales(recordings: &[Recording], opts: &Options) -> Vec<RecordingScale> {
    recordings
        .iter()
        .map(|rec| {
            match opts
                .measured_scales
                .then(|| recording_spread(rec))
                .flatten()
            {
                Some((d, r)) => RecordingScale {
                    sigma_d_m: d.max(MIN_SIGMA_D_M),
                    sigma_rot_rad: r.max(MIN_SIGMA_ROT_RAD),
                    measured: true,
                },
                None => RecordingScale {
                    sigma_d_m: opts.sigma_d_m,
                    sigma_rot_rad: opts.sigma_rot_rad,
                    measured: false,
                },
            }
        })
        .collect()
}

/// Each primitive's residual scales (displacement component in m, heading in
/// rad), recordings in order: its recording's (`per_recording`, from
/// [`recording_scales`]).
pub fn scales(recordings: &[Recording], per_recording: &[RecordingScale]) -> Vec<(f64, f64)> {
    per_recording
        .iter()
        .zip(recordings)
        .flat_map(|(s, rec)| std::iter::repeat_n((s.sigma_d_m, s.sigma_rot_rad), rec.trials.len()))
        .collect()
}

/// The recording's trial-to-trial spread: the standard deviation of a
/// measured displacement component and of the heading change, each trial
/// about the mean of the trials of the same primitive, pooled over its
/// primitives. `None` with fewer than 4 degrees of freedom (no primitive
/// played twice, or too few): the spread is then not measured.
pub fn recording_spread(rec: &Recording) -> Option<(f64, f64)> {
    let mut groups: std::collections::BTreeMap<&str, Vec<(Vec2, f64)>> = Default::default();
    for t in &rec.trials {
        groups
            .entry(t.name.as_str())
            .or_default()
            .push(t.measured());
    }
    let (mut sd, mut sr, mut dof) = (0.0, 0.0, 0usize);
    for g in groups.values().filter(|g| g.len() >= 2) {
        let k = 1.0 / g.len() as f64;
        let mean_d = g.iter().fold(Vec2::ZERO, |a, (d, _)| a + *d) * k;
        let mean_r = g.iter().map(|(_, r)| r).sum::<f64>() * k;
        for (d, r) in g {
            let e = *d - mean_d;
            sd += e.x * e.x + e.y * e.y;
            sr += crate::geometry::wrap_angle(r - mean_r).powi(2);
        }
        dof += g.len() - 1;
    }
    (dof >= 4).then(|| ((sd / (2 * dof) as f64).sqrt(), (sr / dof as f64).sqrt()))
}

pub(super) fn residual_vector(
    meas: &[(Vec2, f64)],
    pred: &[(Vec2, f64)],
    scales: &[(f64, f64)],
) -> Vec<f64> {
    let mut r = Vec::with_capacity(3 * meas.len());
    for (((dm, rm), (dp, rp)), (sd, sr)) in meas.iter().zip(pred).zip(scales) {
        r.push((dm.x - dp.x) / sd);
        r.push((dm.y - dp.y) / sd);
        r.push(crate::geometry::wrap_angle(rm - rp) / sr);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::read::Trial;
    use crate::geometry::Pose2;

    fn recording(trials: &[(&str, f64, f64, f64)]) -> Recording {
        Recording {
            path: PathBuf::from("synthetic"),
            trials: trials
                .iter()
                .enumerate()
                .map(|(i, &(name, x, y, rot))| Trial {
                    name: name.into(),
                    t_s: 3.0 * i as f64,
                    span_ms: 2500.0,
                    start: Pose2::new(0.0, 0.0, 0.0),
                    end: Pose2::new(x, y, rot),
                    masks: Vec::new(),
                })
                .collect(),
            skipped: 0,
            still_pairs: 0,
        }
    }

    /// The spread is each trial about its own primitive's mean, pooled over
    /// the primitives (a primitive played once adds nothing); fewer than four
    /// degrees of freedom measure nothing and keep the fixed scales; a spread
    /// below the camera's own error stops at the floors.
    #[test]
    fn each_recording_is_scaled_by_its_own_spread_about_each_primitives_mean() {
        let spread = recording(&[
            ("a", 0.010, 0.0, 0.10),
            ("b", 0.020, 0.001, 0.0),
            ("a", 0.012, 0.0, 0.12),
            ("c", 0.500, 0.2, 1.0),
            ("b", 0.020, 0.003, 0.0),
            ("a", 0.014, 0.0, 0.14),
            ("b", 0.020, 0.005, 0.0),
        ]);
        let (d, r) = recording_spread(&spread).unwrap();
        // 4 degrees of freedom: displacements 4 x 0.002 m over 2 x 4, headings 2 x 0.02 rad over 4.
        assert!((d - (2.0e-6f64).sqrt()).abs() < 1e-12, "{d}");
        assert!((r - (2.0e-4f64).sqrt()).abs() < 1e-12, "{r}");
        let once = recording(&[
            ("a", 0.01, 0.0, 0.1),
            ("b", 0.02, 0.0, 0.0),
            ("a", 0.01, 0.0, 0.1),
        ]);
        assert_eq!(recording_spread(&once), None, "1 degree of freedom");
        let still = recording(&[("a", 0.01, 0.0, 0.1); 6]);
        let measured = Options::default();
        let fixed = Options {
            measured_scales: false,
            ..Options::default()
        };
        let recs = [spread, once, still];
        let s = scales(&recs, &recording_scales(&recs, &measured));
        assert_eq!(s.len(), 7 + 3 + 6);
        assert!(s[..7].iter().all(|&v| v == (d, r)));
        assert!(s[7..10]
            .iter()
            .all(|&v| v == (fixed.sigma_d_m, fixed.sigma_rot_rad)));
        assert!(s[10..]
            .iter()
            .all(|&v| v == (MIN_SIGMA_D_M, MIN_SIGMA_ROT_RAD)));
        assert!(scales(&recs, &recording_scales(&recs, &fixed))
            .iter()
            .all(|&v| v == (fixed.sigma_d_m, fixed.sigma_rot_rad)));
        let measured_flags: Vec<bool> = recording_scales(&recs, &measured)
            .iter()
            .map(|s| s.measured)
            .collect();
        assert_eq!(measured_flags, [true, false, true]);
    }
}
