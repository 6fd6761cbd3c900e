//! PX4's multicopter control cascade, re-implemented from PX4's `PositionControl`,
//! `ControlMath`, `AttitudeControl`, `RateControl` and `MulticopterLandDetector`.
//!
//! The estimator is not emulated: the controllers see the true state.

use crate::config::Px4Params;
use crate::math::{Quat, V3, cross, dot, norm, normalize_or, scale, sub};

/// What the controllers read each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Estimate {
    pub pos: V3,
    pub vel: V3,
    pub q: Quat,
    /// Body rates (FRD), rad/s.
    pub rates: V3,
}

/// A setpoint as PX4's `trajectory_setpoint`: `None` is PX4's NaN. Each axis needs at least
/// one of position, velocity and acceleration (the caller checks: [`crate::offboard`]); a
/// velocity with a position is the feed-forward, an acceleration with either the feed-forward
/// of the velocity loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TrajectorySetpoint {
    pub pos: [Option<f64>; 3],
    pub vel: [Option<f64>; 3],
    pub acc: [Option<f64>; 3],
    pub yaw: f64,
    pub yawspeed: f64,
}

impl TrajectorySetpoint {
    /// Velocity control on every axis, no position, no acceleration.
    pub fn velocity(vel: V3, yaw: f64, yawspeed: f64) -> Self {
        Self {
            pos: [None; 3],
            vel: vel.map(Some),
            acc: [None; 3],
            yaw,
            yawspeed,
        }
    }
}

/// The limits `MulticopterPositionControl` sets for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ControlLimits {
    /// Climb-rate limit, m/s (the takeoff ramp lowers it, even below zero).
    pub speed_up_mps: f64,
    /// Horizontal speed limit, m/s.
    pub speed_xy_mps: f64,
    /// Tilt limit, rad.
    pub tilt_max_rad: f64,
    /// Least collective thrust (MPC_THR_MIN in flight, 0 while taking off).
    pub thr_min: f64,
}

/// Output of the position controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AttitudeSetpoint {
    pub q: Quat,
    /// Collective thrust, fraction of the maximum.
    pub thrust: f64,
    /// The velocity setpoint after limits, NED m/s (the land detector reads its z).
    pub vel_sp: V3,
}

/// PX4's `PositionControl`: position P → velocity PID → acceleration → thrust vector.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PositionControl {
    /// Velocity integrator, an acceleration (m/s²), NED.
    vel_int: V3,
    /// Low-passed velocity derivative (the D term's input), NED m/s².
    vel_dot: V3,
    prev_vel: Option<V3>,
}

impl PositionControl {
    pub fn new() -> Self {
        Self {
            vel_int: [0.0; 3],
            vel_dot: [0.0; 3],
            prev_vel: None,
        }
    }

    pub fn reset_integral(&mut self) {
        self.vel_int = [0.0; 3];
    }

    /// Updates the velocity derivative estimate (every step, flying or not).
    pub fn update_velocity_derivative(&mut self, p: &Px4Params, vel: V3, dt: f64) {
        if let Some(prev) = self.prev_vel {
            let raw = scale(sub(vel, prev), 1.0 / dt);
            let a = low_pass_alpha(p.mpc_veld_lp_hz, dt);
            for (f, r) in self.vel_dot.iter_mut().zip(raw) {
                *f += a * (r - *f);
            }
        }
        self.prev_vel = Some(vel);
    }

