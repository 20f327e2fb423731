//! The discrete LTI model every controller is designed on.

use nalgebra::{DMatrix, DVector};

use crate::PlantError;

/// A discrete-time LTI plant x+ = A x + B u + w with constrained output y = C x + D u,
/// constraints H y <= h and bounded disturbance w in W = Bw * [-1, 1]^d.
#[derive(Debug, Clone)]
pub struct LinearModel {
    /// Human-readable name, used in errors and reports.
    pub name: String,
    /// State matrix A (n x n).
    pub a: DMatrix<f64>,
    /// Input matrix B (n x m).
    pub b: DMatrix<f64>,
    /// Constrained-output matrix C (p x n).
    pub c: DMatrix<f64>,
    /// Constrained-output feedthrough D (p x m).
    pub d: DMatrix<f64>,
    /// Constraint polytope rows H (q x p): H y <= h.
    pub h: DMatrix<f64>,
    /// Constraint polytope right-hand side h (q).
    pub h_rhs: DVector<f64>,
    /// Disturbance generator Bw (n x d): W = Bw * [-1, 1]^d; zero columns mean no disturbance.
    pub bw: DMatrix<f64>,
    /// Sampling period T in seconds.
    pub period: f64,
    /// Tracked output C_out (r x n): the quantity the reference refers to.
    pub c_out: DMatrix<f64>,
    /// Names of the constrained outputs (p), for reports and plots.
    pub output_names: Vec<String>,
    /// Names of the states (n).
    pub state_names: Vec<String>,
}

pub(crate) fn check_finite(name: &str, field: &str, m: &DMatrix<f64>) -> Result<(), PlantError> {
    for (idx, v) in m.iter().enumerate() {
        if !v.is_finite() {
            // nalgebra stores column-major.
            let (r, c) = (idx % m.nrows(), idx / m.nrows());
            return Err(PlantError::NonFinite {
                model: name.to_string(),
                field: field.to_string(),
                row: r,
                col: c,
                value: *v,
            });
        }
    }
    Ok(())
}

pub(crate) fn check_shape(
    name: &str,
    field: &str,
    m: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), PlantError> {
    if m.nrows() != rows || m.ncols() != cols {
        return Err(PlantError::Dimension {
            model: name.to_string(),
            field: field.to_string(),
            expected: format!("{rows}x{cols}"),
            found: format!("{}x{}", m.nrows(), m.ncols()),
        });
    }
    Ok(())
}

impl LinearModel {
    /// Number of states n.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }
    /// Number of inputs m.
    pub fn m(&self) -> usize {
        self.b.ncols()
    }
    /// Number of constrained outputs p.
    pub fn p(&self) -> usize {
        self.c.nrows()
    }
    /// Number of constraint rows q.
    pub fn q(&self) -> usize {
        self.h.nrows()
    }

