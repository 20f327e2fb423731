//! `safeloop info LOG`: what one log holds, in the spirit of `mcap info` and `ros2 bag info`
//! (duration, start and end, topics with counts and schemas, the session, a safety summary),
//! computed from what [`read_log`](super::read_log) could read, so a log cut short by a kill
//! is summarised too.

use std::collections::BTreeMap;

use serde::Serialize;

use super::{EVENTS_TOPIC, LogContents, utc_iso};

/// One topic of a log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicInfo {
    /// The topic name.
    pub topic: String,
    /// Its channel's schema name.
    pub schema: String,
    /// Messages read.
    pub messages: u64,
    /// Log time of its first message (ns since the UNIX epoch).
    pub first_ns: u64,
    /// Log time of its last message.
    pub last_ns: u64,
}

/// What the plant's true state says about safety, from `/plant/state`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SafetyInfo {
    /// Plant steps logged.
    pub steps: u64,
    /// Steps with an output outside Y (non-finite counts as outside).
    pub violating_steps: u64,
    /// Largest signed excess max_i (H y - h)_i seen (negative: always inside); `None` when
    /// every logged value was non-finite or there were no steps.
    pub max_excess: Option<f64>,
    /// Steps flagged fallen.
    pub fallen_steps: u64,
}

/// A summary of one log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogInfo {
    /// The file.
    pub path: String,
    /// Its size in bytes.
    pub bytes: u64,
    /// The run's metadata record (role, session, controller, plant, period, ...).
    pub metadata: BTreeMap<String, String>,
    /// The file does not end with a complete MCAP footer (the writer was killed).
    pub truncated: bool,
    /// Why reading stopped, when truncated.
    pub truncation: Option<String>,
    /// Log time of the first message (ns since the UNIX epoch).
    pub start_ns: Option<u64>,
    /// Log time of the last message.
    pub end_ns: Option<u64>,
    /// `start_ns` in UTC, ISO 8601.
    pub start: Option<String>,
    /// `end_ns` in UTC, ISO 8601.
    pub end: Option<String>,
    /// end - start, seconds.
    pub duration_s: f64,
    /// Messages read, all topics.
    pub messages: u64,
    /// Per topic, sorted by name.
    pub topics: Vec<TopicInfo>,
    /// `/events` per level name (debug, info, warning, error, fatal).
    pub events: BTreeMap<String, u64>,
    /// From `/plant/state`, when the log has it.
    pub safety: Option<SafetyInfo>,
}

/// Summarises `contents`; `bytes` is the file's size.
pub fn summarize(contents: &LogContents, bytes: u64) -> LogInfo {
    let mut topics: BTreeMap<&str, TopicInfo> = BTreeMap::new();
    let mut events: BTreeMap<String, u64> = BTreeMap::new();
    let mut safety: Option<SafetyInfo> = None;
    for m in &contents.messages {
        let t = topics.entry(&m.topic).or_insert_with(|| TopicInfo {
            topic: m.topic.clone(),
            schema: m.schema_name.clone(),
            messages: 0,
            first_ns: m.log_time_ns,
            last_ns: m.log_time_ns,
        });
        t.messages += 1;
        t.first_ns = t.first_ns.min(m.log_time_ns);
        t.last_ns = t.last_ns.max(m.log_time_ns);
        if m.topic == EVENTS_TOPIC {
            let level = m.json.get("level").and_then(|l| l.as_u64()).unwrap_or(0);
            *events.entry(level_name(level).to_owned()).or_default() += 1;
        }
        if m.topic == "/plant/state" {
            let s = safety.get_or_insert(SafetyInfo {
                steps: 0,
                violating_steps: 0,
                max_excess: None,
                fallen_steps: 0,
            });
            s.steps += 1;
            let flag = |k: &str| m.json.get(k).and_then(|v| v.as_bool()).unwrap_or(false);
            // A non-finite excess is written as JSON null: the rule counts it as a violation.
            let excess = m.json.get("max_excess").and_then(|v| v.as_f64());
            if flag("violation") || excess.is_none() {
                s.violating_steps += 1;
            }
            if flag("fallen") {
                s.fallen_steps += 1;
            }
            if let Some(e) = excess.filter(|e| e.is_finite()) {
                s.max_excess = Some(s.max_excess.map_or(e, |m: f64| m.max(e)));
            }
        }
    }
    let start_ns = topics.values().map(|t| t.first_ns).min();
    let end_ns = topics.values().map(|t| t.last_ns).max();
    let duration_s = match (start_ns, end_ns) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
        _ => 0.0,
    };
    LogInfo {
        path: contents.path.display().to_string(),
        bytes,
        metadata: contents.meta.entries.clone(),
        truncated: contents.truncated,
        truncation: contents.truncation.clone(),
        start_ns,
        end_ns,
        start: start_ns.map(utc_iso),
        end: end_ns.map(utc_iso),
        duration_s,
        messages: contents.messages.len() as u64,
        topics: topics.into_values().collect(),
        events,
        safety,
    }
}

fn level_name(level: u64) -> &'static str {
    match level {
        1 => "debug",
        2 => "info",
        3 => "warning",
        4 => "error",
        5 => "fatal",
        _ => "unknown",
    }
}

impl std::fmt::Display for LogInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "file:      {} ({} bytes)", self.path, self.bytes)?;
        if self.truncated {
            let why = self.truncation.as_deref().unwrap_or("no footer");
            writeln!(
                f,
                "truncated: yes ({why}); everything before the cut is read"
            )?;
        }
        for key in [
            "role",
            "session",
            "controller",
            "plant",
            "period_s",
            "version",
        ] {
            if let Some(v) = self.metadata.get(key) {
                writeln!(f, "{:<10} {v}", format!("{key}:"))?;
            }
        }
        match (&self.start, &self.end) {
            (Some(a), Some(b)) => {
                writeln!(f, "start:     {a}")?;
                writeln!(f, "end:       {b}")?;
                writeln!(f, "duration:  {:.3} s", self.duration_s)?;
            }
            _ => writeln!(f, "start:     - (no message)")?,
        }
        writeln!(f, "messages:  {}", self.messages)?;
        if !self.topics.is_empty() {
            writeln!(f, "topics:")?;
            let w = self.topics.iter().map(|t| t.topic.len()).max().unwrap_or(0);
            for t in &self.topics {
                writeln!(f, "  {:<w$}  {:>8} msgs  {}", t.topic, t.messages, t.schema)?;
            }
        }
        if !self.events.is_empty() {
            let list: Vec<String> = self
                .events
                .iter()
                .map(|(k, n)| format!("{n} {k}"))
                .collect();
            writeln!(f, "events:    {}", list.join(", "))?;
        }
        if let Some(s) = &self.safety {
            let excess = s.max_excess.map_or("n/a".to_owned(), |e| format!("{e:.6}"));
            writeln!(
                f,
                "safety:    {} plant steps, {} violating, {} fallen, max excess {excess}",
                s.steps, s.violating_steps, s.fallen_steps
            )?;
        }
        Ok(())
    }
}
