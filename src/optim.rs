//! Black-box minimisation over a box of named parameters: the one optimiser the
//! primitive learner (`learn-primitives`, issue 28) and the simulator fit (`fit-sim`,
//! issue 29) share. The optimiser is CMA-ES from the `cmaes` crate, chosen once for
//! both; random search at the same budget is its baseline, so that every figure a
//! search prints can stand beside what chance gives.
//!
//! It owns the search space (names, bounds, the scaling to the unit cube in which the
//! optimiser works), the seed, the budget, bound handling, infeasible points and the
//! trace of every evaluation in a reproducible order. It must not know what a
//! primitive, a robot or a recording is: callers turn a point into a candidate and a
//! candidate into a number (or an [`Infeasible`] reason).
//!
//! Bounds: CMA-ES samples in unbounded unit-cube coordinates; a sample is clamped into
//! the box before it is evaluated and its distance outside is added as a quadratic
//! penalty, so the search is pulled back inside. An infeasible candidate (one the
//! caller refuses, for instance a library the safety rules reject) scores
//! [`INFEASIBLE`] plus that penalty: the optimiser ranks it last and it is never the
//! best.
//!
//! Reproducibility: the same space, settings and a deterministic objective give the
//! same trace, whatever the thread count. Evaluations within one CMA-ES generation run
//! in parallel (rayon), and the trace orders each generation's points by their
//! coordinates, so that the order does not depend on which thread finished first.

use std::sync::Mutex;

use cmaes::{CMAESOptions, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

/// The score of an infeasible candidate (before the out-of-bounds penalty): worse than
/// any objective a caller returns.
pub const INFEASIBLE: f64 = 1.0e12;

/// One free parameter: its name (as the caller's report prints it) and its closed range.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Param {
    pub name: String,
    pub lo: f64,
    pub hi: f64,
}

impl Param {
    pub fn new(name: impl Into<String>, lo: f64, hi: f64) -> Self {
        Self {
            name: name.into(),
            lo,
            hi,
        }
    }
}

/// The search space: a box of named parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Space {
    params: Vec<Param>,
}

/// What is wrong with a space or with settings, for the caller to report.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OptimError {
    #[error("the search space has no free parameter")]
    Empty,
    #[error("parameter `{name}`: the range [{lo}, {hi}] must be finite with lo < hi")]
    BadRange { name: String, lo: f64, hi: f64 },
    #[error("parameter `{0}` is declared twice")]
    Duplicate(String),
    #[error("the start point has {got} coordinates; the space has {want} parameters")]
    StartDimension { got: usize, want: usize },
    #[error("the start point's `{name}` = {value} lies outside [{lo}, {hi}]")]
    StartOutside {
        name: String,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("the budget must be at least 1 evaluation")]
    NoBudget,
    #[error("the initial step must lie in (0, 1] (a fraction of each range); got {0}")]
    BadStep(f64),
    #[error("the CMA-ES options were refused: {0}")]
    Cmaes(String),
    #[error("could not start the evaluation threads: {0}")]
    Threads(String),
}

impl Space {
    /// A space of these parameters; refused when empty, a range is not finite and
    /// increasing, or a name repeats.
    pub fn new(params: Vec<Param>) -> Result<Self, OptimError> {
        if params.is_empty() {
            return Err(OptimError::Empty);
        }
        for (i, p) in params.iter().enumerate() {
            if !(p.lo.is_finite() && p.hi.is_finite() && p.lo < p.hi) {
                return Err(OptimError::BadRange {
                    name: p.name.clone(),
                    lo: p.lo,
                    hi: p.hi,
                });
            }
            if params[..i].iter().any(|q| q.name == p.name) {
                return Err(OptimError::Duplicate(p.name.clone()));
            }
        }
        Ok(Self { params })
    }

    pub fn params(&self) -> &[Param] {
        &self.params
    }

    pub fn dim(&self) -> usize {
        self.params.len()
    }

    /// The point in parameter units for unit-cube coordinates, each clamped into [0, 1].
    pub fn point_from_unit(&self, unit: &[f64]) -> Vec<f64> {
        self.params
            .iter()
            .zip(unit)
            .map(|(p, u)| p.lo + u.clamp(0.0, 1.0) * (p.hi - p.lo))
            .collect()
    }

    /// Unit-cube coordinates for a point in parameter units (not clamped).
    pub fn unit_from_point(&self, point: &[f64]) -> Vec<f64> {
        self.params
            .iter()
            .zip(point)
            .map(|(p, x)| (x - p.lo) / (p.hi - p.lo))
            .collect()
    }

    /// The squared distance of unit-cube coordinates outside [0, 1]^n.
    fn outside_penalty(unit: &[f64]) -> f64 {
        unit.iter()
            .map(|u| {
                let d = if *u < 0.0 {
                    -u
                } else if *u > 1.0 {
                    u - 1.0
                } else {
                    0.0
                };
                d * d
            })
            .sum()
    }

