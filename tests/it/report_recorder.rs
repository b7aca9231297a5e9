//! `brittlestar report` on recordings written by the daemon's own recorder
//! (`recorder::spawn`): a closed run, and a run still open (no MCAP footer yet, as
//! after a SIGKILL) copied from disk after a flush. Both report with decodable
//! images and the right counts.

use std::path::{Path, PathBuf};
use std::time::Duration;

use brittlestar::recorder::{
    self, FrameRecord, FrameVision, RawImage, RecordEvent, RecorderConfig,
};
use brittlestar::report::{DISPLACEMENT_SIZE, DISTANCE_SIZE, TRAJECTORY_SIZE};

use crate::report_run::{report, scratch};
use serde_json::json;

const PRIMITIVES: usize = 6;
const GOAL: [f64; 2] = [0.12, 0.06];

fn check_report(out: &Path, primitives: usize) -> String {
    for (name, size) in [
        ("trajectory", TRAJECTORY_SIZE),
        ("distance", DISTANCE_SIZE),
        ("displacement", DISPLACEMENT_SIZE),
    ] {
        let img = image::open(out.join(format!("{name}.png")))
            .unwrap_or_else(|e| panic!("{name}.png does not decode: {e}"));
        assert_eq!((img.width(), img.height()), size, "{name}.png");
        let svg = std::fs::read_to_string(out.join(format!("{name}.svg"))).expect("svg");
        assert!(svg.trim_end().ends_with("</svg>"), "{name}.svg complete");
    }
    let md = std::fs::read_to_string(out.join("summary.md")).expect("summary");
    assert!(
        md.contains(&format!("| primitives run | {primitives} |")),
        "{md}"
    );
    md
}

/// Feeds a short seeking run to the recorder in real time (poses at 50 Hz, a 2 cm
/// primitive every 150 ms towards the goal, a few frames).
async fn feed(rec: &recorder::RecorderHandle) {
    rec.record(RecordEvent::RunStart {
        label: "goal".into(),
        goal: json!({"x_m": GOAL[0], "y_m": GOAL[1]}),
    });
    rec.record(RecordEvent::Goal {
        x_m: GOAL[0],
        y_m: GOAL[1],
        follow: false,
    });
    let (mut x, mut y) = (0.0_f64, 0.0_f64);
    let dir = GOAL[1].atan2(GOAL[0]);
    for i in 0..PRIMITIVES {
        let (sx, sy) = (x, y);
        // Alternate two "limbs" with different strengths, as Fig. 4B's spread.
        let r = if i % 2 == 0 { 0.022 } else { 0.018 };
        for k in 1..=7 {
            let f = f64::from(k) / 7.0;
            rec.record(RecordEvent::Pose {
                x_m: sx + f * r * dir.cos(),
                y_m: sy + f * r * dir.sin(),
                theta_deg: 10.0,
                quality: 0.95,
                goal_m: Some(GOAL),
                state: "seeking",
            });
            if k == 4 {
                rec.record(RecordEvent::Frame(Box::new(FrameRecord {
                    image: RawImage {
                        width: 8,
                        height: 6,
                        bgr: vec![(i * 40) as u8; 8 * 6 * 3],
                    },
                    seq: i as u64,
                    timestamp_s: i as f64,
                    vision: FrameVision::default(),
                })));
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        x = sx + r * dir.cos();
        y = sy + r * dir.sin();
        rec.record(RecordEvent::Primitive {
            name: format!("lead{}", i % 2),
            predicted_m: [0.05 * dir.cos(), 0.05 * dir.sin()],
            measured_m: Some([x - sx, y - sy]),
            start: [sx, sy, 10.0],
            end: Some([x, y, 10.0]),
            duration_s: 0.14,
            outcome: "completed".into(),
        });
    }
}

fn only_run_dir(root: &Path) -> PathBuf {
    let runs: Vec<PathBuf> = std::fs::read_dir(root)
        .expect("recordings dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(runs.len(), 1, "one run recorded: {runs:?}");
    runs[0].clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn report_reads_what_the_recorder_wrote() {
    let root = scratch("report-recorder");
    let cfg = RecorderConfig {
        dir: root.join("recordings"),
        flush_interval_ms: 50,
        frame_rate_hz: 10.0,
        ..RecorderConfig::default()
    };
    let (rec, thread) = recorder::spawn(cfg).expect("recorder starts");
    feed(&rec).await;

    // Still open: what a SIGKILL would leave, copied after a flush.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let run = only_run_dir(&root.join("recordings"));
    let torn = root.join("torn");
    std::fs::create_dir_all(&torn).expect("torn dir");
    for f in ["run.mcap", "trajectory.csv"] {
        std::fs::copy(run.join(f), torn.join(f)).expect("copy the open run");
    }

    rec.record(RecordEvent::RunEnd {
        reason: "reached".into(),
    });
    rec.close().await;
    thread.join().expect("recorder thread ends");

    let out = root.join("report");
    let res = report(&run, &out);
    crate::daemon_common::assert_exit(&res, 0);
    let md = check_report(&out, PRIMITIVES);
    assert!(md.contains("| lead0 | 3 | 2.20 cm"), "{md}");
    assert!(md.contains("| lead1 | 3 | 1.80 cm"), "{md}");

    let res = report(&torn, &root.join("report-torn"));
    assert!(
        res.status.success(),
        "report on the open run failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    check_report(&root.join("report-torn"), PRIMITIVES);
}
