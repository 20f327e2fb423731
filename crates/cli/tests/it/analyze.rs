//! `safeloop analyze`: the CLI contract of issue 15 (field names an outside script reads), the
//! plots, and bad input (exit 2, the flag named).

use super::cli::{json, safeloop, tmp};

#[test]
fn tails_contract() {
    let png = tmp("analyze-tails.png");
    let _ = std::fs::remove_file(&png);
    let out = safeloop(&[
        "analyze",
        "tails",
        "--a",
        "1.2",
        "--a-kc",
        "0.5",
        "--arrival",
        "0.4",
        "--steps",
        "2000000",
        "--tail-fraction",
        "0.01",
        "--json",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v = json(&out);
    // Theorem 2.2, computed here independently: 0.6 log 1.2 + 0.4 log 0.5.
    let lyap = 0.6 * 1.2f64.ln() + 0.4 * 0.5f64.ln();
    assert!((v["lyapunov_exponent"].as_f64().unwrap() - lyap).abs() < 1e-12);
    // (2.10): 0.6 * 1.44 + 0.4 * 0.25 = 0.964 < 1.
    assert_eq!(v["ms_stable"].as_bool(), Some(true));
    let alpha = v["tail_exponent"].as_f64().unwrap();
    assert!((0.6 * 1.2f64.powf(alpha) + 0.4 * 0.5f64.powf(alpha) - 1.0).abs() < 1e-9);
    let hill = &v["hill"];
    let (lo, hi) = (hill["lo"].as_f64().unwrap(), hill["hi"].as_f64().unwrap());
    assert!(lo < hill["estimate"].as_f64().unwrap() && hill["estimate"].as_f64().unwrap() < hi);
    assert!(lo <= alpha && alpha <= hi, "{hill} vs {alpha}");
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}

#[test]
fn tails_beyond_the_lyapunov_threshold() {
    // gamma = 0.1 < 0.208: no stationary error, no tail exponent, still exit 0.
    let out = safeloop(&[
        "analyze",
        "tails",
        "--a",
        "1.2",
        "--a-kc",
        "0.5",
        "--arrival",
        "0.1",
        "--json",
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v = json(&out);
    assert_eq!(v["bounded_in_probability"].as_bool(), Some(false));
    assert!(v["tail_exponent"].is_null());
}

#[test]
fn tails_from_a_plant_file_and_a_trace() {
    let plant = tmp("analyze-plant.toml");
    std::fs::write(
        &plant,
        "name = \"toy2\"\nperiod = 0.01\nA = [[1.05, 0.1], [0.0, 0.9]]\nB = [[0.0], [1.0]]\nC = [[1.0, 0.0]]\nD = [[0.0]]\nH = [[1.0], [-1.0]]\nh = [1.0, 1.0]\n",
    )
    .unwrap();
    let trace = concat!(env!("CARGO_MANIFEST_DIR"), "/../../traces/good.trace");
    let out = safeloop(&[
        "analyze",
        "tails",
        "--plant",
        plant.to_str().unwrap(),
        "--r",
        "0.1",
        "--trace",
        trace,
        "--steps",
        "200000",
        "--tail-fraction",
        "0.01",
        "--json",
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v = json(&out);
    let i = &v["lyapunov_interval"];
    assert!(i["lo"].as_f64().unwrap() <= i["hi"].as_f64().unwrap());
    assert!(v["arrival"].as_f64().unwrap() > 0.5 && v["arrival"].as_f64().unwrap() <= 1.0);
    assert!(v["arrivals"].as_str().unwrap().starts_with("trace:"));
    assert!(v["ms_stable"].is_boolean());
}

#[test]
fn arrivals_contract() {
    for receiver in ["simple", "sic"] {
        let out = safeloop(&[
            "analyze",
            "arrivals",
            "--receiver",
            receiver,
            "--alpha",
            "0.75",
            "--noise",
            "0.1",
            "--gains",
            "1,1",
            "--powers",
            "1,1",
            "--json",
        ]);
        assert_eq!(out.code, 0, "{}", out.stderr);
        let v = json(&out);
        let probs = v["probabilities"].as_object().unwrap();
        let mut sum = 0.0;
        for key in ["11", "10", "01", "00"] {
            let row = &probs[key];
            let cf = row["closed_form"].as_f64().unwrap();
            let mc = row["monte_carlo"].as_f64().unwrap();
            let z = row["z"].as_f64().unwrap();
            assert!(z.abs() < 4.0, "{receiver} {key}: {cf} vs {mc}, z {z}");
            sum += cf;
        }
        assert!((sum - 1.0).abs() < 1e-12);
    }
}

#[test]
fn power_policies_and_plot() {
    let png = tmp("analyze-power.png");
    let _ = std::fs::remove_file(&png);
    let out = safeloop(&[
        "analyze",
        "power",
        "--system",
        "two-segways",
        "--receiver",
        "sic",
        "--levels",
        "4",
        "--mu",
        "0,0.5,5",
        "--steps",
        "3000",
        "--json",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v = json(&out);
    let points = v["policies"][0]["points"].as_array().unwrap();
    assert_eq!(points.len(), 3);
    let power: Vec<f64> = points
        .iter()
        .map(|p| p["mean_power"].as_f64().unwrap())
        .collect();
    // A larger power weight never buys more power; mu = 0 transmits both at full power.
    assert!(power[0] >= power[1] && power[1] >= power[2], "{power:?}");
    assert!((power[0] - 2.0).abs() < 1e-9);
    assert_eq!(v["bounds_sic"]["condition_mp"].as_bool(), Some(true));
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}

#[test]
fn power_infinite_horizon_reports_convergence() {
    let out = safeloop(&[
        "analyze",
        "power",
        "--horizon",
        "infinite",
        "--clusters",
        "40",
        "--mu",
        "0.2",
        "--steps",
        "2000",
        "--json",
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let p = &json(&out)["policies"][0]["points"][0];
    assert!(p["vi_residual"].as_f64().unwrap() <= 1e-6);
    assert!(p["vi_iterations"].as_u64().unwrap() > 1);
}

#[test]
fn bad_input_names_the_flag() {
    let cases: [(&[&str], &str); 7] = [
        (
            &[
                "analyze",
                "tails",
                "--a",
                "1.2",
                "--a-kc",
                "0.5",
                "--arrival",
                "1.5",
            ],
            "--arrival",
        ),
        (
            &["analyze", "tails", "--a", "1.2", "--arrival", "0.4"],
            "--a-kc",
        ),
        (
            &[
                "analyze",
                "tails",
                "--a",
                "1.2",
                "--a-kc",
                "0.5",
                "--arrival",
                "0.4",
                "--tail-fraction",
                "0.9",
                "--steps",
                "1000",
            ],
            "--tail-fraction",
        ),
        (
            &[
                "analyze",
                "arrivals",
                "--receiver",
                "mimo",
                "--alpha",
                "0.75",
                "--noise",
                "0.1",
            ],
            "--receiver",
        ),
        (
            &[
                "analyze",
                "arrivals",
                "--receiver",
                "sic",
                "--alpha",
                "-1",
                "--noise",
                "0.1",
            ],
            "--alpha",
        ),
        (
            &[
                "analyze",
                "arrivals",
                "--receiver",
                "sic",
                "--alpha",
                "0.7",
                "--noise",
                "0.1",
                "--powers",
                "1",
            ],
            "--powers",
        ),
        (
            &["analyze", "power", "--system", "three-drones"],
            "--system",
        ),
    ];
    for (args, flag) in cases {
        let out = safeloop(args);
        assert_eq!(out.code, 2, "{args:?}: {}", out.stderr);
        assert!(out.stderr.contains(flag), "{args:?}: {}", out.stderr);
    }
}
