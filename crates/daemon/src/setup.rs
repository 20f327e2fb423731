//! A key and the three configuration files of one loop (`safeloop setup DIR`), consistent with
//! each other: same period, same key, the actuator law the controller is designed for.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use std::net::{SocketAddr, ToSocketAddrs};

use governor::reference::Reference;
use rand::RngCore;
use serde::Serialize;
use sim::{CatalogueError, ControllerKind, ControllerOptions, ControllerSection, DesignCache};

use crate::shell::LogSection;
use crate::{actuator, controller, plant as plant_daemon};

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
    /// The loop id both configurations get (default: a random one, so that two loops set up
    /// with the same key never take each other's packets).
    pub loop_id: Option<u64>,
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
            loop_id: None,
        }
    }
}

/// Why the files could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// An unknown controller, or one that cannot be designed for the plant.
    #[error("--controller")]
    Controller(#[from] CatalogueError),
    /// A host that does not resolve to an address.
    #[error("{flag} `{host}`: not an address and does not resolve")]
    Host {
        /// `--actuator-host` or `--controller-host`.
        flag: &'static str,
        /// As given.
        host: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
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
    /// The period is not in [0.001, 10000] ms.
    #[error("--period-ms: {0} is not a period in [0.001, 10000] ms")]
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
    /// The written controller section does not resolve to a design (a bug).
    #[error("controller section: {0}")]
    Design(String),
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
            SetupError::Controller(e) => e.exit_code(),
            SetupError::Host { .. }
            | SetupError::Reference { .. }
            | SetupError::ReferenceDim { .. }
            | SetupError::Period(_)
            | SetupError::Plant { .. }
            | SetupError::Exists(_) => 2,
            SetupError::Toml(_) | SetupError::Design(_) | SetupError::Write { .. } => 1,
        }
    }
}

/// `host:port` as an address: an IP as it is, a name resolved (its first address).
fn resolve(flag: &'static str, host: &str, port: u16) -> Result<SocketAddr, SetupError> {
    let err = |source| SetupError::Host {
        flag,
        host: host.to_string(),
        source,
    };
    (host, port)
        .to_socket_addrs()
        .map_err(err)?
        .next()
        .ok_or_else(|| err(std::io::Error::other("no address")))
}

fn loopback(a: &SocketAddr) -> bool {
    a.ip().is_loopback()
}

/// The wildcard address of `a`'s family, at `a`'s port (listen on every interface).
fn any(a: &SocketAddr) -> SocketAddr {
    match a {
        SocketAddr::V4(_) => SocketAddr::from(([0, 0, 0, 0], a.port())),
        SocketAddr::V6(_) => SocketAddr::from(([0u16; 8], a.port())),
    }
}

/// A file with a comment line on top, the rest the serialized `config`.
fn with_header(header: &str, config: &impl Serialize) -> Result<String, SetupError> {
    Ok(format!(
        "# {header}\n{}",
        toml::to_string(config).map_err(SetupError::Toml)?
    ))
}

/// The configuration files of the loop, as (name, text): `plant.toml`, `actuator.toml`,
/// `controller.toml`, each the serialized configuration type its daemon reads.
pub fn files(args: &SetupOptions) -> Result<Vec<(&'static str, String)>, SetupError> {
    files_with(args, &DesignCache::new())
}

