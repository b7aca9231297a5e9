//! `brittlestar experiment FILE.toml`: a scripted series of trials run against a
//! daemon over its HTTP API only (the same calls any lab script would make):
//! stationary goals at a distance and bearing from the trial's start, waypoint
//! courses, a floating goal (the goal ball moving along a path, followed), and
//! characterization of primitives run by hand. Each trial is repeated, and with
//! `planners` run once per planner from the same seeded start (planners A/B,
//! `PUT /planner`). A trial with a start is put there first: on the simulator by
//! `POST /sim/reset` (seeded), on a rig by the operator, who answers with the
//! page's "ready" button, `POST /experiment/ready` or Enter in the terminal.
//! Its goal is tagged `<experiment>-t<trial>-r<repeat>[-<planner>]`, so its
//! recording is named after it. At the end (or at Ctrl-C/SIGTERM, which cancel
//! the goal and mark the remaining trials `not_run`) it writes the report
//! ([`report`]) into the output directory.
//!
//! It owns the experiment file format, the calls it makes and the trial
//! logic; it must not reach into the daemon's internals: with no `--url` it
//! starts a daemon on the simulator in-process and talks to it over loopback
//! HTTP like any other.

//!
//! The file format and its plan are `file.rs`, the HTTP client is the project's
//! one ([`crate::api_client`]), the trial logic `trial.rs`, the report `report.rs`; this module holds the results'
//! row and the subcommand.

mod file;
pub mod report;
mod trial;

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context};

pub use crate::api_client::Client;
pub use file::{
    plan, seeded_heading_deg, ExperimentFile, LearnedStart, Planned, RelWaypoint, StartMode,
    TrialKind, TrialSpec, LEARNED_STATE_FILE,
};
use report::opt;
pub use report::{headline, write_report};
#[cfg(test)]
use trial::stationary_request;
pub use trial::{run, Operator};

/// One row of `results.csv`.
#[derive(Debug, Clone)]
pub struct TrialResult {
    pub trial: usize,
    pub repeat: u32,
    pub kind: TrialKind,
    /// The planner the experiment chose (`""`: the daemon's own).
    pub planner: String,
    pub tag: String,
    /// `reached`, `cancelled`, `aborted:<reason>`, `superseded`, `timeout`,
    /// `missed` (floating: not within tolerance at the end), `completed`
    /// (characterize), `not_run` or `error: ...`.
    pub outcome: String,
    pub success: bool,
    pub time_s: f64,
    pub primitives: u32,
    /// Straight-line distance over the path length (1 = straight).
    pub path_efficiency: Option<f64>,
    pub final_error_m: Option<f64>,
    /// `floating`: the mean distance to the ball over the trial.
    pub mean_error_m: Option<f64>,
    pub start: [f64; 2],
    /// The heading the trial was started at (placed starts only).
    pub start_theta_deg: Option<f64>,
    /// The seed of a placed start.
    pub seed: Option<u64>,
    pub goal: Option<[f64; 2]>,
    pub path: Vec<[f64; 2]>,
    /// `characterize`: the measured displacement.
    pub displacement_m: Option<f64>,
    pub primitive: Option<String>,
    /// The learned planner's stated start (`learned_state` of the file).
    pub learned_state: String,
}

impl TrialResult {
    /// A row before the trial ran (`not_run` until it does).
    fn new(trial: usize, repeat: u32, kind: TrialKind, planner: &str, tag: &str) -> Self {
        Self {
            trial,
            repeat,
            kind,
            planner: planner.to_string(),
            tag: tag.to_string(),
            outcome: "not_run".into(),
            success: false,
            time_s: 0.0,
            primitives: 0,
            path_efficiency: None,
            final_error_m: None,
            mean_error_m: None,
            start: [0.0; 2],
            start_theta_deg: None,
            seed: None,
            goal: None,
            path: Vec::new(),
            displacement_m: None,
            primitive: None,
            learned_state: String::new(),
        }
    }
}
/// The `experiment` subcommand's arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment file (see docs/experiments.md).
    pub file: PathBuf,
    /// Check the file (and its learned_state file against --config's primitive
    /// library) without running anything: exit 0 when it would run, 2 when not.
    #[arg(long)]
    pub validate: bool,
    /// A running daemon (http://HOST:PORT); without it, a daemon on the simulator
    /// is started in-process from --config.
    #[arg(long)]
    pub url: Option<String>,
    /// The bearer token of a daemon that has one.
    #[arg(long)]
    pub token: Option<String>,
    /// The config of the in-process simulator daemon (and the planner's tank
    /// margin for choosing goals).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
    /// Output directory (default experiments/<name>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overrides the file's learned_state: fresh, daemon (the daemon's own
    /// estimate; needed with --url unless the experiment sets no goals) or a file.
    #[arg(long)]
    pub learned_state: Option<String>,
}

