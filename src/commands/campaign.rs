//! `touchdown campaign`: Monte Carlo landings over the scenario's distributions, on all cores.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::args::EpisodesArgs;
use crate::output;
use ::config::Config;
use anyhow::{Result, bail};
use clap::Args;

#[derive(Args, Debug)]
pub struct CampaignArgs {
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of landings (any number: they are flown lazily and streamed to the CSV).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    #[command(flatten)]
    pool: EpisodesArgs,
    /// Folder for the CSV and PNG.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Log every episode (one MCAP file each, under log.dir; off by default: a campaign is
    /// many runs).
    #[arg(long)]
    log_episodes: bool,
    /// Log no episode, whatever log.campaign_episodes says.
    #[arg(long, conflicts_with = "log_episodes")]
    no_log: bool,
    /// End with the statistics as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: CampaignArgs) -> Result<ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // Ctrl-C stops the campaign within a second: the table covers the episodes flown.
    let stop = crate::signals::install()?;
    let workers = args.pool.workers();
    let options = harness::campaign::CampaignOptions {
        episodes: args.episodes,
        seed: args.pool.seed,
        workers,
        out_dir: args.out.clone(),
        progress: !args.json,
        log_episodes: (args.log_episodes || loaded.config.log.campaign_episodes) && !args.no_log,
    };
    let report = harness::campaign::campaign(&loaded, &options, &stop)?;
    output::report(args.json, &report.stats, |out| {
        harness::campaign::print_campaign(out, &report)
    })?;
    // After the table: what could not be written (a full disk), then a non-zero exit.
    for e in &report.stats.output_errors {
        eprintln!("error: {e}");
    }
    if report.workers_still_running {
        // Abandoned episodes are still on their way out: exit handlers (OpenCV's
        // static destructors) must not run under them. Everything is written.
        signal_hook::low_level::exit(i32::from(report.exit_code()));
    }
    Ok(ExitCode::from(report.exit_code()))
}
