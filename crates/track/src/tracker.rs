//! The paper's 10-state constant-velocity landing-pad tracker.
//!
//! State `[xc, yc, w, h, θ, ẋc, ẏc, ẇ, ḣ, θ̇]` (px, px, px, px, deg, then per second),
//! `A = [[I5, Δt·I5], [0, I5]]`, `H = [I5 0]`. Δt comes from the frame timestamps.

use msgs::{PadObservation, TrackState, TrackStatus};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{KalmanError, TrackError};
use crate::kalman::{Gated, KalmanFilter};

/// Dimension of the tracker state.
pub const STATE_DIM: usize = 10;
/// Dimension of the measurement `[xc, yc, w, h, θ]`.
pub const MEAS_DIM: usize = 5;

/// Index of θ in state and measurement.
const THETA: usize = 4;

/// Paper preset: initial covariance diagonal `P0`.
pub const PAPER_P0_DIAG: [f64; STATE_DIM] =
    [2.0, 2.0, 5.0, 5.0, 5.625, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3];
/// Paper preset: process noise diagonal `Q` (added once per predicted frame).
pub const PAPER_Q_DIAG: [f64; STATE_DIM] = [1e-4; STATE_DIM];
/// Paper preset: measurement noise diagonal `R`.
pub const PAPER_R_DIAG: [f64; MEAS_DIM] = [1e-4, 1e-4, 1e-2, 1e-2, 1e-2];

/// Responsive preset: initial covariance diagonal `P0` (velocities unknown at the start).
pub const RESPONSIVE_P0_DIAG: [f64; STATE_DIM] =
    [2.0, 2.0, 5.0, 5.0, 5.625, 100.0, 100.0, 100.0, 100.0, 10.0];
/// Responsive preset: process noise diagonal `Q` per frame: the pad's image velocity changes
/// by a few px/s per frame when the vehicle manoeuvres or descends.
pub const RESPONSIVE_Q_DIAG: [f64; STATE_DIM] =
    [0.1, 0.1, 0.1, 0.1, 0.01, 10.0, 10.0, 10.0, 10.0, 1.0];
/// Responsive preset: measurement noise diagonal `R`, the detector's measured noise (SIFT:
/// about 0.1–0.5 px on the centre) with margin.
pub const RESPONSIVE_R_DIAG: [f64; MEAS_DIM] = [0.25, 0.25, 1.0, 1.0, 0.25];

/// χ² quantile for 5 degrees of freedom at 99.9 %: the default NIS gate.
pub const CHI2_5DOF_999: f64 = 20.515;

/// The 10-state filter the tracker runs.
pub type PadFilter = KalmanFilter<STATE_DIM, MEAS_DIM>;

pub use msgs::wrap_angle_deg;

/// Named sets of `P0`, `Q`, `R`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The original system's values ([`PAPER_P0_DIAG`], [`PAPER_Q_DIAG`], [`PAPER_R_DIAG`]).
    #[default]
    Paper,
    /// Noise matched to this detector and a landing vehicle ([`RESPONSIVE_P0_DIAG`],
    /// [`RESPONSIVE_Q_DIAG`], [`RESPONSIVE_R_DIAG`]): the paper's tiny Q makes the estimate lag a
    /// descent. In 20 simulated calm landings it halves the tracking error (0.51 against
    /// 0.88 px RMSE) with the same touchdown error.
    Responsive,
}

impl Preset {
    /// `(P0 diagonal, Q diagonal, R diagonal)` of this preset.
    pub fn diagonals(self) -> ([f64; STATE_DIM], [f64; STATE_DIM], [f64; MEAS_DIM]) {
        match self {
            Preset::Paper => (PAPER_P0_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG),
            Preset::Responsive => (RESPONSIVE_P0_DIAG, RESPONSIVE_Q_DIAG, RESPONSIVE_R_DIAG),
        }
    }
}

