//! `safeloop sim --out run.csv`: every step of the first run as one CSV row, and a sink that
//! feeds several sinks (a log and a CSV) from one run.
//!
//! Columns, in order (n states, m inputs, k tracked outputs, p constrained outputs):
//!
//! | column | meaning |
//! |---|---|
//! | `t` | step index, 1..=steps (step 0 is the known initial condition x0, u0) |
//! | `time_s` | t T |
//! | `x0..x{n-1}` | true state x_t |
//! | `u0..u{m-1}` | applied input u_t |
//! | `r0..r{k-1}` | desired reference r_t, tracked-output units |
//! | `tracked0..` | tracked output C_out x_t |
//! | `y0..y{p-1}` | constrained output y_t = C x_t + D u_t |
//! | `command` | what the controller sent for t: `empty`, `input`, `sequence` |
//! | `command_q` | a sequence's time stamp q_t (empty otherwise) |
//! | `command0..` | the input sent for t (an input, or a sequence's first entry; empty for `empty`) |
//! | `theta` | 1 if the uplink of t reached the actuator in time |
//! | `gamma` | 1 if the downlink of t reaches the controller in time for t+1 |
//! | `consistent` | Θ_t: 1 if the packet of t changed what the actuator applies (thesis eq. 4.20 for the MPC family) |
//! | `s` | actuator status s_t (the applied sequence's time stamp; empty for the RG actuators) |
//! | `blackout_up`, `blackout_down` | blackout lengths in steps |
//! | `solve_us` | the controller's computation time for t, µs (wall clock) |
//! | `violation` | 1 if some row of H y_t <= h is violated |
//! | `max_excess` | max_i max(0, (H y_t - h)_i): how far outside, 0 inside |

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::Path;

use plant::LinearModel;
use sim::{Sent, StepDetail, StepSink};
use wire::Downlink;

/// Writes one CSV row per step.
pub struct CsvSink {
    out: BufWriter<File>,
    error: Option<std::io::Error>,
    tracked: usize,
    m: usize,
}

fn names(prefix: &str, count: usize) -> Vec<String> {
    (0..count).map(|i| format!("{prefix}{i}")).collect()
}

/// The header of a model's CSV.
pub fn header(model: &LinearModel) -> Vec<String> {
    let mut h = vec!["t".to_string(), "time_s".to_string()];
    h.extend(names("x", model.n()));
    h.extend(names("u", model.m()));
    h.extend(names("r", model.c_out.nrows()));
    h.extend(names("tracked", model.c_out.nrows()));
    h.extend(names("y", model.p()));
    h.push("command".into());
    h.push("command_q".into());
    h.extend(names("command", model.m()));
    for c in [
        "theta",
        "gamma",
        "consistent",
        "s",
        "blackout_up",
        "blackout_down",
        "solve_us",
        "violation",
        "max_excess",
    ] {
        h.push(c.into());
    }
    h
}

fn push_all(row: &mut Vec<String>, v: &[f64]) {
    row.extend(v.iter().map(|x| format!("{x:?}")));
}

impl CsvSink {
    /// Creates `path` and writes the header for `model`; an existing file is an
    /// `AlreadyExists` error unless `overwrite` (nothing a user recorded is overwritten
    /// silently).
    pub fn create(path: &Path, model: &LinearModel, overwrite: bool) -> std::io::Result<Self> {
        let file = if overwrite {
            File::create(path)?
        } else {
            File::options().write(true).create_new(true).open(path)?
        };
        let mut out = BufWriter::new(file);
        writeln!(out, "{}", header(model).join(","))?;
        Ok(CsvSink {
            out,
            error: None,
            tracked: model.c_out.nrows(),
            m: model.m(),
        })
    }
}

impl StepSink for CsvSink {
    fn start(&mut self, _initial: &Downlink) {}

    fn step(&mut self, d: &StepDetail<'_>) {
        if self.error.is_some() {
            return;
        }
        let rec = d.record;
        let mut row = vec![rec.t.to_string(), format!("{:?}", rec.time)];
        push_all(&mut row, &rec.x);
        push_all(&mut row, &rec.u);
        push_all(&mut row, &rec.r);
        push_all(&mut row, &rec.tracked);
        push_all(&mut row, &rec.y);
        let (kind, q, first): (&str, String, Option<&Vec<f64>>) = match &rec.sent {
            Sent::Nothing => ("nothing", String::new(), None),
            Sent::Empty => ("empty", String::new(), None),
            Sent::Input(v) => ("input", String::new(), Some(v)),
            Sent::Sequence { q, inputs } => ("sequence", q.to_string(), inputs.first()),
        };
        row.push(kind.into());
        row.push(q);
        match first {
            Some(v) if v.len() == self.m => push_all(&mut row, v),
            _ => row.extend(std::iter::repeat_n(String::new(), self.m)),
        }
        let flag = |b: bool| if b { "1" } else { "0" }.to_string();
        row.push(flag(rec.theta));
        row.push(flag(rec.gamma));
        row.push(flag(rec.consistent));
        row.push(rec.s.first().map_or(String::new(), |s| format!("{s:?}")));
        row.push(rec.blackout_up.to_string());
        row.push(rec.blackout_down.to_string());
        row.push(format!("{:.3}", d.solve_us));
        row.push(flag(rec.violation));
        row.push(format!("{:?}", d.max_excess));
        debug_assert_eq!(rec.r.len(), self.tracked);
        if let Err(e) = writeln!(self.out, "{}", row.join(",")) {
            self.error = Some(e);
        }
    }

    fn finish(mut self: Box<Self>) -> Result<(), String> {
        if let Some(e) = self.error.take() {
            return Err(format!("--out: {e}"));
        }
        self.out.flush().map_err(|e| format!("--out: {e}"))
    }
}

/// Feeds every sink in order.
struct Tee(Vec<Box<dyn StepSink>>);

impl StepSink for Tee {
    fn start(&mut self, initial: &Downlink) {
        for s in &mut self.0 {
            s.start(initial);
        }
    }

    fn step(&mut self, detail: &StepDetail<'_>) {
        for s in &mut self.0 {
            s.step(detail);
        }
    }

    fn finish(self: Box<Self>) -> Result<(), String> {
        let errors: Vec<String> = self
            .0
            .into_iter()
            .filter_map(|s| s.finish().err())
            .collect();
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors.join("; "))
        }
    }
}

/// One sink for all of `sinks` (`None` when there are none).
pub fn tee(mut sinks: Vec<Box<dyn StepSink>>) -> Option<Box<dyn StepSink>> {
    match sinks.len() {
        0 => None,
        1 => sinks.pop(),
        _ => Some(Box::new(Tee(sinks))),
    }
}
