//! `touchdown log`: what is in a log.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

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
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if json {
        writeln!(out, "{}", serde_json::to_string(&info)?)?;
    } else {
        flight::replay::print_info(&mut out, &info)?;
    }
    Ok(ExitCode::SUCCESS)
}
