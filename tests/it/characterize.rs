//! `characterize` on the default simulator (issue 3, items 4 and 5): it meets the
//! paper's numbers, measures through the simulated camera and the vision pipeline
//! by default, agrees with ground truth within a few millimetres, counts a robot it
//! cannot see instead of inventing a pose, and refuses a rig config.
//!
//! The normal run is kept to a few repeats per primitive; the five-seed sweep of
//! the done criterion (sustained, 20 repeats, seeds 1..5) through the camera is a
//! soak: `cargo test --release --test it characterize:: -- --ignored`.

use std::path::{Path, PathBuf};

use brittlestar::characterize::{
    checks, cli, is_simulator, run, CameraPoseSource, CharacterizeArgs, CharacterizeError,
    MeasureError, Mode, Options, PoseSource, SimTruth, SourceKind, SourceStats,
};
use brittlestar::config::Config;
use brittlestar::geometry::Pose2;
use brittlestar::sim::scene::{Occluder, SceneSnapshot};
use brittlestar::sim::RenderScene;

fn path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn sustained(repeats: usize, seed: u64) -> Options {
    Options {
        repeats,
        seed,
        mode: Mode::Sustained,
    }
}

fn config() -> Config {
    Config::load(&path("config/sim.toml")).expect("config/sim.toml loads")
}

fn camera(cfg: &Config) -> CameraPoseSource {
    CameraPoseSource::new(cfg, 3).expect("the simulated camera builds")
}

fn assert_meets_the_paper(report: &brittlestar::characterize::Report) {
    assert_eq!(report.primitives.len(), 5);
    for (what, ok) in checks(report) {
        assert!(ok, "seed {}, {}: {what}", report.seed, report.source);
    }
    let json = serde_json::to_value(report).expect("json");
    for key in [
        "mean_cm",
        "std_cm",
        "direction_error_deg",
        "rotation_deg",
        "duration_s",
        "mean_cycle_s",
    ] {
        assert!(json["primitives"][0][key].is_number(), "{key}");
    }
    assert!(json["overall"]["mean_cm"].is_number());
    assert!(json["overall"]["mean_duration_s"].is_number());
    assert!(json["overall"]["mean_cycle_s"].is_number());
    assert!(json["mode"].is_string());
    assert_eq!(json["source"], report.source);
    // The paper's gait in the model's drive (docs/protocol.md, "Current budget"):
    // every spring works, about 2 A each, eight at once, the pack ~15.7 A at peak.
    let d = &report.drive;
    assert_eq!(d.springs.len(), 20, "{d:?}");
    assert_eq!(d.peak_simultaneous, 8);
    assert!((1.8..=2.2).contains(&d.peak_spring_current_a), "{d:?}");
    assert!((14.0..=17.0).contains(&d.pack_peak_a), "{d:?}");
    assert!(d.pack_mean_a > 0.5 * d.pack_peak_a && d.pack_mean_a < d.pack_peak_a);
    assert!(d.peak_temperature_c > 98.0, "every stroke passes Af: {d:?}");
    assert!(d
        .springs
        .iter()
        .all(|s| s.on_fraction > 0.0 && s.on_fraction <= 0.7));
    let per_cm = d.energy_j_per_cm.expect("the robot moved");
    assert!(per_cm > 0.0 && per_cm.is_finite());
    assert!(json["drive"]["pack_mean_a"].is_number());
}

#[test]
fn seed_one_meets_the_paper_by_truth() {
    let cfg = config();
    let report = run(&cfg, sustained(20, 1), &mut SimTruth).expect("runs");
    assert_eq!(report.source, "sim-truth");
    assert!(report.measurement.vs_truth.is_none());
    assert_meets_the_paper(&report);
}

