//! The simulated robot: RK4 integration, voltage saturation, sampled sensors and falling.

use nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::linear::{segway_model, segway_nonlinear_inner_loop};
use super::params::SegwayParams;
use super::sensors::SensorModel;
use crate::PlantError;
use crate::model::{LinearModel, Plant};
use crate::thesis::{Loop, resolve_period};

/// Motor voltage limit (A.2): the driver cannot apply more than ±11 V.
pub const VOLTAGE_LIMIT: f64 = 11.0;

/// Largest RK4 step inside one sampling period.
pub const MAX_INTERNAL_STEP: f64 = 5e-4;
/// The simulated nonlinear robot; its [`Plant::model`] is the linear A.2 design model.
#[derive(Debug, Clone)]
pub struct NonlinearSegway {
    params: SegwayParams,
    sensors: SensorModel,
    lp: Loop,
    model: LinearModel,
    /// Inner-loop gain (PreStabilized only): voltage = -K x_meas + Nr v.
    k: [f64; 4],
    nr: f64,
    period: f64,
    substeps: usize,
    x: [f64; 4],
    fallen: bool,
    rng: ChaCha8Rng,
    /// Encoder count at the previous sample, for the rate by differences.
    enc_prev: i64,
    /// This sample's reading, drawn when the sample began.
    meas: [f64; 4],
    applied: f64,
}

impl NonlinearSegway {
    /// A robot at upright rest with the given parameters, sensors, loop and period (default
    /// 10 ms); `seed` drives the sensor noise.
    pub fn new(
        params: SegwayParams,
        sensors: SensorModel,
        lp: Loop,
        period: Option<f64>,
        seed: u64,
    ) -> Result<Self, PlantError> {
        params.validate()?;
        sensors.validate()?;
        let model = segway_model(lp, resolve_period("segway-nonlinear", period)?, true)?;
        let period = model.period;
        let (k, nr) = match lp {
            Loop::PreStabilized => {
                let (k, nr) = segway_nonlinear_inner_loop(period)?;
                ([k[(0, 0)], k[(0, 1)], k[(0, 2)], k[(0, 3)]], nr[(0, 0)])
            }
            Loop::OpenLoop => ([0.0; 4], 1.0),
        };
        let substeps = (period / MAX_INTERNAL_STEP).ceil().max(1.0) as usize;
        let mut plant = Self {
            params,
            sensors,
            lp,
            model,
            k,
            nr,
            period,
            substeps,
            x: [0.0; 4],
            fallen: false,
            rng: ChaCha8Rng::seed_from_u64(seed),
            enc_prev: 0,
            meas: [0.0; 4],
            applied: 0.0,
        };
        plant.reset_state([0.0; 4]);
        Ok(plant)
    }

    /// The physical parameters.
    pub fn params(&self) -> &SegwayParams {
        &self.params
    }

    /// The voltage actually applied over the last step, after saturation.
    pub fn applied_voltage(&self) -> f64 {
        self.applied
    }

    /// The voltage commanded for input `u` at this sample, before saturation.
    pub fn commanded_voltage(&self, u: &DVector<f64>) -> f64 {
        let u0 = u.get(0).copied().unwrap_or(0.0);
        match self.lp {
            Loop::OpenLoop => u0,
            Loop::PreStabilized => {
                let fb: f64 = self
                    .k
                    .iter()
                    .zip(self.meas.iter())
                    .map(|(k, m)| k * m)
                    .sum();
                -fb + self.nr * u0
            }
        }
    }

    fn encoder_count(&self, x: &[f64; 4]) -> i64 {
        let cpr = f64::from(self.sensors.counts_per_rev);
        ((x[0] - x[1]) * cpr / std::f64::consts::TAU).round() as i64
    }

    fn noise(&mut self, std: f64) -> f64 {
        if std == 0.0 {
            return 0.0;
        }
        let z: f64 = StandardNormal.sample(&mut self.rng);
        std * z
    }

