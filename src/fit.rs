//! `brittlestar fit-sim RUN...`: the simulator fitted to a lab's own robot from
//! its recordings (system identification, issue 29). Each recorded primitive
//! ([`read`]: its masks as the robot received them, its measured start and end,
//! when it ran) is replayed in the simulator's physics ([`RobotSim`]) from its
//! recorded start, the recording's primitives one after another with the
//! recorded gaps, so the springs' heat carries from one to the next as it did on
//! the robot. The robot's uncertain parameters (each limb's strength, the sweep
//! gain, the springs' cooling, the floor's friction, the rotation drift) are
//! fitted by weighted least squares on the displacement and heading change of
//! every primitive, with the noise held at its mean, by CMA-ES through
//! [`crate::optim::minimize`] (the optimiser the primitive learner shares),
//! each search ended by Levenberg-Marquardt steps ([`refine`]), the second
//! followed by the springs stage (each spring's resistance and stroke, with the
//! config's spreads as their prior: `fit_springs`; its Bayes factor against
//! the springs all at 1 reported, and optionally the bar they must pass:
//! `springs_evidence`); the floor's
//! friction spread (the process noise) is then fitted to the residuals' spread
//! by simulating the noisy robot. Every estimate gets a 95 % interval from
//! a bootstrap over primitives (linearised at the optimum: no refit per resample)
//! and the Gauss-Newton (Laplace) interval beside it; a parameter whose interval
//! is wide or whose profile is flat is reported as unidentified, with the
//! experiment that would pin it. The output is a `[sim.robot]` overlay (TOML)
//! and a report (`--json` for scripts).
//!
//! It owns the objective, the search and the intervals; the replay is in
//! [`model`], the local steps' rule in [`refine`], the overlay, the text report
//! and the held-out check in [`report`], the command in [`cli`], the reading of
//! recordings in [`read`], the plan and its simulated recordings in [`plan`].
//! It must not change the physics (it only sets [`RobotParams`] fields) nor
//! write anything when an input is bad.

mod cli;
mod model;
pub mod plan;
pub mod read;
mod refine;
pub use refine::Refined;
mod report;
pub use cli::{cli, FitArgs};
use model::residual_vector;
pub use model::{normalised, params_at, point_of, replay, Model};
#[cfg(test)]
use report::overlay_line;
pub use report::{overlay_toml, render, validate, Validation};

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::geometry::{Rect, Vec2};
use crate::optim::{self, Infeasible, Method, Param, Settings, Space};
use crate::sim::robot::{RobotParams, RobotSim, SPRINGS, SPRINGS_PER_LIMB};
use read::{body_delta, Recording};

/// The fitted parameters, in the order of the search space.
pub const PARAMS: [&str; 9] = [
    "limb_strengths[0]",
    "limb_strengths[1]",
    "limb_strengths[2]",
    "limb_strengths[3]",
    "limb_strengths[4]",
    "sweep_gain_rad",
    "sma.convection_w_m2_k",
    "friction_mu",
    "drift_bias_rad_per_m",
];

/// The search box of each parameter (the plausible range and then some).
const BOUNDS: [(f64, f64); 9] = [
    (0.5, 1.6),
    (0.5, 1.6),
    (0.5, 1.6),
    (0.5, 1.6),
    (0.5, 1.6),
    (0.4, 1.1),
    (400.0, 2500.0),
    (0.2, 1.5),
    (-1.0, 1.0),
];

/// Where a point's springs start (the springs stage): after [`PARAMS`], each
/// spring's resistance factor in protocol order, then each spring's stroke
/// factor.
pub(crate) const SPRING_BASE: usize = PARAMS.len();
/// Each spring's resistance and stroke factor's box: the simulator's clamps.
const RESISTANCE_BOUNDS: (f64, f64) = (0.9, 1.1);
const STROKE_BOUNDS: (f64, f64) = (0.8, 1.2);

/// The parameters the search moves; the friction coefficient ([`MU`]) is
/// profiled on [`MU_GRID`] instead (see [`fit`]).
const SEARCHED: [usize; 8] = [0, 1, 2, 3, 4, 5, 6, 8];
const MU: usize = 7;
/// Noisy replays that measure the gap between the noisy robot's mean effect and
/// the effect of the robot with its noise at the mean.
const NOISE_SAMPLES: usize = 8;
const MU_GRID: [f64; 7] = [0.25, 0.35, 0.45, 0.6, 0.8, 1.0, 1.3];

/// Physics step of the replay (the simulator's default `sim.step_ms`).
const STEP_MS: f64 = 2.0;
/// Longest gap replayed between two primitives: past it the springs are at the
/// water's temperature whatever happened before.
const MAX_GAP_S: f64 = 30.0;

/// How the fit weighs and searches.
#[derive(Debug, Clone)]
pub struct Options {
    /// Objective evaluations of the search.
    pub budget: usize,
    pub seed: u64,
    /// Evaluation threads (0: one per core).
    pub threads: usize,
    /// Residual scale of a displacement component (m) and of the heading (rad):
    /// every primitive's, or, with `measured_scales`, those of a recording
    /// whose spread cannot be measured.
    pub sigma_d_m: f64,
    pub sigma_rot_rad: f64,
    /// Each recording's residuals scaled by its own trial-to-trial spread
    /// ([`model::scales`]) instead of `sigma_d_m` and `sigma_rot_rad`: a
    /// block of small, repeatable primitives (the plan's probes) then weighs
    /// as much as its precision, not as little as its size. Default on
    /// (`fit-sim --fixed-scales` turns it off).
    pub measured_scales: bool,
    /// Bootstrap resamples over primitives.
    pub bootstrap: usize,
    /// Fit the floor's friction spread to the residuals (a few noisy replays).
    pub noise: bool,
    /// End each search in Levenberg-Marquardt steps (`refine`); off, the fit
    /// is the search's best point alone.
    pub refine: bool,
    /// After the second search: each spring's resistance and stroke fitted
    /// too (the springs stage), in Levenberg-Marquardt steps with the config's
    /// `resistance_spread` and `spring_spread` as their prior (each part
    /// skipped when the config writes it down or its spread is 0).
    pub springs: bool,
    /// The natural log of the Bayes factor the springs stage's springs must
    /// earn against the springs all at 1 to be kept ([`SpringsEvidence`]);
    /// below it the fit is the second search's. Default `f64::NEG_INFINITY`
    /// (kept whatever the evidence: on robots the choice never saw, weighing
    /// them at [`KEEP_SPRINGS_AT`] left the strengths further off, see
    /// docs/fit-sim.md); the evidence is reported either way.
    pub keep_springs_at: f64,
}

/// The evidence the springs stage must reach to be kept when the fit weighs
/// it (`fit-sim --weigh-springs`): a Bayes factor of e^3 (about 20) for the
/// springs as drawn over the springs all at 1, "strong" on Kass and Raftery's
/// scale (2 ln B above 6). Forty more parameters that move the fit by less
/// than their own Occam cost fit the noise.
pub const KEEP_SPRINGS_AT: f64 = 3.0;

/// Whether the recordings support the springs stage's springs: the Laplace
/// approximation to the log Bayes factor of the model whose springs are drawn
/// from the config's spreads (the stage's maximum a posteriori point) against
/// the model whose springs are all 1 (the second search's point).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpringsEvidence {
    /// ln B = `fit_gain` - `occam`.
    pub log_bayes_factor: f64,
    /// What the springs gain in fit: the sum of squares at the springs at 1
    /// less the stage's (its prior's residuals included), over twice the
    /// residual variance.
    pub fit_gain: f64,
    /// What they cost: half the log determinant of the posterior precision of
    /// the springs (the other parameters profiled out) over their prior's: the
    /// log of how much the data narrow them.
    pub occam: f64,
    /// The ln B they had to reach ([`Options::keep_springs_at`]; `None`: no
    /// bar, kept whatever the evidence).
    pub bar: Option<f64>,
    /// Whether they were kept (the fitted robot carries them).
    pub kept: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            budget: 300,
            seed: 1,
            threads: 0,
            sigma_d_m: 0.004,
            sigma_rot_rad: 3.5f64.to_radians(),
            measured_scales: true,
            bootstrap: 400,
            noise: true,
            refine: true,
            springs: true,
            keep_springs_at: f64::NEG_INFINITY,
        }
    }
}

/// One estimate with its intervals.
#[derive(Debug, Clone, Serialize)]
pub struct Estimate {
    pub name: String,
    pub value: f64,
    /// 95 % bootstrap interval over primitives (linearised at the optimum).
    pub lo: f64,
    pub hi: f64,
    /// 95 % Gauss-Newton (Laplace) half-width.
    pub laplace_half_width: f64,
    /// Whether the data pin it (see [`Estimate::why`]).
    pub identified: bool,
    /// When unidentified: what the data show and the experiment that would pin it.
    pub why: Option<String>,
}

