//! The settings of the designs and the designs a controller kind is built from (a MOAS family, an MPC design with its terminal
//! set), built once per fingerprint of everything they depend on and shared read-only: the
//! cache belongs to whoever runs loops (a batch, a daemon, the demo), not to the process.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use governor::mpc::robust::RobustDesign;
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
    /// The RG family's model-mismatch margin (default `none`; `auto`: on `segway-nonlinear` only).
    pub model_margin: crate::mismatch::ModelMargin,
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
            model_margin: crate::mismatch::ModelMargin::None,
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
    robust: Mutex<HashMap<Fingerprint, Arc<RobustDesign>>>,
    /// The RG design models with the model-mismatch margin (`crate::mismatch`).
    margins: Mutex<HashMap<Fingerprint, Arc<crate::mismatch::Margined>>>,
    /// Directory of the disk layer (the MOAS families), `None` = memory only.
    disk: Option<PathBuf>,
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
    /// An empty cache, in memory only.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty cache that also keeps the MOAS families in `dir` (created on first write), so
    /// that another process (a daemon restarted) does not build them again.
    pub fn with_disk(dir: impl Into<PathBuf>) -> Self {
        Self {
            disk: Some(dir.into()),
            ..Self::default()
        }
    }

    /// The default directory of the disk layer: `$SAFELOOP_CACHE_DIR` if set (the value `off`
    /// disables the layer), else `$XDG_CACHE_HOME/safeloop`, else `~/.cache/safeloop`.
    pub fn default_dir() -> Option<PathBuf> {
        let env = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
        if let Some(dir) = env("SAFELOOP_CACHE_DIR") {
            return (dir != "off").then(|| PathBuf::from(dir));
        }
        if let Some(xdg) = env("XDG_CACHE_HOME") {
            return Some(PathBuf::from(xdg).join("safeloop"));
        }
        env("HOME").map(|h| PathBuf::from(h).join(".cache").join("safeloop"))
    }

    /// Makes `design` the RG design of (`model`, `opts`), e.g. one built with other MOAS options
    /// for a comparison (the screened sets against the minimal ones in a benchmark).
    pub fn preload_rg(&self, model: &LinearModel, opts: &ControllerOptions, design: Arc<RgDesign>) {
        let key = fingerprint(
            model,
            "rg",
            &[opts.epsilon.to_bits(), opts.exact_blackouts as u64],
        );
        self.rg
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(key, design);
    }

    /// The design model of `model` with the mismatch margin of `factor`, built once.
    pub(crate) fn margin_model(
        &self,
        model: &LinearModel,
        factor: f64,
        build: impl FnOnce() -> Result<Arc<crate::mismatch::Margined>, GovernorError>,
    ) -> Result<Arc<crate::mismatch::Margined>, GovernorError> {
        let key = fingerprint(model, "model-margin", &[factor.to_bits()]);
        cached(&self.margins, key, build)
    }

    /// The directory of the disk layer, if any.
    pub fn disk_dir(&self) -> Option<&Path> {
        self.disk.as_deref()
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
            let file = self.disk.as_ref().map(|d| disk::path(d, "rg", &key));
            if let Some(moas) = file.as_ref().and_then(|f| disk::load(f, &key, model)) {
                // A family that passed every check but does not fit is rebuilt, not trusted.
                if let Ok(design) = RgDesign::from_moas(model.clone(), moas) {
                    return Ok(design);
                }
            }
            let moas = MoasOptions {
                epsilon: opts.epsilon,
                exact_blackouts: opts.exact_blackouts,
                ..MoasOptions::default()
            };
            let moas = governor::Moas::build(model, &moas)?;
            if let Some(f) = &file {
                // The disk layer only saves time: a directory that cannot be written is skipped.
                let _ = disk::store(f, &key, &moas);
            }
            RgDesign::from_moas(model.clone(), moas)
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

impl DesignCache {
    /// The tube-based MPC for Tracking design of `model` (open loop, with its W): the
    /// tightening by F∞ and the nominal design with the MPC settings of `opts`.
    pub fn mpc_robust(
        &self,
        model: &LinearModel,
        opts: &ControllerOptions,
    ) -> Result<Arc<RobustDesign>, GovernorError> {
        let mut params = vec![
            opts.epsilon.to_bits(),
            opts.horizon as u64,
            opts.terminal as u64,
            opts.deadline.map_or(u64::MAX, |d| d.as_nanos() as u64),
            opts.margin.to_bits(),
        ];
        if let Some(w) = &opts.weights {
            params.push(w.q.len() as u64);
            params.extend(w.q.iter().chain(&w.r).map(|v| v.to_bits()));
        }
        let key = fingerprint(model, "mpc-robust", &params);
        cached(&self.robust, key, || {
            let diag = |v: &[f64]| {
                nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(v))
            };
            let mpc = MpcOptions {
                horizon: opts.horizon,
                terminal: opts.terminal,
                epsilon: opts.epsilon,
                deadline: opts.deadline,
                margin: opts.margin,
                q: opts.weights.as_ref().map(|w| diag(&w.q)),
                r: opts.weights.as_ref().map(|w| diag(&w.r)),
                ..MpcOptions::default()
            };
            RobustDesign::new(model, &mpc)
        })
    }
}

