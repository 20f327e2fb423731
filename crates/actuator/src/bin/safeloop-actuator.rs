//! `safeloop-actuator`: the plant-side daemon (see `actuator::daemon`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;

/// Applies the smart-actuator law at every period and talks to safeloop-controller over UDP.
#[derive(Parser, Debug)]
#[command(version, about)]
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
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("safeloop-actuator: error: {e:#}");
            let user = e
                .downcast_ref::<actuator::daemon::DaemonError>()
                .is_some_and(|d| d.is_user_error());
            ExitCode::from(if user { 2 } else { 1 })
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let (mut config, text) = daemon::config::load::<actuator::daemon::ActuatorConfig>(&args.config)
        .map_err(actuator::daemon::DaemonError::from)?;
    if let Some(a) = args.listen {
        config.network.listen = a;
    }
    if let Some(a) = args.controller {
        config.network.controller = a;
    }
    if let Some(s) = args.service {
        config.plant.service = s;
    }
    if let Some(s) = args.steps {
        config.timing.steps = Some(s);
    }
    if let Some(l) = args.log {
        let abs = std::env::current_dir()?.join(l);
        config.log = Some(actuator::daemon::LogSection { path: abs });
    }
    let resolved = actuator::daemon::resolve(config, text, &args.config)?;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))?;
    let summary = actuator::daemon::run(resolved, stop)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
