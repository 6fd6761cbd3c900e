//! `touchdown sim`: one simulated landing in lockstep, or the vehicle as its own process (`--sitl`), or a real autopilot's SITL (`--autopilot`).

use std::path::PathBuf;
use std::process::ExitCode;

use ::config::Config;
use anyhow::{Context, Result};
use clap::Args;

use crate::args::{LogArgs, parse_duration_s, parse_param, parse_positive, parse_time_s};
use crate::output;

#[derive(Args, Debug)]
pub struct SimArgs {
    /// Config file (TOML); see configs/default.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Episode seed: start pose, wind, noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// End with the summary as one JSON object.
    #[arg(long)]
    json: bool,
    /// Software in the loop: run the vehicle as its own process in real time, speaking
    /// MAVLink on UDP where PX4 SITL does and publishing camera frames on iceoryx2, for
    /// `touchdown daemon` (or any PX4 SITL client) to fly.
    #[arg(long)]
    sitl: bool,
    /// SITL: end after this much simulated time, s (default: scenario.timeout_s).
    #[arg(long, requires = "sitl", value_parser = parse_duration_s, allow_negative_numbers = true)]
    timeout: Option<f64>,
    /// SITL: simulated seconds per second (overrides sitl.speed).
    #[arg(long, requires = "sitl", value_parser = parse_positive, allow_negative_numbers = true)]
    speed: Option<f64>,
    /// SITL: address the simulated PX4 listens on (overrides sitl.mavlink.bind).
    #[arg(long, requires = "sitl")]
    mavlink_bind: Option<std::net::SocketAddr>,
    /// SITL: address it sends telemetry to (overrides sitl.mavlink.remote).
    #[arg(long, requires = "sitl")]
    mavlink_remote: Option<std::net::SocketAddr>,
    /// SITL: prefix of the iceoryx2 services (overrides sitl.bus_prefix).
    #[arg(long, requires = "sitl")]
    bus_prefix: Option<String>,
    /// SITL: stop publishing camera frames after this much simulated time, s (a camera
    /// failure, to watch the daemon's failsafes).
    #[arg(long, requires = "sitl", value_parser = parse_time_s, allow_negative_numbers = true)]
    camera_stop_s: Option<f64>,
    /// SITL with a real autopilot (px4 or ardupilot) running its own SITL: no vehicle is
    /// simulated; touchdown renders the camera from the autopilot's ground truth, takes off
    /// to the scenario's start and holds there for the daemon, and scores the landing.
    #[arg(long, requires = "sitl", value_name = "px4|ardupilot")]
    autopilot: Option<mavlink_link::Autopilot>,
    /// --autopilot: the pilot's MAVLink link to it (overrides sitl.autopilot.px4_gcs or
    /// sitl.autopilot.ardupilot): udpin:HOST:PORT or tcp:HOST:PORT.
    #[arg(long, requires = "autopilot", value_name = "URL")]
    fcu: Option<String>,
    /// --autopilot px4: where PX4 SIH's ground truth arrives (overrides
    /// sitl.autopilot.px4_truth).
    #[arg(long, requires = "autopilot", value_name = "URL")]
    truth: Option<String>,
    /// --autopilot: how long the autopilot may refuse to arm, s (overrides
    /// sitl.autopilot.ready_timeout_s).
    #[arg(long, requires = "autopilot", value_parser = parse_duration_s, allow_negative_numbers = true)]
    ready_timeout: Option<f64>,
    /// --autopilot: set a parameter before arming, NAME=VALUE (repeatable; ArduPilot is
    /// rebooted when one changed), e.g. --param PLND_ENABLED=1 --param PLND_TYPE=1.
    #[arg(long = "param", requires = "autopilot", value_name = "NAME=VALUE", value_parser = parse_param)]
    params: Vec<(String, f64)>,
    #[command(flatten)]
    log: LogArgs,
}

pub fn execute(args: SimArgs) -> Result<ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    // Ctrl-C or SIGTERM ends the landing at the next frame (or the SITL run) and still
    // finishes its log.
    let stop = crate::signals::install()?;
    let tag = format!("seed{}", args.seed);
    let summary = if args.sitl {
        let sitl = &mut loaded.config.sitl;
        if let Some(s) = args.speed {
            sitl.speed = s;
        }
        if let Some(a) = args.mavlink_bind {
            sitl.mavlink.bind = a;
        }
        if let Some(a) = args.mavlink_remote {
            sitl.mavlink.remote = a;
        }
        if let Some(p) = args.bus_prefix {
            sitl.bus_prefix = p;
        }
        if let Some(autopilot) = args.autopilot {
            let ap = &mut sitl.autopilot;
            if let Some(url) = args.fcu {
                match autopilot {
                    mavlink_link::Autopilot::Px4 => ap.px4_gcs = url,
                    mavlink_link::Autopilot::ArduPilot => ap.ardupilot = url,
                }
            }
            if let Some(url) = args.truth {
                ap.px4_truth = url;
            }
            if let Some(t) = args.ready_timeout {
                ap.ready_timeout_s = t;
            }
            ap.params.extend(args.params);
            loaded.config.validate().context("command-line overrides")?;
            let options = sitl::autopilot::Options {
                autopilot,
                seed: args.seed,
                timeout_s: args.timeout,
                progress: !args.json,
                log_path: args.log.path(&loaded.config, "sitl", &tag),
                live_port: args.log.live,
            };
            let summary = sitl::autopilot::run(&loaded, &options, &stop)?;
            return print_sim_summary(&summary, args.json);
        }
        let options = sitl::builtin::SitlOptions {
            seed: args.seed,
            timeout_s: args.timeout,
            camera_stop_s: args.camera_stop_s,
            progress: !args.json,
            log_path: args.log.path(&loaded.config, "sitl", &tag),
            live_port: args.log.live,
        };
        sitl::builtin::run(&loaded, &options, &stop)?
    } else {
        let log_path = args.log.path(&loaded.config, "sim", &tag);
        harness::campaign::run_one(
            &loaded,
            args.seed,
            !args.json,
            log_path.as_deref(),
            args.log.live,
            &stop,
        )?
    };
    print_sim_summary(&summary, args.json)
}

fn print_sim_summary(summary: &harness::Summary, json: bool) -> Result<ExitCode> {
    output::report(json, summary, |out| {
        harness::campaign::print_summary(out, summary)
    })?;
    // The whole summary first; then the log's trouble (a full disk) makes the exit non-zero.
    Ok(output::log_incomplete(summary.log_error.as_deref())
        .unwrap_or_else(|| output::success_if(summary.landed)))
}
