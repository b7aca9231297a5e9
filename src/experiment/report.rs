//! The experiment's report: `results.csv` (one row per trial), `summary.md`
//! (headline figures, a table per planner, one line per trial, the
//! characterization), `trajectories.svg` (every path overlaid, coloured by
//! planner when there are several) and `planners.svg` (success and time per
//! planner), drawn with plotters as `brittlestar report` does.
//!
//! It owns the report's files and figures; it must not talk to the daemon (the
//! rows come from [`super::run`]).

use std::path::Path;

use anyhow::{anyhow, Context};

use super::{ExperimentFile, TrialResult};

/// The columns of `results.csv`, in order (docs/experiments.md explains each).
pub const CSV_COLUMNS: &str = "trial,repeat,kind,planner,tag,outcome,success,time_s,primitives,path_efficiency,final_error_m,mean_error_m,start_x_m,start_y_m,start_theta_deg,seed,goal_x_m,goal_y_m,primitive,displacement_m,learned_state";

pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

pub(super) fn opt(v: Option<f64>, d: usize) -> String {
    v.map(|x| format!("{x:.d$}")).unwrap_or_default()
}

/// The headline figures: (successes, trials run, median time of successes,
/// median primitives of successes).
pub fn headline(results: &[TrialResult]) -> (usize, usize, Option<f64>, Option<f64>) {
    let run: Vec<_> = results.iter().filter(|r| r.outcome != "not_run").collect();
    let ok: Vec<_> = run.iter().filter(|r| r.success).collect();
    (
        ok.len(),
        run.len(),
        median(ok.iter().map(|r| r.time_s).collect()),
        median(ok.iter().map(|r| f64::from(r.primitives)).collect()),
    )
}

/// The planners of the rows, in first-seen order (`""`: the daemon's own, not
/// chosen by the experiment).
pub fn planners(results: &[TrialResult]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in results {
        if !out.contains(&r.planner) {
            out.push(r.planner.clone());
        }
    }
    out
}

/// [`headline`] of one planner's rows.
pub fn headline_of(
    results: &[TrialResult],
    planner: &str,
) -> (usize, usize, Option<f64>, Option<f64>) {
    let rows: Vec<TrialResult> = results
        .iter()
        .filter(|r| r.planner == planner)
        .cloned()
        .collect();
    headline(&rows)
}

fn csv_row(r: &TrialResult) -> String {
    format!(
        "{},{},{},{},{},{},{},{:.3},{},{},{},{},{:.4},{:.4},{},{},{},{},{},{},{}\n",
        r.trial,
        r.repeat,
        r.kind.as_str(),
        r.planner,
        r.tag,
        r.outcome.replace(',', ";"),
        r.success,
        r.time_s,
        r.primitives,
        opt(r.path_efficiency, 3),
        opt(r.final_error_m, 4),
        opt(r.mean_error_m, 4),
        r.start[0],
        r.start[1],
        opt(r.start_theta_deg, 1),
        r.seed.map(|s| s.to_string()).unwrap_or_default(),
        opt(r.goal.map(|g| g[0]), 4),
        opt(r.goal.map(|g| g[1]), 4),
        r.primitive.clone().unwrap_or_default(),
        opt(r.displacement_m, 4),
        r.learned_state.replace(',', ";"),
    )
}

