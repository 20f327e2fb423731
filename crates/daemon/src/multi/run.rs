//! The multi-agent controller's run: one receive thread per agent, one control loop.
//!
//! # One step index for N clocks
//!
//! Every actuator stays the clock master of its own loop (its own ticker, its own step index,
//! its own session), exactly as in the single-agent loop. The controller keeps a joint step
//! index of its own and aligns each agent to it by an integer offset fixed for the agent's
//! session: the agent's step at joint step t is `t + o_i`, with o_i chosen when the session
//! starts so that the agent's tick for `t + o_i` is the one nearest the joint tick t. The
//! joint model is exact in step indices, whatever the wall-clock spread: each plant advances
//! exactly one period per applied input (lock-step), so agent i's state at its step
//! `t + o_i` is the model's block i at joint step t.
//!
//! For joint step t the controller waits, per agent, for the downlink of `t - 1 + o_i` until
//! that agent's own wait deadline, and sends agent i's command, if any, only before that
//! agent's own guard deadline for `t + o_i`. A command that misses it is not sent; one that
//! arrives late is refused by the actuator (never applied at another step). Either way the
//! agent holds its input, which is hypothesis λ_i = 0 of Λ: the RG sent v_i only because it is
//! admissible for both λ_i = 0 and 1, for every other agent's λ. So drift between the clocks
//! can cost progress (commands to an agent whose deadline comes before the others' downlinks
//! are always late), never safety in step indices. It does slip which steps of two agents
//! happen at the same wall-clock instant; the model pairs steps by index (see
//! `docs/multi-agent.md`, "One step index for N clocks").
//!
//! # Restarts
//!
//! A restarted actuator starts a new session (a larger id) at step 0 with its configured u0
//! and the plant's current state; its monitor refuses to start when u0 is not admissible for
//! its own block there (`multi::monitor`). Its first downlink is aligned again, rolled forward under
//! the held input to the joint step, and replaces the agent's block (`MultiRg::reset_agent`);
//! nothing sent to the old session reaches the new one, so its hypothesis is dropped. Until
//! then the agent's downlinks are not used and nothing is sent to it.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use multi::MultiRg;
use multi::controller::{Feedback, MultiDiagnostics};
use multi::scheduler::{RoundRobin, Scheduler};
use nalgebra::DVector;
use serde::Serialize;
use wire::{Body, Command, Downlink, Packet, RejectCounters, Uplink, try_encode};

use super::agent::{AgentEvent, AgentLink};
use super::records::{MultiSession, MultiStart, MultiStep, Reset};
use super::{ROLE, Resolved};
use crate::log::{Level, RunMeta};
use crate::shell::{ShellError, ShellLog};

/// What a run did, printed as JSON at exit.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MultiSummary {
    /// Whether the joint loop started (every agent had a session).
    pub started: bool,
    /// Joint steps computed.
    pub computed: u64,
    /// Per agent, commands sent in time.
    pub sent: Vec<u64>,
    /// Per agent, commands computed too late for its deadline (not sent).
    pub too_late: Vec<u64>,
    /// Per agent, sessions seen (1 + restarts).
    pub sessions: Vec<u64>,
    /// Restarts after which some hypothesis was outside Õ∞.
    pub restarts_inadmissible: u64,
    /// Per agent, the receive counters.
    pub rejections: Vec<RejectCounters>,
    /// The RG's counters.
    pub diagnostics: MultiDiagnostics,
}

/// The scheduler of a configuration.
pub fn scheduler(r: &super::MultiPlan, colouring: bool) -> Box<dyn Scheduler> {
    if colouring {
        Box::new(RoundRobin::coloured(&r.design.colouring))
    } else {
        Box::new(RoundRobin::single(r.design.system.n_actuators()))
    }
}

/// Rolls block `i`'s (x, u) forward `k` steps under the held input u.
pub fn roll(design: &multi::MultiDesign, i: usize, x: &[f64], u: &[f64], k: u64) -> Vec<f64> {
    let sys = &design.system;
    let (rows, cols) = (sys.sensors[i].clone(), sys.actuators[i].clone());
    let a = sys
        .model
        .a
        .view((rows.start, rows.start), (rows.len(), rows.len()));
    let b = sys
        .model
        .b
        .view((rows.start, cols.start), (rows.len(), cols.len()));
    let (mut x, u) = (DVector::from_column_slice(x), DVector::from_column_slice(u));
    for _ in 0..k {
        x = a * &x + b * &u;
    }
    x.as_slice().to_vec()
}

