//! What every fuzz target checks on arbitrary input, as plain functions that panic
//! when a property fails: the cargo-fuzz targets (`fuzz/fuzz_targets/*.rs`, nightly
//! and libFuzzer) call them on generated inputs, and `tests/it/fuzz_corpus.rs`
//! (stable, in `make test`) calls them on every file of `fuzz/corpus/`, so the
//! corpus and every crash found stay regression tests without a nightly toolchain.
//!
//! Beyond "no panic", each check states what the parser promises: an HTTP body is
//! accepted only inside the limits the daemon documents and is otherwise refused
//! with a 4xx; a TOML or experiment file is refused with an error that names the
//! file (and a line that exists); a library that passes the daemon's checks is
//! never clipped by the safety supervisor when one of its primitives plays from
//! cold. It must not touch the network, the disk or a clock: a check is a pure
//! function of its input.

use std::path::Path;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use brittlestar::config::Config;
use brittlestar::control::GoalSpec;
use brittlestar::experiment::ExperimentFile;
use brittlestar::http::{goals, tuning};
use brittlestar::pilot::{Event, Mission, PilotSettings};
use brittlestar::primitives::validate::validate_library;
use brittlestar::primitives::PrimitiveLibrary;
use brittlestar::recorder::RawImage;
use brittlestar::safety::{SafetyConfig, SafetySupervisor};
use brittlestar_protocol::{encode_vec, ChunkRx, Decoder};

/// The shipped simulator config, as the daemon would load it.
fn shipped() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| {
        Config::parse(
            Path::new("config/sim.toml"),
            include_str!("../../config/sim.toml"),
        )
        .expect("the shipped config/sim.toml loads")
    })
}

/// Text of at most 256 KiB, as the loaders would read it (UTF-8 or refused).
fn text(data: &[u8]) -> Option<&str> {
    if data.len() > 256 * 1024 {
        return None;
    }
    std::str::from_utf8(data).ok()
}

fn tag_ok(t: &str) -> bool {
    (1..=64).contains(&t.len())
        && t.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-'))
}

/// `PUT /goal`: a point inside the tank with a valid tag, or a 4xx.
pub fn goal(data: &[u8]) {
    let tank = shipped().tank.floor();
    match goals::parse_tagged_goal(data, &tank) {
        Ok((spec, tag)) => {
            if let GoalSpec::Point { x_m, y_m } = spec {
                assert!(x_m.is_finite() && y_m.is_finite());
                assert!(tank.contains(brittlestar::geometry::Vec2::new(x_m, y_m)));
            }
            if let Some(t) = tag {
                assert!(tag_ok(&t), "accepted tag {t:?}");
            }
        }
        Err(e) => assert!(e.status.is_client_error(), "{} {}", e.status, e.message),
    }
    // The transports' shared validation (Zenoh's goal key uses it alone).
    if let Err(e) = brittlestar::control::parse_goal_body(data, &tank) {
        assert!((400..500).contains(&e.status), "{} {}", e.status, e.message);
    }
}

/// `PUT /mission`: parsed, then checked by the mission as the pilot does; accepted
/// only with every waypoint reachable and finite, else a 4xx.
pub fn mission(data: &[u8]) {
    let m = match goals::parse_mission(data) {
        Ok(m) => m,
        Err(e) => {
            assert!(e.status.is_client_error(), "{} {}", e.status, e.message);
            return;
        }
    };
    if let Some(t) = &m.tag {
        assert!(tag_ok(t), "accepted tag {t:?}");
    }
    let limits = PilotSettings::from_config(shipped()).limits;
    let reachable = limits
        .reachable
        .expect("the daemon's limits have a reachable area");
    let mut mission = Mission::with_limits(limits);
    let event = Event::SetMission {
        waypoints: m.waypoints.clone(),
        looped: m.looped,
        tag: m.tag.clone(),
    };
    match mission.decide(event, Instant::now()) {
        Ok(_) => {
            assert!(!m.waypoints.is_empty() && m.waypoints.len() <= limits.max_waypoints);
            for w in &m.waypoints {
                assert!(w.x_m.is_finite() && w.y_m.is_finite() && w.dwell_s.is_finite());
                assert!(reachable.contains(brittlestar::geometry::Vec2::new(w.x_m, w.y_m)));
                if let Some(tol) = w.tolerance_m {
                    assert!(
                        tol.is_finite() && tol >= limits.tolerance_m,
                        "tolerance {tol}"
                    );
                }
            }
        }
        Err(e) => assert!((400..500).contains(&e.http_status()), "{e}"),
    }
}

/// A 64x48 frame: grey floor, a saturated red disc at (40, 20).
fn frame() -> &'static RawImage {
    static FRAME: OnceLock<RawImage> = OnceLock::new();
    FRAME.get_or_init(|| {
        let (w, h) = (64u32, 48u32);
        let mut bgr = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as i32 - 40, y as i32 - 20);
                if dx * dx + dy * dy <= 36 {
                    bgr.extend_from_slice(&[30, 30, 220]);
                } else {
                    bgr.extend_from_slice(&[120, 120, 120]);
                }
            }
        }
        RawImage {
            width: w,
            height: h,
            bgr,
        }
    })
}