/// Tracker settings, loadable from a config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Source of `P0`, `Q`, `R` unless overridden below. Default `paper`.
    pub preset: Preset,
    /// Overrides the preset's initial covariance diagonal (state order).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p0_diag: Option<[f64; STATE_DIM]>,
    /// Overrides the preset's process noise diagonal, added once per predicted frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q_diag: Option<[f64; STATE_DIM]>,
    /// Overrides the preset's measurement noise diagonal (`[xc, yc, w, h, θ]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r_diag: Option<[f64; MEAS_DIM]>,
    /// Time without an accepted detection after which the status becomes Lost. Default 1.0.
    pub coast_time_s: f64,
    /// NIS threshold above which a detection is rejected as an outlier, e.g. [`CHI2_5DOF_999`];
    /// `0` turns the gate off (a plain number rather than an `Option` so that "off" survives a
    /// TOML round trip). Default `0`: the paper's tiny `P0` velocity variance and `R` make any
    /// moving pad's innovations far exceed a χ² gate until the velocity has converged, so with
    /// the paper preset a gate would keep rejecting and re-initialising (velocity back to 0) and
    /// never converge. Turn it on only with noise values that match the detector.
    pub gate_nis: f64,
    /// Consecutive gate rejections tolerated; the next valid detection after that many
    /// re-initialises the track there, so a gate cannot lock out the real pad. Default 5.
    pub max_gate_rejections: u32,
    /// Rotational symmetry of the pad; θ is kept in `[-sym/2, sym/2)`. Default 90.
    pub theta_symmetry_deg: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            preset: Preset::Paper,
            p0_diag: None,
            q_diag: None,
            r_diag: None,
            coast_time_s: 1.0,
            gate_nis: 0.0,
            max_gate_rejections: 5,
            theta_symmetry_deg: 90.0,
        }
    }
}

fn invalid(field: String, value: f64, reason: &'static str) -> TrackError {
    TrackError::InvalidConfig {
        field,
        value,
        reason,
    }
}

fn check_positive_diag(name: &str, diag: &[f64]) -> Result<(), TrackError> {
    for (i, &v) in diag.iter().enumerate() {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(format!("{name}[{i}]"), v, "must be finite and > 0"));
        }
    }
    Ok(())
}

impl TrackerConfig {
    /// The effective `(P0, Q, R)` diagonals: the preset's, with any explicit overrides applied.
    pub fn diagonals(&self) -> ([f64; STATE_DIM], [f64; STATE_DIM], [f64; MEAS_DIM]) {
        let (p0, q, r) = self.preset.diagonals();
        (
            self.p0_diag.unwrap_or(p0),
            self.q_diag.unwrap_or(q),
            self.r_diag.unwrap_or(r),
        )
    }

    /// Checks every value; the error names the offending field.
    pub fn validate(&self) -> Result<(), TrackError> {
        let (p0, q, r) = self.diagonals();
        check_positive_diag("p0_diag", &p0)?;
        check_positive_diag("q_diag", &q)?;
        check_positive_diag("r_diag", &r)?;
        if !(self.coast_time_s.is_finite() && self.coast_time_s >= 0.0) {
            return Err(invalid(
                "coast_time_s".into(),
                self.coast_time_s,
                "must be finite and >= 0",
            ));
        }
        if !(self.gate_nis.is_finite() && self.gate_nis >= 0.0) {
            return Err(invalid(
                "gate_nis".into(),
                self.gate_nis,
                "must be finite and >= 0 (0 = gate off)",
            ));
        }
        let sym = self.theta_symmetry_deg;
        if !(sym.is_finite() && sym > 0.0 && sym <= 360.0) {
            return Err(invalid(
                "theta_symmetry_deg".into(),
                sym,
                "must be in (0, 360]",
            ));
        }
        Ok(())
    }
}

/// Per-frame outcome counts since construction or [`PadTracker::reset`].
///
/// Every frame lands in exactly one of `accepted`, `gated_out`, `missed`, `invalid`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrackerStats {
    /// Frames passed to [`PadTracker::step`].
    pub frames: u64,
    /// Detections used, either to correct or to (re-)initialise.
    pub accepted: u64,
    /// Of `accepted`: (re-)initialisations (first detection, after Lost, after the gate gave up).
    pub initialisations: u64,
    /// Detections rejected by the NIS gate.
    pub gated_out: u64,
    /// Frames without a detection.
    pub missed: u64,
    /// Detections with non-finite or non-positive-size values, or that the filter refused.
    pub invalid: u64,
    /// Frames whose timestamp did not advance (Δt ≤ 0), so no prediction was made.
    pub non_advancing_frames: u64,
    /// Marker sightings used, to correct or to (re-)initialise ([`PadTracker::step_fused`]).
    #[serde(default)]
    pub marker_used: u64,
}

/// A measurement and where it came from.
#[derive(Debug, Clone, Copy)]
enum Measured {
    Pad([f64; MEAS_DIM]),
    Marker([f64; MEAS_DIM]),
}