/// The disk layer: one file per fingerprint, `<kind>-<hex>.bin`, holding
///
/// ```text
/// "safeloop-design\n" | format version u32 | fingerprint [32] | payload length u64 | payload
///   | SHA-256 of everything before it [32]
/// ```
///
/// (little-endian). A file is used only if every part checks out (magic, version, fingerprint,
/// length, checksum, then the dimensions of every set against the model); anything else is
/// rebuilt and replaced. Files are written to a temporary name and renamed, so a reader never
/// sees half a file.
pub mod disk {
    use std::io::Write;
    use std::path::{Path, PathBuf};

    use governor::moas::{Moas, MoasSet, RowOrigin};
    use governor::polytope::Polytope;
    use nalgebra::{DMatrix, DVector};
    use plant::LinearModel;
    use sha2::{Digest, Sha256};

    use super::Fingerprint;

    const MAGIC: &[u8; 16] = b"safeloop-design\n";
    /// Format version of the payload; bump it when the layout or the construction changes.
    pub const VERSION: u32 = 1;

    /// The file of a design of `kind` with fingerprint `key` under `dir`.
    pub fn path(dir: &Path, kind: &str, key: &Fingerprint) -> PathBuf {
        let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
        dir.join(format!("{kind}-{hex}.bin"))
    }

    struct Writer(Vec<u8>);

    impl Writer {
        fn u64(&mut self, v: u64) {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        fn f64s<'a>(&mut self, v: impl IntoIterator<Item = &'a f64>) {
            for x in v {
                self.0.extend_from_slice(&x.to_le_bytes());
            }
        }
    }

