//! The subcommands: one file each, holding its clap arguments and its `execute`. Dispatch
//! is one line per subcommand.

use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;

mod bench;
mod calibrate;
mod camera;
#[cfg(feature = "sim")]
mod campaign;
mod config;
mod daemon;
mod detect;
#[cfg(feature = "sim")]
mod faults;
#[cfg(feature = "sim")]
mod hard_set;
mod log;
mod pad;
mod replay;
mod signing;
#[cfg(feature = "sim")]
mod sim;

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Find the pad in image files (or in generated demo scenes): one JSON line per image.
    ///
    /// Each line has image, found, centre_px [x, y], corners_px (template order TL, TR, BR,
    /// BL), width_px, height_px, theta_deg, inliers, ms, and reason/reason_code when the pad
    /// was not found. An image that cannot be read or searched is named on stderr and the
    /// others still run. Exits 0 when every image was searched (found or not), 1 otherwise.
    Detect(detect::DetectArgs),
    /// Write the built-in pad as a PNG, ready to print.
    ///
    /// Print it so that the outer edge of the black border measures the side you give the
    /// detector (pad.side_m in the config, --pad-size-m on the command line). Flat and matte
    /// is best: gloss reflects the sky into the camera.
    Pad(pad::PadArgs),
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
    Calibrate(calibrate::CalibrateArgs),
    /// Measure the detector on the hard set: 640 × 480 scenes with wide-angle distortion,
    /// motion blur, occlusion, camera tilt, harsh light, a small pad and heavy JPEG, and
    /// scenes without the pad (bare, and look-alike targets) where it must find nothing.
    ///
    /// Prints per condition the share found within max(3 px, 2 % of the side), the median
    /// error, the wrong detections and the time per frame; --verbose lists each miss with its
    /// seed. Scenes are reproducible from their seeds (1..=--seeds).
    #[cfg(feature = "sim")]
    HardSet(hard_set::HardSetArgs),
    /// Measure whether this machine keeps up: each benchmark beside a baseline run in the
    /// same process.
    ///
    /// kf_step: the 10-state Kalman filter vs a heap-allocated dynamic-matrix filter;
    /// kf_step_structured: the same model's block-structured filter vs the same baseline.
    /// detect_sift_640, detect_sift_320, detect_orb_640: our detector vs bare OpenCV calls
    /// on the same frame (our overhead). detect_roi_640: searching a window around the
    /// tracked pad vs the full frame. detect_marker_640: the nested marker's search vs the
    /// feature detector on the same frame.
    Bench(bench::BenchArgs),
    /// Fly one simulated landing with the full pipeline in lockstep (deterministic for a seed).
    ///
    /// Prints a live progress line and a summary: landed or not (and why), time, touchdown
    /// error (north, east, total), heading error, tracking error against the ground truth,
    /// detection rate. With --json the summary is the last line, one JSON object.
    #[cfg(feature = "sim")]
    Sim(sim::SimArgs),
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
    Campaign(campaign::CampaignArgs),
    /// The fault-injection campaign: landings with frame drops, latency spikes, a look-alike
    /// pad, occlusions, telemetry dropouts, lost heartbeats, spoofed MAVLink, pilot takeovers
    /// and gusts, each episode logged and read back; prints what the daemon did per fault and
    /// its aborts by cause. Exits 1 when a rule broke (an error, a panic, a touchdown off the
    /// pad without a logged reason, a lost log).
    #[cfg(feature = "sim")]
    Faults(faults::FaultsArgs),
    /// The flight companion: camera frames from iceoryx2 → detect → track → control →
    /// MAVLink to the flight controller (PX4 or ArduPilot).
    ///
    /// Engages only as configured (daemon.engage: when the pilot switches to offboard, or by
    /// asking for offboard itself); never arms unless link.allow_arming says so. A lost link
    /// or a pilot takeover stops commanding at once; stalled frames hold, then abort.
    /// Publishes its observations, tracker state, commands and events on the bus and logs
    /// the run.
    Daemon(daemon::DaemonArgs),
    /// Turns MAVLink 2 signing on: makes a key (--generate) or takes one, hands it to the
    /// disarmed autopilot with SETUP_SIGNING, then reconnects signed and checks that its
    /// messages verify. Then set link.signing_key_file to the key file.
    Signing(signing::SigningArgs),
    /// Capture a camera (V4L2 via OpenCV, or a video file) and publish its frames on
    /// iceoryx2 for the daemon.
    Camera(camera::CameraArgs),
    /// Feed a log's frames and telemetry back through detect → track → control.
    ///
    /// With the logged config every observation, track state and command must come out bit
    /// for bit (the first difference is reported if not); with another config the two runs'
    /// metrics are printed side by side (against the ground truth when the log has it).
    Replay(replay::ReplayArgs),
    /// Look into logs.
    #[command(subcommand)]
    Log(log::LogCommand),
    /// Child side of the frame_transport benchmark (started by `touchdown bench`).
    #[command(hide = true)]
    BenchEcho,
    /// Print the effective configuration (defaults merged with a file) as TOML.
    Config(config::ConfigArgs),
}

/// Runs one subcommand; its exit code on success.
pub fn execute(command: Command) -> Result<ExitCode> {
    match command {
        Command::Detect(args) => detect::execute(args),
        Command::Pad(args) => pad::execute(args),
        Command::Calibrate(args) => calibrate::execute(args),
        #[cfg(feature = "sim")]
        Command::HardSet(args) => hard_set::execute(args),
        Command::Bench(args) => bench::execute(args),
        #[cfg(feature = "sim")]
        Command::Sim(args) => sim::execute(args),
        #[cfg(feature = "sim")]
        Command::Campaign(args) => campaign::execute(args),
        #[cfg(feature = "sim")]
        Command::Faults(args) => faults::execute(args),
        Command::Daemon(args) => daemon::execute(args),
        Command::Signing(args) => signing::execute(args),
        Command::Camera(args) => camera::execute(args),
        Command::Replay(args) => replay::execute(args),
        Command::Log(command) => log::execute(command),
        Command::BenchEcho => bench::echo(),
        Command::Config(args) => config::execute(args),
    }
}
