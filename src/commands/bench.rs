//! `touchdown bench`: each benchmark beside a baseline run in the same process, and the board check.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::output;
use ::config::Config;
use anyhow::{Context, Result};
use clap::Args;
use tools::bench::{self, BenchOptions};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// One JSON object per benchmark instead of a table.
    #[arg(long)]
    json: bool,
    /// Frames per detection benchmark.
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// OpenCV worker threads (default: OpenCV's choice, usually one per core).
    #[arg(long)]
    threads: Option<i32>,
    /// Will this board keep up? The daemon's frame path over a rendered descent at 320×240
    /// and 640×480 on one core (one OpenCV thread): frames per second, the headroom over
    /// camera.rate_hz, and memory. Run it on the flight build, with the flight config.
    #[arg(long, conflicts_with_all = ["names", "threads"])]
    board: bool,
    /// Config whose camera rate, pad template and detector the board check uses.
    #[arg(long, requires = "board")]
    config: Option<PathBuf>,
    /// Benchmarks to run (default: all).
    names: Vec<String>,
}

pub fn execute(args: BenchArgs) -> Result<ExitCode> {
    if args.board {
        let loaded = Config::load(args.config.as_deref())?;
        let template = loaded.config.pad.load_template(&loaded.base_dir())?;
        // Four times the detection benchmarks' frames: a descent with its misses.
        let frames = args.frames.max(1) * 4;
        let report = tools::bench::board::run(&loaded.config, &template, frames)?;
        output::report(args.json, &report, |out| {
            tools::bench::board::print(out, &report)
        })?;
        return Ok(output::success_if(
            report.results.iter().all(|r| r.keeps_up),
        ));
    }
    if let Some(n) = args.threads {
        opencv::core::set_num_threads(n).context("setting OpenCV threads")?;
    }
    let threads = opencv::core::get_num_threads().unwrap_or(-1);
    let options = BenchOptions {
        frames: args.frames.max(1),
        progress: !args.json,
        ..BenchOptions::default()
    };
    let results = bench::run(&args.names, &options)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        for r in &results {
            writeln!(out, "{}", serde_json::to_string(r)?)?;
        }
    } else {
        writeln!(out, "OpenCV threads: {threads}")?;
        writeln!(
            out,
            "{:<16} {:>12} {:>12} {:>7}  notes",
            "benchmark", "ours", "baseline", "ratio"
        )?;
        for r in &results {
            writeln!(
                out,
                "{:<16} {:>12} {:>12} {:>7.3}  {}",
                r.name,
                human_ns(r.median_ns),
                human_ns(r.baseline_median_ns),
                r.ratio,
                r.note.as_deref().unwrap_or("")
            )?;
            writeln!(out, "{:<16} baseline: {}", "", r.baseline)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn human_ns(ns: f64) -> String {
    if ns < 1e3 {
        format!("{ns:.0} ns")
    } else if ns < 1e6 {
        format!("{:.2} µs", ns / 1e3)
    } else {
        format!("{:.2} ms", ns / 1e6)
    }
}

/// The hidden child side of the frame_transport benchmark.
pub fn echo() -> Result<ExitCode> {
    tools::bench::frame_echo()?;
    Ok(ExitCode::SUCCESS)
}
