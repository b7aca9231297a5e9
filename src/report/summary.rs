//! The report's markdown: one run's summary (goal, outcome, time, path, per-primitive
//! figures) and two runs side by side for `--compare`. Text from a [`RunData`]; it
//! must not draw or read files.

use super::*;

/// The markdown summary: primitives run, time, distances, per-primitive means.
pub fn summary_markdown(run: &RunData) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Run report: {}\n", run.name);
    let dist = run.distance_series();
    let dur = run.duration_s();
    let n = run.primitives.len();
    let _ = writeln!(s, "| quantity | value |\n| --- | --- |");
    let _ = writeln!(
        s,
        "| duration | {dur:.1} s ({} pose samples) |",
        run.trajectory.len()
    );
    if run.unmeasured_primitives > 0 {
        let _ = writeln!(
            s,
            "| primitives run | {} ({n} measured) |",
            n + run.unmeasured_primitives
        );
    } else {
        let _ = writeln!(s, "| primitives run | {n} |");
    }
    if n > 0 {
        let per: Vec<f64> = run
            .primitives
            .iter()
            .map(|p| p.t_end_s - p.t_start_s)
            .collect();
        let _ = writeln!(s, "| time per primitive | {:.2} s mean |", mean(&per));
        let along: Vec<f64> = run
            .primitives
            .iter()
            .map(PrimitiveRecord::displacement_along_m)
            .collect();
        let _ = writeln!(
            s,
            "| displacement per primitive | {:.2} cm mean (sd {:.2}) |",
            mean(&along) * 100.0,
            std_dev(&along) * 100.0
        );
    }
    if let (Some(first), Some(last)) = (dist.first(), dist.last()) {
        let _ = writeln!(
            s,
            "| initial distance to goal | {:.1} cm |",
            first.1 * 100.0
        );
        let reached = run.tolerance_m.map(|t| {
            if last.1 <= t {
                " (within tolerance)"
            } else {
                " (outside tolerance)"
            }
        });
        let _ = writeln!(
            s,
            "| final distance to goal | {:.1} cm{} |",
            last.1 * 100.0,
            reached.unwrap_or("")
        );
        if let Some(t) = run.tolerance_m {
            let _ = writeln!(s, "| tolerance | {:.1} cm |", t * 100.0);
        }
    } else {
        let _ = writeln!(s, "| distance to goal | no goal was set |");
    }
    if let (Some(a), Some(b)) = (run.trajectory.first(), run.trajectory.last()) {
        let path: f64 = run
            .trajectory
            .windows(2)
            .map(|w| w[0].robot_in_world.distance(w[1].robot_in_world))
            .sum();
        let net = a.robot_in_world.distance(b.robot_in_world);
        let speed = if dur > 0.0 { net / dur * 100.0 } else { 0.0 };
        let _ = writeln!(
            s,
            "| path length / net travel | {:.1} cm / {:.1} cm ({speed:.2} cm/s net) |",
            path * 100.0,
            net * 100.0
        );
    }
    let by = run.displacement_by_primitive();
    if !by.is_empty() {
        let _ = writeln!(s, "\n## Per primitive\n");
        let _ = writeln!(s, "Displacement is measured along the primitive's predicted direction (Fig. 4B of the paper); |d| is its magnitude.\n");
        let _ = writeln!(
            s,
            "| primitive | runs | mean displacement | sd | mean \\|d\\| | mean predicted |"
        );
        let _ = writeln!(s, "| --- | ---: | ---: | ---: | ---: | ---: |");
        for (name, along) in &by {
            let recs: Vec<&PrimitiveRecord> =
                run.primitives.iter().filter(|p| &p.name == name).collect();
            let mag: Vec<f64> = recs.iter().map(|p| p.measured_m.norm()).collect();
            let pred: Vec<f64> = recs.iter().map(|p| p.predicted_m.norm()).collect();
            let _ = writeln!(
                s,
                "| {name} | {} | {:.2} cm | {:.2} cm | {:.2} cm | {:.2} cm |",
                along.len(),
                mean(along) * 100.0,
                std_dev(along) * 100.0,
                mean(&mag) * 100.0,
                mean(&pred) * 100.0
            );
        }
    }
    let _ = writeln!(s, "\n## Plots\n");
    for f in ["trajectory", "distance", "displacement"] {
        let _ = writeln!(s, "![{f}]({f}.png) ([svg]({f}.svg))\n");
    }
    s
}

/// The summary's comparison section: the headline figures of both runs side by side.
pub fn comparison_markdown(a: &RunData, b: &RunData) -> String {
    fn figures(r: &RunData) -> [String; 5] {
        let along: Vec<f64> = r
            .primitives
            .iter()
            .map(PrimitiveRecord::displacement_along_m)
            .collect();
        let net = match (r.trajectory.first(), r.trajectory.last()) {
            (Some(a), Some(b)) => a.robot_in_world.distance(b.robot_in_world),
            _ => 0.0,
        };
        let dur = r.duration_s();
        [
            format!("{dur:.1} s"),
            format!("{}", r.primitives.len() + r.unmeasured_primitives),
            if along.is_empty() {
                "-".into()
            } else {
                format!("{:.2} cm", mean(&along) * 100.0)
            },
            r.distance_series()
                .last()
                .map_or("-".into(), |d| format!("{:.1} cm", d.1 * 100.0)),
            if dur > 0.0 {
                format!("{:.2} cm/s", net / dur * 100.0)
            } else {
                "-".into()
            },
        ]
    }
    let (fa, fb) = (figures(a), figures(b));
    let mut s = String::new();
    let _ = writeln!(s, "\n## Compared with {}\n", b.name);
    let _ = writeln!(
        s,
        "| quantity | {} | {} |\n| --- | ---: | ---: |",
        a.name, b.name
    );
    for (i, q) in [
        "duration",
        "primitives run",
        "displacement per primitive (mean)",
        "final distance to goal",
        "net speed",
    ]
    .iter()
    .enumerate()
    {
        let _ = writeln!(s, "| {q} | {} | {} |", fa[i], fb[i]);
    }
    s
}
