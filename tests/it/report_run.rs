//! `brittlestar report` on a recording: the binary reads a run directory laid out as
//! the recorder writes it (`run.mcap` with JSON channels, `trajectory.csv`) and writes
//! PNG and SVG plots that decode at the documented sizes, and a markdown summary whose
//! numbers match the run.

use std::path::{Path, PathBuf};
use std::process::Command;

use brittlestar::report::fixture::{
    trajectory_csv_row, McapFixture, REPORT_TOPICS, TRAJECTORY_CSV_HEADER,
};
use brittlestar::report::{DISPLACEMENT_SIZE, DISTANCE_SIZE, TRAJECTORY_SIZE};
use rand::{RngExt, SeedableRng};
use serde_json::{json, Value};

/// A fresh directory of this test run's own under cargo's test scratch space.
pub(crate) fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

const PHI_DEG: [f64; 5] = [90.0, 18.0, 306.0, 234.0, 162.0];
/// Per-primitive mean displacement, as in the paper's Fig. 4B (they differ by limb).
const MEAN_M: [f64; 5] = [0.026, 0.021, 0.024, 0.019, 0.025];

/// Writes one seeded greedy goal-seeking run in the recorder's layout and returns
/// (primitives run, final distance).
fn write_recording(dir: &Path, goal: (f64, f64)) -> (usize, f64) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut csv = String::from(TRAJECTORY_CSV_HEADER);
    let (mut x, mut y, mut th) = (-0.2_f64, -0.1_f64, 30.0_f64);
    let mut n = 0;
    let mut w =
        McapFixture::new(&REPORT_TOPICS, 1_796_990_000_000_000_000, None).expect("mcap writer");
    let mut put = |topic: &str, t_s: f64, v: Value| w.put(topic, t_s, &v).expect("write");
    put(
        "/run",
        0.0,
        json!({"event": "start", "label": "goal", "goal": {"x_m": goal.0, "y_m": goal.1},
        "tank": {"min_m": [-0.5, -0.3], "max_m": [0.5, 0.3]}, "tolerance_m": 0.03}),
    );
    put(
        "/goal",
        0.0,
        json!({"x_m": goal.0, "y_m": goal.1, "follow": false}),
    );
    let mut t = 0.0;
    let pose = |t: f64, x: f64, y: f64, th: f64, csv: &mut String| {
        csv.push_str(&trajectory_csv_row(t, 1.79699e9, (x, y, th), goal));
        json!({"x_m": x, "y_m": y, "theta_deg": th, "quality": 1.0, "state": "seeking"})
    };
    let v = pose(t, x, y, th, &mut csv);
    put("/robot/pose", t, v);
    while (goal.0 - x).hypot(goal.1 - y) > 0.03 && n < 60 {
        // Greedy (Algorithm 1): the primitive whose predicted position is nearest the goal.
        let pred = |i: usize| {
            let a = (th + PHI_DEG[i]).to_radians();
            (0.023 * a.cos(), 0.023 * a.sin())
        };
        let i = (0..5)
            .min_by(|&a, &b| {
                let da = (goal.0 - x - pred(a).0).hypot(goal.1 - y - pred(a).1);
                let db = (goal.0 - x - pred(b).0).hypot(goal.1 - y - pred(b).1);
                da.total_cmp(&db)
            })
            .unwrap_or(0);
        let (px, py) = pred(i);
        let r = MEAN_M[i] * (1.0 + 0.25 * (rng.random::<f64>() - 0.5));
        let a = (th + PHI_DEG[i]).to_radians() + 0.2 * (rng.random::<f64>() - 0.5);
        let (sx, sy, sth) = (x, y, th);
        // Poses during the primitive (camera at 4 Hz in this fixture).
        for k in 1..=10 {
            let f = f64::from(k) / 10.0;
            let v = pose(
                t + 0.25 * f64::from(k),
                sx + f * r * a.cos(),
                sy + f * r * a.sin(),
                sth,
                &mut csv,
            );
            put("/robot/pose", t + 0.25 * f64::from(k), v);
        }
        x = sx + r * a.cos();
        y = sy + r * a.sin();
        th += 2.0 * (rng.random::<f64>() - 0.5);
        t += 2.5;
        n += 1;
        put(
            "/primitives",
            t,
            json!({"name": format!("lead{i}"), "predicted_m": [px, py],
            "measured_m": [x - sx, y - sy], "predicted_norm_m": 0.023, "start": [sx, sy, sth], "end": [x, y, th],
            "duration_s": 2.5, "outcome": "done"}),
        );
    }
    put("/run", t, json!({"event": "end", "reason": "reached"}));
    let out = w.finish().expect("finish");
    std::fs::write(dir.join("run.mcap"), out).expect("write mcap");
    std::fs::write(dir.join("trajectory.csv"), csv).expect("write csv");
    (n, (goal.0 - x).hypot(goal.1 - y))
}

