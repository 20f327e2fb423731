//! The optimal estimator with intermittent partial observations in information form
//! (thesis 6.1.1, eqs. 6.7-6.8): N sensors y_i = C_i x + v_i, each packet received or not.

use nalgebra::DMatrix;

use crate::error::EstimationError;

/// A system x+ = A x + w (w ~ N(0, Q)) observed by sensors y_i = C_i x + v_i (v_i ~ N(0, R_i)).
#[derive(Debug, Clone, PartialEq)]
pub struct MultiSensorSystem {
    /// State matrix A (n x n).
    pub a: DMatrix<f64>,
    /// Process noise covariance Q (n x n), positive definite.
    pub q: DMatrix<f64>,
    /// Output matrices C_i (p_i x n), one per sensor.
    pub c: Vec<DMatrix<f64>>,
    /// Measurement noise covariances R_i (p_i x p_i), positive definite.
    pub r: Vec<DMatrix<f64>>,
    /// The information each sensor's packet adds, C_i' R_i^-1 C_i.
    info: Vec<DMatrix<f64>>,
}

impl MultiSensorSystem {
    /// Checks the shapes and precomputes each sensor's information matrix.
    pub fn new(
        a: DMatrix<f64>,
        q: DMatrix<f64>,
        c: Vec<DMatrix<f64>>,
        r: Vec<DMatrix<f64>>,
    ) -> Result<Self, EstimationError> {
        let n = a.nrows();
        if !a.is_square() || q.shape() != (n, n) || c.len() != r.len() || c.is_empty() {
            return Err(EstimationError::Dimension(format!(
                "A {:?}, Q {:?}, {} output matrices, {} noise covariances",
                a.shape(),
                q.shape(),
                c.len(),
                r.len()
            )));
        }
        let mut info = Vec::with_capacity(c.len());
        for (i, (ci, ri)) in c.iter().zip(&r).enumerate() {
            if ci.ncols() != n || ri.shape() != (ci.nrows(), ci.nrows()) {
                return Err(EstimationError::Dimension(format!(
                    "sensor {}: C {:?}, R {:?}",
                    i + 1,
                    ci.shape(),
                    ri.shape()
                )));
            }
            let rinv = ri.clone().try_inverse().ok_or_else(|| {
                EstimationError::parameter("r", format!("R_{} is singular", i + 1))
            })?;
            info.push(ci.transpose() * rinv * ci);
        }
        Ok(MultiSensorSystem { a, q, c, r, info })
    }

    /// State dimension n.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }

    /// Number of sensors N.
    pub fn sensors(&self) -> usize {
        self.c.len()
    }

    /// P(t|t) = (P(t|t-1)^-1 + sum_i gamma_i C_i' R_i^-1 C_i)^-1 (6.7), bit i of `mask` = gamma_i.
    pub fn update(
        &self,
        predicted: &DMatrix<f64>,
        mask: u32,
    ) -> Result<DMatrix<f64>, EstimationError> {
        if mask == 0 {
            return Ok(predicted.clone());
        }
        let mut inf = predicted
            .clone()
            .try_inverse()
            .ok_or_else(|| EstimationError::Numerical("P(t|t-1) is singular".into()))?;
        for (i, m) in self.info.iter().enumerate() {
            if mask & (1 << i) != 0 {
                inf += m;
            }
        }
        let p = inf.try_inverse().ok_or_else(|| {
            EstimationError::Numerical("the information matrix is singular".into())
        })?;
        Ok((&p + p.transpose()) * 0.5)
    }

    /// The same update in covariance form, P - P C' (C P C' + R)^-1 C P over the received
    /// sensors stacked: the independent check of the information form.
    pub fn update_covariance_form(
        &self,
        predicted: &DMatrix<f64>,
        mask: u32,
    ) -> Result<DMatrix<f64>, EstimationError> {
        let rows: Vec<usize> = (0..self.sensors())
            .filter(|i| mask & (1 << i) != 0)
            .collect();
        if rows.is_empty() {
            return Ok(predicted.clone());
        }
        let p_total: usize = rows.iter().map(|&i| self.c[i].nrows()).sum();
        let mut c = DMatrix::zeros(p_total, self.n());
        let mut r = DMatrix::zeros(p_total, p_total);
        let mut at = 0;
        for &i in &rows {
            let k = self.c[i].nrows();
            c.view_mut((at, 0), (k, self.n())).copy_from(&self.c[i]);
            r.view_mut((at, at), (k, k)).copy_from(&self.r[i]);
            at += k;
        }
        let s = &c * predicted * c.transpose() + r;
        let sinv = s
            .try_inverse()
            .ok_or_else(|| EstimationError::Numerical("C P C' + R is singular".into()))?;
        Ok(predicted - predicted * c.transpose() * sinv * &c * predicted)
    }

    /// P(t+1|t) = A P(t|t) A' + Q (6.8).
    pub fn predict(&self, filtered: &DMatrix<f64>) -> DMatrix<f64> {
        let p = &self.a * filtered * self.a.transpose() + &self.q;
        (&p + p.transpose()) * 0.5
    }

    /// The Riccati-like operator g(P, gamma) of (6.34): the next predicted covariance.
    pub fn next(
        &self,
        predicted: &DMatrix<f64>,
        mask: u32,
    ) -> Result<DMatrix<f64>, EstimationError> {
        Ok(self.predict(&self.update(predicted, mask)?))
    }

    /// psi_i(P) = Tr(A P C_i' (C_i P C_i' + R_i)^-1 C_i P A') (6.43): how much the trace of the
    /// next covariance drops when sensor i's packet arrives alone.
    pub fn psi(&self, predicted: &DMatrix<f64>, sensor: usize) -> Result<f64, EstimationError> {
        let c = &self.c[sensor];
        let s = c * predicted * c.transpose() + &self.r[sensor];
        let sinv = s
            .try_inverse()
            .ok_or_else(|| EstimationError::Numerical("C P C' + R is singular".into()))?;
        let m = &self.a * predicted * c.transpose() * sinv * c * predicted * self.a.transpose();
        Ok(m.trace())
    }
}
