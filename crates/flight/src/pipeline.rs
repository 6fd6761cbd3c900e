//! One pass of the pipeline per camera frame: detect → track → control. The same code runs in
//! lockstep simulation, in the daemon and in replay, so that a log replays bit for bit. It never
//! reads the wall clock: time comes with the frame and the telemetry.

use anyhow::Result;
use control::{ControlInput, ControlOutput, Controller, Diagnostics};
use detect::{Detector, Frame, MarkerDetector, PadTemplate, RoiHint};
use msgs::{Command, PadObservation, Phase, PhaseEvent, Telemetry, TrackState, TrackStatus};
use serde::{Deserialize, Serialize};
use track::PadTracker;

use config::Config;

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
    /// The nested marker's search, when the pad has one and this frame was searched for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<MarkerRecord>,
}

/// One search for the pad's nested marker, as logged (in the detection record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MarkerRecord {
    /// The whole pad as the marker places it (its corners may lie outside the frame).
    pub observation: Option<PadObservation>,
    /// The marker's corners TL, TR, BR, BL in the ideal image, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker_corners_px: Option<[msgs::PointPx; 4]>,
    /// Why it was not used (a [`detect::MarkerMiss`] code, or the detector's error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub miss: Option<String>,
    /// Markers of other ids in view: not the pad's, ignored.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub other_ids: Vec<u32>,
}

/// The detector, the tracker and the controller, wired together.
#[derive(Debug)]
pub struct Pipeline {
    detector: Detector,
    /// The nested marker's detector and the noise of its measurements.
    marker: Option<(MarkerDetector, [f64; 5])>,
    tracker: PadTracker,
    controller: Controller,
    last_track: Option<TrackState>,
    last_frame_t_ns: Option<u64>,
}

impl Pipeline {
    /// Builds the three stages from a config.
    pub fn new(config: &Config, template: &PadTemplate) -> Result<Self> {
        let marker = match &config.pad.marker {
            None => None,
            Some(spec) => {
                let (w, h) = template.size_px();
                let detector = MarkerDetector::new(
                    spec,
                    &config.camera,
                    [f64::from(w), f64::from(h)],
                    config.detector.symmetry_deg,
                )?;
                Some((detector, marker_noise(&config.tracker, spec.side_frac)))
            }
        };
        Ok(Self {
            detector: Detector::new(template, config.detector.clone())?
                .with_lens(&config.camera)?,
            marker,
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
        let marker = self.search_marker(frame, t_ns, observation.as_ref(), committed);
        let sighting = marker.as_ref().and_then(|m| m.observation);
        let marker_noise = self.marker.as_ref().map(|(_, r)| *r);
        let track = self.tracker.step_fused(
            t_ns,
            observation.as_ref(),
            sighting.as_ref().zip(marker_noise),
        );
        self.last_track = Some(track);
        self.last_frame_t_ns = Some(t_ns);
        // What this frame saw of the pad: the detector's view, else the marker's.
        let seen = observation.as_ref().or(sighting.as_ref());
        let out = self.controller.step(&ControlInput {
            t_ns,
            track,
            last_frame_t_ns: Some(t_ns),
            observed_centre_px: seen.map(|o| o.centre_px),
            observed_theta_deg: seen.map(|o| o.theta_deg),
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
            marker,
        }
    }

    /// Searches the frame for the pad's nested marker when it could be seen and used: the
    /// tracked (or just found) pad makes it at least its `min_side_px`, or the pad was missed
    /// (perhaps too close to see whole), or the touchdown is committed with the pad out of view.
    fn search_marker(
        &mut self,
        frame: &Frame<'_>,
        t_ns: u64,
        observation: Option<&PadObservation>,
        committed: bool,
    ) -> Option<MarkerRecord> {
        let (detector, _) = self.marker.as_mut()?;
        let spec = *detector.spec();
        let pad_px = observation
            .map(|o| o.width_px.min(o.height_px))
            .or(self.last_track.map(|t| t.width_px.min(t.height_px)));
        let large_enough = pad_px.is_some_and(|p| p * spec.side_frac >= spec.min_side_px);
        if !(large_enough || observation.is_none() || committed) {
            return None;
        }
        Some(match detector.detect(frame, t_ns) {
            Ok(found) => match found.outcome {
                Ok(s) => MarkerRecord {
                    observation: Some(s.observation),
                    marker_corners_px: Some(s.marker_corners_px),
                    miss: None,
                    other_ids: found.other_ids,
                },
                Err(m) => MarkerRecord {
                    observation: None,
                    marker_corners_px: None,
                    miss: Some(m.code().to_string()),
                    other_ids: found.other_ids,
                },
            },
            Err(e) => MarkerRecord {
                observation: None,
                marker_corners_px: None,
                miss: Some(format!("marker detector error: {e}")),
                other_ids: Vec::new(),
            },
        })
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

/// The noise of the pad measurements a marker of `side_frac` gives: its centre is as sure as
/// the detector's, but the pad's size and angle are extrapolated from a marker `1/side_frac`
/// times smaller, so their standard deviations grow by that factor.
fn marker_noise(tracker: &track::TrackerConfig, side_frac: f64) -> [f64; 5] {
    let (_, _, r) = tracker.diagonals();
    let k2 = (1.0 / side_frac).powi(2);
    [r[0], r[1], r[2] * k2, r[3] * k2, r[4] * k2]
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
