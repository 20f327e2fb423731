//! Packet-arrival trace files: one row per step, one arrival flag (and optional delay) per link.
//!
//! The format is specified in `traces/README.md`; in short:
//!
//! ```text
//! # safeloop-trace v1
//! # period: 0.005 s
//! # links: uplink downlink
//! # delays: no
//! # steps: 3
//! # provenance: recorded 2026-12-12, lab A, host PC <-> Raspberry Pi 3 over 802.11n HT7
//! # any other `#` line in the header is a free comment
//! 0 1 1
//! 1 0 1
//! 2 1 1
//! ```
//!
//! With `delays: yes` every row also carries one one-way delay per link, in
//! microseconds, `-` when unknown (e.g. the packet never arrived).

use std::fmt;
use std::path::Path;

use crate::error::{NetemError, check_period};

/// The only format version this crate reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// The first line of every trace file, without the version number.
const MAGIC: &str = "safeloop-trace v";

const KEY_PERIOD: &str = "period";
const KEY_LINKS: &str = "links";
const KEY_DELAYS: &str = "delays";
const KEY_STEPS: &str = "steps";
const KEY_PROVENANCE: &str = "provenance";
const KNOWN_KEYS: [&str; 5] = [KEY_PERIOD, KEY_LINKS, KEY_DELAYS, KEY_STEPS, KEY_PROVENANCE];

/// One step of a trace.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TraceRow {
    /// Step index, 0-based and consecutive.
    pub step: u64,
    /// Arrival flag per link, in the order of [`TraceFile::links`] (true = arrived in time).
    pub arrivals: Vec<bool>,
    /// One-way delay per link in microseconds (`None` = unknown); empty when the file has no delays.
    pub delays_us: Vec<Option<u64>>,
}

/// A whole trace file in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceFile {
    /// Format version (always [`FORMAT_VERSION`] for files this crate accepts).
    pub version: u32,
    /// Sampling period in seconds.
    pub period: f64,
    /// Column names, one per link (e.g. `uplink downlink`).
    pub links: Vec<String>,
    /// Where, when and with what the trace was recorded, or how it was synthesized.
    pub provenance: String,
    /// Free comment lines of the header, without the leading `# `.
    pub comments: Vec<String>,
    /// Whether rows carry per-link delays.
    pub has_delays: bool,
    /// One row per step.
    pub rows: Vec<TraceRow>,
}

fn err(line: usize, reason: impl Into<String>) -> NetemError {
    NetemError::Trace {
        path: None,
        line,
        reason: reason.into(),
    }
}

/// A header line split into a known key and its value, if it is one.
fn split_key(body: &str) -> Option<(&'static str, &str)> {
    let (key, value) = body.split_once(':')?;
    let key = key.trim();
    KNOWN_KEYS
        .iter()
        .find(|k| **k == key)
        .map(|k| (*k, value.trim()))
}

fn valid_link_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

fn parse_period(value: &str) -> Result<f64, String> {
    let number = value.strip_suffix('s').map(str::trim_end).unwrap_or(value);
    let period: f64 = number
        .parse()
        .map_err(|_| format!("bad period `{value}`: expected seconds, e.g. `0.005 s`"))?;
    if !(period.is_finite() && period > 0.0) {
        return Err(format!(
            "bad period `{value}`: must be a positive finite number of seconds"
        ));
    }
    Ok(period)
}

#[derive(Default)]
struct Header {
    period: Option<f64>,
    links: Option<Vec<String>>,
    delays: Option<bool>,
    steps: Option<u64>,
    provenance: Option<String>,
    comments: Vec<String>,
}

impl Header {
    fn set(&mut self, line: usize, key: &str, value: &str) -> Result<(), NetemError> {
        let dup = || err(line, format!("duplicate header key `{key}`"));
        match key {
            KEY_PERIOD => {
                if self.period.is_some() {
                    return Err(dup());
                }
                self.period = Some(parse_period(value).map_err(|r| err(line, r))?);
            }
            KEY_LINKS => {
                if self.links.is_some() {
                    return Err(dup());
                }
                let names: Vec<String> = value.split_whitespace().map(str::to_string).collect();
                if names.is_empty() {
                    return Err(err(line, "header key `links` names no link"));
                }
                for (i, n) in names.iter().enumerate() {
                    if !valid_link_name(n) {
                        return Err(err(
                            line,
                            format!("bad link name `{n}`: use letters, digits, `_`, `-`, `.`"),
                        ));
                    }
                    if names[..i].contains(n) {
                        return Err(err(line, format!("link `{n}` named twice")));
                    }
                }
                self.links = Some(names);
            }
            KEY_DELAYS => {
                if self.delays.is_some() {
                    return Err(dup());
                }
                self.delays = Some(match value {
                    "yes" => true,
                    "no" => false,
                    other => {
                        return Err(err(
                            line,
                            format!("bad `delays` value `{other}`: expected `yes` or `no`"),
                        ));
                    }
                });
            }
            KEY_STEPS => {
                if self.steps.is_some() {
                    return Err(dup());
                }
                self.steps = Some(value.parse().map_err(|_| {
                    err(
                        line,
                        format!("bad `steps` value `{value}`: expected a non-negative integer"),
                    )
                })?);
            }
            _ => {
                if self.provenance.is_some() {
                    return Err(dup());
                }
                if value.is_empty() {
                    return Err(err(line, "empty provenance"));
                }
                self.provenance = Some(value.to_string());
            }
        }
        Ok(())
    }
}