/// Predicted against measured, per primitive name (the paper's Fig. 4B).
#[derive(Debug, Clone, Serialize)]
pub struct PerPrimitive {
    pub name: String,
    pub trials: usize,
    pub measured_cm: f64,
    pub predicted_cm: f64,
    /// Direction of the mean predicted displacement minus the measured's (deg).
    pub direction_error_deg: f64,
    /// |mean predicted - mean measured| displacement vector (mm).
    pub mean_error_mm: f64,
}

/// One primitive's residual, in recording order (residuals over time).
#[derive(Debug, Clone, Serialize)]
pub struct Residual {
    pub recording: usize,
    pub t_s: f64,
    pub name: String,
    pub measured_m: [f64; 2],
    pub predicted_m: [f64; 2],
    pub error_mm: f64,
    pub rotation_error_deg: f64,
}

/// The scales one recording's residuals are divided by ([`model::recording_scales`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RecordingScale {
    /// A displacement component's (m).
    pub sigma_d_m: f64,
    /// The heading change's (rad).
    pub sigma_rot_rad: f64,
    /// Measured from the recording's own spread (else [`Options`]' fixed ones).
    pub measured: bool,
}

/// The whole fit.
#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    pub recordings: Vec<PathBuf>,
    /// The scales each recording's residuals were divided by, in order.
    pub scales: Vec<RecordingScale>,
    pub primitives: usize,
    pub skipped: usize,
    pub estimates: Vec<Estimate>,
    /// Each spring's resistance factor, then each spring's stroke factor
    /// (protocol order, `4 * limb + role`), as far as the springs stage fitted
    /// them and kept them; empty without it, or when the evidence did not
    /// keep them.
    pub springs: Vec<Estimate>,
    /// Whether the recordings support the springs stage (`None`: it did not
    /// run).
    pub springs_evidence: Option<SpringsEvidence>,
    /// The floor's friction spread fitted to the residuals (`None`: not fitted).
    pub friction_spread: Option<Estimate>,
    /// RMS of the displacement residual per component (mm) and of the heading (deg).
    pub rms_mm: f64,
    pub rms_rot_deg: f64,
    pub per_primitive: Vec<PerPrimitive>,
    pub residuals: Vec<Residual>,
    /// What the recordings hold that decides what can be pinned.
    pub chained: usize,
    pub rested: usize,
    pub still_pairs: usize,
    pub evaluations: usize,
    /// The Levenberg-Marquardt steps that ended each search (none with
    /// `refine` off): steps taken and the sum of squares before and after.
    pub refinements: Vec<Refined>,
    pub elapsed_s: f64,
    #[serde(skip)]
    pub fitted: RobotParams,
}

/// The most replays a fit with `opts` makes (its progress bar's length): the
/// two searches, the noisy replays, the two refinements, the Jacobian and the
/// friction profile.
pub fn evaluation_budget(opts: &Options) -> usize {
    let q = SEARCHED.len();
    let refine = if opts.refine {
        2 * refine::max_evaluations(q)
    } else {
        0
    };
    // The springs stage's most, its Jacobian columns and, when the evidence
    // does not keep the springs, the Jacobian again without them (it may be
    // skipped; the bar then ends early).
    let springs = if opts.refine && opts.springs {
        1 + refine::max_evaluations(q + 2 * SPRINGS) + 2 * SPRINGS + q + 1
    } else {
        0
    };
    let refine = refine + springs;
    opts.budget + NOISE_SAMPLES + opts.budget / 2 + refine + q + 1 + MU_GRID.len()
}

