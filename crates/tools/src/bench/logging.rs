//! `touchdown bench record_overhead`: the control loop's step with and without logging.
//!
//! Two copies of one lockstep landing (same seed: the same frames, the same pipeline work) fly
//! side by side, step for step. One logs every frame as `touchdown sim` does (the raw 640×480
//! image, the pipeline's records, the ground truth and the pose), the other logs nothing. A
//! step's time is what the control thread spends on a frame: `Pipeline::on_frame` plus, for
//! the logged copy, `RunLog::frame` and `RunLog::truth`. Rendering (the camera's job) and the
//! physics are left out of it, so the ratio is the overhead on the loop itself. The steps are
//! timed back to back, alternating which copy goes first, not at the 10 Hz pace: the writer
//! thread (zstd, the file) then has ten times the work it has in flight, on the same two cores.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use detect::{Frame, PadTemplate};
use indicatif::ProgressBar;
use msgs::{Command, Phase, PixelFormat};
use record::{ImageEncoding, RecordConfig};
use render::Renderer;
use sim::{FlightMode, Simulator};

use config::Config;
use config::scenario::Episode;
use flight::pipeline::{FrameInput, Pipeline};
use flight::runlog::{self, RunLog};
use flight::stats::median;
use harness::episode;

use super::result::BenchResult;

/// Setpoints per camera frame, as the lockstep runner streams them.
const STREAM_SUBSTEPS: u32 = 2;
/// Each new landing's times start this far after the last one's, so the log's times only grow.
const LANDING_SPACING_NS: u64 = 1_000_000_000_000;

/// One lockstep landing: renderer, pipeline, simulated vehicle.
struct Flight {
    episode: Episode,
    pipeline: Pipeline,
    renderer: Renderer,
    vehicle: Simulator,
    pixels: Vec<u8>,
    sequence: u64,
    max_frames: u64,
    /// One camera period, s.
    frame_dt_s: f64,
    command: Command,
    offboard_requested: bool,
    t_offset_ns: u64,
}

/// What one step took.
struct Step {
    /// The control thread's share: pipeline, plus logging when on, ns.
    control_ns: f64,
    /// Of `control_ns`, the log calls alone, ns (0 without a log).
    log_ns: f64,
    /// Rendering the frame, ns (not part of the control step).
    render_ns: f64,
    /// The landing is over (landed, aborted, yielded or timed out).
    ended: bool,
}

impl Flight {
    fn new(config: &Config, template: &PadTemplate, seed: u64, t_offset_ns: u64) -> Result<Self> {
        let episode = config.scenario.sample(seed);
        let camera = config.camera;
        Ok(Self {
            pipeline: Pipeline::new(config, template)?,
            renderer: episode::renderer_for(config, template)?,
            vehicle: episode::start_vehicle(config, &episode)?,
            episode,
            pixels: vec![0; camera.width_px as usize * camera.height_px as usize],
            sequence: 0,
            max_frames: (config.scenario.timeout_s * camera.rate_hz).ceil() as u64,
            frame_dt_s: 1.0 / camera.rate_hz,
            command: Command::STOP,
            offboard_requested: false,
            t_offset_ns,
        })
    }

    fn step(&mut self, config: &Config, log: Option<&mut RunLog>) -> Result<Step> {
        let camera = config.camera;
        let (w, h) = (camera.width_px, camera.height_px);
        let t_ns = self.vehicle.time_ns();
        let state = self.vehicle.state();
        let pad = self.episode.pad_at(t_ns as f64 * 1e-9);
        let view = episode::view_of(&camera, &state, &pad);
        let started = Instant::now();
        let rendered = self
            .renderer
            .render(&view, self.sequence, &mut self.pixels, w as usize)?;
        let render_ns = started.elapsed().as_nanos() as f64;
        let mut truth = episode::truth_of(
            self.sequence,
            &state,
            &pad,
            &rendered,
            self.vehicle.wind_ned_mps(),
        );
        truth.t_ns += self.t_offset_ns;
        let input = FrameInput {
            t_ns: self.t_offset_ns + t_ns,
            sequence: self.sequence,
            telemetry: self.vehicle.telemetry(),
        };

        // The control step: what the loop does with a frame from the camera.
        let started = Instant::now();
        let frame = Frame::packed(&self.pixels, w, h, PixelFormat::Gray8)?;
        let out = self.pipeline.on_frame(&frame, &input);
        let mut log_ns = 0.0;
        if let Some(log) = log {
            let logging = Instant::now();
            log.frame(&frame, &input, &out);
            log.truth(&truth);
            log_ns = logging.elapsed().as_nanos() as f64;
        }
        let control_ns = started.elapsed().as_nanos() as f64;
        black_box(&out);

        self.fly(out.command);
        self.sequence += 1;
        let ended = matches!(out.phase, Phase::Landed | Phase::Aborted | Phase::Yielded)
            || self.sequence >= self.max_frames;
        Ok(Step {
            control_ns,
            log_ns,
            render_ns,
            ended,
        })
    }

