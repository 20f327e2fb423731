//! The value parsers every subcommand shares, so that one option means one syntax everywhere:
//! one duration parser (`5ms`, `0.005s`, `0.005`), plant and controller names with "did you
//! mean", finite numbers, and addresses that may name a host.

use std::net::{SocketAddr, ToSocketAddrs};

use governor::reference::{Reference, did_you_mean, parse_seconds};
use netem::channel::ChannelSpec;
use sim::ControllerKind;

/// The builtin plant names.
pub const PLANTS: &[&str] = &["segway", "segway-nonlinear", "double-integrator"];

/// Help text of every `--plant`.
pub const PLANT_HELP: &str =
    "Plant: segway, segway-nonlinear, double-integrator, or a model file *.toml";

/// A time: `5ms`, `0.005s`, `0.005` (seconds), `10us`; positive and finite.
pub fn seconds(s: &str) -> Result<f64, String> {
    parse_seconds(s).map_err(|e| e.to_string())
}

/// A time that may be zero (`0`, `0ms`): delays.
pub fn seconds_or_zero(s: &str) -> Result<f64, String> {
    let t = s.trim();
    if t.trim_end_matches(|c: char| c.is_ascii_alphabetic())
        .trim()
        .parse::<f64>()
        == Ok(0.0)
    {
        return Ok(0.0);
    }
    seconds(s)
}

/// A controller name, with the list and a "did you mean" when it is unknown.
pub fn controller(s: &str) -> Result<ControllerKind, String> {
    s.parse::<ControllerKind>().map_err(|e| e.to_string())
}

/// The controller names, for help texts.
pub fn controller_names() -> String {
    ControllerKind::ALL
        .iter()
        .map(|k| k.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A builtin plant name or a model file `*.toml` (checked when it is read).
pub fn plant(s: &str) -> Result<String, String> {
    if PLANTS.contains(&s) || plant::file::is_model_file(s) {
        return Ok(s.to_string());
    }
    // The multi-agent plants are handled before this parser; a misspelling of one is still
    // worth a suggestion.
    const ALL: &[&str] = &[
        "segway",
        "segway-nonlinear",
        "double-integrator",
        "segway-pair",
        "segway-line:N",
    ];
    Err(format!(
        "unknown plant `{s}`: expected one of {}, or a model file *.toml{}",
        ALL.join(", "),
        did_you_mean(s, ALL)
    ))
}

/// A channel spec.
pub fn channel(s: &str) -> Result<ChannelSpec, String> {
    s.parse::<ChannelSpec>().map_err(|e| e.to_string())
}

/// A reference spec.
pub fn reference(s: &str) -> Result<Reference, String> {
    s.parse::<Reference>().map_err(|e| e.to_string())
}

/// A finite number.
pub fn finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("`{s}` is not a finite number")),
    }
}

/// A margin in [0, 1).
pub fn margin(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (0.0..1.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` is not a margin in [0, 1)")),
    }
}

/// A positive finite number of milliseconds (`--period-ms`).
pub fn millis(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a positive finite number of milliseconds"
        )),
    }
}

/// Numbers given as one comma-separated value (`--x0 1,2`).
#[derive(Debug, Clone, PartialEq)]
pub struct Numbers(pub Vec<f64>);

/// A vector `1,2` of finite numbers (`--x0`).
pub fn vector(s: &str) -> Result<Numbers, String> {
    s.split(',')
        .enumerate()
        .map(|(i, v)| {
            finite(v).map_err(|_| format!("entry {}: `{}` is not a finite number", i + 1, v.trim()))
        })
        .collect::<Result<Vec<f64>, String>>()
        .map(Numbers)
}

/// `HOST:PORT` or `IP:PORT`: a host name is resolved (IPv4 first), with an error that says
/// it did not resolve.
pub fn address(s: &str) -> Result<SocketAddr, String> {
    if let Ok(a) = s.parse::<SocketAddr>() {
        return Ok(a);
    }
    let Some((host, port)) = s.rsplit_once(':') else {
        return Err(format!("`{s}` is not HOST:PORT"));
    };
    let port: u16 = port
        .parse()
        .map_err(|_| format!("`{s}`: port `{port}` is not in 0..=65535"))?;
    let found: Vec<SocketAddr> = (host, port)
        .to_socket_addrs()
        .map_err(|e| format!("`{s}`: host `{host}` does not resolve ({e})"))?
        .collect();
    found
        .iter()
        .find(|a| a.is_ipv4())
        .or(found.first())
        .copied()
        .ok_or_else(|| format!("`{s}`: host `{host}` resolves to no address"))
}

/// A host name or IP address resolved to an IP (IPv4 first), for files that take an address.
pub fn host(s: &str) -> Result<String, String> {
    if s.parse::<std::net::IpAddr>().is_ok() {
        return Ok(s.to_string());
    }
    address(&format!("{s}:0")).map(|a| a.ip().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_duration_syntax() {
        for (text, want) in [
            ("5ms", 0.005),
            ("0.005s", 0.005),
            ("0.005", 0.005),
            ("10us", 1e-5),
        ] {
            assert!((seconds(text).unwrap() - want).abs() < 1e-15, "{text}");
        }
        assert!(seconds("-1").unwrap_err().contains("positive"));
        assert_eq!(seconds_or_zero("0ms"), Ok(0.0));
        assert!(seconds_or_zero("-2ms").is_err());
    }

    #[test]
    fn names_suggest_the_closest() {
        assert!(
            controller("rg-r")
                .unwrap_err()
                .contains("did you mean `rg-rr`")
        );
        assert!(
            plant("segwya")
                .unwrap_err()
                .contains("did you mean `segway`")
        );
        assert_eq!(plant("my.toml").unwrap(), "my.toml");
    }

    #[test]
    fn hosts_resolve() {
        assert_eq!(host("127.0.0.1").unwrap(), "127.0.0.1");
        assert_eq!(host("localhost").unwrap(), "127.0.0.1");
        assert!(address("localhost:47001").unwrap().ip().is_loopback());
        assert!(
            address("no-such-host.invalid:1")
                .unwrap_err()
                .contains("does not resolve")
        );
        assert!(address("x").is_err());
    }
}
