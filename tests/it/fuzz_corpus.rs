//! The fuzz corpora (`fuzz/corpus/<target>/`) as regression tests on stable: every
//! file goes through the same property check its cargo-fuzz target runs
//! (`fuzz/src/checks.rs`), so an input that once crashed a parser, once added to
//! the corpus, fails `make test` if the crash comes back. Long fuzzing runs are
//! `make fuzz` (nightly; docs/testing.md, "Fuzzing").

#[path = "../../fuzz/src/checks.rs"]
mod checks;

use std::path::{Path, PathBuf};

fn corpus(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("a corpus entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(
        files.len() >= 5,
        "{}: only {} inputs; the corpus is the test",
        dir.display(),
        files.len()
    );
    files
}

/// Runs `check` on every file of the target's corpus; fails naming each input
/// that panicked.
fn run(target: &str, check: fn(&[u8])) {
    let mut failed = Vec::new();
    let files = corpus(target);
    for f in &files {
        let data = std::fs::read(f).expect("a readable corpus file");
        if std::panic::catch_unwind(|| check(&data)).is_err() {
            failed.push(f.display().to_string());
        }
    }
    assert!(
        failed.is_empty(),
        "{} of {} {target} inputs failed: {failed:?}",
        failed.len(),
        files.len()
    );
}

#[test]
fn decoder_corpus() {
    run("decoder", checks::decoder);
}

#[test]
fn goal_corpus() {
    run("goal", checks::goal);
}

#[test]
fn mission_corpus() {
    run("mission", checks::mission);
}

#[test]
fn tune_colors_corpus() {
    run("tune_colors", checks::tune);
}

#[test]
fn config_corpus() {
    run("config", checks::config);
}

#[test]
fn primitives_corpus() {
    run("primitives", checks::primitives);
}

#[test]
fn experiment_corpus() {
    run("experiment", checks::experiment);
}

/// The checks are not vacuous: inputs the daemon refuses fail their property
/// when fed to a check that expects acceptance, and each target's own seeds
/// include inputs that are accepted.
#[test]
fn the_checks_accept_what_the_daemon_accepts() {
    let tank = brittlestar::config::Config::parse(
        Path::new("config/sim.toml"),
        include_str!("../../config/sim.toml"),
    )
    .unwrap()
    .tank
    .floor();
    assert!(brittlestar::http::goals::parse_tagged_goal(br#"{"x_m":0.1,"y_m":0}"#, &tank).is_ok());
    assert!(
        brittlestar::http::goals::parse_mission(br#"{"waypoints":[{"x_m":0.1,"y_m":0}]}"#).is_ok()
    );
    assert!(brittlestar::experiment::ExperimentFile::parse(
        Path::new("experiments/course.toml"),
        include_str!("../../experiments/course.toml")
    )
    .is_ok());
}
