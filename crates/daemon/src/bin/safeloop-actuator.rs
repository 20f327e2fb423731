//! `safeloop-actuator`: the plant-side daemon (see `daemon::actuator`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use daemon::actuator::{self, Overrides};

/// Applies the smart-actuator law at every period and talks to safeloop-controller over UDP.
#[derive(Parser, Debug)]
#[command(name = "safeloop-actuator", version)]
struct Args {
    /// The configuration file (TOML; see the README).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Override `network.listen`.
    #[arg(long, value_name = "ADDR")]
    listen: Option<std::net::SocketAddr>,
    /// Override `network.controller`.
    #[arg(long, value_name = "ADDR")]
    controller: Option<std::net::SocketAddr>,
    /// Override `plant.service`.
    #[arg(long)]
    service: Option<String>,
    /// Override `loop.steps`.
    #[arg(long)]
    steps: Option<u64>,
    /// Override `log.path`.
    #[arg(long, value_name = "MCAP")]
    log: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let overrides = Overrides {
        listen: args.listen,
        controller: args.controller,
        service: args.service,
        steps: args.steps,
        log: args.log,
    };
    daemon::shell::main("safeloop-actuator", || {
        actuator::main(&args.config, overrides)
    })
}