    /// Gives the command to the simulated FCU as the lockstep runner does (setpoints stream,
    /// offboard requested with the second, mode commands once), then flies one frame period.
    fn fly(&mut self, command: Command) {
        let vehicle = &mut self.vehicle;
        match command {
            Command::Velocity(v) => {
                vehicle.set_velocity_setpoint(&v);
                if !self.offboard_requested
                    && vehicle.state().mode != FlightMode::Offboard
                    && matches!(self.command, Command::Velocity(_))
                {
                    self.offboard_requested = vehicle.request_mode(FlightMode::Offboard).is_ok();
                }
            }
            Command::Land if self.command != Command::Land => {
                // A refused mode change shows in the next frames' phase, as in a real flight.
                let _ = vehicle.request_mode(FlightMode::Land);
            }
            Command::Hold | Command::ReturnToLaunch if self.command != command => {
                let _ = vehicle.request_mode(FlightMode::Hold);
            }
            _ => {}
        }
        self.command = command;
        let dt_s = self.frame_dt_s / f64::from(STREAM_SUBSTEPS);
        for _ in 0..STREAM_SUBSTEPS {
            if let Command::Velocity(v) = self.command {
                self.vehicle.set_velocity_setpoint(&v);
            }
            self.vehicle.step(dt_s);
        }
        // Events are not scored here; drain them so they do not pile up.
        self.vehicle.drain_events();
    }
}

/// A folder under the system's temp dir, removed with everything in it when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Result<Self> {
        let path = std::env::temp_dir().join(format!(
            "touchdown-bench-record-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos())
        ));
        std::fs::create_dir_all(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        Ok(Self(path))
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if let Err(e) = std::fs::remove_dir_all(&self.0) {
            tracing::warn!("cannot remove {}: {e}", self.0.display());
        }
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The control loop's step time with every frame logged (ours) against the same loop without
/// a log (baseline), `frames` steps each, 640×480 at 10 Hz, raw images.
pub(crate) fn bench_record_overhead(frames: usize, bar: &ProgressBar) -> Result<BenchResult> {
    let mut config = Config::default();
    config.camera.width_px = 640;
    config.camera.height_px = 480;
    config.camera.rate_hz = 10.0;
    config.log.record = RecordConfig {
        image_every_n: 1,
        image_encoding: ImageEncoding::Raw,
        ..RecordConfig::default()
    };
    let template = config.pad.load_template(Path::new("."))?;
    let dir = TempDir::new()?;
    let path = dir.path().join("record_overhead.mcap");
    let mut seed = 1u64;
    let mut log = RunLog::create(&path, &config, "bench", Some(seed), None)?;
    let mut logged = Flight::new(&config, &template, seed, 0)?;
    let mut plain = Flight::new(&config, &template, seed, 0)?;
    log.scene(&config, &logged.episode);

    let samples = frames.max(1);
    let (mut with_log, mut without) = (Vec::with_capacity(samples), Vec::with_capacity(samples));
    let mut render_ns = Vec::with_capacity(samples);
    let mut log_ns = Vec::with_capacity(samples);
    let mut frames_logged = 0u64;
    let mut landings = 1u64;
    // One untimed step of each first: first-call allocations, channel registration.
    for i in 0..=samples {
        // Alternate which copy goes first, so neither always runs on caches the other warmed.
        let (a, b) = if i % 2 == 0 {
            let a = logged.step(&config, Some(&mut log))?;
            let b = plain.step(&config, None)?;
            (a, b)
        } else {
            let b = plain.step(&config, None)?;
            let a = logged.step(&config, Some(&mut log))?;
            (a, b)
        };
        frames_logged += 1;
        if i > 0 {
            with_log.push(a.control_ns);
            without.push(b.control_ns);
            render_ns.push(a.render_ns);
            log_ns.push(a.log_ns);
            bar.inc(1);
        }
        if a.ended || b.ended {
            // A new landing for both; the same log goes on, later in time.
            seed += 1;
            let offset = landings * LANDING_SPACING_NS;
            landings += 1;
            logged = Flight::new(&config, &template, seed, offset)?;
            plain = Flight::new(&config, &template, seed, offset)?;
        }
    }
    let images_written = {
        let written = log.finish(&serde_json::json!({ "bench": "record_overhead" }))?;
        let scan = record::scan(&written, |_, _, _| {})
            .with_context(|| format!("reading back {}", written.display()))?;
        scan.channels
            .iter()
            .find(|c| c.topic == runlog::topics::IMAGE)
            .map_or(0, |c| c.count)
    };
    let file_mb = std::fs::metadata(&path).map_or(0.0, |m| m.len() as f64 / 1e6);

    let (m, b) = (median(&with_log), median(&without));
    let render_ms = median(&render_ns) * 1e-6;
    let log_ms = median(&log_ns) * 1e-6;
    Ok(BenchResult {
        name: "record_overhead",
        median_ns: m,
        baseline: "the same lockstep landing, step for step, without a log (pipeline only)",
        baseline_median_ns: b,
        ratio: m / b,
        samples,
        note: Some(format!(
            "control step (on_frame + RunLog::frame + truth) 640x480 raw, every frame: median \
             {:+.1} %, mean {:+.1} % (target < 5 %); the log calls themselves {log_ms:.3} ms \
             ({:.1} %), the rest the writer thread sharing the cores, and noise; {images_written} of \
             {frames_logged} frames written ({file_mb:.0} MB, {landings} landing(s)); steps back \
             to back; rendering ({render_ms:.1} ms a frame) not counted",
            (m / b - 1.0) * 100.0,
            (mean(&with_log) / mean(&without) - 1.0) * 100.0,
            log_ms * 1e6 / b * 100.0,
        )),
    })
}
