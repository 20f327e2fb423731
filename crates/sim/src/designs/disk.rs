//! The disk layer of the design cache: one file per fingerprint, `<kind>-<hex>.bin`, holding
//!
//! ```text
//! "safeloop-design\n" | format version u32 | fingerprint [32] | payload length u64 | payload
//!   | SHA-256 of everything before it [32]
//! ```
//!
//! (little-endian). The payload is a MOAS family (`rg`) or an MPC for Tracking terminal set
//! (`mpc`, `mpc-robust`). A file is used only if every part checks out (magic, version,
//! fingerprint, length, checksum, then the dimensions of every set against the model, and
//! the design built from it); anything else is rebuilt and replaced.
//!
//! The SHA-256 is an integrity check, not authentication: it catches a torn or corrupted
//! file, but anyone who can write the directory can write a file with a valid checksum (the
//! fingerprint is public, it is a hash of the model). What keeps other users out is the
//! directory: it must be a real directory (not a symlink), owned by the user running the
//! process and not writable by group or others, else the disk layer is refused with a warning
//! and designs are built in memory. The directory is checked again on every load and every
//! store, not once per process: a directory that was absent at a first check (and then created
//! by someone else) or that became writable by others later is refused from then on, and a
//! load from a missing directory finds nothing. Files are opened with `O_NOFOLLOW` (a symlink
//! is not followed) and `O_NONBLOCK` (a FIFO planted in the directory cannot block the reader),
//! and the opened file is used only if `fstat` shows a regular file owned by this process's
//! user and not writable by group or others, so a file planted through a directory swapped
//! between the check and the open is refused too. Files are written to a temporary name with
//! 64 random bits created with `O_EXCL` and mode 0600, then renamed, so a reader never sees
//! half a file.
use std::fs::{DirBuilder, OpenOptions};
use std::io::{Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use governor::moas::{Moas, MoasSet, RowOrigin};
use governor::mpc::TerminalRows;
use governor::polytope::Polytope;
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;
use sha2::{Digest, Sha256};

/// A design's fingerprint (the parent module's `Fingerprint`).
type Fingerprint = [u8; 32];

const MAGIC: &[u8; 16] = b"safeloop-design\n";
/// Format version of the payload; bump it when the layout or the construction changes.
pub const VERSION: u32 = 2;

/// The file of a design of `kind` with fingerprint `key` under `dir`.
pub fn path(dir: &Path, kind: &str, key: &Fingerprint) -> PathBuf {
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    dir.join(format!("{kind}-{hex}.bin"))
}

struct Writer(Vec<u8>);

impl Writer {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64s<'a>(&mut self, v: impl IntoIterator<Item = &'a f64>) {
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Option<&[u8]> {
        if self.0.len() < n {
            return None;
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Some(head)
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn len(&mut self, limit: usize) -> Option<usize> {
        usize::try_from(self.u64()?).ok().filter(|v| *v <= limit)
    }
    fn f64(&mut self) -> Option<f64> {
        let v = f64::from_le_bytes(self.take(8)?.try_into().ok()?);
        v.is_finite().then_some(v)
    }
    fn f64s(&mut self, n: usize) -> Option<Vec<f64>> {
        (0..n).map(|_| self.f64()).collect()
    }
}

fn encode_set(w: &mut Writer, s: &MoasSet) {
    w.u64(s.blackout.map_or(u64::MAX, |i| i as u64));
    w.u64(s.t_star as u64);
    w.u64(s.screened as u64);
    w.u64(s.rows() as u64);
    w.f64s(s.poly.a.transpose().as_slice());
    w.f64s(s.poly.b.as_slice());
    for o in &s.origin {
        match o {
            RowOrigin::Epsilon => {
                w.u64(u64::MAX);
                w.u64(0);
            }
            RowOrigin::Step { k, row } => {
                w.u64(*k as u64);
                w.u64(*row as u64);
            }
        }
    }
}

/// Rows per set and steps: far above any design, low enough that a corrupt length cannot
/// make the reader allocate without bound.
const LIMIT: usize = 1 << 24;

fn decode_set(r: &mut Reader, n: usize, m: usize, q: usize) -> Option<MoasSet> {
    let blackout = match r.u64()? {
        u64::MAX => None,
        i => Some(usize::try_from(i).ok()?),
    };
    let t_star = r.len(LIMIT)?;
    let screened = r.len(LIMIT)?;
    let rows = r.len(LIMIT)?;
    let dim = n + m;
    let a = r.f64s(rows.checked_mul(dim)?)?;
    let b = r.f64s(rows)?;
    let mut origin = Vec::with_capacity(rows);
    for _ in 0..rows {
        let (k, row) = (r.u64()?, r.u64()?);
        origin.push(if k == u64::MAX {
            RowOrigin::Epsilon
        } else {
            let row = usize::try_from(row).ok().filter(|l| *l < q)?;
            RowOrigin::Step {
                k: usize::try_from(k).ok()?,
                row,
            }
        });
    }
    let a = DMatrix::from_row_slice(rows, dim, &a);
    let poly = Polytope::new(a, DVector::from_vec(b)).ok()?;
    Some(MoasSet {
        blackout,
        g_x: poly.a.columns(0, n).into_owned(),
        g_u: poly.a.columns(n, m).into_owned(),
        poly,
        origin,
        t_star,
        screened,
    })
}

/// The payload of a MOAS family.
pub fn encode(moas: &Moas) -> Vec<u8> {
    let mut w = Writer(Vec::new());
    w.u64(moas.n as u64);
    w.u64(moas.m as u64);
    w.u64(moas.k_end as u64);
    w.f64s([&moas.epsilon]);
    w.u64(moas.sigma_inf.len() as u64);
    w.f64s(moas.sigma_inf.as_slice());
    w.f64s(moas.ebox.as_slice());
    w.u64(moas.sets.len() as u64);
    for s in moas.sets.iter().chain([&moas.tail]) {
        encode_set(&mut w, s);
    }
    w.0
}

/// A MOAS family for `model` from its payload, or `None` if anything is off.
pub fn decode(bytes: &[u8], model: &LinearModel) -> Option<Moas> {
    let mut r = Reader(bytes);
    let (n, m) = (r.len(LIMIT)?, r.len(LIMIT)?);
    if n != model.n() || m != model.m() {
        return None;
    }
    let k_end = r.len(LIMIT)?;
    let epsilon = r.f64()?;
    let q = r.len(LIMIT)?;
    if q != model.q() {
        return None;
    }
    let sigma_inf = DVector::from_vec(r.f64s(q)?);
    let ebox = DVector::from_vec(r.f64s(n)?);
    let count = r.len(LIMIT)?;
    let mut sets = Vec::with_capacity(count.min(4096));
    for i in 0..count {
        let s = decode_set(&mut r, n, m, q)?;
        if s.blackout != Some(i) {
            return None;
        }
        sets.push(s);
    }
    let tail = decode_set(&mut r, n, m, q)?;
    if tail.blackout.is_some() || !r.0.is_empty() {
        return None;
    }
    Some(Moas {
        n,
        m,
        sets,
        tail,
        k_end,
        ebox,
        sigma_inf,
        epsilon,
    })
}

/// The whole file for a payload.
pub fn frame(key: &Fingerprint, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 100);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(key);
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(payload);
    let sum: [u8; 32] = Sha256::digest(&out).into();
    out.extend_from_slice(&sum);
    out
}

/// The payload of a file, if its magic, version, fingerprint, length and checksum check out.
pub fn unframe<'a>(key: &Fingerprint, file: &'a [u8]) -> Option<&'a [u8]> {
    let body_len = file.len().checked_sub(32)?;
    let (body, sum) = file.split_at(body_len);
    if Sha256::digest(body).as_slice() != sum {
        return None;
    }
    let mut r = Reader(body);
    if r.take(16)? != MAGIC || r.take(4)? != VERSION.to_le_bytes() || r.take(32)? != key {
        return None;
    }
    let len = usize::try_from(r.u64()?).ok()?;
    (r.0.len() == len).then_some(r.0)
}

