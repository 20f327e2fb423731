//! The panels of a log drawing: the state or tracked output, the constrained outputs, the
//! input, and the arrivals per link, each taken from whichever topics the log holds.

use plotters::prelude::*;

use super::records::{Clock, DesignModel, Records};
use crate::plot::envelope::stairs;
use crate::plot::style::PALETTE;

/// One labelled line of a panel.
#[derive(Debug, Clone)]
pub(super) struct Line {
    /// Legend label.
    pub(super) label: String,
    /// (time, value), in time order.
    pub(super) points: Vec<(f64, f64)>,
    /// Stroke colour.
    pub(super) color: RGBColor,
    /// Dashed (references and commands) or solid.
    pub(super) dashed: bool,
}

/// One panel of [`plot_log`](super::plot_log).
#[derive(Debug, Clone)]
pub(super) struct Panel {
    /// The y axis label.
    pub(super) desc: String,
    /// The lines drawn.
    pub(super) lines: Vec<Line>,
    /// Lower and upper limit, the region beyond shaded.
    pub(super) limits: (Option<f64>, Option<f64>),
    /// Extra lines for the legend column (in red).
    pub(super) notes: Vec<String>,
    /// A vertical marker and its text (the plant fell).
    pub(super) mark: Option<(f64, String)>,
}

impl Panel {
    pub(super) fn new(desc: impl Into<String>) -> Self {
        Panel {
            desc: desc.into(),
            lines: Vec::new(),
            limits: (None, None),
            notes: Vec::new(),
            mark: None,
        }
    }
}

/// Arrivals of one link: (time, arrived) in time order.
#[derive(Debug, Clone)]
pub(super) struct LinkStrip {
    /// `uplink` or `downlink`.
    pub(super) name: &'static str,
    /// (time, arrived) in time order.
    pub(super) arrivals: Vec<(f64, bool)>,
}

impl LinkStrip {
    /// Arrived fraction and the longest run of lost packets.
    pub(super) fn stats(&self) -> (f64, usize) {
        let arrived = self.arrivals.iter().filter(|(_, a)| *a).count();
        let mut longest = 0;
        let mut run = 0;
        for (_, a) in &self.arrivals {
            run = if *a { 0 } else { run + 1 };
            longest = longest.max(run);
        }
        (arrived as f64 / self.arrivals.len().max(1) as f64, longest)
    }

    /// Time intervals of consecutive losses.
    pub(super) fn lost_runs(&self, hold: Option<f64>) -> Vec<(f64, f64)> {
        let mut runs = Vec::new();
        let mut start = None;
        for (k, &(t, a)) in self.arrivals.iter().enumerate() {
            match (a, start) {
                (false, None) => start = Some(t),
                (true, Some(s)) => {
                    runs.push((s, t));
                    start = None;
                }
                _ => {}
            }
            if k + 1 == self.arrivals.len()
                && let Some(s) = start
            {
                let end = hold.map_or(t, |h| t + h);
                runs.push((s, end.max(s)));
            }
        }
        runs
    }
}

fn by_time(points: &mut [(f64, f64)]) {
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
}

