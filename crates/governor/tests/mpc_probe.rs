use governor::mpc::{MpcDesign, MpcOptions, Variant};
use nalgebra::DVector;
use plant::Loop;

#[test]
fn probe() {
    let model = plant::builtin::model("segway", Loop::OpenLoop, None).unwrap();
    let t0 = std::time::Instant::now();
    let d = MpcDesign::new(&model, &MpcOptions::segway()).unwrap();
    println!(
        "design {:?} rows {}",
        t0.elapsed(),
        d.terminal_rows.as_ref().unwrap().b.len()
    );
    let mut qp = d.qp(Variant::Tracking).unwrap();
    let th = d.theta_for(&[1.0]).unwrap();
    let xr = &d.m_x * &th;
    let mut x = DVector::zeros(4);
    let mut times = vec![];
    for _ in 0..300 {
        let s = qp.solve(&x, &th, &xr, &d).unwrap();
        times.push(s.time.as_secs_f64() * 1e3);
        x = &model.a * &x + &model.b * &s.u[0];
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("median {} p99 {} x {}", times[150], times[297], x);
}