/// The joint loop once every agent has a session.
struct Joint {
    rg: MultiRg,
    /// Monotonic time of joint tick 0.
    epoch: i128,
    offsets: Vec<i64>,
    /// The joint step computed next.
    next: u64,
    /// A restarted session's first downlink, waiting to be aligned.
    restarts: Vec<Option<Downlink>>,
}

struct Loop<'a> {
    r: &'a Resolved,
    links: Vec<AgentLink>,
    sockets: Vec<UdpSocket>,
    joint: Option<Joint>,
    log: &'a ShellLog,
    mono: Arc<dyn Fn() -> u64 + Send + Sync>,
    summary: MultiSummary,
    period: i128,
    wait: i128,
    guard: i128,
}

impl Loop<'_> {
    fn on_datagram(&mut self, i: usize, at: u64, datagram: &[u8]) -> Result<(), ShellError> {
        match self.links[i].on_datagram(at, datagram) {
            Err(m) => {
                let e = governor::node::NodeError::Mismatch {
                    session: m.session,
                    field: m.field,
                    ours: m.ours,
                    theirs: m.theirs,
                };
                let name = &self.r.config.multi.agents[i].name;
                eprintln!("safeloop-controller: ERROR refusing {name}'s session: {e}");
                self.log
                    .event(Level::Error, format!("refusing {name}'s session: {e}"));
                Err(ShellError::Refused(e))
            }
            Ok(Ok(AgentEvent::NewSession { session, initial })) => {
                self.summary.sessions[i] += 1;
                self.log.event(
                    Level::Info,
                    format!(
                        "{}: session {session:#x} from step {}",
                        self.r.config.multi.agents[i].name, initial.step
                    ),
                );
                if let Some(j) = &mut self.joint {
                    j.restarts[i] = Some(initial);
                }
                Ok(())
            }
            Ok(_) => Ok(()),
        }
    }

    /// Starts the joint loop once every agent has a session and a clock: joint tick 0 is one
    /// period after the latest of their newest downlinks, so every agent's step at joint step
    /// 0 is after its newest downlink, whose state is rolled forward under the held input
    /// (nothing was sent to these sessions yet, and the design is nominal).
    fn try_start(&mut self) {
        let design = self.r.plan.design.clone();
        let mut latest = i128::MIN;
        for l in &self.links {
            let (Some(d), Some(_)) = (l.newest(), l.session) else {
                return;
            };
            let Some(tick) = l.tick_ns(i128::from(d.step)) else {
                return;
            };
            latest = latest.max(tick);
        }
        let epoch = latest + self.period;
        let sys = &design.system;
        let (mut x0, mut u0) = (DVector::zeros(sys.model.n()), DVector::zeros(sys.model.m()));
        let mut offsets = Vec::new();
        for (k, l) in self.links.iter().enumerate() {
            let block = self.r.config.multi.agents[k].block;
            let d = l.newest().cloned().unwrap_or_else(|| Downlink {
                step: 0,
                x: vec![],
                u: vec![],
                s: vec![],
            });
            let tick = l.tick_ns(0).unwrap_or(0);
            let o = (epoch - tick + self.period / 2).div_euclid(self.period.max(1));
            let o = i64::try_from(o).unwrap_or(0).max(d.step as i64);
            let x = roll(
                &design,
                block,
                &d.x,
                &d.u,
                (o as u64).saturating_sub(d.step),
            );
            x0.rows_mut(sys.sensors[block].start, sys.sensors[block].len())
                .copy_from_slice(&x);
            u0.rows_mut(sys.actuators[block].start, sys.actuators[block].len())
                .copy_from_slice(&d.u);
            offsets.push(o);
        }
        let colouring = self.r.config.multi.colouring.unwrap_or(false);
        let rg = MultiRg::new(
            design.clone(),
            super::run::scheduler(&self.r.plan, colouring),
            x0.clone(),
            u0.clone(),
        );
        self.log.write(
            "/multi/start",
            MultiStart {
                x0: x0.as_slice().to_vec(),
                u0: u0.as_slice().to_vec(),
                offsets: offsets.clone(),
            },
        );
        for (agent, o) in offsets.iter().enumerate() {
            self.log.write(
                "/multi/session",
                MultiSession {
                    agent,
                    session: self.links[agent].session.unwrap_or(0).to_string(),
                    offset: *o,
                    from_step: 0,
                    admissible: true,
                },
            );
        }
        self.summary.started = true;
        eprintln!("safeloop-controller: joint loop started, offsets {offsets:?}");
        self.joint = Some(Joint {
            rg,
            epoch,
            offsets,
            next: 1,
            restarts: vec![None; self.links.len()],
        });
    }

    /// When joint step `next` must be computed even if downlinks are missing.
    fn due_at(&self) -> Option<i128> {
        let j = self.joint.as_ref()?;
        let k = i128::from(j.next) - 1;
        // The joint clock's own deadline: bounds a catch-up when no agent is waited for.
        let mut due = j.epoch + k * self.period + self.wait;
        for (i, l) in self.links.iter().enumerate() {
            // A restarted session is not waited for: its clock is new, its old offset void.
            if j.restarts[i].is_some() {
                continue;
            }
            let step = k + i128::from(j.offsets[i]);
            let arrived = u64::try_from(step)
                .ok()
                .and_then(|s| l.downlink(s))
                .is_some();
            if !arrived {
                due = due.max(l.tick_ns(step)? + self.wait);
            }
        }
        Some(due)
    }

    /// Aligns restarted sessions whose first downlink is at or before the joint step k.
    fn apply_restarts(&mut self, t: u64, resets: &mut Vec<Reset>) {
        let design = self.r.plan.design.clone();
        let Some(j) = &mut self.joint else { return };
        let k = i128::from(t) - 1;
        for i in 0..self.links.len() {
            let Some(d) = j.restarts[i].clone() else {
                continue;
            };
            let l = &self.links[i];
            let (Some(tick0), Some(_)) = (l.tick_ns(0), l.session) else {
                continue;
            };
            let joint_tick = j.epoch + k * self.period;
            let step_k = (joint_tick - tick0 + self.period / 2).div_euclid(self.period.max(1));
            if step_k < i128::from(d.step) {
                continue;
            }
            let block = self.r.config.multi.agents[i].block;
            let x = roll(&design, block, &d.x, &d.u, (step_k as u64) - d.step);
            let ok = j.rg.reset_agent(block, t, &x, &d.u);
            if !ok {
                self.summary.restarts_inadmissible += 1;
                self.log.event(
                    Level::Error,
                    format!(
                        "{}: restarted outside Õ∞: nothing sent is proved safe",
                        self.r.config.multi.agents[i].name
                    ),
                );
            }
            j.offsets[i] = i64::try_from(step_k - k).unwrap_or(0);
            j.restarts[i] = None;
            self.log.write(
                "/multi/session",
                MultiSession {
                    agent: i,
                    session: l.session.unwrap_or(0).to_string(),
                    offset: j.offsets[i],
                    from_step: t,
                    admissible: ok,
                },
            );
            resets.push(Reset {
                agent: i,
                x,
                u: d.u.clone(),
            });
        }
    }

    /// Computes every joint step that is due.
    fn compute_due(&mut self) {
        loop {
            let now = i128::from((self.mono)());
            let Some(due) = self.due_at() else { return };
            if now < due {
                return;
            }
            let t = self.joint.as_ref().map_or(1, |j| j.next);
            let mut resets = Vec::new();
            self.apply_restarts(t, &mut resets);
            let design = self.r.plan.design.clone();
            let sys = &design.system;
            let na = self.links.len();
            let Some(j) = &mut self.joint else { return };
            let mut feedback: Vec<Option<(Vec<f64>, Vec<f64>)>> = vec![None; sys.n_actuators()];
            for i in 0..na {
                let step = i128::from(t) - 1 + i128::from(j.offsets[i]);
                if j.restarts[i].is_some() {
                    continue;
                }
                let block = self.r.config.multi.agents[i].block;
                if let Some(d) = u64::try_from(step)
                    .ok()
                    .and_then(|s| self.links[i].downlink(s))
                {
                    feedback[block] = Some((d.x.clone(), d.u.clone()));
                }
            }
            let acks: Vec<Option<&[f64]>> = feedback
                .iter()
                .map(|f| f.as_ref().map(|(_, u)| u.as_slice()))
                .collect();
            let meas: Vec<Option<&[f64]>> = feedback
                .iter()
                .map(|f| f.as_ref().map(|(x, _)| x.as_slice()))
                .collect();
            let period_s = self.r.config.timing.period_ms / 1000.0;
            let r = sys
                .reference_to_input(&self.r.plan.reference.at_step(t, period_s))
                .unwrap_or_else(|_| DVector::zeros(sys.model.m()));
            let t0 = Instant::now();
            let cmds = j.rg.step(
                t,
                &Feedback {
                    acks: &acks,
                    measurements: &meas,
                },
                &r,
            );
            let solve_us = t0.elapsed().as_secs_f64() * 1e6;
            let now = i128::from((self.mono)());
            let mut sent = vec![false; na];
            let mut commands = vec![None; na];
            for i in 0..na {
                let block = self.r.config.multi.agents[i].block;
                let Some(v) = &cmds[block] else { continue };
                commands[i] = Some(v.as_slice().to_vec());
                let step = i128::from(t) + i128::from(j.offsets[i]);
                let l = &self.links[i];
                let in_time = j.restarts[i].is_none()
                    && l.tick_ns(step).is_some_and(|tick| now < tick - self.guard);
                let (Some(session), Ok(step)) = (l.session, u64::try_from(step)) else {
                    continue;
                };
                if !in_time {
                    self.summary.too_late[i] += 1;
                    continue;
                }
                let pkt = Packet::new(
                    session,
                    Body::Uplink(Uplink {
                        step,
                        command: Command::Input(v.as_slice().to_vec()),
                    }),
                );
                if let Ok(datagram) = try_encode(&pkt, &self.r.keys[i]) {
                    let to = self.r.config.multi.agents[i].actuator;
                    let _ = self.sockets[i].send_to(&datagram, to);
                    self.summary.sent[i] += 1;
                    sent[i] = true;
                }
            }
            j.next = t + 1;
            self.summary.computed += 1;
            // Feedback and commands are logged per agent (configuration order) for replay.
            let per_agent: Vec<_> = (0..na)
                .map(|i| feedback[self.r.config.multi.agents[i].block].clone())
                .collect();
            self.log.write(
                "/multi/step",
                MultiStep {
                    step: t,
                    resets,
                    feedback: per_agent,
                    r: r.as_slice().to_vec(),
                    commands,
                    sent,
                    solve_us,
                },
            );
        }
    }
}

