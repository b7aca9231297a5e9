//! `brittlestar learn-primitives`'s arguments and command: the config and the
//! gait space loaded, the search run (or `--compare`, or `--url` on the rig through
//! [`super::rig`]), progress on a terminal, `--json` for scripts, and the learned
//! library written only when the run succeeded. The search itself is the parent's.

use super::*;

/// Arguments of `brittlestar learn-primitives`.
#[derive(clap::Args, Debug, Clone)]
pub struct LearnArgs {
    /// The configuration file (its [sim], [tank] and [safety]; the limits every
    /// candidate is validated against).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// The gait search space.
    #[arg(long, default_value = "config/gait-space.toml")]
    pub space: PathBuf,
    /// Candidates per search method.
    #[arg(long, default_value_t = 120)]
    pub budget: usize,
    /// Seed of the search and of the training builds.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Training builds per candidate (domain randomisation).
    #[arg(long, default_value_t = 3)]
    pub builds: usize,
    /// Back-to-back iterations of each primitive per build.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Search methods, run one after the other at the same budget.
    #[arg(long, default_value = "cmaes,random", value_delimiter = ',')]
    pub method: Vec<Method>,
    /// Learn on one robot instead: this seed, with the fault `--scenario` draws
    /// for it (the per-robot search).
    #[arg(long)]
    pub robot_seed: Option<u64>,
    /// The robot's fault with `--robot-seed`.
    #[arg(long, value_enum, default_value_t = Scenario::Healthy)]
    pub scenario: Scenario,
    /// Held-out builds the learned library is checked on beside the start one
    /// (0: none).
    #[arg(long, default_value_t = 4)]
    pub held_out: usize,
    /// Pick the learned library among this many best training candidates (and
    /// the start) by their score on as many validation builds as training
    /// ones, from a stream neither the search nor the held-out check uses (0:
    /// the best training candidate, as the shipped library was picked).
    #[arg(long, default_value_t = 0)]
    pub validate: usize,
    /// Start the search from the learned point of an earlier search over the
    /// same space (its `report.json` from `--report`) instead of the space's
    /// `start` values: a warm restart.
    #[arg(long)]
    pub start_from: Option<PathBuf>,
    /// Write the learned library here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the report here (a directory): learned.toml, report.txt (the
    /// table), report.json, objective.svg (objective against candidates per
    /// method) and masks.svg (the start and learned masks of lead0).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Evaluation threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// No search: run these libraries side by side (the first is the
    /// reference of the ratios) on `--held-out` held-out builds and on the
    /// out-of-range builds; each loaded and validated as the daemon does.
    #[arg(long, value_delimiter = ',')]
    pub compare: Vec<PathBuf>,
    /// With `--compare`: add the first library with every time scaled by each
    /// of these factors (`timing_scale`), the one-factor sweep.
    #[arg(long, value_delimiter = ',')]
    pub scales: Vec<f64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Rig mode: score every candidate on the daemon at this URL
    /// (`http://HOST:PORT`) through `POST /trial`, measured by its camera
    /// (docs/learning.md, "On the rig"). `--config` then only gives the safety
    /// limits candidates are checked against before they are sent.
    #[arg(long)]
    pub url: Option<String>,
    /// The daemon's bearer token (default: the BRITTLESTAR_TOKEN environment
    /// variable).
    #[arg(long)]
    pub token: Option<String>,
    /// What the search minimises: `sustained` (each primitive's sustained
    /// speed, half the mean and half the slowest, the direction penalty) or
    /// `goal-speed` (greedy's closed loop to `--episodes` goals per build: the
    /// distance to the goals reached over the time of every episode, 60 s more
    /// for each goal missed).
    #[arg(long, value_enum, default_value_t = ObjectiveKind::Sustained)]
    pub objective: ObjectiveKind,
    /// Goal-speed: greedy episodes per training build (goals 0.30-0.60 m).
    #[arg(long, default_value_t = 2)]
    pub episodes: usize,
    /// Rig mode: the budget of each method, in primitive trials (iterations
    /// played on the robot).
    #[arg(long, default_value_t = 300)]
    pub trials: usize,
    /// Rig mode: back-to-back iterations of each primitive per candidate.
    #[arg(long, default_value_t = 2)]
    pub iterations: u32,
    /// Rig mode: the primitives each candidate plays (default: all of them).
    #[arg(long, value_delimiter = ',')]
    pub trial_primitives: Vec<String>,
    /// Rig mode: the search methods, one after the other at the same budget
    /// (default: cmaes,random,sweep; `sweep` scales every time of the start
    /// point by one factor).
    #[arg(long = "rig-method", value_delimiter = ',')]
    pub rig_method: Vec<rig::RigMethod>,
    /// Rig mode: the state file; an interrupted search run again with it
    /// resumes where it stopped (the same trace).
    #[arg(long, default_value = "learn-rig-state.json")]
    pub state: PathBuf,
    /// Rig mode: farther than this from the middle of the tank (m) the robot
    /// walks back before the next candidate.
    #[arg(long = "centre-radius", default_value_t = 0.10)]
    pub centre_radius_m: f64,
}