/// The exit status of a finished experiment: 0 when every trial that ran ran
/// (whatever its outcome), 1 when one ended in an error (the report says which).
pub fn exit_code(results: &[TrialResult]) -> u8 {
    u8::from(results.iter().any(|r| r.outcome.starts_with("error")))
}

/// The in-process simulator daemon's config for `exp` (no `--url`): its
/// recordings in `OUT/recordings/` with rotation off for the experiment (that
/// folder holds only this experiment's runs, so `keep_runs` and `max_total_mib`
/// never drop one of them), and the learned estimate in
/// `OUT/learned-state.json`, started as the file states: removed for `fresh`,
/// copied from the named file (which is never written), the config's own for
/// `daemon`.
pub fn sim_daemon_config(
    mut config: crate::config::Config,
    exp: &ExperimentFile,
    exp_file: &Path,
    out: &Path,
) -> anyhow::Result<crate::config::Config> {
    config.recorder.dir = out.join("recordings");
    config.recorder.keep_runs = 0;
    config.recorder.max_total_mib = 0;
    let state = out.join(LEARNED_STATE_FILE);
    match exp.learned_start(exp_file) {
        LearnedStart::Daemon => {}
        LearnedStart::Fresh => {
            match std::fs::remove_file(&state) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => bail!("removing the last run's {}: {e}", state.display()),
            }
            config.planner.learned_state_file = Some(absolute(&state)?);
        }
        LearnedStart::File(f) => {
            if config.planner.kind != crate::planner::PlannerKind::Learned {
                bail!(
                    "learned_state = {:?}: the daemon loads an estimate only with \
                     [planner] kind = \"learned\" in {}",
                    exp.learned_state,
                    config.file.display()
                );
            }
            std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
            std::fs::copy(&f, &state).with_context(|| {
                format!(
                    "learned_state: copying {} to {}",
                    f.display(),
                    state.display()
                )
            })?;
            config.planner.learned_state_file = Some(absolute(&state)?);
        }
    }
    Ok(config)
}

fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    if p.is_absolute() {
        return Ok(p.to_path_buf());
    }
    Ok(std::env::current_dir()?.join(p))
}

