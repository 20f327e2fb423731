//! A [`RunLog`] written on its own thread, so that serializing, compressing and flushing never
//! delay a control step: the control thread only moves the record into a channel.

use std::panic::Location;
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::log::{Level, LogError, Record, RunLog};

type Job = Box<dyn FnOnce(&mut RunLog) -> Result<(), LogError> + Send>;

/// How often the log thread flushes, so that a killed daemon loses at most this much plus the
/// records still queued for the next batch ([`BATCH_EVERY`]; test
/// `harden::one_plant_per_service_..._loses_at_most_30_steps`, at 5 ms).
pub const FLUSH_EVERY: Duration = Duration::from_millis(100);

/// A run log owned by a background thread.
pub struct Background {
    tx: Option<Sender<Job>>,
    handle: Option<JoinHandle<Result<(), LogError>>>,
}

/// How long the log thread sleeps between batches: records queue without waking it, so a
/// 1 ms loop's two or three records per step cost its cores one wake-up per batch, not one per
/// record (a wake-up on the shared cores is what delays the next tick).
pub const BATCH_EVERY: Duration = Duration::from_millis(20);

fn serve(mut log: RunLog, rx: Receiver<Job>) -> Result<(), LogError> {
    let mut last_flush = Instant::now();
    let mut first_error = None;
    let mut open = true;
    while open {
        loop {
            match rx.try_recv() {
                Ok(job) => {
                    // After the first error the log is probably unusable (disk full): keep
                    // draining so the control thread never blocks, and report that error at
                    // the end.
                    if first_error.is_none()
                        && let Err(e) = job(&mut log)
                    {
                        first_error = Some(e);
                    }
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    open = false;
                    break;
                }
            }
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            last_flush = Instant::now();
            if first_error.is_none()
                && let Err(e) = log.flush()
            {
                first_error = Some(e);
            }
        }
        if open {
            // Not `recv`: a receiver blocked in it is woken by every send.
            std::thread::sleep(BATCH_EVERY);
        }
    }
    match first_error {
        Some(e) => Err(e),
        None => log.finish(),
    }
}

impl Background {
    /// Moves `log` to a new thread.
    pub fn spawn(log: RunLog) -> Result<Self, LogError> {
        let (tx, rx) = channel::<Job>();
        let handle = std::thread::Builder::new()
            .name("run-log".into())
            .spawn(move || serve(log, rx))
            .map_err(|e| LogError::Thread(e.to_string()))?;
        Ok(Background {
            tx: Some(tx),
            handle: Some(handle),
        })
    }

    fn send(&self, job: Job) {
        if let Some(tx) = &self.tx {
            // The thread ends only when this handle does: a send cannot fail before that.
            let _ = tx.send(job);
        }
    }

    /// Queues `rec` on `topic`.
    pub fn write<T: Record + Send + 'static>(&self, topic: &'static str, log_time_ns: u64, rec: T) {
        self.send(Box::new(move |l: &mut RunLog| {
            l.write(topic, log_time_ns, &rec)
        }));
    }

    /// Queues an event on `/events`, naming the caller's file and line as its source (the
    /// location is captured here, on the caller's thread, not in the log thread).
    #[track_caller]
    pub fn event(&self, log_time_ns: u64, level: Level, message: String) {
        let caller = Location::caller();
        self.send(Box::new(move |l: &mut RunLog| {
            l.event_at(log_time_ns, level, &message, caller)
        }));
    }

    /// Writes everything queued, finishes the file and reports the first error, if any.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.tx = None;
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(LogError::Thread("the log thread panicked".into())),
            None => Ok(()),
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