    /// One controller step.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        p: &Px4Params,
        hover: f64,
        g: f64,
        est: &Estimate,
        sp: &TrajectorySetpoint,
        lim: &ControlLimits,
        dt: f64,
    ) -> AttitudeSetpoint {
        let thr_min = lim.thr_min;
        // Position P, added to the velocity feed-forward (PX4's addIfNotNan: an axis with
        // neither has no velocity setpoint).
        let kp = [p.mpc_xy_p, p.mpc_xy_p, p.mpc_z_p];
        let mut vsp_pos = [0.0; 3];
        let mut vel_sp: [Option<f64>; 3] = sp.vel;
        for i in 0..3 {
            if let Some(ps) = sp.pos[i] {
                vsp_pos[i] = (ps - est.pos[i]) * kp[i];
                vel_sp[i] = Some(vel_sp[i].unwrap_or(0.0) + vsp_pos[i]);
            }
        }
        if let (Some(vx), Some(vy)) = (vel_sp[0], vel_sp[1]) {
            // constrainXY keeps the position part first, the feed-forward after.
            let xy = constrain_xy(
                [vsp_pos[0], vsp_pos[1]],
                [vx - vsp_pos[0], vy - vsp_pos[1]],
                lim.speed_xy_mps,
            );
            vel_sp[0] = Some(xy[0]);
            vel_sp[1] = Some(xy[1]);
        }
        if let Some(vz) = vel_sp[2] {
            // PX4's math::constrain: the lower bound wins when the bounds cross (early in the
            // takeoff ramp −speed_up is a descent faster than MPC_Z_VEL_MAX_DN).
            vel_sp[2] = Some(constrain(vz, -lim.speed_up_mps, p.mpc_z_vel_max_dn_mps));
        }

        // Velocity PID, D on the measured acceleration; gains are accelerations (PX4 ≥ 1.12);
        // the acceleration setpoint is the feed-forward plus the PID where both exist.
        let gp = [p.mpc_xy_vel_p_acc, p.mpc_xy_vel_p_acc, p.mpc_z_vel_p_acc];
        let gi = [p.mpc_xy_vel_i_acc, p.mpc_xy_vel_i_acc, p.mpc_z_vel_i_acc];
        let gd = [p.mpc_xy_vel_d_acc, p.mpc_xy_vel_d_acc, p.mpc_z_vel_d_acc];
        let mut e = [0.0; 3];
        let mut acc_sp = [0.0; 3];
        for i in 0..3 {
            let pid = vel_sp[i].map(|v| {
                e[i] = v - est.vel[i];
                e[i] * gp[i] + self.vel_int[i] - self.vel_dot[i] * gd[i]
            });
            acc_sp[i] = match (sp.acc[i], pid) {
                (Some(a), Some(b)) => a + b,
                (Some(a), None) => a,
                (None, Some(b)) => b,
                (None, None) => 0.0,
            };
        }
        let vel_sp = vel_sp.map(|v| v.unwrap_or(f64::NAN));

        // Acceleration → thrust (PositionControl::_accelerationControl).
        let mut body_z = normalize_or([-acc_sp[0], -acc_sp[1], g], [0.0, 0.0, 1.0]);
        limit_tilt(&mut body_z, [0.0, 0.0, 1.0], lim.tilt_max_rad);
        let mut collective = acc_sp[2] * (hover / g) - hover;
        collective /= body_z[2];
        collective = collective.min(-thr_min);
        let mut thr_sp = scale(body_z, collective);

        // Vertical anti-windup: stop integrating against a thrust limit.
        let thr_max = p.mpc_thr_max;
        if (thr_sp[2] >= -thr_min && e[2] >= 0.0) || (thr_sp[2] <= -thr_max && e[2] <= 0.0) {
            e[2] = 0.0;
        }
        // Prioritise vertical thrust, keeping a horizontal margin.
        let thr_xy = [thr_sp[0], thr_sp[1]];
        let thr_xy_norm = (thr_xy[0] * thr_xy[0] + thr_xy[1] * thr_xy[1]).sqrt();
        let thr_max_sq = thr_max * thr_max;
        let allocated_h = thr_xy_norm.min(p.mpc_thr_xy_marg);
        let thr_z_max_sq = thr_max_sq - allocated_h * allocated_h;
        thr_sp[2] = thr_sp[2].max(-thr_z_max_sq.max(0.0).sqrt());
        let thr_max_xy_sq = thr_max_sq - thr_sp[2] * thr_sp[2];
        let thr_max_xy = if thr_max_xy_sq > 0.0 {
            thr_max_xy_sq.sqrt()
        } else {
            0.0
        };
        if thr_xy_norm > thr_max_xy && thr_xy_norm > 0.0 {
            thr_sp[0] = thr_xy[0] / thr_xy_norm * thr_max_xy;
            thr_sp[1] = thr_xy[1] / thr_xy_norm * thr_max_xy;
        }
        // Horizontal tracking anti-windup.
        let produced = [thr_sp[0] * (g / hover), thr_sp[1] * (g / hover)];
        let arw_gain = 2.0 / p.mpc_xy_vel_p_acc;
        let acc_xy_sq = acc_sp[0] * acc_sp[0] + acc_sp[1] * acc_sp[1];
        let produced_sq = produced[0] * produced[0] + produced[1] * produced[1];
        let acc_lim = if acc_xy_sq > produced_sq {
            produced
        } else {
            [acc_sp[0], acc_sp[1]]
        };
        e[0] -= arw_gain * (acc_sp[0] - acc_lim[0]);
        e[1] -= arw_gain * (acc_sp[1] - acc_lim[1]);
        for i in 0..3 {
            let next = self.vel_int[i] + e[i] * gi[i] * dt;
            if next.is_finite() {
                self.vel_int[i] = next;
            }
        }
        self.vel_int[2] = self.vel_int[2].clamp(-g, g);

        let (q, thrust) = thrust_to_attitude(thr_sp, sp.yaw);
        AttitudeSetpoint { q, thrust, vel_sp }
    }
}

