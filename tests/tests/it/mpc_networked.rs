//! The Networked MPC baseline [59] against MPC for Tracking (thesis 3.8, 4.7) on the linear
//! open-loop Segway: within τ uplink losses the baseline applies exactly the committed inputs;
//! past τ (a blackout the scheme was not designed for) it violates the tilt limit, while MPC
//! for Tracking under the same pattern stays inside.

use std::sync::Arc;

use actuator::{MpcActuator, SequenceBuffer, SmartActuator};
use governor::Controller;
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking, NetworkedMpc, NetworkedOptions, Terminal};
use nalgebra::DVector;
use plant::{LinearModel, Loop};
use wire::{Command, Downlink, Uplink};

fn segway() -> LinearModel {
    plant::builtin::model("segway", Loop::OpenLoop, None).unwrap()
}

fn rest() -> Downlink {
    Downlink {
        step: 0,
        x: vec![0.0; 4],
        u: vec![0.0],
        s: vec![0.0],
    }
}

struct Run {
    worst_excess: f64,
    max_tilt: f64,
    final_position: f64,
    /// For the Networked MPC: u_t == v_t^{t-τ} at every step.
    applied_committed: bool,
}

/// Runs `steps` steps; `uplink(t)`, `downlink(t)` say whether the packets of step t arrive.
fn run(
    ctrl: &mut dyn Controller,
    act: &mut dyn SmartActuator,
    steps: u64,
    uplink: impl Fn(u64) -> bool,
    downlink: impl Fn(u64) -> bool,
    tau: Option<u64>,
) -> Run {
    let model = segway();
    let mut x = DVector::zeros(4);
    let mut last = rest();
    let mut gamma_prev = true;
    let mut out = Run {
        worst_excess: f64::NEG_INFINITY,
        max_tilt: 0.0,
        final_position: 0.0,
        applied_committed: true,
    };
    // committed[t] = the first input each packet U_{t-τ} carried for step t.
    let mut committed = std::collections::HashMap::new();
    for t in 1..=steps {
        let cmd = ctrl.compute(t, gamma_prev.then_some(&last), &[1.0]);
        if let (Some(tau), Command::Sequence { inputs, .. }) = (tau, &cmd) {
            committed.insert(t + tau, inputs[tau as usize][0]);
        }
        let up = Uplink {
            step: t,
            command: cmd,
        };
        let u = act.apply(t, uplink(t).then_some(&up), x.as_slice());
        if let Some(c) = committed.get(&t)
            && (c - u[0]).abs() > 1e-12
        {
            out.applied_committed = false;
        }
        let u = DVector::from_vec(u);
        let y = model.output(&x, &u);
        out.worst_excess = out.worst_excess.max(model.excess(&y).max());
        out.max_tilt = out.max_tilt.max(x[1].abs());
        last = Downlink {
            step: t,
            x: x.as_slice().to_vec(),
            u: u.as_slice().to_vec(),
            s: act.status(),
        };
        gamma_prev = downlink(t);
        x = &model.a * &x + &model.b * &u;
        if x.amax() > 1e6 {
            break;
        }
    }
    out.final_position = x[0] * 0.034;
    out
}

fn networked(tau: usize) -> (NetworkedMpc, SequenceBuffer) {
    let d = MpcDesign::new(
        &segway(),
        &MpcOptions {
            horizon: 50,
            terminal: Terminal::None,
            ..MpcOptions::segway()
        },
    )
    .unwrap();
    (
        NetworkedMpc::new(d, &rest(), NetworkedOptions { tau }).unwrap(),
        SequenceBuffer::new(vec![0.0]).unwrap(),
    )
}

fn tracking() -> (MpcTracking, MpcActuator) {
    let d: Arc<MpcDesign> = MpcDesign::new(
        &segway(),
        &MpcOptions {
            horizon: 50,
            terminal: Terminal::Moas,
            ..MpcOptions::segway()
        },
    )
    .unwrap();
    let act = MpcActuator::new(d.gain_rows(), &[0.0; 4], vec![0.0]).unwrap();
    (MpcTracking::new(d, &rest()).unwrap(), act)
}

#[test]
fn networked_mpc_tracks_on_a_perfect_channel_and_absorbs_tau_losses() {
    let (mut c, mut a) = networked(10);
    let r = run(&mut c, &mut a, 500, |_| true, |_| true, Some(10));
    assert!(r.worst_excess <= 1e-9, "violation {}", r.worst_excess);
    assert!(
        (r.final_position - 1.0).abs() < 0.05,
        "at {} m",
        r.final_position
    );
    assert!(r.applied_committed);
    // Uplink bursts of at most τ = 10 losses: the applied input is still v_t^{t-τ}.
    let (mut c, mut a) = networked(10);
    let r = run(&mut c, &mut a, 500, |t| t % 11 == 0, |_| true, Some(10));
    assert!(
        r.applied_committed,
        "a burst of <= τ losses changed the applied input"
    );
    assert!(r.worst_excess <= 1e-9, "violation {}", r.worst_excess);
}

#[test]
fn past_tau_the_baseline_violates_and_mpc_for_tracking_does_not() {
    // τ = 30 (thesis 4.7), uplink blackouts of 90 steps (0.9 s) during the transient.
    let up = |t: u64| !(40..130).contains(&t) && !(200..290).contains(&t);
    let (mut c, mut a) = networked(30);
    let base = run(&mut c, &mut a, 600, up, |_| true, Some(30));
    let (mut c, mut a) = tracking();
    let ours = run(&mut c, &mut a, 600, up, |_| true, None);
    println!(
        "blackouts of 90 > τ = 30: networked-mpc max tilt {:.3} rad (excess {:.3e}), mpc-tracking max tilt {:.4} rad (excess {:.1e}), final {:.3} m",
        base.max_tilt, base.worst_excess, ours.max_tilt, ours.worst_excess, ours.final_position
    );
    assert!(
        base.worst_excess > 1e-3,
        "the baseline stayed inside: {}",
        base.worst_excess
    );
    assert!(
        ours.worst_excess <= 1e-9,
        "mpc-tracking violated: {}",
        ours.worst_excess
    );
    assert!(
        (ours.final_position - 1.0).abs() < 0.05,
        "mpc-tracking at {} m",
        ours.final_position
    );
}
