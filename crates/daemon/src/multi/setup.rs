//! `safeloop setup --plant segway-pair DIR`: a key, one multi-agent controller configuration and
//! per agent an actuator and a plant configuration, consistent with each other (period, key,
//! loop ids, ports, each agent's design fingerprint).

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use rand::RngCore;

use super::{AgentSection, MultiConfig, MultiNetwork, MultiSection};
use crate::controller::LoopSection;
use crate::setup::SetupError;
use crate::shell::LogSection;
use crate::{actuator, plant as plant_daemon};

/// What a multi-agent loop is made of (all on one host; edit the addresses for several).
#[derive(Debug, Clone)]
pub struct MultiSetupOptions {
    /// A multi-agent builtin.
    pub plant: String,
    /// Period, ms.
    pub period_ms: f64,
    /// Reference, tracked-output units.
    pub reference: String,
    /// The host every daemon is reached at.
    pub host: std::net::IpAddr,
    /// Agent k's actuator listens on `base_port + 2k`, the controller's socket for it on
    /// `base_port + 2k + 1`.
    pub base_port: u16,
    /// iceoryx2 service prefix; agent k uses `<prefix>/agent<k+1>`.
    pub service: Option<String>,
    /// Loop id of agent 1; agent k gets `loop_id + k` (default: random).
    pub loop_id: Option<u64>,
    /// Update one colour class per step.
    pub colouring: bool,
}

impl Default for MultiSetupOptions {
    fn default() -> Self {
        MultiSetupOptions {
            plant: "segway-pair".into(),
            period_ms: 10.0,
            reference: "step:1@0.2".into(),
            host: [127, 0, 0, 1].into(),
            base_port: 47100,
            service: None,
            loop_id: None,
            colouring: false,
        }
    }
}

fn toml_text(header: &str, v: &impl serde::Serialize) -> Result<String, SetupError> {
    Ok(format!(
        "# {header}\n{}",
        toml::to_string(v).map_err(SetupError::Toml)?
    ))
}

/// The file names of agent `k` (0-based): its actuator and plant configurations.
pub fn agent_files(k: usize) -> (String, String) {
    (
        format!("agent{}-actuator.toml", k + 1),
        format!("agent{}-plant.toml", k + 1),
    )
}

