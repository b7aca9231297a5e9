//! What `learn-primitives` prints and writes: the learned library's TOML with its
//! provenance, the report table, a primitive's Fig. 4B-style spread and the timing
//! chart of a library's masks. Text only, from finished results; it must not score.

use super::*;

/// The learned library's text: the best point with each primitive's nominal
/// `r_m` set to its mean displacement on the training builds, under a header
/// that says how it was learned.
pub fn learned_text(space: &GaitSpace, report: &LearnReport, args: &LearnArgs) -> String {
    let r_m = measured_r_m(&report.best.builds);
    let mut header = vec![
        "A primitive library learned by `brittlestar learn-primitives` (src/learn.rs,".to_string(),
        format!(
            "docs/learning.md) over the space {} (base {}).",
            space.file().display(),
            space.base_file().display()
        ),
        format!(
            "Search: {} at {} candidates each, seed {}; {} training build(s) ({:?}), {} back-to-back",
            report
                .runs
                .iter()
                .map(|r| r.method.as_str())
                .collect::<Vec<_>>()
                .join(" and "),
            report.budget,
            report.seed,
            report.training_builds.len(),
            report.robots,
            report.repeats
        ),
        "iterations per primitive per build, measured by the simulator's truth through the".to_string(),
        "daemon's executor and safety supervisor; every candidate validated as the daemon does.".to_string(),
        objective_line(&report.scoring),
        format!(
            "Training builds (not a result): {:.3} cm/s against the start's {:.3} ({:.2}x); slowest {:.3} cm/s;",
            report.best.speed_cm_s,
            report.start.speed_cm_s,
            report.best.speed_cm_s / report.start.speed_cm_s.max(1e-9),
            report.best.slowest_cm_s
        ),
        format!(
            "largest direction error {:.1} deg. r_m below: the mean displacement on those builds.",
            report.best.max_direction_error_deg
        ),
    ];
    if let (Some(l), Some(s)) = (&report.best.goal, &report.start.goal) {
        header.push(goal_line(l, s));
    }
    if let Some(h) = &report.held_out {
        if let (Some(s), Some(l)) = (h.entries.first(), h.entries.get(1)) {
            header.push(format!(
                "Held-out builds ({}): {:.3} cm/s against the start's {:.3} ({:.2}x).",
                h.builds.len(),
                l.speed_cm_s.unwrap_or(f64::NAN),
                s.speed_cm_s.unwrap_or(f64::NAN),
                l.speed_cm_s.unwrap_or(f64::NAN) / s.speed_cm_s.unwrap_or(f64::NAN)
            ));
        }
    }
    if let Some(v) = &report.validation {
        header.push(validation_line(v));
    }
    let mut reproduce = format!(
        "Reproduce: brittlestar learn-primitives --config {} --space {} --seed {} --budget {} --builds {} --repeats {}",
        args.config.display(),
        args.space.display(),
        args.seed,
        args.budget,
        args.builds,
        args.repeats
    );
    if let Some(seed) = args.robot_seed {
        reproduce.push_str(&format!(
            " --robot-seed {seed} --scenario {}",
            args.scenario.as_str()
        ));
    }
    if args.objective == ObjectiveKind::GoalSpeed {
        reproduce.push_str(&format!(
            " --objective {} --episodes {}",
            args.objective.as_str(),
            args.episodes
        ));
    }
    if args.validate > 0 {
        reproduce.push_str(&format!(" --validate {}", args.validate));
    }
    if let Some(f) = &args.start_from {
        reproduce.push_str(&format!(" --start-from {}", f.display()));
    }
    header.push(reproduce);
    space.library_text(&report.best_point, Some(&r_m), &header)
}

/// What the search minimised, as the library's header says it.
fn objective_line(how: &Scoring) -> String {
    match how.objective {
        ObjectiveKind::Sustained => format!(
            "Objective: -(mean speed + slowest primitive's speed)/2 along the model's direction, \
             + {DIRECTION_PENALTY} cm/s per deg beyond {DIRECTION_FREE_DEG} deg."
        ),
        ObjectiveKind::GoalSpeed => format!(
            "Objective: -(speed toward the goals): greedy with the library (r_m as measured) to {} \
             goal(s) 0.30-0.60 m away per build, the distance to the goals reached over the time of all \
             and {MISSED_GOAL_PENALTY_S} s per goal missed.",
            how.episodes
        ),
    }
}

/// The closed loop's training figures, learned against the start.
fn goal_line(learned: &GoalFigure, start: &GoalFigure) -> String {
    format!(
        "Closed loop on the training builds (not a result): {:.3} cm/s toward the goals against the \
         start's {:.3} ({:.2}x); {}/{} reached, median {:.1} s against {:.1} s.",
        learned.speed_cm_s,
        start.speed_cm_s,
        learned.speed_cm_s / start.speed_cm_s.max(1e-9),
        learned.reached,
        learned.episodes,
        learned.median_time_s,
        start.median_time_s
    )
}

/// One line on the validation pick: which candidate, its two figures.
fn validation_line(v: &Validation) -> String {
    let c = &v.candidates[v.picked];
    let which = c
        .rank
        .map_or("the start".to_string(), |r| format!("training rank {r}"));
    format!(
        "Picked on {} validation build(s) among the start and the {} best training candidates: {which} \
         (objective {:.3} on validation, {:.3} in training).",
        v.builds.len(),
        v.candidates.len() - 1,
        c.validation_objective.as_ref().copied().unwrap_or(f64::NAN),
        c.training_objective
    )
}

