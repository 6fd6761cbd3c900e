use serde::{Deserialize, Serialize};

use crate::error::ControlError;
use crate::pid::PidConfig;

/// How the descent speed is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DescentMode {
    /// The paper's ON/OFF gate: step down `paper_step_m` per frame while the pad looks square
    /// (|w − h| < `paper_square_tol_px`), hold height otherwise.
    Paper,
    /// Descent speed falls with the alignment error and with height.
    Smooth,
}

/// Where the height above the pad comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AltitudeSource {
    /// The FCU's rangefinder when it has one, the pad's apparent size otherwise, the FCU's
    /// local position (height above its origin) when neither.
    Auto,
    /// The FCU: its rangefinder, else its local position.
    Fcu,
    /// Only the pad's apparent size (no rangefinder indoors), the FCU's local position when
    /// the pad is out of view.
    Vision,
}

/// `[control.height_check]`: when the height is known well enough to descend fast. A
/// rangefinder in range is (it measures the ground itself), unless the pad's apparent size
/// disagrees with it; without one, the pad's size is when the FCU's height above its local
/// origin agrees with it. Anything else (one source alone, or sources that disagree) is
/// unconfirmed and never drives a fast descent: a frozen or wrong height near the ground is
/// how a vehicle hits it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeightCheckConfig {
    /// Two heights agree when they differ by at most this much, m ...
    pub tolerance_m: f64,
    /// ... or by this fraction of the height used, whichever is larger.
    pub tolerance_fraction: f64,
    /// Fastest descent while the height is unconfirmed, m/s.
    pub unconfirmed_descent_mps: f64,
}

impl Default for HeightCheckConfig {
    fn default() -> Self {
        Self {
            tolerance_m: 0.3,
            tolerance_fraction: 0.2,
            unconfirmed_descent_mps: 0.3,
        }
    }
}

/// What to do below the final height.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FinalAction {
    /// Hand over to the FCU's own landing (MAV_CMD_NAV_LAND).
    Land,
    /// Keep streaming a slow vertical descent until the FCU reports touchdown.
    Descend,
}

/// What to do when the landing cannot go on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AbortAction {
    Land,
    Hold,
    ReturnToLaunch,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DescentConfig {
    pub mode: DescentMode,
    /// Paper mode: height step per frame, m (0.025 in the paper).
    pub paper_step_m: f64,
    /// Paper mode: the pad counts as square below this |w − h|, px.
    pub paper_square_tol_px: f64,
    /// Smooth mode: top descent speed, m/s. Keep it under PX4's MPC_Z_VEL_MAX_DN (1 m/s).
    pub max_speed_mps: f64,
    /// Smooth mode: the speed falls linearly to 0 at this centre error, px.
    pub zero_speed_centre_error_px: f64,
    /// Smooth mode: ... and at this heading error, degrees.
    pub zero_speed_heading_error_deg: f64,
    /// Smooth mode: within this height above the final height the speed falls towards
    /// `min_speed_fraction`, m.
    pub slow_band_m: f64,
    pub min_speed_fraction: f64,
}