impl Measured {
    fn vector(&self) -> &[f64; MEAS_DIM] {
        match self {
            Measured::Pad(z) | Measured::Marker(z) => z,
        }
    }
}

/// What one gated correction did.
enum Correction {
    Applied(f64),
    Rejected(f64),
    Failed(Option<f64>),
}

/// Builds `A = [[I5, Δt·I5], [0, I5]]`.
fn transition(dt_s: f64) -> SMatrix<f64, STATE_DIM, STATE_DIM> {
    let mut a = SMatrix::<f64, STATE_DIM, STATE_DIM>::identity();
    for i in 0..MEAS_DIM {
        a[(i, i + MEAS_DIM)] = dt_s;
    }
    a
}

/// Tracks the landing pad across frames: predict every frame, correct on gated detections.
#[derive(Debug, Clone)]
pub struct PadTracker {
    config: TrackerConfig,
    filter: PadFilter,
    p0: SMatrix<f64, STATE_DIM, STATE_DIM>,
    coast_time_ns: u64,
    initialised: bool,
    /// Time the filter state refers to: the latest frame time seen.
    t_state_ns: u64,
    t_last_accept_ns: u64,
    consecutive_rejections: u32,
    stats: TrackerStats,
}

impl PadTracker {
    /// Validates `config` and builds an uninitialised tracker.
    pub fn new(config: TrackerConfig) -> Result<Self, TrackError> {
        config.validate()?;
        let (p0_diag, q_diag, r_diag) = config.diagonals();
        let p0 = SMatrix::from_diagonal(&SVector::from(p0_diag));
        let mut h = SMatrix::<f64, MEAS_DIM, STATE_DIM>::zeros();
        for i in 0..MEAS_DIM {
            h[(i, i)] = 1.0;
        }
        let filter = KalmanFilter::new(
            SVector::zeros(),
            p0,
            transition(0.0),
            h,
            SMatrix::from_diagonal(&SVector::from(q_diag)),
            SMatrix::from_diagonal(&SVector::from(r_diag)),
        )?;
        // `as` saturates, which is what an absurdly long coast time should mean.
        let coast_time_ns = (config.coast_time_s * 1e9) as u64;
        Ok(Self {
            config,
            filter,
            p0,
            coast_time_ns,
            initialised: false,
            t_state_ns: 0,
            t_last_accept_ns: 0,
            consecutive_rejections: 0,
            stats: TrackerStats::default(),
        })
    }

    /// The validated config.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Outcome counts.
    pub fn stats(&self) -> &TrackerStats {
        &self.stats
    }

    /// The underlying filter, `None` until the first valid detection.
    pub fn filter(&self) -> Option<&PadFilter> {
        self.initialised.then_some(&self.filter)
    }

    /// Forgets the track and the stats, as if freshly built from the same config.
    pub fn reset(&mut self) {
        self.initialised = false;
        self.t_state_ns = 0;
        self.t_last_accept_ns = 0;
        self.consecutive_rejections = 0;
        self.stats = TrackerStats::default();
    }

    /// Processes one frame taken at `t_ns`, with the detector's result for it (if any).
    ///
    /// Predicts by the real Δt since the latest frame, then corrects with the detection if it is
    /// valid and passes the gate. The first valid detection, any after Lost, and the one after
    /// `max_gate_rejections` consecutive rejections (re-)initialise the track there (rates 0,
    /// `P = P0`). Status: Locked if this frame's detection was used, otherwise Coasting, or
    /// Lost once more than `coast_time_s` has passed since the last used one. `nis` is set
    /// whenever a detection was tested against the estimate, including a gated-out one.
    ///
    /// Never panics and never returns non-finite numbers, whatever the input: invalid
    /// detections (non-finite, or width/height ≤ 0) count as misses, and a timestamp that does
    /// not advance means no time passed (no prediction). `observation.t_ns` is not used.
    /// Until the first valid detection the state is Uninitialised and all estimate fields are 0.
    pub fn step(&mut self, t_ns: u64, observation: Option<&PadObservation>) -> TrackState {
        self.step_fused(t_ns, observation, None)
    }

