//! `learn-primitives --compare`: libraries run side by side on builds the search
//! never saw (held out, and out of the training range), with each one's speed,
//! direction error and drive cost, and the table that prints them. It scores with
//! the parent's [`score`]; it must not search or change a library.

use super::*;

/// The held-out and out-of-range comparisons of `--compare`.
#[derive(Debug, Clone, Serialize)]
pub struct CompareReport {
    pub held_out: Comparison,
    pub out_of_range: Comparison,
    pub wall_s: f64,
}

pub(super) fn compare_cli(config: &Config, args: &LearnArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let mut libs: Vec<(String, Result<PrimitiveLibrary, String>)> = Vec::new();
    for file in &args.compare {
        let mut c = config.clone();
        c.use_primitives(file);
        libs.push((
            file.display().to_string(),
            crate::config::load_checked(&c).map_err(|e| e.to_string()),
        ));
    }
    if let Some(first) = args.compare.first() {
        let text = std::fs::read_to_string(first)
            .map_err(|e| anyhow::anyhow!("{}: {e}", first.display()))?;
        for &k in &args.scales {
            let lib = PrimitiveLibrary::parse(first, &scaled_text(&text, k))
                .map_err(|e| e.to_string())
                .and_then(|l| {
                    crate::primitives::validate::validate_library(&l, &config.safety)
                        .map(|()| l)
                        .map_err(|e| e.to_string())
                });
            libs.push((format!("{} x{k}", first.display()), lib));
        }
    }
    let robots = match args.robot_seed {
        Some(seed) => Robots::One {
            seed,
            scenario: args.scenario,
            n: args.held_out.max(1),
            stream: HELD_OUT_STREAM,
        },
        None => Robots::Randomised {
            n: args.held_out.max(1),
            stream: HELD_OUT_STREAM,
        },
    };
    let held = builds(config, robots, args.seed);
    let held_out = compare(config, &libs, &held, args.repeats);
    // On one robot, the out-of-range physics are not that robot.
    let out_of_range = match args.robot_seed {
        Some(_) => compare(config, &[], &[], args.repeats),
        None => compare(
            config,
            &libs,
            &out_of_range_builds(config, args.seed),
            args.repeats,
        ),
    };
    let r = CompareReport {
        held_out,
        out_of_range,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "held-out builds (seeds never used by a search, parameters in the training range):"
        );
        print!("{}", render_comparison(&r.held_out));
        if !r.out_of_range.builds.is_empty() {
            println!(
                "out-of-range builds (friction and cooling x0.7 / x1.3, twice the limb-strength spread):"
            );
            print!("{}", render_comparison(&r.out_of_range));
        }
        println!("elapsed {:.1} s", r.wall_s);
    }
    Ok(())
}

/// Libraries side by side on the same builds.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub builds: Vec<Build>,
    pub repeats: usize,
    pub entries: Vec<ComparisonEntry>,
}

/// One library of a [`Comparison`].
#[derive(Debug, Clone, Serialize)]
pub struct ComparisonEntry {
    pub name: String,
    /// Why the loader or the validation refused it (then it was not run).
    pub refused: Option<String>,
    /// Mean speed over builds and primitives (cm/s).
    pub speed_cm_s: Option<f64>,
    /// Per build, its speed over the first entry's on that build.
    pub ratio_per_build: Vec<f64>,
    /// Mean per-primitive displacement (cm) and cycle (s) over builds.
    pub mean_cm: Option<f64>,
    pub cycle_s: Option<f64>,
    pub max_direction_error_deg: Option<f64>,
    /// What it costs, over the builds (the simulated robot's own record).
    pub cost: Option<DriveCost>,
    pub score: Option<Score>,
}

/// A library's cost over a set of builds: the peaks are the highest on any build,
/// the means the mean over them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DriveCost {
    pub peak_temperature_c: f64,
    pub peak_spring_current_a: f64,
    pub pack_peak_a: f64,
    pub pack_mean_a: f64,
    pub energy_j_per_cm: Option<f64>,
}

impl DriveCost {
    fn of(builds: &[BuildFigure]) -> Option<Self> {
        if builds.is_empty() {
            return None;
        }
        let top =
            |f: fn(&DriveReport) -> f64| builds.iter().map(|b| f(&b.drive)).fold(0.0, f64::max);
        let per_cm: Vec<f64> = builds
            .iter()
            .filter_map(|b| b.drive.energy_j_per_cm)
            .collect();
        Some(Self {
            peak_temperature_c: top(|d| d.peak_temperature_c),
            peak_spring_current_a: top(|d| d.peak_spring_current_a),
            pack_peak_a: top(|d| d.pack_peak_a),
            pack_mean_a: crate::stats::mean(
                &builds
                    .iter()
                    .map(|b| b.drive.pack_mean_a)
                    .collect::<Vec<_>>(),
            ),
            energy_j_per_cm: (per_cm.len() == builds.len()).then(|| crate::stats::mean(&per_cm)),
        })
    }
}

