//! The landing state machine: from the tracker's estimate and the FCU's telemetry to one
//! command per step, with every phase change an event that says why.

use msgs::{
    CameraModel, Command, LandedState, Phase, PhaseEvent, Telemetry, TrackState, TrackStatus,
    VelocityCommand,
};
use serde::{Deserialize, Serialize};

use crate::config::{
    AbortAction, AltitudeSource, ControlConfig, DescentMode, FinalAction, PhaseConfig,
};
use crate::error::ControlError;
use crate::mapping::{
    body_to_ned, centre_setpoint_px, image_offset_to_body_m, image_to_body, level_image_point,
    vision_height_m,
};
use crate::motion::{MotionSample, PadMotion};
use crate::pid::Pid;
use crate::wind::WindCompensation;

/// Everything one step looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// Now (monotonic; sim time in simulation).
    pub t_ns: u64,
    /// The tracker's latest estimate.
    pub track: TrackState,
    /// Capture time of the newest camera frame, None if none has arrived.
    pub last_frame_t_ns: Option<u64>,
    /// The detector's own pad centre in this step's frame, when it found the pad: the pad's
    /// motion is measured on it (the track smooths, and lags).
    pub observed_centre_px: Option<msgs::PointPx>,
    /// The detector's own pad heading in this step's frame, deg: the deck's yaw rate is
    /// measured on it (the track's heading lags the vehicle's own turns).
    pub observed_theta_deg: Option<f64>,
    pub telemetry: Telemetry,
}

/// What the step measured on the way, for logs and tuning.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Diagnostics {
    /// Pad centre minus its setpoint (after attitude compensation), px.
    pub centre_error_px: Option<[f64; 2]>,
    pub heading_error_deg: Option<f64>,
    /// Height from the pad's apparent size.
    pub height_vision_m: Option<f64>,
    /// Height from the FCU.
    pub height_fcu_m: Option<f64>,
    /// Height above the FCU's local origin (−z of its local position).
    #[serde(default)]
    pub height_local_m: Option<f64>,
    /// Height the controller used (per `altitude_source`, or dead-reckoned).
    pub height_used_m: Option<f64>,
    /// A second source agreed with the height used (see `[control.height_check]`); an
    /// unconfirmed height keeps the descent slow.
    #[serde(default)]
    pub height_confirmed: bool,
    /// The pad's velocity in the FCU's frame, fed forward into the command (body forward,
    /// right), m/s.
    #[serde(default)]
    pub feedforward_mps: Option<[f64; 2]>,
    /// The same in the FCU's NED frame (north, east), m/s.
    #[serde(default)]
    pub pad_velocity_ned_mps: Option<[f64; 2]>,
    /// Where the pad is from the vehicle's centre this step, in its yaw-rotated level axes
    /// (forward, right), m: seen in the image (attitude levelled) at the height used.
    #[serde(default)]
    pub pad_offset_body_m: Option<[f64; 2]>,
    /// The FCU said "on the ground" while the pad's size put the vehicle higher than
    /// `failsafe.ground_claim_max_height_m` (and no rangefinder agreed): the claim was ignored.
    #[serde(default)]
    pub ground_claim_ignored: bool,
    /// Added to this step's command for what the FCU's velocity loop has not rejected of the
    /// wind (body forward, right), m/s.
    #[serde(default)]
    pub wind_compensation_mps: Option<[f64; 2]>,
}

/// One step's result.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    pub t_ns: u64,
    pub command: Command,
    /// The phase after this step.
    pub phase: Phase,
    /// The phase change this step made, if any.
    pub event: Option<PhaseEvent>,
    pub diagnostics: Diagnostics,
}

/// The pad as the servo sees it this step.
#[derive(Debug, Clone, Copy)]
struct View {
    centre_px: [f64; 2],
    width_px: f64,
    height_px: f64,
    theta_deg: f64,
    /// The tracker's prediction through a short gap in the detections, not a measurement:
    /// servoed on at the height held, and never a reason to change phase.
    coasting: bool,
}

/// One servo step on a measured view: what Acquire, Align and Descend decide on.
#[derive(Debug, Clone, Copy)]
struct Servoed {
    /// The servo's lateral command, body (forward, right), m/s.
    lateral_mps: [f64; 2],
    yaw_rate_radps: f64,
    /// Distance of the pad's centre from its setpoint, px.
    centre_error_px: f64,
    /// Magnitude of the pad's heading error, deg.
    heading_error_deg: f64,
}

impl Servoed {
    /// The servo's lateral and yaw command at the vertical speed `vz_mps` (down positive).
    fn velocity(&self, vz_mps: f64) -> Command {
        Command::Velocity(VelocityCommand {
            vx_mps: self.lateral_mps[0],
            vy_mps: self.lateral_mps[1],
            vz_mps,
            yaw_rate_radps: self.yaw_rate_radps,
        })
    }

    /// Within the alignment tolerances.
    fn aligned(&self, p: &PhaseConfig) -> bool {
        self.centre_error_px < p.align_centre_tol_px
            && self.heading_error_deg < p.align_heading_tol_deg
    }

    /// Beyond the alignment tolerances widened by `realign_factor` (hysteresis, so that an
    /// aligned vehicle does not flicker out of its phase).
    fn misaligned(&self, p: &PhaseConfig) -> bool {
        self.centre_error_px > p.align_centre_tol_px * p.realign_factor
            || self.heading_error_deg > p.align_heading_tol_deg * p.realign_factor
    }
}

/// The visual-servoing controller and landing state machine.
#[derive(Debug, Clone)]
pub struct Controller {
    config: ControlConfig,
    camera: CameraModel,
    pad_side_m: f64,
    pid_x: Pid,
    pid_y: Pid,
    pid_yaw: Pid,
    phase: Phase,
    phase_since_ns: u64,
    locked_frames: u32,
    aligned_since_ns: Option<u64>,
    searches: u32,
    /// Where the pad was last seen, in the FCU's local frame (north, east, m) and when (ns):
    /// the blind final holds the vehicle over it.
    pad_anchor: Option<([f64; 2], u64)>,
    last_t_ns: Option<u64>,
    height_estimate_m: Option<f64>,
    last_vz_mps: f64,
    /// The phase before Hold, so that a short dropout near the ground can commit.
    held_from: Option<Phase>,
    /// When the vehicle reached the final height without being centred.
    final_wait_since_ns: Option<u64>,
    /// This step's height is confirmed by a second source.
    height_confirmed: bool,
    /// The pad's velocity in the FCU's frame, fed forward.
    motion: PadMotion,
    /// This step's feed-forward, body (forward, right), m/s.
    feedforward_mps: [f64; 2],
    /// Since when the pad has been faster than the feed-forward can follow.
    too_fast_since_ns: Option<u64>,
    /// Since when Idle has been engaged (offboard, armed, flying) without a lock.
    engaged_since_ns: Option<u64>,
    /// What the FCU's velocity loop has not rejected of the wind.
    wind: WindCompensation,
}

