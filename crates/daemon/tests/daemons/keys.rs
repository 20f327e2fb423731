//! Key hygiene at the daemons, like ssh: a key file group or others can read, an all-zero key
//! and a symlink to /dev/zero are refused at start with exit code 2, naming the file (and the
//! mode), and at once; `safeloop setup` writes the key with mode 0600, also over an old one.

use std::os::unix::fs::PermissionsExt as _;
use std::path::Path;
use std::time::{Duration, Instant};

use daemon::setup::SetupOptions;

use crate::harness::{bin, temp_path};

fn setup(name: &str) -> std::path::PathBuf {
    let dir = temp_path(name);
    let _ = std::fs::remove_dir_all(&dir);
    daemon::setup::write_with(
        &SetupOptions::default(),
        &dir,
        false,
        crate::harness::design_cache(),
    )
    .expect("setup");
    dir
}

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p).unwrap().permissions().mode() & 0o777
}

/// Runs `daemon --config dir/config` (it must stop before it needs a plant or a peer).
fn run(daemon: &str, dir: &Path, config: &str) -> (Option<i32>, String, Duration) {
    let t0 = Instant::now();
    let out = std::process::Command::new("timeout")
        .arg("20")
        .arg(bin(daemon))
        .arg("--config")
        .arg(dir.join(config))
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        t0.elapsed(),
    )
}

#[test]
fn setup_writes_a_private_key_even_over_a_public_one() {
    let dir = setup("keys-setup");
    let key = dir.join("safeloop.key");
    assert_eq!(mode(&key), 0o600);
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    daemon::setup::write_with(
        &SetupOptions::default(),
        &dir,
        true,
        crate::harness::design_cache(),
    )
    .expect("setup --force");
    assert_eq!(mode(&key), 0o600);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn public_all_zero_and_dev_zero_keys_are_refused_at_start() {
    let dir = setup("keys-refused");
    let key = dir.join("safeloop.key");
    for (daemon, config) in [
        ("safeloop-actuator", "actuator.toml"),
        ("safeloop-controller", "controller.toml"),
    ] {
        for m in [0o644, 0o777] {
            std::fs::set_permissions(&key, std::fs::Permissions::from_mode(m)).unwrap();
            let (code, err, _) = run(daemon, &dir, config);
            assert_eq!(code, Some(2), "{daemon} {m:o}: {err}");
            assert!(
                err.contains(&format!("mode {m:04o}")) && err.contains("safeloop.key"),
                "{daemon}: {err}"
            );
        }
    }
    std::fs::remove_file(&key).unwrap();
    std::fs::write(&key, "00".repeat(32)).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (code, err, _) = run("safeloop-actuator", &dir, "actuator.toml");
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("all zeros"), "{err}");
    std::fs::remove_file(&key).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &key).unwrap();
    let (code, err, took) = run("safeloop-controller", &dir, "controller.toml");
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not a regular file"), "{err}");
    assert!(took < Duration::from_secs(10), "{took:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