/// PX4's `math::constrain`: never panics, `lo` wins over `hi`.
fn constrain(v: f64, lo: f64, hi: f64) -> f64 {
    if v < lo {
        lo
    } else if v > hi {
        hi
    } else {
        v
    }
}

fn low_pass_alpha(cutoff_hz: f64, dt: f64) -> f64 {
    let rc = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
    dt / (dt + rc)
}

/// PX4's `ControlMath::constrainXY`: `v0 + v1` limited to `max`, keeping `v0` (the position
/// part) first.
fn constrain_xy(v0: [f64; 2], v1: [f64; 2], max: f64) -> [f64; 2] {
    let n2 = |v: [f64; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
    let sum = [v0[0] + v1[0], v0[1] + v1[1]];
    if n2(sum) <= max {
        return sum;
    }
    let l0 = n2(v0);
    if l0 >= max {
        return [v0[0] / l0 * max, v0[1] / l0 * max];
    }
    let diff = [v1[0] - v0[0], v1[1] - v0[1]];
    if n2(diff) < 0.001 {
        return [v0[0] / l0 * max, v0[1] / l0 * max];
    }
    if l0 < 0.001 {
        let l1 = n2(v1);
        return [v1[0] / l1 * max, v1[1] / l1 * max];
    }
    let l1 = n2(v1);
    let u1 = [v1[0] / l1, v1[1] / l1];
    let m = u1[0] * v0[0] + u1[1] * v0[1];
    let c = l0 * l0 - max * max;
    let s = -m + (m * m - c).max(0.0).sqrt();
    [v0[0] + u1[0] * s, v0[1] + u1[1] * s]
}

/// PX4's `ControlMath::limitTilt`.
fn limit_tilt(body_unit: &mut V3, world_unit: V3, max_angle: f64) {
    let d = dot(*body_unit, world_unit).clamp(-1.0, 1.0);
    let angle = d.acos().min(max_angle);
    let mut rejection = sub(*body_unit, scale(world_unit, d));
    if dot(rejection, rejection) < f64::from(f32::EPSILON) {
        rejection[0] = 1.0;
    }
    let r = normalize_or(rejection, [1.0, 0.0, 0.0]);
    for i in 0..3 {
        body_unit[i] = angle.cos() * world_unit[i] + angle.sin() * r[i];
    }
}

/// PX4's `ControlMath::thrustToAttitude` / `bodyzToAttitude`: the attitude whose body z is
/// opposite the thrust vector with the requested yaw, and the collective thrust.
pub(crate) fn thrust_to_attitude(thr_sp: V3, yaw_sp: f64) -> (Quat, f64) {
    let mut body_z = scale(thr_sp, -1.0);
    if dot(body_z, body_z) < f64::from(f32::EPSILON) {
        body_z = [0.0, 0.0, 1.0];
    }
    let body_z = normalize_or(body_z, [0.0, 0.0, 1.0]);
    let y_c = [-yaw_sp.sin(), yaw_sp.cos(), 0.0];
    let mut body_x = cross(y_c, body_z);
    if body_z[2] < 0.0 {
        body_x = scale(body_x, -1.0);
    }
    if body_z[2].abs() < 1e-6 {
        body_x = [0.0, 0.0, 1.0];
    }
    let body_x = normalize_or(body_x, [1.0, 0.0, 0.0]);
    let body_y = cross(body_z, body_x);
    let m = [
        [body_x[0], body_y[0], body_z[0]],
        [body_x[1], body_y[1], body_z[1]],
        [body_x[2], body_y[2], body_z[2]],
    ];
    (Quat::from_matrix(m), norm(thr_sp))
}

/// PX4's `AttitudeControl::update`: quaternion attitude P with reduced yaw priority and the
/// yaw-rate feed-forward; returns the body rate setpoint.
pub(crate) fn attitude_control(p: &Px4Params, q: Quat, q_sp: Quat, yawspeed_ff: f64) -> V3 {
    let yaw_w = p.mc_yaw_weight.clamp(0.0, 1.0);
    // PX4 divides the yaw gain by the weight so that the small-error yaw gain stays MC_YAW_P.
    let gain = [
        p.mc_roll_p,
        p.mc_pitch_p,
        if yaw_w > 1e-4 {
            p.mc_yaw_p / yaw_w
        } else {
            p.mc_yaw_p
        },
    ];
    let e_z = q.dcm_z();
    let e_z_d = q_sp.dcm_z();
    let mut qd_red = Quat::from_two_vectors(e_z, e_z_d);
    if qd_red.x.abs() > 1.0 - 1e-5 || qd_red.y.abs() > 1.0 - 1e-5 {
        // Thrust axis exactly reversed: use the full attitude.
        qd_red = q_sp;
    } else {
        qd_red = qd_red.mul(q);
    }
    let mut q_mix = qd_red.conj().mul(q_sp).canonical();
    q_mix.w = q_mix.w.clamp(-1.0, 1.0);
    q_mix.z = q_mix.z.clamp(-1.0, 1.0);
    let yaw_part = Quat {
        w: (yaw_w * q_mix.w.acos()).cos(),
        x: 0.0,
        y: 0.0,
        z: (yaw_w * q_mix.z.asin()).sin(),
    };
    let qd = qd_red.mul(yaw_part);
    let qe = q.conj().mul(qd).canonical();
    let eq = [2.0 * qe.x, 2.0 * qe.y, 2.0 * qe.z];
    let mut rate_sp = [eq[0] * gain[0], eq[1] * gain[1], eq[2] * gain[2]];
    if yawspeed_ff.is_finite() {
        // The yaw rate is about the world z axis: express that axis in the body frame.
        let z_body = q.inv_rotate([0.0, 0.0, 1.0]);
        for i in 0..3 {
            rate_sp[i] += z_body[i] * yawspeed_ff;
        }
    }
    let lim = [
        p.mc_rollrate_max_degps.to_radians(),
        p.mc_pitchrate_max_degps.to_radians(),
        p.mc_yawrate_max_degps.to_radians(),
    ];
    for i in 0..3 {
        rate_sp[i] = rate_sp[i].clamp(-lim[i], lim[i]);
    }
    rate_sp
}

/// PX4's `RateControl`: rate PID (D on the filtered angular acceleration) with the
/// saturation-aware, error-scaled integrator.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RateControl {
    rate_int: V3,
    ang_accel: V3,
    prev_rates: Option<V3>,
    saturated_positive: [bool; 3],
    saturated_negative: [bool; 3],
}

