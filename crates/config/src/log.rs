//! `[log]`: where runs are logged and how.

use std::path::PathBuf;

use record::RecordConfig;
use serde::{Deserialize, Serialize};

/// `[log]`: where runs are logged and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Log runs at all (`--no-log` turns it off for one run).
    pub enabled: bool,
    /// Folder of the logs (relative: to the working directory).
    pub dir: PathBuf,
    /// Log each episode of a campaign too (one file each).
    pub campaign_episodes: bool,
    /// `[log.record]`: what goes into the file and how.
    pub record: RecordConfig,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: PathBuf::from("runs"),
            campaign_episodes: false,
            record: RecordConfig::default(),
        }
    }
}

impl LogConfig {
    /// `<dir>/<what>-<seed or time>.mcap`, not overwriting an existing file.
    pub fn path_for(&self, what: &str, tag: &str) -> PathBuf {
        let base = self.dir.join(format!("{what}-{tag}"));
        let mut path = base.with_extension("mcap");
        let mut n = 1;
        while path.exists() {
            path = PathBuf::from(format!("{}-{n}.mcap", base.display()));
            n += 1;
        }
        path
    }
}
