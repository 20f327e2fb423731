//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

use netem::ArrivalProcess;

/// A fresh file path under the system temp dir, unique per process and name.
pub fn temp_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("netem-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir.join(name)
}

/// The next `n` flags of a process.
pub fn take(p: &mut dyn ArrivalProcess, n: usize) -> Vec<bool> {
    (0..n).map(|_| p.next()).collect()
}

/// Fraction of `true`.
pub fn mean(v: &[bool]) -> f64 {
    v.iter().filter(|&&b| b).count() as f64 / v.len() as f64
}

/// Parses a flag string like "1101" into arrivals.
pub fn flags(s: &str) -> Vec<bool> {
    s.chars()
        .filter(|c| !c.is_whitespace())
        .map(|c| c == '1')
        .collect()
}
