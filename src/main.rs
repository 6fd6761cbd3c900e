//! touchdown: vision-based precision landing for multicopters. The binary parses the command
//! line and dispatches to [`commands`]; everything else lives in the library crates (see
//! ARCHITECTURE.md).

use clap::Parser;
use tracing_subscriber::EnvFilter;

mod args;
mod commands;
mod output;
mod signals;

#[derive(Parser, Debug)]
#[command(
    name = "touchdown",
    version,
    about = "Vision-based precision landing for multicopters",
    long_about = "touchdown finds a known landing pad in a downward camera's frames, tracks it, \
                  and flies the vehicle onto it: the flight daemon (daemon, camera) on a \
                  companion computer beside PX4 or ArduPilot, the same pipeline in its \
                  simulator (sim, campaign), and tools for its logs (replay, log info). The \
                  pipeline is deterministic: the same input gives the same output."
)]
struct Cli {
    /// Diagnostics level (error, warn, info, debug, trace); RUST_LOG overrides it.
    #[arg(long, global = true, default_value = "warn")]
    log_level: String,
    #[command(subcommand)]
    command: commands::Command,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let filter = EnvFilter::try_from_default_env()
        .or_else(|_| EnvFilter::try_new(&cli.log_level))
        .unwrap_or_else(|_| EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match commands::execute(cli.command) {
        Ok(code) => code,
        // A reader that stops early (`touchdown detect ... | head`) is not an error.
        Err(err)
            if err
                .downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            std::process::ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::from(output::ERROR)
        }
    }
}