    /// [`Self::step`] with a second measurement of the same pad: the one its nested marker
    /// gives (`marker`, with its noise diagonal: the marker is small, so the pad's size and
    /// angle it extrapolates are less certain than its centre). Both correct the one estimate,
    /// the detector's first, each through the gate; either alone keeps the track Locked. The
    /// frame counts once in the stats, by the better of its two outcomes; `marker_used` counts
    /// the marker's corrections.
    pub fn step_fused(
        &mut self,
        t_ns: u64,
        observation: Option<&PadObservation>,
        marker: Option<(&PadObservation, [f64; MEAS_DIM])>,
    ) -> TrackState {
        self.stats.frames += 1;
        let given = observation.is_some() || marker.is_some();
        let mut measurements: [Option<(Measured, Option<[f64; MEAS_DIM]>)>; 2] = [None, None];
        if let Some(obs) = observation {
            measurements[0] = self
                .valid_measurement(obs)
                .map(|z| (Measured::Pad(z), None));
        }
        if let Some((obs, r)) = marker
            && r.iter().all(|v| v.is_finite() && *v > 0.0)
        {
            measurements[1] = self
                .valid_measurement(obs)
                .map(|z| (Measured::Marker(z), Some(r)));
        }
        let mut valid = measurements.into_iter().flatten();
        let Some(first) = valid.next() else {
            if given {
                self.stats.invalid += 1;
            } else {
                self.stats.missed += 1;
            }
            if !self.initialised {
                return self.uninitialised_output(t_ns);
            }
            self.time_update(t_ns);
            return self.output(t_ns, self.coast_status(), None);
        };
        let second = valid.next();

        // Without a track to correct (the first detection, or after Lost) the first
        // measurement starts one; the second then corrects it.
        if !self.initialised {
            self.t_state_ns = t_ns;
            return self.start_and_correct(t_ns, first, second);
        }
        self.time_update(t_ns);
        if self.coast_status() == TrackStatus::Lost {
            return self.start_and_correct(t_ns, first, second);
        }

        let mut applied_nis = None;
        let mut rejected: Option<(Measured, f64)> = None;
        let mut failed_nis = None;
        for (z, r) in std::iter::once(first).chain(second) {
            match self.correct(&z, r) {
                Correction::Applied(nis) => {
                    applied_nis = Some(nis);
                    if matches!(z, Measured::Marker(_)) {
                        self.stats.marker_used += 1;
                    }
                }
                Correction::Rejected(nis) => {
                    rejected.get_or_insert((z, nis));
                }
                Correction::Failed(nis) => failed_nis = failed_nis.or(nis),
            }
        }
        if let Some(nis) = applied_nis {
            self.consecutive_rejections = 0;
            self.t_last_accept_ns = self.t_state_ns;
            self.stats.accepted += 1;
            return self.output(t_ns, TrackStatus::Locked, Some(nis));
        }
        if let Some((z, nis)) = rejected {
            if self.consecutive_rejections >= self.config.max_gate_rejections {
                self.initialise(z.vector());
                self.count_marker_start(&z);
                self.stats.accepted += 1;
                return self.output(t_ns, TrackStatus::Locked, Some(nis));
            }
            self.consecutive_rejections += 1;
            self.stats.gated_out += 1;
            return self.output(t_ns, self.coast_status(), Some(nis));
        }
        // The filter refused every measurement (e.g. S not positive definite): coast.
        self.stats.invalid += 1;
        self.output(t_ns, self.coast_status(), failed_nis)
    }

    /// (Re-)initialises at `first` and corrects with `second` if there is one.
    fn start_and_correct(
        &mut self,
        t_ns: u64,
        first: (Measured, Option<[f64; MEAS_DIM]>),
        second: Option<(Measured, Option<[f64; MEAS_DIM]>)>,
    ) -> TrackState {
        self.initialise(first.0.vector());
        self.count_marker_start(&first.0);
        self.stats.accepted += 1;
        let mut nis = None;
        if let Some((z, r)) = second
            && let Correction::Applied(n) = self.correct(&z, r)
        {
            nis = Some(n);
            self.count_marker_start(&z);
        }
        self.output(t_ns, TrackStatus::Locked, nis)
    }

    fn count_marker_start(&mut self, z: &Measured) {
        if matches!(z, Measured::Marker(_)) {
            self.stats.marker_used += 1;
        }
    }

