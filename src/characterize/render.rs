//! `characterize`'s verdict and table: the paper's checks on a [`Report`] (the
//! per-iteration figures within their bands, nothing tripped) and the text the
//! command prints. It reads a finished report; it must not measure.

use super::*;

/// The paper's numbers as pass/fail checks. Sustained: its per-iteration 2.31 cm
/// and 2.52 s (waits included), each within 10 %. Rested: a primitive from rest
/// moves at most ~15 % more than 2.31 cm and lasts the primitive's 2.52 s.
pub fn checks(r: &Report) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    let (lo, hi) = match r.mode {
        Mode::Sustained => (2.31 * 0.9, 2.31 * 1.1),
        Mode::Rested => (2.0, 2.31 * 1.15 * 1.1),
    };
    out.push((
        format!(
            "overall mean {:.2} cm in [{lo:.2}, {hi:.2}]",
            r.overall.mean_cm
        ),
        (lo..=hi).contains(&r.overall.mean_cm),
    ));
    out.push((
        format!(
            "mean duration {:.2} s in [2.3, 2.8]",
            r.overall.mean_duration_s
        ),
        (2.3..=2.8).contains(&r.overall.mean_duration_s),
    ));
    if r.mode == Mode::Sustained {
        out.push((
            format!(
                "mean cycle {:.2} s (waits included) in [2.27, 2.77]",
                r.overall.mean_cycle_s
            ),
            (2.52 * 0.9..=2.52 * 1.1).contains(&r.overall.mean_cycle_s),
        ));
    }
    for p in &r.primitives {
        out.push((
            format!(
                "{}: direction error {:+.1} deg within 15",
                p.name, p.direction_error_deg
            ),
            p.direction_error_deg.abs() <= 15.0,
        ));
    }
    let means: Vec<f64> = r.primitives.iter().map(|p| p.mean_cm).collect();
    let (lo, hi) = means
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &m| {
            (a.min(m), b.max(m))
        });
    out.push((
        format!(
            "per-primitive means differ (range {:.2} cm >= 0.2)",
            hi - lo
        ),
        hi - lo >= 0.2,
    ));
    let spread = mean(&r.primitives.iter().map(|p| p.std_cm).collect::<Vec<_>>());
    out.push((
        format!("trial-to-trial spread (mean std {spread:.2} cm >= 0.1)"),
        spread >= 0.1,
    ));
    out.push((
        format!("no safety trips ({} events)", r.safety_events),
        r.safety_events == 0,
    ));
    out
}

/// The human-readable table.
pub fn render_table(r: &Report) -> String {
    let m = &r.measurement;
    let ss = &m.source_stats;
    let mut s = String::new();
    s.push_str(&format!(
        "characterize: {} repeats per primitive, seed {}, {}, measured by {}\n",
        r.repeats,
        r.seed,
        match r.mode {
            Mode::Sustained => "sustained (back to back)",
            Mode::Rested => "rested (each from rest)",
        },
        r.source
    ));
    if r.source == "camera" {
        s.push_str(&format!(
            "  simulated camera -> tracker -> floor homography -> two-dot pose; {} frame(s) \
             averaged per pose, calibration RMS {}\n",
            ss.frames_per_measurement,
            ss.calibration_error_mm
                .map_or("none".to_string(), |e| format!("{e:.2} mm"))
        ));
    } else {
        s.push_str("  simulator ground truth (no camera in the loop)\n");
    }
    s.push_str(&format!(
        "{:<8} {:>7} {:>9} {:>7} {:>10} {:>9} {:>8} {:>8} {:>7}\n",
        "prim", "phi", "mean cm", "std cm", "dir err", "rot deg", "dur s", "cycle s", "trials"
    ));
    for p in &r.primitives {
        s.push_str(&format!(
            "{:<8} {:>7.0} {:>9.2} {:>7.2} {:>+10.1} {:>+9.2} {:>8.2} {:>8.2} {:>7}\n",
            p.name,
            p.nominal_phi_deg,
            p.mean_cm,
            p.std_cm,
            p.direction_error_deg,
            p.rotation_deg,
            p.duration_s,
            p.mean_cycle_s,
            p.trials
        ));
    }
    s.push_str(&format!(
        "{:<8} {:>7} {:>9.2} {:>7} {:>10} {:>9} {:>8.2} {:>8.2}\n",
        "overall",
        "",
        r.overall.mean_cm,
        "",
        "",
        "",
        r.overall.mean_duration_s,
        r.overall.mean_cycle_s
    ));
    s.push_str("paper (Fig. 4B): 2.31 cm and 2.52 s per iteration, back to back (sustained)\n");
    s.push_str(&format!(
        "robot not seen: {} of {} poses ({} of {} frames); {} trial(s) dropped\n",
        m.lost, m.measurements, ss.frames_lost, ss.frames, m.trials_dropped
    ));
    if let Some(t) = &m.vs_truth {
        s.push_str(&format!(
            "{} vs truth: position error mean {:.3} mm (max {:.3}), heading error mean {:.3} deg \
             (max {:.3}), displacement error mean {:.3} mm; truth overall mean {:.2} cm\n",
            r.source,
            t.mean_position_error_mm,
            t.max_position_error_mm,
            t.mean_theta_error_deg,
            t.max_theta_error_deg,
            t.mean_displacement_error_mm,
            t.truth_overall_mean_cm
        ));
    }
    s.push_str(&r.drive.render());
    let ls: Vec<String> = r.limb_strengths.iter().map(|v| format!("{v:.2}")).collect();
    s.push_str(&format!(
        "limb strengths (this seed): [{}]\n",
        ls.join(", ")
    ));
    s.push_str(&format!(
        "speed: {:.0}x real time (simulated s / wall s; real time = 1x)\n",
        r.speed_factor
    ));
    for (what, ok) in checks(r) {
        s.push_str(&format!(
            "  [{}] {what}\n",
            if ok { "pass" } else { "FAIL" }
        ));
    }
    s
}