    /// Checks dimensions, finiteness, period and that the origin is strictly inside H y <= h.
    pub fn validate(&self) -> Result<(), PlantError> {
        let name = self.name.as_str();
        let n = self.a.nrows();
        let m = self.b.ncols();
        let p = self.c.nrows();
        let q = self.h.nrows();
        if n == 0 {
            return Err(PlantError::Invalid {
                model: name.into(),
                field: "A".into(),
                reason: "the state dimension is 0".into(),
            });
        }
        if m == 0 {
            return Err(PlantError::Invalid {
                model: name.into(),
                field: "B".into(),
                reason: "the input dimension is 0".into(),
            });
        }
        check_shape(name, "A", &self.a, n, n)?;
        check_shape(name, "B", &self.b, n, m)?;
        check_shape(name, "C", &self.c, p, n)?;
        check_shape(name, "D", &self.d, p, m)?;
        check_shape(name, "H", &self.h, q, p)?;
        if self.h_rhs.len() != q {
            return Err(PlantError::Dimension {
                model: name.into(),
                field: "h".into(),
                expected: format!("{q}"),
                found: format!("{}", self.h_rhs.len()),
            });
        }
        if self.bw.nrows() != n {
            return Err(PlantError::Dimension {
                model: name.into(),
                field: "Bw".into(),
                expected: format!("{n}xd"),
                found: format!("{}x{}", self.bw.nrows(), self.bw.ncols()),
            });
        }
        if self.c_out.ncols() != n {
            return Err(PlantError::Dimension {
                model: name.into(),
                field: "C_out".into(),
                expected: format!("rx{n}"),
                found: format!("{}x{}", self.c_out.nrows(), self.c_out.ncols()),
            });
        }
        for (field, mat) in [
            ("A", &self.a),
            ("B", &self.b),
            ("C", &self.c),
            ("D", &self.d),
            ("H", &self.h),
            ("Bw", &self.bw),
            ("C_out", &self.c_out),
        ] {
            check_finite(name, field, mat)?;
        }
        for (i, v) in self.h_rhs.iter().enumerate() {
            if !v.is_finite() {
                return Err(PlantError::NonFinite {
                    model: name.into(),
                    field: "h".into(),
                    row: i,
                    col: 0,
                    value: *v,
                });
            }
            if *v <= 0.0 {
                return Err(PlantError::Invalid {
                    model: name.into(),
                    field: format!("h[{i}]"),
                    reason: format!("{v} <= 0: the origin must lie strictly inside H y <= h"),
                });
            }
        }
        if !(self.period.is_finite() && self.period > 0.0) {
            return Err(PlantError::Invalid {
                model: name.into(),
                field: "period".into(),
                reason: format!("{} is not a positive finite number of seconds", self.period),
            });
        }
        if self.output_names.len() != p {
            return Err(PlantError::Dimension {
                model: name.into(),
                field: "output_names".into(),
                expected: format!("{p}"),
                found: format!("{}", self.output_names.len()),
            });
        }
        if self.state_names.len() != n {
            return Err(PlantError::Dimension {
                model: name.into(),
                field: "state_names".into(),
                expected: format!("{n}"),
                found: format!("{}", self.state_names.len()),
            });
        }
        Ok(())
    }

    /// Constrained output y = C x + D u.
    pub fn output(&self, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        &self.c * x + &self.d * u
    }

    /// Per-row constraint excess max(0, H y - h); all zeros when y is admissible.
    pub fn excess(&self, y: &DVector<f64>) -> DVector<f64> {
        (&self.h * y - &self.h_rhs).map(|e| e.max(0.0))
    }

    /// Steady-state gain from a constant input to the tracked output: C_out (I - A)^{-1} B.
    pub fn tracking_gain(&self) -> Option<DMatrix<f64>> {
        let n = self.n();
        let lhs = DMatrix::<f64>::identity(n, n) - &self.a;
        let x = lhs.lu().solve(&self.b)?;
        Some(&self.c_out * x)
    }

    /// The constant input whose equilibrium puts the tracked output at `r` (least squares when
    /// the gain is not square). This is how a reference in output units (e.g. metres) becomes
    /// the input v a Reference Governor works with.
    pub fn reference_to_input(&self, r: &DVector<f64>) -> Option<DVector<f64>> {
        let g = self.tracking_gain()?;
        let pinv = g.pseudo_inverse(1e-12).ok()?;
        Some(pinv * r)
    }

    /// The equilibrium state for a constant input u: x = (I - A)^{-1} B u, if I - A is invertible.
    pub fn equilibrium(&self, u: &DVector<f64>) -> Option<DVector<f64>> {
        let n = self.n();
        let lhs = DMatrix::<f64>::identity(n, n) - &self.a;
        lhs.lu().solve(&(&self.b * u))
    }
}

/// A plant that can be simulated step by step; the controller never sees its true state.
pub trait Plant: Send {
    /// The linear design model the controllers use.
    fn model(&self) -> &LinearModel;
    /// True state, in the coordinates of the design model.
    fn state(&self) -> DVector<f64>;
    /// Sets the true state (and clears any fallen flag).
    fn reset(&mut self, x: &DVector<f64>);
    /// What the sensors report at this step (quantized / noisy for the nonlinear plant).
    fn measure(&mut self) -> DVector<f64>;
    /// The true constrained output at this step when input `u` is applied (from the true state,
    /// never from an estimate).
    fn constrained_output(&self, u: &DVector<f64>) -> DVector<f64>;
    /// Advances one period with input `u` held and additive disturbance `w` (state coordinates).
    fn step(&mut self, u: &DVector<f64>, w: &DVector<f64>);
    /// Whether the plant has fallen (nonlinear Segway past pi/2); a fallen plant stops moving.
    fn fallen(&self) -> bool {
        false
    }
    /// A copy in the current state, for a loop forked at a branch point; `None` when the plant
    /// cannot be copied.
    fn fork(&self) -> Option<Box<dyn Plant>> {
        None
    }
}

