//! The sampled estimate behind the model-mismatch margin (see the parent module): the
//! encoder's quantization terms and the largest errors of one step of the plant.

use governor::GovernorError;
use governor::rg::RgDesign;
use nalgebra::{DMatrix, DVector};
use plant::{LinearModel, Plant};

/// The encoder's quantization as a bounded input of the model (see the module docs): the
/// terms of the change of coordinates z = x + M q_{t-1} at one period.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantization {
    /// Half an encoder count (rad): |q_t| <= this.
    pub half_count: f64,
    /// G0 = -B_ol (K_θ + K_θ' / T): how this period's quantization error moves x_{t+1}.
    pub g0: DVector<f64>,
    /// G1 = B_ol K_θ' / T: how the last period's one moves it (through the differenced rate).
    pub g1: DVector<f64>,
    /// M = A^-1 G1: z = x + M q_{t-1} sees q_t once, through g = G0 + M.
    pub m: DVector<f64>,
}

impl Quantization {
    /// The terms of `segway-nonlinear`'s inner loop and default encoder on the design model
    /// `model` (its A is A_ol - B_ol K at the same period). Errors: a singular A, or a model
    /// whose B is not B_ol Nr (another inner loop).
    pub fn segway_nonlinear(model: &LinearModel) -> Result<Self, GovernorError> {
        let t = model.period;
        let (k, nr) = plant::builtin::segway_nonlinear_inner_loop(t)?;
        let (_, b_ol) = plant::builtin::segway_nonlinear_open_loop(t)?;
        let b_ol = b_ol.column(0).into_owned();
        let nr = nr[(0, 0)];
        if (&b_ol * nr - model.b.column(0)).amax() > 1e-9 * model.b.amax() {
            return Err(GovernorError::Invalid(
                "the design model's B is not B_ol Nr of segway-nonlinear's inner loop".into(),
            ));
        }
        let a_inv = model
            .a
            .clone()
            .try_inverse()
            .ok_or_else(|| GovernorError::Invalid("the design model's A is singular".into()))?;
        let cpr = f64::from(plant::segway::SensorModel::default().counts_per_rev);
        let g0 = &b_ol * -(k[(0, 0)] + k[(0, 2)] / t);
        let g1 = &b_ol * (k[(0, 2)] / t);
        let m = &a_inv * &g1;
        Ok(Self {
            half_count: std::f64::consts::PI / cpr,
            g0,
            g1,
            m,
        })
    }

    /// g = G0 + M: the direction the quantization error enters z by, once per step.
    pub fn g(&self) -> DVector<f64> {
        &self.g0 + &self.m
    }
}

/// The largest errors over one sample set, in the coordinates z = x + M q_{t-1}.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Samples taken.
    pub samples: usize,
    /// max |r_i - b_i s| per state: r = x_{t+1} - (A x_t + B v_t) - G0 q_t - G1 q_{t-1} (true
    /// states), what the model and the quantization terms leave, after taking out its
    /// component s along the input direction b = B (least squares).
    pub state: Vec<f64>,
    /// max |s|: the leftover along B (mostly the IMU noise fed back by the inner loop).
    pub along_b: f64,
    /// max |ε_i| per state, ε = z_t - x^m_t = M q_{t-1} - n_t: how far the governor's starting
    /// point, the reading, is from the state z its prediction is about.
    pub reading: Vec<f64>,
    /// max |y_j - (C z_t + D v_t)_j| per constrained output: the true tilt and the voltage the
    /// plant is commanded (-K x^m + Nr v, the reading's error through K) against the model's
    /// output of z.
    pub output: Vec<f64>,
    /// max |n_i| per state, n = x^m - x (reported, not designed with).
    pub noise: Vec<f64>,
    /// max |q_t| seen (at most [`Quantization::half_count`]).
    pub quantization: f64,
    /// The quantization terms the errors were split by.
    pub quant: Quantization,
}

