//! Parallel updates by graph colouring (thesis 5.7, last paragraph; after ref. 134 of the thesis).
//!
//! # The interaction graph
//!
//! Actuator i *touches* constrained output o when `D[o, u_i] != 0` or `C[o, s] != 0` for a
//! state s in reach(i), the states i can move through B and the powers of A
//! ([`crate::MultiSystem::reach`]). Actuators i and j are adjacent when reach(i) and reach(j)
//! meet (shared dynamics) or a row of H involves an output touched by i and one touched by j
//! (a shared constraint). A colouring gives adjacent actuators different colours; the
//! scheduler then updates one whole colour class per step.
//!
//! # Why the guarantees of Prop. 5.1-5.2 survive
//!
//! Every row of Õ∞ reads `H_l C̄ Ā^k (x, u) <= b`. Its coefficient on a state s is non-zero only
//! if s reaches (through A^k) a state C reads into an output of row l, and reach(i) is closed
//! under A, so a row that has a non-zero coefficient on reach(i) or on u_i involves an output
//! touched by i. Hence a row involves at most one actuator of a colour class K (two would be
//! adjacent).
//!
//! The controller evaluates each row at its worst case over the hypotheses Λ. By (5.27)-(5.28)
//! the candidate state and input are sums of one term per actuator, each depending on λ_j
//! only, so that worst case is the sum of per-actuator maxima (no enumeration of 2^N_A cases).
//! Updating the members of K one after the other, each new v_i becomes a pending hypothesis of
//! the next ones ([`crate::controller`]). Take any row r:
//!
//! * if r involves no member of K, it is unchanged and holds by the induction of Prop. 5.1;
//! * if r involves i in K, it involves no other member, so v_i's admissible set does not depend
//!   on the order nor on the others' new values, and r holds for λ_i = 1 (by construction of
//!   v_i, for every λ of the other actuators) and for λ_i = 0 (the previous input, again by the
//!   induction).
//!
//! So every row holds for all 2^|K| arrival outcomes of the class and for every Λ of the
//! pending actuators: the joint input applied is admissible (safety, Prop. 5.2), and
//! v_i = u_i(t-1) stays feasible for each member (recursive feasibility, Prop. 5.1). The
//! sequential bookkeeping is safe for any selected set, colouring or not (it only loses
//! optimality when two selected actuators share a row, the earlier taking the slack first);
//! the colouring is what makes the parallel update as good as the one-at-a-time one.
//! Convergence (Prop. 5.3) carries over with colour classes in place of actuators: the round
//! robin over classes selects every actuator infinitely often, which is all the proof uses.
//! `tests/it/colouring.rs` checks the safety part exhaustively over short blackouts.

use crate::MultiSystem;

/// The interaction graph of the actuators and a colouring of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Colouring {
    /// `adjacency[i][j]`: actuators i and j share dynamics or a constraint row.
    pub adjacency: Vec<Vec<bool>>,
    /// Colour of each actuator, 0-based.
    pub colour: Vec<usize>,
    /// The colour classes, each sorted by actuator index.
    pub classes: Vec<Vec<usize>>,
}

/// `touches[i][o]`: actuator i can move constrained output o.
pub fn touches(sys: &MultiSystem) -> Vec<Vec<bool>> {
    let model = &sys.model;
    (0..sys.n_actuators())
        .map(|i| {
            (0..model.p())
                .map(|o| {
                    sys.actuators[i].clone().any(|j| model.d[(o, j)] != 0.0)
                        || (0..model.n()).any(|s| sys.reach[i][s] && model.c[(o, s)] != 0.0)
                })
                .collect()
        })
        .collect()
}

/// The interaction graph of `sys` (see the module doc).
pub fn interaction_graph(sys: &MultiSystem) -> Vec<Vec<bool>> {
    let na = sys.n_actuators();
    let t = touches(sys);
    let model = &sys.model;
    let row_actuators: Vec<Vec<bool>> = (0..model.q())
        .map(|l| {
            (0..na)
                .map(|i| (0..model.p()).any(|o| model.h[(l, o)] != 0.0 && t[i][o]))
                .collect()
        })
        .collect();
    let mut adj = vec![vec![false; na]; na];
    for i in 0..na {
        for j in 0..na {
            if i == j {
                continue;
            }
            let dynamics = (0..model.n()).any(|s| sys.reach[i][s] && sys.reach[j][s]);
            let constraint = row_actuators.iter().any(|r| r[i] && r[j]);
            adj[i][j] = dynamics || constraint;
        }
    }
    adj
}

impl Colouring {
    /// Greedy colouring in order of decreasing degree (Welsh-Powell): at most max degree + 1
    /// colours; a line of agents gets 2.
    pub fn greedy(adjacency: Vec<Vec<bool>>) -> Self {
        let n = adjacency.len();
        let degree = |i: usize| adjacency[i].iter().filter(|a| **a).count();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|i| (std::cmp::Reverse(degree(*i)), *i));
        let mut colour = vec![usize::MAX; n];
        for &i in &order {
            let mut c = 0;
            while (0..n).any(|j| adjacency[i][j] && colour[j] == c) {
                c += 1;
            }
            colour[i] = c;
        }
        let k = colour.iter().copied().max().map_or(0, |c| c + 1);
        let classes = (0..k)
            .map(|c| (0..n).filter(|i| colour[*i] == c).collect())
            .collect();
        Self {
            adjacency,
            colour,
            classes,
        }
    }

    /// One colour per actuator: the one-at-a-time scheduling of the thesis.
    pub fn singletons(n: usize) -> Self {
        let mut adjacency = vec![vec![true; n]; n];
        for (i, row) in adjacency.iter_mut().enumerate() {
            row[i] = false;
        }
        Self::greedy(adjacency)
    }

    /// Whether no two adjacent actuators share a colour.
    pub fn is_proper(&self) -> bool {
        let n = self.colour.len();
        (0..n).all(|i| (0..n).all(|j| !self.adjacency[i][j] || self.colour[i] != self.colour[j]))
    }
}