impl RateControl {
    pub fn new() -> Self {
        Self {
            rate_int: [0.0; 3],
            ang_accel: [0.0; 3],
            prev_rates: None,
            saturated_positive: [false; 3],
            saturated_negative: [false; 3],
        }
    }

    pub fn reset_integral(&mut self) {
        self.rate_int = [0.0; 3];
    }

    /// The allocator's saturation of the last step (PX4's `control_allocator_status`).
    pub fn set_saturation(&mut self, positive: [bool; 3], negative: [bool; 3]) {
        self.saturated_positive = positive;
        self.saturated_negative = negative;
    }

    /// Updates the angular acceleration estimate (every step).
    pub fn update_angular_accel(&mut self, p: &Px4Params, rates: V3, dt: f64) {
        if let Some(prev) = self.prev_rates {
            let raw = scale(sub(rates, prev), 1.0 / dt);
            let a = low_pass_alpha(p.imu_dgyro_cutoff_hz, dt);
            for (f, r) in self.ang_accel.iter_mut().zip(raw) {
                *f += a * (r - *f);
            }
        }
        self.prev_rates = Some(rates);
    }

    /// Normalised torque command for `rate_sp`; the integrator is frozen while `landed`.
    pub fn update(&mut self, p: &Px4Params, rates: V3, rate_sp: V3, dt: f64, landed: bool) -> V3 {
        let kp = [p.mc_rollrate_p, p.mc_pitchrate_p, p.mc_yawrate_p];
        let ki = [p.mc_rollrate_i, p.mc_pitchrate_i, p.mc_yawrate_i];
        let kd = [p.mc_rollrate_d, p.mc_pitchrate_d, p.mc_yawrate_d];
        let mut e = sub(rate_sp, rates);
        let mut torque = [0.0; 3];
        for i in 0..3 {
            torque[i] = kp[i] * e[i] + self.rate_int[i] - kd[i] * self.ang_accel[i];
        }
        if !landed {
            for i in 0..3 {
                if self.saturated_positive[i] {
                    e[i] = e[i].min(0.0);
                }
                if self.saturated_negative[i] {
                    e[i] = e[i].max(0.0);
                }
                // PX4 shrinks the I gain for large errors (no bounce-back after flips).
                let f = e[i] / 400f64.to_radians();
                let i_factor = (1.0 - f * f).max(0.0);
                let next = self.rate_int[i] + i_factor * ki[i] * e[i] * dt;
                if next.is_finite() {
                    self.rate_int[i] = next.clamp(-p.mc_rate_int_lim[i], p.mc_rate_int_lim[i]);
                }
            }
        }
        torque
    }
}

