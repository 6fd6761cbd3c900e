//! `touchdown replay`: a log's frames and telemetry fed back through the pipeline.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::output;
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The log (an .mcap file written by sim, daemon or replay).
    file: PathBuf,
    /// Replay with this config instead of the logged one (another detector, other gains),
    /// and compare the metrics.
    #[arg(long)]
    config: Option<PathBuf>,
    /// End with one JSON object: frames, identical, first_difference, the metrics.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: ReplayArgs) -> Result<ExitCode> {
    let report = flight::replay::replay(&args.file, args.config.as_deref())?;
    output::report(args.json, &report, |out| {
        flight::replay::print_report(out, &report)
    })?;
    // With its own config a replay must reproduce the log: anything else is a failure.
    Ok(output::success_if(
        report.identical || args.config.is_some(),
    ))
}