type Step = (Command, Option<(Phase, String)>);

/// Within this of the search height the search holds its height, m.
const SEARCH_BAND_M: f64 = 0.2;

impl Controller {
    pub fn new(
        config: ControlConfig,
        camera: CameraModel,
        pad_side_m: f64,
    ) -> Result<Self, ControlError> {
        config.validate()?;
        if !(pad_side_m.is_finite() && pad_side_m > 0.0) {
            return Err(ControlError::Config(format!(
                "pad side {pad_side_m} m must be positive"
            )));
        }
        camera
            .validate()
            .map_err(|e| ControlError::Config(format!("camera.{e}")))?;
        if !(camera.focal_x_px().is_finite() && camera.focal_x_px() > 0.0) {
            return Err(ControlError::Config(format!(
                "camera hfov {} rad gives no usable focal length",
                camera.hfov_rad
            )));
        }
        Ok(Self {
            motion: PadMotion::new(config.feedforward),
            wind: WindCompensation::new(config.wind),
            pid_x: Pid::new(config.pid_x),
            pid_y: Pid::new(config.pid_y),
            pid_yaw: Pid::new(config.pid_yaw),
            config,
            camera,
            pad_side_m,
            phase: Phase::Idle,
            phase_since_ns: 0,
            locked_frames: 0,
            aligned_since_ns: None,
            searches: 0,
            pad_anchor: None,
            last_t_ns: None,
            height_estimate_m: None,
            last_vz_mps: 0.0,
            held_from: None,
            final_wait_since_ns: None,
            height_confirmed: false,
            feedforward_mps: [0.0, 0.0],
            too_fast_since_ns: None,
            engaged_since_ns: None,
        })
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// Starts a new landing attempt from Idle (after Landed, Aborted or Yielded).
    pub fn reset(&mut self) {
        let (config, camera, side) = (self.config.clone(), self.camera, self.pad_side_m);
        if let Ok(fresh) = Self::new(config, camera, side) {
            *self = fresh;
        }
    }

    /// Puts the machine in `phase` at `t_ns`: for tests of single transitions.
    #[doc(hidden)]
    pub fn force_phase(&mut self, phase: Phase, t_ns: u64, height_m: Option<f64>) {
        self.phase = phase;
        self.phase_since_ns = t_ns;
        self.last_t_ns = Some(t_ns);
        self.height_estimate_m = height_m;
        if phase == Phase::Align {
            self.aligned_since_ns = Some(t_ns);
        }
    }

    /// One control step. Never fails, never panics: whatever the input, the command is finite
    /// and within the configured limits.
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let t = input.t_ns;
        let dt_s = self
            .last_t_ns
            .map_or(0.0, |last| t.saturating_sub(last) as f64 * 1e-9);
        self.last_t_ns = Some(self.last_t_ns.map_or(t, |last| last.max(t)));
        let mut tel = sanitised(&input.telemetry);
        let view = self.view(&input.track, &tel);
        let height_fcu_m = tel.height_m;
        // Only a Locked track measures the height: a coasting one extrapolates the width.
        let height_vision_m = view
            .filter(|v| !v.coasting)
            .and_then(|v| vision_height_m(&self.camera, self.pad_side_m, v.width_px));
        // "On the ground" with the pad seen from metres up is not believed (unless a
        // rangefinder agrees): one forged or mistaken message must not end the descent there.
        let max_claim_m = self.config.failsafe.ground_claim_max_height_m;
        let ground_claim_ignored = tel.landed == LandedState::OnGround
            && height_vision_m.is_some_and(|h| h > max_claim_m)
            && !height_fcu_m.is_some_and(|h| h <= max_claim_m);
        if ground_claim_ignored {
            tel.landed = LandedState::Unknown;
        }
        let height_local_m = tel.height_local_m();
        self.update_height(height_fcu_m, height_vision_m, height_local_m, dt_s);
        let pad_offset_body_m = self.locate_pad(t, view, &tel);
        self.update_pad_motion(t, input, view, &tel);
        self.measure_wind(t, &tel);
        let mut diagnostics = Diagnostics {
            feedforward_mps: Some(self.feedforward_mps),
            pad_velocity_ned_mps: Some(self.motion.feedforward_ned(t)),
            pad_offset_body_m,
            height_vision_m,
            height_fcu_m,
            height_local_m,
            height_used_m: self.height_estimate_m,
            height_confirmed: self.height_confirmed,
            ground_claim_ignored,
            ..Diagnostics::default()
        };
        if input.track.status == TrackStatus::Locked {
            self.locked_frames = self.locked_frames.saturating_add(u32::from(view.is_some()));
        }
        if view.is_none() {
            self.locked_frames = 0;
        }

        let frames_stale = input.last_frame_t_ns.is_none_or(|f| {
            t.saturating_sub(f) as f64 * 1e-9 > self.config.failsafe.frame_timeout_s
        });
        let too_fast = self.too_fast(t);
        let (command, transition) = self
            .guards(input, &tel)
            .or(too_fast)
            .map(|next| (Command::None, Some(next)))
            .unwrap_or_else(|| {
                self.phase_step(t, &tel, &input.track, view, frames_stale, &mut diagnostics)
            });
        let command = self.clamp(self.with_wind_compensation(command, &tel, &mut diagnostics));
        self.last_vz_mps = match command {
            Command::Velocity(v) => v.vz_mps,
            _ => 0.0,
        };
        let event = transition.map(|(to, reason)| self.enter(to, t, reason));
        // A guard's transition decides the command of its new phase at once.
        let command = match (&event, command) {
            (Some(e), Command::None) if e.to != Phase::Yielded => self.entry_command(e.to),
            (_, c) => c,
        };
        match command {
            Command::Velocity(v) => self.wind.commanded(t, [v.vx_mps, v.vy_mps], tel.yaw_rad),
            // The FCU flies something else (or nothing of ours): the model has nothing to follow.
            _ => self.wind.reset(),
        }
        ControlOutput {
            t_ns: t,
            command,
            phase: self.phase,
            event,
            diagnostics,
        }
    }

