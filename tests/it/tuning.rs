//! The colour tuning over HTTP (`POST /tune-colors`, `GET /tune-colors/pixel`,
//! `GET /tune-colors/frame.png`) against the real daemon on the simulator, with a
//! token: a box around the red floor marker yields thresholds with which the
//! library's tracker finds that marker, alone, within 1 px of where the floor
//! calibration puts it; every bad request gets its 4xx JSON error.
//!
//! Also what `browser_page::tuning_panel_against_sim_daemon` shares: where a
//! floor marker is on the frame, and the check of a proposal on a raw frame.

use std::net::SocketAddr;

use brittlestar::vision::config::{ColorClassConfig, TrackerConfig};
use brittlestar::vision::tracker::Tracker;
use opencv::prelude::*;
use serde_json::Value;

use crate::daemon_common::{http, temp_dir, test_config, wait_ready, Reply};

/// The red floor marker of config/sim.toml (`north_west`), world metres.
pub const RED_MARKER_M: (f64, f64) = (-0.42, 0.22);

/// A patch of bare floor between the north-west and the north marker, away
/// from the robot's start.
pub const BARE_FLOOR_M: (f64, f64) = (-0.22, 0.2);

/// The pixel of world point `(x, y)` on the floor, from `/status`'s
/// `calibration.image_from_world` (the sim's lens is ideal).
pub fn floor_px(status: &Value, (x, y): (f64, f64)) -> (f64, f64) {
    let h = &status["calibration"]["image_from_world"];
    let m = |r: usize, c: usize| {
        h[r][c]
            .as_f64()
            .unwrap_or_else(|| panic!("no homography: {status}"))
    };
    let w = m(2, 0) * x + m(2, 1) * y + m(2, 2);
    (
        (m(0, 0) * x + m(0, 1) * y + m(0, 2)) / w,
        (m(1, 0) * x + m(1, 1) * y + m(1, 2)) / w,
    )
}

/// `GET /tune-colors/frame.png`, decoded: (BGR pixels, width, height).
pub async fn raw_frame(addr: SocketAddr, extra: &str) -> (Vec<u8>, i32, i32) {
    let r = http(addr, "GET", "/tune-colors/frame.png", None, extra).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.headers.contains("image/png"), "{}", r.headers);
    let m = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&r.body),
        opencv::imgcodecs::IMREAD_COLOR,
    )
    .expect("the frame decodes");
    let bgr = m.data_bytes().expect("continuous").to_vec();
    (bgr, m.cols(), m.rows())
}

/// Runs the library's tracker with the proposed thresholds (a proposal's JSON
/// from `POST /tune-colors`) over the whole frame and returns every blob it
/// finds (up to 16): `(x, y, area)`.
pub fn track_with(proposal: &Value, bgr: &[u8], w: i32, h: i32) -> Vec<(f64, f64, u32)> {
    let u8_of = |k: &str| {
        proposal[k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k}: {proposal}")) as u8
    };
    let mut class = ColorClassConfig::new("tuned", u8_of("hue_min"), u8_of("hue_max"), 16);
    class.sat_min = u8_of("sat_min");
    class.val_min = u8_of("val_min");
    class.min_area_px = proposal["min_area_px"].as_u64().unwrap() as u32;
    class.max_area_px = proposal["max_area_px"].as_u64().unwrap() as u32;
    class.min_roundness = proposal["min_roundness"].as_f64().unwrap();
    let cfg = TrackerConfig {
        grid_step_px: 1,
        lut_bits: 8,
        ..TrackerConfig::default()
    };
    let mut t = Tracker::new(std::slice::from_ref(&class), &cfg);
    t.process_bgr(bgr, w, h)
        .get("tuned")
        .iter()
        .map(|b| (b.x_px, b.y_px, b.area_px))
        .collect()
}

/// The proposal tracks the marker at `at`: one blob, within 1 px of it.
pub fn assert_tracks(proposal: &Value, bgr: &[u8], w: i32, h: i32, at: (f64, f64)) {
    let blobs = track_with(proposal, bgr, w, h);
    assert_eq!(
        blobs.len(),
        1,
        "the proposal must find that marker and nothing else: {blobs:?} ({proposal})"
    );
    let (x, y, _) = blobs[0];
    let d = (x - at.0).hypot(y - at.1);
    println!(
        "tracked with hue {}..{} S>={} V>={}: ({x:.3}, {y:.3}), {d:.3} px from ({:.3}, {:.3})",
        proposal["hue_min"],
        proposal["hue_max"],
        proposal["sat_min"],
        proposal["val_min"],
        at.0,
        at.1
    );
    assert!(
        d <= 1.0,
        "found at ({x:.2}, {y:.2}), {d:.2} px from the marker at ({:.2}, {:.2})",
        at.0,
        at.1
    );
}

