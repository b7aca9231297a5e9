//! `brittlestar fit-sim`'s arguments and command: loads the config and the
//! recordings, runs the fit (or `--simulate`s the identification plan), prints the
//! report and writes the overlay only when everything succeeded. The fitting itself
//! is in the parent module; this must not hold any of it.

use super::*;

/// Arguments of `brittlestar fit-sim`.
#[derive(clap::Args, Debug, Clone)]
pub struct FitArgs {
    /// Recordings (run directories or their run.mcap) to fit.
    pub runs: Vec<PathBuf>,
    /// The configuration of the rig (its tank, its simulator's robot as the start).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// Write the `[sim.robot]` overlay here (nothing is written on an error).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Objective evaluations of the search.
    #[arg(long, default_value_t = 300)]
    pub budget: usize,
    /// Seed of the search and the bootstrap.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Evaluation threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Skip the Levenberg-Marquardt steps that end each search (the fit is
    /// then the search's best point; for comparing the two).
    #[arg(long)]
    pub no_refine: bool,
    /// Skip the springs stage (each spring's resistance and stroke fitted
    /// after the second search, with the config's `resistance_spread` and
    /// `spring_spread` as their prior); the springs are then all 1.
    #[arg(long)]
    pub no_springs: bool,
    /// Keep the springs stage's springs only when the recordings support
    /// them: a log Bayes factor of at least 3 against the springs all at 1
    /// (`fit.springs_evidence`, reported either way); by default they are
    /// kept whatever it says.
    #[arg(long, conflicts_with = "no_springs")]
    pub weigh_springs: bool,
    /// Scale every primitive's residuals by 4 mm and 3.5 degrees, as before
    /// 2026-12-25, instead of by its recording's own trial-to-trial spread
    /// (each primitive about the mean of its repeats; the default, under
    /// which small, repeatable primitives such as the plan's probes weigh as
    /// much as their precision).
    #[arg(long)]
    pub fixed_scales: bool,
    /// Recordings held out: after the fit, predicted against measured on these
    /// (every value after the flag, up to the next flag).
    #[arg(long, num_args = 1..)]
    pub validate: Vec<PathBuf>,
    /// Instead of fitting: run this identification plan (experiments/identify.toml)
    /// on the config's simulated robot and write its recordings under --simulate-out.
    #[arg(long)]
    pub simulate: Option<PathBuf>,
    /// Where --simulate writes its recordings.
    #[arg(long, default_value = "identify-runs")]
    pub simulate_out: PathBuf,
    /// --simulate: the simulated robot's seed (default: the config's).
    #[arg(long)]
    pub sim_seed: Option<u64>,
    /// --simulate: sigma of the emulated camera's position error on each pose (mm).
    #[arg(long, default_value_t = 0.5)]
    pub pose_noise_mm: f64,
}

/// The CLI.
pub fn cli(args: &FitArgs) -> anyhow::Result<()> {
    let config = crate::config::Config::load(&args.config)?;
    if let Some(plan_file) = &args.simulate {
        let plan = plan::Plan::load(plan_file)?;
        let began = Instant::now();
        let out = plan::simulate(
            &config,
            &plan,
            args.sim_seed.unwrap_or(config.sim.seed),
            &args.simulate_out,
            args.pose_noise_mm / 1000.0,
            (0.2f64).to_radians() * (args.pose_noise_mm / 0.5).min(4.0),
        )?;
        eprintln!(
            "fit-sim --simulate: {} primitives, {:.0} s of robot time, {} recordings in {:.1} s",
            out.primitives,
            out.robot_time_s,
            out.recordings.len(),
            began.elapsed().as_secs_f64()
        );
        println!("{}", serde_json::to_string(&out)?);
        return Ok(());
    }
    if args.runs.is_empty() {
        anyhow::bail!("no recording given: fit-sim RUN... (run directories or run.mcap files)");
    }
    let floor = config.tank.floor();
    let read_all = |paths: &[PathBuf]| -> anyhow::Result<Vec<Recording>> {
        paths
            .iter()
            .map(|p| Ok(read::read_recording(p, Some(floor))?))
            .collect()
    };
    let recordings = read_all(&args.runs)?;
    let held_out = read_all(&args.validate)?;
    let total: usize = recordings.iter().map(|r| r.trials.len()).sum();
    if total == 0 {
        anyhow::bail!(
            "{}: no completed primitive with a measured end: nothing to fit",
            args.runs
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let opts = Options {
        budget: args.budget,
        seed: args.seed,
        threads: args.threads,
        refine: !args.no_refine,
        springs: !args.no_springs,
        measured_scales: !args.fixed_scales,
        keep_springs_at: if args.weigh_springs {
            KEEP_SPRINGS_AT
        } else {
            f64::NEG_INFINITY
        },
        ..Options::default()
    };
    let bar = crate::progress::bar(evaluation_budget(&opts) as u64, "fit-sim");
    let mut shown = 0usize;
    let report = fit(&config.sim.robot, floor, &recordings, &opts, |done, _| {
        if done > shown {
            bar.inc((done - shown) as u64);
            shown = done;
        }
    })?;
    bar.finish_and_clear();
    let validation = (!held_out.is_empty()).then(|| validate(&report.fitted, floor, &held_out));
    let overlay = overlay_toml(&report);
    if let Some(out) = &args.out {
        std::fs::write(out, &overlay)
            .map_err(|e| anyhow::anyhow!("{}: cannot write the overlay: {e}", out.display()))?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({
                "fit": report, "validation": validation, "overlay": overlay,
            }))?
        );
    } else {
        print!("{}", render(&report));
        if let Some(v) = &validation {
            println!(
                "\nheld out ({} primitives): worst mean error {:.2} mm, worst direction {:.2} deg",
                v.primitives, v.max_mean_error_mm, v.max_direction_error_deg
            );
            for p in &v.per_primitive {
                println!(
                    "  {:<10} measured {:.2} cm, predicted {:.2} cm, error {:.2} mm, {:.2} deg",
                    p.name, p.measured_cm, p.predicted_cm, p.mean_error_mm, p.direction_error_deg
                );
            }
        }
        if args.out.is_none() {
            print!("\n{overlay}");
        }
    }
    eprintln!("fit-sim: elapsed {:.1} s", report.elapsed_s);
    Ok(())
}
