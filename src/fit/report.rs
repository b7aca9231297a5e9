//! What `fit-sim` hands over: the `[sim.robot]` overlay as TOML, the report as
//! text, and the held-out check of a fitted robot against recordings it did not
//! see. It reads a finished [`FitReport`]; it must not fit or write files.

use super::*;

/// The `[sim.robot]` overlay: what the data pinned, each with its interval; what
/// they did not, as comments with the reason (the config's value stays).
pub fn overlay_toml(r: &FitReport) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "# Fitted by `brittlestar fit-sim` from {} primitives in {} recordings\n\
         # (RMS residual {:.2} mm per component, {:.2} deg). Copy into the config's\n\
         # [sim] section; see docs/fit-sim.md.\n[sim.robot]\n",
        r.primitives,
        r.recordings.len(),
        r.rms_mm,
        r.rms_rot_deg
    ));
    let est = |name: &str| r.estimates.iter().find(|e| e.name == name);
    let strengths: Vec<&Estimate> = (0..5)
        .filter_map(|k| est(&format!("limb_strengths[{k}]")))
        .collect();
    for e in &strengths {
        s.push_str(&format!(
            "# {}: {:.4} (95 % {:.4}..{:.4}){}\n",
            e.name,
            e.value,
            e.lo,
            e.hi,
            if e.identified { "" } else { " UNIDENTIFIED" }
        ));
    }
    let vals: Vec<String> = strengths
        .iter()
        .map(|e| format!("{:.4}", e.value))
        .collect();
    s.push_str(&format!("limb_strengths = [{}]\n", vals.join(", ")));
    overlay_line(&mut s, "sweep_gain_rad", est("sweep_gain_rad"), 5);
    overlay_line(&mut s, "friction_mu", est("friction_mu"), 5);
    overlay_line(
        &mut s,
        "drift_bias_rad_per_m",
        est("drift_bias_rad_per_m"),
        5,
    );
    overlay_line(&mut s, "friction_spread", r.friction_spread.as_ref(), 5);
    // Springs the config wrote down were held as written through the fit: the
    // fitted robot is that robot, so they stay in its table. What the
    // springs stage fitted is written as fitted.
    for part in [SpringPart::Stroke, SpringPart::Resistance] {
        if let Some(v) = part.written(&r.fitted) {
            let key = part.key();
            let fitted: Vec<&Estimate> = r
                .springs
                .iter()
                .filter(|e| e.name.starts_with(key))
                .collect();
            let how = if !fitted.is_empty() {
                let pinned = fitted.iter().filter(|e| e.identified).count();
                format!(
                    "fitted (each drawn toward 1 by the config's {}; {pinned} of {} \
                     pinned past it)",
                    part.spread_key(),
                    fitted.len()
                )
            } else {
                "as the config wrote it (held, not fitted)".to_string()
            };
            let v: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
            s.push_str(&format!("# {key}: {how}\n{key} = [{}]\n", v.join(", ")));
        }
    }
    if let Some(ev) = r.springs_evidence.filter(|ev| !ev.kept) {
        s.push_str(&format!("# {}\n", evidence_line(&ev)));
    }
    s.push_str(
        "# The springs are as written above or carried by the strengths: no per-spring draw.\n\
         spring_spread = 0.0\nresistance_spread = 0.0\n[sim.robot.sma]\n",
    );
    overlay_line(&mut s, "convection_w_m2_k", est("sma.convection_w_m2_k"), 1);
    s
}

/// What the springs stage's evidence decided, in one line.
fn evidence_line(ev: &SpringsEvidence) -> String {
    let terms = format!(
        "ln Bayes factor {:.2} = fit gain {:.2} - Occam cost {:.2}",
        ev.log_bayes_factor, ev.fit_gain, ev.occam
    );
    match ev.bar {
        None => format!(
            "springs stage: kept ({terms}; --weigh-springs would keep them only from \
             {KEEP_SPRINGS_AT:.1})"
        ),
        Some(bar) if ev.kept => format!("springs stage: kept ({terms}, at least {bar:.1})"),
        Some(bar) => format!(
            "springs stage: not kept ({terms}, under {bar:.1}: the springs' gain in fit does \
             not pay for them), the springs all 1 and the strengths carrying them"
        ),
    }
}

/// One overlay key: its value with its 95 % interval, or commented out with why
/// the data could not pin it.
pub(super) fn overlay_line(s: &mut String, key: &str, e: Option<&Estimate>, decimals: usize) {
    let Some(e) = e else { return };
    if e.identified {
        s.push_str(&format!(
            "{key} = {:.d$}  # 95 % {:.d$}..{:.d$}\n",
            e.value,
            e.lo,
            e.hi,
            d = decimals
        ));
    } else {
        s.push_str(&format!(
            "# {key} = {:.d$} not set: unidentified ({})\n",
            e.value,
            e.why.as_deref().unwrap_or(""),
            d = decimals
        ));
    }
}