    /// The height this step uses (measured per `altitude_source`, else above the FCU's origin,
    /// else dead-reckoned from the last command), and whether a second source confirms it.
    fn update_height(
        &mut self,
        height_fcu_m: Option<f64>,
        height_vision_m: Option<f64>,
        height_local_m: Option<f64>,
        dt_s: f64,
    ) {
        let measured = match self.config.altitude_source {
            AltitudeSource::Fcu => height_fcu_m,
            AltitudeSource::Vision => height_vision_m,
            AltitudeSource::Auto => height_fcu_m.or(height_vision_m),
        }
        .or(height_local_m);
        self.height_confirmed = {
            let c = &self.config.height_check;
            let agree = |a: f64, b: f64| {
                (a - b).abs() <= c.tolerance_m.max(c.tolerance_fraction * a.min(b))
            };
            match (height_fcu_m, height_vision_m, height_local_m) {
                // The rangefinder measures the ground itself; the pad's size must agree with
                // it when both are there (a disagreement is something wrong).
                (Some(r), Some(v), _) => agree(r, v),
                (Some(_), None, _) => true,
                // Without one, the pad's size needs the FCU's height above its origin to agree
                // (that height drifts with the barometer, so it only confirms, never decides).
                (None, Some(v), Some(l)) => agree(v, l),
                _ => false,
            }
        };
        self.height_estimate_m = match measured {
            Some(h) => Some(h),
            // Dead-reckon from the last command while nothing measures the height.
            None => self
                .height_estimate_m
                .map(|h| (h - self.last_vz_mps * dt_s).max(0.0)),
        };
    }

    /// Where the measured pad is from the vehicle (yaw-rotated level axes, forward and right,
    /// m), and its place in the FCU's frame remembered for the blind final.
    fn locate_pad(&mut self, t: u64, view: Option<View>, tel: &Telemetry) -> Option<[f64; 2]> {
        let mut pad_offset_body_m = None;
        // Measured places only: a coasting track's prediction is not where the pad was seen.
        if let (Some(v), Some(h)) = (view.filter(|v| !v.coasting), self.height_estimate_m) {
            let sp = centre_setpoint_px(&self.camera, Some(h));
            let err = [v.centre_px[0] - sp[0], v.centre_px[1] - sp[1]];
            pad_offset_body_m = Some(image_offset_to_body_m(&self.camera, err, h));
        }
        // The pad's place on the ground in the FCU's frame, for the blind final.
        if let (Some(off), Some(p)) = (pad_offset_body_m, tel.position_ned_m) {
            let (s, c) = tel.yaw_rad.sin_cos();
            self.pad_anchor = Some((
                [
                    p[0] + c * off[0] - s * off[1],
                    p[1] + s * off[0] + c * off[1],
                ],
                t,
            ));
        }
        pad_offset_body_m
    }

    /// Updates the pad's estimated motion from the detector's own sighting, and this step's
    /// feed-forward from it.
    fn update_pad_motion(
        &mut self,
        t: u64,
        input: &ControlInput,
        view: Option<View>,
        tel: &Telemetry,
    ) {
        let observed = input
            .observed_centre_px
            .filter(|_| view.is_some())
            .and_then(|p| self.levelled(p, tel));
        if let (Some(p), Some(h), Some(vb)) =
            (observed, self.height_estimate_m, tel.velocity_body_mps)
        {
            let sp = centre_setpoint_px(&self.camera, Some(h));
            self.motion.update(
                &self.camera,
                &MotionSample {
                    t_ns: t,
                    centre_error_px: [p[0] - sp[0], p[1] - sp[1]],
                    height_m: h,
                    roll_rad: tel.roll_rad,
                    pitch_rad: tel.pitch_rad,
                    yaw_rad: tel.yaw_rad,
                    velocity_body_mps: vb,
                },
            );
        }
        if let Some(theta) = input.observed_theta_deg.filter(|_| view.is_some()) {
            self.motion.update_yaw(t, theta, tel.yaw_rad);
        }
        self.feedforward_mps = self.motion.feedforward_body(t, tel.yaw_rad);
    }

    /// Feeds the FCU's velocity to the wind model, restarting it when a touchdown stalls the
    /// final descent.
    fn measure_wind(&mut self, t: u64, tel: &Telemetry) {
        if let Some(vb) = tel.velocity_body_mps {
            let height = self.height_estimate_m;
            self.wind
                .measure(t, vb, tel.roll_rad, tel.pitch_rad, tel.yaw_rad, height);
            // Touching down: the descent stalls on the ground. A compensation still asking
            // for speed there would tilt the vehicle against the ground's friction and keep
            // the FCU's land detector from confirming the landing.
            let stalled = self.phase == Phase::Final
                && height.is_some_and(|h| h < self.config.wind.hold_below_height_m)
                && self.last_vz_mps >= 0.2
                && vb[2] < 0.3 * self.last_vz_mps;
            if stalled {
                self.wind.reset();
            }
        }
    }

    /// A command plus what the FCU's loop has not rejected of the wind, in every phase that
    /// flies toward the pad (not Idle: the pilot's vehicle until the pad is locked).
    fn with_wind_compensation(
        &self,
        command: Command,
        tel: &Telemetry,
        diagnostics: &mut Diagnostics,
    ) -> Command {
        let Command::Velocity(v) = command else {
            return command;
        };
        if !matches!(
            self.phase,
            Phase::Acquire
                | Phase::Align
                | Phase::Descend
                | Phase::Final
                | Phase::Hold
                | Phase::Search
        ) || tel.landed == LandedState::OnGround
        {
            return command;
        }
        let [cx, cy] = self.wind.compensation_body(tel.yaw_rad);
        diagnostics.wind_compensation_mps = Some([cx, cy]);
        Command::Velocity(VelocityCommand {
            vx_mps: v.vx_mps + cx,
            vy_mps: v.vy_mps + cy,
            ..v
        })
    }

    /// The vehicle's horizontal speed relative to the pad (the FCU's velocity minus the
    /// pad's estimated velocity), m/s; None without the FCU's velocity.
    fn speed_over_pad_mps(&self, t: u64, tel: &Telemetry) -> Option<f64> {
        let v = tel.velocity_body_mps?;
        let r = body_to_ned(tel.roll_rad, tel.pitch_rad, tel.yaw_rad);
        let v_ned = [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        ];
        let pad = self.motion.feedforward_ned(t);
        Some((v_ned[0] - pad[0]).hypot(v_ned[1] - pad[1])).filter(|s| s.is_finite())
    }

