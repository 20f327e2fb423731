//! `safeloop setup DIR`: a key and the three configuration files of one loop, consistent with
//! each other (same period, same key, the actuator law the controller is designed for). The
//! files are `daemon::setup`'s; this is the command line around it.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use daemon::setup::SetupOptions;

use crate::args;

fn controller_name(s: &str) -> Result<String, String> {
    args::controller(s).map(|k| k.name().to_string())
}

fn reference_text(s: &str) -> Result<String, String> {
    args::reference(s).map(|r| r.to_string())
}

/// `safeloop setup` arguments.
#[derive(Args, Debug, Clone)]
pub struct SetupArgs {
    /// Directory to write safeloop.key, plant.toml, actuator.toml, controller.toml into.
    pub dir: PathBuf,
    /// Plant: segway, segway-nonlinear, double-integrator, a model file *.toml, or a
    /// multi-agent plant (segway-pair, segway-line:N: one controller, per-agent files).
    #[arg(long, default_value = "segway", value_parser = crate::sim_multi_setup::plant_arg)]
    pub plant: String,
    /// Controller: none, rg-event, rg-rr, rg-au, mpc-tracking, networked-mpc, mpc-tracking-robust.
    #[arg(long, default_value = "rg-rr", value_parser = controller_name)]
    pub controller: String,
    /// Loop period: 5ms, 0.005s, 0.005 [default: 5ms].
    #[arg(long, value_parser = args::seconds, allow_hyphen_values = true, conflicts_with = "period_ms")]
    pub period: Option<f64>,
    /// Loop period in milliseconds (the older spelling of --period).
    #[arg(long, value_parser = args::millis, allow_hyphen_values = true)]
    pub period_ms: Option<f64>,
    /// Reference in tracked-output units: step:A, step:A@T, const:A, piecewise:A@T0;B@T1;...,
    /// waypoints:A@T0;B@T1;..., ramp:A@T0..T1.
    #[arg(long, default_value = "step:5", value_parser = reference_text, allow_hyphen_values = true)]
    pub reference: String,
    /// The actuator machine's address (IP or host name, resolved here) as the controller
    /// reaches it.
    #[arg(long, default_value = "127.0.0.1", value_parser = args::host)]
    pub actuator_host: String,
    /// The controller machine's address (IP or host name, resolved here) as the actuator
    /// reaches it.
    #[arg(long, default_value = "127.0.0.1", value_parser = args::host)]
    pub controller_host: String,
    /// UDP port the actuator listens on.
    #[arg(long, default_value_t = 47001)]
    pub actuator_port: u16,
    /// UDP port the controller listens on.
    #[arg(long, default_value_t = 47002)]
    pub controller_port: u16,
    /// iceoryx2 service between the actuator and the plant (default: `safeloop/<plant>`).
    #[arg(long)]
    pub service: Option<String>,
    /// MPC relative constraint margin in [0, 1) (e.g. 0.3 for segway-nonlinear).
    #[arg(long, default_value_t = 0.0, value_parser = args::margin, allow_hyphen_values = true)]
    pub margin: f64,
    /// The loop id both daemons tag their packets with (default: a random one).
    #[arg(long)]
    pub loop_id: Option<u64>,
    /// Overwrite existing files.
    #[arg(long)]
    pub force: bool,
}

impl SetupArgs {
    /// The loop these arguments describe.
    pub fn options(&self) -> SetupOptions {
        SetupOptions {
            plant: self.plant.clone(),
            controller: self.controller.clone(),
            period_ms: self
                .period
                .map(|s| s * 1e3)
                .or(self.period_ms)
                .unwrap_or(5.0),
            reference: self.reference.clone(),
            actuator_host: self.actuator_host.clone(),
            controller_host: self.controller_host.clone(),
            actuator_port: self.actuator_port,
            controller_port: self.controller_port,
            service: self.service.clone(),
            margin: self.margin,
            loop_id: self.loop_id,
        }
    }
}

/// Runs `safeloop setup`.
pub fn run(args: SetupArgs) -> Result<()> {
    let period_ms = args.period.map(|s| s * 1e3).or(args.period_ms);
    if let Some(r) =
        crate::sim_multi_setup::setup(&args.options(), period_ms, &args.dir, args.force)
    {
        return r;
    }
    daemon::setup::write(&args.options(), &args.dir, args.force)?;
    let d = args.dir.display();
    println!(
        "wrote {d}/{{safeloop.key, plant.toml, actuator.toml, controller.toml}}\n\
         on the robot's board:  safeloop-plant --config {d}/plant.toml &\n\
         \x20                      safeloop-actuator --config {d}/actuator.toml\n\
         on the PC:             safeloop-controller --config {d}/controller.toml\n\
         copy safeloop.key to both machines (it is the shared secret; keep it 0600)."
    );
    Ok(())
}
