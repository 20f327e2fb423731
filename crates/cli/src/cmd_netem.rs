//! `safeloop netem`: the userspace loss-injection UDP proxy between controller and actuator.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use daemon::proxy::{self, ProxyConfig, ProxyError};
use netem::channel::ChannelSpec;

use crate::error::CmdError;

fn parse_channel(s: &str) -> Result<ChannelSpec, String> {
    s.parse::<ChannelSpec>().map_err(|e| e.to_string())
}

/// `safeloop netem` arguments.
#[derive(Args, Debug, Clone)]
pub struct NetemArgs {
    /// Where the controller sends its uplink packets (e.g. 0.0.0.0:9000).
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub listen: SocketAddr,
    /// The actuator's address; uplink packets go there.
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub forward: SocketAddr,
    /// Local address of the socket that talks to the actuator: configure the actuator
    /// to send its downlink there [default: any free port, printed at start].
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub forward_bind: Option<SocketAddr>,
    /// The controller's address, for downlink packets that arrive before it has sent anything
    /// (a controller daemon waits for its first downlink) [default: learnt from its uplink].
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub controller: Option<SocketAddr>,
    /// Uplink (controller -> actuator) channel: perfect, bernoulli:P, piecewise:P@T0,...,
    /// gilbert-elliott:p,r,h,k, trace:PATH (P = arrival probability).
    #[arg(long, value_parser = parse_channel, default_value = "perfect")]
    pub uplink: ChannelSpec,
    /// Downlink (actuator -> controller) channel, same syntax.
    #[arg(long, value_parser = parse_channel, default_value = "perfect")]
    pub downlink: ChannelSpec,
    /// Seed of the random channel models.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Loop period: 5ms, 0.005s, 0.005 [default: the trace's period, else 5ms].
    #[arg(long, value_name = "TIME", value_parser = crate::args::seconds, allow_hyphen_values = true)]
    pub period: Option<f64>,
    /// Extra one-way delay per forwarded packet: 2ms, 0.002s, 0 [default: 0].
    #[arg(long, value_name = "TIME", value_parser = crate::args::seconds_or_zero, allow_hyphen_values = true)]
    pub delay: Option<f64>,
    /// Extra one-way delay per forwarded packet, in ms (the older spelling of --delay).
    #[arg(long, value_name = "MS", default_value_t = 0.0, value_parser = crate::args::finite, allow_hyphen_values = true, conflicts_with = "delay")]
    pub delay_ms: f64,
    /// Stop after this long: 30, 30s, 500ms [default: run until SIGINT].
    #[arg(long, value_name = "TIME", value_parser = crate::args::seconds, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Print the final counters as JSON.
    #[arg(long)]
    pub json: bool,
}

fn secs(what: &str, v: f64) -> Result<Duration> {
    if !(0.0..=1e9).contains(&v) {
        return Err(CmdError::option(
            format!("--{what}"),
            format!("{v} is not a non-negative number of seconds"),
        )
        .into());
    }
    Ok(Duration::from_secs_f64(v))
}

/// The address the actuator must send its downlink to. A socket bound to 0.0.0.0 (or ::) is
/// announced with the local address the OS routes to the actuator from, since "0.0.0.0" is not
/// an address the actuator can send to.
fn reply_addr(bound: SocketAddr, actuator: SocketAddr) -> String {
    if !bound.ip().is_unspecified() {
        return bound.to_string();
    }
    let any: SocketAddr = if actuator.is_ipv4() {
        (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    // connect() on UDP sends nothing: it only asks the routing table for the source address.
    let routed = std::net::UdpSocket::bind(any)
        .and_then(|s| s.connect(actuator).and_then(|()| s.local_addr()));
    match routed {
        Ok(local) => format!(
            "{} (bound on every interface)",
            SocketAddr::new(local.ip(), bound.port())
        ),
        Err(_) => format!("port {} on any of this host's addresses", bound.port()),
    }
}

/// Runs the proxy until `--duration` passes, SIGINT or SIGTERM, then prints the counters.
pub fn run(args: NetemArgs) -> Result<()> {
    let period = match args.period {
        Some(p) => p,
        None => proxy::trace_period(&[&args.uplink, &args.downlink])?.unwrap_or(0.005),
    };
    let mut cfg = ProxyConfig::new(args.listen, args.forward);
    if let Some(b) = args.forward_bind {
        cfg.forward_bind = b;
    }
    cfg.controller = args.controller;
    cfg.uplink = args.uplink;
    cfg.downlink = args.downlink;
    cfg.seed = args.seed;
    cfg.period = period;
    cfg.delay = match args.delay {
        Some(d) => secs("delay", d)?,
        None => secs("delay-ms", args.delay_ms / 1000.0)?,
    };
    cfg.duration = args.duration.map(|d| secs("duration", d)).transpose()?;
    cfg.stop_on_sigint = true;
    let spec_text = format!("uplink {} / downlink {}", cfg.uplink, cfg.downlink);
    let handle = proxy::spawn(cfg).map_err(|e| match e {
        // Keep the channel error itself in the chain: it is the input's fault (exit code 2).
        ProxyError::Channel(c) => anyhow::Error::new(c),
        other => anyhow::Error::new(other),
    })?;
    eprintln!(
        "netem: controller -> {} -> actuator {} (replies from the actuator to {}); {spec_text}; Ctrl-C or SIGTERM stops",
        handle.listen_addr(),
        args.forward,
        reply_addr(handle.forward_local_addr(), args.forward)
    );
    let counters = handle.join().context("netem proxy")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&counters)?);
    } else {
        print!("{counters}");
    }
    Ok(())
}
