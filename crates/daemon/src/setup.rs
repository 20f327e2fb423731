//! A key and the three configuration files of one loop (`safeloop setup DIR`), consistent with
//! each other: same period, same key, the actuator law the controller is designed for.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use actuator::ActuatorSpec;
use governor::reference::Reference;
use governor::registry::{self, ControllerError, ControllerOptions, Family};
use plant::LinearModel;
use rand::RngCore;

/// What one loop is made of, and where its machines are.
#[derive(Debug, Clone)]
pub struct SetupOptions {
    /// Plant: a builtin name or a model file.
    pub plant: String,
    /// Controller name.
    pub controller: String,
    /// Period in milliseconds.
    pub period_ms: f64,
    /// Reference, tracked-output units (`step:5`, `step:5@1`, `const:0`).
    pub reference: String,
    /// The actuator machine's address as the controller reaches it.
    pub actuator_host: String,
    /// The controller machine's address as the actuator reaches it.
    pub controller_host: String,
    /// UDP port the actuator listens on.
    pub actuator_port: u16,
    /// UDP port the controller listens on.
    pub controller_port: u16,
    /// iceoryx2 service between the actuator and the plant (default: `safeloop/<plant>`).
    pub service: Option<String>,
    /// MPC relative constraint margin in [0, 1).
    pub margin: f64,
}

impl Default for SetupOptions {
    /// The defaults of `safeloop setup`: `rg-rr` on the Segway at 5 ms, all on loopback.
    fn default() -> Self {
        SetupOptions {
            plant: "segway".into(),
            controller: "rg-rr".into(),
            period_ms: 5.0,
            reference: "step:5".into(),
            actuator_host: "127.0.0.1".into(),
            controller_host: "127.0.0.1".into(),
            actuator_port: 47001,
            controller_port: 47002,
            service: None,
            margin: 0.0,
        }
    }
}

/// Why the files could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// An unknown controller, or one that cannot be designed for the plant.
    #[error("--controller")]
    Controller(#[from] ControllerError),
    /// The reference does not parse.
    #[error("--reference `{text}`")]
    Reference {
        /// As given.
        text: String,
        /// Why.
        #[source]
        source: governor::reference::ParseError,
    },
    /// The reference has the wrong number of values for the plant.
    #[error("--reference `{text}`: {found} value(s), plant `{plant}` tracks {tracks}")]
    ReferenceDim {
        /// As given.
        text: String,
        /// Its values.
        found: usize,
        /// The plant.
        plant: String,
        /// The plant's tracked outputs.
        tracks: usize,
    },
    /// The period is not a positive number.
    #[error("--period-ms: {0} is not a positive number")]
    Period(f64),
    /// The plant could not be built.
    #[error("--plant `{name}`")]
    Plant {
        /// As given.
        name: String,
        /// Why.
        #[source]
        source: plant::PlantError,
    },
    /// The actuator section could not be serialized (a bug).
    #[error("actuator section")]
    Toml(#[source] toml::ser::Error),
    /// A file exists and `force` was not given.
    #[error("{} exists (use --force to overwrite)", .0.display())]
    Exists(PathBuf),
    /// A file or the directory could not be written.
    #[error("writing {}", path.display())]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

impl SetupError {
    /// 2 for the options at fault (controller, reference, period, plant, an existing file),
    /// 1 for a failed write or a bug.
    pub fn exit_code(&self) -> u8 {
        match self {
            SetupError::Controller(_)
            | SetupError::Reference { .. }
            | SetupError::ReferenceDim { .. }
            | SetupError::Period(_)
            | SetupError::Plant { .. }
            | SetupError::Exists(_) => 2,
            SetupError::Toml(_) | SetupError::Write { .. } => 1,
        }
    }
}

/// The plant-side actuator that controller `name` is designed for. For `mpc-tracking` this
/// builds the MPC design (its terminal gain K goes to the actuator).
fn actuator_spec(
    name: &str,
    model: &LinearModel,
    opts: &ControllerOptions,
) -> Result<ActuatorSpec, ControllerError> {
    match name {
        "none" | "rg-event" | "rg-rr" => Ok(ActuatorSpec::ZeroOrderHold {}),
        "rg-au" => Ok(ActuatorSpec::Integrator {}),
        "mpc-tracking" => {
            let design = registry::mpc_design(model, opts, opts.terminal).map_err(|e| {
                ControllerError::Design {
                    name: name.to_string(),
                    reason: e.to_string(),
                }
            })?;
            Ok(ActuatorSpec::Mpc {
                gain: design.gain_rows(),
            })
        }
        "networked-mpc" => Ok(ActuatorSpec::SequenceBuffer {}),
        _ => Err(ControllerError::Unknown {
            name: name.to_string(),
        }),
    }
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

/// The configuration files of the loop, as (name, text): `plant.toml`, `actuator.toml`,
/// `controller.toml`.
pub fn files(args: &SetupOptions) -> Result<Vec<(&'static str, String)>, SetupError> {
    let family = registry::family(&args.controller)?;
    let reference: Reference = args
        .reference
        .parse()
        .map_err(|source| SetupError::Reference {
            text: args.reference.clone(),
            source,
        })?;
    if !(args.period_ms.is_finite() && args.period_ms > 0.0) {
        return Err(SetupError::Period(args.period_ms));
    }
    let lp = match family {
        Family::ReferenceGovernor => plant::Loop::PreStabilized,
        Family::Mpc => plant::Loop::OpenLoop,
    };
    let model = plant::builtin::model(&args.plant, lp, Some(args.period_ms / 1000.0)).map_err(
        |source| SetupError::Plant {
            name: args.plant.clone(),
            source,
        },
    )?;
    if reference.dim() != model.c_out.nrows() {
        return Err(SetupError::ReferenceDim {
            text: args.reference.clone(),
            found: reference.dim(),
            plant: model.name.clone(),
            tracks: model.c_out.nrows(),
        });
    }
    let opts = ControllerOptions {
        margin: args.margin,
        ..ControllerOptions::default()
    };
    let spec = actuator_spec(&args.controller, &model, &opts)?;
    let spec_toml = toml::to_string(&spec).map_err(SetupError::Toml)?;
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

fn write_file(path: &Path, text: &str, force: bool) -> Result<(), SetupError> {
    if path.exists() && !force {
        return Err(SetupError::Exists(path.to_path_buf()));
    }
    std::fs::write(path, text).map_err(|source| SetupError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes a fresh key (`safeloop.key`, mode 0600) and the three [`files`] into `dir`, which
/// is created; an existing file is overwritten only with `force`.
pub fn write(args: &SetupOptions, dir: &Path, force: bool) -> Result<(), SetupError> {
    let files = files(args)?;
    std::fs::create_dir_all(dir).map_err(|source| SetupError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    let key_path = dir.join("safeloop.key");
    if key_path.exists() && !force {
        return Err(SetupError::Exists(key_path));
    }
    let mut key = [0u8; 32];
    rand::rng().fill_bytes(&mut key);
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let key_err = |source| SetupError::Write {
        path: key_path.clone(),
        source,
    };
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        opts.mode(0o600);
    }
    let mut f = opts.open(&key_path).map_err(key_err)?;
    writeln!(f, "{hex}").map_err(key_err)?;
    for (name, text) in &files {
        write_file(&dir.join(name), text, force)?;
    }
    Ok(())
}
