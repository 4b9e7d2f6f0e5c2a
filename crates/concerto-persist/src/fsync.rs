//! When the write-ahead log is forced to the disk: the operator's choice between durability
//! against a machine crash and ingest throughput (Redis's `appendfsync always | everysec | no`).

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fsync {
    /// Every record is fsynced before its batch is acknowledged: an acknowledged batch survives a
    /// power cut.
    Always,
    /// The log is fsynced at most [`Fsync::INTERVAL`] after a record was appended: a power cut loses
    /// at most about that much of what was acknowledged; a process crash loses nothing.
    #[default]
    Interval,
    /// The OS writes the log back when it likes: a process crash loses nothing, a power cut may
    /// lose what was acknowledged since the last checkpoint.
    Never,
}

impl Fsync {
    pub const INTERVAL: Duration = Duration::from_secs(1);
}

impl FromStr for Fsync {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "always" => Ok(Fsync::Always),
            "interval" => Ok(Fsync::Interval),
            "never" => Ok(Fsync::Never),
            _ => Err(format!("`{s}` is not one of always, interval, never")),
        }
    }
}

impl fmt::Display for Fsync {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Fsync::Always => "always",
            Fsync::Interval => "interval",
            Fsync::Never => "never",
        })
    }
}
