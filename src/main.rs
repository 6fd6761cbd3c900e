//! touchdown: vision-based precision landing for multicopters.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use detect::{Detector, DetectorKind};
use touchdown::bench::{self, BenchOptions};
use touchdown::config::Config;
use touchdown::detect_cmd::{self, DetectLine, LoadedImage};
use tracing_subscriber::EnvFilter;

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
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Find the pad in image files (or in generated demo scenes): one JSON line per image.
    ///
    /// Each line has image, found, centre_px [x, y], corners_px (template order TL, TR, BR,
    /// BL), width_px, height_px, theta_deg, inliers, ms, and reason/reason_code when the pad
    /// was not found. An image that cannot be read or searched is named on stderr and the
    /// others still run. Exits 0 when every image was searched (found or not), 1 otherwise.
    Detect(DetectArgs),
    /// Write the built-in pad as a PNG, ready to print.
    ///
    /// Print it so that the outer edge of the black border measures the side you give the
    /// detector (pad.side_m in the config, --pad-size-m on the command line). Flat and matte
    /// is best: gloss reflects the sky into the camera.
    Pad(PadArgs),
    /// Calibrate a camera from views of a chessboard (or a ChArUco board, --charuco):
    /// intrinsics and lens distortion, written as the [camera] section of a config.
    ///
    /// Give image files (or quoted patterns like 'calib/*.jpg'), or --device for a live
    /// camera. Reports the RMS reprojection error overall and per view, the views rejected
    /// and why (board not found, blurred), and how much of the image the views cover. Print a
    /// board (OpenCV's 9x6 pattern.png, or any with different counts along its sides), hold
    /// it flat, and fill the whole image with it over 10–20 views, tilted and near the
    /// corners. With --json the last line is one JSON object. Exits 2 on an error (images of
    /// different sizes, too few boards found: each named).
    Calibrate(CalibrateArgs),
    /// Measure the detector on the hard set: 640 × 480 scenes with wide-angle distortion,
    /// motion blur, occlusion, camera tilt, harsh light, a small pad and heavy JPEG, and
    /// scenes without the pad (bare, and look-alike targets) where it must find nothing.
    ///
    /// Prints per condition the share found within max(3 px, 2 % of the side), the median
    /// error, the wrong detections and the time per frame; --verbose lists each miss with its
    /// seed. Scenes are reproducible from their seeds (1..=--seeds).
    #[cfg(feature = "sim")]
    HardSet(HardSetArgs),
    /// Measure whether this machine keeps up: each benchmark beside a baseline run in the
    /// same process.
    ///
    /// kf_step: the 10-state Kalman filter vs a heap-allocated dynamic-matrix filter;
    /// kf_step_structured: the same model's block-structured filter vs the same baseline.
    /// detect_sift_640, detect_sift_320, detect_orb_640: our detector vs bare OpenCV calls
    /// on the same frame (our overhead). detect_roi_640: searching a window around the
    /// tracked pad vs the full frame. detect_marker_640: the nested marker's search vs the
    /// feature detector on the same frame.
    Bench(BenchArgs),
    /// Fly one simulated landing with the full pipeline in lockstep (deterministic for a seed).
    ///
    /// Prints a live progress line and a summary: landed or not (and why), time, touchdown
    /// error (north, east, total), heading error, tracking error against the ground truth,
    /// detection rate. With --json the summary is the last line, one JSON object.
    #[cfg(feature = "sim")]
    Sim(SimArgs),
    /// Monte Carlo: many landings over the scenario's distributions, on all cores.
    ///
    /// Prints a table like the paper's Table III, writes a CSV of every episode and a PNG
    /// (touchdown points over the pad, the error histogram), and lists failed episodes with
    /// their seeds (rerun one with `touchdown sim --seed N`). Episode i uses seed S + i.
    ///
    /// Streams: each episode's CSV row is written and flushed as it finishes (in seed order),
    /// and memory does not grow with --episodes. Ctrl-C (SIGINT) or SIGTERM stops it within
    /// 2 s: the running episodes are not flown (not failures), the table covers those flown,
    /// and the exit code is 130 (143 for SIGTERM); a second Ctrl-C quits at once. Exit 2 when
    /// the CSV or PNG could not be written (after the table), else 0.
    #[cfg(feature = "sim")]
    Campaign(CampaignArgs),
    /// The fault-injection campaign: landings with frame drops, latency spikes, a look-alike
    /// pad, occlusions, telemetry dropouts, lost heartbeats, spoofed MAVLink, pilot takeovers
    /// and gusts, each episode logged and read back; prints what the daemon did per fault and
    /// its aborts by cause. Exits 1 when a rule broke (an error, a panic, a touchdown off the
    /// pad without a logged reason, a lost log).
    #[cfg(feature = "sim")]
    Faults(FaultsArgs),
    /// The flight companion: camera frames from iceoryx2 → detect → track → control →
    /// MAVLink to the flight controller (PX4 or ArduPilot).
    ///
    /// Engages only as configured (daemon.engage: when the pilot switches to offboard, or by
    /// asking for offboard itself); never arms unless link.allow_arming says so. A lost link
    /// or a pilot takeover stops commanding at once; stalled frames hold, then abort.
    /// Publishes its observations, tracker state, commands and events on the bus and logs
    /// the run.
    Daemon(DaemonArgs),
    /// Turns MAVLink 2 signing on: makes a key (--generate) or takes one, hands it to the
    /// disarmed autopilot with SETUP_SIGNING, then reconnects signed and checks that its
    /// messages verify. Then set link.signing_key_file to the key file.
    Signing(SigningArgs),
    /// Capture a camera (V4L2 via OpenCV, or a video file) and publish its frames on
    /// iceoryx2 for the daemon.
    Camera(CameraArgs),
    /// Feed a log's frames and telemetry back through detect → track → control.
    ///
    /// With the logged config every observation, track state and command must come out bit
    /// for bit (the first difference is reported if not); with another config the two runs'
    /// metrics are printed side by side (against the ground truth when the log has it).
    Replay(ReplayArgs),
    /// Look into logs.
    #[command(subcommand)]
    Log(LogCommand),
    /// Child side of the frame_transport benchmark (started by `touchdown bench`).
    #[command(hide = true)]
    BenchEcho,
    /// Print the effective configuration (defaults merged with a file) as TOML.
    Config {
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Args, Debug)]
struct DetectArgs {
    /// Config file (TOML); see configs/default.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Pad image to look for (overrides pad.template; default: the built-in pad).
    #[arg(long)]
    template: Option<PathBuf>,
    /// Side of the pad in metres (overrides pad.side_m).
    #[arg(long)]
    pad_size_m: Option<f64>,
    /// Feature detector (overrides detector.kind).
    #[arg(long, value_parser = parse_kind)]
    detector: Option<DetectorKind>,
    /// Run on generated scenes with known ground truth instead of files.
    #[arg(long)]
    demo: bool,
    /// Also write each image with the detection drawn on it into this folder.
    #[arg(long)]
    save: Option<PathBuf>,
    /// Images (PNG, JPEG, anything OpenCV reads).
    images: Vec<PathBuf>,
}

