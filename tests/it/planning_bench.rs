//! `sim-bench` end to end on a few episodes: the same episodes for every planner,
//! the JSON shape of the issue, and planners that reach their goals.

use std::path::Path;

use brittlestar::config::load_checked;
use brittlestar::config::Config;
use brittlestar::planner::PlannerKind;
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

/// `--robot-seed`: every episode on the one robot (its build and its fault
/// from that seed), each with noise of its own; the starts and goals are those
/// of the same `--seed` without it.
#[test]
fn a_robot_seed_puts_every_episode_on_that_robot() {
    use brittlestar::sim_bench::Scenario;
    let cfg = Config::load(Path::new("config/sim.toml")).unwrap();
    let opts = BenchOptions {
        episodes: 20,
        scenario: Scenario::WeakLimb,
        ..BenchOptions::default()
    };
    let drawn = episodes(&cfg, &opts).unwrap();
    let one = episodes(
        &cfg,
        &BenchOptions {
            robot_seed: Some(7),
            ..opts.clone()
        },
    )
    .unwrap();
    let mut noises: Vec<u64> = one.iter().filter_map(|e| e.noise_seed).collect();
    assert_eq!(noises.len(), one.len(), "every episode has its own noise");
    noises.sort_unstable();
    noises.dedup();
    assert_eq!(noises.len(), one.len());
    for (a, b) in drawn.iter().zip(&one) {
        assert_eq!(b.sim_seed, 7);
        assert_eq!(b.fault, one[0].fault, "the one robot's fault");
        assert_eq!((a.start, a.goal), (b.start, b.goal));
        assert_eq!(a.noise_seed, None);
    }
}

/// A fixed goal distance puts every goal exactly that far from its start, inside
/// the tank; `--distance-m 0.40` (the paper's stationary-goal run) adds the
/// tolerance; a distance that is no distance is refused.
#[test]
fn a_fixed_goal_distance_puts_every_goal_there() {
    let cfg = Config::load(Path::new("config/sim.toml")).unwrap();
    let opts = BenchOptions {
        episodes: 40,
        goal_min_m: 0.40,
        goal_max_m: 0.40,
        ..BenchOptions::default()
    };
    let floor = cfg.tank.floor();
    for e in episodes(&cfg, &opts).unwrap() {
        let d = e.start.position.distance(e.goal);
        assert!((d - 0.40).abs() < 1e-9, "{d}");
        assert!(floor.contains_with_margin(e.goal, cfg.planner.tank_margin_m));
    }
    // `--distance-m 0.40` counts what the robot covers, as the paper's caption
    // does: the goal is that plus the tolerance away.
    let travel = BenchOptions {
        travel_m: Some(0.40),
        ..opts.clone()
    };
    for e in episodes(&cfg, &travel).unwrap() {
        let d = e.start.position.distance(e.goal);
        assert!((d - 0.40 - cfg.planner.tolerance_m).abs() < 1e-9, "{d}");
    }
    for t in [0.0, -0.4, f64::NAN] {
        let bad = BenchOptions {
            travel_m: Some(t),
            ..opts.clone()
        };
        assert!(episodes(&cfg, &bad).is_err(), "travel {t} accepted");
    }
    for (lo, hi) in [(0.0, 0.0), (-0.4, -0.4), (0.5, 0.4), (f64::NAN, 0.4)] {
        let bad = BenchOptions {
            goal_min_m: lo,
            goal_max_m: hi,
            ..opts.clone()
        };
        assert!(episodes(&cfg, &bad).is_err(), "{lo}..{hi} accepted");
    }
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
        oracle: brittlestar::sim_bench::OracleEstimate::Expected,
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
            "p90_time_s",
            "path_efficiency",
            "rest_fraction",
        ] {
            assert!(s[k].is_number(), "{p}.{k} missing: {s}");
        }
        assert_eq!(
            s["safety_clips"], 0,
            "{p}: the host supervisor clipped a step"
        );
        assert_eq!(s["robot_refusals"], 0, "{p}: the robot refused a step");
    }
    for k in [
        "learned_over_greedy",
        "learned_over_oracle",
        "time_learned_over_greedy",
        "time_learned_over_oracle",
        "primitives_learned_over_greedy",
        "primitives_learned_over_oracle",
    ] {
        assert!(json["ratios"][k].is_number(), "ratios.{k} missing");
    }
    // Per scenario (here the one, healthy), per planner.
    assert!(json["scenarios"]["healthy"]["learned"]["median_time_s"].is_number());
    assert_eq!(json["goal_min_m"], 0.30);
    // Every planner ran the same episodes.
    for r in report.results.values() {
        assert_eq!(r.iter().map(|e| e.episode).collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(r[0].straight_m, report.results["greedy"][0].straight_m);
    }
    assert_eq!(report.planners["greedy"].success_rate, 1.0);
}

