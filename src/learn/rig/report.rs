//! What a rig search hands over: its report (the best library against the
//! daemon's own, each method's trials and figures) assembled from the rig's state,
//! and the table that prints it. It reads a finished search; it must not send a
//! trial or accept a library.

use super::*;

pub(super) fn report(
    rig: &Rig,
    url: &str,
    key: SearchKey,
    start_value: Option<f64>,
    methods: &[RigMethod],
    t0: Instant,
) -> RigReport {
    let evals = &rig.state.evals;
    let start = evals.iter().find(|e| e.method == RigMethod::Start);
    let runs: Vec<RigRun> = methods
        .iter()
        .map(|&m| {
            let mine: Vec<&RigEval> = evals.iter().filter(|e| e.method == m).collect();
            let mut curve = Vec::new();
            let (mut trials, mut best) = (0, f64::INFINITY);
            for e in &mine {
                trials += e.trials;
                if let Ok(v) = e.value {
                    best = best.min(v);
                }
                if best.is_finite() {
                    curve.push((trials, best));
                }
            }
            let best_eval = mine.iter().filter(|e| e.value.is_ok()).min_by(|a, b| {
                let v = |e: &RigEval| e.value.clone().unwrap_or(f64::INFINITY);
                v(a).total_cmp(&v(b))
            });
            let best_objective = best_eval.and_then(|e| e.value.clone().ok());
            RigRun {
                method: m,
                candidates: mine.len(),
                trials,
                refused: mine
                    .iter()
                    .filter(|e| e.value.is_err() && e.trials == 0)
                    .count(),
                best_objective,
                best_speed_cm_s: best_eval.and_then(|e| e.speed_cm_s),
                gain: start_value.zip(best_objective).map(|(s, b)| s - b),
                curve,
            }
        })
        .collect();
    let gain = |m: RigMethod| runs.iter().find(|r| r.method == m).and_then(|r| r.gain);
    let over = |m: RigMethod| match (gain(RigMethod::Cmaes), gain(m)) {
        (Some(c), Some(o)) if o > 0.0 => Some(c / o),
        _ => None,
    };
    let best = evals
        .iter()
        .filter(|e| e.method != RigMethod::Start && e.value.is_ok())
        .min_by(|a, b| {
            let v = |e: &RigEval| e.value.clone().unwrap_or(f64::INFINITY);
            v(a).total_cmp(&v(b))
        });
    RigReport {
        url: url.to_string(),
        search: key,
        start_objective: start_value,
        start_speed_cm_s: start.and_then(|e| e.speed_cm_s),
        cmaes_over_random: over(RigMethod::Random),
        cmaes_over_sweep: over(RigMethod::Sweep),
        runs,
        best_method: best.map(|e| e.method),
        best_point: best.map(|e| e.point.clone()).unwrap_or_default(),
        best_speed_cm_s: best.and_then(|e| e.speed_cm_s),
        replayed: rig.replayed,
        walks: rig.walks,
        operator_asked: rig.operator_asked,
        wall_s: t0.elapsed().as_secs_f64(),
    }
}

/// The rig search as a table.
pub fn render(r: &RigReport) -> String {
    let mut s = format!(
        "learn-primitives on {}: {} primitive trials per method, {} iteration(s) per primitive, seed {}\n",
        r.url, r.search.trials, r.search.iterations, r.search.seed
    );
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    s.push_str(&format!(
        "  start (the space's start point): {} cm/s (objective {})\n",
        f(r.start_speed_cm_s),
        f(r.start_objective.map(|v| -v))
    ));
    s.push_str(&format!(
        "  {:<8} {:>10} {:>7} {:>8} {:>12} {:>10} {:>10}\n",
        "method", "candidates", "trials", "refused", "best (-obj)", "cm/s", "gain"
    ));
    for run in &r.runs {
        s.push_str(&format!(
            "  {:<8} {:>10} {:>7} {:>8} {:>12} {:>10} {:>10}\n",
            run.method.as_str(),
            run.candidates,
            run.trials,
            run.refused,
            f(run.best_objective.map(|v| -v)),
            f(run.best_speed_cm_s),
            f(run.gain)
        ));
    }
    if let Some(x) = r.cmaes_over_random {
        s.push_str(&format!("  cmaes's gain / random search's: {x:.2}x\n"));
    }
    if let Some(x) = r.cmaes_over_sweep {
        s.push_str(&format!(
            "  cmaes's gain / the one-factor sweep's: {x:.2}x\n"
        ));
    }
    if let (Some(b), Some(st)) = (r.best_speed_cm_s, r.start_speed_cm_s) {
        s.push_str(&format!(
            "  best ({}): {b:.3} cm/s, {:.2}x the start's\n",
            r.best_method.map_or("-", RigMethod::as_str),
            b / st.max(1e-9)
        ));
    }
    s.push_str(&format!(
        "  {} candidate(s) replayed from the state file, {} walk(s) back to the middle, operator asked {} time(s)\n",
        r.replayed, r.walks, r.operator_asked
    ));
    s.push_str(&format!("elapsed {:.1} s\n", r.wall_s));
    s
}
