//! The model-mismatch margin of the Reference Governor family on `segway-nonlinear` (thesis 3.2:
//! W stands for what the linear model misses, so it is enlarged to cover it).
//!
//! The governor predicts from the sensors' reading x^m = x + n (n the measurement error:
//! encoder quantization, the wheel rate differenced over one period, IMU noise), the inner loop
//! applies u = -K x^m + Nr v, and the constraints are checked on the true state. Two sampled
//! bounds cover what the linear model misses:
//!
//! - **W_mis**, the one-step error in true-state coordinates,
//!   e = x_{t+1} - (A x_t + B v_t): the nonlinear dynamics, saturation and the measurement
//!   error fed back by the inner loop (-B_ol K n_t). The design uses W_design = W ⊕ W_mis, the
//!   box of half-widths `factor` x max |e_i| appended to Bw (a box sum).
//! - **N**, the box of `factor` x max |n_i|. The governor's prediction starts from x^m_s, so the
//!   true state at prediction step k differs from the predicted one by A^k n_s on top of the
//!   disturbances, and the voltage the inner loop commands carries -K n_{t+k}. Both are bounded
//!   once: row r of H y <= h is tightened by max_{k>=1} σ_N(H_r C A^k) + σ_N(H_r C) (σ_N the
//!   support of the box). Summing n through W instead (the error in measured coordinates,
//!   n_{t+1} - A n_t, one box per step) accumulates the differenced wheel rate's ±1 count
//!   (0.65 rad/s at 5 ms) at every step.
//!
//! Õ∞(i), the governors and the monitor are built from that one design model. The monitor
//! measures x^m too, so its rows are relaxed by the same measurement bound
//! ([`relax_monitor`]): it then admits what the robust governor sends.
//!
//! **What it gives today**: on `segway-nonlinear` at 5 ms with the default sensors the robust
//! design is empty (Y ⊖ F∞ does not contain the origin on the tilt row, at factor 1.5 and at 1:
//! `tests/tests/it/rg_nonlinear.rs`). The measurement error of the differenced wheel rate (more
//! than one encoder count per period) fed back by the inner loop,
//! bounded as an independent disturbance at every step, plus the nominal W, cover more than the
//! tilt limit: a box W cannot express that the quantization errors telescope. So the option
//! exists and the estimate is measured, but the default stays `none`.
//!
//! The bounds are empirical: the IMU noise is Gaussian, so no finite box covers it surely. The
//! factor is the stated safety margin over the largest sampled error; [`Estimate::excess`]
//! measures a fresh sample set against it.

use governor::GovernorError;
use governor::rg::RgDesign;
use nalgebra::{DMatrix, DVector};
use plant::{LinearModel, Loop, Plant};
use serde::{Deserialize, Serialize};

/// The safety factor over the largest sampled error that `auto` uses.
pub const AUTO_FACTOR: f64 = 1.5;

/// Samples of the estimate behind a design (fixed seed: the same design in every process).
pub const DESIGN_SAMPLES: usize = 20_000;

/// Seed of the design's sample set.
pub const DESIGN_SEED: u64 = 0x5afe_1009;

/// The builtin plant the margin is estimated against.
pub const NONLINEAR_PLANT: &str = "segway-nonlinear";

/// How the RG family's design covers the mismatch between its linear model and the plant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum ModelMargin {
    /// The nominal W only (the default: with the sensor model of `segway-nonlinear` the robust
    /// design's Õ∞ is empty at 5 ms, see the module docs).
    #[default]
    None,
    /// [`AUTO_FACTOR`] on the nonlinear Segway's model, nothing on the exact (linear) plants.
    Auto,
    /// This safety factor over the largest sampled error (the nonlinear Segway only).
    Factor(f64),
}