/// The state: true from the plant, else measured at the actuator, else as received by the
/// controller (at the step it was measured). With a model of the same size, its tracked
/// output C_out x with the reference the controller was handed; else every component.
pub(super) fn state_panel(
    rec: &Records,
    received: &[(f64, &wire::Downlink)],
    clock: Clock,
    model: Option<&DesignModel>,
) -> Option<Panel> {
    let (plant, ticks, steps) = (&rec.plant, &rec.ticks, &rec.steps);
    let hold = clock.hold();
    let (states, which): (Vec<(f64, &[f64])>, &str) = if !plant.is_empty() {
        let x = plant
            .iter()
            .map(|(ns, p)| (clock.at(p.step, *ns), &p.x[..]));
        (x.collect(), "true")
    } else if !ticks.is_empty() {
        let x = ticks
            .iter()
            .map(|(ns, a)| (clock.at(a.step, *ns), &a.x[..]));
        (x.collect(), "measured")
    } else {
        let x = received.iter().map(|(t, d)| (*t, &d.x[..]));
        (x.collect(), "as received")
    };
    let n = states.first().map(|(_, x)| x.len())?;
    let states: Vec<(f64, &[f64])> = states.into_iter().filter(|(_, x)| x.len() == n).collect();
    let tracked = model.filter(|(m, ..)| m.n() == n);
    let mut panel;
    if let Some((m, _, family)) = tracked {
        panel = Panel::new("tracked output");
        // The reference the controller was handed, back in tracked-output units.
        let back = match family {
            Some(governor::Family::Mpc) => Some(nalgebra::DMatrix::identity(
                m.c_out.nrows(),
                m.c_out.nrows(),
            )),
            Some(governor::Family::ReferenceGovernor) => m.tracking_gain(),
            None => None,
        };
        if let Some(g) = back {
            let mut r: Vec<Vec<(f64, f64)>> = vec![Vec::new(); g.nrows()];
            for (ns, s) in steps {
                if s.r.len() == g.ncols() {
                    let rt = &g * nalgebra::DVector::from_column_slice(&s.r);
                    for (k, v) in rt.iter().enumerate() {
                        r[k].push((clock.at(s.step, *ns), *v));
                    }
                }
            }
            for mut r in r.into_iter().filter(|r| !r.is_empty()) {
                by_time(&mut r);
                panel.lines.push(Line {
                    label: "reference".into(),
                    points: stairs(&r, hold),
                    color: BLACK,
                    dashed: true,
                });
            }
        }
        for k in 0..m.c_out.nrows() {
            let mut points: Vec<(f64, f64)> = states
                .iter()
                .map(|(t, x)| {
                    let row = m.c_out.row(k);
                    (*t, x.iter().zip(row.iter()).map(|(a, b)| a * b).sum())
                })
                .collect();
            by_time(&mut points);
            panel.lines.push(Line {
                label: which.to_string(),
                points,
                color: PALETTE[k % PALETTE.len()],
                dashed: false,
            });
        }
    } else {
        panel = Panel::new(format!("state x ({which})"));
        for i in 0..n {
            let mut points: Vec<(f64, f64)> = states.iter().map(|(t, x)| (*t, x[i])).collect();
            by_time(&mut points);
            panel.lines.push(Line {
                label: format!("x[{i}]"),
                points,
                color: PALETTE[i % PALETTE.len()],
                dashed: false,
            });
        }
    }
    if let Some((ns, p)) = plant.iter().find(|(_, p)| p.fallen) {
        let t = clock.at(p.step, *ns);
        panel.mark = Some((t, format!("fell at {t:.2} s")));
    }
    Some(panel)
}

/// One panel per constrained output y, from the plant's true state only (a measurement is not
/// evidence of safety), with the model's limits when the model fits.
pub(super) fn output_panels(
    rec: &Records,
    clock: Clock,
    model: Option<&DesignModel>,
) -> Vec<Panel> {
    let plant = &rec.plant;
    let limits = model.map(|(m, ..)| crate::sim::output_limits(m));
    let mut panels = Vec::new();
    if let Some(p) = plant.first().map(|(_, s)| s.y.len()) {
        let model_fits = model.is_some_and(|(m, ..)| m.p() == p);
        let violations = plant.iter().filter(|(_, s)| s.violation).count();
        for j in 0..p {
            let name = match model {
                Some((m, ..)) if model_fits => m.output_names[j].clone(),
                _ => format!("y[{j}]"),
            };
            let mut panel = Panel::new(name);
            if model_fits && let Some(l) = &limits {
                panel.limits = l[j];
            }
            let mut points: Vec<(f64, f64)> = plant
                .iter()
                .filter(|(_, s)| s.y.len() == p)
                .map(|(ns, s)| (clock.at(s.step, *ns), s.y[j]))
                .collect();
            by_time(&mut points);
            panel.lines.push(Line {
                label: "y (true)".into(),
                points,
                color: PALETTE[0],
                dashed: false,
            });
            if j == 0 && violations > 0 {
                panel.notes.push(format!("violations: {violations}"));
                panel.notes.push("steps".into());
            }
            panels.push(panel);
        }
    }
    panels
}

