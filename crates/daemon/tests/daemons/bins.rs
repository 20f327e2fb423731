//! Each daemon binary names itself (`-V`, `--help`) and describes its own job, not the
//! library's.

use std::process::Command;

use crate::harness::bin;

#[test]
fn every_daemon_names_itself_and_its_job() {
    for (name, job) in [
        ("safeloop-plant", "Simulates a plant"),
        ("safeloop-actuator", "smart-actuator law"),
        ("safeloop-controller", "Reference Governor or an MPC"),
    ] {
        let v = Command::new(bin(name)).arg("-V").output().unwrap();
        assert!(v.status.success());
        let text = String::from_utf8_lossy(&v.stdout);
        assert!(text.starts_with(&format!("{name} ")), "{name} -V: {text}");
        let help = Command::new(bin(name)).arg("--help").output().unwrap();
        let text = String::from_utf8_lossy(&help.stdout);
        let first = text.lines().next().unwrap_or("");
        assert!(first.contains(job), "{name} --help starts with {first:?}");
        assert!(
            !text.contains("All of safeloop's IO"),
            "{name} shows the library's about"
        );
    }
}
