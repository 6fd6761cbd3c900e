//! How a landing is scored: touchdown error from the pad, heading error, time, tracking
//! figures and the frames' hash. Shared by the lockstep runner ([`crate::episode`]), the SITL
//! vehicle and the real-autopilot harness, so that all report the same way.

use msgs::{PadObservation, Phase, PhaseEvent, TrackState, TrackStatus, Truth, wrap_angle_deg};
use serde::{Deserialize, Serialize};

use config::scenario::Episode;

/// What one landing came to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub seed: u64,
    pub landed: bool,
    /// Why it did not land (or "landed").
    pub reason: String,
    /// Simulated time from the start to the first ground contact (or to the end), s.
    pub time_s: f64,
    /// Touchdown position minus pad centre, north and east, m.
    pub error_x_m: f64,
    pub error_y_m: f64,
    pub error_m: f64,
    /// Vehicle heading minus pad heading, wrapped by the pad's symmetry, degrees.
    pub heading_error_deg: f64,
    /// The vehicle's horizontal speed over the pad (a moving deck's) at the first ground
    /// contact, m/s: what the land detector had to take. NaN when it did not land or is not
    /// known (a real autopilot's ground truth has no velocity).
    #[serde(default = "nan")]
    pub touchdown_speed_over_pad_mps: f64,
    /// Tracker centre vs the true pad centre over the frames with the pad in view, px.
    pub centroid_rmse_px: f64,
    /// Raw detector centre vs truth over the frames it found the pad, px.
    pub detection_rmse_px: f64,
    /// Frames with a detection / frames with the pad fully in view.
    pub detection_rate: f64,
    pub frames: u64,
    /// FNV-1a hash of every rendered frame in order: two runs of one seed must agree.
    pub frames_hash: String,
    /// The controller's phase changes: (time s, phase, reason).
    pub phases: Vec<(f64, Phase, String)>,
    /// Wall time the episode took, s (measured by the caller's clock, never the pipeline's).
    #[serde(default)]
    pub wall_s: f64,
    /// Mean wall time per frame of rendering, detection and the rest (tracking, control,
    /// physics), ms: where the time goes. Not part of the deterministic result.
    #[serde(default)]
    pub frame_ms: FrameTimes,
    /// What the flight controller did on the way (mode changes, failsafes, disarm): (time s,
    /// what).
    #[serde(default)]
    pub fcu_events: Vec<(f64, String)>,
    /// The run's log file, if it was logged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<std::path::PathBuf>,
    /// Why the log could not be written in full (a full disk: the OS's reason and the file);
    /// the landing went on without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_error: Option<String>,
}

impl Summary {
    /// The row of an episode that could not run (`touchdown campaign` and the wheel record it
    /// so that the table still has every seed).
    pub fn failed(seed: u64, error: &str) -> Summary {
        Summary {
            seed,
            landed: false,
            reason: format!("error: {error}"),
            time_s: f64::NAN,
            error_x_m: f64::NAN,
            error_y_m: f64::NAN,
            error_m: f64::NAN,
            heading_error_deg: f64::NAN,
            touchdown_speed_over_pad_mps: f64::NAN,
            centroid_rmse_px: f64::NAN,
            detection_rmse_px: f64::NAN,
            detection_rate: 0.0,
            frames: 0,
            frames_hash: String::new(),
            phases: vec![],
            wall_s: 0.0,
            frame_ms: FrameTimes::default(),
            fcu_events: vec![],
            log: None,
            log_error: None,
        }
    }
}

/// Where a frame's wall time goes, ms.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FrameTimes {
    pub render: f64,
    pub detect: f64,
    pub rest: f64,
}

/// Adds up how a landing went, frame by frame, and writes its [`Summary`]. Shared by the
/// lockstep runner and the SITL vehicle so that both report the same way.
#[derive(Debug)]
pub struct Scorer {
    track_sq: (f64, u64),
    detect_sq: (f64, u64),
    in_view_frames: u64,
    detected_in_view: u64,
    pub phases: Vec<(f64, Phase, String)>,
    pub fcu_events: Vec<(f64, String)>,
    contact_ns: Option<u64>,
    pub frames: u64,
    hash: u64,
}

impl Default for Scorer {
    fn default() -> Self {
        Self {
            track_sq: (0.0, 0),
            detect_sq: (0.0, 0),
            in_view_frames: 0,
            detected_in_view: 0,
            phases: Vec::new(),
            fcu_events: Vec::new(),
            contact_ns: None,
            frames: 0,
            hash: FNV_OFFSET,
        }
    }
}

impl Scorer {
    /// A rendered frame (before the pipeline saw it).
    pub fn rendered(&mut self, pixels: &[u8], state: &sim::VehicleState) {
        self.frame(pixels);
        if state.on_ground_contact && self.frames > 1 {
            self.contact(state.t_ns);
        }
    }

    /// A rendered frame, for a vehicle whose ground contact is reported by [`Scorer::contact`].
    pub fn frame(&mut self, pixels: &[u8]) {
        self.frames += 1;
        self.hash = fnv1a(self.hash, pixels);
    }

    /// The vehicle touched the ground at `t_ns` (only the first contact counts).
    pub fn contact(&mut self, t_ns: u64) {
        self.contact_ns.get_or_insert(t_ns);
    }

