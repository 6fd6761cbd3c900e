//! `touchdown camera`: a camera (V4L2) or a video file published on the bus for the daemon.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use ::config::Config;
use anyhow::Result;
use clap::Args;

use crate::args::parse_positive;
use crate::output;

#[derive(Args, Debug)]
pub struct CameraArgs {
    /// V4L2 device (/dev/video0) or a video file.
    #[arg(long, default_value = "/dev/video0")]
    device: String,
    /// Frame size to publish (the config's camera.width_px/height_px when a config is given).
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// Frames per second to ask for (or to play a file at).
    #[arg(long, value_parser = parse_positive, allow_negative_numbers = true)]
    rate_hz: Option<f64>,
    /// Config file: camera size and rate, and daemon.bus_prefix.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Publish BGR instead of gray.
    #[arg(long)]
    bgr: bool,
    /// Stop after this many frames.
    #[arg(long)]
    frames: Option<u64>,
    /// Prefix of the iceoryx2 services.
    #[arg(long)]
    bus_prefix: Option<String>,
    /// End with a JSON summary.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: CameraArgs) -> Result<ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    let camera = loaded.config.camera;
    let options = ::daemon::camera::CameraOptions {
        device: args.device,
        width_px: args.width.unwrap_or(camera.width_px),
        height_px: args.height.unwrap_or(camera.height_px),
        rate_hz: args.rate_hz.unwrap_or(camera.rate_hz),
        gray: !args.bgr,
        max_frames: args.frames,
        bus_prefix: args
            .bus_prefix
            .unwrap_or_else(|| loaded.config.daemon.bus_prefix.clone()),
    };
    let summary = ::daemon::camera::run(&options, &crate::signals::install()?)?;
    output::report(args.json, &summary, |out| {
        writeln!(
            out,
            "published {} frames ({}; {} failed reads)",
            summary.frames, summary.reason, summary.failed_reads
        )
    })?;
    Ok(ExitCode::SUCCESS)
}
