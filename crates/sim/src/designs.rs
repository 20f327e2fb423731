//! The settings of the designs and the designs a controller kind is built from (a MOAS family, an MPC design with its terminal
//! set), built once per fingerprint of everything they depend on and shared read-only: the
//! cache belongs to whoever runs loops (a batch, a daemon, the demo), not to the process.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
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
    /// The RG family's model-mismatch margin (default `none`; `auto`, `once`: on
    /// `segway-nonlinear` only).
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
    /// Directory of the disk layer (MOAS families, MPC terminal sets), `None` = memory only.
    disk: Option<PathBuf>,
    /// Why the directory was first refused (checked on every use; a refusal sticks).
    refused: OnceLock<String>,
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

    /// An empty cache that also keeps the MOAS families and the MPC terminal sets in `dir`
    /// (created with mode 0700 on first write), so that another process (a daemon restarted)
    /// does not build them again. A directory that is a symlink, owned by another user or
    /// writable by group or others is refused with a warning on stderr (see [`disk`]).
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

    /// Why the disk layer's directory was refused, once a design has asked for it.
    pub fn disk_refused(&self) -> Option<&str> {
        self.refused.get().map(String::as_str)
    }

    /// The file of a design of `kind` in the disk layer, if there is one and its directory is
    /// fit (checked on every call, as an absent or fit directory can be taken over later; the
    /// first refusal sticks and is printed once).
    fn disk_file(&self, kind: &str, key: &Fingerprint) -> Option<PathBuf> {
        let dir = self.disk.as_ref()?;
        if self.refused.get().is_some() {
            return None;
        }
        if let Err(why) = disk::check_dir(dir) {
            if self.refused.set(why.clone()).is_ok() {
                eprintln!(
                    "safeloop: warning: design cache {} refused ({why}); designs are built in memory only",
                    dir.display()
                );
            }
            return None;
        }
        Some(disk::path(dir, kind, key))
    }

    /// A terminal set stored for `key` that fits an n-state, m-input design.
    fn stored_terminal(
        &self,
        kind: &str,
        key: &Fingerprint,
        n: usize,
        m: usize,
    ) -> Option<governor::mpc::TerminalRows> {
        let file = self.disk_file(kind, key)?;
        disk::decode_terminal(&disk::load_payload(&file, key)?, n, m)
    }

    /// Stores a design's terminal set (the disk layer only saves time: errors are skipped).
    fn store_terminal(&self, kind: &str, key: &Fingerprint, design: &MpcDesign) {
        if let (Some(file), Some(rows)) = (self.disk_file(kind, key), &design.terminal_rows) {
            let _ = disk::store_payload(&file, key, &disk::encode_terminal(rows));
        }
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
            let file = self.disk_file("rg", &key);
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
            let (n, m) = (model.n(), model.m());
            if terminal == Terminal::Moas
                && let Some(rows) = self.stored_terminal("mpc", &key, n, m)
                // Rows that passed every check but do not fit are rebuilt, not trusted.
                && let Ok(d) = MpcDesign::with_terminal(model, &mpc, Some(rows))
            {
                return Ok(d);
            }
            let design = MpcDesign::new(model, &mpc)?;
            self.store_terminal("mpc", &key, &design);
            Ok(design)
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
            let (n, m) = (model.n(), model.m());
            if opts.terminal == Terminal::Moas
                && let Some(rows) = self.stored_terminal("mpc-robust", &key, n, m)
                && let Ok(d) = RobustDesign::with_terminal(model, &mpc, Some(rows))
            {
                return Ok(d);
            }
            let design = RobustDesign::new(model, &mpc)?;
            self.store_terminal("mpc-robust", &key, &design.nominal);
            Ok(design)
        })
    }
}