type Arrived = (usize, u64, Vec<u8>);

/// One receive thread per agent socket, all feeding one queue.
fn spawn_receivers(
    socks: &[UdpSocket],
    tx: &SyncSender<Arrived>,
    mono: &Arc<dyn Fn() -> u64 + Send + Sync>,
    stop: &Arc<AtomicBool>,
) -> Result<Vec<std::thread::JoinHandle<()>>, ShellError> {
    let mut threads = Vec::new();
    for (i, s) in socks.iter().enumerate() {
        let sock = s.try_clone().map_err(|source| ShellError::Socket {
            what: "multi.agents.listen",
            addr: s.local_addr().unwrap_or_else(|_| ([0, 0, 0, 0], 0).into()),
            source,
        })?;
        let _ = sock.set_read_timeout(Some(Duration::from_millis(100)));
        let (tx, mono, stop) = (tx.clone(), mono.clone(), stop.clone());
        let t = std::thread::Builder::new()
            .name(format!("multi-rx-{i}"))
            .spawn(move || {
                let mut buf = vec![0u8; 65_536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, _)) = sock.recv_from(&mut buf) else {
                        continue;
                    };
                    match tx.try_send((i, mono(), buf[..n].to_vec())) {
                        Ok(()) | Err(TrySendError::Full(_)) => {}
                        Err(TrySendError::Disconnected(_)) => break,
                    }
                }
            })
            .map_err(|source| ShellError::Thread {
                what: "receive",
                source,
            })?;
        threads.push(t);
    }
    Ok(threads)
}