/// The applied input, held over each step; a controller log adds the commands it sent.
pub(super) fn input_panel(
    rec: &Records,
    received: &[(f64, &wire::Downlink)],
    clock: Clock,
    model: Option<&DesignModel>,
) -> Option<Panel> {
    let (plant, ticks, steps) = (&rec.plant, &rec.ticks, &rec.steps);
    let hold = clock.hold();
    let (inputs, which): (Vec<(f64, &[f64])>, &str) = if !plant.is_empty() {
        let u = plant
            .iter()
            .map(|(ns, p)| (clock.at(p.step, *ns), &p.u[..]));
        (u.collect(), "applied")
    } else if !ticks.is_empty() {
        let u = ticks
            .iter()
            .map(|(ns, a)| (clock.at(a.step, *ns), &a.u[..]));
        (u.collect(), "applied")
    } else {
        let u = received.iter().map(|(t, d)| (*t, &d.u[..]));
        (u.collect(), "as received")
    };
    let commands: Vec<(f64, &[f64])> = if plant.is_empty() && ticks.is_empty() {
        steps
            .iter()
            .filter_map(|(ns, s)| {
                let v = match &s.command {
                    wire::Command::Input(v) => v,
                    wire::Command::Sequence { inputs, .. } => inputs.first()?,
                    wire::Command::Empty => return None,
                };
                Some((clock.at(s.step, *ns), &v[..]))
            })
            .collect()
    } else {
        Vec::new()
    };
    let m = inputs.first().or(commands.first()).map(|(_, u)| u.len())?;
    let desc = match model.map(|(_, lp, _)| *lp) {
        Some(plant::Loop::PreStabilized) => "input v (inner loop)",
        _ => "input u",
    };
    let mut panel = Panel::new(desc);
    for (series, what, dashed) in [(&inputs, which, false), (&commands, "command", true)] {
        for i in 0..m {
            let mut points: Vec<(f64, f64)> = series
                .iter()
                .filter(|(_, u)| u.len() == m)
                .map(|(t, u)| (*t, u[i]))
                .collect();
            if points.is_empty() {
                continue;
            }
            by_time(&mut points);
            let label = if m == 1 {
                what.to_string()
            } else {
                format!("u[{i}] {what}")
            };
            let color = if dashed {
                PALETTE[(i + 1) % PALETTE.len()]
            } else {
                PALETTE[i % PALETTE.len()]
            };
            panel.lines.push(Line {
                label,
                points: stairs(&points, hold),
                color,
                dashed,
            });
        }
    }
    Some(panel)
}

/// The arrivals per link: the link records, else whether an actuator tick had an uplink and
/// whether a controller step had the previous step's downlink.
pub(super) fn link_strips(rec: &Records, clock: Clock) -> Vec<LinkStrip> {
    let (ticks, steps, up, down) = (&rec.ticks, &rec.steps, &rec.up, &rec.down);
    let mut links = Vec::new();
    let uplink: Vec<(f64, bool)> = if !up.is_empty() {
        up.iter()
            .map(|(ns, a)| (clock.at(a.step, *ns), a.arrived))
            .collect()
    } else {
        ticks
            .iter()
            .map(|(ns, a)| (clock.at(a.step, *ns), a.uplink.is_some()))
            .collect()
    };
    // Without downlink records, gamma_{t-1} is whether step t was handed the downlink of
    // step t-1 (a controller log).
    let downlink: Vec<(f64, bool)> = if !down.is_empty() {
        down.iter()
            .map(|(ns, a)| (clock.at(a.step, *ns), a.arrived))
            .collect()
    } else {
        steps
            .iter()
            .filter(|(_, s)| s.step > 0)
            .map(|(ns, s)| {
                let fresh = s.downlink.as_ref().is_some_and(|d| d.step + 1 == s.step);
                let t = match clock {
                    Clock::Steps { .. } => clock.at(s.step - 1, 0),
                    Clock::LogTime { .. } => clock.at(0, *ns),
                };
                (t, fresh)
            })
            .collect()
    };
    for (name, mut arrivals) in [("uplink", uplink), ("downlink", downlink)] {
        if !arrivals.is_empty() {
            arrivals.sort_by(|a, b| a.0.total_cmp(&b.0));
            links.push(LinkStrip { name, arrivals });
        }
    }
    links
}