/// The configuration files, as (name, text): `controller.toml`, then per agent
/// `agent_files`.
pub fn files(o: &MultiSetupOptions) -> Result<Vec<(String, String)>, SetupError> {
    if !(o.period_ms.is_finite() && (1e-3..=10_000.0).contains(&o.period_ms)) {
        return Err(SetupError::Period(o.period_ms));
    }
    let sys = multi::user::plant_by_name(&o.plant, Some(o.period_ms / 1000.0))
        .map_err(|e| SetupError::Design(e.to_string()))?;
    let na = sys.n_actuators();
    let base = o
        .loop_id
        .unwrap_or_else(|| rand::rng().next_u64() & (i64::MAX as u64 >> 8));
    let addr = |port: u16| SocketAddr::new(o.host, port);
    let port = |k: usize, side: u16| o.base_port.saturating_add(2 * k as u16 + side);
    let agents: Vec<AgentSection> = (0..na)
        .map(|k| AgentSection {
            name: format!("agent {}", k + 1),
            block: k,
            listen: addr(port(k, 1)),
            actuator: addr(port(k, 0)),
            loop_id: base + k as u64,
        })
        .collect();
    let cfg = MultiConfig {
        network: MultiNetwork {
            key_file: PathBuf::from("safeloop.key"),
        },
        timing: LoopSection {
            period_ms: o.period_ms,
            wait: None,
            guard: None,
        },
        multi: MultiSection {
            plant: o.plant.clone(),
            reference: o.reference.clone(),
            colouring: o.colouring.then_some(true),
            epsilon: None,
            agents: agents.clone(),
        },
        log: Some(LogSection {
            path: PathBuf::from("controller.mcap"),
        }),
    };
    let (system, _, options) = super::check(&cfg, Path::new("controller.toml"))
        .map_err(|e| SetupError::Design(crate::shell::chain(&e)))?;
    let fingerprints = super::fingerprints(&cfg, &system, options.epsilon)
        .map_err(|e| SetupError::Design(e.to_string()))?;
    let mut out = vec![(
        "controller.toml".to_string(),
        toml_text(
            "safeloop-controller: the multi-agent controller, on the PC.",
            &cfg,
        )?,
    )];
    let prefix = o
        .service
        .clone()
        .unwrap_or_else(|| format!("safeloop/{}", o.plant.replace([':', '/', '.', ' '], "-")));
    for (k, a) in agents.iter().enumerate() {
        let (n, m) = (sys.sensors[k].len(), sys.actuators[k].len());
        let service = format!("{prefix}/agent{}", k + 1);
        let (act_name, plant_name) = agent_files(k);
        let plant = plant_daemon::PlantConfig {
            plant: plant_daemon::PlantSection {
                // Each block of the builtin multi-agent plants is the pre-stabilized Segway.
                model: "segway".into(),
                loop_kind: "pre-stabilized".into(),
                period_ms: Some(o.period_ms),
                x0: Some(vec![0.0; n]),
                disturbance: Some("none".into()),
                seed: Some(1 + k as u64),
            },
            link: plant_daemon::LinkSection {
                service: service.clone(),
            },
            log: Some(LogSection {
                path: PathBuf::from(format!("agent{}-plant.mcap", k + 1)),
            }),
        };
        let act = actuator::ActuatorConfig {
            network: actuator::Network {
                listen: a.actuator,
                controller: a.listen,
                key_file: PathBuf::from("safeloop.key"),
                session: None,
                loop_id: Some(a.loop_id),
            },
            timing: actuator::LoopSection {
                period_ms: o.period_ms,
                u0: vec![0.0; m],
                steps: None,
                miss_threshold: None,
                design: Some(crate::handshake::to_hex(&fingerprints[k])),
                // A restart with another u0 than the plant holds is a hypothesis the
                // controller never made (`multi::monitor`): refused, not adjusted.
                refuse_inadmissible_u0: Some(true),
            },
            actuator: super::agent_spec(&system, a.block, options.epsilon)
                .map_err(|e| SetupError::Design(e.to_string()))?,
            plant: actuator::PlantSection {
                service,
                hello_timeout_ms: None,
                state_timeout: None,
            },
            log: Some(LogSection {
                path: PathBuf::from(format!("agent{}-actuator.mcap", k + 1)),
            }),
        };
        out.push((
            act_name,
            toml_text(
                &format!("safeloop-actuator of {}: its clock master.", a.name),
                &act,
            )?,
        ));
        out.push((
            plant_name,
            toml_text(
                &format!("safeloop-plant of {}: its own block.", a.name),
                &plant,
            )?,
        ));
    }
    Ok(out)
}

/// Writes a fresh key (mode 0600) and the [`files`] into `dir`; existing files are
/// overwritten only with `force`.
pub fn write(o: &MultiSetupOptions, dir: &Path, force: bool) -> Result<(), SetupError> {
    let files = files(o)?;
    let werr = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SetupError::Write { path, source }
    };
    std::fs::create_dir_all(dir).map_err(werr(dir))?;
    let key_path = dir.join("safeloop.key");
    for p in std::iter::once(key_path.clone()).chain(files.iter().map(|(n, _)| dir.join(n))) {
        if p.exists() && !force {
            return Err(SetupError::Exists(p));
        }
    }
    let mut key = [0u8; 32];
    rand::rng().fill_bytes(&mut key);
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::{OpenOptionsExt as _, PermissionsExt as _};
        opts.mode(0o600);
        let mut f = opts.open(&key_path).map_err(werr(&key_path))?;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(werr(&key_path))?;
        writeln!(f, "{hex}").map_err(werr(&key_path))?;
    }
    #[cfg(not(unix))]
    {
        let mut f = opts.open(&key_path).map_err(werr(&key_path))?;
        writeln!(f, "{hex}").map_err(werr(&key_path))?;
    }
    for (name, text) in &files {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(werr(&p))?;
    }
    Ok(())
}
