//! `touchdown signing`: MAVLink 2 signing set up on the autopilot.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::output;
use ::config::Config;
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct SigningArgs {
    /// Config file (its [link] section: url, ids).
    #[arg(long)]
    config: Option<PathBuf>,
    /// MAVLink connection (overrides link.url). Set signing up over a secure link (USB).
    #[arg(long)]
    link: Option<String>,
    /// The key: 64 hexadecimal characters in a file.
    #[arg(long)]
    key_file: PathBuf,
    /// Make a new random key at --key-file (never overwrites one).
    #[arg(long)]
    generate: bool,
    /// How long to wait for the flight controller at each step, s.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    /// End with the result as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: SigningArgs) -> Result<ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if let Some(url) = args.link {
        loaded.config.link.url = url;
    }
    let report = ::daemon::signing::setup(
        &loaded.config.link,
        &::daemon::signing::SigningOptions {
            key_file: args.key_file,
            generate: args.generate,
            timeout_s: args.timeout,
        },
    )?;
    output::report(args.json, &report, |out| {
        writeln!(
            out,
            "signing is on: {} verified {} signed messages with {}{}.\nNow set in [link]: signing_key_file = \"{}\"",
            report.autopilot,
            report.signed_messages_verified,
            report.key_file.display(),
            if report.generated { " (a new key)" } else { "" },
            report.key_file.display()
        )
    })?;
    Ok(ExitCode::SUCCESS)
}