impl ModelMargin {
    /// The factor to design with on `model`, `None` for the nominal design. Errors: an explicit
    /// factor on a model that is not the nonlinear Segway's (its plant is simulated exactly).
    pub fn factor_for(self, model: &LinearModel) -> Result<Option<f64>, String> {
        match self {
            ModelMargin::None => Ok(None),
            ModelMargin::Auto => Ok(is_nonlinear_segway(model).then_some(AUTO_FACTOR)),
            ModelMargin::Factor(f) => {
                if is_nonlinear_segway(model) {
                    Ok(Some(f))
                } else {
                    Err(format!(
                        "a factor ({f}) needs the plant `{NONLINEAR_PLANT}`; this model is simulated exactly (use auto or none)"
                    ))
                }
            }
        }
    }

    /// Checks a factor's domain: finite and at least 1 (a factor below 1 does not cover the
    /// samples it was estimated from).
    pub fn validate(self) -> Result<(), String> {
        match self {
            ModelMargin::Factor(f) if !(f.is_finite() && (1.0..=100.0).contains(&f)) => {
                Err(format!("{f} is not a factor in [1, 100] (or auto, none)"))
            }
            _ => Ok(()),
        }
    }
}

impl std::fmt::Display for ModelMargin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ModelMargin::None => f.write_str("none"),
            ModelMargin::Auto => f.write_str("auto"),
            ModelMargin::Factor(x) => write!(f, "{x}"),
        }
    }
}

impl std::str::FromStr for ModelMargin {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let m = match s.trim() {
            "none" => ModelMargin::None,
            "auto" => ModelMargin::Auto,
            other => ModelMargin::Factor(
                other
                    .parse::<f64>()
                    .map_err(|_| format!("`{other}` is not auto, none or a factor"))?,
            ),
        };
        m.validate()?;
        Ok(m)
    }
}

impl Serialize for ModelMargin {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for ModelMargin {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Text(String),
            Number(f64),
        }
        match Raw::deserialize(d)? {
            Raw::Text(s) => s.parse().map_err(serde::de::Error::custom),
            Raw::Number(f) => {
                let m = ModelMargin::Factor(f);
                m.validate().map_err(serde::de::Error::custom)?;
                Ok(m)
            }
        }
    }
}

/// Whether `model` is the design model of `segway-nonlinear` (pre-stabilized) at its period:
/// its A and B are the robot's own linearization under its inner loop, bit for bit.
pub fn is_nonlinear_segway(model: &LinearModel) -> bool {
    match plant::builtin::model(NONLINEAR_PLANT, Loop::PreStabilized, Some(model.period)) {
        Ok(m) => m.a == model.a && m.b == model.b && m.c == model.c && m.d == model.d,
        Err(_) => false,
    }
}

/// The largest errors over one sample set.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Samples taken.
    pub samples: usize,
    /// max |e_i - b_i s| per state, e = x_{t+1} - (A x_t + B v) (true states), after taking
    /// out its component s along the input direction b = B (least squares).
    pub state: Vec<f64>,
    /// max |s|: the error along B (the measurement error fed back through the input).
    pub along_b: f64,
    /// max |n_i| per state, n = x^m - x (at t and t + 1).
    pub noise: Vec<f64>,
}

impl Estimate {
    /// The largest relative excess of `fresh` over this estimate scaled by `factor`, over every
    /// coordinate with a non-zero bound: max_i (fresh_i - factor est_i) / (factor est_i); a
    /// value <= 0 means the scaled box covers the fresh samples.
    pub fn excess(&self, fresh: &Estimate, factor: f64) -> f64 {
        let pairs = self
            .state
            .iter()
            .zip(&fresh.state)
            .chain(self.noise.iter().zip(&fresh.noise))
            .chain([(&self.along_b, &fresh.along_b)]);
        pairs
            .filter(|(b, _)| **b > 0.0)
            .map(|(b, f)| (f - factor * b) / (factor * b))
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// SplitMix64: a small deterministic generator (the estimate must give the same design in
/// every process, and needs nothing stronger).
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    fn normal(&mut self) -> f64 {
        let u = self.unit().max(1e-300);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * self.unit()).cos()
    }
}

/// Hit-and-run steps between two kept samples (the chain mixes over the 4-D region).
const THIN: usize = 4;

