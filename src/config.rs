//! The TOML configuration: schema, defaults and validation. Each concern owns the
//! type of its own section (in its module); this file joins them into [`Config`],
//! loads files, and turns every parse or validation failure into a [`ConfigError`]
//! that names the file, the line and the key (the helpers for that are in
//! [`crate::toml_source`], below every section).
//!
//! It also runs the checks that need the whole configuration, from the top: the
//! included primitive library against the safety limits ([`load_checked`],
//! [`primitive_store`]) and `check-config` ([`check_file`]). A section never
//! imports [`Config`] back.
//!
//! It must not start anything or touch hardware: loading a config has no effects.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::primitives::validate::{validate_library, PrimitiveStore};
use crate::primitives::PrimitiveLibrary;
use crate::sim::CameraConfig;
use crate::sim::SimSections;
use crate::vision::config::VisionConfig;

pub use crate::tank::TankConfig;
pub use crate::toml_source::{
    find_key_line, line_of_offset, load_toml, parse_toml, section_check, ConfigError,
};

/// The whole configuration file. Each section's type lives with its concern.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub tank: TankConfig,
    /// The serial link to the central board, or `port = "sim"`.
    #[serde(default)]
    pub link: crate::link::LinkConfig,
    /// How the daemon sees: capture, colour classes, floor calibration, pose.
    #[serde(default)]
    pub vision: VisionConfig,
    /// The simulator's camera (renderer): resolution, intrinsics, placement.
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(default)]
    pub http: crate::http::HttpConfig,
    #[serde(default)]
    pub recorder: crate::recorder::RecorderConfig,
    /// The live Foxglove WebSocket server (`[foxglove] listen`; off by default).
    #[serde(default)]
    pub foxglove: crate::foxglove_live::FoxgloveConfig,
    /// Host-side safety limits (`src/safety.rs`).
    #[serde(default)]
    pub safety: crate::safety::SafetyConfig,
    /// Planner choice and its limits (`src/planner.rs`).
    #[serde(default)]
    pub planner: crate::planner::PlannerConfig,
    /// Where the motion-primitive library is (`[primitives] include = "..."`).
    #[serde(default)]
    pub primitives: crate::primitives::PrimitivesSection,
    /// The simulator (`[sim]`): robot physics, link impairments, start pose.
    #[serde(default)]
    pub sim: crate::sim::SimConfig,
    /// Several rigs on one Zenoh network (`src/zenoh.rs`, docs/zenoh.md).
    #[serde(default)]
    pub zenoh: crate::zenoh::ZenohConfig,
    /// The directory of the file this was loaded from; relative paths inside the
    /// config (includes, state files) resolve against it.
    #[serde(skip)]
    pub dir: PathBuf,
    /// The file this was loaded from.
    #[serde(skip)]
    pub file: PathBuf,
}

impl Config {
    /// Loads and validates a configuration file; `BRITTLESTAR_TOKEN`, when set,
    /// replaces `[http] token` (the one place the environment is read for it).
    pub fn load(file: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(file)
            .map_err(|e| ConfigError::new(file, format!("cannot read the file: {e}")))?;
        let mut config = Self::parse(file, &text)?;
        config.http.apply_env();
        Ok(config)
    }

    /// Parses and validates configuration text as if read from `file`.
    pub fn parse(file: &Path, text: &str) -> Result<Config, ConfigError> {
        let mut config: Config = parse_toml(file, text)?;
        config.file = file.to_path_buf();
        config.dir = file
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        config.validate(text)?;
        Ok(config)
    }

    /// A path from the config, resolved against the config file's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.dir.join(path)
        }
    }

    fn validate(&self, text: &str) -> Result<(), ConfigError> {
        section_check(&self.file, text, "tank", self.tank.check())?;
        section_check(&self.file, text, "sim", self.sim.check())?;
        section_check(&self.file, text, "link", self.link.check())?;
        section_check(&self.file, text, "http", self.http.check())?;
        section_check(&self.file, text, "recorder", self.recorder.check())?;
        section_check(&self.file, text, "safety", self.safety.check())?;
        section_check(&self.file, text, "planner", self.planner.check())?;
        section_check(&self.file, text, "zenoh", self.zenoh.check())?;
        Ok(())
    }
}

/// What the simulator reads of a config (it never sees [`Config`] itself).
impl<'a> From<&'a Config> for SimSections<'a> {
    fn from(c: &'a Config) -> Self {
        SimSections {
            sim: &c.sim,
            tank: &c.tank,
            vision: &c.vision,
            camera: &c.camera,
        }
    }
}

/// The primitive library `config` includes (`[primitives] include`, resolved
/// against the config file's directory), structurally checked.
pub fn load_library(config: &Config) -> Result<PrimitiveLibrary, ConfigError> {
    let path = config.resolve(&config.primitives.include);
    PrimitiveLibrary::load(&path).map_err(|mut e| {
        if e.file == path && e.message.starts_with("cannot read") {
            e.message = format!(
                "{} (included by {} as primitives.include)",
                e.message,
                config.file.display()
            );
        }
        e
    })
}

