//! The typed errors of the `cmd_*` commands, so that the binary's exit code is decided per
//! variant rather than by where an error was raised.

use std::path::{Path, PathBuf};

/// Why a command refused its arguments or could not finish.
#[derive(Debug, thiserror::Error)]
pub enum CmdError {
    /// An option's value outside its domain, or two options that do not fit together.
    #[error("{option}: {reason}")]
    Option {
        /// The option, with its dashes (`--duration`).
        option: String,
        /// Why it was rejected.
        reason: String,
    },
    /// An input file whose content cannot be used as asked.
    #[error("{}: {reason}", path.display())]
    Input {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An output file that exists, and `--force` was not given.
    #[error("{} exists (use --force to overwrite)", path.display())]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// An output file that cannot be written (a missing directory, permissions, a full disk).
    #[error("{option} {}: cannot be written", path.display())]
    Output {
        /// The option that named it.
        option: String,
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A configuration or scenario file that cannot be read or parsed (file:line:col, key).
    #[error(transparent)]
    Config(#[from] daemon::config::ConfigError),
    /// Replayed outputs that differ from the log: the check failed, the input was fine.
    #[error("{count} outputs differ from the log")]
    Mismatch {
        /// How many outputs differ.
        count: u64,
    },
}

impl CmdError {
    /// The process exit code this error calls for: 2 for a bad option or input file (an
    /// existing output counts: the user named it), 1 for an output that cannot be written or a
    /// replay that disagrees with its log.
    pub fn exit_code(&self) -> u8 {
        match self {
            CmdError::Option { .. }
            | CmdError::Input { .. }
            | CmdError::Exists { .. }
            | CmdError::Config(_) => 2,
            CmdError::Output { .. } | CmdError::Mismatch { .. } => 1,
        }
    }

    /// A bad value of `option`.
    pub fn option(option: impl Into<String>, reason: impl Into<String>) -> Self {
        CmdError::Option {
            option: option.into(),
            reason: reason.into(),
        }
    }

    /// Input file `path` is unusable.
    pub fn input(path: &Path, reason: impl Into<String>) -> Self {
        CmdError::Input {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}

/// Refuses an output path whose directory does not exist, before any work is done for it:
/// a long simulation should not end in "cannot write the plot".
pub fn check_output_dir(option: &str, path: &Path) -> Result<(), CmdError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let refuse = |source| CmdError::Output {
        option: option.to_string(),
        path: path.to_path_buf(),
        source,
    };
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(refuse(std::io::Error::new(
            std::io::ErrorKind::NotADirectory,
            format!("{} is not a directory", dir.display()),
        ))),
        Err(e) => Err(refuse(std::io::Error::new(
            e.kind(),
            format!("directory {}: {e}", dir.display()),
        ))),
    }
}

/// Refuses, before any work is done, an output file that exists unless `force`: a user's
/// recording or sweep must not be lost to a second run with the same `--out`.
pub fn check_output_new(option: &str, path: &Path, force: bool) -> Result<(), CmdError> {
    check_output_dir(option, path)?;
    if !force && std::fs::symlink_metadata(path).is_ok() {
        return Err(CmdError::Exists {
            path: path.to_path_buf(),
        });
    }
    Ok(())
}

/// Writes `text` to `path`; without `force` the file is created only if it does not exist
/// (`create_new`, so a file that appeared while the command ran is not overwritten either).
pub fn write_output(option: &str, path: &Path, force: bool, text: &str) -> Result<(), CmdError> {
    use std::io::Write as _;
    let mut opts = std::fs::File::options();
    opts.write(true);
    if force {
        opts.create(true).truncate(true);
    } else {
        opts.create_new(true);
    }
    let result = opts.open(path).and_then(|mut f| {
        f.write_all(text.as_bytes())?;
        f.sync_all()
    });
    result.map_err(|source| {
        if source.kind() == std::io::ErrorKind::AlreadyExists {
            CmdError::Exists {
                path: path.to_path_buf(),
            }
        } else {
            CmdError::Output {
                option: option.to_string(),
                path: path.to_path_buf(),
                source,
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_per_variant() {
        let io = || std::io::Error::other("disk full");
        let cases = [
            (CmdError::option("--duration", "negative"), 2),
            (CmdError::input(Path::new("a.mcap"), "no step"), 2),
            (CmdError::Exists { path: "key".into() }, 2),
            (
                CmdError::Output {
                    option: "--plot".into(),
                    path: "x.png".into(),
                    source: io(),
                },
                1,
            ),
            (CmdError::Mismatch { count: 3 }, 1),
        ];
        for (e, code) in cases {
            assert_eq!(e.exit_code(), code, "{e}");
        }
    }

    #[test]
    fn sim_errors_take_the_code_of_their_cause() {
        use crate::sim::SimError;
        use governor::GovernorError;
        use netem::{Link, NetemError};
        use sim::{CatalogueError, ControllerKind};

        let unknown = SimError::Plant {
            name: "segwayy".into(),
            error: plant::PlantError::UnknownPlant {
                name: "segwayy".into(),
                known: vec!["segway".into()],
            },
        };
        assert_eq!(unknown.exit_code(), 2);
        let numerical = SimError::Plant {
            name: "m.toml".into(),
            error: plant::PlantError::Numerical {
                operation: "logm".into(),
                reason: "r".into(),
            },
        };
        assert_eq!(numerical.exit_code(), 1);
        let infeasible = SimError::Controller(CatalogueError::Design {
            kind: ControllerKind::RgRr,
            source: GovernorError::Invalid("epsilon = 0 must lie in (0, 1)".into()),
        });
        assert_eq!(infeasible.exit_code(), 2);
        let solver = SimError::Controller(CatalogueError::Design {
            kind: ControllerKind::MpcTracking,
            source: GovernorError::Solver("stalled".into()),
        });
        assert_eq!(solver.exit_code(), 1);
        let missing = SimError::Channel {
            link: Link::Uplink,
            spec: "trace:x".into(),
            error: NetemError::Io {
                path: "x".into(),
                error: std::io::Error::other("gone"),
            },
        };
        assert_eq!(missing.exit_code(), 2);
        // The cause is the source and is not repeated in the message.
        assert!(!missing.to_string().contains("cannot be read"), "{missing}");
        assert!(std::error::Error::source(&missing).is_some());
        for (e, code) in [
            (
                SimError::Reference {
                    spec: "ramp".into(),
                    reason: "r".into(),
                },
                2,
            ),
            (
                SimError::Param {
                    field: "period",
                    reason: "r".into(),
                },
                2,
            ),
            (SimError::Log("a.mcap: r".into()), 1),
            (SimError::Internal("bug".into()), 1),
        ] {
            assert_eq!(e.exit_code(), code, "{e}");
        }
    }

    #[test]
    fn output_in_a_missing_directory_is_refused() {
        let e = check_output_dir("--plot", Path::new("/nonexistent-dir/x.png")).unwrap_err();
        assert_eq!(e.exit_code(), 1);
        assert!(e.to_string().contains("x.png"), "{e}");
        let cause = std::error::Error::source(&e).map(ToString::to_string);
        assert!(
            cause.is_some_and(|c| c.contains("/nonexistent-dir")),
            "{e:?}"
        );
        assert!(check_output_dir("--plot", Path::new("x.png")).is_ok());
    }

    #[test]
    fn an_existing_output_is_kept_unless_forced() {
        let dir = std::env::temp_dir().join(format!("safeloop-out-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("runs.jsonl");
        write_output("--out", &p, false, "first\n").unwrap();
        let e = write_output("--out", &p, false, "second\n").unwrap_err();
        assert!(matches!(e, CmdError::Exists { .. }), "{e:?}");
        assert_eq!(e.exit_code(), 2);
        assert!(check_output_new("--out", &p, false).is_err());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "first\n");
        assert!(check_output_new("--out", &p, true).is_ok());
        write_output("--out", &p, true, "second\n").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "second\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