/// Fits the robot to `recordings`. `progress` is told after each evaluation.
pub fn fit(
    base: &RobotParams,
    floor: Rect,
    recordings: &[Recording],
    opts: &Options,
    mut progress: impl FnMut(usize, usize),
) -> Result<FitReport, optim::OptimError> {
    let began = Instant::now();
    let model = Model {
        base: base.clone(),
        floor,
        recordings,
    };
    let meas = model.measured();
    let n = meas.len();
    let recording_scales = model::recording_scales(recordings, opts);
    let scales = model::scales(recordings, &recording_scales);
    let params: Vec<Param> = SEARCHED
        .iter()
        .map(|&i| Param::new(PARAMS[i], BOUNDS[i].0, BOUNDS[i].1))
        .collect();
    let space = Space::new(params)?;
    let mut start_full = point_of(base);
    for (v, (lo, hi)) in start_full.iter_mut().zip(BOUNDS) {
        *v = v.clamp(lo, hi);
    }
    let full = |y: &[f64]| -> Vec<f64> {
        let mut x = start_full.clone();
        for (k, &i) in SEARCHED.iter().enumerate() {
            if let Some(v) = y.get(k) {
                x[i] = *v;
            }
        }
        x
    };
    let settings_start = Settings::new(Method::Cmaes, opts.budget, opts.seed);
    let mut settings = settings_start;
    settings.start = Some(SEARCHED.iter().map(|&i| start_full[i]).collect());
    settings.step = 0.2;
    settings.threads = opts.threads;
    let stage2 = opts.budget / 2;
    let budget = evaluation_budget(opts);
    let mut done = 0usize;
    let search = |target: &[(Vec2, f64)],
                  settings: &Settings,
                  done: &mut usize,
                  progress: &mut dyn FnMut(usize, usize)|
     -> Result<Vec<f64>, optim::OptimError> {
        let objective = |y: &[f64]| -> Result<f64, Infeasible> {
            let pred = model.predict(&full(y));
            let ss: f64 = residual_vector(target, &pred, &scales)
                .iter()
                .map(|v| v * v)
                .sum();
            if ss.is_finite() {
                Ok(ss / n.max(1) as f64)
            } else {
                Err(Infeasible("the replay diverged".into()))
            }
        };
        let trace = optim::minimize(&space, settings, objective, |_| {
            *done += 1;
            progress(*done, budget);
        })?;
        let mut best = full(
            &trace
                .best()
                .map(|e| e.point.clone())
                .unwrap_or_else(|| SEARCHED.iter().map(|&i| start_full[i]).collect()),
        );
        // The same robot with its strengths written at a mean of 1.
        model::normalise_point(&mut best);
        Ok(best)
    };
    // Each search ends in a local refinement (Levenberg-Marquardt on the same
    // residuals, `refine`): the replay at the mean is smooth, and the search's
    // last thousands of replays would move it less than a few Gauss-Newton steps.
    let polish = |x: &mut Vec<f64>,
                  target: &[(Vec2, f64)],
                  done: &mut usize,
                  progress: &mut dyn FnMut(usize, usize)|
     -> Option<Refined> {
        if !opts.refine {
            return None;
        }
        Some(refine::refine(
            x,
            &SEARCHED,
            &BOUNDS,
            |x| {
                let r = residual_vector(target, &model.predict(x), &scales);
                r.iter().all(|v| v.is_finite()).then_some(r)
            },
            model::normalise_point,
            || {
                *done += 1;
                progress(*done, budget);
            },
        ))
    };
    // Stage 1: the robot with its noise at its mean against the measurements.
    let mut first = search(&meas, &settings, &mut done, &mut progress)?;
    let mut refinements: Vec<Refined> = Vec::new();
    refinements.extend(polish(&mut first, &meas, &mut done, &mut progress));
    // Stage 2: the noisy robot's mean effect is not the effect of the robot with
    // its noise at the mean (tips slip under a floor that varies): the gap at the
    // first estimate, over NOISE_SAMPLES noisy replays, is taken off the
    // measurements, and the search goes on from there (a bias correction in the
    // manner of indirect inference; the objective stays smooth).
    let at_mean = model.predict(&first);
    let noisy: Vec<Vec<(Vec2, f64)>> = (0..NOISE_SAMPLES)
        .map(|k| {
            let v = model.predict_noisy(&first, 7_000 + k as u64);
            done += 1;
            progress(done, budget);
            v
        })
        .collect();
    let bias = noise_gap(&noisy, &at_mean);
    let target = take_off(&meas, &bias);
    let mut settings2 = settings.clone();
    settings2.budget = stage2.max(1);
    settings2.step = 0.05;
    settings2.start = Some(SEARCHED.iter().map(|&i| first[i]).collect());
    let mut best = search(&target, &settings2, &mut done, &mut progress)?;
    refinements.extend(polish(&mut best, &target, &mut done, &mut progress));
    // The springs stage: what of the springs the config leaves to draw.
    let spring_parts = spring_parts(opts, base);
    let second = best.clone();
    let meas = target;
    let bounds_of = |j: usize| spring_part_of(j).map_or_else(|| BOUNDS[j], |p| p.bounds());
    // The predictions at `x`, their residuals and the residuals' Jacobian
    // over the coordinates `free` (steps of 0.5 % of each range; the
    // strengths' flat direction projected out). A replay that diverges leaves
    // the Jacobian NaN, and the intervals then unbounded.
    let jacobian = |x: &[f64],
                    free: &[usize],
                    done: &mut usize,
                    progress: &mut dyn FnMut(usize, usize)|
     -> (Vec<(Vec2, f64)>, Vec<f64>, DMatrix<f64>) {
        let pred0 = model.predict(x);
        let r0 = residual_vector(&meas, &pred0, &scales);
        *done += 1;
        progress(*done, budget);
        let mut jac = refine::forward_jacobian(x, free, bounds_of, 0.005, &r0, |xj| {
            let r = residual_vector(&meas, &model.predict(xj), &scales);
            *done += 1;
            progress(*done, budget);
            r.iter().all(|v| v.is_finite()).then_some(r)
        })
        .unwrap_or_else(|| DMatrix::from_element(r0.len(), free.len(), f64::NAN));
        project_strengths(&mut jac);
        (pred0, r0, jac)
    };
    // Each fitted spring coordinate with its prior's precision in residual units.
    let mut priors: Vec<(usize, f64)> = Vec::new();
    let mut stage = None;
    if !spring_parts.is_empty() {
        let (refined, p) = fit_springs(
            &model,
            base,
            &spring_parts,
            &mut best,
            &meas,
            &scales,
            || {
                done += 1;
                progress(done, budget);
            },
        );
        refinements.push(refined);
        priors = p;
        stage = Some(refined);
    }
    // The coordinates with intervals: the searched ones, then the springs'
    // that the springs stage fitted.
    let free_with = |priors: &[(usize, f64)]| -> Vec<usize> {
        SEARCHED
            .iter()
            .copied()
            .chain(priors.iter().map(|(j, _)| *j))
            .collect()
    };
    let mut free = free_with(&priors);
    let (mut pred0, mut r0, mut jac) = jacobian(&best, &free, &mut done, &mut progress);
    // The springs' evidence against the springs all at 1; under the bar
    // (`keep_springs_at`: none by default) the fit is the second search's
    // point, as without the stage.
    let springs_evidence = stage.map(|stage| {
        let ev = springs_evidence(&jac, SEARCHED.len(), &priors, &stage, opts.keep_springs_at);
        if !ev.kept {
            best = second.clone();
            priors.clear();
            free = free_with(&priors);
            (pred0, r0, jac) = jacobian(&best, &free, &mut done, &mut progress);
        }
        ev
    });
    let qf = free.len();
    // The prior's precision per coordinate (0: none) and its pull at `best`.
    let prior_diag: Vec<f64> = SEARCHED
        .iter()
        .map(|_| 0.0)
        .chain(priors.iter().map(|(_, p)| *p))
        .collect();
    let prior_pull = DVector::from_iterator(
        qf,
        free.iter()
            .zip(&prior_diag)
            .map(|(&j, p)| if *p > 0.0 { p * (best[j] - 1.0) } else { 0.0 }),
    );
    let ss_at = |x: &[f64]| -> f64 {
        let pred = model.predict(x);
        residual_vector(&meas, &pred, &scales)
            .iter()
            .map(|v| v * v)
            .sum()
    };
    let m = r0.len();
    let dof = (m as f64 - qf as f64).max(1.0);
    let ss0 = r0.iter().map(|v| v * v).sum::<f64>();
    let s2 = ss0 / dof;
    // The friction coefficient's profile (the others held at the optimum): the
    // floor's friction is balanced by the floor's friction, only the water's drag
    // sets its scale, so the data may not pin it; the profile shows whether they do.
    let mu_profile: Vec<(f64, f64)> = MU_GRID
        .iter()
        .map(|&mu| {
            let mut x = best.clone();
            x[MU] = mu;
            let v = ss_at(&x);
            done += 1;
            progress(done, budget);
            (mu, v)
        })
        .collect();
    progress(budget, budget);
    let with_prior = |mut a: DMatrix<f64>| {
        for (d, p) in prior_diag.iter().enumerate() {
            a[(d, d)] += p;
        }
        a
    };
    let jtj = with_prior(jac.transpose() * &jac);
    // The strengths' overall scale is exactly flat (they are normalised): a
    // pseudo-inverse leaves it out, and the strengths are reported normalised
    // (through G = I - 1/5 on their block).
    let mut g = DMatrix::<f64>::identity(qf, qf);
    for i in 0..5 {
        for j in 0..5 {
            g[(i, j)] -= 0.2;
        }
    }
    let r0v = DVector::from_vec(r0.clone());
    let (laplace, step0): (Vec<f64>, DVector<f64>) = match pseudo_inverse(&jtj) {
        Some(inv) => {
            let cov = &g * &inv * g.transpose() * s2;
            (
                (0..qf)
                    .map(|d| 1.96 * cov[(d, d)].max(0.0).sqrt())
                    .collect(),
                &inv * (jac.transpose() * &r0v - &prior_pull),
            )
        }
        None => (vec![f64::INFINITY; qf], DVector::zeros(qf)),
    };
    // Linearised bootstrap over primitives: resample whole primitives (their three
    // residuals together), solve the weighted Gauss-Newton step from the optimum.
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xB007);
    // Each resample's step from the optimum less the full data's own (the search
    // stops near, not at, the optimum).
    let mut draws: Vec<Vec<f64>> = vec![Vec::with_capacity(opts.bootstrap); qf];
    for _ in 0..opts.bootstrap {
        let mut w = vec![0.0f64; m];
        for _ in 0..n {
            let i = rng.random_range(0..n);
            for c in 0..3 {
                w[3 * i + c] += 1.0;
            }
        }
        let wj = DMatrix::from_fn(m, qf, |i, j| jac[(i, j)] * w[i]);
        let b = wj.transpose() * &r0v - &prior_pull;
        if let Some(inv) = pseudo_inverse(&with_prior(jac.transpose() * &wj)) {
            let delta = &g * (inv * b - &step0);
            for (d, &i) in free.iter().enumerate() {
                draws[d].push(best[i] + delta[d]);
            }
        }
    }
    let chained = recordings
        .iter()
        .flat_map(|r| {
            r.trials
                .windows(2)
                .filter(|w| w[1].t_s - (w[0].t_s + w[0].span_ms / 1000.0) < 2.0)
        })
        .count();
    let still_pairs = recordings.iter().map(|r| r.still_pairs).sum();
    // The friction coefficient from its profile: the grid's minimum, its 95 %
    // region where the objective rises by less than 3.84 s^2 (chi-squared, one
    // degree), interpolated between grid points.
    let mu_fit = {
        let (kmin, &(mu_min, ss_min)) = mu_profile
            .iter()
            .enumerate()
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
            .unwrap_or((0, &(base.friction_mu, ss0)));
        let limit = ss_min + 3.84 * s2;
        let edge = |range: &mut dyn Iterator<Item = usize>, fallback: f64| -> f64 {
            let mut prev = (mu_min, ss_min);
            for k in range {
                let (mu, v) = mu_profile[k];
                if v > limit {
                    let f = (limit - prev.1) / (v - prev.1).max(1e-12);
                    return prev.0 + f * (mu - prev.0);
                }
                prev = (mu, v);
            }
            fallback
        };
        let lo = edge(&mut (0..kmin).rev(), f64::NEG_INFINITY);
        let hi = edge(&mut (kmin + 1..mu_profile.len()), f64::INFINITY);
        let rise = mu_profile
            .iter()
            .map(|(_, v)| (v - ss_min) / s2.max(1e-12))
            .fold(0.0, f64::max);
        (mu_min, lo, hi, rise)
    };
    let estimates: Vec<Estimate> = (0..PARAMS.len())
        .map(|d| {
            let (value, lo, hi, laplace_d, flat) = match SEARCHED.iter().position(|&i| i == d) {
                Some(k) => {
                    let (lo, hi) = interval(&draws[k]);
                    let flat = jac.column(k).norm() < 1e-6 * (1.0 + jac.norm());
                    (best[d], lo, hi, laplace[k], flat)
                }
                None => {
                    let (v, lo, hi, rise) = mu_fit;
                    let half = 0.5 * (hi - lo);
                    (v, lo, hi, half, rise < 3.84)
                }
            };
            let half = (0.5 * (hi - lo)).max(laplace_d);
            let half = if half.is_nan() { f64::INFINITY } else { half };
            let (blo, bhi) = BOUNDS[d];
            // The scale a parameter must be pinned to: 5 % of the value for the
            // strengths and the gain, 10 % for cooling and friction, 0.05 rad/m
            // for the drift.
            let tol = match d {
                0..=5 => 0.05 * value.abs(),
                6 | 7 => 0.10 * value.abs(),
                _ => 0.05,
            };
            let flat = flat || half > 0.5 * (bhi - blo);
            let identified = !flat && half.is_finite() && half <= tol;
            // The profile's minimum becomes the fitted robot's friction only
            // when it is pinned: otherwise the minimum of a flat profile is
            // the noise's choice, the overlay writes the base's value, and the
            // friction spread below must be matched at that value (see
            // `match_spread`).
            if d == MU && identified {
                best[MU] = value;
            }
            let why = (!identified).then(|| {
                let shown = if flat {
                    "the predictions do not change with it (flat profile)".to_string()
                } else {
                    format!(
                        "its 95 % interval is +-{half:.3} against the +-{tol:.3} it must be pinned \
                         to (search range {blo}..{bhi})"
                    )
                };
                let fix = match d {
                    0..=4 => format!(
                        "run more primitives in which limb {d} pushes (led by its neighbours \
                         lead{} and lead{}, and by lead{d} itself), from rest and chained, \
                         and more of the probes in which it strokes alone (one{} of \
                         experiments/identify-probes.toml)",
                        (d + 1) % 5,
                        (d + 4) % 5,
                        (d + 4) % 5
                    ),
                    5 => "run the gait with shorter and longer strokes (stroke_scale 0.6 and 1.4 \
                          in experiments/identify.toml): the sweep's length separates the gain \
                          from the strengths"
                        .to_string(),
                    6 => format!(
                        "chain primitives back to back and run the same ones from rest \
                         (`sustained` and `rested` blocks): the recordings hold {chained} \
                         chained primitives; at a faster timing (time_scale 0.6) the springs \
                         have no time to cool"
                    ),
                    7 => "the displacements hardly depend on it (friction is balanced by \
                          friction; only the water's drag sets its scale): slide the robot's \
                          hub with a known force, or accept the default"
                        .to_string(),
                    _ => "run longer sequences in one heading: the drift is a rotation per \
                          metre travelled"
                        .to_string(),
                };
                format!("{shown}; to pin it: {fix}")
            });
            Estimate {
                name: PARAMS[d].to_string(),
                value,
                lo,
                hi,
                laplace_half_width: laplace_d,
                identified,
                why,
            }
        })
        .collect();
    // Each spring's resistance and stroke the springs stage fitted: its
    // interval against the spread it was drawn from.
    let springs: Vec<Estimate> = free
        .iter()
        .enumerate()
        .filter_map(|(k, &j)| spring_part_of(j).map(|part| (k, j, part)))
        .map(|(k, j, part)| {
            let i = (j - SPRING_BASE) % SPRINGS;
            let (lo, hi) = interval(&draws[k]);
            let half = (0.5 * (hi - lo)).max(laplace[k]);
            let half = if half.is_nan() { f64::INFINITY } else { half };
            let drawn = 1.96 * part.spread(base);
            let identified = half <= 0.5 * drawn;
            let role =
                crate::primitives::Role::from_index(i % SPRINGS_PER_LIMB).map_or("?", |r| r.name());
            let limb = i / SPRINGS_PER_LIMB;
            let why = (!identified).then(|| {
                format!(
                    "the recordings narrow it to +-{half:.3}, against the +-{drawn:.3} of the \
                     spread it was drawn from ({}), so its estimate leans on 1; to pin it: \
                     run more short strokes (stroke_scale 0.6) of the primitives in which \
                     limb {limb}'s {role} spring works",
                    part.spread_key()
                )
            });
            Estimate {
                name: format!("{}[{i}]", part.key()),
                value: best[j],
                lo,
                hi,
                laplace_half_width: laplace[k],
                identified,
                why,
            }
        })
        .collect();
    let mut fitted = params_at(base, &best);
    // A part of the springs the stage left out and the config did not write
    // stays unwritten (all 1, as the config's zero spread draws it).
    for part in SpringPart::ALL {
        if !spring_parts.contains(&part) && part.written(base).is_none() {
            *part.field_mut(&mut fitted) = None;
        }
    }
    // Reported: the measurements as they are against the noisy robot's mean
    // effect (the at-mean prediction plus the gap measured above).
    let raw = model.measured();
    let pred_mean: Vec<(Vec2, f64)> = pred0
        .iter()
        .zip(&bias)
        .map(|((d, r), (bd, br))| (*d + *bd, r + br))
        .collect();
    // Residuals and per-primitive figures.
    let mut residuals = Vec::with_capacity(n);
    let mut k = 0;
    for (ri, rec) in recordings.iter().enumerate() {
        for t in &rec.trials {
            let ((dm, rm), (dp, rp)) = (raw[k], pred_mean[k]);
            let rot = t.start.theta_rad;
            let wm = dm.rotated(rot);
            let wp = dp.rotated(rot);
            residuals.push(Residual {
                recording: ri,
                t_s: t.t_s,
                name: t.name.clone(),
                measured_m: [wm.x, wm.y],
                predicted_m: [wp.x, wp.y],
                error_mm: (dm - dp).norm() * 1000.0,
                rotation_error_deg: crate::geometry::wrap_angle(rm - rp).to_degrees(),
            });
            k += 1;
        }
    }
    let per_primitive = per_primitive(recordings, &raw, &pred_mean);
    let rms_mm = displacement_rms(&meas, &pred0) * 1000.0;
    let rms_rot_deg = (meas
        .iter()
        .zip(&pred0)
        .map(|((_, a), (_, b))| crate::geometry::wrap_angle(a - b).powi(2))
        .sum::<f64>()
        / n.max(1) as f64)
        .sqrt()
        .to_degrees();
    // Unpinned: the base's value stays in the fitted robot (the overlay
    // leaves it a comment), and the spread is matched on that robot. The
    // drift is left to the base only after: unset, every noisy replay would
    // draw a drift of its own, which the spread would absorb.
    let unpinned = |name: &str| estimates.iter().any(|e| e.name == name && !e.identified);
    if unpinned("sma.convection_w_m2_k") {
        fitted.sma.convection_w_m2_k = base.sma.convection_w_m2_k;
    }
    if unpinned("friction_mu") {
        fitted.friction_mu = base.friction_mu;
    }
    let friction_spread = opts.noise.then(|| match_spread(&model, &fitted, &raw, qf));
    if let Some(e) = &friction_spread {
        if e.identified {
            fitted.friction_spread = e.value;
        }
    }
    if unpinned("drift_bias_rad_per_m") {
        fitted.drift_bias_rad_per_m = base.drift_bias_rad_per_m;
    }
    Ok(FitReport {
        recordings: recordings.iter().map(|r| r.path.clone()).collect(),
        scales: recording_scales,
        primitives: n,
        skipped: recordings.iter().map(|r| r.skipped).sum(),
        estimates,
        springs,
        springs_evidence,
        friction_spread,
        rms_mm,
        rms_rot_deg,
        per_primitive,
        residuals,
        chained,
        rested: n.saturating_sub(chained),
        still_pairs,
        evaluations: done,
        refinements,
        elapsed_s: began.elapsed().as_secs_f64(),
        fitted,
    })
}

