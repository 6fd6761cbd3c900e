//! The run's MCAP log: what every subcommand that flies (sim, campaign, daemon, replay) records,
//! on which topics, and how `replay` reads it back.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use control::{ControlOutput, Diagnostics};
use detect::Frame;
use msgs::{Command, PadObservation, Phase, PhaseEvent, Telemetry, TrackState};
use record::{Recorder, TrackedBox};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::pipeline::{FrameInput, FrameResult};
use config::Config;

/// Topics of a touchdown log.
pub mod topics {
    /// The camera frames (foxglove.RawImage / CompressedImage).
    pub const IMAGE: &str = "/camera/image";
    /// The detected quad and the tracked estimate over the image (foxglove.ImageAnnotations).
    pub const ANNOTATIONS: &str = "/camera/annotations";
    /// What the pipeline was given with each frame: time, sequence, telemetry.
    pub const INPUT: &str = "/pipeline/input";
    /// A control step without a frame (the daemon while frames are late).
    pub const TICK: &str = "/pipeline/tick";
    /// Per frame: searched or not, and why nothing was found.
    pub const DETECTION: &str = "/pipeline/detection";
    pub const OBSERVATION: &str = "/pipeline/observation";
    pub const TRACK: &str = "/pipeline/track";
    /// The command, the phase and the controller's diagnostics, per step.
    pub const COMMAND: &str = "/pipeline/command";
    pub const PHASE: &str = "/pipeline/phase";
    /// Simulation only: the vehicle's true state and the pad, per frame.
    pub const TRUTH: &str = "/sim/truth";
    /// Simulation only: the simulated flight controller's events.
    pub const SIM_EVENTS: &str = "/sim/events";
    /// Other events (the MAVLink link, the daemon).
    pub const EVENTS: &str = "/events";
}

/// Detection outcome of one frame, as logged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub(crate) struct DetectionRecord {
    pub t_ns: u64,
    pub sequence: u64,
    pub searched: bool,
    pub found: bool,
    pub miss: Option<String>,
    /// The search for the pad's nested marker, when there was one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<crate::pipeline::MarkerRecord>,
}

/// One controller step, as logged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub(crate) struct CommandRecord {
    pub t_ns: u64,
    /// The frame it followed (None: a tick without a frame).
    pub sequence: Option<u64>,
    pub command: Command,
    pub phase: Phase,
    pub diagnostics: Diagnostics,
}

/// A control step without a frame, as logged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub(crate) struct TickRecord {
    pub t_ns: u64,
    pub telemetry: Telemetry,
}

/// A line of text with its source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub(crate) struct TextEvent {
    pub t_ns: u64,
    pub source: String,
    pub what: String,
}

/// A run being logged.
#[derive(Debug)]
pub struct RunLog {
    recorder: Recorder,
    path: PathBuf,
    errors: u64,
    #[cfg(feature = "live")]
    live: Option<record::LiveServer>,
}