/// Writes `results.csv`, `summary.md`, `trajectories.svg`, `planners.svg` (with
/// more than one planner) and the experiment file.
pub fn write_report(
    exp: &ExperimentFile,
    file: &Path,
    results: &[TrialResult],
    out: &Path,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    let mut csv = format!("{CSV_COLUMNS}\n");
    for r in results {
        csv.push_str(&csv_row(r));
    }
    std::fs::write(out.join("results.csv"), csv)?;
    std::fs::copy(file, out.join("experiment.toml"))?;
    let names = planners(results);
    plot_trajectories(results, &names, &out.join("trajectories.svg"))?;
    let (ok, n, t, p) = headline(results);
    let not_run = results.iter().filter(|r| r.outcome == "not_run").count();
    let mut md = format!(
        "# Experiment `{}`\n\n{}\n\n| | |\n|---|---|\n| trials run | {n} (not run: {not_run}) |\n| success | {ok}/{n} ({:.0} %) |\n| median time (successes) | {} s |\n| median primitives (successes) | {} |\n| median path efficiency | {} |\n| median final error | {} m |\n| learned state at the start | {} |\n| runs ended in an error | {} |\n\n",
        exp.name,
        exp.description,
        if n > 0 { 100.0 * ok as f64 / n as f64 } else { 0.0 },
        opt(t, 1),
        opt(p, 0),
        opt(median(results.iter().filter_map(|r| r.path_efficiency).collect()), 2),
        opt(median(results.iter().filter_map(|r| r.final_error_m).collect()), 3),
        exp.learned_state,
        results
            .iter()
            .filter(|r| r.outcome.starts_with("error"))
            .count(),
    );
    if names.len() > 1 {
        plot_planners(results, &names, &out.join("planners.svg"))?;
        md.push_str("## Per planner\n\n| planner | success | median time (s) | median primitives | median path eff. | median final error (m) |\n|---|---|---|---|---|---|\n");
        for name in &names {
            let (ok, n, t, p) = headline_of(results, name);
            let rows = || results.iter().filter(|r| &r.planner == name);
            md.push_str(&format!(
                "| {} | {ok}/{n} | {} | {} | {} | {} |\n",
                if name.is_empty() { "(daemon's)" } else { name },
                opt(t, 1),
                opt(p, 0),
                opt(
                    median(rows().filter_map(|r| r.path_efficiency).collect()),
                    2
                ),
                opt(median(rows().filter_map(|r| r.final_error_m).collect()), 3),
            ));
        }
        md.push_str("\n![success and time per planner](planners.svg)\n\n");
    }
    md.push_str("![trajectories](trajectories.svg)\n\n## Trials\n\n| tag | planner | outcome | time (s) | primitives | path eff. | final error (m) | mean error (m) |\n|---|---|---|---|---|---|---|---|\n");
    for r in results {
        let cells = [
            r.tag.clone(),
            r.planner.clone(),
            r.outcome.clone(),
            format!("{:.1}", r.time_s),
            r.primitives.to_string(),
            opt(r.path_efficiency, 2),
            opt(r.final_error_m, 3),
            opt(r.mean_error_m, 3),
        ];
        md.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    let chars: Vec<_> = results
        .iter()
        .filter(|r| r.displacement_m.is_some())
        .collect();
    if !chars.is_empty() {
        md.push_str("\n## Characterization\n\n| primitive | runs | median displacement (m) |\n|---|---|---|\n");
        let mut names: Vec<&str> = chars
            .iter()
            .filter_map(|r| r.primitive.as_deref())
            .collect();
        names.sort_unstable();
        names.dedup();
        for n in names {
            let d: Vec<f64> = chars
                .iter()
                .filter(|r| r.primitive.as_deref() == Some(n))
                .filter_map(|r| r.displacement_m)
                .collect();
            md.push_str(&format!("| {n} | {} | {} |\n", d.len(), opt(median(d), 4)));
        }
    }
    md.push_str(
        "\nThe experiment file used is `experiment.toml`; one row per trial in `results.csv`.\n",
    );
    std::fs::write(out.join("summary.md"), md)?;
    Ok(())
}

fn plot_err(e: &dyn std::fmt::Display) -> anyhow::Error {
    anyhow!("plot: {e}")
}

fn plot_trajectories(
    results: &[TrialResult],
    planners: &[String],
    path: &Path,
) -> anyhow::Result<()> {
    use plotters::prelude::*;
    crate::report::register_font().map_err(|e| anyhow!("plot: {e}"))?;
    let pts: Vec<[f64; 2]> = results
        .iter()
        .flat_map(|r| r.path.iter().copied().chain(r.goal))
        .collect();
    let (mut lo, mut hi) = ([-0.1, -0.1], [0.1, 0.1]);
    for p in &pts {
        for k in 0..2 {
            lo[k] = f64::min(lo[k], p[k] - 0.03);
            hi[k] = f64::max(hi[k], p[k] + 0.03);
        }
    }
    let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(&e))?;
    let by_planner = planners.len() > 1;
    let caption = if by_planner {
        "trajectories by planner (world frame, m)"
    } else {
        "trajectories (world frame, m)"
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, (crate::report::FAMILY, 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(lo[0]..hi[0], lo[1]..hi[1])
        .map_err(|e| plot_err(&e))?;
    chart.configure_mesh().draw().map_err(|e| plot_err(&e))?;
    for (k, r) in results.iter().enumerate() {
        let index = if by_planner {
            planners.iter().position(|p| *p == r.planner).unwrap_or(0)
        } else {
            k
        };
        let colour = Palette99::pick(index).to_rgba();
        let series = chart
            .draw_series(LineSeries::new(
                r.path.iter().map(|p| (p[0], p[1])),
                colour.stroke_width(2),
            ))
            .map_err(|e| plot_err(&e))?;
        let first_of_planner = results.iter().position(|x| x.planner == r.planner) == Some(k);
        if by_planner && first_of_planner {
            let label = r.planner.clone();
            series.label(label).legend(move |(x, y)| {
                PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2))
            });
        }
        if let Some(g) = r.goal {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[0], g[1]),
                    6,
                    colour.stroke_width(2),
                )))
                .map_err(|e| plot_err(&e))?;
        }
    }
    if by_planner {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(&e))?;
    }
    root.present().map_err(|e| plot_err(&e))?;
    Ok(())
}

