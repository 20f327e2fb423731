//! The controller catalogue: every kind of remote controller safeloop knows, with what each
//! kind needs around it: its family, the plant loop it runs on, the smart actuator it is
//! designed for, its settings and their validation, and the designs it is built from.
//!
//! A kind is a variant of [`ControllerKind`]; every `match` on it below is exhaustive, so a new
//! kind does not compile until each of its facts is given (docs/architecture.md lists the
//! places). The sim, `safeloop setup`, the controller daemon, replay and the demo all go
//! through here.
//!
//! Designs (a MOAS family, an MPC terminal set) are expensive and read-only: a
//! [`DesignCache`] owned by the caller (a batch of runs, a daemon) builds each once, keyed by a
//! fingerprint of everything the design depends on.

use std::fmt;
use std::str::FromStr;

use actuator::{ActuatorSpec, SmartActuator};
use governor::mpc::robust::RobustMpc;
use governor::mpc::{MpcTracking, NetworkedMpc, NetworkedOptions, Terminal};
use governor::rg::{AdditiveUpdate, EventRg, ReferenceReset, RgOptions, WorstCase};
use governor::{Controller, Family, GovernorError, Naive};

pub use crate::designs::{ControllerOptions, DesignCache, Fingerprint, MpcWeights};
use plant::{LinearModel, Loop};
use serde::{Deserialize, Serialize};
use wire::Downlink;

/// Defines [`ControllerKind`] from one list, so that the variants, their names and
/// [`ControllerKind::ALL`] cannot disagree: a kind added to the list is in all three.
macro_rules! controller_kinds {
    ($( $(#[doc = $doc:literal])* $variant:ident => $name:literal, )*) => {
        /// A kind of remote controller.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        pub enum ControllerKind {
            $( $(#[doc = $doc])* #[serde(rename = $name)] $variant, )*
        }

        impl ControllerKind {
            /// Every kind, in the order the demo and the help list them.
            pub const ALL: &'static [ControllerKind] = &[$(ControllerKind::$variant),*];

            /// The name on the command line and in configuration files.
            pub fn name(self) -> &'static str {
                match self {
                    $(ControllerKind::$variant => $name,)*
                }
            }
        }
    };
}

controller_kinds! {
    /// The reference sent as the input, unchecked (the naive design).
    None => "none",
    /// Event-based Reference Governor (the baseline of thesis 3.6).
    RgEvent => "rg-event",
    /// Reference Governor with Reference Reset (thesis 3.5, zero-order-hold actuator).
    RgRr => "rg-rr",
    /// Reference Governor with Additive Update (thesis 3.5, integrator actuator).
    RgAu => "rg-au",
    /// MPC for Tracking over wireless (thesis ch. 4).
    MpcTracking => "mpc-tracking",
    /// The Networked MPC baseline (thesis 4.5).
    NetworkedMpc => "networked-mpc",
    /// Tube-based MPC for Tracking over wireless: safe under disturbances in W (thesis 4.8).
    MpcTrackingRobust => "mpc-tracking-robust",
}

impl ControllerKind {
    /// Every name, comma separated (for help texts and errors).
    pub fn names() -> String {
        Self::ALL
            .iter()
            .map(|k| k.name())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The family, which decides the plant loop and how the reference is handed over.
    pub fn family(self) -> Family {
        match self {
            ControllerKind::None
            | ControllerKind::RgEvent
            | ControllerKind::RgRr
            | ControllerKind::RgAu => Family::ReferenceGovernor,
            ControllerKind::MpcTracking
            | ControllerKind::NetworkedMpc
            | ControllerKind::MpcTrackingRobust => Family::Mpc,
        }
    }

    /// The plant loop the kind is designed on.
    pub fn plant_loop(self) -> Loop {
        plant_loop(self.family())
    }

    /// The smart actuator this kind is designed for (`None` for the MPC for Tracking: its
    /// actuator carries the design's terminal gain, see [`actuator_spec`]).
    fn fixed_actuator(self) -> Option<ActuatorSpec> {
        match self {
            ControllerKind::None | ControllerKind::RgEvent | ControllerKind::RgRr => {
                Some(ActuatorSpec::ZeroOrderHold { monitor: None })
            }
            ControllerKind::RgAu => Some(ActuatorSpec::Integrator { monitor: None }),
            ControllerKind::MpcTracking => None,
            ControllerKind::NetworkedMpc => Some(ActuatorSpec::SequenceBuffer {}),
            ControllerKind::MpcTrackingRobust => None,
        }
    }
}

/// The plant loop a controller family runs on.
pub fn plant_loop(family: Family) -> Loop {
    match family {
        Family::ReferenceGovernor => Loop::PreStabilized,
        Family::Mpc => Loop::OpenLoop,
    }
}

impl fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ControllerKind {
    type Err = CatalogueError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        Self::ALL
            .iter()
            .copied()
            .find(|k| k.name() == s)
            .ok_or_else(|| CatalogueError::Unknown {
                name: s.to_string(),
                suggestion: suggest(s),
            })
    }
}

/// The known name closest to `s` by edit distance, when it is close enough to be a typo.
fn suggest(s: &str) -> Option<&'static str> {
    use governor::reference::edit_distance as distance;
    ControllerKind::ALL
        .iter()
        .map(|k| (distance(s, k.name()), k.name()))
        .min()
        .filter(|(d, _)| *d <= 3)
        .map(|(_, n)| n)
}

/// Errors of the catalogue: an unknown kind, settings out of their domain, a design that
/// cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum CatalogueError {
    /// The name is not a controller kind.
    #[error("unknown controller `{name}`{} (known: {})", .suggestion.map(|s| format!("; did you mean `{s}`?")).unwrap_or_default(), ControllerKind::names())]
    Unknown {
        /// The name as given.
        name: String,
        /// The closest known name, if close.
        suggestion: Option<&'static str>,
    },
    /// A setting is outside the domain the kind's design needs.
    #[error("{field}: {reason}")]
    Setting {
        /// The setting, as the command line names it (`epsilon`, `horizon`).
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The design failed for this plant (an empty admissible set, a non-stabilizable plant,
    /// a solver failure); the cause says which.
    #[error("controller `{kind}` cannot be built")]
    Design {
        /// The kind.
        kind: ControllerKind,
        /// What the design reported.
        #[source]
        source: GovernorError,
    },
    /// The actuator could not be started from the initial condition.
    #[error("controller `{kind}`: its actuator cannot be started")]
    Actuator {
        /// The kind.
        kind: ControllerKind,
        /// Why.
        #[source]
        source: actuator::ActuatorError,
    },
}

impl CatalogueError {
    /// The process exit code this error calls for: 2 for an unknown kind or a setting out of
    /// its domain, the cause's code when the design or the actuator failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            CatalogueError::Unknown { .. } | CatalogueError::Setting { .. } => 2,
            CatalogueError::Design { source, .. } => source.exit_code(),
            CatalogueError::Actuator { source, .. } => source.exit_code(),
        }
    }
}

