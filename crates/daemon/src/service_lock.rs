//! One plant per service: `safeloop-plant` holds an exclusive lock on a file named after its
//! iceoryx2 service for as long as it runs. The lock is the kernel's (`flock`), so it goes with
//! the process however that ends: a SIGKILLed plant leaves a file whose lock anyone may take
//! over, and the pid written in it is only for the message.
//!
//! The directory's name is predictable, so another local user may create it first, or plant a
//! symlink in it: the directory must be a real one owned by this process's euid and writable by
//! no one else, and the lock file is opened without following a symlink and must be a regular
//! file of ours; anything else is refused rather than written through.

use std::fs::{DirBuilder, File, Metadata, OpenOptions, TryLockError};
use std::io::{Read as _, Seek as _, Write as _};
use std::os::unix::fs::{DirBuilderExt as _, MetadataExt as _, OpenOptionsExt as _};
use std::path::{Path, PathBuf};

use crate::shell::ShellError;

/// The effective user id of this process.
fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions, cannot fail and touches no memory of ours.
    unsafe { libc::geteuid() }
}

/// The directory of the lock files: `$SAFELOOP_LOCK_DIR`, else `/tmp/safeloop-<euid>`. The
/// fallback depends on nothing in the environment (no `XDG_RUNTIME_DIR`, `TMPDIR` or `USER`),
/// so that two plants of one user on one service meet on the same lock file wherever each was
/// started from.
pub fn lock_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("SAFELOOP_LOCK_DIR") {
        return PathBuf::from(d);
    }
    PathBuf::from(format!("/tmp/safeloop-{}", euid()))
}

/// The lock file name of `service`: the SHA-256 of the name, so that any service name (a long
/// one, one with slashes) is one short file name.
fn lock_file_name(service: &str) -> String {
    use sha2::{Digest as _, Sha256};
    let digest = Sha256::digest(service.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    format!("plant-{hex}.lock")
}

/// The lock file of `service` in [`lock_dir`].
pub fn lock_path(service: &str) -> PathBuf {
    lock_dir().join(lock_file_name(service))
}

/// The held lock of a service; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct ServiceLock {
    _file: File,
}

/// Takes the lock of `service`, or says which process holds it.
pub fn acquire(service: &str) -> Result<ServiceLock, ShellError> {
    acquire_in(&lock_dir(), service)
}

/// Why `meta` (of a directory or lock file) is not owned by `uid` alone, if it is not.
fn not_ours(meta: &Metadata, uid: u32) -> Option<String> {
    if meta.uid() != uid {
        return Some(format!(
            "it is owned by uid {}, this process runs as euid {uid}",
            meta.uid()
        ));
    }
    if meta.mode() & 0o022 != 0 {
        return Some(format!(
            "group or others can write it (mode {:o})",
            meta.mode() & 0o777
        ));
    }
    None
}

/// Creates `dir` (mode 0700) if absent, then refuses it unless it is a real directory owned by
/// the euid and writable by no one else.
fn check_dir(dir: &Path) -> Result<(), ShellError> {
    let refuse = |reason: String| ShellError::LockRefused {
        path: dir.display().to_string(),
        reason,
    };
    let io = |source| ShellError::Lock {
        path: dir.display().to_string(),
        source,
    };
    DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(io)?;
    let meta = std::fs::symlink_metadata(dir).map_err(io)?;
    if meta.file_type().is_symlink() {
        return Err(refuse("the lock directory is a symlink".into()));
    }
    if !meta.is_dir() {
        return Err(refuse("the lock directory is not a directory".into()));
    }
    match not_ours(&meta, euid()) {
        Some(why) => Err(refuse(format!("the lock directory is unsafe: {why}"))),
        None => Ok(()),
    }
}