/// Range of the random wheel-angle shift (rad): the dynamics do not depend on θ, the encoder's
/// quantization phase does.
const SHIFT: f64 = 100.0;

/// Samples `samples` pairs (x, v) of the nominal Õ∞(0) (hit and run in the subspace θ = 0, then
/// shifted along (θ, v) by a random amount: the closed loop depends on θ - v only) and records
/// the errors of one step of `plant` against the design model of `nominal`.
pub fn estimate(
    nominal: &RgDesign,
    plant: &mut dyn Plant,
    samples: usize,
    seed: u64,
) -> Result<Estimate, GovernorError> {
    let model = &nominal.model;
    let (n, m) = (model.n(), model.m());
    if m != 1 || n < 2 {
        return Err(GovernorError::Invalid(
            "the mismatch estimate is for a single-input plant with a wheel angle".into(),
        ));
    }
    let set = nominal.moas.set(0);
    let (a, b) = (&set.poly.a, &set.poly.b);
    let dim = n + m;
    let mut rng = Mix(seed);
    // The origin is strictly inside Õ∞(0) (h > 0 and the steady-state margin).
    let mut z = DVector::<f64>::zeros(dim);
    if a.nrows() > 0 && (a * &z - b).max() >= 0.0 {
        return Err(GovernorError::Invalid(
            "the origin is not inside Õ∞(0)".into(),
        ));
    }
    let mut est = Estimate {
        samples,
        state: vec![0.0; n],
        along_b: 0.0,
        noise: vec![0.0; n],
    };
    let bcol = model.b.column(0).into_owned();
    let bb = bcol.norm_squared();
    let record_noise = |est: &mut Estimate, xm: &DVector<f64>, x: &DVector<f64>| {
        for i in 0..n {
            est.noise[i] = est.noise[i].max((xm[i] - x[i]).abs());
        }
    };
    for _ in 0..samples {
        for _ in 0..THIN {
            // A direction with no wheel-angle component.
            let mut d = DVector::from_fn(dim, |_, _| rng.normal());
            d[0] = 0.0;
            let norm = d.norm();
            if norm == 0.0 {
                continue;
            }
            d /= norm;
            let ad = a * &d;
            let slack = b - a * &z;
            let (mut lo, mut hi) = (-1e3, 1e3);
            for r in 0..ad.len() {
                if ad[r] > 1e-14 {
                    hi = f64::min(hi, slack[r] / ad[r]);
                } else if ad[r] < -1e-14 {
                    lo = f64::max(lo, slack[r] / ad[r]);
                }
            }
            if hi > lo {
                z += d * (lo + (hi - lo) * rng.unit());
            }
        }
        let shift = SHIFT * (2.0 * rng.unit() - 1.0);
        let mut x = DVector::from_fn(n, |i, _| z[i]);
        x[0] += shift;
        let v = DVector::from_element(1, z[n] + shift);
        plant.reset(&x);
        let x0 = plant.state();
        let xm = plant.measure();
        record_noise(&mut est, &xm, &x0);
        plant.step(&v, &DVector::zeros(n));
        let x1 = plant.state();
        let e = &x1 - (&model.a * &x0 + &model.b * &v);
        let along = bcol.dot(&e) / bb;
        est.along_b = est.along_b.max(along.abs());
        let rest = &e - &bcol * along;
        for i in 0..n {
            est.state[i] = est.state[i].max(rest[i].abs());
        }
        let xm1 = plant.measure();
        record_noise(&mut est, &xm1, &x1);
    }
    Ok(est)
}

/// Prediction steps over which the initial measurement error's effect A^k n is bounded (the
/// closed loop is Schur stable: the terms decay).
const NOISE_HORIZON: usize = 4000;