/// Two bar charts side by side: success rate (%) and median time of the
/// successes (s) per planner.
fn plot_planners(results: &[TrialResult], planners: &[String], path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    crate::report::register_font().map_err(|e| anyhow!("plot: {e}"))?;
    let root = SVGBackend::new(path, (720, 320)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(&e))?;
    let halves = root.split_evenly((1, 2));
    let stats: Vec<(f64, f64)> = planners
        .iter()
        .map(|p| {
            let (ok, n, t, _) = headline_of(results, p);
            let rate = if n > 0 {
                100.0 * ok as f64 / n as f64
            } else {
                0.0
            };
            (rate, t.unwrap_or(0.0))
        })
        .collect();
    let max_t = stats.iter().map(|s| s.1).fold(1.0, f64::max) * 1.15;
    for (half, (title, top, pick)) in halves.iter().zip([
        ("success per planner (%)", 100.0, 0usize),
        ("median time of successes (s)", max_t, 1usize),
    ]) {
        let n = planners.len();
        let mut chart = ChartBuilder::on(half)
            .caption(title, (crate::report::FAMILY, 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d((0..n).into_segmented(), 0.0..top)
            .map_err(|e| plot_err(&e))?;
        let names = planners.to_vec();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|v| match v {
                SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .draw()
            .map_err(|e| plot_err(&e))?;
        chart
            .draw_series(stats.iter().enumerate().map(|(i, s)| {
                let v = if pick == 0 { s.0 } else { s.1 };
                let colour = Palette99::pick(i).to_rgba();
                let mut bar = Rectangle::new(
                    [
                        (SegmentValue::Exact(i), 0.0),
                        (SegmentValue::Exact(i + 1), v),
                    ],
                    colour.filled(),
                );
                bar.set_margin(0, 0, 12, 12);
                bar
            }))
            .map_err(|e| plot_err(&e))?;
    }
    root.present().map_err(|e| plot_err(&e))?;
    Ok(())
}
