//! The actuator scheduler (thesis 5.3, eqs. 5.10-5.16): which actuators get a new input this
//! step. Only eligible ones (β_i = 1: the applied input u_i(t-1) is known) may be chosen.
//!
//! The thesis writes the modified round robin as `argmin Σ c_i α_i` with c_i the steps since
//! actuator i was last selected; taken literally the minimum is α = 0, so what is meant (and
//! what Assumption 5.1.1 needs) is the eligible actuator that has waited longest, which is
//! what [`RoundRobin`] picks (ties to the lowest index).

use crate::colouring::Colouring;

/// What a scheduler may look at.
#[derive(Debug, Clone, Copy)]
pub struct SchedContext<'a> {
    /// The step being computed.
    pub t: u64,
    /// β_i(t) per actuator.
    pub eligible: &'a [bool],
    /// ||r_i - u_i(t-1)|| per actuator under the known inputs (for state-dependent costs).
    pub distance_to_reference: &'a [f64],
}

/// Chooses the actuators updated at a step (α(t) of eq. 5.14).
pub trait Scheduler: Send {
    /// Short name for reports.
    fn name(&self) -> &'static str;
    /// The actuators selected at this step; every one must be eligible.
    fn select(&mut self, ctx: &SchedContext<'_>) -> Vec<usize>;
    /// A copy in the current state (exhaustive tests fork the loop).
    fn boxed_clone(&self) -> Box<dyn Scheduler>;
}

/// The modified round robin of 5.3 over groups of actuators: the group with an eligible member
/// that waited longest is selected, and its eligible members are updated. Singleton groups
/// give the thesis' scheduler; the colour classes of [`Colouring`] give parallel updates.
#[derive(Debug, Clone)]
pub struct RoundRobin {
    groups: Vec<Vec<usize>>,
    last: Vec<u64>,
    name: &'static str,
}

impl RoundRobin {
    /// One actuator per step (thesis 5.3).
    pub fn single(n_actuators: usize) -> Self {
        Self {
            groups: (0..n_actuators).map(|i| vec![i]).collect(),
            last: vec![0; n_actuators],
            name: "round-robin",
        }
    }

    /// One colour class per step (5.7's last paragraph).
    pub fn coloured(colouring: &Colouring) -> Self {
        Self {
            groups: colouring.classes.clone(),
            last: vec![0; colouring.classes.len()],
            name: "coloured-round-robin",
        }
    }

    /// Every eligible actuator every step (the centralized baseline on an ideal channel).
    pub fn all(n_actuators: usize) -> Self {
        Self {
            groups: vec![(0..n_actuators).collect()],
            last: vec![0],
            name: "all",
        }
    }
}

impl Scheduler for RoundRobin {
    fn name(&self) -> &'static str {
        self.name
    }

    fn select(&mut self, ctx: &SchedContext<'_>) -> Vec<usize> {
        let mut best: Option<(u64, usize)> = None;
        for (g, members) in self.groups.iter().enumerate() {
            if !members.iter().any(|i| ctx.eligible[*i]) {
                continue;
            }
            let waited = ctx.t.saturating_sub(self.last[g]);
            if best.is_none_or(|(w, _)| waited > w) {
                best = Some((waited, g));
            }
        }
        let Some((_, g)) = best else {
            return Vec::new();
        };
        self.last[g] = ctx.t;
        self.groups[g]
            .iter()
            .copied()
            .filter(|i| ctx.eligible[*i])
            .collect()
    }

    fn boxed_clone(&self) -> Box<dyn Scheduler> {
        Box::new(self.clone())
    }
}

/// A state-dependent variant the thesis suggests (end of 5.6): the eligible actuator farthest
/// from its reference, excluding for one turn an actuator whose last update was a null move
/// (v = u), so actuators with an admissible improvement are not starved.
#[derive(Debug, Clone)]
pub struct FarthestFirst {
    null_move: Vec<bool>,
}

impl FarthestFirst {
    /// For `n_actuators` actuators.
    pub fn new(n_actuators: usize) -> Self {
        Self {
            null_move: vec![false; n_actuators],
        }
    }

    /// Records whether the last update of actuator `i` left its input unchanged.
    pub fn record_null_move(&mut self, i: usize, null: bool) {
        if let Some(f) = self.null_move.get_mut(i) {
            *f = null;
        }
    }
}

impl Scheduler for FarthestFirst {
    fn name(&self) -> &'static str {
        "farthest-first"
    }

    fn select(&mut self, ctx: &SchedContext<'_>) -> Vec<usize> {
        let pick = |skip_null: bool| {
            (0..ctx.eligible.len())
                .filter(|i| ctx.eligible[*i] && !(skip_null && self.null_move[*i]))
                .max_by(|a, b| {
                    ctx.distance_to_reference[*a].total_cmp(&ctx.distance_to_reference[*b])
                })
        };
        let chosen = pick(true).or_else(|| pick(false));
        if let Some(i) = chosen {
            self.null_move[i] = false;
        }
        chosen.into_iter().collect()
    }

    fn boxed_clone(&self) -> Box<dyn Scheduler> {
        Box::new(self.clone())
    }
}