/// The tightening of each row of H y <= h by the measurement box `noise`:
/// max_{k>=1} σ(H_r C A^k) + σ(H_r C), σ the support of the box.
pub fn noise_tightening(model: &LinearModel, noise: &[f64]) -> DVector<f64> {
    let hc = &model.h * &model.c;
    let support = |row: &DMatrix<f64>, r: usize| -> f64 {
        (0..model.n()).map(|i| row[(r, i)].abs() * noise[i]).sum()
    };
    let mut worst = vec![0.0f64; hc.nrows()];
    let mut p = hc.clone();
    for _ in 0..NOISE_HORIZON {
        p = &p * &model.a;
        for (r, w) in worst.iter_mut().enumerate() {
            *w = w.max(support(&p, r));
        }
    }
    DVector::from_iterator(
        hc.nrows(),
        (0..hc.nrows()).map(|r| worst[r] + support(&hc, r)),
    )
}

/// The design model with W ⊕ W_mis and the limits tightened by the measurement box: W_mis is
/// the segment `factor` x `est.along_b` B plus the box of half-widths `factor` x `est.state`,
/// appended to Bw as n + 1 generators, and h reduced
/// by [`noise_tightening`] of `factor` x `est.noise`. Errors: limits the tightening leaves
/// empty.
pub fn robust_model(
    model: &LinearModel,
    est: &Estimate,
    factor: f64,
) -> Result<LinearModel, GovernorError> {
    let n = model.n();
    let d = model.bw.ncols();
    let bw = DMatrix::from_fn(n, d + n + 1, |i, j| {
        if j < d {
            model.bw[(i, j)]
        } else if j == d + n {
            factor * est.along_b * model.b[(i, 0)]
        } else if j - d == i {
            factor * est.state[i]
        } else {
            0.0
        }
    });
    let noise: Vec<f64> = est.noise.iter().map(|v| factor * v).collect();
    let h_rhs = &model.h_rhs - noise_tightening(model, &noise);
    if h_rhs.iter().any(|v| *v <= 0.0) {
        return Err(GovernorError::Invalid(format!(
            "the measurement margin leaves no room inside the limits: h = {:?}",
            h_rhs.as_slice()
        )));
    }
    Ok(LinearModel {
        name: format!("{} with the model-mismatch margin x{factor}", model.name),
        bw,
        h_rhs,
        ..model.clone()
    })
}

/// Relaxes the rows of an RG monitor set (over (x, v)) by the measurement error the actuator's
/// reading carries against the state the governor's guarantee is about: n_t now and A^k n_s
/// from the governor's last report, σ(row_x) + max_{k>=1} σ(row_x A^k) for the box `noise`.
pub fn relax_monitor(set: &mut actuator::MonitorSet, model: &LinearModel, noise: &[f64]) {
    let n = model.n();
    for (row, rhs) in set.pairs.rows.iter_mut().zip(set.pairs.rhs.iter_mut()) {
        let mut g = DMatrix::from_fn(1, n, |_, j| row[j]);
        let support =
            |g: &DMatrix<f64>| -> f64 { (0..n).map(|i| g[(0, i)].abs() * noise[i]).sum() };
        let direct = support(&g);
        let mut worst = 0.0f64;
        for _ in 0..NOISE_HORIZON {
            g = &g * &model.a;
            worst = worst.max(support(&g));
        }
        *rhs += direct + worst;
    }
}

/// The estimate of the design: [`DESIGN_SAMPLES`] samples with [`DESIGN_SEED`] against
/// `segway-nonlinear` at the nominal design's period, sensors on.
pub fn design_estimate(nominal: &RgDesign) -> Result<Estimate, GovernorError> {
    sample_nonlinear(nominal, DESIGN_SAMPLES, DESIGN_SEED)
}

/// `samples` samples with `seed` against `segway-nonlinear` (the plant's sensor noise is seeded
/// from `seed` too).
pub fn sample_nonlinear(
    nominal: &RgDesign,
    samples: usize,
    seed: u64,
) -> Result<Estimate, GovernorError> {
    let mut plant = plant::builtin::plant(
        NONLINEAR_PLANT,
        Loop::PreStabilized,
        Some(nominal.model.period),
        seed ^ 0x006e_6f69_7365,
    )?;
    estimate(nominal, plant.as_mut(), samples, seed)
}