fn tick_loop(
    lp: &mut Loop<'_>,
    rx: &Receiver<Arrived>,
    stop: &AtomicBool,
) -> Result<(), ShellError> {
    while !stop.load(Ordering::Relaxed) {
        let now = i128::from((lp.mono)());
        let wait_ns = match lp.due_at() {
            Some(at) if at <= now => 0,
            Some(at) => (at - now).min(100_000_000) as u64,
            None => 100_000_000,
        };
        if wait_ns > 0 {
            match rx.recv_timeout(Duration::from_nanos(wait_ns)) {
                Ok((i, at, d)) => lp.on_datagram(i, at, &d)?,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        while let Ok((i, at, d)) = rx.try_recv() {
            lp.on_datagram(i, at, &d)?;
        }
        if lp.joint.is_none() {
            lp.try_start();
        }
        lp.compute_due();
    }
    Ok(())
}

/// Runs the multi-agent controller until `stop` is set.
pub fn run(r: Resolved, stop: Arc<AtomicBool>) -> Result<MultiSummary, ShellError> {
    let cfg = &r.config;
    let period_ns = (cfg.timing.period_ms * 1e6).round() as u64;
    let defaults = governor::node::NodeTiming::new(period_ns);
    let mut sockets = Vec::new();
    for a in &cfg.multi.agents {
        sockets.push(
            UdpSocket::bind(a.listen).map_err(|source| ShellError::Socket {
                what: "multi.agents.listen",
                addr: a.listen,
                source,
            })?,
        );
    }
    let meta = RunMeta::new(ROLE)
        .with("config", &r.text)
        .with("plant", &cfg.multi.plant)
        .with("period_ms", cfg.timing.period_ms.to_string())
        .with("version", env!("CARGO_PKG_VERSION"));
    let log = ShellLog::open(r.log.as_deref(), &meta)?;
    let start = Instant::now();
    let mono: Arc<dyn Fn() -> u64 + Send + Sync> =
        Arc::new(move || start.elapsed().as_nanos() as u64);
    let (tx, rx) = sync_channel::<Arrived>(1024);
    let threads = spawn_receivers(&sockets, &tx, &mono, &stop)?;
    drop(tx);
    let sys = &r.plan.design.system;
    let links = cfg
        .multi
        .agents
        .iter()
        .enumerate()
        .map(|(i, a)| {
            AgentLink::new(
                r.keys[i].clone(),
                period_ns,
                r.plan.fingerprints[i],
                sys.sensors[a.block].len(),
                sys.actuators[a.block].len(),
            )
        })
        .collect();
    let na = cfg.multi.agents.len();
    let frac = |f: f64| (f * period_ns as f64) as i128;
    let mut lp = Loop {
        r: &r,
        links,
        sockets,
        joint: None,
        log: &log,
        mono,
        summary: MultiSummary {
            sent: vec![0; na],
            too_late: vec![0; na],
            sessions: vec![0; na],
            ..MultiSummary::default()
        },
        period: i128::from(period_ns),
        wait: frac(cfg.timing.wait.unwrap_or(defaults.wait)),
        guard: frac(cfg.timing.guard.unwrap_or(defaults.guard)),
    };
    let listens: Vec<String> = cfg
        .multi
        .agents
        .iter()
        .map(|a| a.listen.to_string())
        .collect();
    log.event(Level::Info, format!("listening on {}", listens.join(", ")));
    eprintln!(
        "safeloop-controller: rg-multi on `{}` ({na} agents), listening on {}",
        cfg.multi.plant,
        listens.join(", ")
    );
    let result = tick_loop(&mut lp, &rx, &stop);
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    let mut summary = lp.summary;
    summary.rejections = lp.links.iter().map(AgentLink::counters).collect();
    if let Some(j) = &lp.joint {
        summary.diagnostics = j.rg.diagnostics().clone();
    }
    log.event(
        Level::Info,
        format!(
            "stopped: {}",
            serde_json::to_string(&summary).unwrap_or_default()
        ),
    );
    log.finish()?;
    result?;
    Ok(summary)
}
