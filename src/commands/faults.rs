//! `touchdown faults`: the fault-injection campaign in lockstep.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::args::EpisodesArgs;
use crate::output;
use ::config::Config;
use anyhow::{Context, Result, bail};
use clap::Args;

#[derive(Args, Debug)]
pub struct FaultsArgs {
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of landings.
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    #[command(flatten)]
    pool: EpisodesArgs,
    /// Folder for the episodes' records (faults-seed<S>-n<N>.jsonl) and, while they are
    /// checked, their logs.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// End with the table as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: FaultsArgs) -> Result<ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // Every episode is logged and read back; one frame a second keeps the logs small.
    loaded.config.log.record.image_every_n = loaded.config.log.record.image_every_n.max(30);
    let stop = crate::signals::install()?;
    let workers = args.pool.workers();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let records = args.out.join(format!(
        "faults-seed{}-n{}.jsonl",
        args.pool.seed, args.episodes
    ));
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(&records)
            .with_context(|| format!("cannot write {}", records.display()))?,
    );
    let log_dir = args.out.join(format!("faults-logs-{}", std::process::id()));
    let options = harness::faults::FaultCampaignOptions {
        episodes: args.episodes,
        seed: args.pool.seed,
        workers,
        log_dir: log_dir.clone(),
        progress: !args.json,
    };
    let report = harness::faults::campaign(&loaded, &options, Some(&mut file), &stop);
    let _ = std::fs::remove_dir_all(&log_dir);
    let report = report?;
    output::report(args.json, &report, |out| {
        report.print(out)?;
        writeln!(out, "every episode: {}", records.display())?;
        anyhow::Ok(())
    })?;
    Ok(output::success_if(
        report.broken_seeds.is_empty() && report.episodes == args.episodes,
    ))
}