/// The linear model simulated exactly.
#[derive(Debug, Clone)]
pub struct LinearPlant {
    model: LinearModel,
    x: DVector<f64>,
}

impl LinearPlant {
    /// A linear plant at state x0.
    pub fn new(model: LinearModel, x0: DVector<f64>) -> Self {
        Self { model, x: x0 }
    }
}

impl Plant for LinearPlant {
    fn fork(&self) -> Option<Box<dyn Plant>> {
        Some(Box::new(self.clone()))
    }

    fn model(&self) -> &LinearModel {
        &self.model
    }
    fn state(&self) -> DVector<f64> {
        self.x.clone()
    }
    fn reset(&mut self, x: &DVector<f64>) {
        self.x = x.clone();
    }
    fn measure(&mut self) -> DVector<f64> {
        self.x.clone()
    }
    fn constrained_output(&self, u: &DVector<f64>) -> DVector<f64> {
        self.model.output(&self.x, u)
    }
    fn step(&mut self, u: &DVector<f64>, w: &DVector<f64>) {
        self.x = &self.model.a * &self.x + &self.model.b * u + w;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> LinearModel {
        LinearModel {
            name: "test-model".into(),
            a: DMatrix::from_row_slice(2, 2, &[1.0, 0.01, 0.0, 1.0]),
            b: DMatrix::from_row_slice(2, 1, &[0.0, 0.01]),
            c: DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
            d: DMatrix::zeros(1, 1),
            h: DMatrix::from_row_slice(2, 1, &[1.0, -1.0]),
            h_rhs: DVector::from_row_slice(&[10.0, 10.0]),
            bw: DMatrix::from_row_slice(2, 1, &[0.05, 0.0]),
            period: 0.01,
            c_out: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            output_names: vec!["velocity".into()],
            state_names: vec!["position".into(), "velocity".into()],
        }
    }

    fn err(m: &LinearModel) -> String {
        m.validate().unwrap_err().to_string()
    }

    #[test]
    fn base_model_is_valid() {
        base().validate().unwrap();
    }

    #[test]
    fn non_finite_entry_names_field_and_entry() {
        let mut m = base();
        m.a[(1, 0)] = f64::NAN;
        let e = err(&m);
        assert!(
            e.contains("test-model") && e.contains("field A") && e.contains("(1, 0)"),
            "{e}"
        );
        assert!(e.contains("NaN"), "{e}");
        let mut m = base();
        m.bw[(0, 0)] = f64::INFINITY;
        let e = err(&m);
        assert!(
            e.contains("field Bw") && e.contains("(0, 0)") && e.contains("inf"),
            "{e}"
        );
        let mut m = base();
        m.h_rhs[1] = f64::NEG_INFINITY;
        let e = err(&m);
        assert!(e.contains("field h") && e.contains("(1, 0)"), "{e}");
    }

    #[test]
    fn wrong_dimension_names_field_and_shapes() {
        let mut m = base();
        m.b = DMatrix::from_row_slice(3, 1, &[0.0, 0.01, 0.0]);
        let e = err(&m);
        assert!(
            e.contains("field B") && e.contains("3x1") && e.contains("expected 2x1"),
            "{e}"
        );
        let mut m = base();
        m.h_rhs = DVector::from_row_slice(&[10.0]);
        let e = err(&m);
        assert!(e.contains("field h") && e.contains("expected 2"), "{e}");
        let mut m = base();
        m.state_names.pop();
        assert!(err(&m).contains("state_names"));
    }

    #[test]
    fn non_positive_h_is_rejected() {
        for v in [0.0, -1.0] {
            let mut m = base();
            m.h_rhs[1] = v;
            let e = err(&m);
            assert!(
                e.contains("h[1]") && e.contains("<= 0") && e.contains("origin"),
                "{e}"
            );
        }
    }

    #[test]
    fn non_positive_period_is_rejected() {
        for t in [0.0, -0.01, f64::NAN] {
            let mut m = base();
            m.period = t;
            let e = err(&m);
            assert!(e.contains("field period") && e.contains("positive"), "{e}");
        }
    }
}
