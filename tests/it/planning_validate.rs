//! Every load-time validation rule of the primitive library against the safety
//! limits, each refused with file, line, primitive and step; `check-config` exit
//! codes; and the reloadable store (refused while busy, old library kept on error).

use std::path::{Path, PathBuf};

use brittlestar::config::Config;
use brittlestar::primitives::validate::{check_library, validate_library, ReloadError};
use brittlestar::primitives::PrimitiveLibrary;
use brittlestar::safety::SafetyConfig;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bs-validate-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A one-primitive library: `steps` are (id, actuators, start, duration).
fn library_text(steps: &[(&str, &[&str], u32, u32)], settle_ms: u32) -> String {
    let mut s = format!(
        "[timing]\nlease_margin_ms = 200\nrenew_every_ms = 1000\n\n[template]\nsettle_ms = {settle_ms}\n\n\
         [[primitives]]\nname = \"lead0\"\nleader = 0\nr_m = 0.05\nphi_deg = 90.0\n"
    );
    for (id, acts, start, dur) in steps {
        let acts: Vec<String> = acts.iter().map(|a| format!("\"{a}\"")).collect();
        s.push_str(&format!(
            "\n[[primitives.add]]\nid = \"{id}\"\nactuators = [{}]\nstart_ms = {start}\nduration_ms = {dur}\n",
            acts.join(", ")
        ));
    }
    s
}

fn parse(text: &str) -> PrimitiveLibrary {
    PrimitiveLibrary::parse(Path::new("lib.toml"), text).expect("structurally valid")
}

/// Why the library `text` is refused under the default limits.
fn refusal(text: &str) -> brittlestar::toml_source::ConfigError {
    validate_library(&parse(text), &SafetyConfig::default()).expect_err("refused")
}

/// The library `text` passes the default limits.
fn accept(text: &str) {
    if let Err(e) = validate_library(&parse(text), &SafetyConfig::default()) {
        panic!("refused: {e}");
    }
}

/// `brittlestar check-config CFG`, run.
fn check_config(cfg: &Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .args(["check-config", cfg.to_str().expect("a UTF-8 path")])
        .output()
        .expect("brittlestar runs")
}

/// The 1-based line of the `id = "<id>"` of an added step.
fn line_of_step(text: &str, id: &str) -> usize {
    let needle = format!("id = \"{id}\"");
    text.lines().position(|l| l.trim() == needle).unwrap() // the [[primitives.add]] header is one above
}

#[test]
fn the_stock_library_passes_the_default_limits() {
    let lib = PrimitiveLibrary::load(Path::new("config/primitives.toml")).unwrap();
    let errors = check_library(&lib, &SafetyConfig::default());
    assert!(errors.is_empty(), "{errors:#?}");
}

#[test]
fn an_sma_held_on_past_its_limit_is_refused_with_file_line_primitive_and_step() {
    let text = library_text(
        &[
            ("ok", &["limb1.press"], 0, 500),
            ("long-hold", &["limb2.press"], 0, 2600),
        ],
        900,
    );
    let err = refusal(&text);
    let msg = err.to_string();
    assert_eq!(err.file, PathBuf::from("lib.toml"));
    assert_eq!(err.line, Some(line_of_step(&text, "long-hold")), "{msg}");
    assert!(msg.contains("primitive `lead0`"), "{msg}");
    assert!(msg.contains("step `long-hold`"), "{msg}");
    assert!(
        msg.contains("limb2.press") && msg.contains("max_on_ms"),
        "{msg}"
    );
}

#[test]
fn touching_steps_count_as_one_on_period() {
    // 1500 + 1500 ms back to back on one spring: one 3000 ms period.
    let text = library_text(
        &[
            ("a", &["limb1.lift"], 0, 1500),
            ("b", &["limb1.lift"], 1500, 1500),
        ],
        900,
    );
    let errors = check_library(&parse(&text), &SafetyConfig::default());
    let err = errors
        .iter()
        .find(|e| e.to_string().contains("max_on_ms"))
        .expect("an on-time error");
    assert!(err.to_string().contains("3000 ms continuously"), "{err}");
    assert_eq!(err.line, Some(line_of_step(&text, "b")), "{err}");
}

#[test]
fn re_heating_within_min_off_is_refused() {
    let text = library_text(
        &[
            ("a", &["limb1.lift"], 0, 500),
            ("again", &["limb1.lift"], 800, 500),
        ],
        3000,
    );
    let err = refusal(&text);
    assert_eq!(err.line, Some(line_of_step(&text, "again")), "{err}");
    assert!(
        err.to_string().contains("min_off_ms") && err.to_string().contains("step `again`"),
        "{err}"
    );
    // 600 ms off is enough.
    let text = library_text(
        &[
            ("a", &["limb1.lift"], 0, 500),
            ("again", &["limb1.lift"], 1100, 500),
        ],
        3000,
    );
    accept(&text);
}

#[test]
fn too_many_simultaneous_springs_are_refused() {
    let nine: &[&str] = &[
        "limb0.lift",
        "limb0.press",
        "limb1.lift",
        "limb1.press",
        "limb2.lift",
        "limb2.press",
        "limb3.lift",
        "limb3.press",
    ];
    let text = library_text(
        &[
            ("eight", nine, 0, 500),
            ("ninth", &["limb4.lift"], 100, 300),
        ],
        900,
    );
    let err = refusal(&text);
    assert_eq!(err.line, Some(line_of_step(&text, "ninth")), "{err}");
    assert!(err.to_string().contains("max_simultaneous"), "{err}");
}

