//! `touchdown config`: the effective configuration (defaults merged with a file) as TOML.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use ::config::Config;
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct ConfigArgs {
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn execute(args: ConfigArgs) -> Result<ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    write!(std::io::stdout().lock(), "{}", loaded.config.to_toml()?)?;
    Ok(ExitCode::SUCCESS)
}
