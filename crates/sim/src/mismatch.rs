//! The model-mismatch margin of the Reference Governor family on `segway-nonlinear` (thesis 3.2:
//! W stands for what the linear model misses, so it is enlarged to cover it).
//!
//! The governor predicts from the sensors' reading x^m = x + n, the inner loop applies
//! u = -K x^m + Nr v, and the constraints are checked on the true state and on the voltage
//! the plant is commanded. The reading's worst part is the encoder: the wheel angle reads
//! θ + q_t with |q_t| <= half a count, and the wheel rate is the difference of two readings
//! over one period, so it carries (q_t - q_{t-1}) / T, up to one count per period
//! (2 pi / 1920 / 5 ms = 0.65 rad/s). Through the inner loop, x_{t+1} = A x_t + B v_t +
//! G0 q_t + G1 q_{t-1} + r_t with G0 = -B_ol (K_θ + K_θ'/T), G1 = B_ol K_θ'/T and r_t the rest
//! (nonlinear dynamics, saturation, the IMU noise through K, the difference quotient's own
//! error). Bounding G0 q_t + G1 q_{t-1} as a fresh box every step charges the 0.65 rad/s at
//! every step of the prediction, though the errors telescope; the design is then empty.
//!
//! **The quantization as a bounded state** ([`Quantization`]): in z = x + M q_{t-1},
//! M = A^-1 G1,
//!
//! ```text
//! z_{t+1} = A z_t + B v_t + g q_t + r_t,   g = G0 + M = -B_ol K_θ + (A^-1 - I) B_ol K_θ'/T,
//! ```
//!
//! so q enters once per step through g, which is O(T) where G0 and G1 are O(1/T) (the
//! unit tests check the identity by propagation and the shrink). The design is on z:
//!
//! - W_design = W ⊕ {g q : |q| <= half a count} ⊕ W_r, W_r the sampled box of r (a segment
//!   along B plus a leftover box, `factor` x the largest sample);
//! - the governor starts its prediction from x^m, which is z - ε with ε = M q_{t-1} - n_t; row
//!   r of H y <= h is tightened by max_{k>=0} σ_E(H_r C A^k) (E the sampled box of ε, σ the
//!   support) — once, not per step;
//! - the true outputs differ from C z + D v by a static error (the tilt by C M q_{t-1}, the
//!   commanded voltage by K ε: the reading's error through the inner loop, which the plant
//!   sees); each row is tightened by the support of its sampled box.
//!
//! Õ∞(i), the governors and the monitor are built from that one design model. The monitor
//! measures x^m too, so its rows are relaxed by the box of ε ([`relax_monitor`]): it then
//! admits what the robust governor sends.
//!
//! **What it gives today** (`tests/tests/it/rg_nonlinear.rs`, 5 ms, default sensors): the
//! quantization now enters once per step through g, but the full design is still empty at
//! factor 1.5 (the tilt row of Y ⊖ F∞ misses by 0.0176 rad; the limits the once-bounded
//! terms leave are tilt 0.0561 rad and 2.61 V), and at 1.3; it exists at factor 1, which a
//! fresh sample set exceeds. What is left per step along B is the
//! difference quotient's own error (the rate averaged over the last period is not the rate
//! at the sample: with the IMU noise off the leftover is 0.35 of 0.38 over the nominal
//! region) and the IMU tilt noise through K_ψ; with an ideal encoder the full design
//! exists. The once-bounded design ([`Cover::Once`], `--model-margin once`) exists; it is
//! not the default because of its price in speed (docs/rg-design.md).
//!
//! The samples ([`estimate`]) are taken where the governor operates: a point of the nominal
//! Õ∞(0), one step of the plant with its own encoder history, then a v drawn from the
//! interval Õ∞(0) admits at the new state (the governor may jump) and the step recorded.
//! The bounds of r, ε and the output error are empirical (the IMU noise is Gaussian, so no
//! finite box covers it surely); the factor is the stated safety margin over the largest
//! sampled error and [`Estimate::excess`] measures a fresh sample set against it. The
//! quantization's bound itself is exact.

