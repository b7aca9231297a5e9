//! The TOML configuration: schema, defaults and validation. Each concern owns the
//! type of its own section (in its module); this file joins them into [`Config`],
//! loads files, and turns every parse or validation failure into a [`ConfigError`]
//! that names the file, the line and the key.
//!
//! It must not start anything or touch hardware: loading a config has no effects.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::geometry::{Rect, Vec2};
use crate::sim::camera::CameraConfig;
use crate::vision::config::VisionConfig;

/// A configuration problem a person can act on: which file, which line, which key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}", self.render())]
pub struct ConfigError {
    pub file: PathBuf,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// Dotted key path (`vision.classes[2].hue_min`), when known.
    pub key: Option<String>,
    pub message: String,
}

impl ConfigError {
    pub fn new(file: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            line: None,
            key: None,
            message: message.into(),
        }
    }

    pub fn at_line(mut self, line: usize) -> Self {
        self.line = Some(line);
        self
    }

    pub fn with_key(mut self, key: impl Into<String>) -> Self {
        self.key = Some(key.into());
        self
    }

    fn render(&self) -> String {
        let mut s = self.file.display().to_string();
        if let Some(line) = self.line {
            s.push_str(&format!(":{line}"));
        }
        if let Some(key) = &self.key {
            s.push_str(&format!(": key `{key}`"));
        }
        s.push_str(": ");
        s.push_str(&self.message);
        s
    }
}

/// 1-based line number of a byte offset in `text`.
pub fn line_of_offset(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// 1-based line of the first line that assigns `key` (its last dotted segment) at or
/// after the table header `[table]`, for validation errors raised after parsing.
/// Returns `None` when the key cannot be found textually.
pub fn find_key_line(text: &str, table: Option<&str>, key: &str) -> Option<usize> {
    let mut in_table = table.is_none();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.starts_with('[') {
            let name = line.trim_matches(|c| c == '[' || c == ']').trim();
            in_table = table.is_none_or(|t| t == name);
            continue;
        }
        if in_table {
            if let Some((k, _)) = line.split_once('=') {
                if k.trim().trim_matches('"') == key {
                    return Some(i + 1);
                }
            }
        }
    }
    None
}

/// Deserialises `text` (the contents of `file`) into `T`, mapping errors to
/// file, line and key.
pub fn parse_toml<T: for<'de> Deserialize<'de>>(file: &Path, text: &str) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| toml_error(file, text, &e, None))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let key = (path != "." && !path.is_empty()).then_some(path);
        toml_error(file, text, e.inner(), key)
    })
}

fn toml_error(file: &Path, text: &str, e: &toml::de::Error, key: Option<String>) -> ConfigError {
    let mut err = ConfigError::new(file, e.message().trim().to_string());
    if let Some(span) = e.span() {
        err = err.at_line(line_of_offset(text, span.start));
    }
    if let Some(key) = key {
        err = err.with_key(key);
    }
    err
}

/// Reads and parses a TOML file into `T`.
pub fn load_toml<T: for<'de> Deserialize<'de>>(file: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(file)
        .map_err(|e| ConfigError::new(file, format!("cannot read the file: {e}")))?;
    parse_toml(file, &text)
}

/// The tank: the floor rectangle in the world frame, in metres.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TankConfig {
    /// Floor corners `[x_m, y_m]` (world frame, origin where the floor markers say).
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
}

impl Default for TankConfig {
    fn default() -> Self {
        // A 1.0 m x 0.6 m tank centred on the world origin.
        Self {
            min_m: [-0.5, -0.3],
            max_m: [0.5, 0.3],
        }
    }
}

impl TankConfig {
    pub fn floor(&self) -> Rect {
        Rect {
            min: Vec2::new(self.min_m[0], self.min_m[1]),
            max: Vec2::new(self.max_m[0], self.max_m[1]),
        }
    }
}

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
    /// The directory of the file this was loaded from; relative paths inside the
    /// config (includes, state files) resolve against it.
    #[serde(skip)]
    pub dir: PathBuf,
    /// The file this was loaded from.
    #[serde(skip)]
    pub file: PathBuf,
}

impl Config {
    /// Loads and validates a configuration file.
    pub fn load(file: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(file)
            .map_err(|e| ConfigError::new(file, format!("cannot read the file: {e}")))?;
        Self::parse(file, &text)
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
        let t = &self.tank;
        let ok = t.min_m.iter().chain(&t.max_m).all(|v| v.is_finite())
            && t.max_m[0] > t.min_m[0]
            && t.max_m[1] > t.min_m[1];
        if !ok {
            let mut e = ConfigError::new(
                &self.file,
                "the tank must have finite corners with max_m greater than min_m on both axes",
            )
            .with_key("tank.max_m");
            if let Some(line) = find_key_line(text, Some("tank"), "max_m") {
                e = e.at_line(line);
            }
            return Err(e);
        }
        self.sim
            .validate()
            .map_err(|m| ConfigError::new(&self.file, m).with_key("sim"))?;
        section_check(&self.file, text, "link", self.link.check())?;
        section_check(&self.file, text, "http", self.http.check())?;
        section_check(&self.file, text, "recorder", self.recorder.check())?;
        section_check(&self.file, text, "safety", self.safety.check())?;
        section_check(&self.file, text, "planner", self.planner.check())?;
        Ok(())
    }
}

/// Turns a section's `check()` result (key within the section, message) into a
/// [`ConfigError`] with the key's line.
pub fn section_check(
    file: &Path,
    text: &str,
    section: &str,
    result: Result<(), (&'static str, String)>,
) -> Result<(), ConfigError> {
    let Err((key, message)) = result else {
        return Ok(());
    };
    let (table, leaf) = match key.rsplit_once('.') {
        Some((sub, leaf)) => (format!("{section}.{sub}"), leaf),
        None => (section.to_string(), key),
    };
    let mut e = ConfigError::new(file, message).with_key(format!("{section}.{key}"));
    if let Some(line) = find_key_line(text, Some(&table), leaf) {
        e = e.at_line(line);
    }
    Err(e)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