    struct Reader<'a>(&'a [u8]);

    impl Reader<'_> {
        fn take(&mut self, n: usize) -> Option<&[u8]> {
            if self.0.len() < n {
                return None;
            }
            let (head, rest) = self.0.split_at(n);
            self.0 = rest;
            Some(head)
        }
        fn u64(&mut self) -> Option<u64> {
            Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
        }
        fn len(&mut self, limit: usize) -> Option<usize> {
            usize::try_from(self.u64()?).ok().filter(|v| *v <= limit)
        }
        fn f64(&mut self) -> Option<f64> {
            let v = f64::from_le_bytes(self.take(8)?.try_into().ok()?);
            v.is_finite().then_some(v)
        }
        fn f64s(&mut self, n: usize) -> Option<Vec<f64>> {
            (0..n).map(|_| self.f64()).collect()
        }
    }

    fn encode_set(w: &mut Writer, s: &MoasSet) {
        w.u64(s.blackout.map_or(u64::MAX, |i| i as u64));
        w.u64(s.t_star as u64);
        w.u64(s.screened as u64);
        w.u64(s.rows() as u64);
        w.f64s(s.poly.a.transpose().as_slice());
        w.f64s(s.poly.b.as_slice());
        for o in &s.origin {
            match o {
                RowOrigin::Epsilon => {
                    w.u64(u64::MAX);
                    w.u64(0);
                }
                RowOrigin::Step { k, row } => {
                    w.u64(*k as u64);
                    w.u64(*row as u64);
                }
            }
        }
    }

    /// Rows per set and steps: far above any design, low enough that a corrupt length cannot
    /// make the reader allocate without bound.
    const LIMIT: usize = 1 << 24;

    fn decode_set(r: &mut Reader, n: usize, m: usize, q: usize) -> Option<MoasSet> {
        let blackout = match r.u64()? {
            u64::MAX => None,
            i => Some(usize::try_from(i).ok()?),
        };
        let t_star = r.len(LIMIT)?;
        let screened = r.len(LIMIT)?;
        let rows = r.len(LIMIT)?;
        let dim = n + m;
        let a = r.f64s(rows.checked_mul(dim)?)?;
        let b = r.f64s(rows)?;
        let mut origin = Vec::with_capacity(rows);
        for _ in 0..rows {
            let (k, row) = (r.u64()?, r.u64()?);
            origin.push(if k == u64::MAX {
                RowOrigin::Epsilon
            } else {
                let row = usize::try_from(row).ok().filter(|l| *l < q)?;
                RowOrigin::Step {
                    k: usize::try_from(k).ok()?,
                    row,
                }
            });
        }
        let a = DMatrix::from_row_slice(rows, dim, &a);
        let poly = Polytope::new(a, DVector::from_vec(b)).ok()?;
        Some(MoasSet {
            blackout,
            g_x: poly.a.columns(0, n).into_owned(),
            g_u: poly.a.columns(n, m).into_owned(),
            poly,
            origin,
            t_star,
            screened,
        })
    }

    /// The payload of a MOAS family.
    pub fn encode(moas: &Moas) -> Vec<u8> {
        let mut w = Writer(Vec::new());
        w.u64(moas.n as u64);
        w.u64(moas.m as u64);
        w.u64(moas.k_end as u64);
        w.f64s([&moas.epsilon]);
        w.u64(moas.sigma_inf.len() as u64);
        w.f64s(moas.sigma_inf.as_slice());
        w.f64s(moas.ebox.as_slice());
        w.u64(moas.sets.len() as u64);
        for s in moas.sets.iter().chain([&moas.tail]) {
            encode_set(&mut w, s);
        }
        w.0
    }

    /// A MOAS family for `model` from its payload, or `None` if anything is off.
    pub fn decode(bytes: &[u8], model: &LinearModel) -> Option<Moas> {
        let mut r = Reader(bytes);
        let (n, m) = (r.len(LIMIT)?, r.len(LIMIT)?);
        if n != model.n() || m != model.m() {
            return None;
        }
        let k_end = r.len(LIMIT)?;
        let epsilon = r.f64()?;
        let q = r.len(LIMIT)?;
        if q != model.q() {
            return None;
        }
        let sigma_inf = DVector::from_vec(r.f64s(q)?);
        let ebox = DVector::from_vec(r.f64s(n)?);
        let count = r.len(LIMIT)?;
        let mut sets = Vec::with_capacity(count.min(4096));
        for i in 0..count {
            let s = decode_set(&mut r, n, m, q)?;
            if s.blackout != Some(i) {
                return None;
            }
            sets.push(s);
        }
        let tail = decode_set(&mut r, n, m, q)?;
        if tail.blackout.is_some() || !r.0.is_empty() {
            return None;
        }
        Some(Moas {
            n,
            m,
            sets,
            tail,
            k_end,
            ebox,
            sigma_inf,
            epsilon,
        })
    }

    /// The whole file for a payload.
    pub fn frame(key: &Fingerprint, payload: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(payload.len() + 100);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(key);
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(payload);
        let sum: [u8; 32] = Sha256::digest(&out).into();
        out.extend_from_slice(&sum);
        out
    }

    /// The payload of a file, if its magic, version, fingerprint, length and checksum check out.
    pub fn unframe<'a>(key: &Fingerprint, file: &'a [u8]) -> Option<&'a [u8]> {
        let body_len = file.len().checked_sub(32)?;
        let (body, sum) = file.split_at(body_len);
        if Sha256::digest(body).as_slice() != sum {
            return None;
        }
        let mut r = Reader(body);
        if r.take(16)? != MAGIC || r.take(4)? != VERSION.to_le_bytes() || r.take(32)? != key {
            return None;
        }
        let len = usize::try_from(r.u64()?).ok()?;
        (r.0.len() == len).then_some(r.0)
    }

    /// The family stored for `key`, if the file exists and every check passes.
    pub fn load(file: &Path, key: &Fingerprint, model: &LinearModel) -> Option<Moas> {
        let bytes = std::fs::read(file).ok()?;
        decode(unframe(key, &bytes)?, model)
    }

    /// Writes the family for `key`, atomically (temporary file in the same directory, renamed).
    pub fn store(file: &Path, key: &Fingerprint, moas: &Moas) -> std::io::Result<()> {
        let dir = file.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir)?;
        let tmp = file.with_extension(format!("tmp{}", std::process::id()));
        let result = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&frame(key, &encode(moas)))?;
            f.sync_all()?;
            std::fs::rename(&tmp, file)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("safeloop-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn model() -> LinearModel {
        plant::builtin::model("double-integrator", plant::Loop::PreStabilized, None).unwrap()
    }

    fn only_file(dir: &Path) -> PathBuf {
        let files: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(files.len(), 1, "{files:?}");
        files[0].clone()
    }

    #[test]
    fn a_second_cache_reads_the_family_from_disk_and_a_bad_file_is_rebuilt() {
        let dir = temp_dir("designs");
        let (model, opts) = (model(), ControllerOptions::default());
        let fresh = DesignCache::with_disk(&dir).rg(&model, &opts).unwrap();
        let file = only_file(&dir);
        let good = std::fs::read(&file).unwrap();
        let key = fingerprint(
            &model,
            "rg",
            &[opts.epsilon.to_bits(), opts.exact_blackouts as u64],
        );
        // Round trip: the stored family is the built one, bit for bit.
        let back = disk::decode(disk::unframe(&key, &good).unwrap(), &model).unwrap();
        assert_eq!(back.sets.len(), fresh.moas.sets.len());
        for (a, b) in back
            .sets
            .iter()
            .chain([&back.tail])
            .zip(fresh.moas.sets.iter().chain([&fresh.moas.tail]))
        {
            assert_eq!(a.poly, b.poly);
            assert_eq!(a.origin, b.origin);
            assert_eq!((a.t_star, a.screened), (b.t_star, b.screened));
        }
        // A valid file is used as it is: a tightened (still consistent) bound shows up.
        let mut tweaked = back.clone();
        tweaked.sets[0].poly.b[0] *= 0.5;
        std::fs::write(&file, disk::frame(&key, &disk::encode(&tweaked))).unwrap();
        let loaded = DesignCache::with_disk(&dir).rg(&model, &opts).unwrap();
        assert_eq!(
            loaded.moas.sets[0].poly.b[0],
            fresh.moas.sets[0].poly.b[0] * 0.5
        );
        // Anything off is rebuilt and the file replaced by a good one.
        let mut flipped = good.clone();
        let mid = flipped.len() / 2;
        flipped[mid] ^= 1;
        let mut wrong_version = good.clone();
        wrong_version[16] ^= 1;
        let other_key = [7u8; 32];
        let bad_files = [
            flipped,
            wrong_version,
            good[..good.len() - 1].to_vec(),
            disk::frame(&other_key, &disk::encode(&back)),
            disk::frame(&key, &disk::encode(&back)[..40]),
            Vec::new(),
        ];
        for bad in bad_files {
            std::fs::write(&file, &bad).unwrap();
            let d = DesignCache::with_disk(&dir).rg(&model, &opts).unwrap();
            assert_eq!(d.moas.sets[0].poly, fresh.moas.sets[0].poly);
            assert_eq!(std::fs::read(&file).unwrap(), good);
        }
        // A family of other dimensions is refused (the fingerprint covers the rest).
        let segway = plant::builtin::model("segway", plant::Loop::PreStabilized, None).unwrap();
        let opts0 = MoasOptions {
            exact_blackouts: 0,
            ..MoasOptions::default()
        };
        let payload = disk::encode(&governor::Moas::build(&segway, &opts0).unwrap());
        assert!(disk::decode(&payload, &segway).is_some());
        assert!(disk::decode(&payload, &model).is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_cache_without_a_directory_writes_nothing() {
        let dir = temp_dir("designs-off");
        let _ = DesignCache::new()
            .rg(&model(), &ControllerOptions::default())
            .unwrap();
        assert!(!dir.exists());
        assert!(DesignCache::new().disk_dir().is_none());
    }
}