    /// A pad faster than the vehicle may follow (`feedforward.max_mps`) for
    /// `too_fast_abort_s`: the landing is aborted with that reason, never flown to a
    /// touchdown behind the pad.
    fn too_fast(&mut self, t: u64) -> Option<(Phase, String)> {
        let ff = self.config.feedforward;
        let chasing = matches!(
            self.phase,
            Phase::Acquire | Phase::Align | Phase::Descend | Phase::Hold | Phase::Search
        );
        let stop_error_px = self.config.descent.zero_speed_centre_error_px;
        let speed = self
            .motion
            .speed_mps(t)
            .filter(|s| *s > ff.max_mps && chasing && self.motion.falling_behind(t, stop_error_px));
        let Some(speed) = speed else {
            self.too_fast_since_ns = None;
            return None;
        };
        let since = *self.too_fast_since_ns.get_or_insert(t);
        let for_s = t.saturating_sub(since) as f64 * 1e-9;
        (for_s >= ff.too_fast_abort_s).then(|| {
            (
                Phase::Aborted,
                format!(
                    "the pad moves at {speed:.1} m/s, faster than this vehicle follows (control.feedforward.max_mps = {:.1} m/s): falling behind it for {for_s:.1} s",
                    ff.max_mps
                ),
            )
        })
    }

    /// Conditions that override every phase: the link, the pilot, the camera.
    fn guards(&self, input: &ControlInput, tel: &Telemetry) -> Option<(Phase, String)> {
        let active = !matches!(
            self.phase,
            Phase::Idle | Phase::Landed | Phase::Aborted | Phase::Yielded
        );
        if !active {
            return None;
        }
        if !tel.link_ok {
            return Some((Phase::Yielded, "FCU link lost: stopped commanding".into()));
        }
        // In Final with `land` the FCU is in its Land mode because we asked: not a takeover.
        let our_land =
            self.phase == Phase::Final && self.config.phases.final_action == FinalAction::Land;
        if !tel.offboard && !our_land {
            return Some((
                Phase::Yielded,
                "the FCU left offboard mode (pilot took over): stopped commanding".into(),
            ));
        }
        if self.phase == Phase::Final {
            // Committed: the camera no longer matters.
            return None;
        }
        let fs = &self.config.failsafe;
        let age_s = match input.last_frame_t_ns {
            Some(f) => input.t_ns.saturating_sub(f) as f64 * 1e-9,
            None => f64::INFINITY,
        };
        if age_s > fs.frame_abort_s {
            return Some((Phase::Aborted, format!("no camera frame for {age_s:.1} s")));
        }
        if age_s > fs.frame_timeout_s && self.phase != Phase::Hold {
            return Some((
                Phase::Hold,
                format!("camera frames stopped ({age_s:.2} s since the last)"),
            ));
        }
        None
    }

    /// The current phase's own decision when no guard overrides it: dispatches to its step.
    fn phase_step(
        &mut self,
        t: u64,
        tel: &Telemetry,
        track: &TrackState,
        view: Option<View>,
        frames_stale: bool,
        diagnostics: &mut Diagnostics,
    ) -> Step {
        match self.phase {
            Phase::Idle => self.idle_step(t, tel),
            Phase::Acquire | Phase::Align | Phase::Descend => {
                self.servoing_step(t, tel, track, view, diagnostics)
            }
            Phase::Final => self.final_step(t, tel, view, diagnostics),
            Phase::Landed => (Command::Land, None),
            Phase::Hold => self.hold_step(t, tel, track, view, frames_stale),
            Phase::Search => self.search_step(t, tel, view),
            Phase::Aborted => (self.abort_command(), None),
            Phase::Yielded => (Command::None, None),
        }
    }

    /// Seconds since the current phase was entered.
    fn in_phase_s(&self, t: u64) -> f64 {
        t.saturating_sub(self.phase_since_ns) as f64 * 1e-9
    }

    /// Idle: Acquire once engaged with the pad locked long enough, Search when engaged too
    /// long without a lock.
    fn idle_step(&mut self, t: u64, tel: &Telemetry) -> Step {
        let p = self.config.phases;
        let fs = self.config.failsafe;
        let command = if tel.link_ok {
            Command::STOP
        } else {
            Command::None
        };
        let engaged =
            tel.link_ok && tel.offboard && tel.armed && tel.landed != LandedState::OnGround;
        if engaged && self.locked_frames >= p.acquire_locked_frames {
            // The frames locked so far: more than needed when the pilot engaged
            // after the lock (the daemon), exactly as many when already engaged.
            let reason = format!(
                "pad locked for {} frames in a row ({} needed)",
                self.locked_frames, p.acquire_locked_frames
            );
            return (command, Some((Phase::Acquire, reason)));
        }
        if !engaged {
            self.engaged_since_ns = None;
            return (command, None);
        }
        // Engaged with no lock (a small pad from high up, seen in one frame of ten):
        // search rather than hover for ever.
        let since = *self.engaged_since_ns.get_or_insert(t);
        let waited_s = t.saturating_sub(since) as f64 * 1e-9;
        if waited_s >= fs.acquire_timeout_s {
            return self.start_search(
                t,
                tel,
                format!("pad not locked {waited_s:.1} s after engaging"),
            );
        }
        (command, None)
    }

    /// Acquire, Align and Descend: servo on the pad, hold on a lost view, follow a coasting
    /// one, and let the phase decide on a measured one.
    fn servoing_step(
        &mut self,
        t: u64,
        tel: &Telemetry,
        track: &TrackState,
        view: Option<View>,
        diagnostics: &mut Diagnostics,
    ) -> Step {
        let fs = self.config.failsafe;
        let height = self.height_estimate_m;
        let Some(view) = view else {
            return self.lost_while_servoing(t, tel, track, height);
        };
        let (lateral, yaw_rate, centre_err, heading_err) = self.servo(t, view, height);
        diagnostics.centre_error_px = Some(centre_err);
        diagnostics.heading_error_deg = Some(heading_err);
        if view.coasting {
            let near_ground = height.is_some_and(|h| h <= fs.blind_commit_height_m);
            if near_ground && self.phase == Phase::Descend && self.may_commit_blind(t, tel) {
                return self.commit_blind(height);
            }
            // Follow the prediction at the height held until a detection confirms it.
            let command = Command::Velocity(VelocityCommand {
                vx_mps: lateral[0],
                vy_mps: lateral[1],
                vz_mps: 0.0,
                yaw_rate_radps: yaw_rate,
            });
            return (command, None);
        }
        let servoed = Servoed {
            lateral_mps: lateral,
            yaw_rate_radps: yaw_rate,
            centre_error_px: centre_err[0].hypot(centre_err[1]),
            heading_error_deg: heading_err.abs(),
        };
        match self.phase {
            Phase::Acquire => self.acquire_step(servoed),
            Phase::Align => self.align_step(t, servoed),
            _ => self.descend_step(t, tel, view, servoed),
        }
    }