/// [`files`] with the designs (the monitor's set) taken from `cache`: a caller that sets up
/// many loops of one design, or whose controller reads the same disk cache, builds it once.
pub fn files_with(
    args: &SetupOptions,
    cache: &DesignCache,
) -> Result<Vec<(&'static str, String)>, SetupError> {
    let kind: ControllerKind = args.controller.parse()?;
    let reference: Reference = args
        .reference
        .parse()
        .map_err(|source| SetupError::Reference {
            text: args.reference.clone(),
            source,
        })?;
    // The daemons count time in nanoseconds: a period must be at least a microsecond.
    if !(args.period_ms.is_finite() && (1e-3..=10_000.0).contains(&args.period_ms)) {
        return Err(SetupError::Period(args.period_ms));
    }
    let lp = kind.plant_loop();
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
        weights: sim::MpcWeights::for_builtin(&args.plant),
        ..ControllerOptions::default()
    };
    let spec = sim::catalogue::actuator_spec(kind, &model, &opts, cache)?;
    let service = args
        .service
        .clone()
        .unwrap_or_else(|| format!("safeloop/{}", args.plant.replace(['/', '.', ' '], "-")));
    let actuator_addr = resolve("--actuator-host", &args.actuator_host, args.actuator_port)?;
    let controller_addr = resolve(
        "--controller-host",
        &args.controller_host,
        args.controller_port,
    )?;
    if actuator_addr.is_ipv4() != controller_addr.is_ipv4() {
        return Err(SetupError::Host {
            flag: "--controller-host",
            host: args.controller_host.clone(),
            source: std::io::Error::other(format!(
                "{controller_addr} and the actuator's {actuator_addr} are of different address families: the daemons could not reach each other"
            )),
        });
    }
    // On one machine each daemon listens where the other sends; across two, on every interface.
    let (a_listen, c_listen) = if loopback(&actuator_addr) && loopback(&controller_addr) {
        (actuator_addr, controller_addr)
    } else {
        (any(&actuator_addr), any(&controller_addr))
    };
    let log = |path: &str| {
        Some(LogSection {
            path: PathBuf::from(path),
        })
    };
    let key_file = PathBuf::from("safeloop.key");
    // TOML integers are i64: a random id in [0, 2^63).
    let loop_id = args
        .loop_id
        .unwrap_or_else(|| rand::rng().next_u64() & (i64::MAX as u64));
    let section = ControllerSection {
        margin: (args.margin > 0.0).then_some(args.margin),
        ..ControllerSection::from_options(kind, &args.plant, &reference, &opts)
    };
    // The fingerprint the controller will compute from its own configuration.
    let design = controller::design(
        &section,
        args.period_ms / 1000.0,
        Path::new("controller.toml"),
    )
    .map_err(|e| SetupError::Design(crate::shell::chain(&e)))?;
    let fingerprint = crate::handshake::to_hex(&crate::handshake::fingerprint(&design, &spec));
    let plant = plant_daemon::PlantConfig {
        plant: plant_daemon::PlantSection {
            model: args.plant.clone(),
            loop_kind: match lp {
                plant::Loop::PreStabilized => "pre-stabilized",
                plant::Loop::OpenLoop => "open-loop",
            }
            .into(),
            period_ms: Some(args.period_ms),
            x0: Some(vec![0.0; model.n()]),
            disturbance: Some("none".into()),
            seed: Some(1),
        },
        link: plant_daemon::LinkSection {
            service: service.clone(),
        },
        log: log("plant.mcap"),
    };
    let actuator = actuator::ActuatorConfig {
        network: actuator::Network {
            listen: a_listen,
            controller: controller_addr,
            key_file: key_file.clone(),
            session: None,
            loop_id: Some(loop_id),
        },
        timing: actuator::LoopSection {
            period_ms: args.period_ms,
            u0: vec![0.0; model.m()],
            steps: None,
            miss_threshold: None,
            design: Some(fingerprint),
            refuse_inadmissible_u0: None,
        },
        actuator: spec,
        plant: actuator::PlantSection {
            service,
            hello_timeout_ms: None,
            state_timeout: None,
        },
        log: log("actuator.mcap"),
    };
    let controller = controller::ControllerConfig {
        network: controller::Network {
            listen: c_listen,
            actuator: actuator_addr,
            key_file,
            loop_id: Some(loop_id),
        },
        timing: controller::LoopSection {
            period_ms: args.period_ms,
            wait: None,
            guard: None,
        },
        controller: section,
        log: log("controller.mcap"),
    };
    Ok(vec![
        (
            "plant.toml",
            with_header(
                "safeloop-plant: the plant process, on the robot's board next to the actuator.",
                &plant,
            )?,
        ),
        (
            "actuator.toml",
            with_header(
                "safeloop-actuator: the clock master, on the robot's board.",
                &actuator,
            )?,
        ),
        (
            "controller.toml",
            with_header(
                "safeloop-controller: the remote controller, on the PC.",
                &controller,
            )?,
        ),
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

/// Writes the three [`files`] and a fresh key (`safeloop.key`, mode 0600) into `dir`, which
/// is created; an existing file is overwritten only with `force`. Nothing is written until
/// the three configurations are built and none of the four files is in the way, and the key
/// comes last: a refused setup never leaves a new key next to old configurations.
pub fn write(args: &SetupOptions, dir: &Path, force: bool) -> Result<(), SetupError> {
    write_with(args, dir, force, &DesignCache::new())
}

/// [`write()`] with the designs taken from `cache` (see [`files_with`]).
pub fn write_with(
    args: &SetupOptions,
    dir: &Path,
    force: bool,
    cache: &DesignCache,
) -> Result<(), SetupError> {
    let files = files_with(args, cache)?;
    let key_path = dir.join("safeloop.key");
    if !force
        && let Some(taken) = files
            .iter()
            .map(|(name, _)| dir.join(name))
            .chain([key_path.clone()])
            .find(|p| p.exists())
    {
        return Err(SetupError::Exists(taken));
    }
    std::fs::create_dir_all(dir).map_err(|source| SetupError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    for (name, text) in &files {
        write_file(&dir.join(name), text, force)?;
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
    // `mode` applies only to a new file: an old key overwritten with --force is made private too.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(key_err)?;
    }
    writeln!(f, "{hex}").map_err(key_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refused_setup_writes_no_key_and_a_full_one_writes_all_four() {
        let dir = tempfile::tempdir().unwrap();
        let old = "# an earlier loop's\n";
        std::fs::write(dir.path().join("controller.toml"), old).unwrap();
        let opts = SetupOptions::default();
        let e = write(&opts, dir.path(), false).unwrap_err();
        assert!(
            matches!(&e, SetupError::Exists(p) if p.ends_with("controller.toml")),
            "{e}"
        );
        for name in ["safeloop.key", "plant.toml", "actuator.toml"] {
            assert!(!dir.path().join(name).exists(), "{name} was written");
        }
        assert_eq!(
            std::fs::read_to_string(dir.path().join("controller.toml")).unwrap(),
            old
        );
        write(&opts, dir.path(), true).unwrap();
        for name in [
            "safeloop.key",
            "plant.toml",
            "actuator.toml",
            "controller.toml",
        ] {
            assert!(dir.path().join(name).exists(), "{name} missing");
        }
        assert!(crate::actuator::load(&dir.path().join("actuator.toml")).is_ok());
    }
}
