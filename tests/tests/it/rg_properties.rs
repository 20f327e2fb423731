//! Reference Governor properties beyond safety sweeps: convergence to the closest admissible
//! reference (Prop. 3.3) and the safety invariant under proptest-generated channels.

use std::sync::Arc;

use actuator::{Integrator, ZeroOrderHold};
use governor::MoasOptions;
use governor::rg::{AdditiveUpdate, ReferenceReset, RgDesign, RgOptions};
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;
use plant::builtin::{self, Loop};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safeloop_tests::{ClosedLoop, certificate_holds};
use wire::Downlink;

fn rest(model: &LinearModel) -> Downlink {
    Downlink {
        step: 0,
        x: vec![0.0; model.n()],
        u: vec![0.0; model.m()],
        s: vec![],
    }
}

fn design(name: &str, w_scale: f64) -> Arc<RgDesign> {
    let mut model = builtin::model(name, Loop::PreStabilized, None).unwrap();
    model.bw *= w_scale;
    RgDesign::new(model, &MoasOptions::default()).unwrap()
}

/// x+ = x/2 + u/2, |x| <= 1, no disturbance: the steady state of v is v itself, so a reference
/// r = 2 is not admissible and r* = (1 - ε) = 0.99 (O_ε of eq. 3.13).
fn saturating_scalar() -> LinearModel {
    LinearModel {
        name: "scalar".into(),
        a: DMatrix::from_element(1, 1, 0.5),
        b: DMatrix::from_element(1, 1, 0.5),
        c: DMatrix::from_element(1, 1, 1.0),
        d: DMatrix::zeros(1, 1),
        h: DMatrix::from_column_slice(2, 1, &[1.0, -1.0]),
        h_rhs: DVector::from_vec(vec![1.0, 1.0]),
        bw: DMatrix::zeros(1, 1),
        period: 0.01,
        c_out: DMatrix::from_element(1, 1, 1.0),
        output_names: vec!["x".into()],
        state_names: vec!["x".into()],
    }
}

/// Runs `steps` with i.i.d. arrivals of probability `p` on both links and no disturbance.
fn run_lossy<C: governor::Controller + Clone, A: actuator::SmartActuator + Clone>(
    lp: &mut ClosedLoop<C, A>,
    p: f64,
    steps: usize,
    seed: u64,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let zero = DVector::zeros(lp.model.bw.ncols());
    let mut gamma = true;
    for _ in 0..steps {
        let theta = rng.random_bool(p);
        lp.step(gamma, theta, &zero);
        gamma = rng.random_bool(p);
    }
}

#[test]
fn rr_and_au_reach_an_admissible_reference_over_a_lossy_channel() {
    // Prop. 3.3 with W = {0}: u_t reaches r* = r when r is admissible (any Segway position is).
    let d = design("segway", 0.0);
    let model = Arc::new(d.model.clone());
    let r = model
        .reference_to_input(&DVector::from_element(1, 1.0))
        .unwrap()
        .as_slice()
        .to_vec();
    for seed in 0..4 {
        let mut rr = ClosedLoop::at_rest(
            model.clone(),
            ReferenceReset::new(d.clone(), &rest(&model), RgOptions::default()).unwrap(),
            ZeroOrderHold::new(vec![0.0]).unwrap(),
            r.clone(),
        );
        run_lossy(&mut rr, 0.5, 2500, seed);
        assert!(
            (rr.applied()[0] - r[0]).abs() < 1e-9,
            "rr: u = {} vs r = {}",
            rr.applied()[0],
            r[0]
        );
        let pos = (&model.c_out * &rr.x)[0];
        assert!((pos - 1.0).abs() < 1e-6, "rr position {pos}");
        assert!(rr.worst_excess <= 1e-9);
        let mut au = ClosedLoop::at_rest(
            model.clone(),
            AdditiveUpdate::new(d.clone(), &rest(&model), RgOptions::default()).unwrap(),
            Integrator::new(vec![0.0]).unwrap(),
            r.clone(),
        );
        run_lossy(&mut au, 0.5, 2500, seed);
        assert!(
            (au.applied()[0] - r[0]).abs() < 1e-9,
            "au: u = {} vs r = {}",
            au.applied()[0],
            r[0]
        );
        assert!(au.worst_excess <= 1e-9);
    }
}