    /// Acquire: Align once the pad is centred within the alignment tolerances.
    fn acquire_step(&self, servoed: Servoed) -> Step {
        let p = self.config.phases;
        let (e, eh) = (servoed.centre_error_px, servoed.heading_error_deg);
        let next = servoed.aligned(&p).then(|| {
            (
                Phase::Align,
                format!("centred within {e:.1} px and {eh:.1}°"),
            )
        });
        (servoed.velocity(0.0), next)
    }

    /// Align: back to Acquire when the pad drifts off, Descend once aligned for the dwell.
    fn align_step(&mut self, t: u64, servoed: Servoed) -> Step {
        let p = self.config.phases;
        let (e, eh) = (servoed.centre_error_px, servoed.heading_error_deg);
        let since = *self.aligned_since_ns.get_or_insert(t);
        if servoed.misaligned(&p) {
            self.aligned_since_ns = None;
            let reason = format!("drifted off: {e:.1} px, {eh:.1}°");
            (servoed.velocity(0.0), Some((Phase::Acquire, reason)))
        } else if t.saturating_sub(since) as f64 * 1e-9 >= p.align_dwell_s {
            (
                servoed.velocity(0.0),
                Some((
                    Phase::Descend,
                    format!("aligned for {:.1} s", p.align_dwell_s),
                )),
            )
        } else {
            (servoed.velocity(0.0), None)
        }
    }

    /// Descend: Landed on the FCU's touchdown, the final-height decision once down there,
    /// back to Align when alignment is lost, and otherwise the descent speed.
    fn descend_step(&mut self, t: u64, tel: &Telemetry, view: View, servoed: Servoed) -> Step {
        let p = self.config.phases;
        let height = self.height_estimate_m;
        let (e, eh) = (servoed.centre_error_px, servoed.heading_error_deg);
        if tel.landed == LandedState::OnGround {
            return (
                Command::Land,
                Some((
                    Phase::Landed,
                    "touchdown reported by the FCU while descending".into(),
                )),
            );
        }
        if let Some(height_m) = height.filter(|h| *h <= p.final_height_m) {
            return self.at_final_height_step(t, tel, height_m, servoed);
        }
        self.final_wait_since_ns = None;
        if servoed.misaligned(&p) {
            let reason = format!("alignment lost while descending: {e:.1} px, {eh:.1}°");
            return (servoed.velocity(0.0), Some((Phase::Align, reason)));
        }
        let speed = self.descent_speed(view, e, eh, height);
        (servoed.velocity(self.unless_unconfirmed(speed)), None)
    }

    /// Descend at the final height: Final when centred over a steady pad, or after waiting
    /// there `final_align_timeout_s`; otherwise hold the height and correct.
    fn at_final_height_step(
        &mut self,
        t: u64,
        tel: &Telemetry,
        height_m: f64,
        servoed: Servoed,
    ) -> Step {
        let p = self.config.phases;
        let (e, eh) = (servoed.centre_error_px, servoed.heading_error_deg);
        let lateral = servoed.lateral_mps;
        // A deck that is braking or speeding up is not where the velocity
        // estimate (which lags it) puts it a second from now: wait at the
        // final height until its motion is steady.
        let steady = self.motion.acceleration_mps2(t) <= p.final_max_pad_accel_mps2;
        // Nor while a gust carries the vehicle across the pad: centred
        // now, it would be past it by the touchdown.
        let settled = self
            .speed_over_pad_mps(t, tel)
            .is_none_or(|v| v <= p.final_max_speed_over_pad_mps);
        if e <= p.final_max_centre_error_px
            && eh <= p.final_max_heading_error_deg
            && steady
            && settled
        {
            let reason =
                format!("below the final height ({height_m:.2} m) within {e:.1} px and {eh:.1}°");
            return (
                self.final_command(Some(lateral)),
                Some((Phase::Final, reason)),
            );
        }
        // Too low to descend further off centre: hold height, correct, but
        // not forever (a moving pad or steady wind can keep it off centre).
        let since = *self.final_wait_since_ns.get_or_insert(t);
        let waited_s = t.saturating_sub(since) as f64 * 1e-9;
        if waited_s >= p.final_align_timeout_s {
            let reason = format!(
                "not centred within {:.0} px and {:.0}° after {waited_s:.1} s at the final height ({e:.1} px, {eh:.1}°): landing here",
                p.final_max_centre_error_px, p.final_max_heading_error_deg
            );
            return (
                self.final_command(Some(lateral)),
                Some((Phase::Final, reason)),
            );
        }
        (servoed.velocity(0.0), None)
    }

    /// Final: Landed on contact; otherwise the final command, servoed on a measured view or
    /// held blind over the pad, searching again when carried too far off it.
    fn final_step(
        &mut self,
        t: u64,
        tel: &Telemetry,
        view: Option<View>,
        diagnostics: &mut Diagnostics,
    ) -> Step {
        let p = self.config.phases;
        let fs = self.config.failsafe;
        let height = self.height_estimate_m;
        let contact = tel.landed == LandedState::OnGround
            || tel.height_m.is_some_and(|h| h <= p.contact_height_m);
        if contact {
            return (
                Command::Land,
                Some((Phase::Landed, "touchdown reported by the FCU".into())),
            );
        }
        let lateral = match view.filter(|v| !v.coasting) {
            Some(v) => {
                let (lateral, _, c, h) = self.servo(t, v, height);
                diagnostics.centre_error_px = Some(c);
                diagnostics.heading_error_deg = Some(h);
                Some(lateral)
            }
            // Blind: hold over where the pad was last seen, by the FCU's own position
            // (a gust must not carry the vehicle off the pad unnoticed).
            None => match self.blind_hold(t, tel) {
                // Just above the ground climbing out is worse than touching down (and
                // on a moving deck the vehicle already rides it).
                Some((_, drift_m))
                    if drift_m > fs.final_drift_abort_m
                        && height.is_some_and(|h| h > fs.final_drift_min_height_m) =>
                {
                    return self.start_search(
                        t,
                        tel,
                        format!("drifted {drift_m:.2} m from the pad in the blind final"),
                    );
                }
                Some((lateral, _)) => Some(lateral),
                None => None,
            },
        };
        (self.final_command(lateral), None)
    }

