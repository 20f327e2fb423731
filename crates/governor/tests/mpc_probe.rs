use governor::mpc::{MpcDesign, MpcOptions, Terminal, Variant};
use nalgebra::DVector;
use plant::Loop;

fn go(name: &str, terminal: Terminal, v: Variant) {
    let model = plant::builtin::model("segway", Loop::OpenLoop, Some(0.005)).unwrap();
    let d = MpcDesign::new(
        &model,
        &MpcOptions {
            terminal,
            ..MpcOptions::segway()
        },
    )
    .unwrap();
    let mut qp = d.qp(v).unwrap();
    let th = d.theta_for(&[1.0]).unwrap();
    let xr = &d.m_x * &th;
    let mut x = DVector::zeros(4);
    let mut times = vec![];
    let mut its = 0;
    for _ in 0..400 {
        let s = qp.solve(&x, &th, &xr, &d).unwrap();
        times.push(s.time.as_secs_f64() * 1e3);
        its += s.iterations;
        x = &model.a * &x + &model.b * &s.u[0];
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "{name}: median {:.3} p99 {:.3} mean its {} final {:.3}",
        times[200],
        times[396],
        its as f64 / 400.0,
        x[0] * 0.034
    );
}

#[test]
fn probe() {
    go("moas", Terminal::Moas, Variant::Tracking);
    go("nmpc", Terminal::None, Variant::NetworkedHard);
}
