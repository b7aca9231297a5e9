//! `brittlestar experiment`'s runner against the real daemon on the simulator
//! over loopback HTTP: a floating-goal trial run once per planner from the same
//! seeded start (`POST /sim/reset`, `PUT /planner`) on the in-process simulator
//! daemon the command starts (every recording kept whatever `keep_runs` says,
//! the learned estimate from the stated fresh start), and the report it writes.
//! Short trials (6 s each) so the test stays light. The binary: `--validate`
//! checks a file without running it, and an unreachable `--url` is an error
//! with no report.

use brittlestar::experiment::{self, ExperimentFile, Operator, TrialKind};

use crate::daemon_common::{temp_dir, test_config};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_floating_goal_ab_starts_each_planner_at_the_same_seeded_start() {
    let dir = temp_dir("experiment-ab");
    let mut cfg = test_config(&dir.join("recordings"));
    // Rotation that would keep one run: the experiment's own folder keeps both.
    cfg.recorder.keep_runs = 1;
    let file = dir.join("ab.toml");
    std::fs::write(
        &file,
        r#"name = "itab"
seed = 4
learned_state = "fresh"
[[trial]]
kind = "floating"
start_m = [-0.15, 0.05]
goal_path = { kind = "fixed", x_m = -0.05, y_m = 0.05 }
duration_s = 6
tolerance_m = 0.2
planners = ["greedy", "learned"]
"#,
    )
    .unwrap();
    let exp = ExperimentFile::load(&file).unwrap();
    let out = dir.join("out");
    // A stale estimate from an earlier run in the same folder: `fresh` drops it.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join(experiment::LEARNED_STATE_FILE), "not an estimate").unwrap();
    let cfg = experiment::sim_daemon_config(cfg, &exp, &file, &out).unwrap();
    let rows = experiment::run_sim(&exp, cfg, &mut Operator::new(false), std::future::pending())
        .await
        .unwrap();
    assert_eq!(rows.len(), 2, "{rows:?}");
    for (r, planner) in rows.iter().zip(["greedy", "learned"]) {
        assert_eq!(r.kind, TrialKind::Floating);
        assert_eq!(r.planner, planner);
        assert_eq!(r.tag, format!("itab-t0-r0-{planner}"));
        assert!(
            r.outcome == "reached" || r.outcome == "missed",
            "{}: {}",
            r.tag,
            r.outcome
        );
        assert_eq!(r.seed, Some(4));
        // Both started where the reset put the robot, at the seeded heading.
        assert!(
            (r.start[0] + 0.15).hypot(r.start[1] - 0.05) < 0.02,
            "{}: start {:?}",
            r.tag,
            r.start
        );
        assert_eq!(
            r.start_theta_deg,
            Some(experiment::seeded_heading_deg(4)),
            "{}",
            r.tag
        );
        let mean = r.mean_error_m.expect("distances to the ball were sampled");
        assert!(mean > 0.0 && mean < 0.2, "{}: mean error {mean}", r.tag);
        assert_eq!(r.goal, Some([-0.05, 0.05]));
    }
    for (r, planner) in rows.iter().zip(["greedy", "learned"]) {
        assert_eq!(r.learned_state, "fresh", "{}", r.tag);
        // Recorded as docs/experiments.md names them, none rotated away.
        let rec = out.join("recordings");
        let names: Vec<String> = std::fs::read_dir(&rec)
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .collect();
        assert!(
            names
                .iter()
                .any(|n| n.starts_with("run-")
                    && n.ends_with(&format!("-follow-itab-t0-r0-{planner}"))),
            "{planner}: {names:?}"
        );
        assert_eq!(names.len(), 2, "{names:?}");
    }
    let saved = std::fs::read_to_string(out.join(experiment::LEARNED_STATE_FILE))
        .expect("the learned trial saved its estimate in the output folder");
    let _: serde_json::Value = serde_json::from_str(&saved).unwrap();
    experiment::write_report(&exp, &file, &rows, &out).unwrap();
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(
        csv.lines().nth(1).unwrap().contains(",floating,greedy,"),
        "{csv}"
    );
    assert!(csv.lines().nth(1).unwrap().ends_with(",fresh"), "{csv}");
    assert!(out.join("planners.svg").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_brittlestar")
}

#[test]
fn validate_checks_a_file_without_running_it() {
    let out = std::process::Command::new(bin())
        .args([
            "experiment",
            "--validate",
            "experiments/fig5-stationary.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("fig5-stationary.toml: ok (trials 1, runs 10, learned_state fresh)"),
        "{said}"
    );
    let dir = temp_dir("experiment-validate");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "name = \"b\"\n[[trial]]\nkind = \"stationary\"\n").unwrap();
    let out = std::process::Command::new(bin())
        .args(["experiment", "--validate"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("distance_m"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unreachable_url_exits_non_zero_without_a_report() {
    let dir = temp_dir("experiment-unreachable");
    let out_dir = dir.join("out");
    // Port 1 on loopback: nothing listens, the connection is refused at once.
    let out = std::process::Command::new(bin())
        .args([
            "experiment",
            "experiments/fig5-stationary.toml",
            "--url",
            "http://127.0.0.1:1",
            "--learned-state",
            "daemon",
            "--out",
        ])
        .arg(&out_dir)
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cannot reach the daemon at http://127.0.0.1:1"),
        "{err}"
    );
    assert!(
        !out_dir.join("results.csv").exists(),
        "no report as if it ran"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