    /// Hold: Acquire when the pad is back, commit blind near the ground after a descent,
    /// Search when the track is lost or the hold times out; otherwise hold.
    fn hold_step(
        &mut self,
        t: u64,
        tel: &Telemetry,
        track: &TrackState,
        view: Option<View>,
        frames_stale: bool,
    ) -> Step {
        let fs = self.config.failsafe;
        let in_phase_s = self.in_phase_s(t);
        let height = self.height_estimate_m;
        // Without fresh frames the track says nothing new: hold until they come back
        // (or the frame guard aborts), rather than resuming or searching on stale data.
        if frames_stale {
            return (Command::STOP, None);
        }
        if view.is_some_and(|v| !v.coasting) {
            self.reset_pids();
            return (
                self.follow_command(t, tel, 0.0),
                Some((Phase::Acquire, "pad back in view".into())),
            );
        }
        let near_ground = height.is_some_and(|h| h <= fs.blind_commit_height_m);
        if near_ground && self.held_from == Some(Phase::Descend) && self.may_commit_blind(t, tel) {
            return self.commit_blind(height);
        }
        let lost = matches!(track.status, TrackStatus::Lost | TrackStatus::Uninitialised);
        if lost || in_phase_s >= fs.hold_time_s {
            let why = if lost { "track lost" } else { "pad not back" };
            return self.start_search(t, tel, format!("{why} after {in_phase_s:.1} s of hold"));
        }
        (self.follow_command(t, tel, 0.0), None)
    }

    /// Search: Acquire once the pad is locked again, Aborted when the search times out;
    /// otherwise fly the search.
    fn search_step(&mut self, t: u64, tel: &Telemetry, view: Option<View>) -> Step {
        let p = self.config.phases;
        let fs = self.config.failsafe;
        let in_phase_s = self.in_phase_s(t);
        if view.is_some_and(|v| !v.coasting) && self.locked_frames >= p.acquire_locked_frames {
            self.reset_pids();
            return (
                Command::STOP,
                Some((
                    Phase::Acquire,
                    format!("pad found again after {in_phase_s:.1} s"),
                )),
            );
        }
        if in_phase_s >= fs.search_timeout_s {
            let reason = format!("pad not found in {:.0} s of search", fs.search_timeout_s);
            return (self.abort_command(), Some((Phase::Aborted, reason)));
        }
        (self.search_command(t, tel, self.height_estimate_m), None)
    }

    /// The pad went out of view during Acquire, Align or Descend.
    fn lost_while_servoing(
        &mut self,
        t: u64,
        tel: &Telemetry,
        track: &TrackState,
        height: Option<f64>,
    ) -> Step {
        let near_ground = height.is_some_and(|h| h <= self.config.failsafe.blind_commit_height_m);
        if near_ground && self.phase == Phase::Descend {
            if self.may_commit_blind(t, tel) {
                return self.commit_blind(height);
            }
            self.held_from = Some(self.phase);
            let off_m = self.blind_hold(t, tel).map_or(f64::NAN, |(_, d)| d);
            let reason = format!(
                "pad lost at {:.2} m while {off_m:.2} m from where it should be: holding, not landing blind off it",
                height.unwrap_or(f64::NAN)
            );
            return (
                self.follow_command(t, tel, 0.0),
                Some((Phase::Hold, reason)),
            );
        }
        self.held_from = Some(self.phase);
        let reason = match track.status {
            TrackStatus::Coasting => "track coasting: holding position".to_string(),
            TrackStatus::Lost | TrackStatus::Uninitialised => {
                "track lost: holding position".to_string()
            }
            // A Locked status with unusable numbers.
            TrackStatus::Locked => {
                "track estimate not usable (non-finite): holding position".to_string()
            }
        };
        (Command::STOP, Some((Phase::Hold, reason)))
    }

    /// Landing blind is only safe over the pad: within `blind_commit_max_offset_m` of where
    /// it should be now, and while the pad moves steadily (a pad that braked or turned as it
    /// left the view is not under the vehicle). Without the FCU's position there is no offset
    /// to check.
    fn may_commit_blind(&self, t: u64, tel: &Telemetry) -> bool {
        // Where it should be is only known while its motion is steady (see the final height).
        let p = &self.config.phases;
        let steady = self.motion.acceleration_mps2(t) <= p.final_max_pad_accel_mps2;
        // A vehicle a gust carries across the pad would land past it.
        let settled = self
            .speed_over_pad_mps(t, tel)
            .is_none_or(|v| v <= p.final_max_speed_over_pad_mps);
        steady
            && settled
            && self
                .blind_hold(t, tel)
                .is_none_or(|(_, off_m)| off_m <= self.config.failsafe.blind_commit_max_offset_m)
    }

    /// Too close to see the pad: finishing the landing beats climbing blind.
    fn commit_blind(&mut self, height: Option<f64>) -> Step {
        let reason = format!(
            "pad out of view at {:.2} m, below the blind-commit height: finishing the landing",
            height.unwrap_or(f64::NAN)
        );
        (self.final_command(None), Some((Phase::Final, reason)))
    }

    fn start_search(&mut self, t: u64, tel: &Telemetry, why: String) -> Step {
        let fs = self.config.failsafe;
        if self.searches >= fs.max_search_retries {
            let reason = format!("{why}; out of searches ({} used)", self.searches);
            return (self.abort_command(), Some((Phase::Aborted, reason)));
        }
        self.searches += 1;
        let way = match self.height_estimate_m {
            Some(h) if h > fs.search_height_m + SEARCH_BAND_M => "descending",
            _ => "climbing",
        };
        let reason = format!(
            "{why}: {way} to {:.1} m to search ({}/{})",
            fs.search_height_m, self.searches, fs.max_search_retries
        );
        (
            self.search_command(t, tel, self.height_estimate_m),
            Some((Phase::Search, reason)),
        )
    }

