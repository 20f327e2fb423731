//! The one definition of a constraint violation, used by the plant process (the daemon's true
//! state) and by the simulator's summary, so the two can never count differently.
//!
//! Row i of H y <= h is violated at a step when its excess (H y - h)_i passes a tolerance
//! scaled by max(1, |h_i|): a governor riding exactly on a limit is not charged with float
//! round-off. An output that is not a finite number (the plant blew up, a NaN input got
//! through) counts as a violation of every row, with infinite excess: a NaN compares false with
//! everything, so without this rule it would count as inside.

use nalgebra::DVector;

use crate::model::LinearModel;

/// The relative tolerance of a violation: excess > `VIOLATION_TOLERANCE * max(1, |h_i|)`.
pub const VIOLATION_TOLERANCE: f64 = 1e-9;

/// The rows of H y <= h with their tolerances, checked one output at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct ViolationRule {
    tolerance: Vec<f64>,
}

/// What one output did to the constraints.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    /// max(0, H y - h) per row; +inf for every row when y is not finite.
    pub excess: DVector<f64>,
    /// Whether some row is violated beyond its tolerance.
    pub violated: bool,
    /// max over the rows of H y - h, signed (negative inside); +inf when y is not finite;
    /// `f64::MIN` for a model without rows.
    pub max_signed: f64,
}

impl ViolationRule {
    /// The rule for `model`'s constraint rows.
    pub fn new(model: &LinearModel) -> Self {
        Self::from_rhs(model.h_rhs.as_slice())
    }

    /// The rule for rows with right-hand sides `h_rhs`.
    pub fn from_rhs(h_rhs: &[f64]) -> Self {
        ViolationRule {
            tolerance: h_rhs
                .iter()
                .map(|h| VIOLATION_TOLERANCE * h.abs().max(1.0))
                .collect(),
        }
    }

    /// Whether row `row` with excess `excess` (as in [`Check::excess`]) counts as violated.
    pub fn row_violated(&self, row: usize, excess: f64) -> bool {
        // A NaN excess, should one reach here, counts as violated.
        excess.is_nan() || excess > self.tolerance[row]
    }

    /// Checks output `y` against `model`'s rows.
    pub fn check(&self, model: &LinearModel, y: &DVector<f64>) -> Check {
        let q = model.q();
        if !y.iter().all(|v| v.is_finite()) {
            return Check {
                excess: DVector::from_element(q, f64::INFINITY),
                violated: q > 0 || !y.is_empty(),
                max_signed: f64::INFINITY,
            };
        }
        let signed = &model.h * y - &model.h_rhs;
        let max_signed = if q == 0 { f64::MIN } else { signed.max() };
        let excess = signed.map(|e| e.max(0.0));
        let violated = excess
            .iter()
            .enumerate()
            .any(|(i, e)| self.row_violated(i, *e));
        Check {
            excess,
            violated,
            max_signed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin;

    #[test]
    fn tolerance_scales_with_the_limit_and_non_finite_outputs_violate() {
        let model = builtin::model("segway", crate::Loop::PreStabilized, None).unwrap();
        let rule = ViolationRule::new(&model);
        // Rows: tilt <= 0.1, -tilt <= 0.1, V <= 11, -V <= 11; tolerances 1e-9 and 1.1e-8.
        let at = |tilt: f64, v: f64| rule.check(&model, &DVector::from_vec(vec![tilt, v]));
        assert!(!at(0.1 + 0.5e-9, 0.0).violated);
        assert!(at(0.1 + 2e-9, 0.0).violated);
        assert!(!at(0.0, 11.0 + 1e-8).violated);
        assert!(at(0.0, 11.0 + 2e-8).violated);
        let inside = at(0.05, -3.0);
        assert!(!inside.violated);
        assert!((inside.max_signed - (-0.05)).abs() < 1e-15);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let c = at(bad, 0.0);
            assert!(c.violated, "{bad}");
            assert_eq!(c.max_signed, f64::INFINITY);
            assert!(c.excess.iter().all(|e| *e == f64::INFINITY));
        }
        assert!(rule.row_violated(0, f64::NAN));
    }
}
