//! Shared helpers: designs built once per test binary.

use std::sync::{Arc, OnceLock};

use multi::{DesignOptions, MultiDesign};

/// Whether the full counts of the issue were asked for (`SAFELOOP_FULL=1`).
pub fn full() -> bool {
    std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1")
}

fn build(name: &str, disturbances: bool) -> Arc<MultiDesign> {
    let sys = multi::system::builtin(name, None).unwrap();
    Arc::new(
        MultiDesign::new(
            sys,
            DesignOptions {
                disturbances,
                ..DesignOptions::default()
            },
        )
        .unwrap(),
    )
}

/// segway-pair, nominal.
pub fn pair() -> Arc<MultiDesign> {
    static D: OnceLock<Arc<MultiDesign>> = OnceLock::new();
    D.get_or_init(|| build("segway-pair", false)).clone()
}

/// segway-pair with the A.2 disturbances in the design.
pub fn pair_w() -> Arc<MultiDesign> {
    static D: OnceLock<Arc<MultiDesign>> = OnceLock::new();
    D.get_or_init(|| build("segway-pair", true)).clone()
}

/// segway-line:N, nominal.
pub fn line(n: usize) -> Arc<MultiDesign> {
    build(&format!("segway-line:{n}"), false)
}

/// segway-line:3, nominal (the smallest line with a non-trivial colouring).
pub fn line3() -> Arc<MultiDesign> {
    static D: OnceLock<Arc<MultiDesign>> = OnceLock::new();
    D.get_or_init(|| line(3)).clone()
}