    fn check_start(&self, start: &[f64]) -> Result<(), OptimError> {
        if start.len() != self.dim() {
            return Err(OptimError::StartDimension {
                got: start.len(),
                want: self.dim(),
            });
        }
        for (p, x) in self.params.iter().zip(start) {
            if !(x.is_finite() && *x >= p.lo && *x <= p.hi) {
                return Err(OptimError::StartOutside {
                    name: p.name.clone(),
                    value: *x,
                    lo: p.lo,
                    hi: p.hi,
                });
            }
        }
        Ok(())
    }
}

/// The search method: the optimiser or its baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// CMA-ES (`cmaes` crate), restarted with a doubled population (IPOP) whenever a
    /// run converges before the budget is spent.
    Cmaes,
    /// Uniform random points in the box: the baseline at the same budget.
    Random,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Cmaes => "cmaes",
            Method::Random => "random",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cmaes" => Ok(Method::Cmaes),
            "random" => Ok(Method::Random),
            other => Err(format!(
                "unknown search method `{other}`: expected `cmaes` or `random`"
            )),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How one search runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub method: Method,
    /// Objective evaluations in all (the trace holds exactly this many).
    pub budget: usize,
    pub seed: u64,
    /// Where CMA-ES starts, in parameter units (the middle of the box when `None`).
    /// Random search evaluates it first when given, so both methods see it.
    pub start: Option<Vec<f64>>,
    /// CMA-ES's initial step, as a fraction of each parameter's range.
    pub step: f64,
    /// CMA-ES's first population (its default `4 + 3 ln n` when `None`).
    pub population: Option<usize>,
    /// Evaluation threads (0: one per core). 1 for an objective that must run one
    /// candidate at a time (a real robot).
    pub threads: usize,
}

impl Settings {
    pub fn new(method: Method, budget: usize, seed: u64) -> Self {
        Self {
            method,
            budget,
            seed,
            start: None,
            step: 0.3,
            population: None,
            threads: 0,
        }
    }
}

/// Why a candidate was not scored (the caller's words, kept in the trace).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Infeasible(pub String);

/// One evaluation, in the trace's order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Eval {
    /// 0-based position in the trace.
    pub index: usize,
    /// The point as evaluated (inside the box), in parameter units.
    pub point: Vec<f64>,
    /// The objective, or why the candidate was refused.
    pub value: Result<f64, Infeasible>,
}

/// Every evaluation of one search, and its best.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Trace {
    pub method: Method,
    pub seed: u64,
    pub evals: Vec<Eval>,
    /// CMA-ES runs (1 + restarts); 0 for random search.
    pub runs: usize,
}

impl Trace {
    /// The feasible evaluation with the lowest objective (the first of equals).
    pub fn best(&self) -> Option<&Eval> {
        self.evals
            .iter()
            .filter(|e| e.value.is_ok())
            .min_by(|a, b| feasible(a).total_cmp(&feasible(b)))
    }

    /// The best feasible objective after each evaluation (`None` before the first
    /// feasible one): the curve "objective against trials".
    pub fn best_so_far(&self) -> Vec<Option<f64>> {
        let mut best: Option<f64> = None;
        self.evals
            .iter()
            .map(|e| {
                if let Ok(v) = e.value {
                    best = Some(best.map_or(v, |b| b.min(v)));
                }
                best
            })
            .collect()
    }

    /// How many candidates were refused.
    pub fn infeasible(&self) -> usize {
        self.evals.iter().filter(|e| e.value.is_err()).count()
    }
}

/// A point of a CMA-ES generation and what the objective said of it.
type Scored = (Vec<f64>, Result<f64, Infeasible>);

fn feasible(e: &Eval) -> f64 {
    e.value.as_ref().copied().unwrap_or(f64::INFINITY)
}

