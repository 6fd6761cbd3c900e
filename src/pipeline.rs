//! One pass of the pipeline per camera frame: detect → track → control. The same code runs in
//! lockstep simulation, in the daemon and in replay, so that a log replays bit for bit. It never
//! reads the wall clock: time comes with the frame and the telemetry.

use anyhow::Result;
use control::{ControlInput, ControlOutput, Controller, Diagnostics};
use detect::{Detector, Frame, PadTemplate, RoiHint};
use msgs::{Command, PadObservation, Phase, PhaseEvent, Telemetry, TrackState, TrackStatus};
use serde::{Deserialize, Serialize};
use track::PadTracker;

use crate::config::Config;

/// What the pipeline was given for one frame (besides the pixels): logged, so that a replay
/// can give it the same again.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FrameInput {
    /// Capture time of the frame, ns.
    pub t_ns: u64,
    /// The camera's frame counter.
    pub sequence: u64,
    /// The flight controller's state as the pipeline saw it for this frame.
    pub telemetry: Telemetry,
}

/// What one frame came to: everything a log records and a replay compares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameResult {
    pub t_ns: u64,
    pub sequence: u64,
    /// The frame was searched (not searched: committed to the touchdown, pad too close to see).
    pub searched: bool,
    pub observation: Option<PadObservation>,
    /// Why the detector found nothing (a [`detect::Miss`] code, or the detector's error).
    pub miss: Option<String>,
    pub track: TrackState,
    pub command: Command,
    pub phase: Phase,
    pub event: Option<PhaseEvent>,
    pub diagnostics: Diagnostics,
}

/// The detector, the tracker and the controller, wired together.
#[derive(Debug)]
pub struct Pipeline {
    detector: Detector,
    tracker: PadTracker,
    controller: Controller,
    last_track: Option<TrackState>,
    last_frame_t_ns: Option<u64>,
}

impl Pipeline {
    /// Builds the three stages from a config.
    pub fn new(config: &Config, template: &PadTemplate) -> Result<Self> {
        Ok(Self {
            detector: Detector::new(template, config.detector.clone())?
                .with_lens(&config.camera)?,
            tracker: PadTracker::new(config.tracker.clone())?,
            controller: Controller::new(config.control.clone(), config.camera, config.pad.side_m)?,
            last_track: None,
            last_frame_t_ns: None,
        })
    }

    /// The controller's phase now.
    pub fn phase(&self) -> Phase {
        self.controller.phase()
    }

    /// The tracker's last estimate.
    pub fn last_track(&self) -> Option<TrackState> {
        self.last_track
    }

    /// Capture time of the last frame given to [`Pipeline::on_frame`].
    pub fn last_frame_t_ns(&self) -> Option<u64> {
        self.last_frame_t_ns
    }

    /// One frame through detect → track → control. A detector failure (OpenCV refusing the
    /// frame) is a miss with its reason, never an error: the flight goes on and the tracker
    /// coasts.
    pub fn on_frame(&mut self, frame: &Frame<'_>, input: &FrameInput) -> FrameResult {
        let t_ns = input.t_ns;
        // Search a window around the tracked pad when there is one.
        let hint = self
            .last_track
            .filter(|t| matches!(t.status, TrackStatus::Locked | TrackStatus::Coasting))
            .map(|t| RoiHint {
                centre_px: t.centre_px,
                size_px: t.width_px.max(t.height_px),
            });
        // Committed to the touchdown with the pad out of view (too close to see it): a
        // full-frame search could only fail, so the frame is not searched.
        let locked = self
            .last_track
            .is_some_and(|t| t.status == TrackStatus::Locked);
        let committed = matches!(self.controller.phase(), Phase::Final | Phase::Landed) && !locked;
        let (observation, miss) = if committed {
            (None, None)
        } else {
            // The attitude lets a miss at a steep tilt be searched again levelled.
            let tel = &input.telemetry;
            self.detector
                .set_attitude(tel.link_ok.then_some([tel.roll_rad, tel.pitch_rad]));
            match self.detector.detect_with_hint(frame, t_ns, hint) {
                Ok(d) => match d.outcome {
                    Ok(o) => (Some(o), None),
                    Err(m) => (None, Some(m.code().to_string())),
                },
                Err(e) => (None, Some(format!("detector error: {e}"))),
            }
        };
        let track = self.tracker.step(t_ns, observation.as_ref());
        self.last_track = Some(track);
        self.last_frame_t_ns = Some(t_ns);
        let out = self.controller.step(&ControlInput {
            t_ns,
            track,
            last_frame_t_ns: Some(t_ns),
            observed_centre_px: observation.as_ref().map(|o| o.centre_px),
            observed_theta_deg: observation.as_ref().map(|o| o.theta_deg),
            telemetry: input.telemetry,
        });
        FrameResult {
            t_ns,
            sequence: input.sequence,
            searched: !committed,
            observation,
            miss,
            track,
            command: out.command,
            phase: out.phase,
            event: out.event,
            diagnostics: out.diagnostics,
        }
    }

    /// A control step without a new frame (the daemon's tick when frames are late): the
    /// controller sees how old the last frame is and holds or aborts as configured.
    pub fn on_tick(&mut self, t_ns: u64, telemetry: &Telemetry) -> ControlOutput {
        let track = self.last_track.unwrap_or_else(|| uninitialised_track(t_ns));
        self.controller.step(&ControlInput {
            t_ns,
            track,
            last_frame_t_ns: self.last_frame_t_ns,
            observed_centre_px: None,
            observed_theta_deg: None,
            telemetry: *telemetry,
        })
    }
}

/// The tracker's output before any frame: no estimate.
pub fn uninitialised_track(t_ns: u64) -> TrackState {
    TrackState {
        t_ns,
        status: TrackStatus::Uninitialised,
        centre_px: [0.0; 2],
        width_px: 0.0,
        height_px: 0.0,
        theta_deg: 0.0,
        velocity: [0.0; 5],
        covariance_diag: [0.0; 10],
        since_detection_ns: 0,
        nis: None,
    }
}