impl Estimate {
    /// The largest relative excess of `fresh` over this estimate scaled by `factor`, over every
    /// designed coordinate with a non-zero bound: max_i (fresh_i - factor est_i) / (factor
    /// est_i); a value <= 0 means the scaled boxes cover the fresh samples.
    pub fn excess(&self, fresh: &Estimate, factor: f64) -> f64 {
        let pairs = self
            .state
            .iter()
            .zip(&fresh.state)
            .chain(self.reading.iter().zip(&fresh.reading))
            .chain(self.output.iter().zip(&fresh.output))
            .chain([(&self.along_b, &fresh.along_b)]);
        pairs
            .filter(|(b, _)| **b > 0.0)
            .map(|(b, f)| (f - factor * b) / (factor * b))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The box of ε the design uses (`factor` applied).
    pub fn reading_box(&self, factor: f64) -> Vec<f64> {
        self.reading.iter().map(|v| factor * v).collect()
    }
}

/// SplitMix64: a small deterministic generator (the estimate must give the same design in
/// every process, and needs nothing stronger).
pub(super) struct Mix(pub(super) u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub(super) fn unit(&mut self) -> f64 {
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

/// The interval of v admissible at `x` in the polytope a (x, v) <= b (single input), if any.
fn admissible_interval(a: &DMatrix<f64>, b: &DVector<f64>, x: &DVector<f64>) -> Option<(f64, f64)> {
    let n = x.len();
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for r in 0..a.nrows() {
        let gx: f64 = (0..n).map(|i| a[(r, i)] * x[i]).sum();
        let (gu, slack) = (a[(r, n)], b[r] - gx);
        if gu > 1e-14 {
            hi = hi.min(slack / gu);
        } else if gu < -1e-14 {
            lo = lo.max(slack / gu);
        } else if slack < 0.0 {
            return None;
        }
    }
    (lo <= hi && lo.is_finite() && hi.is_finite()).then_some((lo, hi))
}

/// Samples `samples` pairs (x_{t-1}, v_{t-1}) of the nominal Õ∞(0) (hit and run in the
/// subspace θ = 0, then shifted along (θ, v) by a random amount: the closed loop depends on
/// θ - v only), steps `plant` once with v_{t-1} (so the encoder's previous count and the
/// differenced rate are the plant's own), draws v_t uniformly from the interval Õ∞(0) admits
/// at x_t (the governor may jump), steps once more and records the errors of that step
/// against the design model of `nominal`, split by `quant`.
pub fn estimate(
    nominal: &RgDesign,
    plant: &mut dyn Plant,
    samples: usize,
    seed: u64,
    quant: &Quantization,
) -> Result<Estimate, GovernorError> {
    let model = &nominal.model;
    let (n, m) = (model.n(), model.m());
    if m != 1 || n != 4 || quant.g0.len() != n {
        return Err(GovernorError::Invalid(
            "the mismatch estimate is for the single-input Segway (wheel angle, tilt, rates)"
                .into(),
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
    let p = model.c.nrows();
    let mut est = Estimate {
        samples,
        state: vec![0.0; n],
        along_b: 0.0,
        reading: vec![0.0; n],
        output: vec![0.0; p],
        noise: vec![0.0; n],
        quantization: 0.0,
        quant: quant.clone(),
    };
    let bcol = model.b.column(0).into_owned();
    let bb = bcol.norm_squared();
    let up = |v: &mut f64, x: f64| *v = v.max(x.abs());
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
        plant.reset(&x);
        let prev = plant.measure() - plant.state();
        let q_prev = prev[0] - prev[1];
        plant.step(&DVector::from_element(1, z[n] + shift), &DVector::zeros(n));
        if plant.fallen() {
            continue;
        }
        let x0 = plant.state();
        let mut centred = x0.clone();
        centred[0] -= shift;
        let v = match admissible_interval(a, b, &centred) {
            Some((lo, hi)) => lo + (hi - lo) * rng.unit(),
            None => z[n],
        } + shift;
        let v = DVector::from_element(1, v);
        let xm = plant.measure();
        let nt = &xm - &x0;
        let q = nt[0] - nt[1];
        up(&mut est.quantization, q);
        let zt = &x0 + &quant.m * q_prev;
        let eps = &zt - &xm;
        let y = plant.constrained_output(&v);
        let s_out = &y - (&model.c * &zt + &model.d * &v);
        for i in 0..n {
            up(&mut est.noise[i], nt[i]);
            up(&mut est.reading[i], eps[i]);
        }
        for j in 0..p {
            up(&mut est.output[j], s_out[j]);
        }
        plant.step(&v, &DVector::zeros(n));
        if plant.fallen() {
            continue;
        }
        let x1 = plant.state();
        let r = &x1 - (&model.a * &x0 + &model.b * &v) - &quant.g0 * q - &quant.g1 * q_prev;
        let along = bcol.dot(&r) / bb;
        up(&mut est.along_b, along);
        let rest = &r - &bcol * along;
        for i in 0..n {
            up(&mut est.state[i], rest[i]);
        }
    }
    Ok(est)
}