/// [`acquire`] with the lock files in `dir`.
fn acquire_in(dir: &Path, service: &str) -> Result<ServiceLock, ShellError> {
    check_dir(dir)?;
    let path = dir.join(lock_file_name(service));
    let io = |source| ShellError::Lock {
        path: path.display().to_string(),
        source,
    };
    let refuse = |reason: String| ShellError::LockRefused {
        path: path.display().to_string(),
        reason,
    };
    let mut file = match OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        // A symlink is not followed (ELOOP): the pid must never be written through one.
        .custom_flags(libc::O_NOFOLLOW)
        .open(&path)
    {
        Ok(f) => f,
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => {
            return Err(refuse("the lock file is a symlink".into()));
        }
        Err(e) => return Err(io(e)),
    };
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(refuse("the lock file is not a regular file".into()));
    }
    if meta.uid() != euid() {
        return Err(refuse(format!(
            "the lock file is owned by uid {}, this process runs as euid {}",
            meta.uid(),
            euid()
        )));
    }
    match file.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut pid = String::new();
            let _ = file.read_to_string(&mut pid);
            return Err(ShellError::ServiceBusy {
                service: service.to_string(),
                pid: pid.trim().to_string(),
                path: path.display().to_string(),
            });
        }
        Err(TryLockError::Error(e)) => return Err(io(e)),
    }
    // Ours now (a previous owner that was killed left only its pid): write ours.
    file.set_len(0).map_err(io)?;
    file.rewind().map_err(io)?;
    writeln!(file, "{}", std::process::id()).map_err(io)?;
    Ok(ServiceLock { _file: file })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    /// The uid of the other local user in these tests (nobody).
    const OTHER: u32 = 65534;

    /// The refusal's reason, or a panic naming what came instead.
    fn refused(r: Result<ServiceLock, ShellError>) -> (String, String) {
        match r {
            Err(e @ ShellError::LockRefused { .. }) => {
                assert_eq!(e.exit_code(), 2, "a refused lock is the user's to fix");
                let ShellError::LockRefused { path, reason } = e else {
                    unreachable!()
                };
                (path, reason)
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
    }

    /// Chowns `p` to [`OTHER`]; false where this process may not (not root).
    fn give_away(p: &Path) -> bool {
        match std::os::unix::fs::lchown(p, Some(OTHER), Some(OTHER)) {
            Ok(()) => true,
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
                eprintln!("not root: cannot chown {}, check skipped", p.display());
                false
            }
            Err(e) => panic!("chown {}: {e}", p.display()),
        }
    }

    #[test]
    fn a_fresh_dir_is_created_0700_and_a_second_taker_is_told_our_pid() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("locks");
        let held = acquire_in(&dir, "svc/a").unwrap();
        assert_eq!(std::fs::metadata(&dir).unwrap().mode() & 0o777, 0o700);
        match acquire_in(&dir, "svc/a") {
            Err(ShellError::ServiceBusy { pid, .. }) => {
                assert_eq!(pid, std::process::id().to_string())
            }
            other => panic!("expected busy, got {other:?}"),
        }
        drop(held);
        acquire_in(&dir, "svc/a").expect("a released lock is free again");
    }

    #[test]
    fn a_symlinked_lock_file_is_refused_and_its_target_left_untouched() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("locks");
        DirBuilder::new().mode(0o700).create(&dir).unwrap();
        let victim = tmp.path().join("victim");
        std::fs::write(&victim, "IMPORTANT VICTIM DATA\n").unwrap();
        let link = dir.join(lock_file_name("atk/lockdemo"));
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        let (path, reason) = refused(acquire_in(&dir, "atk/lockdemo"));
        assert_eq!(path, link.display().to_string());
        assert!(reason.contains("symlink"), "{reason}");
        assert_eq!(
            std::fs::read_to_string(&victim).unwrap(),
            "IMPORTANT VICTIM DATA\n"
        );
    }

    #[test]
    fn a_dir_writable_by_others_or_a_symlinked_dir_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("locks");
        std::fs::create_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let (path, reason) = refused(acquire_in(&dir, "svc/b"));
        assert_eq!(path, dir.display().to_string());
        assert!(reason.contains("mode 777"), "{reason}");
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            0,
            "nothing created"
        );

        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let alias = tmp.path().join("alias");
        std::os::unix::fs::symlink(&dir, &alias).unwrap();
        let (_, reason) = refused(acquire_in(&alias, "svc/b"));
        assert!(reason.contains("symlink"), "{reason}");
        acquire_in(&dir, "svc/b").expect("the real 0700 directory is fine");
    }

    #[test]
    fn a_dir_or_lock_file_owned_by_another_uid_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("locks");
        DirBuilder::new().mode(0o700).create(&dir).unwrap();
        let file = dir.join(lock_file_name("svc/c"));
        std::fs::write(&file, "4242\n").unwrap();
        if !give_away(&file) {
            return;
        }
        let (path, reason) = refused(acquire_in(&dir, "svc/c"));
        assert_eq!(path, file.display().to_string());
        assert!(reason.contains(&format!("uid {OTHER}")), "{reason}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "4242\n");

        assert!(give_away(&dir));
        let (path, reason) = refused(acquire_in(&dir, "svc/c"));
        assert_eq!(path, dir.display().to_string());
        assert!(reason.contains(&format!("uid {OTHER}")), "{reason}");
    }

    #[test]
    fn the_fallback_dir_is_per_euid_not_per_environment() {
        if std::env::var_os("SAFELOOP_LOCK_DIR").is_none() {
            assert_eq!(
                lock_dir(),
                PathBuf::from(format!("/tmp/safeloop-{}", euid()))
            );
        }
    }
}