/// From rest a primitive moves at most ~15 % more than back to back (the paper's
/// figures are sustained ones), and waits only for its own springs to cool.
#[test]
fn seed_one_from_rest_moves_at_most_fifteen_percent_more() {
    let cfg = config();
    let opts = |mode| Options {
        repeats: 10,
        seed: 1,
        mode,
    };
    let rested = run(&cfg, opts(Mode::Rested), &mut SimTruth).expect("runs");
    let sustained = run(&cfg, opts(Mode::Sustained), &mut SimTruth).expect("runs");
    assert_eq!(rested.mode, Mode::Rested);
    assert_meets_the_paper(&rested);
    let ratio = rested.overall.mean_cm / sustained.overall.mean_cm;
    assert!(
        (0.9..=1.15).contains(&ratio),
        "rested {:.2} cm / sustained {:.2} cm = {ratio:.3}",
        rested.overall.mean_cm,
        sustained.overall.mean_cm
    );
    // Rested cycles include the cooling to rest; sustained ones only the
    // supervisor's cooling wait.
    assert!(rested.overall.mean_cycle_s > sustained.overall.mean_cycle_s);
    assert!(
        sustained.overall.mean_cycle_s < 2.77,
        "{:?}",
        sustained.overall
    );
}

/// The camera sees the same trials as the truth (measuring never touches the
/// sim) and its figures agree with the truth's within a few millimetres.
#[test]
fn camera_agrees_with_truth_within_a_few_mm() {
    let cfg = config();
    let opts = sustained(3, 1);
    let truth = run(&cfg, opts, &mut SimTruth).expect("truth runs");
    let cam = run(&cfg, opts, &mut camera(&cfg)).expect("camera runs");
    assert_eq!(cam.source, "camera");
    let m = &cam.measurement;
    assert_eq!(m.measurements, 2 * 3 * 5);
    assert_eq!(m.lost, 0, "the robot in plain view is always seen");
    assert_eq!(m.source_stats.frames, m.measurements * 3);
    assert!(m.source_stats.calibration_error_mm.is_some_and(|e| e < 1.0));
    let vs = m
        .vs_truth
        .as_ref()
        .expect("camera reports its error against truth");
    assert!(vs.mean_position_error_mm < 2.0, "{vs:?}");
    assert!(vs.max_position_error_mm < 4.0, "{vs:?}");
    assert!(vs.mean_theta_error_deg < 1.0, "{vs:?}");
    assert!(vs.mean_displacement_error_mm < 3.0, "{vs:?}");
    assert!((vs.truth_overall_mean_cm - truth.overall.mean_cm).abs() < 1e-9);
    for (c, t) in cam.primitives.iter().zip(&truth.primitives) {
        assert_eq!(c.name, t.name);
        assert!(
            (c.mean_cm - t.mean_cm).abs() < 0.3,
            "{}: {c:?} vs {t:?}",
            c.name
        );
        assert!((c.rotation_deg - t.rotation_deg).abs() < 1.0, "{}", c.name);
        assert!(
            (c.direction_error_deg - t.direction_error_deg).abs() < 2.0,
            "{}",
            c.name
        );
        assert_eq!(c.duration_s, t.duration_s);
    }
}

/// The camera's error is real, not the truth passed through: a blurred, noisier
/// camera still agrees within millimetres, but not exactly.
#[test]
fn a_worse_camera_is_measured_not_copied() {
    let mut cfg = config();
    cfg.camera.noise_sigma = 6.0;
    cfg.camera.blur_sigma_px = 1.2;
    let cam = run(&cfg, sustained(2, 2), &mut camera(&cfg)).expect("runs");
    let vs = cam.measurement.vs_truth.expect("vs truth");
    assert!(vs.mean_position_error_mm > 0.0);
    assert!(vs.mean_position_error_mm < 3.0, "{vs:?}");
    assert_eq!(cam.measurement.lost, 0);
}

/// A hand over the robot on every third measurement: those poses are lost, their
/// trials dropped and counted; the rest are still measured through the camera.
struct HandOverRobotEveryThird {
    camera: CameraPoseSource,
    calls: usize,
}

impl PoseSource for HandOverRobotEveryThird {
    fn source(&self) -> &'static str {
        self.camera.source()
    }
    fn measure(&mut self, scene: &SceneSnapshot) -> Result<Option<Pose2>, MeasureError> {
        self.calls += 1;
        let mut scene = scene.clone();
        if self.calls.is_multiple_of(3) {
            scene.occluders.push(Occluder::Disc {
                center_in_world: scene.robot_in_world.position,
                radius_m: 0.06,
                height_m: 0.15,
            });
        }
        self.camera.measure(&scene)
    }
    fn stats(&self) -> SourceStats {
        self.camera.stats()
    }
}