fn parse_kind(s: &str) -> Result<DetectorKind, String> {
    s.parse()
}

/// A duration on the command line, s: a positive finite number (NaN or infinity would mean
/// "never", a negative one "at once": neither is what anyone types on purpose).
fn parse_duration_s(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a duration: give a positive number of seconds"
        )),
    }
}

/// A time from the start, s: finite and not negative.
fn parse_time_s(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a time: give a number of seconds, 0 or more"
        )),
    }
}

/// A rate or a factor: a positive finite number.
fn parse_positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{s}` is not a positive number")),
    }
}

fn parse_param(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected NAME=VALUE"))?;
    let value: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: `{value}` is not a number"))?;
    Ok((name.trim().to_string(), value))
}

#[derive(Args, Debug)]
struct PadArgs {
    /// Where to write the PNG.
    #[arg(long)]
    out: PathBuf,
    /// Side of the pad image in pixels.
    #[arg(long, default_value_t = 2048)]
    pixels: u32,
    /// White margin around the pad, pixels (cut or leave it; it is not part of the pad).
    #[arg(long, default_value_t = 0)]
    margin_px: u32,
    /// Config file (TOML): its [pad] side and nested [pad.marker], if it has one, are printed.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct HardSetArgs {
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

#[derive(Args, Debug)]
struct CalibrateArgs {
    /// Inner corners of the board, COLUMNSxROWS (where four squares meet), like 9x6; with
    /// --charuco, its squares, like 7x5.
    #[arg(long)]
    board: touchdown::calibrate_cmd::BoardSize,
    /// Side of one square, m (sets the scale of the views' poses, not the intrinsics).
    #[arg(long)]
    square_m: f64,
    /// A ChArUco board with markers of this dictionary (like 4x4_50; OpenCV's CharucoBoard
    /// layout) instead of a chessboard: views may show part of it.
    #[arg(long, requires = "marker_m")]
    charuco: Option<detect::MarkerDictionary>,
    /// With --charuco: side of one marker, m.
    #[arg(long, requires = "charuco")]
    marker_m: Option<f64>,
    /// Images of the board (files or quoted patterns).
    images: Vec<String>,
    /// Calibrate from a live camera instead (/dev/video0; needs the video-file feature).
    #[arg(long, conflicts_with = "images")]
    device: Option<String>,
    /// With --device: views to collect.
    #[arg(long, default_value_t = 20)]
    views: usize,
    /// With --device: save the accepted views here as PNGs.
    #[arg(long)]
    save: Option<PathBuf>,
    /// Reject views whose edges are wider than this, px (10–90 % rise; OpenCV advises < 3).
    #[arg(long, default_value_t = 4.0)]
    max_edge_px: f64,
    /// Write the [camera] section to this file as well as printing it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// End with the result as one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct SimArgs {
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

/// Where the run's MCAP log goes.
#[derive(Args, Debug, Clone)]
struct LogArgs {
    /// Do not write a log.
    #[arg(long)]
    no_log: bool,
    /// Write the log here (default: log.dir/<run>-<seed or time>.mcap).
    #[arg(long, conflicts_with = "no_log")]
    log: Option<PathBuf>,
    /// Also show the run live in Foxglove: a WebSocket server on localhost:PORT (default
    /// 8765); open ws://localhost:PORT in Foxglove with configs/foxglove-layout.json.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765", conflicts_with = "no_log")]
    live: Option<u16>,
}

impl LogArgs {
    fn path(&self, config: &Config, what: &str, tag: &str) -> Option<PathBuf> {
        if self.no_log || (!config.log.enabled && self.log.is_none()) {
            return None;
        }
        Some(
            self.log
                .clone()
                .unwrap_or_else(|| config.log.path_for(what, tag)),
        )
    }
}

#[derive(Args, Debug)]
struct SigningArgs {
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

#[derive(Args, Debug)]
struct DaemonArgs {
    /// Config file (TOML); see configs/odroid.toml for a flight setup.
    #[arg(long)]
    config: Option<PathBuf>,
    /// MAVLink connection (overrides link.url): udpin:HOST:PORT, udpout:HOST:PORT,
    /// serial:DEVICE:BAUD.
    #[arg(long)]
    link: Option<String>,
    /// Prefix of the iceoryx2 services (overrides daemon.bus_prefix).
    #[arg(long)]
    bus_prefix: Option<String>,
    /// Exit after one landing (or abort, or yield) instead of waiting for the next flight.
    #[arg(long)]
    once: bool,
    /// Exit after this many seconds.
    #[arg(long, value_parser = parse_duration_s, allow_negative_numbers = true)]
    timeout: Option<f64>,
    /// End with the run's summary as one JSON object.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    log: LogArgs,
}

#[derive(Args, Debug)]
struct CameraArgs {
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

#[derive(Args, Debug)]
struct ReplayArgs {
    /// The log (an .mcap file written by sim, daemon or replay).
    file: PathBuf,
    /// Replay with this config instead of the logged one (another detector, other gains),
    /// and compare the metrics.
    #[arg(long)]
    config: Option<PathBuf>,
    /// End with one JSON object: frames, identical, first_difference, the metrics.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand, Debug)]
enum LogCommand {
    /// Channels, message counts, duration, the run's summary and config.
    Info {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

#[cfg(feature = "sim")]
#[derive(Args, Debug)]
struct FaultsArgs {
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of landings.
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Folder for the episodes' records (faults-seed<S>-n<N>.jsonl) and, while they are
    /// checked, their logs.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// End with the table as one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct CampaignArgs {
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of landings (any number: they are flown lazily and streamed to the CSV).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    workers: Option<usize>,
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

#[derive(Args, Debug)]
struct BenchArgs {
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

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let filter = EnvFilter::try_from_default_env()
        .or_else(|_| EnvFilter::try_new(&cli.log_level))
        .unwrap_or_else(|_| EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match run(cli.command) {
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
            std::process::ExitCode::from(2)
        }
    }
}

#[cfg(feature = "sim")]
fn run_hard_set(args: HardSetArgs) -> Result<std::process::ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    let template = loaded.config.pad.load_template(&loaded.base_dir())?;
    if let Some(dir) = &args.save_misses {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut save_error = None;
    let mut done = 0u64;
    let total = args
        .seeds
        .saturating_mul(touchdown::hard_set::Condition::ALL.len() as u64);
    let report = touchdown::hard_cmd::run(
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
    touchdown::hard_cmd::print_report(&mut out, &report, args.verbose)?;
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&report)?)?;
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn run_calibrate(args: CalibrateArgs) -> Result<std::process::ExitCode> {
    use touchdown::calibrate_cmd as cal;
    let kind = match (args.charuco, args.marker_m) {
        (Some(dictionary), Some(marker_m)) => cal::BoardKind::Charuco {
            dictionary,
            marker_m,
        },
        _ => cal::BoardKind::Chessboard,
    };
    let options = cal::CalibrateOptions {
        board: args.board,
        square_m: args.square_m,
        kind,
        max_edge_px: args.max_edge_px,
    };
    let calibration = match &args.device {
        #[cfg(feature = "video-file")]
        Some(device) => cal::calibrate_device(
            device,
            args.views,
            args.save.as_deref(),
            &options,
            &mut std::io::stderr(),
        )?,
        #[cfg(not(feature = "video-file"))]
        Some(_) => bail!("--device needs a build with the video-file feature (OpenCV's videoio)"),
        None => {
            if args.images.is_empty() {
                bail!("give images of the chessboard, or --device for a live camera");
            }
            cal::calibrate_files(&cal::expand_inputs(&args.images)?, &options)?
        }
    };
    let section = calibration.camera_toml();
    if let Some(path) = &args.out {
        std::fs::write(path, &section)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    calibration.write_report(&mut out)?;
    writeln!(out)?;
    write!(out, "{section}")?;
    if args.json {
        writeln!(out, "{}", calibration.json())?;
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn run(command: Command) -> Result<std::process::ExitCode> {
    match command {
        Command::Detect(args) => run_detect(args),
        Command::Pad(args) => {
            let loaded = Config::load(args.config.as_deref())?;
            let pad = &loaded.config.pad;
            if pad.template.is_some() {
                eprintln!(
                    "note: the config's pad.template is an image of your own pad; this prints \
                     the built-in pad"
                );
            }
            let marker = pad
                .marker
                .as_ref()
                .map(detect::MarkerPattern::new)
                .transpose()?;
            let side_px = touchdown::pad_cmd::write_pad(
                &args.out,
                args.pixels,
                args.margin_px,
                marker.as_ref(),
            )?;
            let margin = if args.margin_px > 0 {
                format!(
                    ": the pad {} px and a white margin of {} px around it",
                    args.pixels, args.margin_px
                )
            } else {
                String::new()
            };
            eprintln!(
                "wrote {} ({side_px} × {side_px} px{margin}). Print it so the black square's outer edge measures {} m (pad.side_m).",
                args.out.display(),
                pad.side_m,
            );
            if let Some(m) = &pad.marker {
                eprintln!(
                    "its centre holds marker {} of {} ({} × {} cells), {:.1} cm a side when printed at that size",
                    m.id,
                    m.dictionary.name(),
                    marker.as_ref().map_or(0, |p| p.cells()),
                    marker.as_ref().map_or(0, |p| p.cells()),
                    m.side_frac * pad.side_m * 100.0
                );
            }
            Ok(std::process::ExitCode::SUCCESS)
        }
        Command::Calibrate(args) => run_calibrate(args),
        #[cfg(feature = "sim")]
        Command::HardSet(args) => run_hard_set(args),
        Command::Bench(args) => run_bench(args),
        #[cfg(feature = "sim")]
        Command::Sim(args) => run_sim(args),
        Command::Daemon(args) => run_daemon(args),
        Command::Signing(args) => {
            let mut loaded = Config::load(args.config.as_deref())?;
            if let Some(url) = args.link {
                loaded.config.link.url = url;
            }
            let report = touchdown::signing_cmd::setup(
                &loaded.config.link,
                &touchdown::signing_cmd::SigningOptions {
                    key_file: args.key_file,
                    generate: args.generate,
                    timeout_s: args.timeout,
                },
            )?;
            let stdout = std::io::stdout();
            let mut out = stdout.lock();
            if args.json {
                writeln!(out, "{}", serde_json::to_string(&report)?)?;
            } else {
                writeln!(
                    out,
                    "signing is on: {} verified {} signed messages with {}{}.\nNow set in [link]: signing_key_file = \"{}\"",
                    report.autopilot,
                    report.signed_messages_verified,
                    report.key_file.display(),
                    if report.generated { " (a new key)" } else { "" },
                    report.key_file.display()
                )?;
            }
            Ok(std::process::ExitCode::SUCCESS)
        }
        Command::Camera(args) => run_camera(args),
        Command::Replay(args) => {
            let report = touchdown::replay::replay(&args.file, args.config.as_deref())?;
            let stdout = std::io::stdout();
            let mut out = stdout.lock();
            if args.json {
                writeln!(out, "{}", serde_json::to_string(&report)?)?;
            } else {
                touchdown::replay::print_report(&mut out, &report)?;
            }
            // With its own config a replay must reproduce the log: anything else is a failure.
            Ok(if report.identical || args.config.is_some() {
                std::process::ExitCode::SUCCESS
            } else {
                std::process::ExitCode::FAILURE
            })
        }
        Command::Log(LogCommand::Info { file, json }) => {
            let info = touchdown::replay::info(&file)?;
            let stdout = std::io::stdout();
            let mut out = stdout.lock();
            if json {
                writeln!(out, "{}", serde_json::to_string(&info)?)?;
            } else {
                touchdown::replay::print_info(&mut out, &info)?;
            }
            Ok(std::process::ExitCode::SUCCESS)
        }
        Command::BenchEcho => {
            touchdown::bench::frame_echo()?;
            Ok(std::process::ExitCode::SUCCESS)
        }
        #[cfg(feature = "sim")]
        Command::Campaign(args) => {
            let loaded = Config::load(args.config.as_deref())?;
            if args.episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            // Ctrl-C stops the campaign within a second: the table covers the episodes flown.
            touchdown::episode::watch_signals()?;
            let workers = args
                .workers
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let options = touchdown::sim_cmd::CampaignOptions {
                episodes: args.episodes,
                seed: args.seed,
                workers,
                out_dir: args.out.clone(),
                progress: !args.json,
                log_episodes: (args.log_episodes || loaded.config.log.campaign_episodes)
                    && !args.no_log,
            };
            let report = touchdown::sim_cmd::campaign(&loaded, &options)?;
            let stdout = std::io::stdout();
            let mut out = stdout.lock();
            if args.json {
                writeln!(out, "{}", serde_json::to_string(&report.stats)?)?;
            } else {
                touchdown::sim_cmd::print_campaign(&mut out, &report)?;
            }
            out.flush()?;
            // After the table: what could not be written (a full disk), then a non-zero exit.
            for e in &report.stats.output_errors {
                eprintln!("error: {e}");
            }
            if report.workers_still_running {
                // Abandoned episodes are still on their way out: exit handlers (OpenCV's
                // static destructors) must not run under them. Everything is written.
                out.flush()?;
                signal_hook::low_level::exit(i32::from(report.exit_code()));
            }
            Ok(std::process::ExitCode::from(report.exit_code()))
        }
        #[cfg(feature = "sim")]
        Command::Faults(args) => run_faults(args),
        Command::Config { config } => {
            let loaded = Config::load(config.as_deref())?;
            write!(std::io::stdout().lock(), "{}", loaded.config.to_toml()?)?;
            Ok(std::process::ExitCode::SUCCESS)
        }
    }
}

#[cfg(feature = "sim")]
fn run_sim(args: SimArgs) -> Result<std::process::ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if !args.sitl {
        // Ctrl-C or SIGTERM ends the landing at the next frame and still finishes its log.
        touchdown::episode::watch_signals()?;
    }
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
            let options = touchdown::autopilot_sitl::Options {
                autopilot,
                seed: args.seed,
                timeout_s: args.timeout,
                progress: !args.json,
                log_path: args.log.path(&loaded.config, "sitl", &tag),
                live_port: args.log.live,
            };
            let summary = touchdown::autopilot_sitl::run(&loaded, &options)?;
            return print_sim_summary(&summary, args.json);
        }
        let options = touchdown::sitl::SitlOptions {
            seed: args.seed,
            timeout_s: args.timeout,
            camera_stop_s: args.camera_stop_s,
            progress: !args.json,
            log_path: args.log.path(&loaded.config, "sitl", &tag),
            live_port: args.log.live,
        };
        touchdown::sitl::run(&loaded, &options)?
    } else {
        let log_path = args.log.path(&loaded.config, "sim", &tag);
        touchdown::sim_cmd::run_one(
            &loaded,
            args.seed,
            !args.json,
            log_path.as_deref(),
            args.log.live,
        )?
    };
    print_sim_summary(&summary, args.json)
}

#[cfg(feature = "sim")]
fn print_sim_summary(
    summary: &touchdown::episode::Summary,
    json: bool,
) -> Result<std::process::ExitCode> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if json {
        writeln!(out, "{}", serde_json::to_string(summary)?)?;
    } else {
        touchdown::sim_cmd::print_summary(&mut out, summary)?;
    }
    out.flush()?;
    // The whole summary first; then the log's trouble (a full disk) makes the exit non-zero.
    if let Some(e) = &summary.log_error {
        eprintln!("error: the log is incomplete: {e}");
        return Ok(std::process::ExitCode::from(2));
    }
    Ok(if summary.landed {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::FAILURE
    })
}

fn run_daemon(args: DaemonArgs) -> Result<std::process::ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if let Some(url) = args.link {
        loaded.config.link.url = url;
    }
    if let Some(p) = args.bus_prefix {
        loaded.config.daemon.bus_prefix = p;
    }
    loaded.config.validate().context("command-line overrides")?;
    let options = touchdown::daemon::DaemonOptions {
        once: args.once,
        timeout_s: args.timeout,
        log_path: args.log.path(&loaded.config, "daemon", &unique_tag()),
        live_port: args.log.live,
    };
    let summary = touchdown::daemon::run(&loaded, &options)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&summary)?)?;
    } else {
        touchdown::daemon::print_summary(&mut out, &summary)?;
    }
    out.flush()?;
    // The whole summary first; then the log's trouble (a full disk) makes the exit non-zero.
    if let Some(e) = &summary.log_error {
        eprintln!("error: the log is incomplete: {e}");
        return Ok(std::process::ExitCode::from(2));
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn run_camera(args: CameraArgs) -> Result<std::process::ExitCode> {
    let loaded = Config::load(args.config.as_deref())?;
    let camera = loaded.config.camera;
    let options = touchdown::camera_cmd::CameraOptions {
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
    let summary = touchdown::camera_cmd::run(&options)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&summary)?)?;
    } else {
        writeln!(
            out,
            "published {} frames ({}; {} failed reads)",
            summary.frames, summary.reason, summary.failed_reads
        )?;
    }
    Ok(std::process::ExitCode::SUCCESS)
}

/// A log name for runs without a seed: the process id and the wall-clock time (the file name
/// only; nothing in the pipeline reads the clock).
fn unique_tag() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    format!("{secs}-{}", std::process::id())
}

fn run_detect(args: DetectArgs) -> Result<std::process::ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if let Some(t) = args.template {
        // A path on the command line is relative to where the user is, not to the config.
        loaded.config.pad.template = Some(std::path::absolute(&t).unwrap_or(t));
    }
    if let Some(s) = args.pad_size_m {
        loaded.config.pad.side_m = s;
    }
    if let Some(k) = args.detector {
        loaded.config.detector.kind = k;
    }
    loaded.config.validate().context("command-line overrides")?;
    if args.demo != args.images.is_empty() {
        bail!("give either image files or --demo");
    }
    let template = loaded.config.pad.load_template(&loaded.base_dir())?;
    let mut detector = Detector::new(&template, loaded.config.detector.clone())?
        .with_lens(&loaded.config.camera)?;
    if let Some(dir) = &args.save {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut failed = 0usize;
    let mut summary = DemoSummary::default();
    let emit = |out: &mut std::io::StdoutLock<'_>, line: &DetectLine| -> Result<()> {
        writeln!(out, "{}", serde_json::to_string(line)?)?;
        Ok(())
    };
    if args.demo {
        for (name, scene) in detect_cmd::demo_scenes()? {
            let frame = scene.frame()?;
            let (d, ms) = detect_cmd::detect_timed(&mut detector, &frame)?;
            let mut line = DetectLine::from_detection(name.clone(), &d, ms);
            line.truth_centre_px = scene.centre_px;
            if let (Some(t), Some(c)) = (scene.centre_px, line.centre_px) {
                line.centre_error_px = Some((c[0] - t[0]).hypot(c[1] - t[1]));
            }
            summary.add(&line, scene.centre_px.is_some());
            emit(&mut out, &line)?;
            if let Some(dir) = &args.save {
                let mat = detect::scene::scene_mat(&scene)?;
                let path = detect_cmd::annotated_path(dir, &name);
                detect_cmd::write_image(&path, &detect_cmd::annotate(&mat, &line)?)?;
            }
        }
        summary.print();
        return Ok(if summary.all_right() {
            std::process::ExitCode::SUCCESS
        } else {
            std::process::ExitCode::FAILURE
        });
    }
    for path in &args.images {
        let name = path.display().to_string();
        // Keep going: one bad file (unreadable, too large, one OpenCV fails on) must not lose
        // the results of the others. Each failure names its image.
        let detected = LoadedImage::read(path).and_then(|image| {
            let (d, ms) = image
                .frame()
                .and_then(|frame| detect_cmd::detect_timed(&mut detector, &frame))
                .with_context(|| format!("image {name}"))?;
            Ok((image, DetectLine::from_detection(name.clone(), &d, ms)))
        });
        let (image, line) = match detected {
            Ok(done) => done,
            Err(e) => {
                eprintln!("error: {e:#}");
                failed += 1;
                continue;
            }
        };
        emit(&mut out, &line)?;
        if let Some(dir) = &args.save {
            let target = detect_cmd::annotated_path(dir, &name);
            let saved = detect_cmd::annotate(image.mat(), &line)
                .and_then(|annotated| detect_cmd::write_image(&target, &annotated))
                .with_context(|| format!("image {name}: saving the annotated copy"));
            if let Err(e) = saved {
                eprintln!("error: {e:#}");
                failed += 1;
            }
        }
    }
    if failed > 0 {
        eprintln!(
            "{failed} of {} images failed (named above); the others are on stdout",
            args.images.len()
        );
        return Ok(std::process::ExitCode::FAILURE);
    }
    Ok(std::process::ExitCode::SUCCESS)
}

/// What `touchdown detect --demo` prints at the end, for a person.
#[derive(Default)]
struct DemoSummary {
    with_pad: usize,
    found: usize,
    worst_error_px: f64,
    without_pad: usize,
    rejected: usize,
}

impl DemoSummary {
    fn add(&mut self, line: &DetectLine, has_pad: bool) {
        if has_pad {
            self.with_pad += 1;
            if let Some(e) = line.centre_error_px {
                self.found += 1;
                self.worst_error_px = self.worst_error_px.max(e);
            }
        } else {
            self.without_pad += 1;
            self.rejected += usize::from(!line.found);
        }
    }
    fn all_right(&self) -> bool {
        self.found == self.with_pad && self.rejected == self.without_pad
    }
    fn print(&self) {
        eprintln!(
            "demo: found {}/{} pads (worst centre error {:.2} px); rejected {}/{} scenes without the pad (a mirrored print, bare grass)",
            self.found, self.with_pad, self.worst_error_px, self.rejected, self.without_pad
        );
    }
}

fn run_bench(args: BenchArgs) -> Result<std::process::ExitCode> {
    if args.board {
        let loaded = Config::load(args.config.as_deref())?;
        let template = loaded.config.pad.load_template(&loaded.base_dir())?;
        // Four times the detection benchmarks' frames: a descent with its misses.
        let frames = args.frames.max(1) * 4;
        let report = touchdown::bench_board::run(&loaded.config, &template, frames)?;
        let stdout = std::io::stdout();
        let mut out = stdout.lock();
        if args.json {
            writeln!(out, "{}", serde_json::to_string(&report)?)?;
        } else {
            touchdown::bench_board::print(&mut out, &report)?;
        }
        return Ok(if report.results.iter().all(|r| r.keeps_up) {
            std::process::ExitCode::SUCCESS
        } else {
            std::process::ExitCode::FAILURE
        });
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
    Ok(std::process::ExitCode::SUCCESS)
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

#[cfg(feature = "sim")]
fn run_faults(args: FaultsArgs) -> Result<std::process::ExitCode> {
    let mut loaded = Config::load(args.config.as_deref())?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // Every episode is logged and read back; one frame a second keeps the logs small.
    loaded.config.log.record.image_every_n = loaded.config.log.record.image_every_n.max(30);
    touchdown::episode::watch_signals()?;
    let workers = args
        .workers
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let records = args
        .out
        .join(format!("faults-seed{}-n{}.jsonl", args.seed, args.episodes));
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(&records)
            .with_context(|| format!("cannot write {}", records.display()))?,
    );
    let log_dir = args.out.join(format!("faults-logs-{}", std::process::id()));
    let report = touchdown::faults::campaign(
        &loaded,
        args.episodes,
        args.seed,
        workers,
        &log_dir,
        Some(&mut file),
        !args.json,
    );
    let _ = std::fs::remove_dir_all(&log_dir);
    let report = report?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&report)?)?;
    } else {
        report.print(&mut out)?;
        writeln!(out, "every episode: {}", records.display())?;
    }
    Ok(
        if report.broken_seeds.is_empty() && report.episodes == args.episodes {
            std::process::ExitCode::SUCCESS
        } else {
            std::process::ExitCode::FAILURE
        },
    )
}
