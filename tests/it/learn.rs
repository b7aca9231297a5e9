//! The primitive learner's side of the tools (issue 28): every command that runs
//! a primitive library loads it through the daemon's loader and safety
//! validation and refuses it with the same message. (The learner's own tests,
//! a tiny seeded search among them, are unit tests in `src/learn.rs` and
//! `src/learn/space.rs`.)

use std::path::{Path, PathBuf};
use std::process::Command;

use brittlestar::config::{load_checked, Config};

fn path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "brittlestar-it-learn-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// The paper's library with every time scaled by `scale` (`timing_scale` on
/// every primitive).
fn scaled_paper_library(scale: f64) -> String {
    let text =
        std::fs::read_to_string(path("config/primitives.toml")).expect("the paper's library");
    let mut out = String::new();
    for line in text.lines() {
        out.push_str(line);
        out.push('\n');
        if line.starts_with("phi_deg") {
            out.push_str(&format!("timing_scale = {scale}\n"));
        }
    }
    out
}

fn stderr_of(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("RUST_LOG", "error")
        .output()
        .expect("the binary runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The paper's gait with every time scaled by 0.4 breaks the 70 % duty limit:
/// the daemon, `check-config`, `characterize --primitives` and `sim-bench
/// --primitives` all refuse it (exit 2) with the one message the shared loader
/// gives; before, `characterize` measured it.
#[test]
fn a_library_the_daemon_refuses_is_refused_by_every_command_with_the_same_message() {
    let dir = temp_dir("refuse");
    let lib = dir.join("fast.toml");
    std::fs::write(&lib, scaled_paper_library(0.4)).expect("write the library");
    let sim = std::fs::read_to_string(path("config/sim.toml")).expect("config/sim.toml");
    let include = "include = \"primitives.toml\"";
    assert!(sim.contains(include));
    let lab = dir.join("lab.toml");
    std::fs::write(
        &lab,
        sim.replace(
            include,
            &format!("include = {:?}", lib.display().to_string()),
        ),
    )
    .expect("write the config");

    // What the shared loader says, in process.
    let cfg = Config::load(&lab).expect("the config itself is valid");
    let expected = load_checked(&cfg)
        .expect_err("the 0.4-scaled gait breaks a limit")
        .to_string();
    assert!(expected.contains("max_duty_percent"), "{expected}");
    assert!(
        expected.starts_with(&lib.display().to_string()),
        "{expected}"
    );

    let (lab_s, lib_s) = (lab.to_str().unwrap(), lib.to_str().unwrap());
    let runs: [(&str, Vec<&str>); 4] = [
        ("check-config", vec!["check-config", lab_s]),
        (
            "daemon",
            vec!["run", "--config", lab_s, "--listen", "127.0.0.1:0"],
        ),
        (
            "characterize",
            vec![
                "characterize",
                "--config",
                "config/sim.toml",
                "--primitives",
                lib_s,
                "--repeats",
                "1",
                "--source",
                "sim-truth",
            ],
        ),
        (
            "sim-bench",
            vec![
                "sim-bench",
                "--config",
                "config/sim.toml",
                "--primitives",
                lib_s,
                "--episodes",
                "1",
                "--planner",
                "greedy",
            ],
        ),
    ];
    for (what, args) in runs {
        let (code, err) = stderr_of(&args);
        assert_eq!(code, Some(2), "{what}: {err}");
        let line = err
            .lines()
            .find(|l| l.contains("max_duty_percent"))
            .unwrap_or_else(|| panic!("{what} does not name the limit: {err}"));
        // The command's prefix (`brittlestar characterize: `), then the message.
        assert!(
            line.ends_with(&expected),
            "{what}: `{line}` vs `{expected}`"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