impl TraceFile {
    /// An empty trace (no rows, no delays, no comments) of the current format version.
    pub fn new(period: f64, links: Vec<String>, provenance: impl Into<String>) -> Self {
        TraceFile {
            version: FORMAT_VERSION,
            period,
            links,
            provenance: provenance.into(),
            comments: Vec::new(),
            has_delays: false,
            rows: Vec::new(),
        }
    }

    /// Parses the text of a trace file; errors name the 1-based line and the reason.
    pub fn parse(text: &str) -> Result<Self, NetemError> {
        let lines: Vec<&str> = text.lines().collect();
        let last_content = lines.iter().rposition(|l| !l.trim().is_empty());
        let Some(first) = lines.first() else {
            return Err(err(1, "empty file: expected `# safeloop-trace v1`"));
        };
        let version = parse_magic(first).map_err(|r| err(1, r))?;

        let mut header = Header::default();
        let mut idx = 1;
        while idx < lines.len() {
            let raw = lines[idx];
            let trimmed = raw.trim();
            if trimmed.is_empty() {
                idx += 1;
                continue;
            }
            let Some(body) = trimmed.strip_prefix('#') else {
                break;
            };
            match split_key(body) {
                Some((key, value)) => header.set(idx + 1, key, value)?,
                None => {
                    let body = raw.trim_start();
                    let body = body.strip_prefix('#').unwrap_or(body);
                    header
                        .comments
                        .push(body.strip_prefix(' ').unwrap_or(body).to_string());
                }
            }
            idx += 1;
        }

        let data_line = idx + 1;
        let missing = |key: &str| err(data_line, format!("missing header key `{key}`"));
        let period = header.period.ok_or_else(|| missing(KEY_PERIOD))?;
        let links = header.links.ok_or_else(|| missing(KEY_LINKS))?;
        let steps = header.steps.ok_or_else(|| missing(KEY_STEPS))?;
        let provenance = header.provenance.ok_or_else(|| missing(KEY_PROVENANCE))?;
        let has_delays = header.delays.unwrap_or(false);

        let n = links.len();
        let expected = 1 + n + if has_delays { n } else { 0 };
        let layout = if has_delays {
            format!("step, {n} arrival flag(s), {n} delay(s)")
        } else {
            format!("step, {n} arrival flag(s)")
        };
        // Capacity from the header is only a hint: never trust it for a huge allocation.
        let mut rows = Vec::with_capacity(usize::try_from(steps.min(1 << 20)).unwrap_or(0));
        for (i, raw) in lines.iter().enumerate().skip(idx) {
            let line = i + 1;
            let trimmed = raw.trim();
            if trimmed.is_empty() {
                continue;
            }
            if trimmed.starts_with('#') {
                return Err(err(
                    line,
                    "`#` line after the first row: header and comments must come first",
                ));
            }
            let fields: Vec<&str> = trimmed.split_whitespace().collect();
            if fields.len() != expected {
                let what = if fields.len() < expected && Some(i) == last_content {
                    "truncated row"
                } else {
                    "wrong number of columns"
                };
                return Err(err(
                    line,
                    format!(
                        "{what}: expected {expected} fields ({layout}), found {}",
                        fields.len()
                    ),
                ));
            }
            let step: u64 = fields[0].parse().map_err(|_| {
                err(
                    line,
                    format!("step index `{}` is not a non-negative integer", fields[0]),
                )
            })?;
            let want = rows.len() as u64;
            if step != want {
                return Err(err(
                    line,
                    format!("non-consecutive step index: expected {want}, found {step}"),
                ));
            }
            let mut arrivals = Vec::with_capacity(n);
            for (k, f) in fields[1..=n].iter().enumerate() {
                arrivals.push(match *f {
                    "1" => true,
                    "0" => false,
                    other => {
                        return Err(err(
                            line,
                            format!(
                                "arrival flag of link `{}` is `{other}`, expected 0 or 1",
                                links[k]
                            ),
                        ));
                    }
                });
            }
            let mut delays_us = Vec::new();
            if has_delays {
                delays_us.reserve(n);
                for (k, f) in fields[1 + n..].iter().enumerate() {
                    delays_us.push(match *f {
                        "-" => None,
                        other => Some(other.parse::<u64>().map_err(|_| {
                            err(
                                line,
                                format!(
                                    "delay of link `{}` is `{other}`, expected microseconds (non-negative integer) or `-`",
                                    links[k]
                                ),
                            )
                        })?),
                    });
                }
            }
            rows.push(TraceRow {
                step,
                arrivals,
                delays_us,
            });
        }
        if rows.len() as u64 != steps {
            return Err(err(
                lines.len() + 1,
                format!(
                    "header says `steps: {steps}` but the file has {} rows (truncated file?)",
                    rows.len()
                ),
            ));
        }
        Ok(TraceFile {
            version,
            period,
            links,
            provenance,
            comments: header.comments,
            has_delays,
            rows,
        })
    }