/// A design model with the margin, and the measurement box it was tightened by.
#[derive(Debug)]
pub struct Margined {
    /// The design model (W ⊕ W_mis, tightened limits).
    pub model: LinearModel,
    /// The measurement box (half-widths, factor applied).
    pub noise: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn margins_parse_and_print_and_refuse_factors_out_of_range() {
        for (s, m) in [
            ("auto", ModelMargin::Auto),
            ("none", ModelMargin::None),
            ("2", ModelMargin::Factor(2.0)),
            ("1.5", ModelMargin::Factor(1.5)),
        ] {
            let got: ModelMargin = s.parse().unwrap();
            assert_eq!(got, m);
            assert_eq!(got.to_string().parse::<ModelMargin>().unwrap(), m);
        }
        for bad in ["0.5", "-1", "nan", "inf", "big", "1000"] {
            assert!(bad.parse::<ModelMargin>().is_err(), "{bad}");
        }
    }

    #[test]
    fn auto_is_the_nonlinear_segway_only() {
        let nl = plant::builtin::model(NONLINEAR_PLANT, Loop::PreStabilized, Some(0.005)).unwrap();
        let lin = plant::builtin::model("segway", Loop::PreStabilized, Some(0.005)).unwrap();
        assert_eq!(ModelMargin::Auto.factor_for(&nl), Ok(Some(AUTO_FACTOR)));
        assert_eq!(ModelMargin::Auto.factor_for(&lin), Ok(None));
        assert_eq!(ModelMargin::None.factor_for(&nl), Ok(None));
        assert!(ModelMargin::Factor(2.0).factor_for(&lin).is_err());
    }

    #[test]
    fn the_robust_model_is_the_box_sum_and_the_tightened_limits() {
        let m = plant::builtin::model("segway", Loop::PreStabilized, Some(0.005)).unwrap();
        let est = Estimate {
            samples: 1,
            state: vec![0.1, 0.2, 0.3, 0.4],
            along_b: 0.5,
            noise: vec![0.0, 0.01, 0.0, 0.0],
        };
        let r = robust_model(&m, &est, 2.0).unwrap();
        assert_eq!(r.bw.ncols(), m.bw.ncols() + 5);
        assert_eq!(r.bw.column(0), m.bw.column(0));
        // The support of W ⊕ W_mis along a direction c is the sum of the two supports.
        let c = DVector::from_row_slice(&[1.0, -2.0, 0.5, 3.0]);
        let support = |bw: &DMatrix<f64>| (bw.transpose() * &c).abs().sum();
        let mis: f64 = [0.2, 0.4, 0.6, 0.8]
            .iter()
            .zip(c.iter())
            .map(|(w, c)| w * c.abs())
            .sum::<f64>()
            + 2.0 * 0.5 * (m.b.transpose() * &c)[0].abs();
        assert!((support(&r.bw) - support(&m.bw) - mis).abs() < 1e-12);
        // A tilt reading error of 0.02 tightens each row by its direct term plus the largest
        // later effect, computed here by direct simulation of the error's free response.
        let mut worst = [0.0f64; 4];
        let mut x = DVector::from_row_slice(&[0.0, 0.02, 0.0, 0.0]);
        for _ in 0..4000 {
            x = &m.a * x;
            let y = &m.h * (&m.c * &x);
            for (w, y) in worst.iter_mut().zip(y.iter()) {
                *w = w.max(y.abs());
            }
        }
        let direct = (&m.h * (&m.c * DVector::from_row_slice(&[0.0, 0.02, 0.0, 0.0]))).abs();
        for row in 0..4 {
            let want = m.h_rhs[row] - worst[row] - direct[row];
            assert!(
                (r.h_rhs[row] - want).abs() < 1e-9,
                "row {row}: {} vs {want}",
                r.h_rhs[row]
            );
        }
        let worse = Estimate {
            noise: vec![0.0, 0.2, 0.0, 0.0],
            ..est
        };
        assert!(robust_model(&m, &worse, 1.0).is_err());
    }
}
