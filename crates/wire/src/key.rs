//! The pre-shared 32-byte key both ends authenticate packets with.

use std::fmt;
use std::path::{Path, PathBuf};

/// Why a key file was refused.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be read (missing, permissions, ...).
    #[error("key file {}: cannot be read", path.display())]
    Io {
        /// The key file.
        path: PathBuf,
        /// The OS error.
        #[source]
        error: std::io::Error,
    },
    /// Neither 32 raw bytes nor 64 hex digits.
    #[error(
        "key file {}: {found}; expected 32 raw bytes or 64 hex digits (e.g. `head -c 32 /dev/urandom > key`)",
        path.display()
    )]
    Format {
        /// The key file.
        path: PathBuf,
        /// What the file holds instead.
        found: String,
    },
}

impl KeyError {
    /// The process exit code this error calls for: 2, the key file named by the user is at
    /// fault (missing, unreadable or not a key).
    pub fn exit_code(&self) -> u8 {
        match self {
            KeyError::Io { .. } | KeyError::Format { .. } => 2,
        }
    }
}

/// A 32-byte pre-shared key; its `Debug` output never shows the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; 32]);

impl Key {
    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Key(bytes)
    }

    /// The key bytes.
    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Reads a key file: exactly 32 raw bytes, or 64 hex digits (surrounding whitespace allowed).
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, KeyError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|error| KeyError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::parse(&bytes).map_err(|found| KeyError::Format {
            path: path.to_path_buf(),
            found,
        })
    }

    /// Parses key-file content; the error says what was found instead.
    pub fn parse(bytes: &[u8]) -> Result<Self, String> {
        // Raw first: 32 random bytes may happen to look like whitespace-padded text.
        if let Ok(raw) = <[u8; 32]>::try_from(bytes) {
            return Ok(Key(raw));
        }
        let text = bytes.trim_ascii();
        if text.len() == 64 && text.iter().all(u8::is_ascii_hexdigit) {
            let mut k = [0u8; 32];
            for (i, pair) in text.chunks_exact(2).enumerate() {
                let hi = hex_val(pair[0]);
                let lo = hex_val(pair[1]);
                k[i] = (hi << 4) | lo;
            }
            return Ok(Key(k));
        }
        if text.iter().all(u8::is_ascii_hexdigit) && !text.is_empty() {
            Err(format!("{} hex digits", text.len()))
        } else {
            Err(format!("{} bytes", bytes.len()))
        }
    }
}

fn hex_val(c: u8) -> u8 {
    match c {
        b'0'..=b'9' => c - b'0',
        b'a'..=b'f' => c - b'a' + 10,
        b'A'..=b'F' => c - b'A' + 10,
        _ => 0,
    }
}

impl fmt::Debug for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Key(<redacted>)")
    }
}

#[cfg(test)]
mod exit_code_tests {
    use super::*;

    #[test]
    fn key_errors_are_the_inputs_fault() {
        let missing = Key::from_file("/nonexistent/safeloop.key").unwrap_err();
        assert!(matches!(missing, KeyError::Io { .. }));
        assert_eq!(missing.exit_code(), 2);
        // The OS error is the source, not part of the message: a chain printer says it once.
        assert!(std::error::Error::source(&missing).is_some());
        assert!(!missing.to_string().contains("os error"), "{missing}");
        let format = KeyError::Format {
            path: "k".into(),
            found: "3 bytes".into(),
        };
        assert_eq!(format.exit_code(), 2);
    }
}