/// `POST /tune-colors`: parsed, then proposed on a frame as the handler does;
/// every refusal is a 4xx (the frame is well formed, so a 500 is a bug).
pub fn tune(data: &[u8]) {
    let req = match tuning::parse_request(data) {
        Ok(r) => r,
        Err(e) => {
            assert!(e.status.is_client_error(), "{} {}", e.status, e.message);
            return;
        }
    };
    match tuning::propose(&req, frame()) {
        Ok(p) => {
            let b = req.bbox;
            let (x, y) = (f64::from(b.x), f64::from(b.y));
            assert!(p.x_px.is_finite() && p.y_px.is_finite());
            assert!(
                p.x_px >= x - 0.5 && p.x_px <= x + f64::from(b.w) + 0.5,
                "{p:?} {b:?}"
            );
            assert!(
                p.y_px >= y - 0.5 && p.y_px <= y + f64::from(b.h) + 0.5,
                "{p:?} {b:?}"
            );
            assert!(p.class.hue_min <= 179 && p.class.hue_max <= 179);
        }
        Err(e) => {
            let e = tuning::tune_error(e);
            assert!(e.status.is_client_error(), "{} {}", e.status, e.message);
        }
    }
}

/// A loader error: it names the file and, when it gives a line, one that exists.
fn names_file(file: &Path, text: &str, e: &brittlestar::toml_source::ConfigError) {
    assert_eq!(e.file, file, "{e}");
    assert!(e.to_string().contains(&file.display().to_string()), "{e}");
    if let Some(line) = e.line {
        assert!(
            line >= 1 && line <= text.lines().count().max(1) + 1,
            "line {line}: {e}"
        );
    }
}

/// The daemon's config loader (`Config::parse`, what `run` and `check-config`
/// read).
pub fn config(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let file = Path::new("fuzz/brittlestar.toml");
    match Config::parse(file, t) {
        Ok(c) => {
            assert!(c.tank.floor().min.x < c.tank.floor().max.x);
            assert!(c.safety.check().is_ok());
        }
        Err(e) => names_file(file, t, &e),
    }
}

/// A primitive library: parsed, then checked against the shipped safety limits;
/// one that passes plays every primitive from cold through the supervisor with
/// nothing clipped and never more than the limits allow.
pub fn primitives(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let file = Path::new("fuzz/primitives.toml");
    let lib = match PrimitiveLibrary::parse(file, t) {
        Ok(lib) => lib,
        Err(e) => return names_file(file, t, &e),
    };
    let limits: &SafetyConfig = &shipped().safety;
    if let Err(e) = validate_library(&lib, limits) {
        return names_file(file, t, &e);
    }
    for p in &lib.primitives {
        let mut sup = SafetySupervisor::new(limits.clone());
        for c in p.schedule() {
            let now = Duration::from_millis(u64::from(c.t_ms));
            sup.pose_seen(now);
            sup.link_heard(now);
            let d = sup.filter(now, c.mask, c.lease_ms);
            assert!(
                d.clipped.is_empty(),
                "{}: a checked library clipped at {} ms: {:?}",
                p.name,
                c.t_ms,
                d.trips
            );
            assert!(c.mask.count() <= u32::from(limits.max_simultaneous));
        }
    }
}

/// An experiment file (`brittlestar experiment FILE`).
pub fn experiment(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let file = Path::new("fuzz/experiment.toml");
    match ExperimentFile::parse(file, t) {
        Ok(x) => {
            assert!(!x.trials.is_empty());
            assert!(x.trials.iter().all(|t| (1..=1000).contains(&t.repeats)));
        }
        Err(e) => assert!(format!("{e:#}").contains("fuzz/experiment.toml"), "{e:#}"),
    }
}

/// The streaming `Decoder` and the BLE `ChunkRx`, on arbitrary bytes in arbitrary
/// chunking (the first byte sets the chunk size): counters that add up, and no
/// frame that is not present, byte for byte, in the input.
pub fn decoder(data: &[u8]) {
    let Some((&cut, bytes)) = data.split_first() else {
        return;
    };
    let step = usize::from(cut % 64) + 1;

    // As a serial stream.
    let mut d = Decoder::new();
    let mut outcomes = 0u32;
    for piece in bytes.chunks(step) {
        for r in d.push(piece) {
            outcomes += 1;
            if let Ok(f) = r {
                let enc = encode_vec(&f);
                assert!(bytes.windows(enc.len()).any(|w| w == enc.as_slice()));
            }
        }
    }
    let s = d.stats();
    assert_eq!(s.bytes as usize, bytes.len());
    assert_eq!(s.frames + s.errors(), outcomes);

    // As BLE chunks (each piece a chunk: header byte, then stream bytes). A
    // frame may only come from bytes carried in the chunks, in order.
    let mut rx = ChunkRx::new();
    let mut d = Decoder::new();
    let mut carried = Vec::new();
    for chunk in bytes.chunks(step) {
        carried.extend_from_slice(chunk.get(1..).unwrap_or(&[]));
        for f in rx.feed(chunk, &mut d).flatten() {
            let enc = encode_vec(&f);
            assert!(carried.windows(enc.len()).any(|w| w == enc.as_slice()));
        }
    }
}
