//! What the three safeloop daemons (`safeloop-plant`, `safeloop-actuator`,
//! `safeloop-controller`) share: the thin IO shell around the sans-IO state machines.
//!
//! - [`ticker`]: sleeping to absolute deadlines, lateness and missed-deadline statistics, and
//!   the bare sleep loop they are judged against.
//! - [`log`]: MCAP run logs with JSON-schema channels (Foxglove opens them) and a reader that
//!   survives a log cut short by a kill.
//! - [`plant_link`]: the iceoryx2 publish/subscribe link between the actuator and the plant.
//! - [`background`]: a run log written on its own thread, off the control path.
//! - [`config`]: TOML configuration files whose errors name the key and the line.

pub mod background;
pub mod config;
pub mod log;
pub mod plant_link;
pub mod ticker;