    /// One gated correction with `z` (noise `r`, or the tracker's own).
    fn correct(&mut self, z: &Measured, r: Option<[f64; MEAS_DIM]>) -> Correction {
        // Put θ on the branch nearest the estimate, so the innovation is the short way round.
        let mut z_near = *z.vector();
        let d_theta = z_near[THETA] - self.filter.state()[THETA];
        z_near[THETA] += wrap_angle_deg(d_theta, self.config.theta_symmetry_deg) - d_theta;
        let z_near = SVector::from(z_near);
        let gate = self.config.gate_nis;
        let accept = |nis: f64| !(gate > 0.0 && nis > gate);
        let gated = match r {
            None => self.filter.update_gated(&z_near, accept),
            Some(r) => self.filter.update_gated_with_noise(
                &z_near,
                &SMatrix::from_diagonal(&SVector::from(r)),
                accept,
            ),
        };
        match gated {
            Err(_) => Correction::Failed(None),
            Ok(Gated::Rejected { nis }) => Correction::Rejected(nis),
            Ok(Gated::Applied(info)) => {
                self.wrap_state_theta();
                Correction::Applied(info.nis)
            }
            Ok(Gated::Failed { nis, .. }) => Correction::Failed(Some(nis)),
        }
    }

    /// The measurement vector with θ wrapped, or `None` if it cannot be a real pad.
    fn valid_measurement(&self, obs: &PadObservation) -> Option<[f64; MEAS_DIM]> {
        let mut z = obs.measurement();
        if !z.iter().all(|v| v.is_finite()) || z[2] <= 0.0 || z[3] <= 0.0 {
            return None;
        }
        z[THETA] = wrap_angle_deg(z[THETA], self.config.theta_symmetry_deg);
        Some(z)
    }

    /// Predicts to `t_ns` if time moved forward; otherwise treats the frame as simultaneous.
    fn time_update(&mut self, t_ns: u64) {
        if t_ns <= self.t_state_ns {
            self.stats.non_advancing_frames += 1;
            return;
        }
        // Dividing by the exact 1e9 keeps e.g. 100 ms at exactly the f64 nearest 0.1.
        let dt_s = (t_ns - self.t_state_ns) as f64 / 1e9;
        self.t_state_ns = t_ns;
        // On overflow the estimate freezes (finite); time still passes so the track goes Lost.
        if self.filter.set_transition(transition(dt_s)).is_ok() && self.filter.predict().is_ok() {
            self.wrap_state_theta();
        }
    }

    fn initialise(&mut self, z: &[f64; MEAS_DIM]) {
        let mut x = SVector::<f64, STATE_DIM>::zeros();
        x.fixed_rows_mut::<MEAS_DIM>(0).copy_from_slice(z);
        // `z` was checked finite, so this cannot fail; if it somehow did, keep the old state.
        if self.filter.set_state(x, self.p0).is_ok() {
            self.initialised = true;
        }
        self.t_last_accept_ns = self.t_state_ns;
        self.consecutive_rejections = 0;
        self.stats.initialisations += 1;
    }

    /// Moves θ back into `[-sym/2, sym/2)`; a shift by whole periods leaves P valid.
    fn wrap_state_theta(&mut self) {
        let mut x = *self.filter.state();
        let wrapped = wrap_angle_deg(x[THETA], self.config.theta_symmetry_deg);
        if wrapped != x[THETA] {
            x[THETA] = wrapped;
            let p = *self.filter.covariance();
            // Both are finite already; ignoring the impossible error keeps the old state.
            let _: Result<(), KalmanError> = self.filter.set_state(x, p);
        }
    }

    fn since_detection_ns(&self) -> u64 {
        self.t_state_ns.saturating_sub(self.t_last_accept_ns)
    }

    fn coast_status(&self) -> TrackStatus {
        if self.since_detection_ns() > self.coast_time_ns {
            TrackStatus::Lost
        } else {
            TrackStatus::Coasting
        }
    }

    fn output(&self, t_ns: u64, status: TrackStatus, nis: Option<f64>) -> TrackState {
        let x = self.filter.state();
        let p = self.filter.covariance();
        TrackState {
            t_ns,
            status,
            centre_px: [x[0], x[1]],
            width_px: x[2],
            height_px: x[3],
            theta_deg: x[4],
            velocity: [x[5], x[6], x[7], x[8], x[9]],
            covariance_diag: std::array::from_fn(|i| p[(i, i)]),
            since_detection_ns: if status == TrackStatus::Locked {
                0
            } else {
                self.since_detection_ns()
            },
            nis,
        }
    }

    fn uninitialised_output(&self, t_ns: u64) -> TrackState {
        TrackState {
            t_ns,
            status: TrackStatus::Uninitialised,
            centre_px: [0.0; 2],
            width_px: 0.0,
            height_px: 0.0,
            theta_deg: 0.0,
            velocity: [0.0; 5],
            covariance_diag: [0.0; STATE_DIM],
            since_detection_ns: 0,
            nis: None,
        }
    }
}