    /// Search: climb to see more ground while flying to where the pad should be now (where it
    /// was last seen, carried on by its velocity while that estimate is fresh).
    fn search_command(&self, t: u64, tel: &Telemetry, height: Option<f64>) -> Command {
        let fs = self.config.failsafe;
        // To the search height from below (to see more ground) or from above (a pad too
        // small to detect from there), within a dead band.
        let vz = match height {
            Some(h) if h < fs.search_height_m - SEARCH_BAND_M => {
                -fs.search_climb_mps.min(self.config.max_climb_mps)
            }
            Some(h) if h > fs.search_height_m + SEARCH_BAND_M => fs.search_climb_mps,
            _ => 0.0,
        };
        self.follow_command(t, tel, vz)
    }

    /// Without a view of the pad: toward where it should be (see [`Controller::blind_hold`]),
    /// or on with its last velocity when the FCU gives no position, at the vertical speed
    /// `vz_mps`. Over a static pad that is a position hold where the pad was last seen.
    fn follow_command(&self, t: u64, tel: &Telemetry, vz_mps: f64) -> Command {
        let [vx, vy] = self
            .blind_hold(t, tel)
            .map_or(self.feedforward_mps, |(lateral, _)| lateral);
        Command::Velocity(VelocityCommand {
            vx_mps: vx,
            vy_mps: vy,
            vz_mps,
            yaw_rate_radps: 0.0,
        })
    }

    /// The blind final's lateral command (body forward, right, m/s) towards where the pad was
    /// last seen (moved on by its estimated velocity), and how far off it the vehicle is, m.
    /// None without the FCU's position or a sighting.
    fn blind_hold(&self, t: u64, tel: &Telemetry) -> Option<([f64; 2], f64)> {
        let ((anchor, seen_ns), p) = (self.pad_anchor?, tel.position_ned_m?);
        let since_s = t.saturating_sub(seen_ns) as f64 * 1e-9;
        let v_pad = self.motion.feedforward_ned(t);
        let error_ned = [
            anchor[0] + v_pad[0] * since_s - p[0],
            anchor[1] + v_pad[1] * since_s - p[1],
        ];
        let drift_m = error_ned[0].hypot(error_ned[1]);
        let (s, c) = tel.yaw_rad.sin_cos();
        let k = self.config.phases.final_hold_gain_per_s;
        let [ff_x, ff_y] = self.feedforward_mps;
        // (The step's clamp keeps it within the lateral limit.)
        let body = [
            ff_x + k * (c * error_ned[0] + s * error_ned[1]),
            ff_y + k * (-s * error_ned[0] + c * error_ned[1]),
        ];
        Some((body, drift_m))
    }

    fn final_command(&self, lateral: Option<[f64; 2]>) -> Command {
        match self.config.phases.final_action {
            FinalAction::Land => Command::Land,
            FinalAction::Descend => {
                // Blind, the last estimate of the pad's motion still holds for a moment.
                let [vx, vy] = lateral.unwrap_or(self.feedforward_mps);
                Command::Velocity(VelocityCommand {
                    vx_mps: vx,
                    vy_mps: vy,
                    vz_mps: self.unless_unconfirmed(self.config.phases.final_descent_mps),
                    yaw_rate_radps: 0.0,
                })
            }
        }
    }

    /// A descent speed (down positive), limited while nothing confirms the height.
    fn unless_unconfirmed(&self, descent_mps: f64) -> f64 {
        if self.height_confirmed {
            descent_mps
        } else {
            descent_mps.min(self.config.height_check.unconfirmed_descent_mps)
        }
    }

    fn abort_command(&self) -> Command {
        match self.config.failsafe.abort_action {
            AbortAction::Land => Command::Land,
            AbortAction::Hold => Command::Hold,
            AbortAction::ReturnToLaunch => Command::ReturnToLaunch,
        }
    }

    /// The command a phase starts with when a guard moved the machine into it.
    fn entry_command(&self, phase: Phase) -> Command {
        match phase {
            Phase::Hold => Command::STOP,
            Phase::Aborted => self.abort_command(),
            _ => Command::None,
        }
    }

    fn enter(&mut self, to: Phase, t: u64, reason: String) -> PhaseEvent {
        let from = self.phase;
        self.phase = to;
        self.phase_since_ns = t;
        if to == Phase::Align {
            self.aligned_since_ns = Some(t);
        }
        // Each new descent waits at the final height on its own clock (a hold that resumes
        // the same descent keeps it).
        if to == Phase::Descend && from != Phase::Hold {
            self.final_wait_since_ns = None;
        }
        if to == Phase::Hold {
            if matches!(from, Phase::Acquire | Phase::Align | Phase::Descend) {
                self.held_from = Some(from);
            }
        } else if from != Phase::Hold {
            self.held_from = None;
        }
        PhaseEvent {
            t_ns: t,
            from,
            to,
            reason,
        }
    }

    fn reset_pids(&mut self) {
        self.pid_x.reset();
        self.pid_y.reset();
        self.pid_yaw.reset();
        // The pad's velocity estimate survives a gap (it goes stale after `hold_s` by itself):
        // re-acquiring a moving pad must not start following it from zero.
    }

