//! The settings of the designs and the designs a controller kind is built from (a MOAS family, an MPC design with its terminal
//! set), built once per fingerprint of everything they depend on and shared read-only: the
//! cache belongs to whoever runs loops (a batch, a daemon, the demo), not to the process.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use governor::mpc::{MpcDesign, MpcOptions, Terminal};
use governor::rg::RgDesign;
use governor::{GovernorError, MoasOptions};
use plant::LinearModel;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// MPC stage weights, diagonal: Q (one entry per state) and R (one per input).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpcWeights {
    /// diag(Q).
    pub q: Vec<f64>,
    /// diag(R).
    pub r: Vec<f64>,
}

impl MpcWeights {
    /// The weights of thesis sec. 4.6-4.7 for the Segway: Q = diag(10, 1000, 1, 1), R = 1.
    pub fn segway() -> Self {
        MpcWeights {
            q: vec![10.0, 1000.0, 1.0, 1.0],
            r: vec![1.0],
        }
    }

    /// The weights a builtin plant comes with (`None`: identity). A model file is not a
    /// builtin, whatever the name inside it.
    pub fn for_builtin(plant: &str) -> Option<Self> {
        if plant::file::is_model_file(plant) {
            return None;
        }
        match plant {
            "segway" | "segway-nonlinear" => Some(Self::segway()),
            _ => None,
        }
    }
}

/// The settings of every kind's design; each kind reads the fields that concern it, and
/// [`ControllerOptions::validate`] checks those for the kind at every entry point.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerOptions {
    /// Longest downlink blackout L the governor handles; past it, empty packets.
    pub max_blackout: usize,
    /// Steady-state margin epsilon in (0, 1): of O_eps (eq. 3.13) for the RG family, of the
    /// admissible steady states (eq. 4.13) for the MPC family.
    pub epsilon: f64,
    /// Õ∞(i) is computed exactly up to this blackout length; longer ones use the tail set.
    pub exact_blackouts: usize,
    /// Evaluate the worst case over arrival patterns by enumeration (oracle; short L only).
    pub brute_force: bool,
    /// MPC prediction horizon N.
    pub horizon: usize,
    /// MPC for Tracking terminal condition.
    pub terminal: Terminal,
    /// Networked MPC fictitious delay τ.
    pub tau: usize,
    /// MPC solve deadline: a later solution is sent as no packet.
    pub deadline: Option<Duration>,
    /// MPC relative constraint margin (robustness to a nonlinear plant), in [0, 1).
    pub margin: f64,
    /// MPC stage weights; `None` = identity.
    pub weights: Option<MpcWeights>,
    /// Build the actuator with its admissibility monitor (the RG kinds and the MPC for
    /// Tracking; on by default).
    pub monitor: bool,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        Self {
            max_blackout: 1000,
            epsilon: 0.01,
            exact_blackouts: 20,
            brute_force: false,
            horizon: 50,
            terminal: Terminal::Moas,
            tau: 30,
            deadline: None,
            margin: 0.0,
            weights: None,
            monitor: true,
        }
    }
}

/// A SHA-256 fingerprint of everything a design depends on (the bits of every number).
pub type Fingerprint = [u8; 32];

/// Feeds a model's every field a design reads into `h`.
fn hash_model(h: &mut Sha256, model: &LinearModel) {
    let mut matrix = |name: &str, m: &nalgebra::DMatrix<f64>| {
        h.update(name.as_bytes());
        h.update((m.nrows() as u64).to_le_bytes());
        h.update((m.ncols() as u64).to_le_bytes());
        for v in m.iter() {
            h.update(v.to_bits().to_le_bytes());
        }
    };
    matrix("a", &model.a);
    matrix("b", &model.b);
    matrix("c", &model.c);
    matrix("d", &model.d);
    matrix("h", &model.h);
    matrix("bw", &model.bw);
    matrix("c_out", &model.c_out);
    h.update(b"h_rhs");
    for v in model.h_rhs.iter() {
        h.update(v.to_bits().to_le_bytes());
    }
    h.update(b"period");
    h.update(model.period.to_bits().to_le_bytes());
}

fn fingerprint(model: &LinearModel, what: &str, params: &[u64]) -> Fingerprint {
    let mut h = Sha256::new();
    h.update(what.as_bytes());
    hash_model(&mut h, model);
    for p in params {
        h.update(p.to_le_bytes());
    }
    h.finalize().into()
}

/// The designs built so far, by fingerprint; owned by whoever runs loops (a batch, a daemon,
/// the demo), shared across threads.
#[derive(Debug, Default)]
pub struct DesignCache {
    rg: Mutex<HashMap<Fingerprint, Arc<RgDesign>>>,
    mpc: Mutex<HashMap<Fingerprint, Arc<MpcDesign>>>,
}

fn cached<T>(
    map: &Mutex<HashMap<Fingerprint, Arc<T>>>,
    key: Fingerprint,
    build: impl FnOnce() -> Result<Arc<T>, GovernorError>,
) -> Result<Arc<T>, GovernorError> {
    // A poisoned lock only means another thread panicked mid-insert: the map is still sound.
    if let Some(d) = map.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
        return Ok(d.clone());
    }
    let design = build()?;
    map.lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(key, design.clone());
    Ok(design)
}

impl DesignCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// The MOAS family of `model` (pre-stabilized) for the RG kinds.
    pub fn rg(
        &self,
        model: &LinearModel,
        opts: &ControllerOptions,
    ) -> Result<Arc<RgDesign>, GovernorError> {
        let key = fingerprint(
            model,
            "rg",
            &[opts.epsilon.to_bits(), opts.exact_blackouts as u64],
        );
        cached(&self.rg, key, || {
            let moas = MoasOptions {
                epsilon: opts.epsilon,
                exact_blackouts: opts.exact_blackouts,
                ..MoasOptions::default()
            };
            RgDesign::new(model.clone(), &moas)
        })
    }

    /// The MPC design of `model` (open loop) with terminal condition `terminal`. The Networked
    /// MPC never uses a terminal set, so it asks for [`Terminal::None`] and skips building one.
    pub fn mpc(
        &self,
        model: &LinearModel,
        opts: &ControllerOptions,
        terminal: Terminal,
    ) -> Result<Arc<MpcDesign>, GovernorError> {
        let mut params = vec![
            opts.epsilon.to_bits(),
            opts.horizon as u64,
            terminal as u64,
            opts.deadline.map_or(u64::MAX, |d| d.as_nanos() as u64),
            opts.margin.to_bits(),
        ];
        if let Some(w) = &opts.weights {
            params.push(w.q.len() as u64);
            params.extend(w.q.iter().chain(&w.r).map(|v| v.to_bits()));
        }
        let key = fingerprint(model, "mpc", &params);
        cached(&self.mpc, key, || {
            let (q, r) = match &opts.weights {
                Some(w) => (
                    Some(nalgebra::DMatrix::from_diagonal(
                        &nalgebra::DVector::from_column_slice(&w.q),
                    )),
                    Some(nalgebra::DMatrix::from_diagonal(
                        &nalgebra::DVector::from_column_slice(&w.r),
                    )),
                ),
                None => (None, None),
            };
            let mpc = MpcOptions {
                horizon: opts.horizon,
                terminal,
                epsilon: opts.epsilon,
                deadline: opts.deadline,
                margin: opts.margin,
                q,
                r,
                ..MpcOptions::default()
            };
            MpcDesign::new(model, &mpc)
        })
    }
}