#[test]
fn rr_reaches_the_closest_admissible_reference_when_r_is_not_admissible() {
    let d = RgDesign::new(saturating_scalar(), &MoasOptions::default()).unwrap();
    let model = Arc::new(d.model.clone());
    for seed in 0..4 {
        let mut rr = ClosedLoop::at_rest(
            model.clone(),
            ReferenceReset::new(d.clone(), &rest(&model), RgOptions::default()).unwrap(),
            ZeroOrderHold::new(vec![0.0]).unwrap(),
            vec![2.0],
        );
        run_lossy(&mut rr, 0.4, 600, seed);
        assert!(
            (rr.applied()[0] - 0.99).abs() < 1e-9,
            "u = {}",
            rr.applied()[0]
        );
        assert!(rr.worst_excess <= 1e-9, "excess {}", rr.worst_excess);
        let mut rr = ClosedLoop::at_rest(
            model.clone(),
            ReferenceReset::new(d.clone(), &rest(&model), RgOptions::default()).unwrap(),
            ZeroOrderHold::new(vec![0.0]).unwrap(),
            vec![-2.0],
        );
        run_lossy(&mut rr, 0.4, 600, seed);
        assert!(
            (rr.applied()[0] + 0.99).abs() < 1e-9,
            "u = {}",
            rr.applied()[0]
        );
    }
}

/// Generated channel: per step (gamma of the previous step, theta), and a disturbance sign seed.
fn channel(len: usize) -> impl Strategy<Value = Vec<(bool, bool)>> {
    // Bias towards losses so that blackouts of tens of steps occur.
    proptest::collection::vec(
        (
            proptest::bool::weighted(0.35),
            proptest::bool::weighted(0.5),
        ),
        len,
    )
}

fn invariant_holds(
    name: &str,
    d: &Arc<RgDesign>,
    reference: f64,
    pattern: &[(bool, bool)],
    seed: u64,
    au: bool,
) -> Result<(), TestCaseError> {
    let model = Arc::new(d.model.clone());
    let r = model
        .reference_to_input(&DVector::from_element(1, reference))
        .unwrap()
        .as_slice()
        .to_vec();
    let opts = RgOptions {
        max_blackout: 200,
        ..Default::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dw = model.bw.ncols();
    macro_rules! drive {
        ($lp:expr) => {{
            let mut lp = $lp;
            for (k, &(gamma, theta)) in pattern.iter().enumerate() {
                let gamma = gamma || k == 0;
                if gamma {
                    // Whenever a report reaches the controller, Prop. 3.1's certificate holds.
                    prop_assert!(
                        certificate_holds(d, &lp.last),
                        "{name}: certificate fails at step {}",
                        lp.t
                    );
                }
                let w = DVector::from_fn(dw, |_, _| if rng.random_bool(0.5) { 1.0 } else { -1.0 });
                lp.step(gamma, theta, &w);
            }
            prop_assert!(
                lp.worst_excess <= 1e-9,
                "{name}: violation {}",
                lp.worst_excess
            );
        }};
    }
    if au {
        drive!(ClosedLoop::at_rest(
            model.clone(),
            AdditiveUpdate::new(d.clone(), &rest(&model), opts).unwrap(),
            Integrator::new(vec![0.0]).unwrap(),
            r
        ));
    } else {
        drive!(ClosedLoop::at_rest(
            model.clone(),
            ReferenceReset::new(d.clone(), &rest(&model), opts).unwrap(),
            ZeroOrderHold::new(vec![0.0]).unwrap(),
            r
        ));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    #[test]
    fn double_integrator_invariant(pattern in channel(300), reference in -60.0f64..60.0, seed in any::<u64>(), au in any::<bool>()) {
        static D: std::sync::OnceLock<Arc<RgDesign>> = std::sync::OnceLock::new();
        let d = D.get_or_init(|| design("double-integrator", 1.0));
        invariant_holds("double-integrator", d, reference, &pattern, seed, au)?;
    }

    #[test]
    fn segway_invariant(pattern in channel(250), reference in -6.0f64..6.0, seed in any::<u64>(), au in any::<bool>()) {
        static D: std::sync::OnceLock<Arc<RgDesign>> = std::sync::OnceLock::new();
        let d = D.get_or_init(|| design("segway", 1.0));
        invariant_holds("segway", d, reference, &pattern, seed, au)?;
    }
}