/// `brittlestar report RUN --out OUT`, run.
pub(crate) fn report(run: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .arg("report")
        .arg(run)
        .arg("--out")
        .arg(out)
        .output()
        .expect("the brittlestar binary runs")
}

fn check_png(path: &Path, size: (u32, u32)) {
    let img =
        image::open(path).unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()));
    assert_eq!((img.width(), img.height()), size, "{}", path.display());
    // Not a blank canvas: plenty of non-white pixels (axes, text, data).
    let rgb = img.to_rgb8();
    let inked = rgb.pixels().filter(|p| p.0 != [255, 255, 255]).count();
    assert!(
        inked > 2000,
        "{} looks empty ({inked} non-white pixels)",
        path.display()
    );
}

fn check_svg(path: &Path, size: (u32, u32)) {
    let text = std::fs::read_to_string(path).expect("svg is text");
    assert!(text.trim_start().starts_with("<svg"), "{}", path.display());
    assert!(
        text.contains(&format!("width=\"{}\"", size.0))
            && text.contains(&format!("height=\"{}\"", size.1)),
        "{}",
        path.display()
    );
    assert!(
        text.trim_end().ends_with("</svg>"),
        "{} is cut short",
        path.display()
    );
    assert!(text.contains("<text"), "{} has no labels", path.display());
}

#[test]
fn report_on_a_recorded_run_writes_decodable_plots_and_a_summary() {
    let root = scratch("report-run");
    let run = root.join("run-20261212T110000Z-goal");
    std::fs::create_dir_all(&run).expect("run dir");
    let (n, final_d) = write_recording(&run, (0.15, 0.05));
    assert!(n >= 5, "the fixture run has several primitives ({n})");
    let out = root.join("report");
    let res = report(&run, &out);
    crate::daemon_common::assert_exit(&res, 0);
    let listed = String::from_utf8_lossy(&res.stdout);
    for (name, size) in [
        ("trajectory", TRAJECTORY_SIZE),
        ("distance", DISTANCE_SIZE),
        ("displacement", DISPLACEMENT_SIZE),
    ] {
        let png = out.join(format!("{name}.png"));
        let svg = out.join(format!("{name}.svg"));
        assert!(
            listed.contains(&png.display().to_string()),
            "stdout lists {name}.png: {listed}"
        );
        check_png(&png, size);
        check_svg(&svg, size);
    }
    let md = std::fs::read_to_string(out.join("summary.md")).expect("summary");
    assert!(md.contains(&format!("| primitives run | {n} |")), "{md}");
    assert!(
        md.contains(&format!(
            "| final distance to goal | {:.1} cm (within tolerance) |",
            final_d * 100.0
        )),
        "{md}"
    );
    assert!(md.contains("| lead"), "per-primitive table: {md}");
    assert!(md.contains("![trajectory](trajectory.png)"), "{md}");

    // The CSV alone (no MCAP) still gives the trajectory and distance plots; the tank
    // then comes from the daemon's config.
    std::fs::remove_file(run.join("run.mcap")).expect("rm mcap");
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    let res = Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .arg("report")
        .arg(run.join("trajectory.csv"))
        .arg("--out")
        .arg(root.join("report-csv"))
        .arg("--config")
        .arg(&cfg)
        .output()
        .expect("the brittlestar binary runs");
    assert!(
        res.status.success(),
        "report from CSV failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    let svg = std::fs::read_to_string(root.join("report-csv/trajectory.svg")).expect("svg");
    assert!(svg.contains("tank floor"), "the config's tank is drawn");
    check_png(&root.join("report-csv/trajectory.png"), TRAJECTORY_SIZE);
    check_png(&root.join("report-csv/distance.png"), DISTANCE_SIZE);
}

#[test]
fn report_on_a_missing_or_empty_recording_is_a_clear_error() {
    let root = scratch("report-bad");
    let res = report(&root.join("nope"), &root.join("out"));
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("not a recording"), "{err}");
    let empty = root.join("run-empty");
    std::fs::create_dir_all(&empty).expect("dir");
    std::fs::write(
        empty.join("trajectory.csv"),
        "t_s,unix_time_s,x_m,y_m,theta_deg,quality,goal_x_m,goal_y_m,distance_m,state\n",
    )
    .expect("csv");
    let res = report(&empty, &root.join("out"));
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("no pose samples"), "{err}");
}
