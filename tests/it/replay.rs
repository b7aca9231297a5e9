//! `brittlestar replay` on a recording the daemon made on the simulator (raw PNG
//! frames): with the recording's own config every detected pose comes out the
//! same, bit for bit (compared with `==`); with another config (the robot's dots assumed on the
//! floor) the poses move and each differing frame is printed; `--out` writes a run
//! `report --compare` overlays on the original.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::daemon_common::{http, temp_dir, test_config, wait_for};
use serde_json::Value;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_brittlestar")
}

/// The last stdout line of `replay` (its JSON summary) and the whole stdout.
fn replay(args: &[&std::ffi::OsStr]) -> (Value, String) {
    let out = Command::new(bin())
        .arg("replay")
        .args(args)
        .output()
        .expect("the binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "replay failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    let last = stdout.lines().last().unwrap_or_default();
    let v: Value = serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    (v, stdout)
}

async fn record_a_run(root: &Path) -> PathBuf {
    let rec = root.join("recordings");
    let mut cfg = test_config(&rec);
    cfg.recorder.frame_rate_hz = 10.0;
    // Lossless frames: the replay sees the daemon's very pixels.
    cfg.recorder.image_format = brittlestar::recorder::ImageFormat::Png;
    cfg.recorder.flush_interval_ms = 200;
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .expect("daemon starts");
    let addr = daemon.addr();
    wait_for(addr, Duration::from_secs(30), "link and pose", |s| {
        s["link"]["state"] == "up" && !s["pose"].is_null()
    })
    .await;
    let r = http(
        addr,
        "PUT",
        "/goal",
        Some(br#"{"x_m":0.15,"y_m":0.05}"#),
        "",
    )
    .await;
    assert!(r.status < 300, "goal refused: {}", r.status);
    wait_for(addr, Duration::from_secs(60), "two primitives", |s| {
        s["primitives_run"].as_u64().unwrap_or(0) >= 2
    })
    .await;
    daemon.wait(async {}).await;
    let runs: Vec<PathBuf> = std::fs::read_dir(&rec)
        .expect("recordings")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    runs[0].clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_is_exact_with_its_own_config_and_reports_changes_with_another() {
    let root = temp_dir("replay");
    let run = record_a_run(&root).await;

    // 1. Its own (recorded) config: same code, same pixels, same poses.
    let (same, same_out) = replay(&[run.as_os_str()]);
    eprintln!("replay with the recorded config: {same}");
    let frames = same["frames"].as_u64().unwrap();
    let compared = same["poses_compared"].as_u64().unwrap();
    assert!(frames >= 10, "{same}");
    assert!(compared >= frames / 2, "most frames see the robot: {same}");
    assert_eq!(same["detections_lost"], 0, "{same}");
    assert_eq!(same["detections_gained"], 0, "{same}");
    assert_eq!(same["blob_count_changed"], 0, "{same}");
    // Bit-for-bit on every frame: the tracker's blob order does not depend on
    // where its search started (frames before the recording), so calibration and
    // pose see the same numbers in the same order.
    eprintln!(
        "replay with the recorded config: {frames} frames, {compared} poses compared, {} identical",
        same["poses_identical"]
    );
    assert_eq!(same["poses_identical"], same["poses_compared"], "{same}");
    assert_eq!(same["max_pose_change_mm"].as_f64(), Some(0.0), "{same}");
    assert_eq!(same["max_theta_change_deg"].as_f64(), Some(0.0), "{same}");
    // No frame differs at all (predicted poses and blob counts included).
    assert!(
        !same_out.lines().any(|l| l.starts_with("frame ")),
        "frames differ:\n{same_out}"
    );

    // 1b. A torn tail (the run killed mid-write: its file cut at 60 %): the frames
    // before the cut replay exactly as before, and the summary says the file ended
    // early. The file is streamed, so the cut is found where it is, not up front.
    let bytes = std::fs::read(run.join("run.mcap")).unwrap();
    let torn = root.join("torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let (cut, _) = replay(&[torn.as_os_str()]);
    eprintln!("replay of the torn file: {cut}");
    let cut_frames = cut["frames"].as_u64().unwrap();
    assert!(cut_frames >= 1 && cut_frames < frames, "{cut}");
    assert!(cut["truncated"].is_string(), "{cut}");
    assert!(same.get("truncated").is_none(), "{same}");
    assert_eq!(cut["poses_identical"], cut["poses_compared"], "{cut}");
    assert_eq!(cut["max_pose_change_mm"].as_f64(), Some(0.0), "{cut}");

    // 2. Another config: the dots assumed on the floor (no height correction).
    let text = std::fs::read_to_string("config/sim.toml").unwrap();
    let here = std::env::current_dir().unwrap();
    let other = text
        .replacen("dot_height_m = 0.02", "dot_height_m = 0.0", 1)
        .replacen(
            "include = \"primitives.toml\"",
            &format!(
                "include = \"{}\"",
                here.join("config/primitives.toml").display()
            ),
            1,
        );
    assert_ne!(other, text);
    let other_path = root.join("other.toml");
    std::fs::write(&other_path, other).unwrap();
    let out_run = root.join("replayed");
    let (diff, stdout) = replay(&[
        run.as_os_str(),
        "--config".as_ref(),
        other_path.as_os_str(),
        "--out".as_ref(),
        out_run.as_os_str(),
    ]);
    eprintln!("replay with another config: {diff}");
    assert!(diff["poses_compared"].as_u64().unwrap() >= 1, "{diff}");
    assert!(diff["poses_identical"].as_u64().unwrap() < diff["poses_compared"].as_u64().unwrap());
    let mm = diff["max_pose_change_mm"].as_f64().unwrap();
    assert!(
        mm > 0.05 && mm < 50.0,
        "the height correction moves poses by mm: {diff}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("frame ") && l.contains("change")),
        "per-frame differences printed:\n{stdout}"
    );

    // 3. The replayed run reads, and `report --compare` overlays the two.
    let res = Command::new(bin())
        .arg("report")
        .arg(&run)
        .arg("--compare")
        .arg(&out_run)
        .arg("--out")
        .arg(root.join("report"))
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "report --compare: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(root.join("report/trajectory.png").is_file());
}