impl LearnArgs {
    /// How every candidate is scored.
    pub fn scoring(&self) -> Scoring {
        Scoring {
            repeats: self.repeats,
            objective: self.objective,
            episodes: self.episodes,
        }
    }
}

/// The CLI.
pub fn cli(args: &LearnArgs) -> anyhow::Result<()> {
    if let Some(url) = &args.url {
        return rig::cli(args, url);
    }
    let config = Config::load(&args.config)?;
    if !characterize::is_simulator(&config) {
        anyhow::bail!(
            "{} is a rig config: the simulator-mode search needs the simulator; on the rig, \
             run it against the daemon (`--url http://HOST:PORT`, docs/learning.md)",
            args.config.display()
        );
    }
    if !args.compare.is_empty() {
        return compare_cli(&config, args);
    }
    let mut space = GaitSpace::load(&args.space)?;
    if let Some(file) = &args.start_from {
        let point = start_point(file, &space)?;
        space = space
            .with_start(point)
            .map_err(|e| anyhow::anyhow!("--start-from {}: {e}", file.display()))?;
    }
    let report = learn(&config, &space, args)?;
    let best = space::checked(&report.best_text, &config.safety)
        .map_err(|e| anyhow::anyhow!("the learned library: {}", e.0))?;
    let text = learned_text(&space, &report, args);
    // What is written must load and validate as the daemon would.
    space::checked(&text, &config.safety)
        .map_err(|e| anyhow::anyhow!("the learned library's text: {}", e.0))?;
    let write = |file: &std::path::Path, body: &str| {
        std::fs::write(file, body).map_err(|error| LearnError::Write {
            file: file.display().to_string(),
            error,
        })
    };
    if let Some(out) = &args.out {
        write(out, &text)?;
    }
    let table = render(&report, &best);
    let json = serde_json::to_string(&report)?;
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).map_err(|error| LearnError::Write {
            file: dir.display().to_string(),
            error,
        })?;
        write(&dir.join("learned.toml"), &text)?;
        write(&dir.join("report.txt"), &table)?;
        write(&dir.join("report.json"), &json)?;
        let curves: Vec<(String, Vec<Option<f64>>)> = report
            .runs
            .iter()
            .map(|r| (r.method.as_str().to_string(), r.best_so_far.clone()))
            .collect();
        plot::objective_svg(&dir.join("objective.svg"), &curves, -report.start.objective)
            .map_err(|e| anyhow::anyhow!("objective.svg: {e}"))?;
        let start = space
            .candidate(space.start(), &config.safety)
            .map_err(|e| anyhow::anyhow!("the start point: {}", e.0))?;
        if let (Some(a), Some(b)) = (start.library.primitives.first(), best.primitives.first()) {
            plot::masks_svg(&dir.join("masks.svg"), a, b)
                .map_err(|e| anyhow::anyhow!("masks.svg: {e}"))?;
        }
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
    }
    Ok(())
}

/// The learned point of an earlier search's `report.json`, checked against
/// `space`'s parameter names.
fn start_point(file: &std::path::Path, space: &GaitSpace) -> anyhow::Result<Vec<f64>> {
    #[derive(serde::Deserialize)]
    struct Earlier {
        parameters: Vec<String>,
        best_point: Vec<f64>,
    }
    let text = std::fs::read_to_string(file)
        .map_err(|e| anyhow::anyhow!("--start-from {}: {e}", file.display()))?;
    let earlier: Earlier = serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "--start-from {}: not a learn-primitives report.json ({e})",
            file.display()
        )
    })?;
    if earlier.parameters != space.parameter_names() {
        anyhow::bail!(
            "--start-from {}: its search had other parameters than {} (the same space file is needed)",
            file.display(),
            space.file().display()
        );
    }
    Ok(earlier.best_point)
}