/// PX4's `TakeoffState`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum TakeoffState {
    Disarmed,
    Spoolup,
    ReadyForTakeoff,
    Rampup,
    Flight,
}

/// PX4's `TakeoffHandling`: after arming, COM_SPOOLUP_TIME of spool-up; then, once the
/// setpoint asks to climb, the climb-rate limit ramps over MPC_TKO_RAMP_T from −g /
/// MPC_Z_VEL_P_ACC (a velocity setpoint that cancels the hover thrust: the thrust rises from
/// zero) to the requested climb rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TakeoffHandling {
    pub state: TakeoffState,
    progress: f64,
}

impl TakeoffHandling {
    pub fn new(flying: bool) -> Self {
        Self {
            state: if flying {
                TakeoffState::Flight
            } else {
                TakeoffState::Disarmed
            },
            progress: 0.0,
        }
    }

    pub fn update(&mut self, armed: bool, spooled_up: bool, landed: bool, want_takeoff: bool) {
        use TakeoffState::*;
        if !armed {
            self.state = Disarmed;
            return;
        }
        // PX4's switch falls through: several stages may pass in one update.
        if self.state == Disarmed {
            self.state = Spoolup;
        }
        if self.state == Spoolup && spooled_up {
            self.state = ReadyForTakeoff;
        }
        if self.state == ReadyForTakeoff && want_takeoff {
            self.state = Rampup;
            self.progress = 0.0;
        }
        if self.state == Rampup && self.progress >= 1.0 {
            self.state = Flight;
        }
        if self.state == Flight && landed {
            self.state = ReadyForTakeoff;
        }
    }

