//! The TOML source helpers every config section uses: [`ConfigError`] (a problem
//! named by file, line and key), [`parse_toml`] / [`load_toml`] (serde errors
//! mapped to their line and dotted key), [`find_key_line`] and [`line_of_offset`]
//! (lines for errors found after parsing) and [`section_check`] (a section's own
//! `check()` result turned into such an error).
//!
//! It sits below [`crate::config`] and below every module that owns a section
//! type (primitives, link, planner, sim, http, ...), so those can load and report
//! without importing [`crate::config::Config`]. It must not know any section: it
//! imports nothing of the crate, and it has no effects beyond reading the file it
//! is given.

use std::path::{Path, PathBuf};

use serde::Deserialize;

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

    const TEXT: &str = "[planner]\nkind = \"learned\"\n[planner.learned]\nprior_sigma_m = -1\n\
                        [safety]\nkind = 3\n";

    #[test]
    fn key_lines_are_found_in_their_own_table() {
        assert_eq!(find_key_line(TEXT, Some("planner"), "kind"), Some(2));
        assert_eq!(find_key_line(TEXT, Some("safety"), "kind"), Some(6));
        assert_eq!(find_key_line(TEXT, None, "kind"), Some(2));
        assert_eq!(find_key_line(TEXT, Some("planner"), "absent"), None);
        assert_eq!(line_of_offset(TEXT, 0), 1);
        assert_eq!(line_of_offset(TEXT, TEXT.len() + 10), 7);
    }

    #[test]
    fn a_sections_check_names_file_line_and_dotted_key() {
        let e = section_check(
            Path::new("lab.toml"),
            TEXT,
            "planner",
            Err(("learned.prior_sigma_m", "must be positive".to_string())),
        )
        .unwrap_err();
        assert_eq!(e.key.as_deref(), Some("planner.learned.prior_sigma_m"));
        assert_eq!(e.line, Some(4));
        assert_eq!(
            e.to_string(),
            "lab.toml:4: key `planner.learned.prior_sigma_m`: must be positive"
        );
        assert!(section_check(Path::new("lab.toml"), TEXT, "planner", Ok(())).is_ok());
    }

    #[test]
    fn parse_errors_carry_the_line_and_key() {
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct T {
            a: u32,
        }
        let e = parse_toml::<T>(Path::new("x.toml"), "\na = \"no\"\n").unwrap_err();
        assert_eq!((e.line, e.key.as_deref()), (Some(2), Some("a")), "{e}");
        let e = load_toml::<T>(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert!(e.message.starts_with("cannot read the file"), "{e}");
    }
}
