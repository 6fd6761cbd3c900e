//! What several subcommands take on the command line: the log options and the parsers of
//! durations, times, rates and parameters.

use std::path::PathBuf;

use ::config::Config;
use clap::Args;

/// A duration on the command line, s: a positive finite number (NaN or infinity would mean
/// "never", a negative one "at once": neither is what anyone types on purpose).
pub fn parse_duration_s(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a duration: give a positive number of seconds"
        )),
    }
}

/// A time from the start, s: finite and not negative.
#[cfg(feature = "sim")]
pub fn parse_time_s(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a time: give a number of seconds, 0 or more"
        )),
    }
}

/// A rate or a factor: a positive finite number.
pub fn parse_positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{s}` is not a positive number")),
    }
}

/// `NAME=VALUE`: a simulator parameter set from the command line.
#[cfg(feature = "sim")]
pub fn parse_param(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected NAME=VALUE"))?;
    let value: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: `{value}` is not a number"))?;
    Ok((name.trim().to_string(), value))
}

/// Where the run's MCAP log goes.
#[derive(Args, Debug, Clone)]
pub struct LogArgs {
    /// Do not write a log.
    #[arg(long)]
    pub no_log: bool,
    /// Write the log here (default: log.dir/<run>-<seed or time>.mcap).
    #[arg(long, conflicts_with = "no_log")]
    pub log: Option<PathBuf>,
    /// Also show the run live in Foxglove: a WebSocket server on localhost:PORT (default
    /// 8765); open ws://localhost:PORT in Foxglove with configs/foxglove-layout.json.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765", conflicts_with = "no_log")]
    pub live: Option<u16>,
}

impl LogArgs {
    pub fn path(&self, config: &Config, what: &str, tag: &str) -> Option<PathBuf> {
        if self.no_log || (!config.log.enabled && self.log.is_none()) {
            return None;
        }
        Some(
            self.log
                .clone()
                .unwrap_or_else(|| config.log.path_for(what, tag)),
        )
    }
}

/// A log name for runs without a seed: the process id and the wall-clock time (the file name
/// only; nothing in the pipeline reads the clock).
pub fn unique_tag() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    format!("{secs}-{}", std::process::id())
}

/// The first seed and the worker threads of a campaign of landings (`campaign`, `faults`).
#[cfg(feature = "sim")]
#[derive(Args, Debug)]
pub struct EpisodesArgs {
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    workers: Option<usize>,
}

#[cfg(feature = "sim")]
impl EpisodesArgs {
    /// The worker threads asked for, or one a core.
    pub fn workers(&self) -> usize {
        self.workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    }
}
