//! The realistic light preset (moving caustics and specular glints over the
//! vignetting and light gradient): on the tracker benchmark's frames our tracker
//! must miss nothing, find nothing false, and be at least as accurate as the
//! OpenCV pipeline on the same frames; and the whole daemon must still reach a
//! goal through the real camera path under that light.

use crate::daemon_common::{reach_goal, temp_dir, test_config};
use crate::vision_common::*;
use brittlestar::sim::LightPreset;
use brittlestar::vision::tracker::Tracker;
use opencv::core::Mat;

/// Both methods' scores on the benchmark scenes at one size, under `preset`.
fn score(w: u32, h: u32, preset: LightPreset) -> (Score, Score) {
    let mut cam = camera(w, h, 10.0, 2.0);
    cam.preset = preset;
    let cfg = config_for(&cam);
    let v = &cfg.vision;
    let mut r = renderer(&cfg, true);
    let mut ours = Tracker::new(&v.classes, &v.tracker);
    let (mut hsv, mut mask, mut tmp) = (Mat::default(), Mat::default(), Mat::default());
    let (mut s_ours, mut s_cv) = (Score::default(), Score::default());
    for snap in bench_scenes(24) {
        let img = r.render(&snap).expect("render");
        let t = truth(&r, v, &snap);
        s_ours.add(&centroids(&ours.process(&img).expect("track")), &t, v);
        s_cv.add(
            &opencv_track(&img, &v.classes, &mut hsv, &mut mask, &mut tmp, false),
            &t,
            v,
        );
    }
    eprintln!(
        "{w}x{h} {}: ours mean {:.3} px, missed {}, false {} | opencv mean {:.3} px, missed {}, false {}",
        preset.as_str(),
        s_ours.mean_px(),
        s_ours.missed,
        s_ours.false_detections,
        s_cv.mean_px(),
        s_cv.missed,
        s_cv.false_detections
    );
    (s_ours, s_cv)
}

#[test]
fn realistic_light_misses_nothing_and_beats_opencv_on_the_bench_frames() {
    for (w, h) in [(640, 480), (1280, 720)] {
        let (clean, _) = score(w, h, LightPreset::Clean);
        let (ours, cv) = score(w, h, LightPreset::Realistic);
        assert_eq!(ours.missed, 0, "{w}x{h}: missed detections");
        assert_eq!(ours.false_detections, 0, "{w}x{h}: false detections");
        assert!(
            ours.mean_px() <= cv.mean_px(),
            "{w}x{h}: ours {:.3} px, opencv {:.3} px",
            ours.mean_px(),
            cv.mean_px()
        );
        // The preset really changes the frames the tracker sees.
        assert_ne!(
            format!("{:.4}", clean.mean_px()),
            format!("{:.4}", ours.mean_px()),
            "{w}x{h}: the realistic preset changed nothing"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn daemon_reaches_a_goal_under_realistic_light() {
    let rec = temp_dir("realistic-light");
    let mut cfg = test_config(&rec);
    cfg.camera.preset = LightPreset::Realistic;
    let tolerance = cfg.planner.tolerance_m;
    let (daemon, addr) = crate::daemon_common::ready_daemon(cfg).await;
    reach_goal(addr, br#"{"x_m":0.07,"y_m":0.02}"#, tolerance).await;
    assert_eq!(
        daemon.wait(async {}).await,
        brittlestar::daemon::Outcome::Clean
    );
}
