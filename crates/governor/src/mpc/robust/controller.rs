//! The remote half of the tube-based MPC for Tracking: the nominal controller of ch. 4 fed the
//! actuator's nominal state instead of the measured one.

use std::sync::Arc;

use wire::{Command, Downlink};

use super::RobustDesign;
use crate::mpc::{MpcStats, MpcTracking};
use crate::{Controller, Diagnostics, GovernorError};

/// Tube-based MPC for Tracking over lossy links (`mpc-tracking-robust`, module doc of
/// [`super`]): [`MpcTracking`] on the tightened nominal model, driven by the (s_t, z_t, v_t)
/// that the tube actuator reports in the status of every downlink packet.
#[derive(Debug, Clone)]
pub struct RobustMpc {
    design: Arc<RobustDesign>,
    inner: MpcTracking,
    /// Downlink packets whose status did not carry a usable (s, z, v).
    malformed: u64,
}

/// The downlink the nominal controller sees: (t, z_t, v_t, s_t) from the status
/// [s_t, z_t (n), v_t (m)]; `None` when the status is not of that form.
fn nominal_downlink(d: &Downlink, n: usize, m: usize) -> Option<Downlink> {
    let s = &d.s;
    (s.len() == 1 + n + m && s.iter().all(|v| v.is_finite())).then(|| Downlink {
        step: d.step,
        x: s[1..1 + n].to_vec(),
        u: s[1 + n..].to_vec(),
        s: vec![s[0]],
    })
}

impl RobustMpc {
    /// A controller started from the known initial condition `initial`: its status when it
    /// carries (s, z, v), otherwise (at session start, z_0 = x_0 and v_0 = u_0) its (x, u).
    ///
    /// Errors as [`MpcTracking::new`]: in particular when problem 4.15 on the tightened model is
    /// infeasible from the start (no guarantee would hold).
    pub fn new(design: Arc<RobustDesign>, initial: &Downlink) -> Result<Self, GovernorError> {
        let (n, m) = (design.nominal.n(), design.nominal.m());
        let start = nominal_downlink(initial, n, m).unwrap_or_else(|| Downlink {
            s: vec![initial.step as f64],
            ..initial.clone()
        });
        let inner = MpcTracking::new(design.nominal.clone(), &start)?;
        Ok(Self {
            design,
            inner,
            malformed: 0,
        })
    }

    /// The design.
    pub fn design(&self) -> &Arc<RobustDesign> {
        &self.design
    }
    /// ẑ_{t|t-1} used at the latest step t (equal to the actuator's z_t whenever Θ_t = 1).
    pub fn estimate(&self) -> &nalgebra::DVector<f64> {
        self.inner.estimate()
    }
    /// Solve counters and timings of the nominal problem.
    pub fn stats(&self) -> &MpcStats {
        self.inner.stats()
    }
}

impl Controller for RobustMpc {
    fn name(&self) -> &'static str {
        "mpc-tracking-robust"
    }

    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        let (n, m) = (self.design.nominal.n(), self.design.nominal.m());
        let nominal = downlink.and_then(|d| {
            let out = nominal_downlink(d, n, m);
            self.malformed += u64::from(out.is_none());
            out
        });
        // A packet without (s, z, v) is as good as lost: the estimate propagates its own
        // assumption, which the actuator's mismatch test covers (Lemma 4.1).
        self.inner.compute(t, nominal.as_ref(), r)
    }

    fn diagnostics(&self) -> Diagnostics {
        let mut d = self.inner.diagnostics();
        d.ignored_downlinks += self.malformed;
        d
    }

    fn fork(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(self.clone()))
    }

    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(self)
    }
}