    /// The climb-rate limit for this step, m/s (negative early in the ramp).
    pub fn ramp(&mut self, p: &Px4Params, g: f64, dt: f64, desired_up_mps: f64) -> f64 {
        let init = -g / p.mpc_z_vel_p_acc.max(0.01);
        match self.state {
            TakeoffState::Disarmed | TakeoffState::Spoolup | TakeoffState::ReadyForTakeoff => init,
            TakeoffState::Rampup => {
                let t = p.mpc_tko_ramp_t_s;
                self.progress = if t > dt {
                    (self.progress + dt / t).min(1.0)
                } else {
                    1.0
                };
                init + self.progress * (desired_up_mps - init)
            }
            TakeoffState::Flight => desired_up_mps,
        }
    }
}

/// Inputs of one land-detector update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LandInputs {
    pub vel: V3,
    pub rates: V3,
    /// Collective thrust setpoint, fraction of maximum.
    pub thrust: f64,
    /// The vertical velocity setpoint, if the vertical velocity is controlled (NED, + down).
    pub vz_sp: Option<f64>,
    /// Height of the body origin above the ground from the rangefinder, if there is one.
    pub height_m: Option<f64>,
    pub hover: f64,
}

/// PX4's `MulticopterLandDetector`, three stages each held for LNDMC_TRIG_TIME / 3:
///
/// 1. ground contact: close to the ground (rangefinder height < 1 m, skipped without a
///    rangefinder), horizontal speed < LNDMC_XY_VEL_MAX, vertical speed below
///    min(½ · 0.9 · MPC_LAND_SPEED, LNDMC_Z_VEL_MAX), and either low thrust (below
///    MPC_THR_MIN + 30 % of the way to hover) or a commanded descent (vz setpoint at least
///    90 % of MPC_LAND_SPEED) that is not happening;
/// 2. maybe landed: ground contact, thrust below MPC_THR_MIN + 10 % of the way to hover, and
///    body rates below LNDMC_ROT_MAX;
/// 3. landed: maybe landed.
///
/// A stage drops immediately when its condition fails. As in PX4 ≤ 1.11's
/// `limit_thrust_during_landing`, the position controller cuts thrust on ground contact, which
/// is what lets stages 2 and 3 follow.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LandDetector {
    // Signed so that a forced state can be dated back by the hold time.
    ground_contact_since_ns: Option<i64>,
    maybe_landed_since_ns: Option<i64>,
    landed_since_ns: Option<i64>,
    pub ground_contact: bool,
    pub maybe_landed: bool,
    pub landed: bool,
}

impl LandDetector {
    pub fn new(landed: bool) -> Self {
        Self {
            ground_contact_since_ns: None,
            maybe_landed_since_ns: None,
            landed_since_ns: None,
            ground_contact: landed,
            maybe_landed: landed,
            landed,
        }
    }

    /// Forces the state at `t_ns` (arming on the ground, takeoff): a forced landed state
    /// counts as having held all along, so the next update keeps it if the conditions hold.
    pub fn set(&mut self, landed: bool, t_ns: u64) {
        *self = Self::new(landed);
        if landed {
            let long_ago = Some(t_ns as i64 - i64::MAX / 4);
            self.ground_contact_since_ns = long_ago;
            self.maybe_landed_since_ns = long_ago;
            self.landed_since_ns = long_ago;
        }
    }

