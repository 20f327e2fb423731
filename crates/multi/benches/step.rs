//! Cost of one step of the multi-agent RG for segway-line:N, N = 2, 4, 8 (N = 2 is
//! segway-pair), one actuator per step and one colour class per step. The controller is first
//! driven 60 steps into the motion (every link up except every third acknowledgment, so some
//! hypotheses are pending), then one step is timed on a copy.

use std::sync::Arc;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use multi::controller::Feedback;
use multi::scheduler::{RoundRobin, Scheduler};
use multi::{DesignOptions, MultiDesign, MultiRg};
use nalgebra::DVector;

fn warmed(design: &Arc<MultiDesign>, colouring: bool) -> (MultiRg, DVector<f64>) {
    let sys = &design.system;
    let (n, m, na) = (sys.model.n(), sys.model.m(), sys.n_actuators());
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
    for t in 1..=60u64 {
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
        for (i, c) in cmds.iter().enumerate() {
            if let Some(v) = c {
                u.rows_mut(i, 1).copy_from(v);
            }
        }
        for j in 0..na {
            meas[j] = Some(x.rows(4 * j, 4).iter().copied().collect());
            acks[j] = (!(t as usize + j).is_multiple_of(3)).then(|| vec![u[j]]);
        }
        x = &sys.model.a * &x + &sys.model.b * &u;
    }
    (ctrl, r)
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("multi-step");
    for n in [2usize, 4, 8] {
        let sys = multi::system::builtin(&format!("segway-line:{n}"), None).unwrap();
        let design = Arc::new(MultiDesign::new(sys, DesignOptions::default()).unwrap());
        for colouring in [false, true] {
            let (ctrl, r) = warmed(&design, colouring);
            let na = design.system.n_actuators();
            let acks: Vec<Option<&[f64]>> = vec![None; na];
            let meas: Vec<Option<&[f64]>> = vec![None; na];
            let label = format!("N={n}{}", if colouring { " coloured" } else { "" });
            group.bench_function(label, |b| {
                b.iter_batched(
                    || ctrl.clone(),
                    |mut c| {
                        c.step(
                            61,
                            &Feedback {
                                acks: &acks,
                                measurements: &meas,
                            },
                            &r,
                        )
                    },
                    BatchSize::SmallInput,
                )
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
