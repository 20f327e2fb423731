//! The offline part of the multi-agent RG: Õ∞ of the joint system (governor's MOAS, through
//! its public API), the interaction graph and its colouring, and the viability report of ∂U.

use governor::{Moas, MoasOptions, MoasSet};
use nalgebra::{DMatrix, DVector};

use crate::colouring::{Colouring, interaction_graph};
use crate::viability::{Viability, check_viability};
use crate::{MultiError, MultiSystem};

/// Options of the design.
#[derive(Debug, Clone)]
pub struct DesignOptions {
    /// Steady-state margin ε of O_ε (eq. 5.31).
    pub epsilon: f64,
    /// Include the disturbance set W (ch. 3's packet-loss MOAS; needs decoupled dynamics).
    pub disturbances: bool,
    /// Sensor blackouts for which Õ∞(i) is computed exactly (longer ones use S ⊆ Õ∞(i)).
    pub exact_blackouts: usize,
}

impl Default for DesignOptions {
    fn default() -> Self {
        Self {
            epsilon: 0.01,
            disturbances: false,
            exact_blackouts: 20,
        }
    }
}

/// Everything the controllers of one multi-agent plant share.
#[derive(Debug)]
pub struct MultiDesign {
    /// The plant.
    pub system: MultiSystem,
    /// Õ∞(i) of the joint system (nominal: only i = 0 is used).
    pub moas: Moas,
    /// The interaction graph and its greedy colouring.
    pub colouring: Colouring,
    /// Whether ∂U is viable (Assumption 5.1.2), i.e. whether convergence is guaranteed.
    pub viability: Viability,
    /// Whether W is part of the design.
    pub disturbances: bool,
    /// The options used.
    pub options: DesignOptions,
    /// Per actuator, the smallest range of states holding reach(i) (where δx_i can be non-zero).
    pub support: Vec<std::ops::Range<usize>>,
}

impl MultiDesign {
    /// Builds the design. Errors: W with coupled dynamics, a MOAS that cannot be built.
    pub fn new(system: MultiSystem, options: DesignOptions) -> Result<Self, MultiError> {
        if options.disturbances && !system.decoupled() {
            return Err(MultiError::Invalid(format!(
                "{}: disturbances need decoupled dynamics (thesis 5.7): a measurement of one \
                 block cannot reset the estimate of the others otherwise",
                system.name
            )));
        }
        let mut model = system.model.clone();
        if !options.disturbances {
            model.bw = DMatrix::zeros(model.n(), 0);
        }
        let moas = Moas::build(
            &model,
            &MoasOptions {
                epsilon: options.epsilon,
                exact_blackouts: if options.disturbances {
                    options.exact_blackouts
                } else {
                    0
                },
                ..MoasOptions::default()
            },
        )?;
        let colouring = Colouring::greedy(interaction_graph(&system));
        let viability = check_viability(&system, options.epsilon)?;
        let support = system
            .reach
            .iter()
            .map(|r| {
                let first = r.iter().position(|b| *b).unwrap_or(0);
                let last = r.iter().rposition(|b| *b).map_or(first, |l| l + 1);
                first..last.max(first)
            })
            .collect();
        Ok(Self {
            support,
            system,
            moas,
            colouring,
            viability,
            disturbances: options.disturbances,
            options,
        })
    }

    /// The set used when the oldest sensor information is `age` steps old (Õ∞(age) with W,
    /// Õ∞(0) in the nominal case).
    pub fn set(&self, age: usize) -> &MoasSet {
        if self.disturbances {
            self.moas.set(age)
        } else {
            self.moas.set(0)
        }
    }

    /// Whether (x, u) lies in the set for `age` up to `tol`.
    pub fn admissible(&self, age: usize, x: &DVector<f64>, u: &DVector<f64>, tol: f64) -> bool {
        let set = self.set(age);
        let lhs = &set.g_x * x + &set.g_u * u;
        lhs.iter()
            .zip(set.poly.b.iter())
            .all(|(l, b)| *l <= *b + tol)
    }
}
