//! `brittlestar report` on a closed-loop run of the headless simulator: the real
//! physics and onboard firmware logic (`sim::headless`), driven by the paper's greedy
//! Algorithm 1 inline (pose = the simulator's ground truth, sampled at 10 Hz as a
//! camera would), written in the recorder's layout (`run.mcap` JSON channels +
//! `trajectory.csv`), then turned into the report by the binary.
//!
//! `BRITTLESTAR_REPORT_DOCS=/abs/dir` also copies the report there (how docs/report/
//! was made: `BRITTLESTAR_REPORT_DOCS=$PWD/docs/report cargo test --test it report_sim_run::`).

use std::path::{Path, PathBuf};
use std::process::Command;

use brittlestar::config::Config;
use brittlestar::geometry::Vec2;
use brittlestar::report::fixture::{
    trajectory_csv_row, McapFixture, REPORT_TOPICS, TRAJECTORY_CSV_HEADER,
};
use brittlestar::report::{DISPLACEMENT_SIZE, DISTANCE_SIZE, TRAJECTORY_SIZE};
use brittlestar::sim::headless::HeadlessSim;
use brittlestar_protocol::HostMsg;
use serde_json::{json, Value};

const GOAL: (f64, f64) = (0.25, 0.15);
const TOLERANCE_M: f64 = 0.02;
const SAMPLE_MS: u64 = 100;

struct Recording {
    poses: Vec<(f64, f64, f64, f64)>,
    /// (t_end, name, predicted, measured, start, end, duration)
    primitives: Vec<(f64, String, Vec2, Vec2, Vec2, Vec2, f64)>,
}

/// Runs greedy goal seeking on the headless simulator until within tolerance (or 40
/// primitives), sampling the true pose every 100 ms of simulated time.
fn closed_loop_run(cfg: &Config) -> Recording {
    let lib = brittlestar::config::load_library(cfg).expect("the sim's primitive library loads");
    let mut sim = HeadlessSim::new(&cfg.sim, &cfg.tank, cfg.sim.seed).expect("simulator");
    let t0 = sim.now_s();
    let goal = Vec2::new(GOAL.0, GOAL.1);
    let mut rec = Recording {
        poses: Vec::new(),
        primitives: Vec::new(),
    };
    let sample = |sim: &HeadlessSim, rec: &mut Recording| {
        let p = sim.true_pose();
        rec.poses
            .push((sim.now_s() - t0, p.position.x, p.position.y, p.theta_deg()));
    };
    sample(&sim, &mut rec);
    for _ in 0..40 {
        let start = sim.true_pose();
        if start.position.distance(goal) <= TOLERANCE_M {
            break;
        }
        // Algorithm 1: the primitive whose nominal next position is nearest the goal.
        let predict = |p: &brittlestar::primitives::Primitive| {
            Vec2::from_angle(start.theta_rad + p.nominal.phi_deg.to_radians()) * p.nominal.r_m
        };
        let p = lib
            .primitives
            .iter()
            .min_by(|a, b| {
                let da = (start.position + predict(a)).distance(goal);
                let db = (start.position + predict(b)).distance(goal);
                da.total_cmp(&db)
            })
            .expect("a primitive library is never empty");
        let started = sim.now_s();
        let start_ms = (started * 1000.0).round() as u64;
        // The primitive's schedule, played as the headless host does, with pose samples.
        let advance_to = |sim: &mut HeadlessSim, rec: &mut Recording, t_ms: u64| loop {
            let now = (sim.now_s() * 1000.0).round() as u64;
            if now >= t_ms {
                break;
            }
            sim.idle((t_ms - now).min(SAMPLE_MS));
            sample(sim, rec);
        };
        for cmd in p.schedule() {
            advance_to(&mut sim, &mut rec, start_ms + u64::from(cmd.t_ms));
            sim.send(HostMsg::Actuate {
                mask: cmd.mask,
                lease_ms: cmd.lease_ms,
            });
        }
        advance_to(&mut sim, &mut rec, start_ms + u64::from(p.duration_ms()));
        let end = sim.true_pose();
        rec.primitives.push((
            sim.now_s() - t0,
            p.name.clone(),
            predict(p),
            end.position - start.position,
            start.position,
            end.position,
            sim.now_s() - started,
        ));
    }
    rec
}

