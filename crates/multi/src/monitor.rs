//! The per-agent admissibility monitor (beyond the thesis): what agent i's smart actuator
//! checks before it applies a command or its initial input, from its own measured block x_i.
//!
//! # Which set: the agent's own block, not the joint set
//!
//! M_i is the admissible set of block i alone under a held input, for the constraints that
//! involve only block i (its tilt and its voltage for the Segways), with the joint design's
//! margin ε:
//!
//! ```text
//! M_i = {(x_i, v) : H_i (C_i x_i + D_i v) <= h_i} ∩ {(x_i, v) : (A_i x_i + B_i v, v) ∈ O_ε^i}
//! ```
//!
//! O_ε^i being the MOAS of block i's own model (`Moas::build` of the block, nominal), so M_i
//! has the rows of the single-loop RG monitor (`governor::monitor::rg_set`) for that block.
//!
//! # What an input it accepts keeps, for every Λ
//!
//! 1. *Agent i's own constraints, whatever the others and the controller do.* The dynamics are
//!    decoupled (checked: [`agent_set`] refuses others), so block i's outputs under a held v
//!    depend on (x_i, v) only. (x_i, v) ∈ M_i means step 0 meets them and the successor lies in
//!    O_ε^i, which is invariant under holding v and inside them: every later step meets them.
//!    A zero-order hold keeps v until it accepts another command, which is checked the same way
//!    at that step, so by induction agent i's outputs stay in their limits on every path of the
//!    arrivals and for every combination Λ of the others' pending commands, none of which enters
//!    these rows.
//! 2. *It never refuses a command of a correct controller, so the coupled constraints keep the
//!    guarantee of Prop. 5.2.* The RG sends v_i only when (x̂(t, Λ), û(t, Λ)) ∈ Õ∞ for every Λ,
//!    and the true (x(t), u(t)) is one of those hypotheses. Õ∞ is the set of joint pairs whose
//!    every predicted output, the distances included, meets its limits under held inputs, with
//!    the steady state ε inside; block i's rows are among them and depend on block i only, so
//!    the block-i part of every point of Õ∞ lies in O_ε^i: proj_i(Õ∞) ⊆ O_ε^i ⊆ M_i. The
//!    monitor therefore accepts every v_i the RG sends and every held input, and the distance
//!    stays in its band for every Λ exactly as Prop. 5.2 proves without a monitor.
//! 3. *The distance cannot be checked at one agent.* No static set of (x_i, v) pairs per agent
//!    admits the task and bounds a coupled row by itself: both agents must accept rest at 0 m
//!    and rest at 1 m, so a product M_1 × M_2 that implies the distance would also hold agent 1
//!    at rest at 0 m with agent 2 at rest at 1 m, 1 m off the rest distance whose band is
//!    ±0.1 m. A coupled row is proved by the controller, which holds both blocks' hypotheses;
//!    the per-agent monitor removes the dependence on the controller for everything a block
//!    decides alone.
//!
//! # The initial input at a start or restart
//!
//! An actuator that starts with a u0 outside M_i at its measured state refuses to start (exit 2,
//! naming `loop.u0`) instead of searching another admissible input: any input other than the one
//! the plant already holds is a hypothesis the controller never made, so an adjusted input could
//! break a coupled row even though it is locally admissible, while an actuator that does not
//! start leaves its plant on the input it held, which is hypothesis λ_i = 0 of every command the
//! controller sent to the other agents. The multi-agent setup writes this rule into every
//! agent's actuator configuration. What the check does not cover: a u0 inside M_i that differs
//! from the input the plant held is applied; the controller detects the restart's hypotheses
//! leaving Õ∞ (`restarts_inadmissible`) but cannot undo it, so a coupled row then rests on the
//! operator's u0 being the held input (the plant's HELLO answer carrying its held input would
//! close this).

use actuator::monitor::MonitorSet;
use governor::{Moas, MoasOptions};
use nalgebra::DMatrix;
use plant::LinearModel;