    pub fn update(&mut self, p: &Px4Params, inp: &LandInputs, t_ns: u64) {
        let land_speed_threshold = 0.9 * p.mpc_land_speed_mps.max(0.1);
        let max_climb_rate = (0.5 * land_speed_threshold).min(p.lndmc_z_vel_max_mps);
        let vertical_movement = inp.vel[2].abs() > max_climb_rate;
        let horizontal_movement =
            (inp.vel[0] * inp.vel[0] + inp.vel[1] * inp.vel[1]).sqrt() > p.lndmc_xy_vel_max_mps;
        let low_thrust = inp.thrust <= p.mpc_thr_min + (inp.hover - p.mpc_thr_min) * 0.3;
        let minimal_thrust = inp.thrust <= p.mpc_thr_min + (inp.hover - p.mpc_thr_min) * 0.1;
        let in_descend = inp.vz_sp.is_some_and(|v| v >= land_speed_threshold);
        let hit_ground = in_descend && !vertical_movement;
        let close_to_ground = inp.height_m.is_none_or(|h| h < 1.0);
        let rotating = norm(inp.rates) > p.lndmc_rot_max_degps.to_radians();

        let gc_raw = close_to_ground
            && (low_thrust || hit_ground)
            && !horizontal_movement
            && !vertical_movement;
        let hold_ns = (p.lndmc_trig_time_s / 3.0 * 1e9) as i64;
        let t_ns = t_ns as i64;
        self.ground_contact = held(&mut self.ground_contact_since_ns, gc_raw, t_ns, hold_ns);
        let ml_raw = self.ground_contact && minimal_thrust && !rotating;
        self.maybe_landed = held(&mut self.maybe_landed_since_ns, ml_raw, t_ns, hold_ns);
        self.landed = held(&mut self.landed_since_ns, self.maybe_landed, t_ns, hold_ns);
    }
}

/// A rising-edge hysteresis: true once `cond` has held for `hold_ns`.
fn held(since: &mut Option<i64>, cond: bool, t_ns: i64, hold_ns: i64) -> bool {
    if !cond {
        *since = None;
        return false;
    }
    let start = *since.get_or_insert(t_ns);
    t_ns.saturating_sub(start) >= hold_ns
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thrust_to_attitude_level_and_tilted() {
        let (q, t) = thrust_to_attitude([0.0, 0.0, -0.4], 0.5);
        let (r, p, y) = q.to_euler();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - 0.5).abs() < 1e-12);
        assert!((t - 0.4).abs() < 1e-12);
        // Thrust tilted forward (north) with yaw 0: nose down (negative pitch).
        let (q, _) = thrust_to_attitude([0.1, 0.0, -0.4], 0.0);
        let (_, p, _) = q.to_euler();
        assert!(p < -0.2, "{p}");
    }

    #[test]
    fn limit_tilt_clamps() {
        let mut b = normalize_or([-1.0, 0.0, 0.2], [0.0, 0.0, 1.0]);
        limit_tilt(&mut b, [0.0, 0.0, 1.0], 45f64.to_radians());
        assert!((b[2].acos() - 45f64.to_radians()).abs() < 1e-12);
        assert!(b[0] < 0.0 && b[1].abs() < 1e-12);
    }

    #[test]
    fn constrain_xy_keeps_position_part() {
        let v = constrain_xy([3.0, 0.0], [0.0, 20.0], 5.0);
        assert!(((v[0] * v[0] + v[1] * v[1]).sqrt() - 5.0).abs() < 1e-9);
        assert!((v[0] - 3.0).abs() < 1e-9);
        let v = constrain_xy([0.0, 0.0], [20.0, 0.0], 12.0);
        assert!((v[0] - 12.0).abs() < 1e-9);
    }

    #[test]
    fn attitude_error_signs() {
        let p = Px4Params::default();
        // Desired roll right: positive roll rate.
        let r = attitude_control(&p, Quat::IDENTITY, Quat::from_euler(0.1, 0.0, 0.0), 0.0);
        assert!(r[0] > 0.0 && r[1].abs() < 1e-9);
        assert!((r[0] - 0.1 * p.mc_roll_p).abs() < 0.01);
        // Desired yaw clockwise: positive yaw rate, about MC_YAW_P · error for small errors.
        let r = attitude_control(&p, Quat::IDENTITY, Quat::from_yaw(0.05), 0.0);
        assert!((r[2] - 0.05 * p.mc_yaw_p).abs() < 0.005, "{r:?}");
        // Feed-forward passes through when level.
        let r = attitude_control(&p, Quat::IDENTITY, Quat::IDENTITY, 0.5);
        assert!((r[2] - 0.5).abs() < 1e-12);
    }
}
