//! Configuration errors name the file, the line and column, and the key.

use std::path::{Path, PathBuf};

use daemon::config::{ConfigError, load, parse, resolve_relative};
use serde::Deserialize;

#[derive(Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Config {
    name: String,
    period_ms: u64,
    link: Link,
    #[serde(default)]
    peers: Vec<Peer>,
}

#[derive(Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Link {
    listen: String,
    key_file: PathBuf,
    retries: Option<u32>,
}

#[derive(Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Peer {
    addr: String,
    weight: f64,
}

const GOOD: &str = r#"name = "bench"
period_ms = 5

[link]
listen = "127.0.0.1:9000"
key_file = "keys/session.key"
retries = 3

[[peers]]
addr = "10.0.0.1:1"
weight = 0.5
"#;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The error for `text`, with its parts.
fn invalid(text: &str) -> (String, Option<(usize, usize)>, Option<String>, String) {
    let e = parse::<Config>(text, Path::new("cfg/actuator.toml")).unwrap_err();
    let shown = e.to_string();
    match e {
        ConfigError::Invalid {
            position,
            key,
            message,
            ..
        } => (shown, position, key, message),
        other => panic!("not an Invalid error: {other}"),
    }
}

#[test]
fn a_good_file_loads_with_its_text() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "good.toml", GOOD);
    let (cfg, text): (Config, String) = load(&p).unwrap();
    assert_eq!(text, GOOD);
    assert_eq!(cfg.period_ms, 5);
    assert_eq!(cfg.link.key_file, PathBuf::from("keys/session.key"));
    assert_eq!(cfg.link.retries, Some(3));
    assert_eq!(
        cfg.peers,
        vec![Peer {
            addr: "10.0.0.1:1".into(),
            weight: 0.5
        }]
    );
}

#[test]
fn a_missing_file_names_the_path() {
    let e = load::<Config>(Path::new("/nonexistent/dir/actuator.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Read { .. }));
    let s = e.to_string();
    assert!(s.contains("/nonexistent/dir/actuator.toml"), "{s}");
}

#[test]
fn a_syntax_error_names_line_and_column() {
    let text = GOOD.replace("retries = 3", "retries = = 3");
    let (shown, position, key, _) = invalid(&text);
    assert_eq!(position.map(|p| p.0), Some(7), "{shown}");
    assert!(shown.starts_with("cfg/actuator.toml:7:"), "{shown}");
    assert_eq!(key, None);
    // An unclosed string.
    let (shown, position, ..) = invalid(&GOOD.replace("\"bench\"", "\"bench"));
    assert_eq!(position.map(|p| p.0), Some(1), "{shown}");
}

#[test]
fn a_type_error_names_the_key_and_the_value_position() {
    let text = GOOD.replace("period_ms = 5", "period_ms = \"five\"");
    let (shown, position, key, message) = invalid(&text);
    assert_eq!(position, Some((2, 13)), "{shown}");
    assert_eq!(key.as_deref(), Some("period_ms"), "{shown}");
    assert!(
        message.contains("string") || message.contains("integer"),
        "{message}"
    );
    assert!(
        shown.starts_with("cfg/actuator.toml:2:13: key `period_ms`: "),
        "{shown}"
    );

    let text = GOOD.replace("retries = 3", "retries = -1");
    let (shown, position, key, _) = invalid(&text);
    assert_eq!(position.map(|p| p.0), Some(7), "{shown}");
    assert_eq!(key.as_deref(), Some("link.retries"), "{shown}");

    let text = GOOD.replace("weight = 0.5", "weight = \"heavy\"");
    let (shown, position, key, _) = invalid(&text);
    assert_eq!(position.map(|p| p.0), Some(11), "{shown}");
    let key = key.unwrap();
    assert!(
        key.starts_with("peers") && key.ends_with("weight"),
        "{shown}"
    );
}

#[test]
fn an_unknown_key_is_rejected_and_named() {
    let text = GOOD.replace("retries = 3", "retires = 3");
    let (shown, position, _, message) = invalid(&text);
    assert!(message.contains("retires"), "{shown}");
    assert_eq!(position.map(|p| p.0), Some(7), "{shown}");
    // At the top level too.
    let text = format!("extra_knob = true\n{GOOD}");
    let (shown, position, _, message) = invalid(&text);
    assert!(message.contains("extra_knob"), "{shown}");
    assert_eq!(position.map(|p| p.0), Some(1), "{shown}");
}

#[test]
fn a_missing_key_is_named() {
    let text = GOOD.replace("listen = \"127.0.0.1:9000\"\n", "");
    let (shown, _, key, message) = invalid(&text);
    assert!(message.contains("listen"), "{shown}");
    assert_eq!(key.as_deref(), Some("link"), "{shown}");
}

#[test]
fn errors_from_load_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "bad.toml",
        &GOOD.replace("period_ms = 5", "period_ms = 5.5"),
    );
    let s = load::<Config>(&p).unwrap_err().to_string();
    assert!(s.starts_with(&format!("{}:2:", p.display())), "{s}");
    assert!(s.contains("period_ms"), "{s}");
}

#[test]
fn relative_paths_are_relative_to_the_config_directory() {
    let cfg = Path::new("/etc/safeloop/actuator.toml");
    assert_eq!(
        resolve_relative(cfg, Path::new("keys/session.key")),
        PathBuf::from("/etc/safeloop/keys/session.key")
    );
    assert_eq!(
        resolve_relative(cfg, Path::new("/var/log/run.mcap")),
        PathBuf::from("/var/log/run.mcap")
    );
    assert_eq!(
        resolve_relative(
            Path::new("configs/a.toml"),
            Path::new("../traces/bad.trace")
        ),
        PathBuf::from("configs/../traces/bad.trace")
    );
    // A config named without a directory lives in the current one.
    assert_eq!(
        resolve_relative(Path::new("a.toml"), Path::new("k.key")),
        PathBuf::from("k.key")
    );
}