/// Restricts a Jacobian's strength columns (its first five) to the directions
/// the strengths can move in: they are normalised to a mean of 1, so all five
/// up alike changes nothing. The forward differences leave that direction at
/// the size of their own error rather than 0, and a pseudo-inverse would read
/// that noise as a weakly pinned combination of strengths (intervals of
/// +-0.1..0.8 that shrank as the step grew); taking each column's share along
/// it off (the Jacobian times `I - 1 1^T / 5` on that block) makes it exactly
/// flat.
fn project_strengths(jac: &mut DMatrix<f64>) {
    if jac.ncols() < 5 {
        return;
    }
    let mean = jac.columns(0, 5).column_sum() / 5.0;
    for k in 0..5 {
        let mut c = jac.column_mut(k);
        c -= &mean;
    }
}

/// The pseudo-inverse of a symmetric matrix (its null directions, such as the
/// strengths' flat scale, left out); `None` when it holds a non-finite value
/// (a diverged replay), which the decomposition would not converge on.
fn pseudo_inverse(a: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = a.clone().svd(true, true);
    let top = svd.singular_values.max();
    svd.pseudo_inverse(1e-8 * top.max(1e-300)).ok()
}

/// The Laplace approximation to the springs stage's log Bayes factor
/// ([`SpringsEvidence`]). `jac` is the data's Jacobian (in residual units) at
/// the stage's point, over the first `q` coordinates (the searched ones) and
/// then the springs of `priors` (each with its prior's precision in residual
/// units); `stage` is the stage's refinement: its sum of squares at the springs
/// at 1 (the data's alone there) and at its point (the prior's included).
///
/// With the residual variance `s2` from the springs at 1, the evidence of each
/// model is its best fit's `exp(-ss / 2 s2)` times the Occam factor
/// `(det prior precision / det posterior precision)^(1/2)` of its parameters.
/// The other parameters' factor is taken as the same in both (they are
/// profiled out of the springs' precision), which leaves `ln B =
/// (ss_before - ss_after) / 2 s2 - 1/2 ln det(I + W^-1 S W^-1)`, `S` the
/// springs' block of `J^T J` less what the other parameters explain (a Schur
/// complement) and `W` the priors' weights.
fn springs_evidence(
    jac: &DMatrix<f64>,
    q: usize,
    priors: &[(usize, f64)],
    stage: &Refined,
    bar: f64,
) -> SpringsEvidence {
    let k = priors.len();
    let s2 = stage.ss_before / (jac.nrows() as f64 - q as f64).max(1.0);
    let h = jac.transpose() * jac;
    let h_oo = h.view((0, 0), (q, q)).into_owned();
    let h_os = h.view((0, q), (q, k)).into_owned();
    let mut schur = h.view((q, q), (k, k)).into_owned();
    if let Some(inv) = pseudo_inverse(&h_oo) {
        schur -= h_os.transpose() * inv * &h_os;
    }
    let w: Vec<f64> = priors.iter().map(|(_, p)| p.sqrt().max(1e-300)).collect();
    let mut a = DMatrix::from_fn(k, k, |i, j| schur[(i, j)] / (w[i] * w[j]));
    for i in 0..k {
        a[(i, i)] += 1.0;
    }
    // A diverged replay's NaN would not converge: no evidence then.
    let occam = if a.iter().all(|v| v.is_finite()) {
        0.5 * a
            .symmetric_eigenvalues()
            .iter()
            .map(|l| l.max(1.0).ln())
            .sum::<f64>()
    } else {
        f64::INFINITY
    };
    let fit_gain = (stage.ss_before - stage.ss_after) / (2.0 * s2.max(1e-300));
    let log_bayes_factor = fit_gain - occam;
    SpringsEvidence {
        log_bayes_factor,
        fit_gain,
        occam,
        bar: bar.is_finite().then_some(bar),
        kept: log_bayes_factor >= bar,
    }
}