impl RunLog {
    /// Creates the file (and its folder) with the metadata: full config, seed, version,
    /// command line.
    /// With `live_port`, a Foxglove WebSocket server on 127.0.0.1:`live_port` shows the run as
    /// it happens (open Foxglove, "Open connection", ws://localhost:PORT).
    pub fn create(
        path: &Path,
        config: &Config,
        what: &str,
        seed: Option<u64>,
        live_port: Option<u16>,
    ) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create the log folder {}", dir.display()))?;
        }
        let mut metadata = BTreeMap::new();
        metadata.insert("config".to_string(), config.to_toml()?);
        metadata.insert("run".to_string(), what.to_string());
        if let Some(seed) = seed {
            metadata.insert("seed".to_string(), seed.to_string());
        }
        metadata.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
        metadata.insert(
            "command_line".to_string(),
            std::env::args().collect::<Vec<_>>().join(" "),
        );
        #[cfg(feature = "live")]
        let live = match live_port {
            Some(port) => {
                let server = record::LiveServer::start(port)
                    .with_context(|| format!("starting the live view on port {port}"))?;
                eprintln!(
                    "live view: in Foxglove, Open connection → ws://localhost:{} (layout: configs/foxglove-layout.json)",
                    server.port()
                );
                Some(server)
            }
            None => None,
        };
        #[cfg(not(feature = "live"))]
        if live_port.is_some() {
            anyhow::bail!("--live needs a build with the `live` feature");
        }
        #[cfg(feature = "live")]
        let recorder = match &live {
            Some(server) => Recorder::with_live(path, &config.log.record, &metadata, server),
            None => Recorder::create(path, &config.log.record, &metadata),
        };
        #[cfg(not(feature = "live"))]
        let recorder = Recorder::create(path, &config.log.record, &metadata);
        let mut recorder =
            recorder.with_context(|| format!("cannot create the log {}", path.display()))?;
        // Lockstep runs are not tied to the clock: they wait for the writer rather than drop
        // frames, so that their logs replay whole. Real-time runs (daemon, SITL) drop.
        recorder.wait_when_full(matches!(what, "sim" | "campaign"));
        Ok(Self {
            recorder,
            path: path.to_path_buf(),
            errors: 0,
            #[cfg(feature = "live")]
            live,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn json<T: Serialize + JsonSchema>(&mut self, topic: &str, t_ns: u64, message: &T) {
        if let Err(e) = self.recorder.json(topic, t_ns, message) {
            // A log that cannot be written must not stop a flight: count, say it once (a
            // writer that stopped has said why already).
            if self.errors == 0 && !matches!(e, record::RecordError::WriterFailed { .. }) {
                tracing::error!("log {}: {e}", self.path.display());
            }
            self.errors += 1;
        }
    }

    /// One frame: the image, what the pipeline was given, and what it made of it.
    pub fn frame(&mut self, frame: &Frame<'_>, input: &FrameInput, result: &FrameResult) {
        let t = input.t_ns;
        self.recorder.image(
            topics::IMAGE,
            t,
            "camera",
            frame.width_px(),
            frame.height_px(),
            frame.stride_bytes() as u32,
            frame.format(),
            frame.data(),
        );
        self.json(topics::INPUT, t, input);
        self.result(result);
    }

    /// What the pipeline made of a frame (without the image and input: replay's output).
    pub fn result(&mut self, result: &FrameResult) {
        let t = result.t_ns;
        let (detection, observation, track, command) = records_of(result);
        self.json(topics::DETECTION, t, &detection);
        if let Some(o) = &observation {
            self.json(topics::OBSERVATION, t, o);
        }
        self.json(topics::TRACK, t, &track);
        self.json(topics::COMMAND, t, &command);
        if let Some(e) = &result.event {
            self.phase(e);
        }
        self.recorder.annotations(
            topics::ANNOTATIONS,
            t,
            observation.map(|o| o.corners_px),
            tracked_box(&track),
        );
    }

    /// A control step without a frame.
    pub fn tick(&mut self, t_ns: u64, telemetry: &Telemetry, out: &ControlOutput) {
        self.json(
            topics::TICK,
            t_ns,
            &TickRecord {
                t_ns,
                telemetry: *telemetry,
            },
        );
        self.json(
            topics::COMMAND,
            t_ns,
            &CommandRecord {
                t_ns,
                sequence: None,
                command: out.command,
                phase: out.phase,
                diagnostics: out.diagnostics,
            },
        );
        if let Some(e) = &out.event {
            self.phase(e);
        }
    }

    pub fn phase(&mut self, e: &PhaseEvent) {
        self.json(topics::PHASE, e.t_ns, e);
    }

    pub fn event(&mut self, t_ns: u64, source: &str, what: &str) {
        self.json(
            topics::EVENTS,
            t_ns,
            &TextEvent {
                t_ns,
                source: source.to_string(),
                what: what.to_string(),
            },
        );
    }

    /// Simulation: the truth of a frame, and the vehicle's pose for the 3D view.
    #[cfg(feature = "sim")]
    pub fn truth(&mut self, truth: &msgs::Truth) {
        self.json(topics::TRUTH, truth.t_ns, truth);
        let (sr, cr) = truth.roll_rad.sin_cos();
        let (sp, cp) = truth.pitch_rad.sin_cos();
        let (sy, cy) = truth.yaw_rad.sin_cos();
        // ZYX: R = Rz(yaw) · Ry(pitch) · Rx(roll), body → NED.
        let r = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ];
        self.recorder
            .vehicle_pose(truth.t_ns, truth.position_ned_m, r);
    }

    /// Simulation: an event of the simulated flight controller.
    #[cfg(feature = "sim")]
    pub fn sim_event(&mut self, e: &sim::SimEvent) {
        self.json(
            topics::SIM_EVENTS,
            e.t_ns,
            &TextEvent {
                t_ns: e.t_ns,
                source: "px4".into(),
                what: e.what.clone(),
            },
        );
    }

    /// Simulation: the pad and the camera for the 3D view.
    #[cfg(feature = "sim")]
    pub fn scene(&mut self, config: &Config, episode: &config::scenario::Episode) {
        let pad = episode.pad_at(0.0);
        self.recorder.scene(
            0,
            pad.centre_ned_m,
            pad.yaw_rad,
            config.pad.side_m,
            &config.camera,
        );
    }

    /// Writes the summary and closes the file. Must be called: a log that is dropped is
    /// closed on a best-effort basis only.
    pub fn finish<T: Serialize>(self, summary: &T) -> Result<PathBuf> {
        // Closed even when the summary cannot be written: the file keeps what reached it.
        let attached = self.recorder.attach_summary(summary);
        let finished = self.recorder.finish();
        #[cfg(feature = "live")]
        if let Some(server) = self.live {
            server.stop();
        }
        attached.with_context(|| format!("writing the summary to {}", self.path.display()))?;
        let stats = finished.with_context(|| format!("closing the log {}", self.path.display()))?;
        tracing::info!(
            "log {}: {} messages, {} images dropped",
            self.path.display(),
            stats.messages,
            stats.images_dropped
        );
        Ok(self.path)
    }
}

