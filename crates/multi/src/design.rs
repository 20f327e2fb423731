//! The offline part of the multi-agent RG: Õ∞ of the joint system (governor's MOAS, through
//! its public API), the interaction graph and its colouring, and the viability report of ∂U.

use governor::{Moas, MoasOptions, MoasSet};
use nalgebra::{DMatrix, DVector};

use crate::colouring::{Colouring, interaction_graph};
use crate::viability::{InnerApproximation, Viability, check_viability, inner_approximation};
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
    /// When ∂U is not viable: how deep the cuts of the inner approximation U' go, as a
    /// fraction of the way from each cut face to the origin
    /// (`viability::inner_approximation`); 0 = no U'.
    pub cut_depth: f64,
}

impl Default for DesignOptions {
    fn default() -> Self {
        Self {
            epsilon: 0.01,
            disturbances: false,
            exact_blackouts: 20,
            cut_depth: 0.2,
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
    /// Whether the boundary of the steady-state set in use is viable (Assumption 5.1.2), i.e.
    /// whether convergence is guaranteed: of U, or of U' when cuts were made.
    pub viability: Viability,
    /// The inner approximation U', when ∂U was not viable and `cut_depth` > 0.
    pub inner: Option<InnerApproximation>,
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
        let mut moas = Moas::build(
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
        let mut viability = check_viability(&system, options.epsilon)?;
        let mut inner = None;
        if matches!(viability, Viability::NotViable { .. }) && options.cut_depth > 0.0 {
            let approx = inner_approximation(&system, options.epsilon, options.cut_depth)?;
            add_cuts(&mut moas, &approx.cuts);
            viability = approx.viability.clone();
            inner = Some(approx);
        }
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
            inner,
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

/// Appends the rows [0, c] z <= d of the cuts of U' to every set of the family: rows on the
/// held input alone, so each set stays positively invariant under a held input.
fn add_cuts(moas: &mut Moas, cuts: &[(Vec<f64>, f64)]) {
    let n = moas.n;
    for set in moas.sets.iter_mut().chain(std::iter::once(&mut moas.tail)) {
        for (c, d) in cuts {
            let k = set.poly.a.nrows();
            let mut row = DVector::zeros(set.poly.a.ncols());
            for (j, v) in c.iter().enumerate() {
                row[n + j] = *v;
            }
            set.poly.a = set.poly.a.clone().insert_row(k, 0.0);
            set.poly.a.set_row(k, &row.transpose());
            set.poly.b = set.poly.b.clone().insert_row(k, *d);
            set.g_x = set.g_x.clone().insert_row(k, 0.0);
            let gu = DVector::from_column_slice(c);
            set.g_u = set.g_u.clone().insert_row(k, 0.0);
            set.g_u.set_row(k, &gu.transpose());
            set.origin.push(governor::moas::RowOrigin::Epsilon);
        }
    }
}