/// The 95 % interval of bootstrap draws (NaN when there are none).
fn interval(draws: &[f64]) -> (f64, f64) {
    let mut v = draws.to_vec();
    v.sort_by(f64::total_cmp);
    let qt = |f: f64| {
        if v.is_empty() {
            f64::NAN
        } else {
            v[((v.len() - 1) as f64 * f).round() as usize]
        }
    };
    (qt(0.025), qt(0.975))
}

/// A per-spring quantity the springs stage fits.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SpringPart {
    /// Each spring's resistance factor (`spring_resistances`).
    Resistance,
    /// Each spring's stroke factor (`spring_strokes`).
    Stroke,
}

impl SpringPart {
    /// Both, in the order of their coordinates.
    const ALL: [SpringPart; 2] = [SpringPart::Resistance, SpringPart::Stroke];

    /// Its first coordinate in a point.
    fn base(self) -> usize {
        match self {
            SpringPart::Resistance => SPRING_BASE,
            SpringPart::Stroke => SPRING_BASE + SPRINGS,
        }
    }
    fn bounds(self) -> (f64, f64) {
        match self {
            SpringPart::Resistance => RESISTANCE_BOUNDS,
            SpringPart::Stroke => STROKE_BOUNDS,
        }
    }
    fn key(self) -> &'static str {
        match self {
            SpringPart::Resistance => "spring_resistances",
            SpringPart::Stroke => "spring_strokes",
        }
    }
    fn spread_key(self) -> &'static str {
        match self {
            SpringPart::Resistance => "resistance_spread",
            SpringPart::Stroke => "spring_spread",
        }
    }
    /// The spread the config draws it with.
    fn spread(self, base: &RobotParams) -> f64 {
        match self {
            SpringPart::Resistance => base.resistance_spread,
            SpringPart::Stroke => base.spring_spread,
        }
    }
    /// What `p` writes down for it, if anything.
    fn written(self, p: &RobotParams) -> Option<[f64; SPRINGS]> {
        *self.field(p)
    }
    /// Its field of `p`.
    fn field(self, p: &RobotParams) -> &Option<[f64; SPRINGS]> {
        match self {
            SpringPart::Resistance => &p.spring_resistances,
            SpringPart::Stroke => &p.spring_strokes,
        }
    }
    fn field_mut(self, p: &mut RobotParams) -> &mut Option<[f64; SPRINGS]> {
        match self {
            SpringPart::Resistance => &mut p.spring_resistances,
            SpringPart::Stroke => &mut p.spring_strokes,
        }
    }
}

/// The spring part coordinate `j` of a point belongs to, if any.
fn spring_part_of(j: usize) -> Option<SpringPart> {
    SpringPart::ALL
        .into_iter()
        .find(|p| (p.base()..p.base() + SPRINGS).contains(&j))
}

/// What the springs stage fits with `opts` on `base`: each part the config
/// draws (a spread above 0, nothing written down); none with the stage off.
fn spring_parts(opts: &Options, base: &RobotParams) -> Vec<SpringPart> {
    if !(opts.refine && opts.springs) {
        return Vec::new();
    }
    SpringPart::ALL
        .into_iter()
        .filter(|p| p.written(base).is_none() && p.spread(base) > 0.0)
        .collect()
}

/// The springs stage: from `x` (the second search's refined point), each
/// spring's resistance and stroke factor (the `parts`) join the searched
/// parameters in Levenberg-Marquardt steps. A spring's resistance sets the
/// current it draws and so how fast it heats and how far a pulse contracts it,
/// and its stroke how far the limb bends when it does; one strength per limb
/// cannot carry four springs that differ. Forty more parameters are pinned by
/// the data only together with a prior: the config draws each factor around 1
/// with its spread (`resistance_spread`, `spring_spread`), and that draw enters
/// as one more residual per factor, `(factor - 1) / spread`, scaled to the
/// data's residual variance at the start (a maximum a posteriori estimate).
/// `x` comes back with every spring coordinate (what the config wrote, or 1,
/// where a part is not fitted). Returns the steps and each fitted coordinate
/// with its prior's precision in residual units.
fn fit_springs(
    model: &Model,
    base: &RobotParams,
    parts: &[SpringPart],
    x: &mut Vec<f64>,
    target: &[(Vec2, f64)],
    scales: &[(f64, f64)],
    tick: impl FnMut(),
) -> (Refined, Vec<(usize, f64)>) {
    x.truncate(SPRING_BASE);
    x.resize(SPRING_BASE, 0.0);
    for part in SpringPart::ALL {
        x.extend(part.written(base).unwrap_or([1.0; SPRINGS]));
    }
    let r0 = residual_vector(target, &model.predict(x), scales);
    let dof = (r0.len() as f64 - SEARCHED.len() as f64).max(1.0);
    let scale = (r0.iter().map(|v| v * v).sum::<f64>() / dof).sqrt();
    let mut bounds: Vec<(f64, f64)> = BOUNDS.to_vec();
    for part in SpringPart::ALL {
        bounds.extend(std::iter::repeat_n(part.bounds(), SPRINGS));
    }
    // Each fitted coordinate with its prior's scale per unit off 1.
    let weights: Vec<(usize, f64)> = parts
        .iter()
        .flat_map(|p| {
            let w = scale / p.spread(base);
            (p.base()..p.base() + SPRINGS).map(move |j| (j, w))
        })
        .collect();
    let free: Vec<usize> = SEARCHED
        .iter()
        .copied()
        .chain(weights.iter().map(|(j, _)| *j))
        .collect();
    let refined = refine::refine(
        x,
        &free,
        &bounds,
        |x| {
            let mut r = residual_vector(target, &model.predict(x), scales);
            if !r.iter().all(|v| v.is_finite()) {
                return None;
            }
            r.extend(weights.iter().map(|&(j, w)| w * (x[j] - 1.0)));
            Some(r)
        },
        model::normalise_point,
        tick,
    );
    (
        refined,
        weights.into_iter().map(|(j, w)| (j, w * w)).collect(),
    )
}

/// Mean measured and predicted displacement per primitive name.
pub fn per_primitive(
    recordings: &[Recording],
    meas: &[(Vec2, f64)],
    pred: &[(Vec2, f64)],
) -> Vec<PerPrimitive> {
    let mut names: Vec<String> = Vec::new();
    let mut acc: Vec<(usize, Vec2, Vec2, f64, f64)> = Vec::new();
    let trials = recordings.iter().flat_map(|r| r.trials.iter());
    for ((t, (dm, _)), (dp, _)) in trials.zip(meas).zip(pred) {
        let i = match names.iter().position(|n| *n == t.name) {
            Some(i) => i,
            None => {
                names.push(t.name.clone());
                acc.push((0, Vec2::ZERO, Vec2::ZERO, 0.0, 0.0));
                names.len() - 1
            }
        };
        let a = &mut acc[i];
        a.0 += 1;
        a.1 = a.1 + *dm;
        a.2 = a.2 + *dp;
        a.3 += dm.norm();
        a.4 += dp.norm();
    }
    names
        .into_iter()
        .zip(acc)
        .map(|(name, (k, sm, sp, nm, np))| {
            let f = 1.0 / k.max(1) as f64;
            let (mm, mp) = (sm * f, sp * f);
            PerPrimitive {
                name,
                trials: k,
                measured_cm: nm * f * 100.0,
                predicted_cm: np * f * 100.0,
                direction_error_deg: crate::geometry::wrap_angle(mp.angle() - mm.angle())
                    .to_degrees(),
                mean_error_mm: (mp - mm).norm() * 1000.0,
            }
        })
        .collect()
}