    /// An image point levelled for attitude if configured (None when not finite).
    fn levelled(&self, p: msgs::PointPx, tel: &Telemetry) -> Option<msgs::PointPx> {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return None;
        }
        if self.config.attitude_compensation {
            level_image_point(&self.camera, p, tel.roll_rad, tel.pitch_rad)
        } else {
            Some(p)
        }
    }

    /// The tracked pad, levelled for attitude if configured; None unless Locked and finite.
    fn view(&self, track: &TrackState, tel: &Telemetry) -> Option<View> {
        let coast_s = track.since_detection_ns as f64 * 1e-9;
        let usable = match track.status {
            TrackStatus::Locked => true,
            TrackStatus::Coasting => coast_s <= self.config.failsafe.coast_servo_s,
            TrackStatus::Lost | TrackStatus::Uninitialised => false,
        };
        if !usable {
            return None;
        }
        let tr = finite_track(track)?;
        let centre = if self.config.attitude_compensation {
            level_image_point(&self.camera, tr.centre_px, tel.roll_rad, tel.pitch_rad)?
        } else {
            tr.centre_px
        };
        Some(View {
            centre_px: centre,
            width_px: tr.width_px,
            height_px: tr.height_px,
            theta_deg: tr.theta_deg,
            coasting: track.status == TrackStatus::Coasting,
        })
    }

    /// Image errors → body velocities. Returns (vx, vy), yaw rate, centre error (px, image
    /// axes) and heading error (deg).
    fn servo(&mut self, t: u64, view: View, height: Option<f64>) -> ([f64; 2], f64, [f64; 2], f64) {
        let setpoint = centre_setpoint_px(&self.camera, height);
        // Each PID drives its image coordinate to the setpoint: u = k·(setpoint − measured).
        let ux = self.pid_x.update(t, setpoint[0], view.centre_px[0]);
        let uy = self.pid_y.update(t, setpoint[1], view.centre_px[1]);
        let uyaw = self.pid_yaw.update(t, 0.0, view.theta_deg);
        // Move towards the pad: along +image x when it sits right of the setpoint (ux < 0),
        // on top of the pad's own velocity in the FCU's frame.
        let schedule_m = self.config.gain_schedule_height_m;
        let gain = match height {
            Some(h) if schedule_m > 0.0 && h > schedule_m => h / schedule_m,
            _ => 1.0,
        };
        // Still within each PID's output limit.
        let (lx, ly) = (
            self.config.pid_x.output_limit,
            self.config.pid_y.output_limit,
        );
        let toward_pad_img = [(-ux * gain).clamp(-lx, lx), (-uy * gain).clamp(-ly, ly)];
        let servo = image_to_body(&self.camera, toward_pad_img);
        let lateral = [
            servo[0] + self.feedforward_mps[0],
            servo[1] + self.feedforward_mps[1],
        ];
        // A pad turned clockwise in the image (θ > 0) needs a clockwise yaw (positive rate).
        let yaw_rate = -uyaw + self.motion.yaw_rate_feedforward_radps(t);
        let err = [
            view.centre_px[0] - setpoint[0],
            view.centre_px[1] - setpoint[1],
        ];
        (lateral, yaw_rate, err, view.theta_deg)
    }

    /// Descent speed (down positive) while in Descend.
    fn descent_speed(&self, view: View, e_px: f64, e_deg: f64, height: Option<f64>) -> f64 {
        let d = self.config.descent;
        match d.mode {
            DescentMode::Paper => {
                // One step of `paper_step_m` per frame while the pad looks square.
                if (view.width_px - view.height_px).abs() < d.paper_square_tol_px {
                    d.paper_step_m * self.camera.rate_hz
                } else {
                    0.0
                }
            }
            DescentMode::Smooth => {
                let p = self.config.phases;
                // 1 far above the final height, 0 at it.
                let k = match height {
                    Some(h) if d.slow_band_m > 0.0 => {
                        ((h - p.final_height_m) / d.slow_band_m).clamp(0.0, 1.0)
                    }
                    Some(_) => 1.0,
                    None => 0.0,
                };
                // Errors that stop the descent: loose high up, tightening towards twice the
                // final tolerances at the final height, so the vehicle arrives aligned instead of
                // arriving fast and committing blind.
                let lerp = |low: f64, high: f64| low + (high - low) * k;
                let zero_centre = lerp(
                    2.0 * p.final_max_centre_error_px,
                    d.zero_speed_centre_error_px,
                );
                let zero_heading = lerp(
                    2.0 * p.final_max_heading_error_deg,
                    d.zero_speed_heading_error_deg,
                );
                let f_err = (1.0 - (e_px / zero_centre).max(e_deg / zero_heading)).clamp(0.0, 1.0);
                let f_height = d.min_speed_fraction + (1.0 - d.min_speed_fraction) * k;
                d.max_speed_mps * f_err * f_height
            }
        }
    }

    /// Every command leaves here finite and within limits.
    fn clamp(&self, command: Command) -> Command {
        let Command::Velocity(v) = command else {
            return command;
        };
        let l = self.limits();
        let lim = |v: f64, lo: f64, hi: f64| if v.is_finite() { v.clamp(lo, hi) } else { 0.0 };
        Command::Velocity(VelocityCommand {
            vx_mps: lim(v.vx_mps, -l.lateral_mps, l.lateral_mps),
            vy_mps: lim(v.vy_mps, -l.lateral_mps, l.lateral_mps),
            vz_mps: lim(v.vz_mps, -l.climb_mps, l.descent_mps),
            yaw_rate_radps: lim(v.yaw_rate_radps, -l.yaw_rate_radps, l.yaw_rate_radps),
        })
    }

    /// The largest |vx|, |vy|, climb, descent and |yaw rate| this controller can command.
    pub fn limits(&self) -> CommandLimits {
        let c = &self.config;
        // The servo's correction on top of the pad's own motion: a pad moving at the
        // feed-forward's limit still leaves the servo its full authority.
        let feedforward_mps = if c.feedforward.enabled {
            c.feedforward.max_mps
        } else {
            0.0
        };
        let lateral = c.pid_x.output_limit.max(c.pid_y.output_limit) + feedforward_mps;
        CommandLimits {
            lateral_mps: lateral,
            climb_mps: c.max_climb_mps,
            descent_mps: c
                .descent
                .max_speed_mps
                .max(c.phases.final_descent_mps)
                .max(c.descent.paper_step_m * self.camera.rate_hz),
            yaw_rate_radps: c.pid_yaw.output_limit,
        }
    }
}

/// Bounds on what the controller commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandLimits {
    pub lateral_mps: f64,
    pub climb_mps: f64,
    pub descent_mps: f64,
    pub yaw_rate_radps: f64,
}

/// The track's numbers, if they are all finite and the size is positive.
fn finite_track(track: &TrackState) -> Option<&TrackState> {
    let ok = track.centre_px.iter().all(|v| v.is_finite())
        && track.width_px.is_finite()
        && track.height_px.is_finite()
        && track.theta_deg.is_finite()
        && track.width_px > 0.0
        && track.height_px > 0.0;
    ok.then_some(track)
}

/// Telemetry with unusable numbers replaced by what is safe: a non-finite or negative height
/// is no height; a non-finite attitude is level (and compensation does nothing).
fn sanitised(tel: &Telemetry) -> Telemetry {
    let angle = |a: f64| {
        if a.is_finite() && a.abs() < 1.5 {
            a
        } else {
            0.0
        }
    };
    Telemetry {
        height_m: tel.height_m.filter(|h| h.is_finite() && *h >= 0.0),
        position_ned_m: tel
            .position_ned_m
            .filter(|p| p.iter().all(|v| v.is_finite())),
        roll_rad: angle(tel.roll_rad),
        pitch_rad: angle(tel.pitch_rad),
        yaw_rad: angle(tel.yaw_rad),
        ..*tel
    }
}
