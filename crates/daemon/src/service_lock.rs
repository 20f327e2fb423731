//! One plant per service: `safeloop-plant` holds an exclusive lock on a file named after its
//! iceoryx2 service for as long as it runs. The lock is the kernel's (`flock`), so it goes with
//! the process however that ends: a SIGKILLed plant leaves a file whose lock anyone may take
//! over, and the pid written in it is only for the message.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read as _, Seek as _, Write as _};
use std::path::PathBuf;

use crate::shell::ShellError;

/// The directory of the lock files: `$SAFELOOP_LOCK_DIR`, else `$XDG_RUNTIME_DIR/safeloop`,
/// else `safeloop-<uid>` in the temporary directory.
pub fn lock_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("SAFELOOP_LOCK_DIR") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_RUNTIME_DIR") {
        return PathBuf::from(d).join("safeloop");
    }
    let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
    std::env::temp_dir().join(format!("safeloop-{user}"))
}

/// The lock file of `service`: named by the SHA-256 of the name, so that any service name
/// (a long one, one with slashes) is one short file name.
pub fn lock_path(service: &str) -> PathBuf {
    use sha2::{Digest as _, Sha256};
    let digest = Sha256::digest(service.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    lock_dir().join(format!("plant-{hex}.lock"))
}

/// The held lock of a service; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct ServiceLock {
    _file: File,
}

/// Takes the lock of `service`, or says which process holds it.
pub fn acquire(service: &str) -> Result<ServiceLock, ShellError> {
    let path = lock_path(service);
    let io = |source| ShellError::Lock {
        path: path.display().to_string(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io)?;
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