    /// What the pipeline made of a frame with ground truth `truth`.
    pub fn scored(
        &mut self,
        truth: &Truth,
        searched: bool,
        observation: Option<&PadObservation>,
        track: &TrackState,
    ) {
        // Frames not searched (committed to the touchdown) are neither hits nor misses.
        if !(truth.in_view && searched) {
            return;
        }
        self.in_view_frames += 1;
        if let Some(o) = observation {
            self.detected_in_view += 1;
            let d2 = sq_dist(o.centre_px, truth.centre_px);
            self.detect_sq = (self.detect_sq.0 + d2, self.detect_sq.1 + 1);
        }
        if track.status != TrackStatus::Uninitialised && track.status != TrackStatus::Lost {
            self.track_sq = (
                self.track_sq.0 + sq_dist(track.centre_px, truth.centre_px),
                self.track_sq.1 + 1,
            );
        }
    }

    pub fn phase(&mut self, e: &PhaseEvent) {
        self.phases
            .push((e.t_ns as f64 * 1e-9, e.to, e.reason.clone()));
    }

    pub fn fcu_event(&mut self, e: &sim::SimEvent) {
        self.fcu_events.push((e.t_ns as f64 * 1e-9, e.what.clone()));
    }

    pub fn last_reason(&self) -> String {
        last_reason(&self.phases)
    }

    /// The summary: `touchdown_at` is the vehicle's state when it landed (None: it did not),
    /// `end` its state at the end.
    pub fn finish(
        self,
        seed: u64,
        reason: String,
        touchdown_at: Option<sim::VehicleState>,
        end: sim::VehicleState,
        episode: &Episode,
        symmetry_deg: f64,
    ) -> Summary {
        let pose = |s: &sim::VehicleState| ScoredPose {
            t_ns: s.t_ns,
            position_ned_m: s.position_ned_m,
            yaw_rad: s.yaw_rad,
            velocity_ned_mps: Some(s.velocity_ned_mps),
        };
        self.finish_at(
            seed,
            reason,
            touchdown_at.as_ref().map(pose),
            pose(&end),
            episode,
            symmetry_deg,
        )
    }

    /// [`Scorer::finish`] for any vehicle: its pose when it landed (None: it did not) and at
    /// the end, times on the episode's clock (the pad moves on it).
    pub fn finish_at(
        self,
        seed: u64,
        reason: String,
        touchdown_at: Option<ScoredPose>,
        end: ScoredPose,
        episode: &Episode,
        symmetry_deg: f64,
    ) -> Summary {
        let end = touchdown_at.unwrap_or(end);
        let pad = episode.pad_at(end.t_ns as f64 * 1e-9);
        let (ex, ey, e) = horizontal_error(&end.position_ned_m, pad.centre_ned_m);
        let heading = wrap_angle_deg((end.yaw_rad - pad.yaw_rad).to_degrees(), symmetry_deg);
        let touchdown_speed_over_pad_mps = match (touchdown_at, end.velocity_ned_mps) {
            (Some(_), Some(v)) => {
                (v[0] - pad.velocity_ne_mps[0]).hypot(v[1] - pad.velocity_ne_mps[1])
            }
            _ => f64::NAN,
        };
        let rmse = |(s, n): (f64, u64)| {
            if n == 0 {
                f64::NAN
            } else {
                (s / n as f64).sqrt()
            }
        };
        // The daemon's verdict counts: a vehicle that came down after the daemon yielded or
        // aborted, or while it was still servoing (a failsafe landed it), was landed by
        // someone else, wherever it came down. Without phases (another client flew) the
        // touchdown alone decides.
        let handed_over = self
            .phases
            .last()
            .filter(|p| !matches!(p.1, Phase::Final | Phase::Landed));
        let reason = match handed_over {
            Some((_, phase, why)) if touchdown_at.is_some() && reason == "landed" => match phase {
                Phase::Yielded => format!("came down after the daemon yielded: {why}"),
                Phase::Aborted => format!("came down after the daemon aborted: {why}"),
                other => format!(
                    "came down while the daemon was still in {other:?} (a failsafe or the pilot landed it)"
                ),
            },
            _ => reason,
        };
        Summary {
            seed,
            landed: touchdown_at.is_some() && handed_over.is_none(),
            reason,
            // Time to touchdown: the first ground contact (the FCU's land detector confirms
            // later).
            time_s: self
                .contact_ns
                .filter(|_| touchdown_at.is_some())
                .unwrap_or(end.t_ns) as f64
                * 1e-9,
            error_x_m: ex,
            error_y_m: ey,
            error_m: e,
            heading_error_deg: heading,
            touchdown_speed_over_pad_mps,
            centroid_rmse_px: rmse(self.track_sq),
            detection_rmse_px: rmse(self.detect_sq),
            detection_rate: if self.in_view_frames == 0 {
                0.0
            } else {
                self.detected_in_view as f64 / self.in_view_frames as f64
            },
            frames: self.frames,
            frames_hash: format!("{:016x}", self.hash),
            phases: self.phases,
            fcu_events: self.fcu_events,
            wall_s: 0.0,
            frame_ms: FrameTimes::default(),
            log: None,
            log_error: None,
        }
    }
}

/// Where a vehicle was, for scoring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPose {
    pub t_ns: u64,
    /// Body origin, NED, m.
    pub position_ned_m: [f64; 3],
    pub yaw_rad: f64,
    /// NED, m/s, where known.
    pub velocity_ned_mps: Option<[f64; 3]>,
}

fn nan() -> f64 {
    f64::NAN
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

fn fnv1a(mut hash: u64, bytes: &[u8]) -> u64 {
    for b in bytes {
        hash ^= u64::from(*b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

pub fn last_reason(phases: &[(f64, Phase, String)]) -> String {
    phases.last().map(|p| p.2.clone()).unwrap_or_default()
}

fn sq_dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

pub(crate) fn horizontal_error(p: &[f64; 3], pad: [f64; 2]) -> (f64, f64, f64) {
    let (ex, ey) = (p[0] - pad[0], p[1] - pad[1]);
    (ex, ey, ex.hypot(ey))
}
