//! The fit's local refinement: Levenberg-Marquardt steps from the point the
//! CMA-ES search ([`crate::optim`]) stopped at, on the same residuals. The
//! replay of the robot with its noise at the mean is deterministic and smooth
//! in the parameters, so once the search is near the optimum a few
//! Gauss-Newton steps (each one Jacobian: one replay per parameter) reach it
//! where the search would need thousands of replays more.
//!
//! It owns the step rule only: it must not choose the parameters, the
//! residuals or the bounds (the parent module passes them), nor report
//! anything.

use nalgebra::{DMatrix, DVector};

/// What a refinement did.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Refined {
    /// Steps taken (each lowered the sum of squares).
    pub steps: usize,
    /// The sum of squares before and after.
    pub ss_before: f64,
    pub ss_after: f64,
    /// Residual vectors computed (replays), the Jacobians' included.
    pub evaluations: usize,
}

/// At most this many Jacobians.
pub(super) const MAX_JACOBIANS: usize = 8;
/// Damped tries per Jacobian before the refinement gives up.
const TRIES: usize = 6;

/// The most residual vectors a refinement of `q` free coordinates computes.
pub(super) fn max_evaluations(q: usize) -> usize {
    1 + MAX_JACOBIANS * (q + TRIES)
}

/// Refines `x` (the coordinates `free` of it move, each within `bounds`) to
/// lower `|residuals(x)|^2`. `residuals` returns the residual vector (measured
/// minus predicted, in units of their scale), or `None` when the replay
/// diverged (a step there is refused). `fix` brings a point back to its
/// canonical form (the strengths at a mean of 1) after each step; `tick` is
/// called after every residual vector.
pub(super) fn refine(
    x: &mut [f64],
    free: &[usize],
    bounds: &[(f64, f64)],
    mut residuals: impl FnMut(&[f64]) -> Option<Vec<f64>>,
    fix: impl Fn(&mut [f64]),
    mut tick: impl FnMut(),
) -> Refined {
    let ss = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut evaluations = 0usize;
    let mut eval = |x: &[f64], evaluations: &mut usize| {
        *evaluations += 1;
        tick();
        residuals(x)
    };
    let Some(mut r0) = eval(x, &mut evaluations) else {
        return done(0, f64::INFINITY, f64::INFINITY, evaluations);
    };
    let ss_before = ss(&r0);
    let mut ss0 = ss_before;
    let mut lambda = 1e-3;
    let mut steps = 0;
    let q = free.len();
    for _ in 0..MAX_JACOBIANS {
        let Some(jac) = forward_jacobian(
            x,
            free,
            |j| bounds[j],
            0.002,
            &r0,
            |xj| eval(xj, &mut evaluations),
        ) else {
            return done(steps, ss_before, ss0, evaluations);
        };
        let jtj = jac.transpose() * &jac;
        let g = jac.transpose() * DVector::from_column_slice(&r0);
        let mut improved = false;
        for _ in 0..TRIES {
            let mut a = jtj.clone();
            for d in 0..q {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.lu().solve(&g) else {
                lambda *= 10.0;
                continue;
            };
            let mut xt = x.to_vec();
            for (k, &j) in free.iter().enumerate() {
                let (lo, hi) = bounds[j];
                xt[j] = (xt[j] + step[k]).clamp(lo, hi);
            }
            fix(&mut xt);
            match eval(&xt, &mut evaluations) {
                Some(rt) if ss(&rt) < ss0 => {
                    let gain = (ss0 - ss(&rt)) / ss0.max(1e-300);
                    x.copy_from_slice(&xt);
                    ss0 = ss(&rt);
                    r0 = rt;
                    lambda = (lambda / 3.0).max(1e-7);
                    steps += 1;
                    improved = true;
                    if gain < 1e-4 {
                        return done(steps, ss_before, ss0, evaluations);
                    }
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        if !improved {
            break;
        }
    }
    done(steps, ss_before, ss0, evaluations)
}

/// The Jacobian of the predictions at `x` over the coordinates `free`, by
/// forward differences: each a `share` of its range (`bounds`), stepped
/// inward at a bound. `r0` is the residual vector at `x`; `residuals` gives it
/// at a stepped point, or `None` when that replay diverged (then so does the
/// Jacobian). Residuals are measured minus predicted, so a column is `-dr/dθ`.
pub(super) fn forward_jacobian(
    x: &[f64],
    free: &[usize],
    bounds: impl Fn(usize) -> (f64, f64),
    share: f64,
    r0: &[f64],
    mut residuals: impl FnMut(&[f64]) -> Option<Vec<f64>>,
) -> Option<DMatrix<f64>> {
    let mut jac = DMatrix::zeros(r0.len(), free.len());
    for (k, &j) in free.iter().enumerate() {
        let (lo, hi) = bounds(j);
        let h0 = share * (hi - lo);
        let h = if x[j] + h0 > hi { -h0 } else { h0 };
        let mut xj = x.to_vec();
        xj[j] += h;
        let rj = residuals(&xj)?;
        for (i, (a, b)) in r0.iter().zip(&rj).enumerate() {
            jac[(i, k)] = (a - b) / h;
        }
    }
    Some(jac)
}

fn done(steps: usize, ss_before: f64, ss_after: f64, evaluations: usize) -> Refined {
    Refined {
        steps,
        ss_before,
        ss_after,
        evaluations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A curved least-squares problem (Rosenbrock's, as residuals) from a
    /// point a coarse search could have stopped at: the refinement reaches its
    /// minimum, keeps within the bounds and only ever lowers the sum.
    #[test]
    fn it_reaches_the_minimum_of_a_curved_valley() {
        let res = |x: &[f64]| Some(vec![10.0 * (x[1] - x[0] * x[0]), 1.0 - x[0], 0.0 * x[2]]);
        let mut x = vec![0.7, 0.4, 5.0];
        let bounds = [(-2.0, 2.0), (-2.0, 2.0), (0.0, 10.0)];
        let mut ticks = 0;
        let r = refine(&mut x, &[0, 1], &bounds, res, |_| {}, || ticks += 1);
        assert!(r.ss_after < r.ss_before * 1e-3, "{r:?}");
        assert!(
            (x[0] - 1.0).abs() < 0.05 && (x[1] - 1.0).abs() < 0.1,
            "{x:?}"
        );
        assert_eq!(x[2], 5.0, "a coordinate not freed does not move");
        assert_eq!(r.evaluations, ticks);
        assert!(r.evaluations <= max_evaluations(2));
    }

    #[test]
    fn a_diverging_replay_is_never_stepped_to_and_the_bounds_hold() {
        // The minimum lies outside the box; past 1.5 the replay "diverges".
        let res = |x: &[f64]| (x[0] <= 1.5).then(|| vec![x[0] - 3.0]);
        let mut x = vec![0.0];
        let r = refine(&mut x, &[0], &[(-1.0, 2.0)], res, |_| {}, || {});
        assert!(x[0] <= 1.5 && x[0] > 0.0, "{x:?}");
        assert!(r.ss_after < r.ss_before);
    }

    #[test]
    fn fix_brings_each_step_back_to_its_canonical_form() {
        // Only the ratio of the two is seen; fix keeps their mean at 1.
        let res = |x: &[f64]| Some(vec![x[0] / (x[0] + x[1]) - 0.25]);
        let mut x = vec![1.0, 1.0];
        let fix = |x: &mut [f64]| {
            let m = 0.5 * (x[0] + x[1]);
            x[0] /= m;
            x[1] /= m;
        };
        refine(&mut x, &[0, 1], &[(0.1, 3.0), (0.1, 3.0)], res, fix, || {});
        assert!((x[0] + x[1] - 2.0).abs() < 1e-9, "{x:?}");
        assert!((x[0] / (x[0] + x[1]) - 0.25).abs() < 1e-3, "{x:?}");
    }
}
