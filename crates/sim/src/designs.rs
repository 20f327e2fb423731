//! The designs a controller kind is built from (a MOAS family, an MPC design with its terminal
//! set), built once per fingerprint of everything they depend on and shared read-only: the
//! cache belongs to whoever runs loops (a batch, a daemon, the demo), not to the process.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use governor::mpc::{MpcDesign, MpcOptions, Terminal};
use governor::rg::RgDesign;
use governor::{GovernorError, MoasOptions};
use plant::LinearModel;
use sha2::{Digest, Sha256};

use crate::catalogue::ControllerOptions;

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
