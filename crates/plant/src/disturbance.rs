//! Seeded disturbances w_t = Bw w̄_t with w̄_t in [-1, 1]^d: the same stream in the simulator
//! (`safeloop sim`) and in the plant process (`safeloop-plant`) for the same seed.

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// How the disturbance w_t = Bw w̄_t is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DisturbanceMode {
    /// w = 0.
    #[default]
    None,
    /// w̄ uniform in [-1, 1]^d.
    Uniform,
    /// w̄ at a random vertex of [-1, 1]^d (each coordinate ±1): the worst case for linear rows.
    Vertices,
}

impl std::str::FromStr for DisturbanceMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "none" => Ok(Self::None),
            "uniform" => Ok(Self::Uniform),
            "vertices" => Ok(Self::Vertices),
            other => Err(format!(
                "unknown disturbance `{other}`: expected none, uniform or vertices"
            )),
        }
    }
}

impl std::fmt::Display for DisturbanceMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Uniform => "uniform",
            Self::Vertices => "vertices",
        })
    }
}

/// Seeded disturbance source for one run.
#[derive(Debug, Clone)]
pub struct Disturbance {
    mode: DisturbanceMode,
    bw: DMatrix<f64>,
    rng: ChaCha8Rng,
}

impl Disturbance {
    /// A source drawing Bw w̄ with w̄ as `mode` says.
    pub fn new(mode: DisturbanceMode, bw: DMatrix<f64>, seed: u64) -> Self {
        Self {
            mode,
            bw,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The next w_t, in state coordinates.
    pub fn draw(&mut self) -> DVector<f64> {
        let d = self.bw.ncols();
        let wbar = match self.mode {
            DisturbanceMode::None => return DVector::zeros(self.bw.nrows()),
            DisturbanceMode::Uniform => {
                DVector::from_fn(d, |_, _| self.rng.random_range(-1.0..=1.0))
            }
            DisturbanceMode::Vertices => {
                DVector::from_fn(d, |_, _| if self.rng.random::<bool>() { 1.0 } else { -1.0 })
            }
        };
        &self.bw * wbar
    }
}

/// The seeds of a run's disturbance and sensor-noise streams, derived from the run seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamSeeds {
    /// Seed of [`Disturbance`].
    pub disturbance: u64,
    /// Seed of the plant's sensors (noise of `segway-nonlinear`).
    pub sensors: u64,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl StreamSeeds {
    /// The derivation of `safeloop sim` (its `RunSeeds`): the plant process seeded with S
    /// draws the same disturbances and sensor noise as the simulator's run with seed S.
    pub fn from_seed(seed: u64) -> Self {
        StreamSeeds {
            disturbance: splitmix(seed ^ 0x6469_7374_7572_6221), // "disturb!"
            sensors: splitmix(seed ^ 0x706c_616e_7473_6e73),     // "plantsns"
        }
    }
}
