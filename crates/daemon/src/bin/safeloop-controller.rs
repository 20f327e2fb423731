//! `safeloop-controller`: the remote controller daemon (see `daemon::controller`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use daemon::controller::{self, Overrides};

/// Runs a Reference Governor or an MPC against a safeloop-actuator over UDP.
#[derive(Parser, Debug)]
#[command(name = "safeloop-controller", version)]
struct Args {
    /// The configuration file (TOML; see the README).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Override `network.listen`.
    #[arg(long, value_name = "ADDR")]
    listen: Option<std::net::SocketAddr>,
    /// Override `network.actuator`.
    #[arg(long, value_name = "ADDR")]
    actuator: Option<std::net::SocketAddr>,
    /// Override `controller.name`: none, rg-event, rg-rr, rg-au, mpc-tracking, mpc-tracking-robust, networked-mpc.
    #[arg(long, value_parser = |s: &str| s.parse::<sim::ControllerKind>().map_err(|e| e.to_string()))]
    controller: Option<sim::ControllerKind>,
    /// Override `log.path`.
    #[arg(long, value_name = "MCAP")]
    log: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let multi_log = args.log.clone();
    let overrides = Overrides {
        listen: args.listen,
        actuator: args.actuator,
        controller: args.controller,
        log: args.log,
    };
    // A `[multi]` table: the controller serving N actuators (its own sockets per agent).
    if daemon::multi::is_multi(&args.config) {
        let given = [
            ("--listen", args.listen.is_some()),
            ("--actuator", args.actuator.is_some()),
            ("--controller", args.controller.is_some()),
        ];
        return daemon::shell::main("safeloop-controller", || {
            daemon::multi::main(&args.config, multi_log, &given)
        });
    }
    daemon::shell::main("safeloop-controller", || {
        controller::main(&args.config, overrides)
    })
}
