//! Long-running commands stop cleanly on SIGTERM (what `kill`, systemd and job runners send)
//! and still print what they counted.

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn netem_stops_on_sigterm_and_prints_its_counters() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_safeloop"))
        .args([
            "netem",
            "--listen",
            "127.0.0.1:0",
            "--forward",
            "127.0.0.1:9",
            "--json",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The banner comes once the sockets are bound and the handlers installed.
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut banner = String::new();
    err.read_line(&mut banner).unwrap();
    assert!(banner.starts_with("netem:"), "{banner}");
    assert!(
        !banner.contains("to 0.0.0.0:"),
        "announces an address the actuator cannot send to: {banner}"
    );
    // The handler is installed on the proxy's runtime right after the banner; give it a moment.
    std::thread::sleep(Duration::from_millis(300));
    let pid = child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("netem still running 20 s after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert_eq!(status.code(), Some(0), "status {status:?}, stdout {out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(
        v.get("uplink").is_some() && v.get("downlink").is_some(),
        "{v}"
    );
}