use crate::{MultiError, MultiSystem};

/// Slack of the per-agent monitor's normalized rows: the rounding of the controller's interval
/// and prediction, as for the single-loop RG monitor.
pub const AGENT_TOLERANCE: f64 = 1e-9;

/// Block `i` of `sys` as a model of its own: its dynamics, the outputs that involve only its
/// states and inputs, and the constraint rows on those outputs only.
pub fn block_model(sys: &MultiSystem, i: usize) -> Result<LinearModel, MultiError> {
    let (Some(rows), Some(cols)) = (sys.sensors.get(i), sys.actuators.get(i)) else {
        return Err(MultiError::Invalid(format!(
            "{}: no block {i} (it has {})",
            sys.name,
            sys.n_actuators()
        )));
    };
    if !sys.decoupled() {
        return Err(MultiError::Invalid(format!(
            "{}: a per-agent monitor needs decoupled dynamics (one block's outputs must not \
             depend on the others' states)",
            sys.name
        )));
    }
    let m = &sys.model;
    let own_state = |s: usize| rows.contains(&s);
    let own_input = |j: usize| cols.contains(&j);
    let outputs: Vec<usize> = (0..m.c.nrows())
        .filter(|p| {
            (0..m.c.ncols()).all(|s| own_state(s) || m.c[(*p, s)] == 0.0)
                && (0..m.d.ncols()).all(|j| own_input(j) || m.d[(*p, j)] == 0.0)
        })
        .collect();
    let constraints: Vec<usize> = (0..m.h.nrows())
        .filter(|q| {
            (0..m.h.ncols()).all(|p| outputs.contains(&p) || m.h[(*q, p)] == 0.0)
                && outputs.iter().any(|p| m.h[(*q, *p)] != 0.0)
        })
        .collect();
    let sub = |mat: &DMatrix<f64>, r: &[usize], c: &[usize]| {
        DMatrix::from_fn(r.len(), c.len(), |a, b| mat[(r[a], c[b])])
    };
    let states: Vec<usize> = rows.clone().collect();
    let inputs: Vec<usize> = cols.clone().collect();
    let tracked: Vec<usize> = (0..m.c_out.nrows())
        .filter(|k| (0..m.c_out.ncols()).all(|s| own_state(s) || m.c_out[(*k, s)] == 0.0))
        .collect();
    let model = LinearModel {
        name: format!("{} block {i}", sys.name),
        a: sub(&m.a, &states, &states),
        b: sub(&m.b, &states, &inputs),
        c: sub(&m.c, &outputs, &states),
        d: sub(&m.d, &outputs, &inputs),
        h: sub(&m.h, &constraints, &outputs),
        h_rhs: nalgebra::DVector::from_iterator(
            constraints.len(),
            constraints.iter().map(|q| m.h_rhs[*q]),
        ),
        bw: DMatrix::zeros(states.len(), 0),
        period: m.period,
        c_out: sub(&m.c_out, &tracked, &states),
        output_names: outputs
            .iter()
            .map(|p| m.output_names.get(*p).cloned().unwrap_or_default())
            .collect(),
        state_names: states
            .iter()
            .map(|s| m.state_names.get(*s).cloned().unwrap_or_default())
            .collect(),
    };
    model.validate().map_err(MultiError::Plant)?;
    Ok(model)
}

/// M_i of the module doc for agent `i` (block `i`) with margin `epsilon`: step-0 rows
/// [H_i C_i, H_i D_i] and the rows of O_ε^i shifted one step.
pub fn agent_set(sys: &MultiSystem, i: usize, epsilon: f64) -> Result<MonitorSet, MultiError> {
    let model = block_model(sys, i)?;
    let moas = Moas::build(
        &model,
        &MoasOptions {
            epsilon,
            exact_blackouts: 0,
            ..MoasOptions::default()
        },
    )?;
    Ok(governor::monitor::held_input_set(
        &model,
        moas.set(0),
        AGENT_TOLERANCE,
    ))
}
