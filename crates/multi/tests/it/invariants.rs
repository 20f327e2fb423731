//! Proptest invariants on a hand-written loop (independent of `closed_loop`): after every
//! controller step every pair (x̂(t, Λ), û(t, Λ)), enumerated explicitly over all Λ, lies in
//! Õ∞; the true (x(t), u(t)) is one of them (the estimator is exact in the nominal case); the
//! true y(t) satisfies every row.

use std::sync::Arc;

use multi::controller::Feedback;
use multi::scheduler::{RoundRobin, Scheduler};
use multi::{MultiDesign, MultiRg};
use nalgebra::DVector;
use proptest::prelude::*;

use crate::common;

/// Runs `steps` steps with link bits from `pattern` (bit k of word t: θ of agents, then γ,
/// then ν) and checks the invariants.
fn check(design: &Arc<MultiDesign>, colouring: bool, pattern: &[u32]) -> Result<(), TestCaseError> {
    let sys = &design.system;
    let model = &sys.model;
    let (n, m, na) = (model.n(), model.m(), sys.n_actuators());
    let sched: Box<dyn Scheduler> = if colouring {
        Box::new(RoundRobin::coloured(&design.colouring))
    } else {
        Box::new(RoundRobin::single(na))
    };
    let mut ctrl = MultiRg::new(design.clone(), sched, DVector::zeros(n), DVector::zeros(m));
    let r = sys.reference_to_input(&[1.0]).unwrap();
    let (mut x, mut u) = (DVector::<f64>::zeros(n), DVector::<f64>::zeros(m));
    let mut acks: Vec<Option<Vec<f64>>> = vec![None; na];
    let mut meas: Vec<Option<Vec<f64>>> = vec![None; na];
    for (t, word) in pattern.iter().enumerate() {
        let t = t as u64 + 1;
        let bit = |k: usize| word >> k & 1 == 1;
        let a: Vec<Option<&[f64]>> = acks.iter().map(|v| v.as_deref()).collect();
        let s: Vec<Option<&[f64]>> = meas.iter().map(|v| v.as_deref()).collect();
        let cmds = ctrl.step(
            t,
            &Feedback {
                acks: &a,
                measurements: &s,
            },
            &r,
        );
        let hyps = ctrl.hypotheses();
        for (xh, uh) in &hyps {
            prop_assert!(
                design.admissible(0, xh, uh, 1e-7),
                "t = {t}: a hypothesis left Õ∞"
            );
        }
        for (i, c) in cmds.iter().enumerate() {
            if let (Some(v), true) = (c, bit(i)) {
                u.rows_mut(sys.actuators[i].start, 1).copy_from(v);
            }
        }
        let gap = hyps
            .iter()
            .map(|(xh, uh)| (xh - &x).amax() + (uh - &u).amax())
            .fold(f64::INFINITY, f64::min);
        prop_assert!(
            gap < 1e-6,
            "t = {t}: the true state is no hypothesis (gap {gap})"
        );
        let y = &model.c * &x + &model.d * &u;
        let excess = (&model.h * &y - &model.h_rhs).max();
        prop_assert!(excess <= 1e-7, "t = {t}: constraint excess {excess}");
        for j in 0..na {
            let rows = sys.sensors[j].clone();
            meas[j] = bit(na + j).then(|| x.rows(rows.start, rows.len()).iter().copied().collect());
            acks[j] = bit(2 * na + j).then(|| vec![u[j]]);
        }
        x = &model.a * &x + &model.b * &u;
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    #[test]
    fn pair_every_lambda_admissible(pattern in proptest::collection::vec(any::<u32>(), 250)) {
        check(&common::pair(), false, &pattern)?;
    }

    #[test]
    fn line3_coloured_every_lambda_admissible(pattern in proptest::collection::vec(any::<u32>(), 200)) {
        check(&common::line3(), true, &pattern)?;
    }
}
