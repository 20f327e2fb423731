//! The event-based RG of 3.8, the baseline without the worst case over arrival patterns.

use std::sync::Arc;

use nalgebra::DVector;
use wire::{Command, Downlink};

use super::core::{check_downlink, closest_admissible};
use super::design::RgDesign;
use crate::{Controller, Diagnostics, GovernorError};

/// Event-based RG (3.8): a standard RG on each received state as if the channel were ideal;
/// while nothing arrives it re-sends its last v. The baseline that shows why (3.27) is needed.
#[derive(Clone)]
pub struct EventRg {
    design: Arc<RgDesign>,
    last_v: DVector<f64>,
    last_step: u64,
    diag: Diagnostics,
}

impl EventRg {
    /// Starts from the known initial condition (x_0, u_0).
    pub fn new(design: Arc<RgDesign>, initial: &Downlink) -> Result<Self, GovernorError> {
        check_downlink(initial, design.model.n(), design.model.m())?;
        Ok(Self {
            last_v: DVector::from_column_slice(&initial.u),
            last_step: initial.step,
            design,
            diag: Diagnostics::default(),
        })
    }
}

impl Controller for EventRg {
    fn name(&self) -> &'static str {
        "rg-event"
    }

    fn compute(&mut self, _t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        let (n, m) = (self.design.model.n(), self.design.model.m());
        self.diag.computed += 1;
        let fresh = downlink.filter(|d| d.step > self.last_step && check_downlink(d, n, m).is_ok());
        if let (Some(d), true) = (fresh, r.len() == m && r.iter().all(|x| x.is_finite())) {
            self.last_step = d.step;
            let model = &self.design.model;
            let x_hat = &model.a * DVector::from_column_slice(&d.x)
                + &model.b * DVector::from_column_slice(&d.u);
            let set = self.design.moas.set(0);
            let c: Vec<f64> = (&set.poly.b - &set.g_x * x_hat).iter().copied().collect();
            match closest_admissible(&set.g_u, &c, &DVector::from_column_slice(r)) {
                Ok(Some(v)) => self.last_v = v,
                Ok(None) => self.diag.infeasible += 1,
                Err(_) => self.diag.solver_failures += 1,
            }
        }
        Command::Input(self.last_v.as_slice().to_vec())
    }

    fn diagnostics(&self) -> Diagnostics {
        self.diag.clone()
    }
}