/// The library `config` includes, checked against the config's safety limits:
/// what the daemon, `check-config`, a reload, `characterize`, `sim-bench` and
/// `learn-primitives` use (the one loader and validation, so each refuses a
/// library with the same message).
pub fn load_checked(config: &Config) -> Result<PrimitiveLibrary, ConfigError> {
    let lib = load_library(config)?;
    validate_library(&lib, &config.safety)?;
    Ok(lib)
}

impl Config {
    /// A tool's `--primitives FILE`: the library `file` (relative to the working
    /// directory, as a command-line path is) replaces `[primitives] include`, so
    /// that [`load_checked`] loads and validates it as the daemon would.
    pub fn use_primitives(&mut self, file: &Path) {
        self.primitives.include = if file.is_absolute() {
            file.to_path_buf()
        } else {
            std::env::current_dir()
                .map(|d| d.join(file))
                .unwrap_or_else(|_| file.to_path_buf())
        };
    }
}

/// The daemon's primitive store: the checked library, reloadable from its file
/// against the same safety limits.
pub fn primitive_store(config: &Config) -> Result<PrimitiveStore, ConfigError> {
    let lib = load_checked(config)?;
    let path = config.resolve(&config.primitives.include);
    Ok(PrimitiveStore::new(lib, config.safety.clone(), path))
}

