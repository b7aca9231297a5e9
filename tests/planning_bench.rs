//! `sim-bench` end to end on a few episodes: the same episodes for every planner,
//! the JSON shape of the issue, and planners that reach their goals.

use std::path::Path;

use brittlestar::config::Config;
use brittlestar::planner::PlannerKind;
use brittlestar::primitives::validate::load_checked;
use brittlestar::sim_bench::{episodes, run, BenchOptions};

#[test]
fn episodes_are_seeded_and_inside_the_tank() {
    let cfg = Config::load(Path::new("config/sim.toml")).unwrap();
    let opts = BenchOptions {
        episodes: 50,
        ..BenchOptions::default()
    };
    let a = episodes(&cfg, &opts).unwrap();
    let b = episodes(&cfg, &opts).unwrap();
    assert_eq!(a, b);
    let floor = cfg.tank.floor();
    for e in &a {
        let d = e.start.position.distance(e.goal);
        assert!((0.30..=0.60).contains(&d), "{d}");
        assert!(floor.contains_with_margin(e.goal, cfg.planner.tank_margin_m));
        assert!(floor.contains_with_margin(e.start.position, cfg.planner.tank_margin_m));
    }
    let other = episodes(&cfg, &BenchOptions { seed: 2, ..opts }).unwrap();
    assert_ne!(a, other);
}

#[test]
fn a_short_bench_prints_the_issue_json() {
    let cfg = Config::load(Path::new("config/sim.toml")).unwrap();
    let lib = load_checked(&cfg).unwrap();
    let opts = BenchOptions {
        episodes: 2,
        planners: vec![
            PlannerKind::Greedy,
            PlannerKind::Learned,
            PlannerKind::Oracle,
        ],
        oracle_repeats: 1,
        ..BenchOptions::default()
    };
    let report = run(&cfg, &lib, &opts).unwrap();
    let json: serde_json::Value = serde_json::to_value(&report).unwrap();
    assert_eq!(json["episodes"], 2);
    for p in ["greedy", "learned", "oracle"] {
        let s = &json["planners"][p];
        for k in [
            "success_rate",
            "median_primitives",
            "p90_primitives",
            "median_time_s",
            "path_efficiency",
        ] {
            assert!(s[k].is_number(), "{p}.{k} missing: {s}");
        }
        assert_eq!(
            s["safety_clips"], 0,
            "{p}: the host supervisor clipped a step"
        );
        assert_eq!(s["robot_refusals"], 0, "{p}: the robot refused a step");
    }
    assert!(json["ratios"]["learned_over_greedy"].is_number());
    assert!(json["ratios"]["learned_over_oracle"].is_number());
    // Every planner ran the same episodes.
    for r in report.results.values() {
        assert_eq!(r.iter().map(|e| e.episode).collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(r[0].straight_m, report.results["greedy"][0].straight_m);
    }
    assert_eq!(report.planners["greedy"].success_rate, 1.0);
}
