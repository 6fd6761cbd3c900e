//! `touchdown hard-set`: the detector on the hard set, per condition.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use ::config::Config;
use anyhow::{Context, Result};
use clap::Args;

#[derive(Args, Debug)]
pub struct HardSetArgs {
    /// Config file (TOML) whose [detector] to measure; the built-in default without it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Scenes per condition.
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    /// List every miss with its seed and reason.
    #[arg(long)]
    verbose: bool,
    /// Write each missed scene here as a PNG (CONDITION-seedN.png).
    #[arg(long)]
    save_misses: Option<PathBuf>,
    /// End with the report as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: HardSetArgs) -> Result<ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    let template = loaded.config.pad.load_template(&loaded.base_dir())?;
    if let Some(dir) = &args.save_misses {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut save_error = None;
    let mut done = 0u64;
    let total = args
        .seeds
        .saturating_mul(tools::hard_set::Condition::ALL.len() as u64);
    let report = tools::hard_set::run(
        &template,
        &loaded.config.detector,
        args.seeds,
        None,
        |case, ok| {
            done += 1;
            if done.is_multiple_of(10) || done == total {
                eprint!("\rhard set: {done}/{total} scenes");
            }
            if let (Some(dir), false) = (&args.save_misses, ok) {
                let path = dir.join(format!("{}-seed{}.png", case.condition.name(), case.seed));
                let saved = detect::scene::scene_mat(&case.scene)
                    .map_err(anyhow::Error::from)
                    .and_then(|m| {
                        opencv::imgcodecs::imwrite_def(&path, &m).map_err(anyhow::Error::from)
                    });
                if let Err(e) = saved {
                    save_error.get_or_insert(format!("cannot write {}: {e:#}", path.display()));
                }
            }
        },
    )?;
    eprintln!();
    if let Some(e) = save_error {
        eprintln!("warning: {e}");
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    tools::hard_set::print_report(&mut out, &report, args.verbose)?;
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&report)?)?;
    }
    Ok(ExitCode::SUCCESS)
}