/// `brittlestar check-config FILE`: every section, the included primitive library
/// against the safety limits, and the learned planner's state file when present.
/// Returns a one-line summary.
pub fn check_file(file: &Path) -> Result<String, ConfigError> {
    let config = Config::load(file)?;
    let lib = load_checked(&config)?;
    if let Some(state) = &config.planner.learned_state_file {
        let path = config.resolve(state);
        if path.exists() {
            crate::planner::LearnedModel::load(
                &path,
                &lib.nominal_models(),
                &config.planner.learned,
            )
            .map_err(|e| {
                ConfigError::new(&config.file, e.to_string()).with_key("planner.learned_state_file")
            })?;
        }
    }
    Ok(format!(
        "{}: ok ({} primitives from {}, planner {})",
        file.display(),
        lib.primitives.len(),
        lib.file.display(),
        config.planner.kind.as_str()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn http_config_errors_name_file_line_and_key() {
        let cases = [
            (
                "[http]\nallowed_hosts = [\"lab.local\", \"http://evil/\"]\n",
                "http.allowed_hosts",
                2,
            ),
            (
                "[http]\nmax_connections = 8\nreserved_connections = 8\n",
                "http.reserved_connections",
                3,
            ),
            ("[http]\ntoken = \"a\\u0007b\"\n", "http.token", 2),
            (
                "[http]\nheader_read_timeout_ms = 0\n",
                "http.header_read_timeout_ms",
                2,
            ),
        ];
        for (text, key, line) in cases {
            let e = Config::parse(std::path::Path::new("lab.toml"), text).unwrap_err();
            assert_eq!(e.key.as_deref(), Some(key), "{e}");
            assert_eq!(e.line, Some(line), "{e}");
            assert!(e.to_string().starts_with("lab.toml:"), "{e}");
        }
        let ok = Config::parse(
            std::path::Path::new("lab.toml"),
            "[http]\nallowed_hosts = [\"lab.local\", \"10.0.0.5:8080\"]\nread_requires_token = true\n",
        )
        .unwrap();
        assert_eq!(ok.http.allowed_hosts.len(), 2);
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let text = "[tank]\nmin_m = [0.0, 0.0]\nmax_m = [1.0, 1.0]\nbogus = 3\n";
        let err = Config::parse(Path::new("lab.toml"), text).unwrap_err();
        assert_eq!(err.file, PathBuf::from("lab.toml"));
        assert_eq!(err.line, Some(4), "{err}");
        assert!(err.to_string().contains("bogus"), "{err}");
    }

    #[test]
    fn wrong_type_names_the_key() {
        let text = "[tank]\nmin_m = [0.0, 0.0]\nmax_m = \"big\"\n";
        let err = Config::parse(Path::new("lab.toml"), text).unwrap_err();
        assert_eq!(err.line, Some(3), "{err}");
        assert_eq!(err.key.as_deref(), Some("tank.max_m"), "{err}");
    }

    #[test]
    fn inverted_tank_is_refused_with_its_line() {
        let text = "[tank]\nmin_m = [0.0, 0.0]\nmax_m = [-1.0, 1.0]\n";
        let err = Config::parse(Path::new("lab.toml"), text).unwrap_err();
        assert_eq!(err.line, Some(3), "{err}");
    }

    #[test]
    fn defaults_load_from_an_empty_file() {
        let c = Config::parse(Path::new("/etc/brittlestar/x.toml"), "").unwrap();
        assert_eq!(c.tank, TankConfig::default());
        assert_eq!(
            c.resolve(Path::new("p.toml")),
            PathBuf::from("/etc/brittlestar/p.toml")
        );
    }

    /// The crate's serde derives behind `[safety]`: defaults for what is left
    /// out, unknown keys refused, and `SafetyConfig::check`'s key and line in the
    /// error (what `brittlestar check-config` prints).
    #[test]
    fn the_safety_section_parses_with_defaults_and_names_file_line_and_key() {
        let ok = Config::parse(Path::new("lab.toml"), "[safety]\nmax_on_ms = 2000\n").unwrap();
        assert_eq!(
            ok.safety,
            crate::safety::SafetyConfig {
                max_on_ms: 2000,
                ..crate::safety::SafetyConfig::default()
            }
        );
        let cases = [
            (
                "[safety]\nmin_off_ms = 600\nmax_on = 2000\n",
                None,
                3,
                "max_on",
            ),
            (
                "[safety]\nmin_off_ms = 600\nmax_on_ms = 9000\n",
                Some("safety.max_on_ms"),
                3,
                "the robot's own limit",
            ),
            (
                "[safety]\nmax_duty_percent = 0.0\n",
                Some("safety.max_duty_percent"),
                2,
                "(0, 100]",
            ),
        ];
        for (text, key, line, words) in cases {
            let e = Config::parse(Path::new("lab.toml"), text).unwrap_err();
            if key.is_some() {
                assert_eq!(e.key.as_deref(), key, "{e}");
            }
            assert_eq!(e.line, Some(line), "{e}");
            let shown = e.to_string();
            assert!(
                shown.starts_with("lab.toml:") && shown.contains(words),
                "{shown}"
            );
        }
    }

    /// Every primitive library that ships in `config/` passes the checks the
    /// daemon applies (`load_checked` against `config/sim.toml`'s and
    /// `config/hardware.toml`'s `[safety]`), so a lab can include any of them.
    #[test]
    fn every_shipped_library_passes_the_daemons_checks() {
        let mut libraries: Vec<std::path::PathBuf> = std::fs::read_dir("config")
            .expect("config/ is readable")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("primitives") && n.ends_with(".toml"))
            })
            .collect();
        libraries.sort();
        assert!(libraries.len() >= 4, "{libraries:?}");
        for base in ["config/sim.toml", "config/hardware.toml"] {
            let mut config = Config::load(Path::new(base)).expect("the config loads");
            for lib in &libraries {
                config.use_primitives(lib);
                let checked = load_checked(&config);
                assert!(
                    checked.is_ok(),
                    "{} with {base}: {checked:?}",
                    lib.display()
                );
            }
        }
    }

    /// `[sim.robot]` takes a robot written down (what `fit-sim` writes): the
    /// limb strengths and drift bias as given, and its errors name file, line
    /// and key like every other section's.
    #[test]
    fn an_explicit_sim_robot_loads_and_its_errors_name_file_line_and_key() {
        let text = "[sim]\nseed = 3\n[sim.robot]\nsweep_gain_rad = 0.7\n\
                    limb_strengths = [1.1, 0.9, 1.0, 0.95, 1.05]\ndrift_bias_rad_per_m = -0.1\n\
                    [sim.robot.sma]\nconvection_w_m2_k = 900.0\n";
        let c = Config::parse(Path::new("fitted.toml"), text).unwrap();
        assert_eq!(
            c.sim.robot.limb_strengths,
            Some([1.1, 0.9, 1.0, 0.95, 1.05])
        );
        assert_eq!(c.sim.robot.drift_bias_rad_per_m, Some(-0.1));
        assert_eq!(c.sim.robot.sma.convection_w_m2_k, 900.0);
        let cases = [
            (
                "[sim.robot]\nfriction_mu = 0.6\nlimb_strengths = [1.0, 1.0, 0.0, 1.0, 1.0]\n",
                Some("sim.robot.limb_strengths"),
                3,
                "limb_strengths[2] = 0",
            ),
            (
                "[sim.robot]\nlimb_strengths = [1.0, 1.0]\n",
                None,
                2,
                "limb_strengths",
            ),
            (
                "[sim]\nseed = 1\n[sim.robot]\nfriction_mu = -0.6\n",
                Some("sim.robot.friction_mu"),
                4,
                "must be positive",
            ),
            ("[sim]\nstep_ms = 50\n", Some("sim.step_ms"), 2, "1..=20"),
        ];
        for (text, key, line, words) in cases {
            let e = Config::parse(Path::new("fitted.toml"), text).unwrap_err();
            if key.is_some() {
                assert_eq!(e.key.as_deref(), key, "{e}");
            }
            assert_eq!(e.line, Some(line), "{e}");
            let shown = e.to_string();
            assert!(
                shown.starts_with("fitted.toml:") && shown.contains(words),
                "{shown}"
            );
        }
    }
}
