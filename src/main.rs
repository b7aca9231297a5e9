//! The `brittlestar` command line: parse arguments, set up tracing, call the library.
//! Each subcommand's work lives in the library; this file only dispatches.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "brittlestar",
    version,
    about = "PATRICK's daemon, simulator and tools",
    after_help = "Environment:\n  RUST_LOG   log filter for stderr (default `info`; e.g. `brittlestar=debug`, `warn`)\n  NO_COLOR   set (non-empty) to never colour the logs; they are coloured only when\n             stderr is a terminal\n\nLong tools (sim-bench, characterize, experiment) draw a progress bar on a terminal\nand print a line with the count and an ETA about every 5 % off one."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the daemon (the default without a subcommand).
    Run(RunArgs),
    /// The rigs heard over Zenoh (pose, state, link), or `--goal RIG X Y` to one
    /// (docs/zenoh.md).
    Fleet(brittlestar::fleet::FleetArgs),
    /// Validate a configuration file (exit 0 when valid, 2 when not).
    CheckConfig {
        /// The configuration file.
        file: std::path::PathBuf,
    },
    /// Plot a recorded run (trajectory, distance to goal, displacement per primitive).
    Report {
        /// The run directory (or its trajectory CSV) written by the recorder.
        run: std::path::PathBuf,
        /// Output directory (default: RUN/report).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
        /// The daemon's config, for the tank outline when the recording lacks it.
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// A second recording to overlay on the trajectory and distance plots and to
        /// set beside RUN in the summary.
        #[arg(long)]
        compare: Option<std::path::PathBuf>,
    },
    /// Re-run tracker, calibration and pose on a recording's raw frames and compare
    /// with what was recorded (per-frame differences and a summary).
    Replay(brittlestar::replay::ReplayArgs),
    /// Track markers, calibrate and estimate poses on an image, image directory or video.
    Track(brittlestar::track::TrackArgs),
    /// Camera intrinsics and lens distortion from chessboard views (images, a video
    /// or a live camera); prints the [vision.intrinsics] TOML.
    CalibrateCamera(brittlestar::calibrate_camera::CalibrateCameraArgs),
    /// Propose a colour class's HSV thresholds from a box around a marker on a
    /// snapshot; prints the [[vision.classes]] TOML.
    TuneColors(brittlestar::tune_colors::TuneColorsArgs),
    /// Compare planners over seeded episodes in the headless simulator.
    SimBench {
        /// The configuration file.
        #[arg(long, default_value = "config/sim.toml")]
        config: std::path::PathBuf,
        /// Episodes per planner.
        #[arg(long, default_value_t = 200)]
        episodes: usize,
        /// Seed of the episodes (start, goal, limb strengths, camera noise).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Comma-separated planners: greedy, learned, oracle.
        #[arg(long, default_value = "greedy,learned,oracle", value_delimiter = ',')]
        planner: Vec<brittlestar::planner::PlannerKind>,
        /// Start every learned episode from the nominal prior (no carry-over).
        #[arg(long)]
        learned_fresh: bool,
        /// Load the learned estimate from this file if it exists; save it after.
        #[arg(long)]
        learned_state: Option<std::path::PathBuf>,
        /// Which robots: healthy, weak-limb (one limb at 30 %), dead-sma (one
        /// spring dead) or mixed (one of the three per episode).
        #[arg(long, value_enum, default_value_t = brittlestar::sim_bench::Scenario::Healthy)]
        scenario: brittlestar::sim_bench::Scenario,
        /// The distance (m) every robot must cover to reach its goal state (the
        /// goal this plus planner.tolerance_m from the start) instead of goals
        /// 0.30-0.60 m away; 0.40 is the paper's stationary-goal run (the robot
        /// "moves roughly 40 cm over the course of 50 seconds").
        #[arg(long)]
        distance_m: Option<f64>,
        /// The primitive library to run instead of the config's `[primitives]
        /// include` (checked against the config's `[safety]` limits as the
        /// daemon checks it; refused with the same message).
        #[arg(long)]
        primitives: Option<std::path::PathBuf>,
        /// Every episode on one robot: this seed's build, its fault drawn from
        /// it under `--scenario`, each episode with noise of its own (the robot
        /// `learn-primitives --robot-seed` learns on).
        #[arg(long)]
        robot_seed: Option<u64>,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Run the simulated robot, tank and camera as a process of their own: the robot
    /// behind a pty, the camera as frames on a Unix socket. Prints JSON lines
    /// (`ready`, then the robot's own state whenever it changes).
    Sim {
        /// The configuration file (its [sim], [tank] and [camera] sections).
        #[arg(long, default_value = "config/sim.toml")]
        config: std::path::PathBuf,
        /// Create this symlink to the robot's pty (use it as the daemon's [link] port).
        #[arg(long)]
        link: Option<std::path::PathBuf>,
        /// Serve camera frames on this Unix socket (the daemon's
        /// [vision.capture] source = { kind = "frame_stream", path = "..." }).
        #[arg(long)]
        frames: Option<std::path::PathBuf>,
    },
    /// Run each primitive N times on the headless simulator, back to back by default
    /// (`--mode sustained`, the paper's procedure) or rested between runs (`--mode
    /// rested`), and report displacement, direction error, rotation and duration
    /// (the paper's Fig. 4B).
    Characterize(brittlestar::characterize::CharacterizeArgs),
    /// Search for a faster gait in the simulator (CMA-ES against random search at
    /// the same budget over config/gait-space.toml); every candidate is validated
    /// as the daemon validates a library (see docs/learning.md).
    LearnPrimitives(Box<brittlestar::learn::LearnArgs>),
    /// Fit the simulator's robot to recordings (its limb strengths, sweep gain,
    /// cooling, friction, drift and noise), with intervals; writes a [sim.robot]
    /// overlay (see docs/fit-sim.md). `--simulate experiments/identify.toml`
    /// records the identification plan on the simulated robot instead.
    FitSim(brittlestar::fit::FitArgs),
    /// Run a scripted series of trials (experiments/*.toml) against a daemon over
    /// HTTP (--url) or a simulator daemon started here; writes results.csv and
    /// summary.md to experiments/<name>/ (see docs/experiments.md).
    Experiment(brittlestar::experiment::ExperimentArgs),
    /// A long mixed-fault run of the daemon on the simulator (both as processes of
    /// their own), checked against the simulated robot's own record; exit 1 on any
    /// violation (see docs/soak.md).
    Soak(brittlestar::soak::SoakArgs),
}