/// Runs every library on every build; the first entry is the reference of the
/// ratios.
pub fn compare(
    config: &Config,
    libraries: &[(String, Result<PrimitiveLibrary, String>)],
    builds: &[Build],
    repeats: usize,
) -> Comparison {
    let scores: Vec<Result<Score, String>> = libraries
        .par_iter()
        .map(|(_, l)| match l {
            Ok(lib) => {
                score(config, lib, builds, Scoring::sustained(repeats), true).map_err(|e| e.0)
            }
            Err(e) => Err(e.clone()),
        })
        .collect();
    let reference: Option<Vec<f64>> = scores
        .first()
        .and_then(|s| s.as_ref().ok())
        .map(|s| s.builds.iter().map(|b| b.speed_cm_s).collect());
    let entries = libraries
        .iter()
        .zip(scores)
        .map(|((name, _), s)| match s {
            Ok(s) => {
                let n = s.builds.len().max(1) as f64;
                let avg = |f: fn(&PrimitiveFigure) -> f64| {
                    s.builds
                        .iter()
                        .map(|b| {
                            crate::stats::mean(&b.primitives.iter().map(f).collect::<Vec<_>>())
                        })
                        .sum::<f64>()
                        / n
                };
                ComparisonEntry {
                    name: name.clone(),
                    refused: None,
                    speed_cm_s: Some(s.speed_cm_s),
                    ratio_per_build: reference
                        .as_ref()
                        .map(|r| {
                            s.builds
                                .iter()
                                .zip(r)
                                .map(|(b, r)| b.speed_cm_s / r.max(1e-9))
                                .collect()
                        })
                        .unwrap_or_default(),
                    mean_cm: Some(avg(|p| p.mean_cm)),
                    cycle_s: Some(avg(|p| p.cycle_s)),
                    max_direction_error_deg: Some(s.max_direction_error_deg),
                    cost: DriveCost::of(&s.builds),
                    score: Some(s),
                }
            }
            Err(why) => ComparisonEntry {
                name: name.clone(),
                refused: Some(why),
                speed_cm_s: None,
                ratio_per_build: Vec::new(),
                mean_cm: None,
                cycle_s: None,
                max_direction_error_deg: None,
                cost: None,
                score: None,
            },
        })
        .collect();
    Comparison {
        builds: builds.to_vec(),
        repeats,
        entries,
    }
}

/// The comparison as a table.
pub fn render_comparison(c: &Comparison) -> String {
    let mut s = format!(
        "{} build(s), {} back-to-back iterations per primitive each (truth-measured)\n",
        c.builds.len(),
        c.repeats
    );
    s.push_str(&format!(
        "{:<44} {:>9} {:>7} {:>8} {:>8} {:>9} {:>9} {:>9}\n",
        "library", "cm/s", "ratio", "cm", "cycle s", "dir max", "min ratio", "mean ratio"
    ));
    let reference = c.entries.first().and_then(|e| e.speed_cm_s);
    for e in &c.entries {
        match (&e.refused, e.speed_cm_s) {
            (Some(why), _) => s.push_str(&format!("{:<44} refused: {why}\n", e.name)),
            (None, Some(v)) => {
                let rmin = e
                    .ratio_per_build
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                let rmean = crate::stats::mean(&e.ratio_per_build);
                s.push_str(&format!(
                    "{:<44} {:>9.3} {:>7.2} {:>8.2} {:>8.2} {:>9.1} {:>9.2} {:>9.2}\n",
                    e.name,
                    v,
                    reference.map_or(f64::NAN, |r| v / r),
                    e.mean_cm.unwrap_or(f64::NAN),
                    e.cycle_s.unwrap_or(f64::NAN),
                    e.max_direction_error_deg.unwrap_or(f64::NAN),
                    rmin,
                    rmean
                ));
            }
            (None, None) => {}
        }
    }
    s.push_str(&format!(
        "{:<44} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "cost (simulated robot's record)", "wire C", "spring A", "pack A", "mean A", "J/cm"
    ));
    for e in &c.entries {
        if let Some(k) = e.cost {
            s.push_str(&format!(
                "{:<44} {:>9.1} {:>9.2} {:>9.2} {:>9.2} {:>9}\n",
                e.name,
                k.peak_temperature_c,
                k.peak_spring_current_a,
                k.pack_peak_a,
                k.pack_mean_a,
                k.energy_j_per_cm
                    .map_or("-".to_string(), |v| format!("{v:.1}"))
            ));
        }
    }
    s
}