/// The per-primitive figures of a score (the paper's Fig. 4B, mean over builds).
fn render_fig4b(s: &Score) -> String {
    let mut out = String::new();
    let n = s.builds.len().max(1) as f64;
    let prims = s.builds.first().map_or(0, |b| b.primitives.len());
    for i in 0..prims {
        let get = |f: fn(&PrimitiveFigure) -> f64| {
            s.builds
                .iter()
                .filter_map(|b| b.primitives.get(i))
                .map(f)
                .sum::<f64>()
                / n
        };
        let name = s.builds[0].primitives[i].name.clone();
        out.push_str(&format!(
            "    {:<8} {:>6.2} cm +- {:>4.2}  cycle {:>5.2} s  dir {:>+6.1} deg  {:>6.3} cm/s\n",
            name,
            get(|p| p.mean_cm),
            get(|p| p.std_cm),
            get(|p| p.cycle_s),
            get(|p| p.direction_error_deg),
            get(|p| p.speed_cm_s)
        ));
    }
    out
}

/// The learned masks as a timing chart (one row per spring of the first
/// primitive, 50 ms a character).
pub fn timing_chart(library: &PrimitiveLibrary) -> String {
    let mut out = String::new();
    let Some(p) = library.primitives.first() else {
        return out;
    };
    let total = p.duration_ms();
    let cols = total.div_ceil(50) as usize;
    out.push_str(&format!(
        "  {} (leader {}): {} ms active + {} ms settle; '#' on, 50 ms a column\n",
        p.name,
        p.leader,
        p.active_ms(),
        p.settle_ms
    ));
    for run_actuator in p
        .on_runs()
        .iter()
        .map(|r| r.actuator)
        .collect::<std::collections::BTreeSet<_>>()
    {
        let mut row = String::with_capacity(cols);
        for c in 0..cols {
            let t = c as u32 * 50 + 25;
            row.push(if p.mask_at(t).contains(run_actuator.index()) {
                '#'
            } else if t < p.active_ms() {
                '.'
            } else {
                ' '
            });
        }
        out.push_str(&format!("  {:<12} |{row}|\n", run_actuator.to_string()));
    }
    out
}

/// The search as a table: objective against trials per method, the ratio, the
/// best's figures before and after, its masks.
pub fn render(r: &LearnReport, best: &PrimitiveLibrary) -> String {
    let mut s = format!(
        "learn-primitives: seed {}, {} candidates per method, {} training build(s), {} repeats; {} parameters\n",
        r.seed,
        r.budget,
        r.training_builds.len(),
        r.repeats,
        r.parameters.len()
    );
    s.push_str(match r.scoring.objective {
        ObjectiveKind::Sustained => {
            "best objective so far (cm/s, negated objective) after N candidates:\n"
        }
        ObjectiveKind::GoalSpeed => {
            "best objective so far (cm/s toward the goals, negated objective) after N candidates:\n"
        }
    });
    let marks: Vec<usize> = [0.1, 0.25, 0.5, 0.75, 1.0]
        .iter()
        .map(|f| ((r.budget as f64 * f).ceil() as usize).clamp(1, r.budget))
        .collect();
    s.push_str(&format!("  {:<8}", "method"));
    for m in &marks {
        s.push_str(&format!(" {:>8}", format!("N={m}")));
    }
    s.push_str("  refused    wall s\n");
    for run in &r.runs {
        s.push_str(&format!("  {:<8}", run.method.as_str()));
        for m in &marks {
            let v = run.best_so_far.get(m - 1).copied().flatten();
            s.push_str(&format!(
                " {:>8}",
                v.map_or("-".into(), |v| format!("{:.3}", -v))
            ));
        }
        s.push_str(&format!("  {:>7} {:>9.1}\n", run.infeasible, run.wall_s));
    }
    s.push_str(&format!(
        "  start (the space's start point): {:.3}\n",
        -r.start.objective
    ));
    if let Some(x) = r.cmaes_over_random {
        s.push_str(&format!(
            "  cmaes's gain over the start / random search's at the same budget: {x:.2}x\n"
        ));
    }
    s.push_str(&format!(
        "training builds (not a result): start {:.3} cm/s -> learned {:.3} cm/s ({:.2}x)\n  start:\n{}  learned:\n{}",
        r.start.speed_cm_s,
        r.best.speed_cm_s,
        r.best.speed_cm_s / r.start.speed_cm_s.max(1e-9),
        render_fig4b(&r.start),
        render_fig4b(&r.best)
    ));
    if let (Some(l), Some(st)) = (&r.best.goal, &r.start.goal) {
        s.push_str(&goal_line(l, st));
        s.push('\n');
    }
    if let Some(v) = &r.validation {
        s.push_str(&validation_line(v));
        s.push('\n');
        for c in &v.candidates {
            s.push_str(&format!(
                "  {:<10} training {:>8.3}  validation {}\n",
                c.rank.map_or("start".to_string(), |r| format!("#{r}")),
                -c.training_objective,
                match &c.validation_objective {
                    Ok(v) => format!("{:>8.3}", -v),
                    Err(e) => format!("refused: {}", e.0),
                }
            ));
        }
    }
    s.push_str("learned masks:\n");
    s.push_str(&timing_chart(best));
    if let Some(h) = &r.held_out {
        s.push_str("held-out builds (never used in the search):\n");
        s.push_str(&render_comparison(h));
    }
    s.push_str(&format!("elapsed {:.1} s\n", r.wall_s));
    s
}