fn setting(field: &'static str, reason: impl Into<String>) -> CatalogueError {
    CatalogueError::Setting {
        field,
        reason: reason.into(),
    }
}

impl ControllerOptions {
    /// Checks the settings `kind` uses against the domain its design needs, naming the first
    /// one out of it.
    pub fn validate(&self, kind: ControllerKind) -> Result<(), CatalogueError> {
        let unit_open = |v: f64| v.is_finite() && v > 0.0 && v < 1.0;
        // Checked for every kind, so that a configuration never carries a value no design could
        // use, even one its kind ignores.
        if !(self.margin.is_finite() && (0.0..1.0).contains(&self.margin)) {
            return Err(setting(
                "margin",
                format!("{} is not a margin in [0, 1)", self.margin),
            ));
        }
        self.model_margin
            .validate()
            .map_err(|reason| setting("model-margin", reason))?;
        match kind.family() {
            Family::ReferenceGovernor if kind != ControllerKind::None => {
                if !unit_open(self.epsilon) {
                    return Err(setting(
                        "epsilon",
                        format!(
                            "{} is not in (0, 1): the MOAS needs a steady-state margin inside it",
                            self.epsilon
                        ),
                    ));
                }
                if self.brute_force && self.max_blackout > governor::rg::BRUTE_FORCE_LIMIT {
                    return Err(setting(
                        "max-blackout",
                        format!(
                            "{} with brute force: enumeration is limited to {} steps",
                            self.max_blackout,
                            governor::rg::BRUTE_FORCE_LIMIT
                        ),
                    ));
                }
            }
            Family::ReferenceGovernor => {}
            Family::Mpc => {
                if !unit_open(self.epsilon) {
                    return Err(setting(
                        "epsilon",
                        format!(
                            "{} is not in (0, 1): the admissible steady states need a margin inside it",
                            self.epsilon
                        ),
                    ));
                }
                if !(1..=10_000).contains(&self.horizon) {
                    return Err(setting(
                        "horizon",
                        format!("{} is not a horizon from 1 to 10000 steps", self.horizon),
                    ));
                }
                if kind == ControllerKind::NetworkedMpc && self.tau > 100_000 {
                    return Err(setting(
                        "tau",
                        format!("{} is not a delay up to 100000 steps", self.tau),
                    ));
                }
                if let Some(w) = &self.weights
                    && let Some(bad) =
                        w.q.iter()
                            .chain(&w.r)
                            .find(|v| !(v.is_finite() && **v > 0.0))
                {
                    return Err(setting(
                        "weights",
                        format!("{bad} is not a positive finite weight"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Refuses a design whose commands cannot fit one packet: an MPC sequence carries up to
/// N + tau + 1 inputs of m numbers each (8 bytes a number), and a packet's payload is at most
/// [`wire::packet::MAX_PAYLOAD`] bytes. The simulator never encodes packets, so this is checked here,
/// where both the simulator and the daemons build their controllers.
fn check_packet_size(
    kind: ControllerKind,
    model: &LinearModel,
    opts: &ControllerOptions,
) -> Result<(), CatalogueError> {
    let inputs = match kind {
        ControllerKind::MpcTracking | ControllerKind::MpcTrackingRobust => opts.horizon + 1,
        ControllerKind::NetworkedMpc => opts.horizon + opts.tau + 1,
        _ => return Ok(()),
    };
    // Per input: its m numbers and a 2-byte length; 64 bytes cover the fixed fields.
    let bytes = inputs.saturating_mul(model.m() * 8 + 2).saturating_add(64);
    if bytes > wire::packet::MAX_PAYLOAD {
        return Err(setting(
            if kind == ControllerKind::NetworkedMpc {
                "tau"
            } else {
                "horizon"
            },
            format!(
                "a sequence of {inputs} inputs of {} numbers is {bytes} bytes, more than a packet carries ({})",
                model.m(),
                wire::packet::MAX_PAYLOAD
            ),
        ));
    }
    Ok(())
}

/// The smart actuator `kind` is designed for on `model` (for `mpc-tracking` this builds the MPC
/// design: its terminal gain K goes to the actuator).
pub fn actuator_spec(
    kind: ControllerKind,
    model: &LinearModel,
    opts: &ControllerOptions,
    cache: &DesignCache,
) -> Result<ActuatorSpec, CatalogueError> {
    opts.validate(kind)?;
    check_packet_size(kind, model, opts)?;
    let design_err = |source| CatalogueError::Design { kind, source };
    // The admissibility monitor comes from the kind's own design; the baselines have none.
    let spec = match kind.fixed_actuator() {
        Some(spec) => spec,
        None if kind == ControllerKind::MpcTrackingRobust => {
            let d = cache.mpc_robust(model, opts).map_err(design_err)?;
            ActuatorSpec::Tube {
                gain: d.nominal.gain_rows(),
                ancillary: d.ancillary_rows(),
                a: d.a_rows(),
                b: d.b_rows(),
                monitor: None,
            }
        }
        None => {
            let design = cache.mpc(model, opts, opts.terminal).map_err(design_err)?;
            ActuatorSpec::Mpc {
                gain: design.gain_rows(),
                monitor: None,
            }
        }
    };
    if !opts.monitor {
        return Ok(spec.with_monitor(None));
    }
    let set = match kind {
        ControllerKind::None | ControllerKind::NetworkedMpc => return Ok(spec),
        ControllerKind::MpcTrackingRobust => {
            let d = cache.mpc_robust(model, opts).map_err(design_err)?;
            d.monitor_set().map_err(design_err)?
        }
        ControllerKind::RgEvent | ControllerKind::RgRr | ControllerKind::RgAu => {
            // The same design model as the governor's, margin included: the monitor must
            // admit what the robust governor sends.
            let (design, noise) = rg_design_margined(kind, model, opts, cache)?;
            let mut set = governor::monitor::rg_set(&design);
            if let Some(noise) = noise {
                crate::mismatch::relax_monitor(&mut set, &design.model, &noise);
            }
            set
        }
        ControllerKind::MpcTracking => {
            let design = cache.mpc(model, opts, opts.terminal).map_err(design_err)?;
            governor::monitor::mpc_set(&design).map_err(design_err)?
        }
    };
    Ok(spec.with_monitor(Some(set)))
}

/// The RG design of `kind` on `model`: the nominal one, or the one with the model-mismatch
/// margin `opts.model_margin` asks for (`crate::mismatch`: W ⊕ W_mis and the tightened limits,
/// estimated over the nominal design's Õ∞(0)).
pub fn rg_design(
    kind: ControllerKind,
    model: &LinearModel,
    opts: &ControllerOptions,
    cache: &DesignCache,
) -> Result<std::sync::Arc<governor::RgDesign>, CatalogueError> {
    rg_design_margined(kind, model, opts, cache).map(|(d, _)| d)
}

/// [`rg_design`] with the measurement box the margin was built with (`None`: nominal).
fn rg_design_margined(
    kind: ControllerKind,
    model: &LinearModel,
    opts: &ControllerOptions,
    cache: &DesignCache,
) -> Result<(std::sync::Arc<governor::RgDesign>, Option<Vec<f64>>), CatalogueError> {
    let design_err = |source| CatalogueError::Design { kind, source };
    let factor = opts
        .model_margin
        .factor_for(model)
        .map_err(|reason| setting("model-margin", reason))?;
    let nominal = cache.rg(model, opts).map_err(design_err)?;
    match factor {
        None => Ok((nominal, None)),
        Some((f, cover)) => {
            let robust = cached_robust_model(cache, nominal, f, cover).map_err(design_err)?;
            let design = cache.rg(&robust.model, opts).map_err(design_err)?;
            Ok((design, Some(robust.noise.clone())))
        }
    }
}

/// The robust design model for (`model`, `factor`) with its measurement box (scaled by the
/// factor), memoized in `cache` by the nominal model's fingerprint and the factor.
fn cached_robust_model(
    cache: &DesignCache,
    nominal: std::sync::Arc<governor::RgDesign>,
    factor: f64,
    cover: crate::mismatch::Cover,
) -> Result<std::sync::Arc<crate::mismatch::Margined>, GovernorError> {
    // The cache key is the factor; the once-bounded cover is keyed by its negative.
    let key = match cover {
        crate::mismatch::Cover::Full => factor,
        crate::mismatch::Cover::Once => -factor,
    };
    cache.margin_model(&nominal.model, key, || {
        // The once-bounded cover uses only the first stage's bounds.
        let est = match cover {
            crate::mismatch::Cover::Full => crate::mismatch::design_estimate(&nominal, factor)?,
            crate::mismatch::Cover::Once => crate::mismatch::sample_nonlinear(
                &nominal,
                crate::mismatch::DESIGN_SAMPLES,
                crate::mismatch::DESIGN_SEED,
            )?,
        };
        Ok(std::sync::Arc::new(crate::mismatch::Margined {
            model: crate::mismatch::covered_model(&nominal.model, &est, factor, cover)?,
            noise: est.reading_box(factor),
        }))
    })
}

/// The remote controller of `kind`, started from the known initial condition `initial` (the
/// state measured and the input applied at the step of `initial`; a daemon uses the first
/// downlink packet it receives).
pub fn controller(
    kind: ControllerKind,
    model: &LinearModel,
    initial: &Downlink,
    opts: &ControllerOptions,
    cache: &DesignCache,
) -> Result<Box<dyn Controller>, CatalogueError> {
    opts.validate(kind)?;
    check_packet_size(kind, model, opts)?;
    let design_err = |source: GovernorError| CatalogueError::Design { kind, source };
    let rg_opts = RgOptions {
        max_blackout: opts.max_blackout,
        worst_case: if opts.brute_force {
            WorstCase::BruteForce
        } else {
            WorstCase::DynamicProgram
        },
    };
    let rg = || rg_design(kind, model, opts, cache);
    Ok(match kind {
        ControllerKind::None => Box::new(Naive),
        ControllerKind::RgEvent => Box::new(EventRg::new(rg()?, initial).map_err(design_err)?),
        ControllerKind::RgRr => {
            Box::new(ReferenceReset::new(rg()?, initial, rg_opts).map_err(design_err)?)
        }
        ControllerKind::RgAu => {
            Box::new(AdditiveUpdate::new(rg()?, initial, rg_opts).map_err(design_err)?)
        }
        ControllerKind::MpcTracking => {
            let design = cache.mpc(model, opts, opts.terminal).map_err(design_err)?;
            Box::new(MpcTracking::new(design, initial).map_err(design_err)?)
        }
        ControllerKind::MpcTrackingRobust => {
            let design = cache.mpc_robust(model, opts).map_err(design_err)?;
            Box::new(RobustMpc::new(design, initial).map_err(design_err)?)
        }
        ControllerKind::NetworkedMpc => {
            let design = cache.mpc(model, opts, Terminal::None).map_err(design_err)?;
            Box::new(
                NetworkedMpc::new(design, initial, NetworkedOptions { tau: opts.tau })
                    .map_err(design_err)?,
            )
        }
    })
}

/// A remote controller paired with the smart actuator it is designed for.
pub type Pair = (Box<dyn Controller>, Box<dyn SmartActuator>);

/// A controller and its actuator, both started from the known initial condition `initial`.
pub fn build(
    kind: ControllerKind,
    model: &LinearModel,
    initial: &Downlink,
    opts: &ControllerOptions,
    cache: &DesignCache,
) -> Result<Pair, CatalogueError> {
    let spec = actuator_spec(kind, model, opts, cache)?;
    let controller = controller(kind, model, initial, opts, cache)?;
    let actuator = spec
        .build(&initial.x, initial.u.clone())
        .map_err(|source| CatalogueError::Actuator { kind, source })?;
    Ok((controller, actuator))
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;

    #[test]
    fn names_round_trip_and_typos_get_a_suggestion() {
        for &k in ControllerKind::ALL {
            assert_eq!(k.name().parse::<ControllerKind>().unwrap(), k);
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.name()));
        }
        let e = "rg-r".parse::<ControllerKind>().unwrap_err().to_string();
        assert!(e.contains("did you mean `rg-rr`"), "{e}");
        let e = "magic-control"
            .parse::<ControllerKind>()
            .unwrap_err()
            .to_string();
        assert!(!e.contains("did you mean"), "{e}");
        assert!(e.contains("networked-mpc"), "{e}");
    }

    #[test]
    fn every_entry_point_refuses_an_epsilon_the_moas_cannot_use() {
        let opts = ControllerOptions {
            epsilon: 0.0,
            ..ControllerOptions::default()
        };
        for k in [
            ControllerKind::RgRr,
            ControllerKind::RgAu,
            ControllerKind::MpcTracking,
        ] {
            let e = opts.validate(k).unwrap_err();
            assert!(
                e.to_string().starts_with("epsilon: 0 is not in (0, 1)"),
                "{e}"
            );
            assert_eq!(e.exit_code(), 2);
        }
        // The naive design does not read epsilon.
        assert!(opts.validate(ControllerKind::None).is_ok());
        let model = plant::builtin::model("segway", Loop::PreStabilized, None).unwrap();
        let initial = Downlink {
            step: 0,
            x: vec![0.0; 4],
            u: vec![0.0],
            s: vec![],
        };
        let cache = DesignCache::new();
        assert!(build(ControllerKind::RgRr, &model, &initial, &opts, &cache).is_err());
    }

    #[test]
    fn the_cache_builds_a_design_once_per_fingerprint() {
        let model = plant::builtin::model("double-integrator", Loop::PreStabilized, None).unwrap();
        let cache = DesignCache::new();
        let opts = ControllerOptions::default();
        let a = cache.rg(&model, &opts).unwrap();
        let b = cache.rg(&model, &opts).unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        let mut other = model.clone();
        other.h_rhs[0] *= 1.1;
        let c = cache.rg(&other, &opts).unwrap();
        assert!(!Arc::ptr_eq(&a, &c), "a changed limit is another design");
    }

    #[test]
    fn catalogue_errors_take_the_code_of_their_cause() {
        let unknown = "pid".parse::<ControllerKind>().unwrap_err();
        assert_eq!(unknown.exit_code(), 2);
        let infeasible = CatalogueError::Design {
            kind: ControllerKind::RgRr,
            source: GovernorError::Invalid("epsilon".into()),
        };
        assert_eq!(infeasible.exit_code(), 2);
        let solver = CatalogueError::Design {
            kind: ControllerKind::MpcTracking,
            source: GovernorError::Solver("stalled".into()),
        };
        assert_eq!(solver.exit_code(), 1);
        // The cause is the source, not repeated in the message.
        assert!(!solver.to_string().contains("stalled"), "{solver}");
        assert!(std::error::Error::source(&solver).is_some());
    }

    #[test]
    fn a_sequence_that_cannot_fit_a_packet_is_refused_before_any_design() {
        let model = plant::builtin::model("segway", Loop::OpenLoop, None).unwrap();
        let cache = DesignCache::new();
        let long = ControllerOptions {
            horizon: 5,
            tau: 9000,
            ..ControllerOptions::default()
        };
        let e = actuator_spec(ControllerKind::NetworkedMpc, &model, &long, &cache).unwrap_err();
        assert!(
            e.to_string().starts_with("tau: a sequence of 9006 inputs"),
            "{e}"
        );
        assert_eq!(e.exit_code(), 2);
        // Within a packet: (65,463 payload bytes - 64) / 10 = 6,539 one-input steps fit.
        let ok = ControllerOptions {
            horizon: 5,
            tau: 6000,
            ..ControllerOptions::default()
        };
        assert!(check_packet_size(ControllerKind::NetworkedMpc, &model, &ok).is_ok());
        // The RG family sends one input per packet.
        assert!(check_packet_size(ControllerKind::RgRr, &model, &long).is_ok());
    }
}