use governor::GovernorError;
use governor::rg::RgDesign;
use nalgebra::{DMatrix, DVector};
use plant::{LinearModel, Loop};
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
    /// The nominal W only (the default: the full design is empty at 5 ms, see the module
    /// docs).
    #[default]
    None,
    /// [`AUTO_FACTOR`] on the nonlinear Segway's model, nothing on the exact (linear) plants.
    Auto,
    /// This safety factor over the largest sampled error (the nonlinear Segway only).
    Factor(f64),
    /// The nominal W with the limits tightened by what is bounded once ([`Cover::Once`]),
    /// [`AUTO_FACTOR`] on the nonlinear Segway's model, nothing on the exact plants.
    Once,
}

/// What a margined design covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cover {
    /// W ⊕ the quantization ⊕ the sampled one-step error, and the limits tightened by the
    /// reading and output errors.
    Full,
    /// The nominal W; the limits tightened by the reading's effect on the prediction's start
    /// and by the output error (the reading through K in the voltage rows): the terms bounded
    /// once, none of the per-step ones.
    Once,
}

impl ModelMargin {
    /// The factor and cover to design with on `model`, `None` for the nominal design. Errors:
    /// an explicit factor on a model that is not the nonlinear Segway's (its plant is
    /// simulated exactly).
    pub fn factor_for(self, model: &LinearModel) -> Result<Option<(f64, Cover)>, String> {
        match self {
            ModelMargin::None => Ok(None),
            ModelMargin::Auto => {
                Ok(is_nonlinear_segway(model).then_some((AUTO_FACTOR, Cover::Full)))
            }
            ModelMargin::Once => {
                Ok(is_nonlinear_segway(model).then_some((AUTO_FACTOR, Cover::Once)))
            }
            ModelMargin::Factor(f) => {
                if is_nonlinear_segway(model) {
                    Ok(Some((f, Cover::Full)))
                } else {
                    Err(format!(
                        "a factor ({f}) needs the plant `{NONLINEAR_PLANT}`; this model is simulated exactly (use auto, once or none)"
                    ))
                }
            }
        }
    }

    /// Checks a factor's domain: finite and at least 1 (a factor below 1 does not cover the
    /// samples it was estimated from).
    pub fn validate(self) -> Result<(), String> {
        match self {
            ModelMargin::Factor(f) if !(f.is_finite() && (1.0..=100.0).contains(&f)) => Err(
                format!("{f} is not a factor in [1, 100] (or auto, once, none)"),
            ),
            _ => Ok(()),
        }
    }
}