impl RunLog {
    /// [`RunLog::finish`] for a run whose result must be reported whatever became of its log
    /// (a full disk): the file, and why it is incomplete if it is — the file's name and the
    /// OS's reason ("No space left on device"), said once, without the layers of wrapping.
    pub fn finish_reporting<T: Serialize>(self, summary: &T) -> (PathBuf, Option<String>) {
        let path = self.path.clone();
        match self.finish(summary) {
            Ok(path) => (path, None),
            Err(e) => {
                let first = e.chain().find_map(|c| match c.downcast_ref() {
                    Some(record::RecordError::WriterFailed { reason, .. }) => Some(reason.clone()),
                    _ => None,
                });
                (path, Some(first.unwrap_or_else(|| format!("{e:#}"))))
            }
        }
    }
}

fn tracked_box(track: &TrackState) -> Option<TrackedBox> {
    use msgs::TrackStatus;
    matches!(track.status, TrackStatus::Locked | TrackStatus::Coasting).then(|| TrackedBox {
        centre_px: track.centre_px,
        width_px: track.width_px,
        height_px: track.height_px,
        theta_deg: track.theta_deg,
    })
}

/// What a frame's result is logged as, on DETECTION, OBSERVATION, TRACK and COMMAND: the
/// records a replay compares.
pub(crate) fn records_of(
    result: &FrameResult,
) -> (
    DetectionRecord,
    Option<PadObservation>,
    TrackState,
    CommandRecord,
) {
    (
        DetectionRecord {
            t_ns: result.t_ns,
            sequence: result.sequence,
            searched: result.searched,
            found: result.observation.is_some(),
            miss: result.miss.clone(),
            marker: result.marker.clone(),
        },
        result.observation,
        result.track,
        CommandRecord {
            t_ns: result.t_ns,
            sequence: Some(result.sequence),
            command: result.command,
            phase: result.phase,
            diagnostics: result.diagnostics,
        },
    )
}