/// The payload of an MPC for Tracking terminal set over (x, v).
pub fn encode_terminal(t: &TerminalRows) -> Vec<u8> {
    let mut w = Writer(Vec::new());
    w.u64(t.g_x.ncols() as u64);
    w.u64(t.g_v.ncols() as u64);
    w.u64(t.b.len() as u64);
    w.f64s(t.g_x.transpose().as_slice());
    w.f64s(t.g_v.transpose().as_slice());
    w.f64s(t.b.as_slice());
    w.0
}

/// A terminal set for a design with `n` states and `m` inputs from its payload, or `None` if
/// anything is off.
pub fn decode_terminal(bytes: &[u8], n: usize, m: usize) -> Option<TerminalRows> {
    let mut r = Reader(bytes);
    if r.len(LIMIT)? != n || r.len(LIMIT)? != m {
        return None;
    }
    let rows = r.len(LIMIT)?;
    if rows == 0 {
        return None;
    }
    let g_x = r.f64s(rows.checked_mul(n)?)?;
    let g_v = r.f64s(rows.checked_mul(m)?)?;
    let b = r.f64s(rows)?;
    if !r.0.is_empty() {
        return None;
    }
    Some(TerminalRows {
        g_x: DMatrix::from_row_slice(rows, n, &g_x),
        g_v: DMatrix::from_row_slice(rows, m, &g_v),
        b: DVector::from_vec(b),
    })
}

/// The user id of this process (the owner of `/proc/self`), `None` where there is no /proc.
fn current_uid() -> Option<u32> {
    std::fs::metadata("/proc/self").ok().map(|m| m.uid())
}