#[derive(clap::Args, Debug, Default)]
struct RunArgs {
    /// The configuration file.
    #[arg(long, default_value = "config/sim.toml")]
    config: Option<std::path::PathBuf>,
    /// Address of the HTTP API (off loopback it needs a bearer token).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: Option<std::net::SocketAddr>,
}

/// Logs on stderr, filtered by `RUST_LOG` (default `info`), coloured only when
/// stderr is a terminal and `NO_COLOR` is not set (`progress::colour_stderr`).
fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Under systemd the journal adds timestamps and does not render colours.
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_ansi(false)
            .without_time()
            .with_writer(std::io::stderr)
            .init();
    } else {
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_ansi(brittlestar::progress::colour_stderr())
            .with_writer(std::io::stderr)
            .init();
    }
}

/// `brittlestar fleet`: joins as an observer with the config's `[zenoh]` (or a
/// default peer) plus the command line's endpoints.
fn fleet(args: &brittlestar::fleet::FleetArgs) -> ExitCode {
    let base = match &args.config {
        Some(file) => match brittlestar::config::Config::load(file) {
            Ok(c) => c.zenoh,
            Err(e) => {
                eprintln!("brittlestar fleet: {e}");
                return ExitCode::from(2);
            }
        },
        None => brittlestar::zenoh::ZenohConfig::default(),
    };
    let cfg = match base.for_observer(&args.connect, &args.listen, args.no_scouting) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("brittlestar fleet: {e}");
            return ExitCode::from(2);
        }
    };
    let rt = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("brittlestar fleet: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = rt.block_on(async move {
        let cancel = tokio_util::sync::CancellationToken::new();
        let (handle, task) = brittlestar::zenoh::observe(&cfg, cancel.clone()).await?;
        let code = brittlestar::fleet::run(args, handle).await;
        cancel.cancel();
        let _ = task.await;
        code
    });
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("brittlestar fleet: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_daemon(args: RunArgs) -> ExitCode {
    let file = args
        .config
        .unwrap_or_else(|| std::path::PathBuf::from("config/sim.toml"));
    let listen = args
        .listen
        .unwrap_or_else(|| std::net::SocketAddr::from(([127, 0, 0, 1], 8080)));
    // A bad config stops here, before anything is opened or actuated.
    let config = match brittlestar::config::Config::load(&file) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("brittlestar: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = brittlestar::config::load_checked(&config) {
        eprintln!("brittlestar: {e}");
        return ExitCode::from(2);
    }
    let rt = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("brittlestar: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = rt.block_on(async move {
        let daemon = brittlestar::daemon::start(config, listen).await?;
        let addr = daemon.addr();
        println!("brittlestar listening on http://{addr}");
        println!(
            "  set a goal: curl -X PUT http://{addr}/goal -H 'content-type: application/json' -d '{{\"x_m\":0.15,\"y_m\":0.05}}'"
        );
        println!("  watch it:   curl http://{addr}/status");
        Ok::<_, anyhow::Error>(daemon.wait(shutdown_signal()).await)
    });
    rt.shutdown_timeout(std::time::Duration::from_millis(200));
    match result {
        Ok(brittlestar::daemon::Outcome::Clean) => ExitCode::SUCCESS,
        Ok(brittlestar::daemon::Outcome::Failed(why)) => {
            eprintln!("brittlestar: stopped after a failure: {why}");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("brittlestar: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn experiment(args: brittlestar::experiment::ExperimentArgs) -> ExitCode {
    let rt = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("brittlestar: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let r = rt.block_on(brittlestar::experiment::main(args, shutdown_signal()));
    rt.shutdown_timeout(std::time::Duration::from_millis(200));
    match r {
        // 1 when a trial ended in an error (the report is written and says which).
        Ok(rows) => ExitCode::from(brittlestar::experiment::exit_code(&rows)),
        Err(e) => {
            eprintln!("brittlestar experiment: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `brittlestar soak`: 0 clean, 1 on a violation, 2 when it could not run.
fn soak(args: &brittlestar::soak::SoakArgs) -> ExitCode {
    match brittlestar::soak::run(args) {
        Ok(r) => {
            if args.json {
                println!("{}", serde_json::to_string(&r).unwrap_or_default());
            } else {
                print!("{}", brittlestar::soak::render(&r));
            }
            if r.violations.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("brittlestar soak: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// SIGTERM or SIGINT.
async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = term.recv() => {}
                _ = tokio::signal::ctrl_c() => {}
            }
        }
        Err(_) => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

fn main() -> ExitCode {
    init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Run(args)) => run_daemon(args),
        Some(Command::Experiment(args)) => experiment(args),
        Some(Command::Fleet(args)) => fleet(&args),
        Some(Command::Soak(args)) => soak(&args),
        Some(Command::CheckConfig { file }) => match brittlestar::config::check_file(&file) {
            Ok(summary) => {
                println!("{summary}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(2)
            }
        },
        Some(Command::Report {
            run,
            out,
            config,
            compare,
        }) => report(&run, compare.as_deref(), out.as_deref(), config.as_deref()),
        Some(Command::Replay(args)) => match brittlestar::replay::run(&args) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar replay: {e}");
                ExitCode::from(2)
            }
        },
        Some(Command::Track(args)) => match brittlestar::track::run(&args) {
            Ok(0) => ExitCode::SUCCESS,
            Ok(_) => ExitCode::from(1),
            Err(e) => {
                eprintln!("brittlestar track: {e:#}");
                ExitCode::from(2)
            }
        },
        Some(Command::CalibrateCamera(args)) => match brittlestar::calibrate_camera::cli(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar calibrate-camera: {e:#}");
                ExitCode::from(2)
            }
        },
        Some(Command::TuneColors(args)) => match brittlestar::tune_colors::cli(&args) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar tune-colors: {e:#}");
                ExitCode::from(2)
            }
        },
        Some(Command::FitSim(args)) => match brittlestar::fit::cli(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar fit-sim: {e:#}");
                ExitCode::from(2)
            }
        },
        Some(Command::Characterize(args)) => match brittlestar::characterize::cli(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar characterize: {e:#}");
                ExitCode::from(2)
            }
        },
        Some(Command::LearnPrimitives(args)) => match brittlestar::learn::cli(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar learn-primitives: {e:#}");
                ExitCode::from(2)
            }
        },
        Some(Command::SimBench {
            config,
            episodes,
            seed,
            planner,
            learned_fresh,
            learned_state,
            scenario,
            distance_m,
            primitives,
            robot_seed,
            json,
        }) => {
            let opts = brittlestar::sim_bench::BenchOptions {
                episodes,
                seed,
                planners: planner,
                learned_fresh,
                learned_state,
                scenario,
                travel_m: distance_m,
                robot_seed,
                ..Default::default()
            };
            match sim_bench(&config, primitives.as_deref(), &opts, json) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("brittlestar sim-bench: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Some(Command::Sim {
            config,
            link,
            frames,
        }) => match sim_process(&config, link, frames) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("brittlestar sim: {e:#}");
                ExitCode::from(2)
            }
        },
        None => run_daemon(RunArgs::default()),
    }
}

/// `brittlestar report`: exit 0 with the written files listed, 2 with the reason.
fn report(
    run: &std::path::Path,
    compare: Option<&std::path::Path>,
    out: Option<&std::path::Path>,
    config: Option<&std::path::Path>,
) -> ExitCode {
    let tank = match config.map(brittlestar::config::Config::load).transpose() {
        Ok(c) => c.map(|c| c.tank.floor()),
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    match brittlestar::report::report_compare(run, compare, out, tank) {
        Ok(written) => {
            for f in &written.files {
                println!("{}", f.display());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("brittlestar report: {e}");
            ExitCode::from(2)
        }
    }
}

/// `brittlestar sim`: until SIGTERM or SIGINT.
fn sim_process(
    config: &std::path::Path,
    link: Option<std::path::PathBuf>,
    frames: Option<std::path::PathBuf>,
) -> anyhow::Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let cfg = brittlestar::config::Config::load(config)?;
    let opts = brittlestar::sim::standalone::StandaloneOptions { link, frames };
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let sim = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("sim".into())
            .spawn(move || {
                brittlestar::sim::standalone::run(&cfg, &opts, stop, std::io::stdout())
            })?
    };
    rt.block_on(async {
        tokio::select! {
            () = shutdown_signal() => {}
            // The simulator failed to start: stop waiting for a signal.
            () = async {
                while !sim.is_finished() {
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            } => {}
        }
    });
    stop.store(true, Ordering::SeqCst);
    match sim.join() {
        Ok(r) => Ok(r?),
        Err(_) => anyhow::bail!("the simulator thread panicked"),
    }
}

fn sim_bench(
    config: &std::path::Path,
    primitives: Option<&std::path::Path>,
    opts: &brittlestar::sim_bench::BenchOptions,
    json: bool,
) -> anyhow::Result<()> {
    let mut cfg = brittlestar::config::Config::load(config)?;
    if let Some(file) = primitives {
        cfg.use_primitives(file);
    }
    let lib = brittlestar::config::load_checked(&cfg)?;
    let report = brittlestar::sim_bench::run(&cfg, &lib, opts)?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", brittlestar::sim_bench::render_table(&report));
    }
    Ok(())
}