    /// Reads and parses a trace file; errors name the path (and the line).
    pub fn read(path: impl AsRef<Path>) -> Result<Self, NetemError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| NetemError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::parse(&text).map_err(|e| e.with_path(path))
    }

    /// Writes the trace after [`validate`](Self::validate), so that what is written reads back.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), NetemError> {
        let path = path.as_ref();
        self.validate()?;
        std::fs::write(path, self.to_string()).map_err(|error| NetemError::Write {
            path: path.to_path_buf(),
            error,
        })
    }

    /// Checks that [`Display`](fmt::Display) output would parse back to `self`.
    pub fn validate(&self) -> Result<(), NetemError> {
        let bad = |field: &str, reason: String| NetemError::param(format!("trace {field}"), reason);
        if self.version != FORMAT_VERSION {
            return Err(bad(
                "version",
                format!("{} (only {FORMAT_VERSION} is supported)", self.version),
            ));
        }
        check_period(self.period)?;
        if self.links.is_empty() {
            return Err(bad("links", "no link".into()));
        }
        for (i, n) in self.links.iter().enumerate() {
            if !valid_link_name(n) {
                return Err(bad("links", format!("bad link name `{n}`")));
            }
            if self.links[..i].contains(n) {
                return Err(bad("links", format!("link `{n}` named twice")));
            }
        }
        let single_line = |s: &str| !s.contains(['\n', '\r']);
        if self.provenance.trim().is_empty() || !single_line(&self.provenance) {
            return Err(bad("provenance", "must be one non-empty line".to_string()));
        }
        for c in &self.comments {
            if !single_line(c) || split_key(c).is_some() {
                return Err(bad(
                    "comments",
                    format!("comment `{c}` spans lines or looks like a header key"),
                ));
            }
        }
        let n = self.links.len();
        for (i, r) in self.rows.iter().enumerate() {
            let delays_ok = if self.has_delays {
                r.delays_us.len() == n
            } else {
                r.delays_us.is_empty()
            };
            if r.step != i as u64 || r.arrivals.len() != n || !delays_ok {
                return Err(bad(
                    "rows",
                    format!("row {i} has a wrong step index or number of columns"),
                ));
            }
        }
        Ok(())
    }

    /// Index of the column named `name`.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l == name)
    }

    /// The arrival flags of one link, in step order (empty if `link` is out of range).
    pub fn column(&self, link: usize) -> Vec<bool> {
        self.rows
            .iter()
            .filter_map(|r| r.arrivals.get(link).copied())
            .collect()
    }

    /// Number of steps.
    pub fn steps(&self) -> usize {
        self.rows.len()
    }

    /// Duration covered by the rows, in seconds.
    pub fn duration_s(&self) -> f64 {
        self.rows.len() as f64 * self.period
    }
}

fn parse_magic(first: &str) -> Result<u32, String> {
    let want = format!("expected first line `# {MAGIC}{FORMAT_VERSION}`");
    let body = first
        .trim()
        .strip_prefix('#')
        .map(str::trim)
        .and_then(|b| b.strip_prefix(MAGIC))
        .ok_or_else(|| format!("not a safeloop trace: {want}"))?;
    let version: u32 = body
        .parse()
        .map_err(|_| format!("bad format version `{body}`: {want}"))?;
    if version != FORMAT_VERSION {
        return Err(format!(
            "unsupported format version {version} (this reader knows {FORMAT_VERSION})"
        ));
    }
    Ok(version)
}

impl fmt::Display for TraceFile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "# {MAGIC}{}", self.version)?;
        writeln!(f, "# {KEY_PERIOD}: {} s", self.period)?;
        writeln!(f, "# {KEY_LINKS}: {}", self.links.join(" "))?;
        writeln!(
            f,
            "# {KEY_DELAYS}: {}",
            if self.has_delays { "yes" } else { "no" }
        )?;
        writeln!(f, "# {KEY_STEPS}: {}", self.rows.len())?;
        writeln!(f, "# {KEY_PROVENANCE}: {}", self.provenance)?;
        for c in &self.comments {
            if c.is_empty() {
                writeln!(f, "#")?;
            } else {
                writeln!(f, "# {c}")?;
            }
        }
        for r in &self.rows {
            write!(f, "{}", r.step)?;
            for a in &r.arrivals {
                f.write_str(if *a { " 1" } else { " 0" })?;
            }
            if self.has_delays {
                for d in &r.delays_us {
                    match d {
                        Some(us) => write!(f, " {us}")?,
                        None => f.write_str(" -")?,
                    }
                }
            }
            writeln!(f)?;
        }
        Ok(())
    }
}