/// Runs `exp` on a simulator daemon started here from `config` (made with
/// [`sim_daemon_config`]) and talked to over loopback HTTP.
pub async fn run_sim(
    exp: &ExperimentFile,
    config: crate::config::Config,
    operator: &mut Operator,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<Vec<TrialResult>> {
    crate::config::load_checked(&config).map_err(|e| anyhow!("{e}"))?;
    let margin = config.planner.tank_margin_m;
    let daemon = crate::daemon::start(config, "127.0.0.1:0".parse()?).await?;
    let client = Client::from_addr(daemon.addr());
    eprintln!("simulator daemon on http://{}", daemon.addr());
    let results = run(exp, &client, margin, operator, stop).await;
    let _ = daemon.wait(async {}).await;
    Ok(results)
}

/// `--validate`: what the experiment would run, or why it cannot.
pub fn validate(args: &ExperimentArgs) -> anyhow::Result<String> {
    let mut exp = ExperimentFile::load(&args.file)?;
    if let Some(l) = &args.learned_state {
        exp.learned_state = l.clone();
        exp.check().map_err(|e| anyhow!("--learned-state: {e}"))?;
    }
    check_learned_start(&exp, args)?;
    let runs = plan(&exp).len();
    Ok(format!(
        "{}: ok (trials {}, runs {runs}, learned_state {})",
        args.file.display(),
        exp.trials.len(),
        exp.learned_state
    ))
}

/// The stated learned start can be honoured: a file exists and fits the
/// config's library; against `--url` only `daemon` (a running daemon's
/// estimate cannot be set over HTTP) unless the experiment sets no goals.
fn check_learned_start(exp: &ExperimentFile, args: &ExperimentArgs) -> anyhow::Result<()> {
    let start = exp.learned_start(&args.file);
    if args.url.is_some() && exp.uses_planner() && start != LearnedStart::Daemon {
        bail!(
            "learned_state = {:?}: a running daemon's learned estimate cannot be set over \
             HTTP. Run without --url (the simulator daemon started here starts from it), \
             start the daemon with [planner] learned_state_file set to that state, or pass \
             --learned-state daemon to run on the daemon's own estimate (results.csv says so)",
            exp.learned_state
        );
    }
    if let LearnedStart::File(f) = &start {
        let config = crate::config::Config::load(&args.config).map_err(|e| anyhow!("{e}"))?;
        let lib = crate::config::load_checked(&config).map_err(|e| anyhow!("{e}"))?;
        crate::planner::LearnedModel::load(f, &lib.nominal_models(), &config.planner.learned)
            .map_err(|e| anyhow!("learned_state {}: {e}", f.display()))?;
    }
    Ok(())
}

/// Runs the subcommand; `stop` interrupts (Ctrl-C/SIGTERM). An unreachable
/// `--url` is an error before any trial (no report is written).
pub async fn main(
    args: ExperimentArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<Vec<TrialResult>> {
    use std::io::IsTerminal as _;
    if args.validate {
        println!("{}", validate(&args)?);
        return Ok(Vec::new());
    }
    let mut exp = ExperimentFile::load(&args.file)?;
    if let Some(l) = &args.learned_state {
        exp.learned_state = l.clone();
        exp.check().map_err(|e| anyhow!("--learned-state: {e}"))?;
    }
    check_learned_start(&exp, &args)?;
    let config = crate::config::Config::load(&args.config).map_err(|e| anyhow!("{e}"))?;
    let margin = config.planner.tank_margin_m;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("experiments").join(&exp.name));
    let mut operator = Operator::new(std::io::stdin().is_terminal());
    let runs = plan(&exp).len();
    let results = match &args.url {
        Some(url) => {
            let client = Client::new(url, args.token.clone())?;
            client
                .ok("GET", "/status", None)
                .await
                .with_context(|| format!("cannot reach the daemon at {url}"))?;
            eprintln!(
                "{}: {runs} runs against {url}; its own [recorder] keep_runs must be at \
                 least {runs} to keep every recording",
                exp.name
            );
            run(&exp, &client, margin, &mut operator, stop).await
        }
        None => {
            let config = sim_daemon_config(config, &exp, &args.file, &out)?;
            run_sim(&exp, config, &mut operator, stop).await?
        }
    };
    write_report(&exp, &args.file, &results, &out)?;
    let (ok, n, t, p) = headline(&results);
    println!(
        "{}: success {ok}/{n}, median time {} s, median primitives {}; report in {}",
        exp.name,
        opt(t, 1),
        opt(p, 0),
        out.display()
    );
    for name in report::planners(&results).iter().filter(|n| !n.is_empty()) {
        let (ok, n, t, p) = report::headline_of(&results, name);
        println!(
            "  {name}: success {ok}/{n}, median time {} s, median primitives {}",
            opt(t, 1),
            opt(p, 0)
        );
    }
    let errors = results
        .iter()
        .filter(|r| r.outcome.starts_with("error"))
        .count();
    if errors > 0 {
        eprintln!(
            "{}: {errors} of {} runs ended in an error",
            exp.name,
            results.len()
        );
    }
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_built_in_experiments_parse() {
        for f in [
            "fig5-stationary",
            "fig4b-characterize",
            "course",
            "floating-goal",
            "planner-ab",
        ] {
            let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("experiments/{f}.toml"));
            ExperimentFile::load(&p).unwrap_or_else(|e| panic!("{e:#}"));
        }
    }

    #[test]
    fn bad_files_name_the_problem() {
        let bad = |t: &str| {
            toml::from_str::<ExperimentFile>(t)
                .map_err(|e| e.to_string())
                .and_then(|f| f.check())
        };
        assert!(bad("name = \"x\"\n[[trial]]\nkind = \"stationary\"\n")
            .unwrap_err()
            .contains("distance_m"));
        assert!(bad("name = \"a b\"\n[[trial]]\nkind = \"course\"\n")
            .unwrap_err()
            .contains("name"));
        assert!(bad("name = \"x\"\n[[trial]]\nkind = \"jump\"\n").is_err());
        assert!(bad("name = \"x\"\nfoo = 1\n[[trial]]\nkind = \"characterize\"\n").is_err());
        assert!(bad(
            "name = \"x\"\n[[trial]]\nkind = \"stationary\"\ndistance_m = 0.4\nplanners = [\"oracle\"]\n"
        )
        .unwrap_err()
        .contains("oracle"));
        assert!(
            bad("name = \"x\"\n[[trial]]\nkind = \"floating\"\nduration_s = 10\n")
                .unwrap_err()
                .contains("start_m")
        );
        assert!(
            bad("name = \"x\"\n[[trial]]\nkind = \"floating\"\nstart_m = [0, 0]\n")
                .unwrap_err()
                .contains("duration_s")
        );
    }

    #[test]
    fn absolute_goals_tolerances_and_learned_states_are_checked() {
        let parse = |t: &str| {
            toml::from_str::<ExperimentFile>(t)
                .map_err(|e| e.to_string())
                .and_then(|f| f.check().map(|()| f))
        };
        let f = parse(
            "name = \"x\"\n[[trial]]\nkind = \"stationary\"\ngoal_m = [0.2, 0.05]\ntolerance_m = 0.05\n",
        )
        .unwrap();
        assert_eq!(f.trials[0].goal_m, Some([0.2, 0.05]));
        assert_eq!(f.learned_state, "fresh", "the default start is the prior");
        assert_eq!(f.learned_start(Path::new("e/x.toml")), LearnedStart::Fresh);
        assert!(parse(
            "name = \"x\"\n[[trial]]\nkind = \"stationary\"\ngoal_m = [0.2, 0.0]\ndistance_m = 0.4\n"
        )
        .unwrap_err()
        .contains("not both"));
        assert!(parse(
            "name = \"x\"\n[[trial]]\nkind = \"course\"\ntolerance_m = 0.05\nwaypoints = [{ dx_m = 0.1, dy_m = 0.0 }]\n"
        )
        .unwrap_err()
        .contains("per waypoint"));
        assert!(parse("name = \"x\"\n[[trial]]\nkind = \"floating\"\nstart_m = [0, 0]\nduration_s = 5\ngoal_m = [0, 0]\n")
            .unwrap_err()
            .contains("goal_m is for stationary"));
        assert!(
            parse("name = \"x\"\nlearned_state = \"\"\n[[trial]]\nkind = \"characterize\"\n")
                .unwrap_err()
                .contains("learned_state")
        );
        let f = parse(
            "name = \"x\"\nlearned_state = \"state/l.json\"\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        assert_eq!(
            f.learned_start(Path::new("exps/x.toml")),
            LearnedStart::File(PathBuf::from("exps/state/l.json"))
        );
        assert!(!f.uses_planner());
    }

    #[test]
    fn a_stationary_tolerance_goes_as_a_one_waypoint_mission() {
        let (path, body) = stationary_request([0.2, 0.1], None, "t");
        assert_eq!(path, "/goal");
        assert_eq!(body, json!({"x_m": 0.2, "y_m": 0.1, "tag": "t"}));
        let (path, body) = stationary_request([0.2, 0.1], Some(0.05), "t");
        assert_eq!(path, "/mission");
        assert_eq!(body["waypoints"][0]["tolerance_m"], 0.05);
        assert_eq!(body["waypoints"][0]["x_m"], 0.2);
        assert_eq!(body["loop"], false);
    }

    #[test]
    fn an_errored_trial_makes_the_exit_code_non_zero() {
        let mut a = TrialResult::new(0, 0, TrialKind::Stationary, "greedy", "a");
        a.outcome = "aborted:stall".into();
        let mut b = a.clone();
        assert_eq!(exit_code(&[a.clone(), b.clone()]), 0);
        b.outcome = "error: GET /status: connection refused".into();
        assert_eq!(exit_code(&[a, b]), 1);
        assert_eq!(exit_code(&[]), 0);
    }

    #[test]
    fn the_sim_daemon_keeps_every_recording_and_starts_from_the_stated_state() {
        let dir = std::env::temp_dir().join(format!("bs-exp-cfg-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut config = crate::config::Config::load(&root.join("config/sim.toml")).unwrap();
        config.recorder.keep_runs = 3;
        config.recorder.max_total_mib = 10;
        let out = dir.join("out");
        std::fs::create_dir_all(&out).unwrap();
        let last = out.join(LEARNED_STATE_FILE);
        std::fs::write(&last, "{}").unwrap();
        let file = dir.join("e.toml");
        let fresh: ExperimentFile =
            toml::from_str("name = \"e\"\n[[trial]]\nkind = \"characterize\"\n").unwrap();
        let c = sim_daemon_config(config.clone(), &fresh, &file, &out).unwrap();
        assert_eq!(c.recorder.dir, out.join("recordings"));
        assert_eq!((c.recorder.keep_runs, c.recorder.max_total_mib), (0, 0));
        assert!(!last.exists(), "fresh: the last run's estimate is gone");
        assert_eq!(
            c.planner.learned_state_file.as_deref(),
            Some(last.as_path())
        );
        // A named file is copied, so the daemon's saves never change it.
        std::fs::write(dir.join("saved.json"), "{\"saved\": 1}").unwrap();
        let named: ExperimentFile = toml::from_str(
            "name = \"e\"\nlearned_state = \"saved.json\"\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        let c = sim_daemon_config(config.clone(), &named, &file, &out).unwrap();
        assert_eq!(std::fs::read_to_string(&last).unwrap(), "{\"saved\": 1}");
        assert_eq!(
            c.planner.learned_state_file.as_deref(),
            Some(last.as_path())
        );
        let mut greedy = config.clone();
        greedy.planner.kind = crate::planner::PlannerKind::Greedy;
        let e = sim_daemon_config(greedy, &named, &file, &out).unwrap_err();
        assert!(e.to_string().contains("kind = \"learned\""), "{e}");
        let missing: ExperimentFile = toml::from_str(
            "name = \"e\"\nlearned_state = \"nope.json\"\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        let e = sim_daemon_config(config, &missing, &file, &out).unwrap_err();
        assert!(format!("{e:#}").contains("nope.json"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn validate_checks_without_running_and_refuses_a_fresh_start_over_url() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut args = ExperimentArgs {
            file: root.join("experiments/fig5-stationary.toml"),
            validate: true,
            url: None,
            token: None,
            config: root.join("config/sim.toml"),
            out: None,
            learned_state: None,
        };
        let ok = validate(&args).unwrap();
        assert!(
            ok.contains(": ok (trials 1, runs 10, learned_state fresh)"),
            "{ok}"
        );
        args.url = Some("http://127.0.0.1:1".into());
        let e = validate(&args).unwrap_err().to_string();
        assert!(
            e.contains("cannot be set over HTTP") && e.contains("--learned-state daemon"),
            "{e}"
        );
        args.learned_state = Some("daemon".into());
        assert!(validate(&args).is_ok());
        args.learned_state = Some("no-such-state.json".into());
        args.url = None;
        let e = format!("{:#}", validate(&args).unwrap_err());
        assert!(e.contains("no-such-state.json"), "{e}");
    }

    #[test]
    fn planners_ab_share_the_seeded_start_of_each_repeat() {
        let exp: ExperimentFile = toml::from_str(
            "name = \"ab\"\nseed = 7\n[[trial]]\nkind = \"stationary\"\ndistance_m = 0.4\nrepeats = 2\nplanners = [\"greedy\", \"learned\"]\n[[trial]]\nkind = \"characterize\"\n",
        )
        .unwrap();
        let p = plan(&exp);
        let tags: Vec<&str> = p.iter().map(|p| p.tag.as_str()).collect();
        assert_eq!(
            tags,
            [
                "ab-t0-r0-greedy",
                "ab-t0-r0-learned",
                "ab-t0-r1-greedy",
                "ab-t0-r1-learned",
                "ab-t1-r0"
            ]
        );
        assert_eq!(p[0].seed, p[1].seed);
        assert_eq!(p[2].seed, p[3].seed);
        assert_ne!(p[0].seed, p[2].seed);
        assert_eq!(p[4].seed, 7 + 1000);
        let h = seeded_heading_deg(p[0].seed);
        assert!((-180.0..180.0).contains(&h));
        assert_eq!(h, seeded_heading_deg(p[1].seed));
        assert_ne!(h, seeded_heading_deg(p[2].seed));
    }

    #[test]
    fn headline_counts_only_trials_run_and_splits_by_planner() {
        let mut a = TrialResult::new(0, 0, TrialKind::Stationary, "greedy", "a");
        a.outcome = "reached".into();
        a.success = true;
        a.time_s = 10.0;
        a.primitives = 4;
        let mut b = a.clone();
        b.time_s = 20.0;
        b.primitives = 6;
        b.planner = "learned".into();
        let mut c = a.clone();
        c.success = false;
        c.outcome = "aborted:stall".into();
        let d = TrialResult::new(0, 3, TrialKind::Stationary, "learned", "d");
        let all = [a, b, c, d];
        assert_eq!(headline(&all), (2, 3, Some(15.0), Some(5.0)));
        assert_eq!(report::planners(&all), ["greedy", "learned"]);
        assert_eq!(
            report::headline_of(&all, "greedy"),
            (1, 2, Some(10.0), Some(4.0))
        );
        assert_eq!(
            report::headline_of(&all, "learned"),
            (1, 1, Some(20.0), Some(6.0))
        );
    }

    #[test]
    fn the_report_writes_lower_case_kinds_and_per_planner_plots() {
        let dir = std::env::temp_dir().join(format!("bs-exp-report-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("ab.toml");
        std::fs::write(
            &file,
            "name = \"ab\"\n[[trial]]\nkind = \"stationary\"\ndistance_m = 0.4\nplanners = [\"greedy\", \"learned\"]\n",
        )
        .unwrap();
        let exp = ExperimentFile::load(&file).unwrap();
        let rows: Vec<TrialResult> = ["greedy", "learned"]
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let mut r =
                    TrialResult::new(0, 0, TrialKind::Stationary, p, &format!("ab-t0-r0-{p}"));
                r.outcome = "reached".into();
                r.success = true;
                r.time_s = 30.0 + 10.0 * k as f64;
                r.primitives = 12 + k as u32;
                r.start = [-0.2, 0.0];
                r.goal = Some([0.2, 0.0]);
                r.path = vec![[-0.2, 0.0], [0.0, 0.01 * k as f64], [0.19, 0.0]];
                r
            })
            .collect();
        let out = dir.join("out");
        write_report(&exp, &file, &rows, &out).unwrap();
        let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some(report::CSV_COLUMNS));
        let first: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(first.len(), report::CSV_COLUMNS.split(',').count());
        assert_eq!((first[2], first[3]), ("stationary", "greedy"));
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(md.contains("## Per planner"), "{md}");
        assert!(md.contains("| learned | 1/1 | 40.0 | 13 |"), "{md}");
        let svg = std::fs::read_to_string(out.join("planners.svg")).unwrap();
        assert!(
            svg.contains("success per planner") && svg.contains("learned"),
            "{svg:.300}"
        );
        let traj = std::fs::read_to_string(out.join("trajectories.svg")).unwrap();
        assert!(traj.contains("by planner"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