fn error_of(r: &Reply) -> String {
    r.json()["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no JSON error: {:?}", String::from_utf8_lossy(&r.body)))
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_box_around_a_marker_yields_thresholds_that_track_it() {
    let rec = temp_dir("tuning");
    let mut cfg = test_config(&rec);
    cfg.http.token = Some("tune".into());
    let daemon = brittlestar::daemon::start(cfg, "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = daemon.addr();
    let auth = "authorization: Bearer tune\r\n";
    let status = wait_ready(addr).await;
    let (mx, my) = floor_px(&status, RED_MARKER_M);
    let (bx, by) = (mx.round() as i64 - 14, my.round() as i64 - 14);
    let body = format!(r#"{{"box":{{"x":{bx},"y":{by},"w":29,"h":29}},"class":"marker_red"}}"#);

    // A POST, so the token and the cross-site check apply.
    let r = http(addr, "POST", "/tune-colors", Some(body.as_bytes()), "").await;
    assert_eq!(r.status, 401, "{}", error_of(&r));
    let cross = format!("{auth}origin: http://evil.example\r\n");
    let r = http(addr, "POST", "/tune-colors", Some(body.as_bytes()), &cross).await;
    assert_eq!(r.status, 403, "{}", error_of(&r));

    let r = http(addr, "POST", "/tune-colors", Some(body.as_bytes()), auth).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let p = r.json();
    assert_eq!(p["class"], "marker_red");
    // Red: the range wraps through hue 0.
    assert!(p["hue_min"].as_u64() > p["hue_max"].as_u64(), "{p}");
    let toml = p["toml"].as_str().unwrap();
    assert!(
        toml.contains("name = \"marker_red\"")
            && toml.contains(&format!("hue_min = {}", p["hue_min"])),
        "{toml}"
    );
    let (w, h) = (
        p["width_px"].as_i64().unwrap(),
        p["height_px"].as_i64().unwrap(),
    );
    assert_eq!((w, h), (640, 480));

    // The tracker with those thresholds, on the raw frame: the red marker alone.
    let (bgr, fw, fh) = raw_frame(addr, "").await;
    assert_eq!((fw as i64, fh as i64), (w, h));
    assert_tracks(&p, &bgr, fw, fh, (mx, my));

    // One pixel: the marker's centre is red and saturated.
    let q = format!("/tune-colors/pixel?x={}&y={}", mx.round(), my.round());
    let r = http(addr, "GET", &q, None, "").await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let px = r.json();
    let hue = px["hsv"][0].as_u64().unwrap();
    assert!(
        !(10..=170).contains(&hue) && px["hsv"][1].as_u64().unwrap() > 100,
        "{px}"
    );

    // Refusals, each a 4xx JSON error that says what is wrong; bare floor
    // yields no thresholds at all.
    let (fx, fy) = floor_px(&status, BARE_FLOOR_M);
    let floor = format!(
        r#"{{"box":{{"x":{},"y":{},"w":16,"h":16}}}}"#,
        fx.round() as i64 - 8,
        fy.round() as i64 - 8
    );
    let bad: &[(&str, u16, &str)] = &[
        (
            r#"{"box":{"x":630,"y":470,"w":20,"h":20}}"#,
            422,
            "leaves the 640x480",
        ),
        (&floor, 422, "saturated"),
        (r#"{"box":{"x":1,"y":1,"w":0,"h":5}}"#, 400, "empty"),
        (
            r#"{"box":{"x":1,"y":1,"w":5,"h":5},"colour":"x"}"#,
            400,
            "unknown field",
        ),
        (
            r#"{"box":{"x":1,"y":1,"w":5,"h":5},"class":"a\"b"}"#,
            400,
            "class name",
        ),
        (r#"{"box":[1,2,3,4]}"#, 400, "objects"),
        ("", 400, "EOF"),
    ];
    for (body, code, needle) in bad {
        let r = http(addr, "POST", "/tune-colors", Some(body.as_bytes()), auth).await;
        let e = error_of(&r);
        assert_eq!(r.status, *code, "{body}: {e}");
        assert!(e.contains(needle), "{body}: {e}");
    }
    for (q, code, needle) in [
        ("/tune-colors/pixel?x=640&y=0", 422, "outside"),
        ("/tune-colors/pixel?x=1", 400, "y"),
        ("/tune-colors/pixel?x=-1&y=0", 400, "x"),
    ] {
        let r = http(addr, "GET", q, None, "").await;
        let e = error_of(&r);
        assert_eq!(r.status, code, "{q}: {e}");
        assert!(e.contains(needle), "{q}: {e}");
    }
    let out = daemon.wait(async {}).await;
    assert_eq!(out, brittlestar::daemon::Outcome::Clean);
}