impl std::fmt::Display for ModelMargin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ModelMargin::None => f.write_str("none"),
            ModelMargin::Auto => f.write_str("auto"),
            ModelMargin::Once => f.write_str("once"),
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
            "once" => ModelMargin::Once,
            other => ModelMargin::Factor(
                other
                    .parse::<f64>()
                    .map_err(|_| format!("`{other}` is not auto, once, none or a factor"))?,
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

mod sample;

#[cfg(test)]
use sample::Mix;
pub use sample::{Estimate, Quantization, estimate};

/// Prediction steps over which the reading error's effect A^k ε is bounded (the closed loop
/// is Schur stable: the terms decay).
const NOISE_HORIZON: usize = 4000;

/// The tightening of each row of H y <= h by the box `noise` of the starting point's error:
/// max_{k>=0} σ(H_r C A^k), σ the support of the box.
pub fn noise_tightening(model: &LinearModel, noise: &[f64]) -> DVector<f64> {
    let support = |row: &DMatrix<f64>, r: usize| -> f64 {
        (0..model.n()).map(|i| row[(r, i)].abs() * noise[i]).sum()
    };
    let mut p = &model.h * &model.c;
    let mut worst: Vec<f64> = (0..p.nrows()).map(|r| support(&p, r)).collect();
    for _ in 0..NOISE_HORIZON {
        p = &p * &model.a;
        for (r, w) in worst.iter_mut().enumerate() {
            *w = w.max(support(&p, r));
        }
    }
    DVector::from_vec(worst)
}

/// The design model in the coordinates z = x + M q_{t-1}: W ⊕ {g q : |q| <= half a count}
/// ⊕ the segment `factor` x `est.along_b` B ⊕ the box `factor` x `est.state`, appended to Bw
/// as n + 2 generators; h reduced row by row by [`noise_tightening`] of the reading box
/// `factor` x `est.reading` and by the support of the output box `factor` x `est.output`.
/// Errors: limits the tightening leaves empty.
pub fn robust_model(
    model: &LinearModel,
    est: &Estimate,
    factor: f64,
) -> Result<LinearModel, GovernorError> {
    covered_model(model, est, factor, Cover::Full)
}

/// [`robust_model`] for `cover`: with [`Cover::Once`] Bw stays the nominal one and only the
/// limits are tightened.
pub fn covered_model(
    model: &LinearModel,
    est: &Estimate,
    factor: f64,
    cover: Cover,
) -> Result<LinearModel, GovernorError> {
    let n = model.n();
    let d = model.bw.ncols();
    let g = est.quant.g();
    let extra = if cover == Cover::Full { n + 2 } else { 0 };
    let bw = DMatrix::from_fn(n, d + extra, |i, j| {
        if j < d {
            model.bw[(i, j)]
        } else if j == d + n {
            factor * est.along_b * model.b[(i, 0)]
        } else if j == d + n + 1 {
            est.quant.half_count * g[i]
        } else if j - d == i {
            factor * est.state[i]
        } else {
            0.0
        }
    });
    let output = &model.h.abs()
        * DVector::from_iterator(est.output.len(), est.output.iter().map(|v| factor * v));
    let h_rhs = &model.h_rhs - noise_tightening(model, &est.reading_box(factor)) - output;
    if h_rhs.iter().any(|v| *v <= 0.0) {
        return Err(GovernorError::Invalid(format!(
            "the measurement margin leaves no room inside the limits: h = {:?}",
            h_rhs.as_slice()
        )));
    }
    let what = match cover {
        Cover::Full => "the model-mismatch margin",
        Cover::Once => "the once-bounded mismatch margin",
    };
    Ok(LinearModel {
        name: format!("{} with {what} x{factor}", model.name),
        bw,
        h_rhs,
        ..model.clone()
    })
}

/// Relaxes the rows of an RG monitor set (over (x, v)) by the error `noise` of the actuator's
/// reading against the state z the governor's guarantee is about: ε now and A^k ε from the
/// governor's last report, σ(row_x) + max_{k>=1} σ(row_x A^k) for the box `noise`.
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

/// The estimate of the design with `factor`, in two stages of [`DESIGN_SAMPLES`] samples each
/// against `segway-nonlinear` at the nominal design's period, sensors on. The first samples
/// the nominal Õ∞(0) and gives the bounds used once (ε, the output error); the limits they
/// tighten give the once-bounded design, whose Õ∞(0) contains that of every full design with
/// the same limits (a larger W only shrinks it). The second samples that smaller region for
/// the per-step leftover r: over the nominal region the reading's error through K drives the
/// commanded voltage past the saturation, which no design with the tightened voltage rows
/// reaches.
pub fn design_estimate(nominal: &RgDesign, factor: f64) -> Result<Estimate, GovernorError> {
    staged_estimate(nominal, factor, DESIGN_SAMPLES, DESIGN_SEED)
}

/// [`design_estimate`] with `samples` per stage and `seed` (a fresh set to check it by).
pub fn staged_estimate(
    nominal: &RgDesign,
    factor: f64,
    samples: usize,
    seed: u64,
) -> Result<Estimate, GovernorError> {
    let first = sample_nonlinear(nominal, samples, seed)?;
    let once = covered_model(&nominal.model, &first, factor, Cover::Once)?;
    let region = RgDesign::new(
        once,
        &governor::MoasOptions {
            exact_blackouts: 0,
            ..Default::default()
        },
    )?;
    let second = sample_nonlinear(&region, samples, seed ^ 0x2)?;
    Ok(Estimate {
        samples: first.samples + second.samples,
        state: second.state,
        along_b: second.along_b,
        ..first
    })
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
    let quant = Quantization::segway_nonlinear(&nominal.model)?;
    estimate(nominal, plant.as_mut(), samples, seed, &quant)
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
            ("once", ModelMargin::Once),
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
        assert_eq!(
            ModelMargin::Auto.factor_for(&nl),
            Ok(Some((AUTO_FACTOR, Cover::Full)))
        );
        assert_eq!(
            ModelMargin::Once.factor_for(&nl),
            Ok(Some((AUTO_FACTOR, Cover::Once)))
        );
        assert_eq!(ModelMargin::Auto.factor_for(&lin), Ok(None));
        assert_eq!(ModelMargin::Once.factor_for(&lin), Ok(None));
        assert_eq!(ModelMargin::None.factor_for(&nl), Ok(None));
        assert!(ModelMargin::Factor(2.0).factor_for(&lin).is_err());
    }

    #[test]
    fn the_robust_model_is_the_box_sum_and_the_tightened_limits() {
        let m = plant::builtin::model("segway", Loop::PreStabilized, Some(0.005)).unwrap();
        let quant = Quantization {
            half_count: 0.001,
            g0: DVector::from_row_slice(&[0.0, 0.0, 1.0, 0.0]),
            g1: DVector::from_row_slice(&[0.0, 0.0, -0.5, 0.0]),
            m: DVector::from_row_slice(&[0.0, 0.0, -0.5, 0.25]),
        };
        let est = Estimate {
            samples: 1,
            state: vec![0.1, 0.2, 0.3, 0.4],
            along_b: 0.5,
            reading: vec![0.0, 0.01, 0.0, 0.0],
            output: vec![0.001, 0.5],
            noise: vec![0.0; 4],
            quantization: 0.001,
            quant,
        };
        let r = robust_model(&m, &est, 2.0).unwrap();
        assert_eq!(r.bw.ncols(), m.bw.ncols() + 6);
        assert_eq!(r.bw.column(0), m.bw.column(0));
        // The support of W ⊕ W_mis ⊕ gQ along a direction c is the sum of the supports.
        let c = DVector::from_row_slice(&[1.0, -2.0, 0.5, 3.0]);
        let support = |bw: &DMatrix<f64>| (bw.transpose() * &c).abs().sum();
        let mis: f64 = [0.2, 0.4, 0.6, 0.8]
            .iter()
            .zip(c.iter())
            .map(|(w, c)| w * c.abs())
            .sum::<f64>()
            + 2.0 * 0.5 * (m.b.transpose() * &c)[0].abs()
            + 0.001 * (0.5 * 0.5 + 0.25 * 3.0);
        assert!((support(&r.bw) - support(&m.bw) - mis).abs() < 1e-12);
        // A tilt reading error of 0.02 tightens each row by its largest effect over the free
        // response (computed here by direct simulation), the output box by its own row.
        let mut x = DVector::from_row_slice(&[0.0, 0.02, 0.0, 0.0]);
        let mut worst = (&m.h * (&m.c * &x)).abs();
        for _ in 0..4000 {
            x = &m.a * x;
            worst = worst.sup(&(&m.h * (&m.c * &x)).abs());
        }
        for row in 0..4 {
            let out = if row < 2 { 0.002 } else { 1.0 };
            let want = m.h_rhs[row] - worst[row] - out;
            assert!(
                (r.h_rhs[row] - want).abs() < 1e-9,
                "row {row}: {} vs {want}",
                r.h_rhs[row]
            );
        }
        let worse = Estimate {
            reading: vec![0.0, 0.2, 0.0, 0.0],
            ..est.clone()
        };
        assert!(robust_model(&m, &worse, 1.0).is_err());
        // Once: the same limits, the nominal W.
        let once = covered_model(&m, &est, 2.0, Cover::Once).unwrap();
        assert_eq!(once.bw, m.bw);
        assert_eq!(once.h_rhs, r.h_rhs);
    }

    #[test]
    fn quantization_terms_telescope_the_differenced_rate() {
        // Through the inner loop u = -K x^m with the differenced rate, q_t and q_{t-1} enter
        // x_{t+1} as G0 q_t + G1 q_{t-1}; in z = x + M q_{t-1} they enter once, by g: checked
        // by propagating both coordinates over a random quantization sequence.
        let model =
            plant::builtin::model(NONLINEAR_PLANT, Loop::PreStabilized, Some(0.005)).unwrap();
        let qz = Quantization::segway_nonlinear(&model).unwrap();
        let mut rng = Mix(7);
        let (mut x, mut z) = (DVector::zeros(4), DVector::zeros(4));
        let mut q_prev = 0.0;
        for _ in 0..500 {
            let q = qz.half_count * (2.0 * rng.unit() - 1.0);
            x = &model.a * &x + &qz.g0 * q + &qz.g1 * q_prev;
            z = &model.a * &z + qz.g() * q;
            q_prev = q;
            let gap: f64 = (&x + &qz.m * q_prev - &z).amax();
            assert!(gap < 1e-9, "{gap}");
        }
        // The one-step term shrinks from |G0| + |G1| to |g| (per state, the wheel rate most).
        let fresh = qz.g0.abs() + qz.g1.abs();
        assert!(qz.g().abs()[2] < 0.1 * fresh[2], "{} vs {}", qz.g(), fresh);
    }
}
