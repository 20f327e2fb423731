//! `safeloop trace record` / `safeloop trace echo`: measure a link's arrival process
//! (thesis A.3) between two hosts and write it as a trace file.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use daemon::recorder::{self, RecorderConfig};
use wire::Key;

use crate::error::CmdError;

/// Parses a period with the shared duration syntax (`5ms`, `500us`, `0.005s`, `0.005`), at
/// most 10 s.
pub fn parse_period(s: &str) -> Result<Duration, String> {
    match crate::args::seconds(s) {
        Ok(v) if v <= 10.0 => Ok(Duration::from_secs_f64(v)),
        _ => Err(format!(
            "`{s}` is not a period in (0, 10 s] (e.g. 5ms, 500us, 0.005)"
        )),
    }
}

/// Which role of the control loop the recording side plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Side {
    /// The recorder's probes are the `uplink` column (controller -> plant).
    Controller,
    /// The recorder's probes are the `downlink` column (plant -> controller).
    Plant,
}

/// `safeloop trace record` arguments.
#[derive(Args, Debug, Clone)]
pub struct RecordArgs {
    /// Where the echo listens (or the `safeloop netem` proxy in front of it).
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub peer: SocketAddr,
    /// Local address; the echo's `--peer` must point here.
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub bind: SocketAddr,
    /// Probe period T (e.g. 5ms, 1ms); the echo adopts it from the probes.
    #[arg(long, value_parser = parse_period, default_value = "5ms")]
    pub period: Duration,
    /// Recorded duration: 30, 30s, 500ms.
    #[arg(long, value_name = "TIME", default_value = "30", value_parser = crate::args::seconds, allow_hyphen_values = true)]
    pub duration: f64,
    /// Output trace file; an existing file is refused (before recording) unless --force.
    #[arg(long, value_name = "FILE.trace")]
    pub out: PathBuf,
    /// Overwrite an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Pre-shared key file (32 raw bytes or 64 hex digits) [default: a fixed public key:
    /// a measurement needs no secrecy].
    #[arg(long, value_name = "FILE")]
    pub key: Option<PathBuf>,
    /// Record one-way delays: both hosts' clocks agree (same machine, or PTP-synchronised).
    /// Implied when the peer address is loopback.
    #[arg(long)]
    pub same_clock: bool,
    /// The role this host plays in the loop: its probes become that link's column.
    #[arg(long, value_enum, default_value = "controller")]
    pub side: Side,
    /// Steps each echo report covers (multiple of 8, at most 4096): uplink blackouts of
    /// the reports longer than this leave steps unknown.
    #[arg(long, default_value_t = 1024)]
    pub report_bits: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `safeloop trace echo` arguments.
#[derive(Args, Debug, Clone)]
pub struct EchoArgs {
    /// Local address the recorder (or the proxy) sends to.
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub bind: SocketAddr,
    /// Where to send: the recorder's `--bind` (or the proxy's forward-side address).
    #[arg(long, value_name = "ADDR", value_parser = crate::args::address)]
    pub peer: SocketAddr,
    /// Give up after this long (it ends by itself after the recorder's last probe): 3600, 1h
    /// is not a unit, 3600s is.
    #[arg(long, value_name = "TIME", default_value = "3600", value_parser = crate::args::seconds, allow_hyphen_values = true)]
    pub duration: f64,
    /// Pre-shared key file (as for `record`).
    #[arg(long, value_name = "FILE")]
    pub key: Option<PathBuf>,
    /// Steps each report covers (as for `record`).
    #[arg(long, default_value_t = 1024)]
    pub report_bits: usize,
}

fn duration(v: f64) -> Result<Duration> {
    if !v.is_finite() || v <= 0.0 || v > 1e7 {
        return Err(CmdError::option(
            "--duration",
            format!("{v} is not a positive number of seconds"),
        )
        .into());
    }
    Ok(Duration::from_secs_f64(v))
}

fn key(path: &Option<PathBuf>) -> Result<Key> {
    Ok(match path {
        Some(p) => Key::from_file(p)?,
        None => Key::from_bytes(recorder::DEFAULT_KEY),
    })
}

/// Runs `safeloop trace record`: probes for `--duration`, then writes `--out`.
pub fn run_record(args: RecordArgs) -> Result<()> {
    crate::error::check_output_new("--out", &args.out, args.force)?;
    let mut cfg = RecorderConfig::new(args.bind, args.peer);
    cfg.period = args.period;
    cfg.duration = duration(args.duration)?;
    cfg.key = key(&args.key)?;
    cfg.same_clock = args.same_clock || args.peer.ip().is_loopback();
    cfg.report_bits = args.report_bits;
    cfg.recorder_is_controller = args.side == Side::Controller;
    eprintln!(
        "trace record: {} -> {} every {:?} for {} s (start `safeloop trace echo --bind <its addr> --peer {}` on the other host first)",
        args.bind, args.peer, args.period, args.duration, args.bind
    );
    let (trace, summary) =
        recorder::record(&cfg, recorder::stop_on_sigint()).context("trace record")?;
    trace
        .validate()
        .with_context(|| format!("writing {}", args.out.display()))?;
    crate::error::write_output("--out", &args.out, args.force, &trace.to_string())?;
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        if let Some(o) = v.as_object_mut() {
            o.remove("fates");
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} ({} steps)\nlink      in-time  late  never-arrived  unreported\nuplink   {:>8} {:>5} {:>14} {:>11}\ndownlink {:>8} {:>5} {:>14} {:>11}\nrecorder: {} probes sent, {} over T/2 late (own stalls); late = arrived after the deadline (timing, not the channel)",
            args.out.display(),
            summary.steps,
            summary.in_time[0],
            summary.late[0],
            summary.lost[0],
            summary.unknown[0],
            summary.in_time[1],
            summary.late[1],
            summary.lost[1],
            summary.unknown[1],
            summary.side.sent,
            summary.side.sent_late
        );
    }
    Ok(())
}

/// Runs `safeloop trace echo`: answers one recording, then exits.
pub fn run_echo(args: EchoArgs) -> Result<()> {
    let mut cfg = RecorderConfig::new(args.bind, args.peer);
    cfg.duration = duration(args.duration)?;
    cfg.key = key(&args.key)?;
    cfg.report_bits = args.report_bits;
    eprintln!(
        "trace echo: waiting on {} for a recorder, answering to {} at the recorder's period",
        args.bind, args.peer
    );
    let s = recorder::echo(&cfg, recorder::stop_on_sigint()).context("trace echo")?;
    println!(
        "echo: sent {} probes (steps {}..{}), received {}, {} over T/2 late, rejected {}",
        s.side.sent,
        s.first_step.map_or("-".into(), |v| v.to_string()),
        s.last_step.map_or("-".into(), |v| v.to_string()),
        s.side.received,
        s.side.sent_late,
        s.side.rejected
    );
    Ok(())
}