/// Writes `rec` as the recorder lays a run out on disk.
fn write_layout(dir: &Path, rec: &Recording) {
    let mut w =
        McapFixture::new(&REPORT_TOPICS, 1_796_990_000_000_000_000, None).expect("mcap writer");
    let mut msgs: Vec<(f64, &str, Value)> = vec![
        (
            0.0,
            "/run",
            json!({"event": "start", "label": "goal", "goal": {"x_m": GOAL.0, "y_m": GOAL.1},
            "tank": {"min_m": [-0.5, -0.3], "max_m": [0.5, 0.3]}, "tolerance_m": TOLERANCE_M}),
        ),
        (
            0.0,
            "/goal",
            json!({"x_m": GOAL.0, "y_m": GOAL.1, "follow": false}),
        ),
    ];
    for &(t, x, y, th) in &rec.poses {
        msgs.push((
            t,
            "/robot/pose",
            json!({"x_m": x, "y_m": y, "theta_deg": th, "quality": 1.0, "state": "seeking"}),
        ));
    }
    for (t, name, pred, meas, start, end, dur) in &rec.primitives {
        msgs.push((*t, "/primitives", json!({"name": name, "predicted_m": [pred.x, pred.y], "measured_m": [meas.x, meas.y],
            "start": [start.x, start.y, 0.0], "end": [end.x, end.y, 0.0], "duration_s": dur, "outcome": "completed"})));
    }
    msgs.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (t, topic, v) in msgs {
        w.put(topic, t, &v).expect("write");
    }
    std::fs::write(dir.join("run.mcap"), w.finish().expect("finish")).expect("write mcap");
    let mut csv = String::from(TRAJECTORY_CSV_HEADER);
    for &(t, x, y, th) in &rec.poses {
        csv.push_str(&trajectory_csv_row(t, 1.79699e9, (x, y, th), GOAL));
    }
    std::fs::write(dir.join("trajectory.csv"), csv).expect("write csv");
}

#[test]
fn report_on_a_closed_loop_headless_sim_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(&root.join("config/sim.toml")).expect("config/sim.toml loads");
    let rec = closed_loop_run(&cfg);
    let n = rec.primitives.len();
    assert!(n >= 3, "the run needs a few primitives ({n})");
    let last = rec.poses.last().expect("poses");
    let final_d = (GOAL.0 - last.1).hypot(GOAL.1 - last.2);

    let scratch = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("report-sim-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    let run = scratch.join("run-sim-greedy");
    std::fs::create_dir_all(&run).expect("run dir");
    write_layout(&run, &rec);
    let out = std::env::var_os("BRITTLESTAR_REPORT_DOCS")
        .map_or_else(|| scratch.join("report"), PathBuf::from);
    let res = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .arg("report")
        .arg(&run)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("the brittlestar binary runs");
    assert!(
        res.status.success(),
        "report failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    for (name, size) in [
        ("trajectory", TRAJECTORY_SIZE),
        ("distance", DISTANCE_SIZE),
        ("displacement", DISPLACEMENT_SIZE),
    ] {
        let img = image::open(out.join(format!("{name}.png"))).expect("png decodes");
        assert_eq!((img.width(), img.height()), size, "{name}.png");
    }
    let md = std::fs::read_to_string(out.join("summary.md")).expect("summary");
    assert!(md.contains(&format!("| primitives run | {n} |")), "{md}");
    assert!(
        md.contains(&format!(
            "| final distance to goal | {:.1} cm",
            final_d * 100.0
        )),
        "{md}"
    );
    println!("{md}");
}