/// The report as a table.
pub fn render(r: &FitReport) -> String {
    let mut s = format!(
        "fit-sim: {} primitives from {} recordings ({} chained, {} after a rest; {} skipped), \
         {} evaluations in {:.1} s\n\n",
        r.primitives,
        r.recordings.len(),
        r.chained,
        r.rested,
        r.skipped,
        r.evaluations,
        r.elapsed_s
    );
    for (k, f) in r.refinements.iter().enumerate() {
        s.push_str(&format!(
            "search {}: refined in {} Levenberg-Marquardt steps, sum of squares {:.1} -> {:.1}\n",
            k + 1,
            f.steps,
            f.ss_before,
            f.ss_after
        ));
    }
    if let Some(ev) = &r.springs_evidence {
        s.push_str(&evidence_line(ev));
        s.push('\n');
    }
    if !r.refinements.is_empty() {
        s.push('\n');
    }
    s.push_str(
        "parameter                 estimate   95 % (bootstrap)        Laplace +-   pinned\n",
    );
    let mut row = |e: &Estimate| {
        s.push_str(&format!(
            "{:<24} {:>10.4}   {:>9.4} .. {:<9.4}   {:>10.4}   {}\n",
            e.name,
            e.value,
            e.lo,
            e.hi,
            e.laplace_half_width,
            if e.identified { "yes" } else { "NO" }
        ));
    };
    for e in &r.estimates {
        row(e);
    }
    if let Some(e) = &r.friction_spread {
        row(e);
    }
    for e in &r.springs {
        row(e);
    }
    s.push_str(&format!(
        "\nresidual RMS: {:.2} mm per component, {:.2} deg heading\n",
        r.rms_mm, r.rms_rot_deg
    ));
    s.push_str("residual scales (each recording's own spread, or fixed):\n");
    for (path, sc) in r.recordings.iter().zip(&r.scales) {
        s.push_str(&format!(
            "  {:>5.2} mm {:>5.2} deg {:<8} {}\n",
            sc.sigma_d_m * 1000.0,
            sc.sigma_rot_rad.to_degrees(),
            if sc.measured { "measured" } else { "fixed" },
            path.display()
        ));
    }
    s.push('\n');
    s.push_str("primitive   trials   measured cm   predicted cm   mean error mm   direction deg\n");
    for p in &r.per_primitive {
        s.push_str(&format!(
            "{:<10} {:>7}   {:>11.2}   {:>12.2}   {:>13.2}   {:>13.2}\n",
            p.name, p.trials, p.measured_cm, p.predicted_cm, p.mean_error_mm, p.direction_error_deg
        ));
    }
    // Residuals over time: the session in quarters.
    if !r.residuals.is_empty() {
        s.push_str("\nresiduals over the session (mean |error| mm per quarter of the primitives):");
        let q = r.residuals.len().div_ceil(4);
        for c in r.residuals.chunks(q.max(1)) {
            let m = c.iter().map(|x| x.error_mm).sum::<f64>() / c.len() as f64;
            s.push_str(&format!(" {m:.2}"));
        }
        s.push('\n');
    }
    let unpinned: Vec<&Estimate> = r
        .estimates
        .iter()
        .chain(r.friction_spread.iter())
        .chain(r.springs.iter())
        .filter(|e| !e.identified)
        .collect();
    if !unpinned.is_empty() {
        s.push_str("\nwhat the recordings cannot tell:\n");
        for e in unpinned {
            s.push_str(&format!(
                "- {}: {}\n",
                e.name,
                e.why.as_deref().unwrap_or("")
            ));
        }
    }
    if r.still_pairs == 0 {
        s.push_str(
            "- camera noise: no two poses were measured without a primitive between them; \
             record the robot at rest for a few seconds to measure it\n",
        );
    }
    s
}

/// Held-out check: the fitted robot's predictions against recordings it did not see.
#[derive(Debug, Clone, Serialize)]
pub struct Validation {
    pub recordings: Vec<PathBuf>,
    pub primitives: usize,
    pub per_primitive: Vec<PerPrimitive>,
    pub max_mean_error_mm: f64,
    pub max_direction_error_deg: f64,
}

/// Replays `recordings` on `fitted` and compares the per-primitive means.
pub fn validate(fitted: &RobotParams, floor: Rect, recordings: &[Recording]) -> Validation {
    let model = Model {
        base: fitted.clone(),
        floor,
        recordings,
    };
    // The fitted robot's mean effect: the average of noisy replays.
    let x = point_of(fitted);
    let runs: Vec<Vec<(Vec2, f64)>> = (0..NOISE_SAMPLES)
        .map(|k| model.predict_noisy(&x, 9_000 + k as u64))
        .collect();
    let meas = model.measured();
    let pred: Vec<(Vec2, f64)> = (0..meas.len())
        .map(|i| {
            let (mut d, mut r) = (Vec2::ZERO, 0.0);
            for v in &runs {
                d = d + v[i].0;
                r += v[i].1;
            }
            let f = 1.0 / NOISE_SAMPLES as f64;
            (d * f, r * f)
        })
        .collect();
    let per = per_primitive(recordings, &meas, &pred);
    Validation {
        recordings: recordings.iter().map(|r| r.path.clone()).collect(),
        primitives: meas.len(),
        max_mean_error_mm: per.iter().map(|p| p.mean_error_mm).fold(0.0, f64::max),
        max_direction_error_deg: per
            .iter()
            .map(|p| p.direction_error_deg.abs())
            .fold(0.0, f64::max),
        per_primitive: per,
    }
}
