//! Cost of the admissibility monitor per tick on the Segway at T = 5 ms: the actuator's
//! `apply` with the monitor against the same `apply` without it, in the same run, for the
//! zero-order hold (rg-rr), the integrator (rg-au) and the MPC actuator receiving a sequence
//! of N = 50 inputs every step (the rollout is the whole check). The sets are the real designs'
//! (`governor::monitor`, a dev-dependency only: the actuator crate itself has no solver).
//! Compare the ratio, not one absolute number: the machine is shared.

use std::hint::black_box;

use actuator::{Integrator, Monitor, MpcActuator, SmartActuator, ZeroOrderHold};
use criterion::{Criterion, criterion_group, criterion_main};
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking, Terminal};
use governor::rg::RgDesign;
use governor::{Controller, MoasOptions};
use plant::builtin::{self, Loop};
use wire::{Command, Downlink, Uplink};

const PERIOD: f64 = 0.005;

fn rg_monitor() -> (Monitor, usize) {
    let model = builtin::model("segway", Loop::PreStabilized, Some(PERIOD)).expect("builtin");
    let design = RgDesign::new(model, &MoasOptions::default()).expect("design");
    let set = governor::monitor::rg_set(&design);
    let rows = set.pairs.rows.len();
    (Monitor::new(&set).expect("set"), rows)
}

fn mpc() -> (Monitor, Vec<Vec<f64>>, Command) {
    let model = builtin::model("segway", Loop::OpenLoop, Some(PERIOD)).expect("builtin");
    let opts = MpcOptions {
        horizon: 50,
        terminal: Terminal::Moas,
        ..MpcOptions::segway()
    };
    let design = MpcDesign::new(&model, &opts).expect("design");
    let monitor = Monitor::new(&governor::monitor::mpc_set(&design).expect("set")).expect("set");
    let rest = Downlink {
        step: 0,
        x: vec![0.0; 4],
        u: vec![0.0],
        s: vec![0.0],
    };
    let mut ctrl = MpcTracking::new(design.clone(), &rest).expect("controller");
    // A real sequence toward a 1 m step, which the monitor admits.
    let cmd = ctrl.compute(1, Some(&rest), &[1.0]);
    (monitor, design.gain_rows(), cmd)
}

/// `apply` once per iteration at increasing steps, a packet arriving every step.
fn ticks(c: &mut Criterion, name: &str, mut act: Box<dyn SmartActuator>, cmd: &Command) {
    let x = [0.0; 4];
    let mut t = 0u64;
    c.bench_function(name, |b| {
        b.iter(|| {
            t += 1;
            let up = Uplink {
                step: t,
                command: cmd.clone(),
            };
            black_box(act.apply(t, Some(&up), black_box(&x)))
        })
    });
}

fn bench(c: &mut Criterion) {
    let (rg, rows) = rg_monitor();
    println!("rg monitor: {rows} rows over (x, v), 5 columns");
    let hold = Command::Input(vec![0.5]);
    // The increment 0 keeps u admissible at every step, so every check runs to the end.
    let step = Command::Input(vec![0.0]);
    ticks(
        c,
        "zoh/plain",
        Box::new(ZeroOrderHold::new(vec![0.0]).unwrap()),
        &hold,
    );
    ticks(
        c,
        "zoh/monitored",
        Box::new(ZeroOrderHold::monitored(vec![0.0], Some(rg.clone())).unwrap()),
        &hold,
    );
    ticks(
        c,
        "integrator/plain",
        Box::new(Integrator::new(vec![0.0]).unwrap()),
        &step,
    );
    ticks(
        c,
        "integrator/monitored",
        Box::new(Integrator::monitored(vec![0.0], Some(rg.clone())).unwrap()),
        &step,
    );
    let (mon, gain, seq) = mpc();
    let Command::Sequence { inputs, .. } = &seq else {
        panic!("the MPC sends sequences");
    };
    assert!(
        mon.admits_sequence(&[0.0; 4], inputs),
        "a real sequence is admissible"
    );
    // q = t - 1 every step: built on the newest downlink, accepted by the mismatch test.
    let x0 = [0.0; 4];
    let mut group = |name: &str, monitor: Option<Monitor>| {
        let mut act = MpcActuator::monitored(gain.clone(), &x0, vec![0.0], monitor).unwrap();
        let mut t = 0u64;
        c.bench_function(name, |b| {
            b.iter(|| {
                t += 1;
                let up = Uplink {
                    step: t,
                    command: Command::Sequence {
                        q: t - 1,
                        inputs: inputs.clone(),
                    },
                };
                black_box(act.apply(t, Some(&up), black_box(&x0)))
            })
        });
        assert_eq!(act.inadmissible(), 0);
    };
    group("mpc/plain", None);
    group("mpc/monitored", Some(mon));
}

criterion_group!(benches, bench);
criterion_main!(benches);