pub mod disk;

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

    fn files(dir: &Path) -> Vec<PathBuf> {
        let mut f: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        f.sort();
        f
    }

    #[test]
    fn the_mpc_terminal_set_is_cached_on_disk_and_a_bad_file_is_rebuilt() {
        use std::os::unix::fs::PermissionsExt;
        let dir = temp_dir("designs-mpc");
        let model =
            plant::builtin::model("double-integrator", plant::Loop::OpenLoop, None).unwrap();
        let opts = ControllerOptions {
            horizon: 10,
            ..ControllerOptions::default()
        };
        let fresh = DesignCache::with_disk(&dir)
            .mpc(&model, &opts, Terminal::Moas)
            .unwrap();
        let file = only_file(&dir);
        assert!(
            file.file_name()
                .unwrap()
                .to_str()
                .unwrap()
                .starts_with("mpc-")
        );
        assert_eq!(
            std::fs::metadata(&file).unwrap().permissions().mode() & 0o777,
            0o600
        );
        let rows = |d: &MpcDesign| {
            let t = d.terminal_rows.as_ref().unwrap();
            (t.g_x.clone(), t.g_v.clone(), t.b.clone())
        };
        let again = DesignCache::with_disk(&dir)
            .mpc(&model, &opts, Terminal::Moas)
            .unwrap();
        assert_eq!(rows(&again), rows(&fresh));
        // The copy on disk is used: a halved (still well-formed) bound shows up ...
        let good = std::fs::read(&file).unwrap();
        let mut t = fresh.terminal_rows.clone().unwrap();
        t.b[0] *= 0.5;
        assert!(
            disk::unframe(&[0; 32], &good).is_none(),
            "a file must not unframe under another fingerprint"
        );
        let fp: Fingerprint = good[20..52].try_into().unwrap();
        std::fs::write(&file, disk::frame(&fp, &disk::encode_terminal(&t))).unwrap();
        let tweaked = DesignCache::with_disk(&dir)
            .mpc(&model, &opts, Terminal::Moas)
            .unwrap();
        assert_eq!(
            tweaked.terminal_rows.as_ref().unwrap().b[0],
            fresh.terminal_rows.as_ref().unwrap().b[0] * 0.5
        );
        // ... a corrupt one, or rows of the wrong width, are rebuilt and replaced.
        let mut flipped = good.clone();
        let mid = flipped.len() / 2;
        flipped[mid] ^= 1;
        let mut narrow = fresh.terminal_rows.clone().unwrap();
        narrow.g_x = narrow.g_x.columns(0, 1).into_owned();
        for bad in [flipped, disk::frame(&fp, &disk::encode_terminal(&narrow))] {
            std::fs::write(&file, &bad).unwrap();
            let d = DesignCache::with_disk(&dir)
                .mpc(&model, &opts, Terminal::Moas)
                .unwrap();
            assert_eq!(rows(&d), rows(&fresh));
            assert_eq!(std::fs::read(&file).unwrap(), good);
        }
        // The robust design caches the tightened terminal set under its own name.
        let w = plant::builtin::model("segway", plant::Loop::OpenLoop, None).unwrap();
        let robust_opts = ControllerOptions {
            horizon: 5,
            ..ControllerOptions::default()
        };
        let r1 = DesignCache::with_disk(&dir)
            .mpc_robust(&w, &robust_opts)
            .unwrap();
        let r2 = DesignCache::with_disk(&dir)
            .mpc_robust(&w, &robust_opts)
            .unwrap();
        assert_eq!(rows(&r1.nominal), rows(&r2.nominal));
        let name = |f: &PathBuf| f.file_name().unwrap().to_str().unwrap().to_string();
        assert!(
            files(&dir)
                .iter()
                .any(|f| name(f).starts_with("mpc-robust-"))
        );
        assert!(
            files(&dir)
                .iter()
                .all(|f| !f.to_str().unwrap().ends_with(".tmp")),
            "a temporary file was left behind"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_unsafe_cache_directory_or_a_symlinked_file_is_not_used() {
        use std::os::unix::fs::PermissionsExt;
        let (model, opts) = (model(), ControllerOptions::default());
        // Writable by others: refused, with the reason, and nothing is written.
        let open = temp_dir("designs-open");
        std::fs::create_dir_all(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let cache = DesignCache::with_disk(&open);
        cache.rg(&model, &opts).unwrap();
        assert!(
            cache.disk_refused().unwrap().contains("others can write"),
            "{:?}",
            cache.disk_refused()
        );
        assert!(files(&open).is_empty());
        // A symlink to a fit directory: refused too.
        let real = temp_dir("designs-real");
        std::fs::create_dir_all(&real).unwrap();
        let link = temp_dir("designs-link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let cache = DesignCache::with_disk(&link);
        cache.rg(&model, &opts).unwrap();
        assert!(cache.disk_refused().unwrap().contains("symlink"));
        assert!(files(&real).is_empty());
        // Owned by another user (only root can set that up): refused.
        let theirs = temp_dir("designs-theirs");
        std::fs::create_dir_all(&theirs).unwrap();
        if std::os::unix::fs::chown(&theirs, Some(65534), None).is_ok() {
            let cache = DesignCache::with_disk(&theirs);
            cache.rg(&model, &opts).unwrap();
            assert!(cache.disk_refused().unwrap().contains("owned by uid 65534"));
        }
        // In a fit directory, a design file that is a symlink (to a valid file elsewhere) is
        // not read, and storing replaces the link, not its target.
        let fresh = DesignCache::with_disk(&real).rg(&model, &opts).unwrap();
        assert!(DesignCache::with_disk(&real).disk_refused().is_none());
        let file = only_file(&real);
        let elsewhere = open.join("planted.bin");
        let mut planted = disk::decode(
            disk::unframe(
                &std::fs::read(&file).unwrap()[20..52].try_into().unwrap(),
                &std::fs::read(&file).unwrap(),
            )
            .unwrap(),
            &model,
        )
        .unwrap();
        planted.sets[0].poly.b[0] *= 0.5;
        let key: Fingerprint = std::fs::read(&file).unwrap()[20..52].try_into().unwrap();
        let planted = disk::frame(&key, &disk::encode(&planted));
        std::fs::write(&elsewhere, &planted).unwrap();
        std::fs::remove_file(&file).unwrap();
        std::os::unix::fs::symlink(&elsewhere, &file).unwrap();
        let d = DesignCache::with_disk(&real).rg(&model, &opts).unwrap();
        assert_eq!(d.moas.sets[0].poly, fresh.moas.sets[0].poly);
        assert!(
            !std::fs::symlink_metadata(&file)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(std::fs::read(&elsewhere).unwrap(), planted);
        for d in [open, real, theirs] {
            let _ = std::fs::remove_dir_all(&d);
        }
        let _ = std::fs::remove_file(&link);
    }
}
