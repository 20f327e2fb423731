//! The pre-shared 32-byte key both ends authenticate packets with, how it is read from a file
//! (with ssh's care: private mode, bounded read, no all-zero key), and the per-loop key derived
//! from it with HKDF-SHA256 (RFC 5869).

use std::fmt;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

/// The most a key file may hold: 64 hex digits and some whitespace around them.
pub const MAX_KEY_FILE: usize = 1024;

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
    /// Group or others may read or write the file (like ssh, a shared key must be private).
    #[error(
        "key file {}: mode {mode:04o} lets group or others read or write it; run `chmod 600 {}`",
        path.display(),
        path.display()
    )]
    Mode {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// Not a regular file (a device, a FIFO, a directory).
    #[error("key file {}: not a regular file", path.display())]
    NotAFile {
        /// The key file.
        path: PathBuf,
    },
    /// Every byte is zero: a placeholder, not a secret.
    #[error("key file {}: the key is all zeros; make one with `head -c 32 /dev/urandom`", path.display())]
    AllZero {
        /// The key file.
        path: PathBuf,
    },
}

impl KeyError {
    /// The process exit code this error calls for: 2, the key file named by the user is at
    /// fault (missing, unreadable, not private, or not a key).
    pub fn exit_code(&self) -> u8 {
        match self {
            KeyError::Io { .. }
            | KeyError::Format { .. }
            | KeyError::Mode { .. }
            | KeyError::NotAFile { .. }
            | KeyError::AllZero { .. } => 2,
        }
    }
}

/// A 32-byte pre-shared key; its `Debug` output never shows the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; 32]);

type HmacSha256 = Hmac<Sha256>;

fn hmac_sha256(key: &[u8], parts: &[&[u8]]) -> [u8; 32] {
    let mut m = match HmacSha256::new_from_slice(key) {
        Ok(m) => m,
        // HMAC takes keys of any length.
        Err(_) => unreachable!("HMAC accepts keys of any length"),
    };
    for p in parts {
        m.update(p);
    }
    m.finalize().into_bytes().into()
}

/// HKDF-SHA256 (RFC 5869): extract with `salt` from `ikm`, expand with `info` into `out`.
///
/// # Panics
/// When `out` is longer than 255 * 32 bytes, the most HKDF-SHA256 can produce (a caller bug).
pub fn hkdf_sha256(salt: &[u8], ikm: &[u8], info: &[u8], out: &mut [u8]) {
    assert!(
        out.len() <= 255 * 32,
        "HKDF-SHA256 output of {} bytes",
        out.len()
    );
    // RFC 5869 2.2: an absent salt is HashLen zeros.
    let zeros = [0u8; 32];
    let prk = hmac_sha256(if salt.is_empty() { &zeros } else { salt }, &[ikm]);
    let mut prev: Vec<u8> = Vec::new();
    for (i, chunk) in out.chunks_mut(32).enumerate() {
        let counter = [(i + 1) as u8];
        let t = hmac_sha256(&prk, &[&prev, info, &counter]);
        chunk.copy_from_slice(&t[..chunk.len()]);
        prev = t.to_vec();
    }
}

/// The HKDF salt of the per-loop key (protocol version 2).
pub const LOOP_KEY_SALT: &[u8] = b"safeloop protocol v2";

impl Key {
    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Key(bytes)
    }

    /// The key bytes.
    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// The key of loop `loop_id`: HKDF-SHA256 with salt [`LOOP_KEY_SALT`], the shared key as
    /// input key material and info `"loop"` followed by `loop_id` (u64, little-endian). Packets
    /// are tagged with it, so a packet of another loop sharing the key fails as a bad tag.
    pub fn for_loop(&self, loop_id: u64) -> Key {
        let mut info = b"loop".to_vec();
        info.extend_from_slice(&loop_id.to_le_bytes());
        let mut k = [0u8; 32];
        hkdf_sha256(LOOP_KEY_SALT, &self.0, &info, &mut k);
        Key(k)
    }

    /// Reads a key file: exactly 32 raw bytes, or 64 hex digits (surrounding whitespace
    /// allowed). Refuses, like ssh, a file group or others may read or write, anything but a
    /// regular file (after symlinks), more than [`MAX_KEY_FILE`] bytes, and an all-zero key.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, KeyError> {
        let path = path.as_ref();
        let io = |error| KeyError::Io {
            path: path.to_path_buf(),
            error,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        let meta = file.metadata().map_err(io)?;
        if !meta.is_file() {
            return Err(KeyError::NotAFile {
                path: path.to_path_buf(),
            });
        }
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            let mode = meta.permissions().mode() & 0o7777;
            if mode & 0o077 != 0 {
                return Err(KeyError::Mode {
                    path: path.to_path_buf(),
                    mode,
                });
            }
        }
        let mut bytes = Vec::with_capacity(64);
        // One byte more than allowed: enough to tell "too long" without reading on.
        file.take(MAX_KEY_FILE as u64 + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() > MAX_KEY_FILE {
            return Err(KeyError::Format {
                path: path.to_path_buf(),
                found: format!("more than {MAX_KEY_FILE} bytes"),
            });
        }
        let key = Self::parse(&bytes).map_err(|found| KeyError::Format {
            path: path.to_path_buf(),
            found,
        })?;
        if key.0 == [0u8; 32] {
            return Err(KeyError::AllZero {
                path: path.to_path_buf(),
            });
        }
        Ok(key)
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
        for e in [
            KeyError::Mode {
                path: "k".into(),
                mode: 0o644,
            },
            KeyError::NotAFile { path: "k".into() },
            KeyError::AllZero { path: "k".into() },
        ] {
            assert_eq!(e.exit_code(), 2, "{e}");
        }
    }
}