/// Minimises `objective` over `space`. `objective` gets a point in parameter units,
/// inside the box, and returns its value or why it is infeasible; it must be
/// deterministic for the trace to be reproducible. `progress` is called after each
/// evaluation is placed in the trace (in trace order, from the calling thread).
pub fn minimize<F, P>(
    space: &Space,
    settings: &Settings,
    objective: F,
    mut progress: P,
) -> Result<Trace, OptimError>
where
    F: Fn(&[f64]) -> Result<f64, Infeasible> + Sync,
    P: FnMut(&Eval),
{
    if settings.budget == 0 {
        return Err(OptimError::NoBudget);
    }
    if !(settings.step > 0.0 && settings.step <= 1.0) {
        return Err(OptimError::BadStep(settings.step));
    }
    if let Some(start) = &settings.start {
        space.check_start(start)?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(settings.threads)
        .build()
        .map_err(|e| OptimError::Threads(e.to_string()))?;
    let mut evals: Vec<Eval> = Vec::with_capacity(settings.budget);
    let mut push = |point: Vec<f64>, value: Result<f64, Infeasible>, evals: &mut Vec<Eval>| {
        let e = Eval {
            index: evals.len(),
            point,
            value,
        };
        progress(&e);
        evals.push(e);
    };
    let runs = match settings.method {
        Method::Random => {
            let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
            let mut points: Vec<Vec<f64>> = Vec::with_capacity(settings.budget);
            if let Some(start) = &settings.start {
                points.push(start.clone());
            }
            while points.len() < settings.budget {
                let unit: Vec<f64> = (0..space.dim()).map(|_| rng.random::<f64>()).collect();
                points.push(space.point_from_unit(&unit));
            }
            // In batches so that progress comes while the search runs.
            let batch = pool.current_num_threads().max(1) * 4;
            for chunk in points.chunks(batch) {
                let values: Vec<_> =
                    pool.install(|| chunk.par_iter().map(|p| objective(p)).collect());
                for (p, v) in chunk.iter().zip(values) {
                    push(p.clone(), v, &mut evals);
                }
            }
            0
        }
        Method::Cmaes => {
            let start_unit = match &settings.start {
                Some(s) => space.unit_from_point(s),
                None => vec![0.5; space.dim()],
            };
            let mut runs = 0;
            let mut population = settings.population;
            while evals.len() < settings.budget {
                let remaining = settings.budget - evals.len();
                let fresh: Mutex<Vec<Scored>> = Mutex::new(Vec::new());
                let scored = |x: &DVector<f64>| -> f64 {
                    let unit: Vec<f64> = x.iter().copied().collect();
                    let point = space.point_from_unit(&unit);
                    let penalty = Space::outside_penalty(&unit);
                    let value = objective(&point);
                    let score = match &value {
                        Ok(v) if v.is_finite() => v + penalty,
                        _ => INFEASIBLE * (1.0 + penalty),
                    };
                    if let Ok(mut f) = fresh.lock() {
                        f.push((point, value));
                    }
                    score
                };
                let mut options = CMAESOptions::new(start_unit.clone(), settings.step)
                    .max_function_evals(remaining)
                    .seed(settings.seed.wrapping_add(runs as u64));
                if let Some(n) = population {
                    options = options.population_size(n);
                }
                let lambda_default = 4 + (3.0 * (space.dim() as f64).ln()).floor() as usize;
                let lambda = population.unwrap_or(lambda_default);
                let mut cmaes = options
                    .build(&scored)
                    .map_err(|e| OptimError::Cmaes(format!("{e:?}")))?;
                runs += 1;
                loop {
                    let done = pool.install(|| cmaes.next_parallel());
                    let mut generation = std::mem::take(
                        &mut *fresh
                            .lock()
                            .map_err(|e| OptimError::Threads(e.to_string()))?,
                    );
                    generation.sort_by(|a, b| {
                        a.0.iter()
                            .zip(&b.0)
                            .map(|(x, y)| x.total_cmp(y))
                            .find(|o| o.is_ne())
                            .unwrap_or(std::cmp::Ordering::Equal)
                    });
                    for (point, value) in generation {
                        if evals.len() < settings.budget {
                            push(point, value, &mut evals);
                        }
                    }
                    if done.is_some() || evals.len() >= settings.budget {
                        break;
                    }
                }
                // IPOP: a converged run restarts with twice the population.
                population = Some(lambda * 2);
            }
            runs
        }
    };
    Ok(Trace {
        method: settings.method,
        seed: settings.seed,
        evals,
        runs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn space(n: usize) -> Space {
        Space::new(
            (0..n)
                .map(|i| Param::new(format!("x{i}"), -5.0, 10.0))
                .collect(),
        )
        .expect("a valid space")
    }

    /// A shifted sphere: its minimum 0 at (2, 2, ...), inside the box.
    fn sphere(x: &[f64]) -> Result<f64, Infeasible> {
        Ok(x.iter().map(|v| (v - 2.0) * (v - 2.0)).sum())
    }

    #[test]
    fn cmaes_beats_random_search_at_the_same_budget() {
        let s = space(6);
        let mut cm_wins = 0;
        for seed in 0..5 {
            let cm = minimize(&s, &Settings::new(Method::Cmaes, 300, seed), sphere, |_| {})
                .expect("search runs");
            let rs = minimize(
                &s,
                &Settings::new(Method::Random, 300, seed),
                sphere,
                |_| {},
            )
            .expect("search runs");
            assert_eq!(cm.evals.len(), 300);
            assert_eq!(rs.evals.len(), 300);
            let (c, r) = (
                cm.best().and_then(|e| e.value.clone().ok()).expect("best"),
                rs.best().and_then(|e| e.value.clone().ok()).expect("best"),
            );
            if c < r / 10.0 {
                cm_wins += 1;
            }
        }
        assert_eq!(cm_wins, 5, "CMA-ES should be 10x closer on every seed");
    }

    #[test]
    fn the_same_seed_gives_the_same_trace_whatever_the_threads() {
        let s = space(4);
        let mut one = Settings::new(Method::Cmaes, 120, 7);
        one.threads = 1;
        let mut two = one.clone();
        two.threads = 2;
        let a = minimize(&s, &one, sphere, |_| {}).expect("runs");
        let b = minimize(&s, &two, sphere, |_| {}).expect("runs");
        assert_eq!(a, b);
        let mut other = one.clone();
        other.seed = 8;
        let c = minimize(&s, &other, sphere, |_| {}).expect("runs");
        assert_ne!(a.evals, c.evals);
        let r1 = minimize(&s, &Settings::new(Method::Random, 50, 3), sphere, |_| {});
        let r2 = minimize(&s, &Settings::new(Method::Random, 50, 3), sphere, |_| {});
        assert_eq!(r1, r2);
    }

    #[test]
    fn every_point_lies_in_the_box_and_the_budget_is_exact() {
        let s = space(3);
        // Its minimum lies outside the box, at -20: the search must stop at the bound.
        let outside = |x: &[f64]| Ok(x.iter().map(|v| (v + 20.0) * (v + 20.0)).sum::<f64>());
        let t = minimize(&s, &Settings::new(Method::Cmaes, 200, 1), outside, |_| {}).expect("runs");
        assert_eq!(t.evals.len(), 200);
        for e in &t.evals {
            assert!(e.point.iter().all(|v| (-5.0..=10.0).contains(v)), "{e:?}");
        }
        let best = t.best().expect("best");
        assert!(
            best.point.iter().all(|v| (v + 5.0).abs() < 0.05),
            "{best:?}"
        );
    }

    #[test]
    fn infeasible_candidates_are_kept_with_their_reason_and_never_best() {
        let s = space(2);
        // Infeasible where x0 < 0; the optimum of the sphere (2, 2) is feasible.
        let f = |x: &[f64]| {
            if x[0] < 0.0 {
                Err(Infeasible(format!("x0 = {:.2} < 0", x[0])))
            } else {
                sphere(x)
            }
        };
        let mut seen = Vec::new();
        let t = minimize(&s, &Settings::new(Method::Random, 100, 2), f, |e| {
            seen.push(e.index)
        })
        .expect("runs");
        assert_eq!(seen, (0..100).collect::<Vec<_>>());
        assert!(t.infeasible() > 0);
        assert!(t.best().expect("best").point[0] >= 0.0);
        let curve = t.best_so_far();
        assert!(curve.windows(2).all(|w| match (w[0], w[1]) {
            (Some(a), Some(b)) => b <= a,
            (Some(_), None) => false,
            _ => true,
        }));
        let c = minimize(&s, &Settings::new(Method::Cmaes, 150, 2), f, |_| {}).expect("runs");
        let best = c.best().expect("best");
        assert!(best.value.clone().expect("feasible") < 0.01, "{best:?}");
    }

    #[test]
    fn bad_spaces_and_settings_are_refused_with_the_reason() {
        assert_eq!(Space::new(vec![]), Err(OptimError::Empty));
        assert!(matches!(
            Space::new(vec![Param::new("a", 1.0, 1.0)]),
            Err(OptimError::BadRange { .. })
        ));
        assert!(matches!(
            Space::new(vec![Param::new("a", 0.0, f64::NAN)]),
            Err(OptimError::BadRange { .. })
        ));
        assert_eq!(
            Space::new(vec![Param::new("a", 0.0, 1.0), Param::new("a", 0.0, 2.0)]),
            Err(OptimError::Duplicate("a".into()))
        );
        let s = space(2);
        let mut bad = Settings::new(Method::Cmaes, 0, 0);
        assert_eq!(
            minimize(&s, &bad, sphere, |_| {}).err(),
            Some(OptimError::NoBudget)
        );
        bad.budget = 10;
        bad.start = Some(vec![0.0]);
        assert!(matches!(
            minimize(&s, &bad, sphere, |_| {}),
            Err(OptimError::StartDimension { got: 1, want: 2 })
        ));
        bad.start = Some(vec![0.0, 11.0]);
        assert!(matches!(
            minimize(&s, &bad, sphere, |_| {}),
            Err(OptimError::StartOutside { .. })
        ));
        bad.start = None;
        bad.step = 0.0;
        assert_eq!(
            minimize(&s, &bad, sphere, |_| {}).err(),
            Some(OptimError::BadStep(0.0))
        );
        assert_eq!("cmaes".parse::<Method>(), Ok(Method::Cmaes));
        assert!("bayes".parse::<Method>().is_err());
    }
}