/// Rested: primitive by primitive, so the hand's rhythm loses no primitive whole.
#[test]
fn an_occluded_robot_is_counted_lost_not_invented() {
    let cfg = config();
    let mut source = HandOverRobotEveryThird {
        camera: camera(&cfg),
        calls: 0,
    };
    let r = run(
        &cfg,
        Options {
            repeats: 3,
            seed: 1,
            mode: Mode::Rested,
        },
        &mut source,
    )
    .expect("runs");
    let m = &r.measurement;
    assert_eq!(m.measurements, 30);
    assert_eq!(m.lost, 10, "every third pose was under the hand");
    assert_eq!(m.source_stats.frames_lost, 30);
    // Calls 3, 6, 9, ...: trials 2 (calls 3-4), 3 (5-6), 5 (9-10), 6 (11-12), ...
    assert_eq!(m.trials_dropped, 10);
    let measured: usize = r.primitives.iter().map(|p| p.trials).sum();
    let lost: usize = r.primitives.iter().map(|p| p.trials_lost).sum();
    assert_eq!((measured, lost), (5, 10));
    let vs = m.vs_truth.as_ref().expect("vs truth");
    assert!(vs.max_position_error_mm < 4.0, "no invented pose: {vs:?}");
    let table = brittlestar::characterize::render_table(&r);
    assert!(table.contains("robot not seen: 10 of 30 poses"), "{table}");
}

#[test]
fn a_camera_that_never_sees_the_robot_reports_it() {
    let cfg = config();
    let mut scene = RenderScene::from_config(&cfg).expect("scene");
    scene.center_dot.bgr = cfg.camera.hub_bgr;
    let mut cam = CameraPoseSource::with_camera(&cfg.camera, scene, &cfg.vision, 2).expect("cam");
    let err = run(&cfg, sustained(1, 1), &mut cam).expect_err("nothing seen");
    assert!(
        matches!(err, CharacterizeError::NothingMeasured { lost: 1, .. }),
        "{err}"
    );
}

#[test]
fn no_floor_markers_is_a_calibration_error() {
    let cfg = config();
    let mut scene = RenderScene::from_config(&cfg).expect("scene");
    scene.markers.clear();
    let mut cam = CameraPoseSource::with_camera(&cfg.camera, scene, &cfg.vision, 1).expect("cam");
    let err = run(&cfg, sustained(1, 1), &mut cam).expect_err("no markers");
    assert!(
        matches!(
            err,
            CharacterizeError::Measure(MeasureError::Calibration { .. })
        ),
        "{err}"
    );
}

#[test]
fn a_rig_config_is_refused_with_the_reason() {
    let rig = path("config/hardware.toml");
    let cfg = Config::load(&rig).expect("config/hardware.toml loads");
    assert!(!is_simulator(&cfg));
    assert!(is_simulator(&config()));
    for source in [SourceKind::Camera, SourceKind::SimTruth] {
        let args = CharacterizeArgs {
            config: rig.clone(),
            repeats: 1,
            seed: None,
            json: false,
            source,
            frames: 1,
            mode: Mode::Sustained,
            preset: None,
            primitives: None,
        };
        let err = cli(&args).expect_err("a rig cannot be characterized yet");
        let msg = format!("{err:#}");
        assert!(
            msg.contains("rig config") && msg.contains("simulator"),
            "{msg}"
        );
        if source == SourceKind::Camera {
            assert!(
                msg.contains("daemon") && msg.contains("serial link"),
                "{msg}"
            );
        }
    }
}

#[test]
fn zero_repeats_is_an_error() {
    assert!(run(&config(), sustained(0, 1), &mut SimTruth).is_err());
}

#[test]
#[ignore = "soak: five seeds x 100 primitives through the camera"]
fn seeds_one_to_five_meet_the_paper_through_the_camera() {
    let cfg = config();
    for seed in 1..=5 {
        let r = run(
            &cfg,
            Options {
                repeats: 20,
                seed,
                mode: Mode::Sustained,
            },
            &mut camera(&cfg),
        )
        .expect("runs");
        assert_eq!(r.source, "camera");
        assert_meets_the_paper(&r);
        let vs = r.measurement.vs_truth.as_ref().expect("vs truth");
        assert!(vs.mean_position_error_mm < 2.0, "seed {seed}: {vs:?}");
    }
}
