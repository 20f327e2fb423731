//! `safeloop-controller`: the remote controller daemon (see `governor::daemon`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;

/// Runs a Reference Governor or an MPC against a safeloop-actuator over UDP.
#[derive(Parser, Debug)]
#[command(version, about)]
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
    /// Override `controller.name`.
    #[arg(long)]
    controller: Option<String>,
    /// Override `log.path`.
    #[arg(long, value_name = "MCAP")]
    log: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("safeloop-controller: error: {e:#}");
            let user = e
                .downcast_ref::<governor::daemon::DaemonError>()
                .is_some_and(|d| d.is_user_error());
            ExitCode::from(if user { 2 } else { 1 })
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let (mut config, text) =
        daemon::config::load::<governor::daemon::ControllerConfig>(&args.config)
            .map_err(governor::daemon::DaemonError::from)?;
    if let Some(a) = args.listen {
        config.network.listen = a;
    }
    if let Some(a) = args.actuator {
        config.network.actuator = a;
    }
    if let Some(c) = args.controller {
        config.controller.name = c;
    }
    if let Some(l) = args.log {
        // Relative to the working directory, like any command-line path.
        let abs = std::env::current_dir()?.join(l);
        config.log = Some(governor::daemon::LogSection { path: abs });
    }
    let resolved = governor::daemon::resolve(config, text, &args.config)?;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))?;
    let summary = governor::daemon::run(resolved, stop)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
