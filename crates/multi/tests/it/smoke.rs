//! Timing and first numbers (printed with --nocapture).

use std::time::Instant;

use multi::closed_loop::run;
use multi::{LinkSpecs, RunConfig, Strategy};

use crate::common;

#[test]
fn smoke_pair_bernoulli() {
    let t0 = Instant::now();
    let d = common::pair();
    eprintln!("design {:?} rows {} viab {:?} colours {:?}", t0.elapsed(), d.moas.set(0).rows(), d.viability, d.colouring.classes);
    let t1 = Instant::now();
    let cfg = RunConfig {
        steps: 600,
        seed: 1,
        reference: "step:1".parse().unwrap(),
        disturbance: Default::default(),
        links: LinkSpecs::uniform(&"bernoulli:0.5".parse().unwrap(), 2),
        record: false,
    };
    let r = run(&d, Strategy::RgMulti { colouring: false }, &cfg).unwrap();
    eprintln!("run {:?} {:?}", t1.elapsed(), r.stats);
    assert_eq!(r.stats.violations, 0);
}
