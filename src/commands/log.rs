//! `touchdown log`: what is in a log.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::output;
use anyhow::Result;
use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum LogCommand {
    /// Channels, message counts, duration, the run's summary and config.
    Info {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

pub fn execute(command: LogCommand) -> Result<ExitCode> {
    let LogCommand::Info { file, json } = command;
    let info = flight::replay::info(&file)?;
    output::report(json, &info, |out| flight::replay::print_info(out, &info))?;
    Ok(ExitCode::SUCCESS)
}