/// Why `dir` must not hold designs, or `Ok` when it is fit (or does not exist yet: it is
/// created with mode 0700 on the first write). Refused: a symlink, not a directory, owned by
/// another user, writable by group or others.
pub fn check_dir(dir: &Path) -> Result<(), String> {
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(format!("cannot inspect it: {e}")),
    };
    if meta.file_type().is_symlink() {
        return Err("it is a symlink".into());
    }
    if !meta.is_dir() {
        return Err("it is not a directory".into());
    }
    match current_uid() {
        Some(uid) if uid == meta.uid() => {}
        Some(uid) => {
            return Err(format!(
                "it is owned by uid {}, this process runs as uid {uid}",
                meta.uid()
            ));
        }
        None => return Err("the user id of this process is unknown (no /proc)".into()),
    }
    if meta.mode() & 0o022 != 0 {
        return Err(format!(
            "group or others can write it (mode {:o})",
            meta.mode() & 0o777
        ));
    }
    Ok(())
}

/// The bytes of `file` if its directory passes [`check_dir`] and it is a regular file, reached
/// without following a symlink, owned by this process's user and not writable by others.
fn read_no_follow(file: &Path) -> Option<Vec<u8>> {
    let dir = file.parent().unwrap_or(Path::new("."));
    // Re-checked on every load: a verdict on an absent or once-fit directory must not carry
    // over to a directory someone else has created or opened up since.
    std::fs::symlink_metadata(dir).ok()?;
    check_dir(dir).ok()?;
    let mut f = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
        .open(file)
        .ok()?;
    let meta = f.metadata().ok()?;
    // The owner check catches a file planted through a directory swapped after check_dir.
    if !meta.file_type().is_file() || current_uid() != Some(meta.uid()) || meta.mode() & 0o022 != 0
    {
        return None;
    }
    let mut bytes = Vec::with_capacity(usize::try_from(meta.len()).ok()?.min(1 << 30));
    f.read_to_end(&mut bytes).ok()?;
    Some(bytes)
}

/// The checked payload stored for `key` in `file` (`None`: absent, a symlink, not ours, an
/// unfit directory, or any check failed).
pub fn load_payload(file: &Path, key: &Fingerprint) -> Option<Vec<u8>> {
    let bytes = read_no_follow(file)?;
    unframe(key, &bytes).map(<[u8]>::to_vec)
}

/// The family stored for `key`, if the file exists and every check passes.
pub fn load(file: &Path, key: &Fingerprint, model: &LinearModel) -> Option<Moas> {
    decode(&load_payload(file, key)?, model)
}

/// Writes `payload` for `key`, atomically: a new file of a random name in the same directory
/// (`O_EXCL`, mode 0600), synced, renamed over `file`. The directory is created with mode 0700
/// if missing and must pass [`check_dir`].
pub fn store_payload(file: &Path, key: &Fingerprint, payload: &[u8]) -> std::io::Result<()> {
    let dir = file.parent().unwrap_or(Path::new("."));
    DirBuilder::new().recursive(true).mode(0o700).create(dir)?;
    check_dir(dir).map_err(std::io::Error::other)?;
    let name = file
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("design");
    let tmp = dir.join(format!(".{name}.{:016x}.tmp", rand::random::<u64>()));
    let mut f = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)?;
    let result = (|| {
        f.write_all(&frame(key, payload))?;
        f.sync_all()?;
        std::fs::rename(&tmp, file)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes the family for `key` (see [`store_payload`]).
pub fn store(file: &Path, key: &Fingerprint, moas: &Moas) -> std::io::Result<()> {
    store_payload(file, key, &encode(moas))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    /// A load re-checks the directory itself, and refuses a file others can write or a FIFO
    /// (without blocking on it).
    #[test]
    fn a_load_rechecks_the_directory_and_refuses_a_writable_file_or_a_fifo() {
        let dir =
            std::env::temp_dir().join(format!("safeloop-disk-recheck-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let key = [7u8; 32];
        let file = path(&dir, "mpc", &key);
        assert!(load_payload(&file, &key).is_none(), "absent directory");
        store_payload(&file, &key, b"payload").unwrap();
        assert_eq!(load_payload(&file, &key).unwrap(), b"payload");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        assert!(
            load_payload(&file, &key).is_none(),
            "directory others can write"
        );
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        assert!(load_payload(&file, &key).is_some());
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o666)).unwrap();
        assert!(load_payload(&file, &key).is_none(), "file others can write");
        std::fs::remove_file(&file).unwrap();
        let made = std::process::Command::new("mkfifo")
            .arg(&file)
            .status()
            .is_ok_and(|s| s.success());
        if made {
            // Without O_NONBLOCK this open would wait for a writer forever: bound it.
            let (tx, rx) = std::sync::mpsc::channel();
            let f = file.clone();
            std::thread::spawn(move || tx.send(load_payload(&f, &key).is_none()));
            let refused = rx.recv_timeout(std::time::Duration::from_secs(10));
            assert_eq!(refused, Ok(true), "a FIFO must be refused without blocking");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
