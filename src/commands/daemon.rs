//! `touchdown daemon`: the flight companion.

use std::path::PathBuf;
use std::process::ExitCode;

use ::config::Config;
use anyhow::{Context, Result};
use clap::Args;

use crate::args::{LogArgs, parse_duration_s};
use crate::output;

#[derive(Args, Debug)]
pub struct DaemonArgs {
    /// Config file (TOML); see configs/odroid.toml for a flight setup.
    #[arg(long)]
    config: Option<PathBuf>,
    /// MAVLink connection (overrides link.url): udpin:HOST:PORT, udpout:HOST:PORT,
    /// serial:DEVICE:BAUD.
    #[arg(long)]
    link: Option<String>,
    /// Prefix of the iceoryx2 services (overrides daemon.bus_prefix).
    #[arg(long)]
    bus_prefix: Option<String>,
    /// Exit after one landing (or abort, or yield) instead of waiting for the next flight.
    #[arg(long)]
    once: bool,
    /// Exit after this many seconds.
    #[arg(long, value_parser = parse_duration_s, allow_negative_numbers = true)]
    timeout: Option<f64>,
    /// End with the run's summary as one JSON object.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    log: LogArgs,
}

pub fn execute(args: DaemonArgs) -> Result<ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if let Some(url) = args.link {
        loaded.config.link.url = url;
    }
    if let Some(p) = args.bus_prefix {
        loaded.config.daemon.bus_prefix = p;
    }
    loaded.config.validate().context("command-line overrides")?;
    let options = ::daemon::runtime::DaemonOptions {
        once: args.once,
        timeout_s: args.timeout,
        log_path: args
            .log
            .path(&loaded.config, "daemon", &crate::args::unique_tag()),
        live_port: args.log.live,
    };
    let summary = ::daemon::runtime::run(&loaded, &options, &crate::signals::install()?)?;
    output::report(args.json, &summary, |out| {
        ::daemon::runtime::print_summary(out, &summary)
    })?;
    // The whole summary first; then the log's trouble (a full disk) makes the exit non-zero.
    Ok(output::log_incomplete(summary.log_error.as_deref()).unwrap_or(ExitCode::SUCCESS))
}