/// The noise's mean effect on each primitive: the mean of the noisy replays
/// `noisy` less the replay at the mean `at_mean`.
fn noise_gap(noisy: &[Vec<(Vec2, f64)>], at_mean: &[(Vec2, f64)]) -> Vec<(Vec2, f64)> {
    let f = 1.0 / noisy.len().max(1) as f64;
    (0..at_mean.len())
        .map(|i| {
            let (mut d, mut r) = (Vec2::ZERO, 0.0);
            for v in noisy {
                d = d + (v[i].0 - at_mean[i].0);
                r += crate::geometry::wrap_angle(v[i].1 - at_mean[i].1);
            }
            (d * f, r * f)
        })
        .collect()
}

/// The measurements `meas` with the noise's mean effect `gap` taken off (the
/// targets the second search fits).
fn take_off(meas: &[(Vec2, f64)], gap: &[(Vec2, f64)]) -> Vec<(Vec2, f64)> {
    meas.iter()
        .zip(gap)
        .map(|((d, r), (gd, gr))| (*d - *gd, r - gr))
        .collect()
}

/// The RMS of the displacement's components, `a` against `b` (m).
fn displacement_rms(a: &[(Vec2, f64)], b: &[(Vec2, f64)]) -> f64 {
    let (mut ss, mut k) = (0.0, 0usize);
    for ((a, _), (b, _)) in a.iter().zip(b) {
        let d = *a - *b;
        ss += d.x * d.x + d.y * d.y;
        k += 2;
    }
    (ss / k.max(1) as f64).sqrt()
}

/// The floor's friction spread of the robot `fitted` (its own is ignored)
/// from the measurements `raw` of a fit with `free` fitted coordinates: the
/// spread whose noisy replays of `fitted` leave residuals about its replay at
/// the mean as wide as the measurements leave.
///
/// Matched on the robot the fit hands over, not on the search's point: a
/// friction the overlay does not write (a flat profile's minimum) would give
/// a spread that fits another robot (the test's floor of friction 1.0 and
/// spread 0.35, fitted from 0.6: 0.24 where the written robot's is 0.30; on
/// seed 53, a minimum of 1.3, held-out means 2.9 mm off where they are 2.4
/// now). Matched on the measurements as recorded, not on the bias-corrected
/// targets: a noisy replay's deviation from the replay at the mean carries
/// the same bias (the mean effect of the noise) as the recorded one does,
/// and taking it off one side only made the spread that matches 10-20 % too
/// small. The residuals' degrees of freedom (the fitted coordinates) are
/// given back as well.
fn match_spread(
    model: &Model<'_>,
    fitted: &RobotParams,
    raw: &[(Vec2, f64)],
    free: usize,
) -> Estimate {
    let pred = model.replay_on(fitted, None);
    let m = (3 * raw.len()) as f64;
    let rms = (m / (m - free as f64).max(1.0)).sqrt() * displacement_rms(raw, &pred);
    fit_spread(model, fitted, &pred, rms)
}