#[test]
fn a_duty_cycle_over_the_limit_is_refused() {
    // 2000 ms on (+200 ms lease margin), 600 ms off, back to back: 85 % > 70 %.
    let text = library_text(&[("hot", &["limb3.cw"], 0, 2000)], 600);
    let err = refusal(&text);
    assert_eq!(err.line, Some(line_of_step(&text, "hot")), "{err}");
    assert!(err.to_string().contains("max_duty_percent"), "{err}");
    // A longer rest brings it under.
    let text = library_text(&[("hot", &["limb3.cw"], 0, 2000)], 3000);
    accept(&text);
}

#[test]
fn leases_longer_than_allowed_are_refused_at_the_timing_line() {
    let dir = temp_dir("lease");
    let path = dir.join("lib.toml");
    let text = library_text(&[("a", &["limb1.lift"], 0, 500)], 900)
        .replace("renew_every_ms = 1000", "renew_every_ms = 1900");
    std::fs::write(&path, &text).unwrap();
    let lib = PrimitiveLibrary::load(&path).unwrap();
    let err = validate_library(&lib, &SafetyConfig::default()).unwrap_err();
    assert_eq!(err.line, Some(3), "{err}");
    assert!(err.to_string().contains("max_lease_ms"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_loader_refuses_unknown_actuators_and_overlaps() {
    // Structural rules live in the loader; they must name file and line too.
    let text = library_text(&[("bad", &["limb7.press"], 0, 500)], 900);
    let err = PrimitiveLibrary::parse(Path::new("lib.toml"), &text).unwrap_err();
    assert!(err.line.is_some(), "{err}");
    let text = library_text(
        &[
            ("a", &["limb1.lift"], 0, 500),
            ("b", &["limb1.lift"], 400, 500),
        ],
        900,
    );
    let err = PrimitiveLibrary::parse(Path::new("lib.toml"), &text).unwrap_err();
    assert!(
        err.line.is_some() && err.to_string().contains("overlap"),
        "{err}"
    );
}

fn write_config(dir: &Path, lib_text: &str, extra: &str) -> PathBuf {
    std::fs::write(dir.join("prims.toml"), lib_text).unwrap();
    let cfg = dir.join("lab.toml");
    std::fs::write(
        &cfg,
        format!("[primitives]\ninclude = \"prims.toml\"\n{extra}"),
    )
    .unwrap();
    cfg
}

#[test]
fn check_config_exits_0_or_2_and_names_the_step() {
    let dir = temp_dir("cli");
    let good = library_text(&[("a", &["limb1.lift"], 0, 500)], 900);
    let cfg = write_config(&dir, &good, "");
    let out = check_config(&cfg);
    crate::daemon_common::assert_exit(&out, 0);

    let bad = library_text(&[("long-hold", &["limb1.lift"], 0, 2900)], 900);
    let cfg = write_config(&dir, &bad, "");
    let out = check_config(&cfg);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    let line = line_of_step(&bad, "long-hold");
    assert!(err.contains(&format!("prims.toml:{line}")), "{err}");
    assert!(err.contains("lead0") && err.contains("long-hold"), "{err}");

    // A host limit looser than the robot's is refused with its line.
    let cfg = write_config(&dir, &good, "\n[safety]\nmax_on_ms = 9000\n");
    let out = check_config(&cfg);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("lab.toml:5") && err.contains("safety.max_on_ms"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_shipped_config_is_valid() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_brittlestar"))
        .args(["check-config", "config/sim.toml"])
        .output()
        .unwrap();
    crate::daemon_common::assert_exit(&out, 0);
}

#[test]
fn reload_is_refused_while_running_and_keeps_the_old_library_on_error() {
    let dir = temp_dir("store");
    let good = library_text(&[("a", &["limb1.lift"], 0, 500)], 900);
    let cfg_path = write_config(&dir, &good, "");
    let config = Config::load(&cfg_path).unwrap();
    let store = brittlestar::config::primitive_store(&config).unwrap();
    let before = store.library();

    // Busy: refused.
    let guard = store.begin_run().unwrap();
    assert!(store.begin_run().is_none());
    assert!(matches!(store.reload_default(), Err(ReloadError::Busy)));
    drop(guard);

    // Invalid: refused, old library kept.
    std::fs::write(
        dir.join("prims.toml"),
        library_text(&[("a", &["limb1.lift"], 0, 2900)], 900),
    )
    .unwrap();
    let err = store.reload_default().unwrap_err();
    assert!(matches!(err, ReloadError::Invalid(_)), "{err}");
    assert_eq!(*store.library(), *before);
    assert!(!store.is_busy());

    // Valid: swapped.
    std::fs::write(
        dir.join("prims.toml"),
        library_text(&[("a", &["limb1.lift"], 0, 450)], 900),
    )
    .unwrap();
    let new = store.reload_default().unwrap();
    assert_eq!(new.primitives[0].steps[0].duration_ms, 450);
    assert_eq!(store.library().primitives[0].steps[0].duration_ms, 450);
    std::fs::remove_dir_all(&dir).unwrap();
}
