//! `safeloop setup DIR`: a key and the three configuration files of one loop, consistent with
//! each other (same period, same key, the actuator law the controller is designed for).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use governor::reference::Reference;
use rand::RngCore;

use crate::error::CmdError;
use sim::{ControllerKind, ControllerOptions, DesignCache};

/// `safeloop setup` arguments.
#[derive(Args, Debug, Clone)]
pub struct SetupArgs {
    /// Directory to write safeloop.key, plant.toml, actuator.toml, controller.toml into.
    pub dir: PathBuf,
    /// Plant: segway, segway-nonlinear, double-integrator or a model file.
    #[arg(long, default_value = "segway")]
    pub plant: String,
    /// Controller (rg-rr, rg-au, rg-event, mpc-tracking, networked-mpc, none).
    #[arg(long, default_value = "rg-rr")]
    pub controller: String,
    /// Period in milliseconds.
    #[arg(long, default_value_t = 5.0)]
    pub period_ms: f64,
    /// Reference, tracked-output units (`step:5`, `step:5@1`, `const:0`).
    #[arg(long, default_value = "step:5")]
    pub reference: String,
    /// The actuator machine's address as the controller reaches it.
    #[arg(long, default_value = "127.0.0.1")]
    pub actuator_host: String,
    /// The controller machine's address as the actuator reaches it.
    #[arg(long, default_value = "127.0.0.1")]
    pub controller_host: String,
    /// UDP port the actuator listens on.
    #[arg(long, default_value_t = 47001)]
    pub actuator_port: u16,
    /// UDP port the controller listens on.
    #[arg(long, default_value_t = 47002)]
    pub controller_port: u16,
    /// iceoryx2 service between the actuator and the plant [default: safeloop/<plant>].
    #[arg(long)]
    pub service: Option<String>,
    /// MPC relative constraint margin in [0, 1) (e.g. 0.3 for segway-nonlinear).
    #[arg(long, default_value_t = 0.0)]
    pub margin: f64,
    /// Overwrite existing files.
    #[arg(long)]
    pub force: bool,
}

fn listen_any(host: &str, port: u16) -> String {
    if host.contains(':') && !host.starts_with('[') {
        format!("[::]:{port}")
    } else {
        format!("0.0.0.0:{port}")
    }
}

fn addr(host: &str, port: u16) -> String {
    if host.contains(':') && !host.starts_with('[') {
        format!("[{host}]:{port}")
    } else {
        format!("{host}:{port}")
    }
}

fn loopback(host: &str) -> bool {
    host == "127.0.0.1" || host == "localhost" || host == "::1"
}

fn toml_list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", items.join(", "))
}

fn write(path: &Path, text: &str, force: bool) -> Result<()> {
    if path.exists() && !force {
        return Err(CmdError::Exists {
            path: path.to_path_buf(),
        }
        .into());
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The files `safeloop setup` writes, as (name, text).
pub fn files(args: &SetupArgs) -> Result<Vec<(&'static str, String)>> {
    let kind: ControllerKind = args.controller.parse()?;
    let reference: Reference = args.reference.parse()?;
    if !(args.period_ms.is_finite() && args.period_ms > 0.0) {
        return Err(CmdError::option(
            "--period-ms",
            format!("{} is not a positive number", args.period_ms),
        )
        .into());
    }
    let lp = kind.plant_loop();
    let model = plant::builtin::model(&args.plant, lp, Some(args.period_ms / 1000.0))?;
    if reference.dim() != model.c_out.nrows() {
        return Err(CmdError::option(
            format!("--reference `{}`", args.reference),
            format!(
                "{} value(s), plant `{}` tracks {}",
                reference.dim(),
                model.name,
                model.c_out.nrows()
            ),
        )
        .into());
    }
    let opts = ControllerOptions {
        margin: args.margin,
        weights: sim::MpcWeights::for_builtin(&args.plant),
        ..ControllerOptions::default()
    };
    let spec = sim::catalogue::actuator_spec(kind, &model, &opts, &DesignCache::new())?;
    let spec_toml = toml::to_string(&spec).context("actuator section")?;
    let loop_name = match lp {
        plant::Loop::PreStabilized => "pre-stabilized",
        plant::Loop::OpenLoop => "open-loop",
    };
    let service = args
        .service
        .clone()
        .unwrap_or_else(|| format!("safeloop/{}", args.plant.replace(['/', '.', ' '], "-")));
    let (a_listen, c_listen) = if loopback(&args.actuator_host) && loopback(&args.controller_host) {
        (
            addr(&args.actuator_host, args.actuator_port),
            addr(&args.controller_host, args.controller_port),
        )
    } else {
        (
            listen_any(&args.actuator_host, args.actuator_port),
            listen_any(&args.controller_host, args.controller_port),
        )
    };
    let u0 = vec![0.0; model.m()];
    let x0 = vec![0.0; model.n()];
    let plant = format!(
        "# safeloop-plant: the plant process, on the robot's board next to the actuator.\n\
         [plant]\nmodel = \"{}\"\nloop = \"{loop_name}\"\nperiod_ms = {:?}\nx0 = {}\ndisturbance = \"none\"\nseed = 1\n\n\
         [link]\nservice = \"{service}\"\n\n[log]\npath = \"plant.mcap\"\n",
        args.plant,
        args.period_ms,
        toml_list(&x0)
    );
    let actuator = format!(
        "# safeloop-actuator: the clock master, on the robot's board.\n\
         [network]\nlisten = \"{a_listen}\"\ncontroller = \"{}\"\nkey_file = \"safeloop.key\"\n\n\
         [loop]\nperiod_ms = {:?}\nu0 = {}\n\n[actuator]\n{spec_toml}\n\
         [plant]\nservice = \"{service}\"\n\n[log]\npath = \"actuator.mcap\"\n",
        addr(&args.controller_host, args.controller_port),
        args.period_ms,
        toml_list(&u0)
    );
    let margin = if args.margin > 0.0 {
        format!("margin = {:?}\n", args.margin)
    } else {
        String::new()
    };
    let controller = format!(
        "# safeloop-controller: the remote controller, on the PC.\n\
         [network]\nlisten = \"{c_listen}\"\nactuator = \"{}\"\nkey_file = \"safeloop.key\"\n\n\
         [loop]\nperiod_ms = {:?}\n\n[controller]\nname = \"{}\"\nplant = \"{}\"\nreference = \"{}\"\n{margin}\n\
         [log]\npath = \"controller.mcap\"\n",
        addr(&args.actuator_host, args.actuator_port),
        args.period_ms,
        args.controller,
        args.plant,
        reference
    );
    Ok(vec![
        ("plant.toml", plant),
        ("actuator.toml", actuator),
        ("controller.toml", controller),
    ])
}

/// Runs `safeloop setup`.
pub fn run(args: SetupArgs) -> Result<()> {
    let files = files(&args)?;
    std::fs::create_dir_all(&args.dir)
        .with_context(|| format!("creating {}", args.dir.display()))?;
    let key_path = args.dir.join("safeloop.key");
    if key_path.exists() && !args.force {
        return Err(CmdError::Exists { path: key_path }.into());
    }
    let mut key = [0u8; 32];
    rand::rng().fill_bytes(&mut key);
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    {
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt as _;
            opts.mode(0o600);
        }
        let mut f = opts
            .open(&key_path)
            .with_context(|| format!("writing {}", key_path.display()))?;
        writeln!(f, "{hex}").with_context(|| format!("writing {}", key_path.display()))?;
    }
    for (name, text) in &files {
        write(&args.dir.join(name), text, args.force)?;
    }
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