    /// Draws the reading of the sample that begins now; `enc_prev` is the previous count.
    fn sample_sensors(&mut self) {
        let x = self.x;
        let tilt = x[1] + self.noise(self.sensors.tilt_noise_std);
        let rate = x[3] + self.noise(self.sensors.tilt_rate_noise_std);
        let (rel_angle, rel_rate) = if self.sensors.counts_per_rev == 0 {
            (x[0] - x[1], x[2] - x[3])
        } else {
            let step = std::f64::consts::TAU / f64::from(self.sensors.counts_per_rev);
            let enc = self.encoder_count(&x);
            let rel_rate = (enc - self.enc_prev) as f64 * step / self.period;
            self.enc_prev = enc;
            (enc as f64 * step, rel_rate)
        };
        self.meas = [rel_angle + tilt, tilt, rel_rate + rate, rate];
    }

    fn reset_state(&mut self, x: [f64; 4]) {
        self.x = x;
        self.fallen = x[1].abs() > std::f64::consts::FRAC_PI_2;
        self.applied = 0.0;
        if self.sensors.counts_per_rev > 0 {
            // Pretend the robot moved at the given rates during the last period, so the first
            // differenced rate is the reset rate, not a spike.
            let back = [
                x[0] - x[2] * self.period,
                x[1] - x[3] * self.period,
                0.0,
                0.0,
            ];
            self.enc_prev = self.encoder_count(&back);
        }
        self.sample_sensors();
    }

    fn rk4(&self, x: &[f64; 4], u: f64, h: f64) -> [f64; 4] {
        let p = &self.params;
        let add = |a: &[f64; 4], b: &[f64; 4], s: f64| {
            [
                a[0] + s * b[0],
                a[1] + s * b[1],
                a[2] + s * b[2],
                a[3] + s * b[3],
            ]
        };
        let k1 = p.derivative(x, u);
        let k2 = p.derivative(&add(x, &k1, h / 2.0), u);
        let k3 = p.derivative(&add(x, &k2, h / 2.0), u);
        let k4 = p.derivative(&add(x, &k3, h), u);
        let mut out = *x;
        for i in 0..4 {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }
}

impl Plant for NonlinearSegway {
    fn model(&self) -> &LinearModel {
        &self.model
    }

    fn state(&self) -> DVector<f64> {
        DVector::from_row_slice(&self.x)
    }

    /// Missing entries of `x` are taken as zero, extra entries are ignored.
    fn reset(&mut self, x: &DVector<f64>) {
        let mut s = [0.0; 4];
        for (i, v) in x.iter().take(4).enumerate() {
            s[i] = *v;
        }
        self.reset_state(s);
    }

    fn measure(&mut self) -> DVector<f64> {
        DVector::from_row_slice(&self.meas)
    }

    fn constrained_output(&self, u: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(vec![self.x[1], self.commanded_voltage(u)])
    }

    fn step(&mut self, u: &DVector<f64>, w: &DVector<f64>) {
        if self.fallen {
            return;
        }
        let volt = self.commanded_voltage(u);
        // A NaN command must not poison the state: the driver outputs nothing.
        let volt = if volt.is_nan() { 0.0 } else { volt };
        self.applied = volt.clamp(-VOLTAGE_LIMIT, VOLTAGE_LIMIT);
        let h = self.period / self.substeps as f64;
        let mut x = self.x;
        for _ in 0..self.substeps {
            x = self.rk4(&x, self.applied, h);
            if x[1].abs() > std::f64::consts::FRAC_PI_2 {
                self.fallen = true;
                break;
            }
        }
        if !self.fallen {
            for (xi, wi) in x.iter_mut().zip(w.iter()) {
                *xi += wi;
            }
            self.fallen = x[1].abs() > std::f64::consts::FRAC_PI_2;
        }
        self.x = x;
        self.sample_sensors();
    }

    fn fallen(&self) -> bool {
        self.fallen
    }
}
