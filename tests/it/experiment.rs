//! `brittlestar experiment`'s runner against the real daemon on the simulator
//! over loopback HTTP: a floating-goal trial run once per planner from the same
//! seeded start (`POST /sim/reset`, `PUT /planner`), and the report it writes.
//! Short trials (6 s each) so the test stays light.

use std::time::Duration;

use brittlestar::experiment::{self, Client, ExperimentFile, Operator, TrialKind};

use crate::daemon_common::{temp_dir, test_config, wait_for};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_floating_goal_ab_starts_each_planner_at_the_same_seeded_start() {
    let dir = temp_dir("experiment-ab");
    let cfg = test_config(&dir.join("recordings"));
    let margin = cfg.planner.tank_margin_m;
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    wait_for(addr, Duration::from_secs(30), "link, camera, pose", |s| {
        s["link"]["state"] == "up" && s["calibration"]["state"] == "ok" && !s["pose"].is_null()
    })
    .await;
    let file = dir.join("ab.toml");
    std::fs::write(
        &file,
        r#"name = "itab"
seed = 4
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
    let client = Client::from_addr(addr);
    let rows = experiment::run(
        &exp,
        &client,
        margin,
        &mut Operator::new(false),
        std::future::pending(),
    )
    .await;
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
    let planner = client.call("GET", "/planner", None).await.unwrap().1;
    assert_eq!(planner["kind"], "learned", "the last trial's planner");
    let out = dir.join("out");
    experiment::write_report(&exp, &file, &rows, &out).unwrap();
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(
        csv.lines().nth(1).unwrap().contains(",floating,greedy,"),
        "{csv}"
    );
    assert!(out.join("planners.svg").exists());
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
    let _ = std::fs::remove_dir_all(&dir);
}
