//! All of safeloop's IO, around the sans-IO state machines of the algorithm crates: the three
//! daemons (`safeloop-plant`, `safeloop-actuator`, `safeloop-controller`), what they share, the
//! loss proxy and the trace recorder's sockets.
//!
//! - [`controller`], [`actuator`], [`plant`]: the three daemon shells (their binaries only
//!   parse arguments and call `main` here).
//! - [`shell`]: what the shells share: one error type with exit codes, the `[log]` section,
//!   key loading, the run log thread, the stop flag, `main`.
//! - [`ticker`]: sleeping to absolute deadlines, lateness and missed-deadline statistics, and
//!   the bare sleep loop they are judged against.
//! - [`log`]: MCAP run logs with JSON-schema channels (Foxglove opens them) and a reader that
//!   survives a log cut short by a kill.
//! - [`plant_link`]: the iceoryx2 publish/subscribe link between the actuator and the plant.
//! - [`background`]: a run log written on its own thread, off the control path.
//! - [`config`]: TOML configuration files whose errors name the key and the line.
//! - [`proxy`]: the userspace loss-injection UDP proxy (`safeloop netem`).
//! - [`recorder`]: the sockets and threads of the two-host trace recorder.
//! - [`handshake`]: the design fingerprint of protocol v2 and the warnings about refused
//!   packets.
//! - [`setup`]: the key and the three consistent configuration files of one loop.
//! - [`replay`]: a run log fed to the same state machines again.
//! - [`multi`]: the controller serving N actuators (thesis ch. 5), its setup and replay.
//! - [`realtime`]: `SCHED_FIFO` for the threads on a loop's critical path, where allowed.

pub mod actuator;
pub mod background;
pub mod config;
pub mod controller;
pub mod handshake;
pub mod log;
pub mod multi;
pub mod plant;
pub mod plant_link;
pub mod proxy;
pub mod realtime;
pub mod recorder;
pub mod replay;
pub mod service_lock;
pub mod setup;
pub mod shell;
pub mod ticker;
