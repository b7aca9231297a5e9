//! Capture sources: the simulator's camera fed through a `watch` channel or a
//! closure, replay of an image directory and of a video file (fast and at original
//! timing, on a manual clock that keeps what the source slept), and end of stream
//! as a reported state.

use std::time::Duration;

use crate::vision_common::*;
use brittlestar::geometry::Pose2;
use brittlestar::sim::scene::SceneSnapshot;
use brittlestar::sim::SimCameraSource;
use brittlestar::vision::capture::{
    CaptureError, CaptureSpec, FrameSource, ImageSequence, OpenCvCapture,
};
use brittlestar::vision::config::{CaptureConfig, ReplayTiming};
use brittlestar::vision::pace::ManualClock;
use brittlestar::vision::pose::Quality;
use brittlestar::vision::VisionPipeline;
use opencv::core::{Size, Vector, CV_8UC3};
use opencv::prelude::*;

fn small() -> brittlestar::config::Config {
    config_for(&camera(640, 480, 0.0, 1.0))
}

#[test]
fn sim_camera_renders_what_the_watch_channel_says() {
    let cfg = small();
    let (tx, rx) = tokio::sync::watch::channel(snapshot(0.0, Pose2::new(0.0, 0.0, 0.0), None));
    let mut src = SimCameraSource::new(renderer(&cfg, false), rx, false);
    let mut pipe = VisionPipeline::new(&cfg.vision);
    let f = src.next_frame().unwrap();
    assert_eq!(
        (f.seq, f.image.typ(), f.image.cols(), f.image.rows()),
        (0, CV_8UC3, 640, 480)
    );
    let out = pipe.process(&f);
    assert_eq!(out.robot.quality, Quality::Detected);
    assert!(out.robot.robot_in_world.position.norm() < 0.003);
    tx.send(snapshot(0.5, Pose2::new(0.1, -0.05, 1.0), None))
        .unwrap();
    let f = src.next_frame().unwrap();
    assert_eq!(f.seq, 1);
    assert_eq!(f.timestamp_s, 0.5);
    let out = pipe.process(&f);
    assert!(
        (out.robot.robot_in_world.position.x - 0.1).abs() < 0.003,
        "{:?}",
        out.robot
    );
    drop(tx);
    assert_eq!(src.next_frame().unwrap_err(), CaptureError::EndOfStream);
}

#[test]
fn sim_camera_from_a_closure_is_paced_at_its_fps() {
    let mut cfg = small();
    cfg.camera.fps = 50.0;
    let mut n = 0;
    let feed = move || {
        n += 1;
        (n <= 4).then(|| SceneSnapshot {
            t_s: n as f64,
            ..snapshot(0.0, Pose2::default(), None)
        })
    };
    let clock = ManualClock::new();
    let mut src = SimCameraSource::new(renderer(&cfg, false), feed, true).with_clock(clock.clone());
    for _ in 0..4 {
        src.next_frame().unwrap();
    }
    // The first frame at once, each of the next three a 20 ms period later
    // (rendering takes no time on this clock).
    assert_eq!(clock.slept(), vec![Duration::from_millis(20); 3]);
    assert_eq!(src.next_frame().unwrap_err(), CaptureError::EndOfStream);
}

fn write_frames(dir: &std::path::Path, n: usize) -> Vec<opencv::core::Mat> {
    let cfg = small();
    let mut r = renderer(&cfg, false);
    (0..n)
        .map(|i| {
            let m = r
                .render(&snapshot(
                    i as f64,
                    Pose2::new(0.01 * i as f64, 0.0, 0.0),
                    None,
                ))
                .unwrap();
            let p = dir.join(format!("{i:04}.png"));
            assert!(opencv::imgcodecs::imwrite(&p.to_string_lossy(), &m, &Vector::new()).unwrap());
            m
        })
        .collect()
}

#[test]
fn image_directory_replays_in_name_order_and_ends() {
    let dir = std::env::temp_dir().join(format!("brittlestar-capture-dir-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let frames = write_frames(&dir, 3);
    // Fast.
    let mut src = ImageSequence::from_dir(&dir, 10.0, ReplayTiming::Fast).unwrap();
    for (i, want) in frames.iter().enumerate() {
        let f = src.next_frame().unwrap();
        assert_eq!(f.seq, i as u64);
        assert!((f.timestamp_s - i as f64 / 10.0).abs() < 1e-12);
        assert_eq!(
            f.image.data_bytes().unwrap(),
            want.data_bytes().unwrap(),
            "PNG is lossless"
        );
    }
    assert_eq!(src.next_frame().unwrap_err(), CaptureError::EndOfStream);
    assert_eq!(
        src.next_frame().unwrap_err(),
        CaptureError::EndOfStream,
        "stays ended"
    );
    // Original timing at 20 fps: the first frame at once, then one every 50 ms.
    let clock = ManualClock::new();
    let mut src = ImageSequence::from_dir(&dir, 20.0, ReplayTiming::Original)
        .unwrap()
        .with_clock(clock.clone());
    while src.next_frame().is_ok() {}
    assert_eq!(clock.slept(), vec![Duration::from_millis(50); 2]);
    // As fast as possible: no wait at all.
    let clock = ManualClock::new();
    let mut src = ImageSequence::from_dir(&dir, 20.0, ReplayTiming::Fast)
        .unwrap()
        .with_clock(clock.clone());
    while src.next_frame().is_ok() {}
    assert_eq!(clock.slept(), vec![]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn video_file_replays_then_reports_end_of_stream() {
    let dir =
        std::env::temp_dir().join(format!("brittlestar-capture-video-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let frames = write_frames(&dir, 5);
    let avi = dir.join("clip.avi");
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w = opencv::videoio::VideoWriter::new(
        &avi.to_string_lossy(),
        fourcc,
        25.0,
        Size::new(640, 480),
        true,
    )
    .unwrap();
    for f in &frames {
        w.write(f).unwrap();
    }
    w.release().unwrap();
    for timing in [ReplayTiming::Fast, ReplayTiming::Original] {
        let clock = ManualClock::new();
        let mut src = OpenCvCapture::open(
            CaptureSpec::File(avi.clone()),
            &CaptureConfig::default(),
            timing,
        )
        .unwrap()
        .with_clock(clock.clone());
        let mut stamps = Vec::new();
        loop {
            match src.next_frame() {
                Ok(f) => {
                    assert_eq!(f.image.typ(), CV_8UC3);
                    stamps.push(f.timestamp_s);
                }
                Err(CaptureError::EndOfStream) => break,
                Err(e) => panic!("{e}"),
            }
        }
        assert_eq!(stamps.len(), 5);
        assert!(stamps.windows(2).all(|w| w[1] > w[0]), "{stamps:?}");
        // Original timing waits out the file's own stamps, from the first
        // frame's; fast replay never waits.
        let slept: f64 = clock.slept().iter().map(Duration::as_secs_f64).sum();
        let span = stamps[4] - stamps[0];
        match timing {
            ReplayTiming::Original => {
                assert_eq!(clock.slept().len(), 4, "{:?}", clock.slept());
                assert!(
                    (slept - span).abs() < 1e-6,
                    "slept {slept} s for stamps {stamps:?}"
                );
            }
            ReplayTiming::Fast => assert_eq!(slept, 0.0),
        }
        assert_eq!(src.next_frame().unwrap_err(), CaptureError::EndOfStream);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