impl Default for DescentConfig {
    fn default() -> Self {
        Self {
            mode: DescentMode::Smooth,
            paper_step_m: 0.025,
            paper_square_tol_px: 5.0,
            max_speed_mps: 1.0,
            zero_speed_centre_error_px: 90.0,
            zero_speed_heading_error_deg: 25.0,
            slow_band_m: 1.0,
            min_speed_fraction: 0.25,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhaseConfig {
    /// Idle → Acquire after this many consecutive Locked frames.
    pub acquire_locked_frames: u32,
    /// Acquire → Align when the centre error is below this, px ...
    pub align_centre_tol_px: f64,
    /// ... and the heading error below this, degrees.
    pub align_heading_tol_deg: f64,
    /// Align → Descend after being aligned this long, s.
    pub align_dwell_s: f64,
    /// Errors this many times the tolerances send Align back to Acquire and Descend back to
    /// Align (hysteresis, so that noise at the edge does not flip phases).
    pub realign_factor: f64,
    /// Descend → Final below this height, m (0.2–0.5 m in the paper) ...
    pub final_height_m: f64,
    /// ... with the centre error under this, px (20 px in the paper) ...
    pub final_max_centre_error_px: f64,
    /// ... and the heading error under this, degrees. Otherwise hold the height and correct ...
    pub final_max_heading_error_deg: f64,
    /// ... for at most this long, then land where it is, s.
    pub final_align_timeout_s: f64,
    /// The final descent waits at the final height while the pad's velocity changes faster
    /// than this (a braking or accelerating rover), m/s².
    pub final_max_pad_accel_mps2: f64,
    /// ... and while the vehicle moves over the pad faster than this (a gust carrying it
    /// across), m/s.
    pub final_max_speed_over_pad_mps: f64,
    pub final_action: FinalAction,
    /// Final with `descend`: vertical speed, m/s.
    pub final_descent_mps: f64,
    /// Without an FCU landed state: the height at which touchdown is assumed, m.
    pub contact_height_m: f64,
    /// Blind final: the gain pulling the vehicle back over where the pad was last seen, by
    /// the FCU's local position, 1/s (0: no hold).
    pub final_hold_gain_per_s: f64,
}

impl Default for PhaseConfig {
    fn default() -> Self {
        Self {
            acquire_locked_frames: 5,
            align_centre_tol_px: 50.0,
            align_heading_tol_deg: 15.0,
            align_dwell_s: 0.2,
            realign_factor: 2.0,
            final_height_m: 0.6,
            final_max_centre_error_px: 20.0,
            final_max_heading_error_deg: 2.0,
            final_align_timeout_s: 8.0,
            final_max_pad_accel_mps2: 0.15,
            final_max_speed_over_pad_mps: 0.15,
            final_action: FinalAction::Descend,
            final_descent_mps: 0.7,
            contact_height_m: 0.05,
            final_hold_gain_per_s: 2.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    /// Track coasting: hold position this long before searching, s.
    pub hold_time_s: f64,
    /// Search: climb to this height to see more ground, m.
    pub search_height_m: f64,
    /// Search: climb rate, m/s.
    pub search_climb_mps: f64,
    /// Give up after this many searches in one landing.
    pub max_search_retries: u32,
    /// Give up when a search has not found the pad in this long, s.
    pub search_timeout_s: f64,
    pub abort_action: AbortAction,
    /// No camera frame for this long: hold, s.
    pub frame_timeout_s: f64,
    /// No camera frame for this long: abort, s.
    pub frame_abort_s: f64,
    /// Losing the pad below this height does not climb: the camera is too close to see it
    /// and climbing blind is worse than finishing the landing, m.
    pub blind_commit_height_m: f64,
    /// The FCU's "on the ground" is believed only when the pad's size does not put the
    /// vehicle higher than this (a rangefinder reading below it confirms the claim too): a
    /// forged or mistaken landed state must not end a descent metres up, m.
    pub ground_claim_max_height_m: f64,
    /// Blind final: carried this far from where the pad was last seen (the FCU's position),
    /// the vehicle climbs to find the pad again instead of touching down off it, m.
    pub final_drift_abort_m: f64,
    /// A track coasting through missed detections for up to this long is still servoed on
    /// (its prediction, at the height held) before the vehicle holds: a pad at the edge of the
    /// view or a gust costs a frame or two, not the approach, s.
    pub coast_servo_s: f64,
    /// Below this height the blind final's drift no longer sends the vehicle back up: it is
    /// about to touch down (or already rides a moving deck while the land detector decides), m.
    pub final_drift_min_height_m: f64,
    /// The pad lost below `blind_commit_height_m` is landed on blind only when the vehicle
    /// is within this of where it should be (last seen, carried on by its velocity); further
    /// off, the vehicle holds to find it again, m.
    pub blind_commit_max_offset_m: f64,
    /// Engaged (offboard, armed, flying) this long without locking the pad: search, s.
    pub acquire_timeout_s: f64,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            hold_time_s: 1.5,
            search_height_m: 5.0,
            search_climb_mps: 0.5,
            max_search_retries: 2,
            search_timeout_s: 15.0,
            abort_action: AbortAction::Land,
            frame_timeout_s: 0.5,
            frame_abort_s: 3.0,
            blind_commit_height_m: 0.8,
            ground_claim_max_height_m: 1.0,
            final_drift_abort_m: 0.3,
            coast_servo_s: 0.5,
            final_drift_min_height_m: 0.3,
            blind_commit_max_offset_m: 0.2,
            acquire_timeout_s: 3.0,
        }
    }
}

/// The controller's configuration, `[control]` in a config file. The defaults are the
/// paper's PD gains (three times its yaw gains) with smooth descent, which starts descending
/// (slowly) while still aligning; [`ControlConfig::paper`] is the paper's own system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Image x error (px) → lateral velocity (m/s).
    pub pid_x: PidConfig,
    /// Image y error (px) → forward velocity (m/s).
    pub pid_y: PidConfig,
    /// Heading error (deg) → yaw rate (rad/s).
    pub pid_yaw: PidConfig,
    /// Remove the image shift caused by the vehicle's own roll and pitch.
    pub attitude_compensation: bool,
    pub altitude_source: AltitudeSource,
    /// Largest climb speed ever commanded, m/s.
    pub max_climb_mps: f64,
    /// Above this height the lateral gains grow with the height (h / this): the same pixel
    /// error is that many more metres, and a pad 3 m off seen from 8 m would otherwise be
    /// approached at a third of the speed. 0 turns it off, m.
    pub gain_schedule_height_m: f64,
    pub descent: DescentConfig,
    pub phases: PhaseConfig,
    pub failsafe: FailsafeConfig,
    pub height_check: HeightCheckConfig,
    /// The pad's velocity in the FCU's frame fed forward into every velocity command.
    pub feedforward: crate::motion::FeedforwardConfig,
    /// Gusts the FCU's velocity loop has not rejected, added to the command.
    pub wind: crate::wind::WindCompensationConfig,
}

/// The paper's gains (kp, kd, ki; limit): x 0.005, 0.0008, 0.00005, ±0.75 m/s;
/// y 0.006, 0.00085, 0.00006, ±0.75 m/s; yaw 0.004, 0.0005, 0.00001, ±0.35 rad/s.
pub fn paper_pid(axis: PaperAxis, terms: PaperTerms) -> PidConfig {
    let (kp, kd, ki, limit) = match axis {
        PaperAxis::X => (0.005, 0.0008, 0.00005, 0.75),
        PaperAxis::Y => (0.006, 0.00085, 0.00006, 0.75),
        PaperAxis::Yaw => (0.004, 0.0005, 0.00001, 0.35),
    };
    let (use_d, use_i) = match terms {
        PaperTerms::P => (false, false),
        PaperTerms::Pd => (true, false),
        PaperTerms::Pid => (true, true),
    };
    PidConfig {
        kp,
        ki: if use_i { ki } else { 0.0 },
        kd: if use_d { kd } else { 0.0 },
        output_limit: limit,
        integrator_limit: limit * 0.5,
        ..PidConfig::default()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PaperAxis {
    X,
    Y,
    Yaw,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PaperTerms {
    P,
    Pd,
    Pid,
}

impl ControlConfig {
    /// The paper's system: its gains with the given terms, its ON/OFF descent gate, and
    /// tight alignment before descending (the gate itself does not look at the centre).
    pub fn paper(terms: PaperTerms) -> Self {
        let mut c = Self {
            pid_x: paper_pid(PaperAxis::X, terms),
            pid_y: paper_pid(PaperAxis::Y, terms),
            pid_yaw: paper_pid(PaperAxis::Yaw, terms),
            ..Self::default()
        };
        c.descent.mode = DescentMode::Paper;
        c.phases.align_centre_tol_px = 15.0;
        c.phases.align_heading_tol_deg = 5.0;
        c.phases.align_dwell_s = 0.5;
        c
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        self.pid_x.validate("pid_x")?;
        self.pid_y.validate("pid_y")?;
        self.pid_yaw.validate("pid_yaw")?;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ControlError::Config(format!(
                    "{name} = {v} must be positive"
                )))
            }
        };
        let non_negative = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(ControlError::Config(format!(
                    "{name} = {v} must not be negative"
                )))
            }
        };
        positive("max_climb_mps", self.max_climb_mps)?;
        non_negative("gain_schedule_height_m", self.gain_schedule_height_m)?;
        let d = &self.descent;
        positive("descent.paper_step_m", d.paper_step_m)?;
        positive("descent.paper_square_tol_px", d.paper_square_tol_px)?;
        positive("descent.max_speed_mps", d.max_speed_mps)?;
        positive(
            "descent.zero_speed_centre_error_px",
            d.zero_speed_centre_error_px,
        )?;
        positive(
            "descent.zero_speed_heading_error_deg",
            d.zero_speed_heading_error_deg,
        )?;
        non_negative("descent.slow_band_m", d.slow_band_m)?;
        if !(0.0..=1.0).contains(&d.min_speed_fraction) {
            return Err(ControlError::Config(format!(
                "descent.min_speed_fraction = {} must be within 0..=1",
                d.min_speed_fraction
            )));
        }
        let p = &self.phases;
        positive("phases.align_centre_tol_px", p.align_centre_tol_px)?;
        positive("phases.align_heading_tol_deg", p.align_heading_tol_deg)?;
        non_negative("phases.align_dwell_s", p.align_dwell_s)?;
        if !p.realign_factor.is_finite() || p.realign_factor < 1.0 {
            return Err(ControlError::Config(format!(
                "phases.realign_factor = {} must be at least 1",
                p.realign_factor
            )));
        }
        positive("phases.final_height_m", p.final_height_m)?;
        positive(
            "phases.final_max_centre_error_px",
            p.final_max_centre_error_px,
        )?;
        positive(
            "phases.final_max_heading_error_deg",
            p.final_max_heading_error_deg,
        )?;
        positive("phases.final_align_timeout_s", p.final_align_timeout_s)?;
        positive(
            "phases.final_max_pad_accel_mps2",
            p.final_max_pad_accel_mps2,
        )?;
        positive(
            "phases.final_max_speed_over_pad_mps",
            p.final_max_speed_over_pad_mps,
        )?;
        positive("phases.final_descent_mps", p.final_descent_mps)?;
        non_negative("phases.contact_height_m", p.contact_height_m)?;
        non_negative("phases.final_hold_gain_per_s", p.final_hold_gain_per_s)?;
        let f = &self.failsafe;
        non_negative("failsafe.hold_time_s", f.hold_time_s)?;
        non_negative("failsafe.coast_servo_s", f.coast_servo_s)?;
        non_negative(
            "failsafe.final_drift_min_height_m",
            f.final_drift_min_height_m,
        )?;
        non_negative(
            "failsafe.blind_commit_max_offset_m",
            f.blind_commit_max_offset_m,
        )?;
        positive("failsafe.search_height_m", f.search_height_m)?;
        positive("failsafe.acquire_timeout_s", f.acquire_timeout_s)?;
        positive("failsafe.search_climb_mps", f.search_climb_mps)?;
        positive("failsafe.search_timeout_s", f.search_timeout_s)?;
        positive("failsafe.frame_timeout_s", f.frame_timeout_s)?;
        if !f.frame_abort_s.is_finite() || f.frame_abort_s < f.frame_timeout_s {
            return Err(ControlError::Config(format!(
                "failsafe.frame_abort_s = {} must be at least frame_timeout_s = {}",
                f.frame_abort_s, f.frame_timeout_s
            )));
        }
        non_negative("failsafe.blind_commit_height_m", f.blind_commit_height_m)?;
        positive(
            "failsafe.ground_claim_max_height_m",
            f.ground_claim_max_height_m,
        )?;
        positive("failsafe.final_drift_abort_m", f.final_drift_abort_m)?;
        let ff = &self.feedforward;
        positive("feedforward.time_constant_s", ff.time_constant_s)?;
        non_negative("feedforward.max_mps", ff.max_mps)?;
        positive("feedforward.hold_s", ff.hold_s)?;
        non_negative("feedforward.max_yaw_rate_radps", ff.max_yaw_rate_radps)?;
        positive("feedforward.too_fast_abort_s", ff.too_fast_abort_s)?;
        non_negative(
            "feedforward.too_fast_gap_rate_mps",
            ff.too_fast_gap_rate_mps,
        )?;
        let w = &self.wind;
        positive("wind.fcu_time_constant_s", w.fcu_time_constant_s)?;
        positive("wind.filter_time_constant_s", w.filter_time_constant_s)?;
        non_negative("wind.max_mps", w.max_mps)?;
        let h = &self.height_check;
        non_negative("height_check.tolerance_m", h.tolerance_m)?;
        non_negative("height_check.tolerance_fraction", h.tolerance_fraction)?;
        positive(
            "height_check.unconfirmed_descent_mps",
            h.unconfirmed_descent_mps,
        )?;
        Ok(())
    }
}

impl Default for ControlConfig {
    fn default() -> Self {
        let yaw = paper_pid(PaperAxis::Yaw, PaperTerms::Pd);
        Self {
            pid_x: paper_pid(PaperAxis::X, PaperTerms::Pd),
            pid_y: paper_pid(PaperAxis::Y, PaperTerms::Pd),
            // Three times the paper's yaw gains: with its kp = 0.004 (rad/s)/° the heading
            // converges with a 4.4 s time constant, which alone takes ~17 s from 45° to 1°
            // and sets the landing time. Measured on the kinematic plant (tests/closed_loop.rs).
            pid_yaw: PidConfig {
                kp: 3.0 * yaw.kp,
                kd: 3.0 * yaw.kd,
                ..yaw
            },
            attitude_compensation: true,
            altitude_source: AltitudeSource::Auto,
            max_climb_mps: 1.0,
            // The paper's start height: its gains are tuned there.
            gain_schedule_height_m: 3.5,
            descent: DescentConfig::default(),
            phases: PhaseConfig::default(),
            failsafe: FailsafeConfig::default(),
            height_check: HeightCheckConfig::default(),
            feedforward: crate::motion::FeedforwardConfig::default(),
            wind: crate::wind::WindCompensationConfig::default(),
        }
    }
}
