//! The disk layer of the design cache against a directory taken over after its first check.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use sim::designs::disk;
use sim::{ControllerOptions, DesignCache};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("safeloop-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn only_file(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    files[0].clone()
}

/// Attack 6, F6: a directory absent at the first check, then made writable by others (the
/// attacker's, in the race), must not be trusted by a later load of the same cache.
#[test]
fn a_cache_dir_absent_at_its_first_check_is_not_trusted_once_planted() {
    let model =
        plant::builtin::model("double-integrator", plant::Loop::PreStabilized, None).unwrap();
    let opts_a = ControllerOptions::default();
    let mut opts_b = ControllerOptions::default();
    opts_b.epsilon *= 0.5;
    // The planted file for opts_b: built in a scratch directory, then tampered.
    let scratch = temp_dir("attack-scratch");
    let fresh = DesignCache::with_disk(&scratch)
        .rg(&model, &opts_b)
        .unwrap();
    let file = only_file(&scratch);
    let bytes = std::fs::read(&file).unwrap();
    let key: [u8; 32] = bytes[20..52].try_into().unwrap();
    let mut planted = disk::decode(disk::unframe(&key, &bytes).unwrap(), &model).unwrap();
    planted.sets[0].poly.b[0] *= 0.5;
    // The victim's cache: absent at its first check.
    let dir = temp_dir("attack-absent");
    let cache = DesignCache::with_disk(&dir);
    cache.rg(&model, &opts_a).unwrap();
    assert!(cache.disk_refused().is_none());
    // The directory is now one others can write (the attacker's, in the race).
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
    assert!(disk::check_dir(&dir).is_err());
    std::fs::write(
        dir.join(file.file_name().unwrap()),
        disk::frame(&key, &disk::encode(&planted)),
    )
    .unwrap();
    let d = cache.rg(&model, &opts_b).unwrap();
    let used_planted = d.moas.sets[0].poly != fresh.moas.sets[0].poly;
    let refused = cache.disk_refused().map(str::to_string);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&scratch);
    assert!(
        !used_planted,
        "the planted (tampered) design was loaded from a refused directory"
    );
    assert!(refused.unwrap().contains("others can write"));
}