/// How much any planner can gain over Algorithm 1 with five primitives 72 deg
/// apart, on a kinematic robot (no physics: each primitive a fixed mean effect
/// plus Gaussian scatter) whose primitives differ by `spread` in length (relative
/// std), `dir_deg` in direction and `rot_deg` in rotation: the oracle (lookahead
/// over the true effects) against greedy (nominal model), mean primitives over
/// the same 300 goals. Prints the ratios; the evidence for the bench's
/// `oracle_over_greedy` near 1 (closed-loop greedy already zigzags between the two
/// primitives that bracket the goal, which is what the geometry allows).
/// `cargo test --release --test it planning_bench:: -- --ignored --nocapture`
#[test]
#[ignore = "bench: 300 goals per planner, release build; run by hand (command above)"]
fn planning_headroom_on_a_five_primitive_star() {
    use brittlestar::geometry::{Pose2, Rect, Vec2};
    use brittlestar::planner::{
        Effect, GreedyPlanner, LookaheadPlanner, Navigator, Next, NominalModel, Planner,
        PlannerConfig,
    };
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    fn gauss(r: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = r.random::<f64>().max(1e-12);
        let u2: f64 = r.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    fn run(p: Box<dyn Planner>, truth: &[Effect], start: Pose2, goal: Vec2, seed: u64) -> usize {
        let floor = Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        };
        let mut nav = Navigator::new(p, &PlannerConfig::default(), floor);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pose = start;
        for _ in 0..400 {
            match nav.next(pose, goal) {
                Next::Execute(c) => {
                    let mut e = truth[c.primitive];
                    e.displacement_in_body = e.displacement_in_body
                        + Vec2::new(gauss(&mut rng), gauss(&mut rng)) * 0.004;
                    let after = e.apply(&pose);
                    nav.observe(c.primitive, pose, after);
                    pose = after;
                }
                _ => break,
            }
        }
        nav.executed()
    }
    for (spread, dir_deg, rot_deg) in [(0.1, 3.0, 2.0), (0.3, 10.0, 5.0), (0.5, 10.0, 5.0)] {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut g, mut o) = (0usize, 0usize);
        for _ in 0..300 {
            let truth: Vec<Effect> = NominalModel::paper()
                .iter()
                .map(|n| Effect {
                    displacement_in_body: Vec2::from_angle(
                        n.phi_rad + (dir_deg * gauss(&mut rng)).to_radians(),
                    ) * (0.017 * (1.0 + spread * gauss(&mut rng)).max(0.2)),
                    rotation_rad: (rot_deg * gauss(&mut rng)).to_radians(),
                })
                .collect();
            let start = Pose2::new(
                -0.2 + 0.4 * rng.random::<f64>(),
                -0.1 + 0.2 * rng.random::<f64>(),
                std::f64::consts::TAU * rng.random::<f64>(),
            );
            let goal = Vec2::from_angle(std::f64::consts::TAU * rng.random::<f64>()) * 0.17;
            let seed: u64 = rng.random();
            g += run(
                Box::new(GreedyPlanner::new(NominalModel::paper())),
                &truth,
                start,
                goal,
                seed,
            );
            o += run(
                Box::new(LookaheadPlanner::fixed("oracle", truth.clone(), 3)),
                &truth,
                start,
                goal,
                seed,
            );
        }
        let ratio = o as f64 / g as f64;
        println!(
            "length spread {spread}, direction {dir_deg} deg, rotation {rot_deg} deg: \
             oracle {o} greedy {g} primitives, oracle/greedy {ratio:.3}"
        );
        assert!(ratio < 1.03, "the oracle lost to greedy: {ratio}");
    }
}
