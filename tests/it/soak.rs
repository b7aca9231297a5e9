//! `brittlestar soak`, shortened: the real daemon on the simulator (both as
//! processes of their own) through every kind of fault once, judged on the
//! simulated robot's own record. The hour-long run is the same command with
//! `--minutes 60` (docs/soak.md).

use std::process::Command;

#[test]
fn a_short_soak_meets_every_fault_and_finds_no_violation() {
    let out = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .args(["soak", "--minutes", "0.9", "--json", "--seed", "3"])
        .output()
        .expect("brittlestar soak runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let r: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("no JSON report ({e}): {stdout}\n{stderr}"));
    assert_eq!(
        out.status.code(),
        Some(0),
        "violations: {}\n{stderr}",
        r["violations"]
    );
    assert_eq!(r["violations"], serde_json::json!([]), "{r}");
    // Each fault kind happened and was judged on the robot's record.
    for kind in ["e_stop", "link_cut", "camera_loss", "pose_loss"] {
        assert!(
            r["record"][kind]["count"].as_u64().unwrap_or(0) >= 1,
            "no {kind} in {r}"
        );
    }
    assert!(
        r["record"]["on_intervals"].as_u64().unwrap_or(0) > 0,
        "the robot never moved: {r}"
    );
    assert!(
        r["record"]["watchdog_lapses"].as_u64().unwrap_or(0) >= 1,
        "{r}"
    );
    assert!(r["goals_set"].as_u64().unwrap_or(0) >= 1, "{r}");
    assert_eq!(r["goals_set"], r["goals_with_result"], "{r}");
    assert!(r["rss_mib"]["samples"].as_u64().unwrap_or(0) >= 2, "{r}");
}