/// The floor's friction spread that makes the noisy robot's residuals as wide as
/// the measured ones (simulated moments over a grid, interpolated).
fn fit_spread(
    model: &Model<'_>,
    fitted: &RobotParams,
    pred: &[(Vec2, f64)],
    measured_rms_m: f64,
) -> Estimate {
    let grid = [0.0, 0.15, 0.3, 0.45, 0.6, 0.8];
    let rms_at = |spread: f64, seed: u64| -> f64 {
        let mut p = fitted.clone();
        p.friction_spread = spread;
        displacement_rms(&model.replay_on(&p, Some(seed)), pred)
    };
    let curve: Vec<f64> = grid
        .par_iter()
        .map(|&s| 0.5 * (rms_at(s, 11) + rms_at(s, 12)))
        .collect();
    // The first grid interval that brackets the measured spread.
    let mut value = None;
    for w in 0..grid.len() - 1 {
        let (a, b) = (curve[w], curve[w + 1]);
        if (a - measured_rms_m) * (b - measured_rms_m) <= 0.0 && (b - a).abs() > 1e-12 {
            let f = (measured_rms_m - a) / (b - a);
            value = Some(grid[w] + f * (grid[w + 1] - grid[w]));
            break;
        }
    }
    let slope = (curve[grid.len() - 1] - curve[0]) / (grid[grid.len() - 1] - grid[0]);
    match value {
        Some(v) => {
            // The residual RMS's own sampling error (~1/sqrt(2n)) through the slope.
            let n = pred.len().max(1) as f64;
            let half = 1.96 * measured_rms_m / (2.0 * 2.0 * n).sqrt() / slope.abs().max(1e-9);
            Estimate {
                name: "friction_spread".into(),
                value: v,
                lo: (v - half).max(0.0),
                hi: v + half,
                laplace_half_width: half,
                identified: half <= 0.25 * v.max(0.05),
                why: (half > 0.25 * v.max(0.05)).then(|| {
                    "the residuals' spread barely changes with it: record more primitives"
                        .to_string()
                }),
            }
        }
        None => Estimate {
            name: "friction_spread".into(),
            value: fitted.friction_spread,
            lo: f64::NAN,
            hi: f64::NAN,
            laplace_half_width: f64::INFINITY,
            identified: false,
            why: Some(format!(
                "the measured residual RMS ({:.2} mm) lies outside what spreads 0..0.8 give \
                 ({:.2}..{:.2} mm): the model misses something systematic, or the camera's \
                 noise dominates; record the robot at rest (two poses without a primitive) to \
                 measure the camera's noise",
                measured_rms_m * 1000.0,
                curve[0] * 1000.0,
                curve[grid.len() - 1] * 1000.0
            )),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An overlay key is set with its interval when identified and left as a
    /// comment with the reason when not; either way the text stays TOML.
    #[test]
    fn overlay_lines_set_what_is_pinned_and_comment_out_the_rest() {
        let e = |identified: bool| Estimate {
            name: "x".into(),
            value: 1234.56789,
            lo: 1200.0,
            hi: 1260.0,
            laplace_half_width: 10.0,
            identified,
            why: (!identified).then(|| "flat profile".to_string()),
        };
        let mut s = String::from("[t]\n");
        overlay_line(&mut s, "a", Some(&e(true)), 1);
        overlay_line(&mut s, "b", Some(&e(false)), 5);
        overlay_line(&mut s, "c", None, 5);
        assert_eq!(
            s,
            "[t]\na = 1234.6  # 95 % 1200.0..1260.0\n\
             # b = 1234.56789 not set: unidentified (flat profile)\n"
        );
        let v: toml::Value = toml::from_str(&s).expect("TOML");
        assert_eq!(v["t"]["a"].as_float(), Some(1234.6));
        assert!(v["t"].get("b").is_none());
    }

    /// Springs the config wrote down, which the fit holds, stay in the overlay:
    /// pasted in place of the config's `[sim.robot]`, it is the robot fitted.
    #[test]
    fn the_overlay_keeps_the_springs_the_config_wrote_down() {
        let mut strokes = [1.0; 20];
        strokes[7] = 1.05;
        let report = FitReport {
            recordings: vec![],
            scales: vec![],
            primitives: 0,
            skipped: 0,
            estimates: vec![],
            springs: vec![],
            springs_evidence: None,
            friction_spread: None,
            rms_mm: 0.0,
            rms_rot_deg: 0.0,
            per_primitive: vec![],
            residuals: vec![],
            chained: 0,
            rested: 0,
            still_pairs: 0,
            evaluations: 0,
            refinements: vec![],
            elapsed_s: 0.0,
            fitted: RobotParams {
                spring_strokes: Some(strokes),
                ..RobotParams::default()
            },
        };
        let v: toml::Value = toml::from_str(&overlay_toml(&report)).expect("TOML");
        let got = v["sim"]["robot"]["spring_strokes"].as_array().unwrap();
        assert_eq!(got.len(), 20);
        assert_eq!(got[7].as_float(), Some(1.05));
        assert!(v["sim"]["robot"].get("spring_resistances").is_none());
        // A springs stage the evidence did not keep says so, in a comment.
        let rejected = FitReport {
            springs_evidence: Some(SpringsEvidence {
                log_bayes_factor: -1.5,
                fit_gain: 4.0,
                occam: 5.5,
                bar: Some(KEEP_SPRINGS_AT),
                kept: false,
            }),
            ..report
        };
        let overlay = overlay_toml(&rejected);
        assert!(
            overlay.contains("# springs stage: not kept (ln Bayes factor -1.50"),
            "{overlay}"
        );
        let _: toml::Value = toml::from_str(&overlay).expect("TOML");
    }

    /// Ten primitives per repeat of the identification plan's kinds (chained
    /// and rested) of the robot `robot` makes of `config/sim.toml`'s (drift and noise off,
    /// springs alike unless it writes them), recorded through the daemon's
    /// executor and supervisor on the headless simulator and read back from the
    /// files.
    fn small_case(repeats: usize, robot: impl FnOnce(&mut RobotParams)) -> (Rect, Vec<Recording>) {
        let mut config = crate::config::Config::load(std::path::Path::new("config/sim.toml"))
            .expect("config/sim.toml loads");
        let r = &mut config.sim.robot;
        r.drift_bias_rad_per_m = Some(0.0);
        r.velocity_noise = 0.0;
        r.friction_spread = 0.0;
        r.supply_noise_v = 0.0;
        r.drift_rad_per_m = 0.0;
        r.spring_spread = 0.0;
        r.resistance_spread = 0.0;
        robot(r);
        let plan: plan::Plan = toml::from_str(&format!(
            "name = \"t\"\nseed = 3\n\
             [[block]]\nlabel = \"chained\"\nmode = \"sustained\"\nrepeats = {repeats}\n\
             [[block]]\nlabel = \"rested\"\nmode = \"rested\"\nrepeats = {repeats}\n",
        ))
        .unwrap();
        static CASE: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let k = CASE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let out = std::env::temp_dir().join(format!("brittlestar-fit-{}-{k}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let sim = plan::simulate(&config, &plan, 5, &out, 0.0, 0.0).unwrap();
        assert_eq!(sim.primitives, 10 * repeats);
        let floor = config.tank.floor();
        let recs: Vec<Recording> = sim
            .recordings
            .iter()
            .map(|p| read::read_recording(p, Some(floor)).unwrap())
            .collect();
        let _ = std::fs::remove_dir_all(&out);
        (floor, recs)
    }

    /// The default robot with the noise off, as [`small_case`]'s recordings.
    fn quiet_default() -> RobotParams {
        RobotParams {
            velocity_noise: 0.0,
            friction_spread: 0.0,
            supply_noise_v: 0.0,
            drift_rad_per_m: 0.0,
            ..RobotParams::default()
        }
    }

    /// The fit's options for [`small_case`]: `budget` replays of the search,
    /// a short bootstrap, no noise fit (the recordings have none).
    fn small_options(budget: usize) -> Options {
        Options {
            budget,
            bootstrap: 50,
            noise: false,
            ..Options::default()
        }
    }

    /// The friction spread is matched on the measurements as recorded. On a
    /// robot whose only noise is the floor's (spread 0.35; 120 primitives),
    /// with its own parameters, simulated moments give its spread back within
    /// their interval; matched on the
    /// targets with the noise's mean effect taken off (as the fit did before
    /// 2026-12-25), the noisy replays, which still carry that effect, look
    /// wider than the measurements and the spread comes out smaller.
    #[test]
    fn the_friction_spread_is_matched_on_the_measurements_as_recorded() {
        let spread = 0.35;
        let (floor, recs) = small_case(12, |r| {
            r.limb_strengths = Some([1.0; 5]);
            r.friction_spread = spread;
        });
        // The robot small_case recorded, as small_case makes it.
        let config = crate::config::Config::load(std::path::Path::new("config/sim.toml"))
            .expect("config/sim.toml loads");
        let truth = RobotParams {
            limb_strengths: Some([1.0; 5]),
            drift_bias_rad_per_m: Some(0.0),
            velocity_noise: 0.0,
            supply_noise_v: 0.0,
            drift_rad_per_m: 0.0,
            spring_spread: 0.0,
            resistance_spread: 0.0,
            friction_spread: spread,
            ..config.sim.robot
        };
        let model = Model {
            base: truth.clone(),
            floor,
            recordings: &recs,
        };
        let x = point_of(&truth);
        let pred = model.predict(&x);
        let rms = |a: &[(Vec2, f64)]| displacement_rms(a, &pred);
        let raw = model.measured();
        let e = fit_spread(&model, &truth, &pred, rms(&raw));
        // 120 primitives: 0.331 +- 0.027 (0.313 on the corrected targets).
        assert!(
            (e.value - spread).abs() <= e.laplace_half_width,
            "{} +- {} against {spread}",
            e.value,
            e.laplace_half_width
        );
        let noisy: Vec<Vec<(Vec2, f64)>> = (0..NOISE_SAMPLES)
            .map(|k| model.predict_noisy(&x, 7_000 + k as u64))
            .collect();
        let target = take_off(&raw, &noise_gap(&noisy, &pred));
        let corrected = fit_spread(&model, &truth, &pred, rms(&target));
        assert!(
            corrected.value < e.value,
            "{} against {}",
            corrected.value,
            e.value
        );
    }

    /// The friction spread is matched on the robot the fit hands over, with
    /// its friction as written (the base's when the profile does not pin it),
    /// not at the profile's minimum. A floor of friction 1.0 (spread 0.35)
    /// fitted from the default 0.6: the profile's minimum moves off 0.6, and
    /// the spread reported is the one matched on `report.fitted` (the drift
    /// at its estimate, as the fit matches it).
    #[test]
    fn the_friction_spread_is_matched_on_the_robot_the_fit_hands_over() {
        let (floor, recs) = small_case(2, |r| {
            r.friction_mu = 1.0;
            r.friction_spread = 0.35;
        });
        let base = quiet_default();
        let opts = Options {
            noise: true,
            springs: false,
            ..small_options(60)
        };
        let report = fit(&base, floor, &recs, &opts, |_, _| {}).unwrap();
        let mu = &report.estimates[MU];
        assert_ne!(
            mu.value, base.friction_mu,
            "the profile's minimum moved: {mu:?}"
        );
        let written = if mu.identified {
            mu.value
        } else {
            base.friction_mu
        };
        assert_eq!(report.fitted.friction_mu, written);
        let matched_on = RobotParams {
            drift_bias_rad_per_m: Some(report.estimates[8].value),
            ..report.fitted.clone()
        };
        let model = Model {
            base: base.clone(),
            floor,
            recordings: &recs,
        };
        let again = match_spread(&model, &matched_on, &model.measured(), SEARCHED.len());
        let got = report.friction_spread.expect("the spread was fitted");
        assert_eq!(got.value, again.value, "{got:?} against {again:?}");
    }

    /// Recovery on a small case: a robot whose limbs differ (written down) and
    /// whose noise is off, ten primitives of the identification plan's kinds
    /// (chained and rested), recorded through the daemon's executor and
    /// supervisor on the headless simulator and read back from the files: the
    /// fit finds each strength within 5 % and the cooling within 10 %; an
    /// unmoved fit (budget 1) does not, so the test can fail.
    #[test]
    fn the_fit_recovers_a_robot_written_down() {
        let truth = [1.16, 0.90, 1.02, 0.86, 1.06];
        let (floor, recs) = small_case(1, |r| {
            r.limb_strengths = Some(truth);
            r.sma.convection_w_m2_k = 1250.0;
        });
        // The fit starts from the default robot, noise as the truth's.
        let base = quiet_default();
        let opts = small_options(260);
        let report = fit(&base, floor, &recs, &opts, |_, _| {}).unwrap();
        let got = report.fitted.limb_strengths.unwrap();
        for (k, (g, t)) in got.iter().zip(truth).enumerate() {
            assert!(
                (g / t - 1.0).abs() < 0.05,
                "limb {k}: {g} against {t}: {got:?}"
            );
        }
        let c = report.estimates[6].value;
        assert!((c / 1250.0 - 1.0).abs() < 0.10, "convection {c}");
        assert!(report.rms_mm < 1.0, "{}", report.rms_mm);
        // Neither the search nor the refinement: the start stays, far off.
        let unmoved = fit(
            &base,
            floor,
            &recs,
            &Options {
                budget: 1,
                refine: false,
                ..opts.clone()
            },
            |_, _| {},
        )
        .unwrap();
        let off = unmoved.estimates[..5]
            .iter()
            .zip(truth)
            .map(|(e, t)| (e.value / t - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(off > 0.05, "{off}");
        // The refinement alone, from the same start, gets there too: the replay
        // at the mean is smooth enough for Gauss-Newton steps.
        let refined = fit(
            &base,
            floor,
            &recs,
            &Options {
                budget: 1,
                ..opts.clone()
            },
            |_, _| {},
        )
        .unwrap();
        let got = refined.fitted.limb_strengths.unwrap();
        for (k, (g, t)) in got.iter().zip(truth).enumerate() {
            assert!(
                (g / t - 1.0).abs() < 0.05,
                "refined only, limb {k}: {g} against {t}: {got:?}"
            );
        }
    }

    /// The springs' evidence against the exact one: on a linear model with
    /// Gaussian noise the Laplace approximation is exact, so `springs_evidence`
    /// must give the log ratio of the two models' marginal likelihoods computed
    /// the long way (their m x m covariances). With the springs at 0 in truth it
    /// stays under the bar; drawn at three prior widths, it clears it.
    #[test]
    fn the_springs_evidence_is_the_exact_bayes_factor_of_a_linear_model() {
        let (m, q, k) = (80, 3, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut normal = || {
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let jac = DMatrix::from_fn(m, q + k, |_, _| normal());
        let noise = DVector::from_fn(m, |_, _| normal());
        let jo = jac.columns(0, q).into_owned();
        let js = jac.columns(q, k).into_owned();
        let theta_o = DVector::from_vec(vec![0.5, -1.0, 2.0]);
        let weights = [2.0, 3.0, 1.5, 2.5, 4.0];
        let evidence = |theta_s: &DVector<f64>| -> (SpringsEvidence, f64) {
            let y = &jo * &theta_o + &js * theta_s + &noise;
            // The springs at 0: least squares over the others.
            let fit0 = (jo.transpose() * &jo)
                .lu()
                .solve(&(jo.transpose() * &y))
                .unwrap();
            let ss_before = (&y - &jo * fit0).norm_squared();
            let s2 = ss_before / (m - q) as f64;
            // The stage's point: the others and the springs with the prior's
            // residuals `w * theta` (weights scaled by the residual scale).
            let w: Vec<f64> = weights.iter().map(|c| c * s2.sqrt()).collect();
            let mut a = jac.transpose() * &jac;
            for (i, wi) in w.iter().enumerate() {
                a[(q + i, q + i)] += wi * wi;
            }
            let fit1 = a.lu().solve(&(jac.transpose() * &y)).unwrap();
            let prior_ss: f64 = (0..k).map(|i| (w[i] * fit1[q + i]).powi(2)).sum();
            let ss_after = (&y - &jac * &fit1).norm_squared() + prior_ss;
            let priors: Vec<(usize, f64)> = w
                .iter()
                .enumerate()
                .map(|(i, wi)| (q + i, wi * wi))
                .collect();
            let stage = Refined {
                steps: 1,
                ss_before,
                ss_after,
                evaluations: 0,
            };
            let ev = springs_evidence(&jac, q, &priors, &stage, KEEP_SPRINGS_AT);
            // Exact: the prior of the springs N(0, s2 W^-2) and the noise's
            // N(0, s2) make y ~ N(J_o theta_o, s2 C), C = I + J_s W^-2 J_s^T,
            // with theta_o flat.
            let log_marginal = |c: &DMatrix<f64>| -> f64 {
                let ci = c.clone().try_inverse().unwrap();
                let f = jo.transpose() * &ci * &jo;
                let fi = f.clone().try_inverse().unwrap();
                let p = &ci - &ci * &jo * fi * jo.transpose() * &ci;
                let quad = (y.transpose() * p * &y)[(0, 0)];
                -0.5 * quad / s2 - 0.5 * c.determinant().ln() - 0.5 * f.determinant().ln()
            };
            let mut c1 = DMatrix::<f64>::identity(m, m);
            for (i, wi) in w.iter().enumerate() {
                let col = js.column(i);
                c1 += (col * col.transpose()) / (wi * wi);
            }
            let exact = log_marginal(&c1) - log_marginal(&DMatrix::identity(m, m));
            (ev, exact)
        };
        for (theta_s, keep) in [
            (DVector::zeros(k), false),
            (DVector::from_fn(k, |i, _| 3.0 / weights[i]), true),
        ] {
            let (ev, exact) = evidence(&theta_s);
            assert!(
                (ev.log_bayes_factor - exact).abs() < 1e-6 * (1.0 + exact.abs()),
                "{ev:?} against {exact}"
            );
            assert!(ev.occam > 0.0, "{ev:?}");
            assert_eq!(ev.kept, keep, "{ev:?}");
        }
    }

    /// A diverged replay leaves NaN in the Jacobian: nalgebra's SVD and
    /// symmetric eigen-solver do not return on it (measured: a 5 x 5 SVD with
    /// one NaN pair ran past 60 s), so neither may see it. No interval and no
    /// evidence come out instead, and the fit ends.
    #[test]
    fn a_nan_jacobian_gives_no_interval_and_no_evidence_instead_of_hanging() {
        let mut a = DMatrix::<f64>::identity(5, 5);
        a[(1, 2)] = f64::NAN;
        assert!(pseudo_inverse(&a).is_none());
        let jac = DMatrix::from_fn(12, 5, |i, j| {
            if i == 3 && j == 4 {
                f64::NAN
            } else {
                (i + j) as f64
            }
        });
        let stage = Refined {
            steps: 1,
            ss_before: 10.0,
            ss_after: 8.0,
            evaluations: 0,
        };
        let ev = springs_evidence(&jac, 3, &[(3, 4.0), (4, 4.0)], &stage, KEEP_SPRINGS_AT);
        assert!(!ev.kept && ev.occam == f64::INFINITY, "{ev:?}");
    }

    /// The springs stage on a small case: the robot's limbs alike but two of
    /// limb 2's springs heating at different rates (its ccw and cw flank springs'
    /// resistances written down at 0.93 and 1.07, so their sweeps differ). From
    /// the default robot (steps only), the stage finds both off 1 on the right
    /// side and further from 1 than any other spring, and their evidence is
    /// strong (twenty primitives). On ten it is not yet, and weighed
    /// (`keep_springs_at`) they are not kept: the fit is then the one without
    /// the stage. Without the stage, no spring is fitted.
    #[test]
    fn the_springs_stage_finds_springs_that_heat_differently() {
        let mut res = [1.0; SPRINGS];
        res[10] = 0.93;
        res[11] = 1.07;
        let (floor, recs) = small_case(2, |r| r.spring_resistances = Some(res));
        let base = RobotParams {
            resistance_spread: 0.04,
            spring_spread: 0.0,
            ..quiet_default()
        };
        let opts = small_options(1);
        let report = fit(&base, floor, &recs, &opts, |_, _| {}).unwrap();
        assert_eq!(report.springs.len(), SPRINGS, "only the resistances");
        let got = report.fitted.spring_resistances.expect("fitted");
        // The two springs furthest from 1 are the two written off it, each on
        // its side.
        let mut by_departure: Vec<usize> = (0..SPRINGS).collect();
        by_departure.sort_by(|&a, &b| (got[b] - 1.0).abs().total_cmp(&(got[a] - 1.0).abs()));
        let mut top = [by_departure[0], by_departure[1]];
        top.sort_unstable();
        assert_eq!(top, [10, 11], "{got:?}");
        assert!(got[10] < 0.98 && got[11] > 1.02, "{got:?}");
        let ev = report.springs_evidence.expect("the stage ran");
        assert!(ev.kept && ev.log_bayes_factor >= KEEP_SPRINGS_AT, "{ev:?}");
        // On ten primitives the same springs do not yet pay for twenty: weighed,
        // they are not kept, and the fit is the one without the stage.
        let (floor1, recs1) = small_case(1, |r| r.spring_resistances = Some(res));
        let weighed = fit(
            &base,
            floor1,
            &recs1,
            &Options {
                keep_springs_at: KEEP_SPRINGS_AT,
                ..opts.clone()
            },
            |_, _| {},
        )
        .unwrap();
        let ev1 = weighed.springs_evidence.expect("the stage ran");
        assert!(
            !ev1.kept && ev1.log_bayes_factor < KEEP_SPRINGS_AT,
            "{ev1:?}"
        );
        assert!(weighed.springs.is_empty());
        assert_eq!(weighed.fitted.spring_resistances, None);
        let plain = fit(
            &base,
            floor1,
            &recs1,
            &Options {
                springs: false,
                ..opts.clone()
            },
            |_, _| {},
        )
        .unwrap();
        assert_eq!(weighed.fitted.limb_strengths, plain.fitted.limb_strengths);
        assert!(overlay_toml(&weighed).contains("# springs stage: not kept"));
        let overlay = overlay_toml(&report);
        assert!(
            overlay.contains("# spring_resistances: fitted"),
            "{overlay}"
        );
        // The strokes were neither fitted (spread 0) nor written: none in it.
        assert!(!overlay.contains("spring_strokes"), "{overlay}");
        let without = fit(
            &base,
            floor,
            &recs,
            &Options {
                springs: false,
                ..opts.clone()
            },
            |_, _| {},
        )
        .unwrap();
        assert!(without.springs.is_empty());
        assert_eq!(without.fitted.spring_resistances, None);
    }
}
