//! TOML configuration files of the daemons, with errors that name the file, the line and
//! column, and the key.
//!
//! Config structs are declared `#[serde(deny_unknown_fields)]` (every nested table too): a
//! misspelt key in a safety-relevant file must stop the daemon, not silently fall back to a
//! default. Paths inside a config (key file, log, trace) are relative to the config file's
//! directory ([`resolve_relative`]), so that a config works from whatever directory the daemon
//! is started in.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Why a configuration file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read (missing, unreadable, not UTF-8).
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// TOML syntax error, type error, missing or unknown key.
    #[error("{}", render(path, *position, key.as_deref(), message))]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line and column (in characters) of the offending text, when known.
        position: Option<(usize, usize)>,
        /// Dotted key path of the offending value (`link.period_ms`), when known; for an
        /// unknown key, the table that holds it (the message names the key).
        key: Option<String>,
        /// What is wrong.
        message: String,
    },
}

/// `path:LINE:COL: key `k`: message`, leaving out what is unknown.
fn render(
    path: &Path,
    position: Option<(usize, usize)>,
    key: Option<&str>,
    message: &str,
) -> String {
    let mut s = path.display().to_string();
    if let Some((line, column)) = position {
        s.push_str(&format!(":{line}:{column}"));
    }
    if let Some(key) = key {
        s.push_str(&format!(": key `{key}`"));
    }
    s.push_str(": ");
    s.push_str(message);
    s
}

/// Reads and parses `path`; returns the value and the file's text (for the run log's
/// metadata: a run is reproducible only with the exact config it ran with).
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<(T, String), ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_owned(),
        source,
    })?;
    let value = parse(&text, path)?;
    Ok((value, text))
}

/// Parses config `text`; `origin` names it in errors.
pub fn parse<T: DeserializeOwned>(text: &str, origin: &Path) -> Result<T, ConfigError> {
    let invalid = |e: toml::de::Error, key: Option<String>| ConfigError::Invalid {
        path: origin.to_owned(),
        position: e.span().map(|span| line_column(text, span.start)),
        key,
        message: e.message().trim_end().to_owned(),
    };
    let deserializer = toml::Deserializer::parse(text).map_err(|e| invalid(e, None))?;
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        // serde_path_to_error renders the document root as ".".
        let key = (key != ".").then_some(key);
        invalid(e.into_inner(), key)
    })
}

/// 1-based line and column (in characters) of byte `offset` in `text`.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    // A span may not fall on a char boundary in a malformed document; back off to one.
    let offset = (0..=offset)
        .rev()
        .find(|&i| text.is_char_boundary(i))
        .unwrap_or(0);
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = text[line_start..offset].chars().count() + 1;
    (line, column)
}

/// `p` as written in the config at `config_path`: relative paths are relative to the config
/// file's directory, absolute ones are kept.
pub fn resolve_relative(config_path: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        return p.to_owned();
    }
    match config_path.parent() {
        Some(dir) => dir.join(p),
        None => p.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_column_counts_characters() {
        let text = "a = 1\nbé = \"x\"\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(line_column(text, 6), (2, 1));
        // "bé = " is 6 bytes but 5 characters.
        let quote = text.find('"').unwrap();
        assert_eq!(line_column(text, quote), (2, 6));
        assert_eq!(line_column(text, text.len() + 10), (3, 1));
    }
}
