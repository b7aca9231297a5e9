//! The `brittlestar` command line: parse arguments, set up tracing, call the library.
//! Each subcommand's work lives in the library; this file only dispatches.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "brittlestar",
    version,
    about = "PATRICK's daemon, simulator and tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a configuration file (exit 0 when valid, 2 when not).
    CheckConfig {
        /// The configuration file.
        file: std::path::PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::CheckConfig { file }) => {
            match brittlestar::primitives::validate::check_config_file(&file) {
                Ok(summary) => {
                    println!("{summary}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("{e}");
                    ExitCode::from(2)
                }
            }
        }
        None => {
            eprintln!(
                "brittlestar: the daemon (`brittlestar run`) is not built yet; see the open issues"
            );
            ExitCode::from(2)
        }
    }
}
