//! Configuration: the vehicle's physical numbers, PX4's parameters, the wind, and the run.
//!
//! Every struct has `Default` (the F450 / PX4 defaults), serde with `deny_unknown_fields` and
//! `default` (a config file names only what it changes), and a `validate` that names the bad
//! field.

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// Physical parameters of the vehicle. Defaults: the DJI F450 of the design doc.
///
/// Rotor order and spin directions follow PX4's quad X: 0 front-right (CCW seen from above),
/// 1 rear-left (CCW), 2 front-left (CW), 3 rear-right (CW).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Total mass, kg.
    pub mass_kg: f64,
    /// Principal moments of inertia about body x (forward), y (right), z (down), kg·m².
    pub inertia_kgm2: [f64; 3],
    /// Distance of each rotor from the centre of mass along body x, m (rotors at ±x).
    pub rotor_arm_x_m: f64,
    /// Distance of each rotor from the centre of mass along body y, m (rotors at ±y).
    pub rotor_arm_y_m: f64,
    /// Rotor thrust coefficient: thrust = k · ω², N/(rad/s)².
    pub thrust_coefficient_n_per_radps2: f64,
    /// Yaw reaction moment per newton of thrust, m (moment = k_m · thrust).
    pub yaw_moment_coefficient_m: f64,
    /// Motor time constant while spinning up, s.
    pub motor_tau_up_s: f64,
    /// Motor time constant while spinning down, s.
    pub motor_tau_down_s: f64,
    /// Maximum rotor speed, rad/s.
    pub max_rotor_speed_radps: f64,
    /// Rotor drag (the PX4 Gazebo / RotorS motor model): each rotor adds
    /// `F = −k_rd · |ω| · v_air⊥`, with `v_air⊥` the air-relative velocity perpendicular to the
    /// rotor axis (body x, y), N·s/(m·rad).
    ///
    /// Default 8.06428e-5, the value of PX4's Gazebo iris (a quad of the F450's size). The
    /// design doc's "8.06e-4" shares its digits; read as written it would give a linear drag of
    /// about 1.1 s⁻¹, which PX4's default velocity gains cannot follow within the required step
    /// response (the integrator crawls with τ ≈ 7 s).
    pub rotor_drag_coefficient: f64,
    /// Body (parasitic) drag: `F = −½ · ρ · Cd·A · |v_air| · v_air`, Cd·A in m².
    /// Default 0.07 m²: ≈ 0.39 N at 3 m/s.
    pub body_drag_area_m2: f64,
    /// Linear drag on the air-relative velocity, every axis: `F = −k · v_air`, N/(m/s).
    /// Default 0; PX4 SIH's quadrotor has SIH_KDV = 1 (`configs/px4-sih.toml`).
    pub linear_drag_n_per_mps: f64,
    /// Angular drag on the body rates: `τ = −k · ω`, N·m/(rad/s). Default 0; SIH_KDW = 0.025.
    pub angular_drag_nm_per_radps: f64,
    /// Air density ρ, kg/m³.
    pub air_density_kgpm3: f64,
    /// Gravity, m/s² (acts along NED +z).
    pub gravity_mps2: f64,
    /// Half extents of the collision box (airframe + landing gear), body x, y, z, m.
    pub frame_half_extents_m: [f64; 3],
    /// How far below the centre of mass the collision box's centre sits, m (body +z).
    /// With the defaults the landing gear's bottom is 0.1 m below the centre of mass.
    pub frame_centre_below_com_m: f64,
    /// Friction coefficient of the landing gear (the ground uses the same; rapier averages).
    pub friction: f64,
}

impl Default for VehicleParams {
    /// The DJI F450 of the design doc.
    fn default() -> Self {
        Self {
            mass_kg: 1.65,
            inertia_kgm2: [0.014959, 0.022005, 0.028033],
            rotor_arm_x_m: 0.159,
            rotor_arm_y_m: 0.159,
            thrust_coefficient_n_per_radps2: 12.8627e-6,
            yaw_moment_coefficient_m: 0.017,
            motor_tau_up_s: 0.0125,
            motor_tau_down_s: 0.025,
            max_rotor_speed_radps: 900.0,
            rotor_drag_coefficient: 8.06428e-5,
            body_drag_area_m2: 0.07,
            linear_drag_n_per_mps: 0.0,
            angular_drag_nm_per_radps: 0.0,
            air_density_kgpm3: 1.225,
            gravity_mps2: 9.81,
            frame_half_extents_m: [0.2, 0.2, 0.06],
            frame_centre_below_com_m: 0.04,
            friction: 0.8,
        }
    }
}

impl VehicleParams {
    /// Maximum thrust of one rotor, N.
    pub fn max_rotor_thrust_n(&self) -> f64 {
        self.thrust_coefficient_n_per_radps2 * self.max_rotor_speed_radps.powi(2)
    }

    /// Rotor speed at which the four rotors together carry the weight, rad/s.
    pub fn hover_rotor_speed_radps(&self) -> f64 {
        (self.mass_kg * self.gravity_mps2 / (4.0 * self.thrust_coefficient_n_per_radps2)).sqrt()
    }

    /// Collective thrust, as a fraction of the maximum, that carries the weight (PX4's
    /// MPC_THR_HOVER, here computed from mass · g instead of estimated).
    pub fn hover_thrust_fraction(&self) -> f64 {
        self.mass_kg * self.gravity_mps2 / (4.0 * self.max_rotor_thrust_n())
    }

    /// How far the landing gear's bottom is below the centre of mass, m.
    pub fn gear_depth_m(&self) -> f64 {
        self.frame_centre_below_com_m + self.frame_half_extents_m[2]
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        positive("vehicle.mass_kg", self.mass_kg)?;
        for (i, name) in [
            "vehicle.inertia_kgm2[0]",
            "vehicle.inertia_kgm2[1]",
            "vehicle.inertia_kgm2[2]",
        ]
        .iter()
        .enumerate()
        {
            positive(name, self.inertia_kgm2[i])?;
        }
        positive("vehicle.rotor_arm_x_m", self.rotor_arm_x_m)?;
        positive("vehicle.rotor_arm_y_m", self.rotor_arm_y_m)?;
        positive(
            "vehicle.thrust_coefficient_n_per_radps2",
            self.thrust_coefficient_n_per_radps2,
        )?;
        positive(
            "vehicle.yaw_moment_coefficient_m",
            self.yaw_moment_coefficient_m,
        )?;
        positive("vehicle.motor_tau_up_s", self.motor_tau_up_s)?;
        positive("vehicle.motor_tau_down_s", self.motor_tau_down_s)?;
        positive("vehicle.max_rotor_speed_radps", self.max_rotor_speed_radps)?;
        non_negative(
            "vehicle.rotor_drag_coefficient",
            self.rotor_drag_coefficient,
        )?;
        non_negative("vehicle.body_drag_area_m2", self.body_drag_area_m2)?;
        non_negative("vehicle.linear_drag_n_per_mps", self.linear_drag_n_per_mps)?;
        non_negative(
            "vehicle.angular_drag_nm_per_radps",
            self.angular_drag_nm_per_radps,
        )?;
        non_negative("vehicle.air_density_kgpm3", self.air_density_kgpm3)?;
        positive("vehicle.gravity_mps2", self.gravity_mps2)?;
        for (i, name) in [
            "vehicle.frame_half_extents_m[0]",
            "vehicle.frame_half_extents_m[1]",
            "vehicle.frame_half_extents_m[2]",
        ]
        .iter()
        .enumerate()
        {
            positive(name, self.frame_half_extents_m[i])?;
        }
        finite(
            "vehicle.frame_centre_below_com_m",
            self.frame_centre_below_com_m,
        )?;
        if self.gear_depth_m() <= 0.0 {
            return Err(SimError::InvalidConfig {
                field: "vehicle.frame_centre_below_com_m",
                value: self.frame_centre_below_com_m,
                reason: "the collision box must reach below the centre of mass",
            });
        }
        non_negative("vehicle.friction", self.friction)?;
        if self.hover_thrust_fraction() >= 1.0 {
            return Err(SimError::InvalidConfig {
                field: "vehicle.mass_kg",
                value: self.mass_kg,
                reason: "heavier than the four rotors can lift at max_rotor_speed_radps",
            });
        }
        Ok(())
    }
}

/// PX4's parameters (defaults of PX4 v1.14), each field named after its PX4 parameter.
///
/// Angles and rates are in degrees as PX4 stores them; gains in PX4's units (the velocity gains
/// are the ≥ 1.12 acceleration gains, m/s² per m/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Px4Params {
    /// MPC_XY_P: horizontal position gain, 1/s.
    pub mpc_xy_p: f64,
    /// MPC_Z_P: vertical position gain, 1/s.
    pub mpc_z_p: f64,
    /// MPC_XY_VEL_P_ACC: horizontal velocity P, (m/s²)/(m/s).
    pub mpc_xy_vel_p_acc: f64,
    /// MPC_XY_VEL_I_ACC: horizontal velocity I, (m/s²)/m.
    pub mpc_xy_vel_i_acc: f64,
    /// MPC_XY_VEL_D_ACC: horizontal velocity D (on the measured acceleration), s.
    pub mpc_xy_vel_d_acc: f64,
    /// MPC_Z_VEL_P_ACC: vertical velocity P.
    pub mpc_z_vel_p_acc: f64,
    /// MPC_Z_VEL_I_ACC: vertical velocity I.
    pub mpc_z_vel_i_acc: f64,
    /// MPC_Z_VEL_D_ACC: vertical velocity D.
    pub mpc_z_vel_d_acc: f64,
    /// MPC_XY_VEL_MAX: horizontal speed limit, m/s (also clamps offboard setpoints).
    pub mpc_xy_vel_max_mps: f64,
    /// MPC_Z_VEL_MAX_UP: climb rate limit, m/s.
    pub mpc_z_vel_max_up_mps: f64,
    /// MPC_Z_VEL_MAX_DN: descent rate limit, m/s.
    pub mpc_z_vel_max_dn_mps: f64,
    /// MPC_VELD_LP: cutoff of the low-pass on the velocity derivative (D term), Hz.
    pub mpc_veld_lp_hz: f64,
    /// MPC_TILTMAX_AIR: maximum tilt, degrees.
    pub mpc_tiltmax_air_deg: f64,
    /// MPC_THR_MIN: minimum collective thrust in flight, fraction of maximum.
    pub mpc_thr_min: f64,
    /// MPC_THR_MAX: maximum collective thrust, fraction of maximum.
    pub mpc_thr_max: f64,
    /// MPC_THR_XY_MARG: horizontal thrust margin kept when vertical thrust is prioritised.
    pub mpc_thr_xy_marg: f64,
    /// MPC_LAND_SPEED: descent rate of AUTO.LAND near the ground, m/s.
    pub mpc_land_speed_mps: f64,
    /// MPC_LAND_ALT1: above this height AUTO.LAND descends at MPC_Z_VEL_MAX_DN, m.
    pub mpc_land_alt1_m: f64,
    /// MPC_LAND_ALT2: below this height AUTO.LAND descends at MPC_LAND_SPEED, m.
    pub mpc_land_alt2_m: f64,
    /// MC_ROLL_P: roll attitude gain, 1/s. PX4's current default 6.5 (the design doc quotes 4.0,
    /// an older default).
    pub mc_roll_p: f64,
    /// MC_PITCH_P: pitch attitude gain, 1/s.
    pub mc_pitch_p: f64,
    /// MC_YAW_P: yaw attitude gain, 1/s.
    pub mc_yaw_p: f64,
    /// MC_YAW_WEIGHT: weight of yaw against roll/pitch in the attitude error.
    pub mc_yaw_weight: f64,
    /// MC_ROLLRATE_P.
    pub mc_rollrate_p: f64,
    /// MC_ROLLRATE_I.
    pub mc_rollrate_i: f64,
    /// MC_ROLLRATE_D.
    pub mc_rollrate_d: f64,
    /// MC_PITCHRATE_P.
    pub mc_pitchrate_p: f64,
    /// MC_PITCHRATE_I.
    pub mc_pitchrate_i: f64,
    /// MC_PITCHRATE_D.
    pub mc_pitchrate_d: f64,
    /// MC_YAWRATE_P.
    pub mc_yawrate_p: f64,
    /// MC_YAWRATE_I.
    pub mc_yawrate_i: f64,
    /// MC_YAWRATE_D.
    pub mc_yawrate_d: f64,
    /// MC_RR_INT_LIM / MC_PR_INT_LIM / MC_YR_INT_LIM: rate integrator limits (roll, pitch, yaw).
    pub mc_rate_int_lim: [f64; 3],
    /// MC_ROLLRATE_MAX: roll rate limit, deg/s.
    pub mc_rollrate_max_degps: f64,
    /// MC_PITCHRATE_MAX: pitch rate limit, deg/s.
    pub mc_pitchrate_max_degps: f64,
    /// MC_YAWRATE_MAX: yaw rate limit, deg/s.
    pub mc_yawrate_max_degps: f64,
    /// IMU_DGYRO_CUTOFF: cutoff of the low-pass on the angular acceleration (rate D term), Hz.
    pub imu_dgyro_cutoff_hz: f64,
    /// COM_OF_LOSS_T: offboard setpoint timeout before the failsafe, s.
    pub com_of_loss_t_s: f64,
    /// Switching to Offboard needs a setpoint at most this old, s (PX4 wants a stream above
    /// 2 Hz before it accepts OFFBOARD; not a PX4 parameter).
    pub offboard_stream_max_age_s: f64,
    /// COM_DISARM_LAND: auto-disarm this long after landing, s.
    pub com_disarm_land_s: f64,
    /// COM_DISARM_PRFLT: auto-disarm this long after arming without a takeoff, s.
    pub com_disarm_prflt_s: f64,
    /// LNDMC_TRIG_TIME: land detector trigger time (ground contact → maybe landed → landed,
    /// a third each), s.
    pub lndmc_trig_time_s: f64,
    /// LNDMC_Z_VEL_MAX: vertical speed below which the vehicle counts as not moving, m/s
    /// (capped at half of 90 % of MPC_LAND_SPEED, as PX4 does).
    pub lndmc_z_vel_max_mps: f64,
    /// LNDMC_XY_VEL_MAX: horizontal speed below which the vehicle counts as not moving, m/s.
    pub lndmc_xy_vel_max_mps: f64,
    /// LNDMC_ROT_MAX: body rate below which the vehicle counts as not rotating, deg/s.
    pub lndmc_rot_max_degps: f64,
    /// MPC_TKO_RAMP_T: the takeoff ramp: the climb-rate limit rises from −g / MPC_Z_VEL_P_ACC
    /// (no thrust) to the requested climb rate over this time, s. 0 takes off at once.
    pub mpc_tko_ramp_t_s: f64,
    /// MPC_TKO_SPEED: climb rate of AUTO.TAKEOFF, m/s.
    pub mpc_tko_speed_mps: f64,
    /// MPC_TILTMAX_LND: tilt limit while taking off (until the ramp ends), degrees.
    pub mpc_tiltmax_lnd_deg: f64,
    /// COM_SPOOLUP_TIME: after arming, no takeoff before this time (motors spin up), s.
    pub com_spoolup_time_s: f64,
    /// MIS_TAKEOFF_ALT: AUTO.TAKEOFF's altitude above home when the command gives none, m.
    pub mis_takeoff_alt_m: f64,
    /// NAV_MC_ALT_RAD: AUTO.TAKEOFF is done (and AUTO.LOITER begins) this close to its
    /// altitude, m.
    pub nav_mc_alt_rad_m: f64,
    /// NAV_ACC_RAD: acceptance radius of AUTO waypoints, m; RTL returns at least
    /// 2 · NAV_ACC_RAD above home, and within it of home at 2 · distance.
    pub nav_acc_rad_m: f64,
    /// MPC_XY_CRUISE: horizontal speed of AUTO modes (DO_REPOSITION, RTL), m/s.
    pub mpc_xy_cruise_mps: f64,
    /// MPC_ACC_HOR: horizontal acceleration of AUTO modes (braking before a target), m/s².
    pub mpc_acc_hor_mps2: f64,
    /// MPC_Z_V_AUTO_UP: climb rate of AUTO modes (RTL), m/s.
    pub mpc_z_v_auto_up_mps: f64,
    /// RTL_RETURN_ALT: AUTO.RTL climbs to this height above home before returning, m (lower
    /// close to home, see RTL_CONE_ANG; never below 2 · NAV_ACC_RAD).
    pub rtl_return_alt_m: f64,
    /// RTL_CONE_ANG: half-angle of the cone above home inside which the return height is
    /// lowered to distance / tan(angle), degrees; 0 switches the cone off.
    pub rtl_cone_ang_deg: f64,
    /// EKF2 alignment after boot: arming is refused ("Resolve system health failures first")
    /// for this long, s. Not a PX4 parameter: PX4 SITL's measured 5 s. 0 is ready at once.
    pub preflight_align_s: f64,
}

impl Default for Px4Params {
    /// PX4 v1.14 defaults.
    fn default() -> Self {
        Self {
            mpc_xy_p: 0.95,
            mpc_z_p: 1.0,
            mpc_xy_vel_p_acc: 1.8,
            mpc_xy_vel_i_acc: 0.4,
            mpc_xy_vel_d_acc: 0.2,
            mpc_z_vel_p_acc: 4.0,
            mpc_z_vel_i_acc: 2.0,
            mpc_z_vel_d_acc: 0.0,
            mpc_xy_vel_max_mps: 12.0,
            mpc_z_vel_max_up_mps: 3.0,
            mpc_z_vel_max_dn_mps: 1.0,
            mpc_veld_lp_hz: 5.0,
            mpc_tiltmax_air_deg: 45.0,
            mpc_thr_min: 0.12,
            mpc_thr_max: 1.0,
            mpc_thr_xy_marg: 0.3,
            mpc_land_speed_mps: 0.7,
            mpc_land_alt1_m: 10.0,
            mpc_land_alt2_m: 5.0,
            mc_roll_p: 6.5,
            mc_pitch_p: 6.5,
            mc_yaw_p: 2.8,
            mc_yaw_weight: 0.4,
            mc_rollrate_p: 0.15,
            mc_rollrate_i: 0.2,
            mc_rollrate_d: 0.003,
            mc_pitchrate_p: 0.15,
            mc_pitchrate_i: 0.2,
            mc_pitchrate_d: 0.003,
            mc_yawrate_p: 0.2,
            mc_yawrate_i: 0.1,
            mc_yawrate_d: 0.0,
            mc_rate_int_lim: [0.3, 0.3, 0.3],
            mc_rollrate_max_degps: 220.0,
            mc_pitchrate_max_degps: 220.0,
            mc_yawrate_max_degps: 200.0,
            imu_dgyro_cutoff_hz: 30.0,
            com_of_loss_t_s: 1.0,
            offboard_stream_max_age_s: 0.5,
            com_disarm_land_s: 2.0,
            com_disarm_prflt_s: 10.0,
            lndmc_trig_time_s: 1.0,
            lndmc_z_vel_max_mps: 0.5,
            lndmc_xy_vel_max_mps: 1.5,
            lndmc_rot_max_degps: 20.0,
            mpc_tko_ramp_t_s: 3.0,
            mpc_tko_speed_mps: 1.5,
            mpc_tiltmax_lnd_deg: 12.0,
            com_spoolup_time_s: 1.0,
            mis_takeoff_alt_m: 2.5,
            nav_mc_alt_rad_m: 0.8,
            nav_acc_rad_m: 10.0,
            mpc_xy_cruise_mps: 5.0,
            mpc_acc_hor_mps2: 3.0,
            mpc_z_v_auto_up_mps: 3.0,
            rtl_return_alt_m: 60.0,
            rtl_cone_ang_deg: 45.0,
            preflight_align_s: 5.0,
        }
    }
}

impl Px4Params {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        let non_neg: [(&'static str, f64); 21] = [
            ("px4.mpc_xy_p", self.mpc_xy_p),
            ("px4.mpc_z_p", self.mpc_z_p),
            ("px4.mpc_xy_vel_i_acc", self.mpc_xy_vel_i_acc),
            ("px4.mpc_xy_vel_d_acc", self.mpc_xy_vel_d_acc),
            ("px4.mpc_z_vel_i_acc", self.mpc_z_vel_i_acc),
            ("px4.mpc_z_vel_d_acc", self.mpc_z_vel_d_acc),
            ("px4.mpc_thr_min", self.mpc_thr_min),
            ("px4.mpc_thr_xy_marg", self.mpc_thr_xy_marg),
            ("px4.mc_roll_p", self.mc_roll_p),
            ("px4.mc_pitch_p", self.mc_pitch_p),
            ("px4.mc_yaw_p", self.mc_yaw_p),
            ("px4.mc_rollrate_p", self.mc_rollrate_p),
            ("px4.mc_rollrate_i", self.mc_rollrate_i),
            ("px4.mc_rollrate_d", self.mc_rollrate_d),
            ("px4.mc_pitchrate_p", self.mc_pitchrate_p),
            ("px4.mc_pitchrate_i", self.mc_pitchrate_i),
            ("px4.mc_pitchrate_d", self.mc_pitchrate_d),
            ("px4.mc_yawrate_p", self.mc_yawrate_p),
            ("px4.mc_yawrate_i", self.mc_yawrate_i),
            ("px4.mc_yawrate_d", self.mc_yawrate_d),
            ("px4.mpc_land_alt2_m", self.mpc_land_alt2_m),
        ];
        for (name, value) in non_neg {
            non_negative(name, value)?;
        }
        let pos: [(&'static str, f64); 21] = [
            ("px4.mpc_xy_vel_p_acc", self.mpc_xy_vel_p_acc),
            ("px4.mpc_z_vel_p_acc", self.mpc_z_vel_p_acc),
            ("px4.mpc_xy_vel_max_mps", self.mpc_xy_vel_max_mps),
            ("px4.mpc_z_vel_max_up_mps", self.mpc_z_vel_max_up_mps),
            ("px4.mpc_z_vel_max_dn_mps", self.mpc_z_vel_max_dn_mps),
            ("px4.mpc_veld_lp_hz", self.mpc_veld_lp_hz),
            ("px4.mpc_tiltmax_air_deg", self.mpc_tiltmax_air_deg),
            ("px4.mpc_thr_max", self.mpc_thr_max),
            ("px4.mpc_land_speed_mps", self.mpc_land_speed_mps),
            ("px4.mc_rate_int_lim[0]", self.mc_rate_int_lim[0]),
            ("px4.mc_rate_int_lim[1]", self.mc_rate_int_lim[1]),
            ("px4.mc_rate_int_lim[2]", self.mc_rate_int_lim[2]),
            ("px4.mc_rollrate_max_degps", self.mc_rollrate_max_degps),
            ("px4.mc_pitchrate_max_degps", self.mc_pitchrate_max_degps),
            ("px4.mc_yawrate_max_degps", self.mc_yawrate_max_degps),
            ("px4.imu_dgyro_cutoff_hz", self.imu_dgyro_cutoff_hz),
            ("px4.com_of_loss_t_s", self.com_of_loss_t_s),
            (
                "px4.offboard_stream_max_age_s",
                self.offboard_stream_max_age_s,
            ),
            ("px4.lndmc_trig_time_s", self.lndmc_trig_time_s),
            ("px4.lndmc_z_vel_max_mps", self.lndmc_z_vel_max_mps),
            ("px4.lndmc_xy_vel_max_mps", self.lndmc_xy_vel_max_mps),
        ];
        for (name, value) in pos {
            positive(name, value)?;
        }
        positive("px4.lndmc_rot_max_degps", self.lndmc_rot_max_degps)?;
        for (name, value) in [
            ("px4.mpc_tko_speed_mps", self.mpc_tko_speed_mps),
            ("px4.mpc_tiltmax_lnd_deg", self.mpc_tiltmax_lnd_deg),
            ("px4.mis_takeoff_alt_m", self.mis_takeoff_alt_m),
            ("px4.nav_mc_alt_rad_m", self.nav_mc_alt_rad_m),
            ("px4.nav_acc_rad_m", self.nav_acc_rad_m),
            ("px4.mpc_xy_cruise_mps", self.mpc_xy_cruise_mps),
            ("px4.mpc_acc_hor_mps2", self.mpc_acc_hor_mps2),
            ("px4.mpc_z_v_auto_up_mps", self.mpc_z_v_auto_up_mps),
        ] {
            positive(name, value)?;
        }
        for (name, value) in [
            ("px4.mpc_tko_ramp_t_s", self.mpc_tko_ramp_t_s),
            ("px4.com_spoolup_time_s", self.com_spoolup_time_s),
            ("px4.rtl_return_alt_m", self.rtl_return_alt_m),
            ("px4.rtl_cone_ang_deg", self.rtl_cone_ang_deg),
            ("px4.preflight_align_s", self.preflight_align_s),
        ] {
            non_negative(name, value)?;
        }
        if self.mpc_tiltmax_lnd_deg >= 90.0 || self.rtl_cone_ang_deg >= 90.0 {
            let (field, value) = if self.mpc_tiltmax_lnd_deg >= 90.0 {
                ("px4.mpc_tiltmax_lnd_deg", self.mpc_tiltmax_lnd_deg)
            } else {
                ("px4.rtl_cone_ang_deg", self.rtl_cone_ang_deg)
            };
            return Err(SimError::InvalidConfig {
                field,
                value,
                reason: "must be below 90",
            });
        }
        non_negative("px4.com_disarm_land_s", self.com_disarm_land_s)?;
        non_negative("px4.com_disarm_prflt_s", self.com_disarm_prflt_s)?;
        if self.mpc_tiltmax_air_deg >= 90.0 {
            return Err(SimError::InvalidConfig {
                field: "px4.mpc_tiltmax_air_deg",
                value: self.mpc_tiltmax_air_deg,
                reason: "must be below 90",
            });
        }
        if self.mpc_thr_max > 1.0 {
            return Err(SimError::InvalidConfig {
                field: "px4.mpc_thr_max",
                value: self.mpc_thr_max,
                reason: "is a fraction of the maximum thrust: at most 1",
            });
        }
        if self.mpc_thr_min >= self.mpc_thr_max {
            return Err(SimError::InvalidConfig {
                field: "px4.mpc_thr_min",
                value: self.mpc_thr_min,
                reason: "must be below px4.mpc_thr_max",
            });
        }
        if !(0.0..=1.0).contains(&self.mc_yaw_weight) {
            return Err(SimError::InvalidConfig {
                field: "px4.mc_yaw_weight",
                value: self.mc_yaw_weight,
                reason: "must be within 0..=1",
            });
        }
        if self.mpc_land_alt1_m < self.mpc_land_alt2_m {
            return Err(SimError::InvalidConfig {
                field: "px4.mpc_land_alt1_m",
                value: self.mpc_land_alt1_m,
                reason: "must not be below px4.mpc_land_alt2_m",
            });
        }
        Ok(())
    }
}

/// Wind: a mean vector plus Dryden turbulence of one intensity and scale length on all axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindConfig {
    /// Mean wind, NED, m/s: the velocity of the air, where it blows *to* (`[3, 0, 0]` is air
    /// moving north, a southerly wind).
    pub mean_ned_mps: [f64; 3],
    /// Gust intensity σ (standard deviation of each gust component), m/s. 0 = no gusts.
    pub gust_sigma_mps: f64,
    /// Gust scale length L of the Dryden spectra, m.
    pub gust_length_m: f64,
}

impl Default for WindConfig {
    /// Calm: no mean wind, no gusts, L = 50 m.
    fn default() -> Self {
        Self {
            mean_ned_mps: [0.0; 3],
            gust_sigma_mps: 0.0,
            gust_length_m: 50.0,
        }
    }
}

impl WindConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        finite("wind.mean_ned_mps[0]", self.mean_ned_mps[0])?;
        finite("wind.mean_ned_mps[1]", self.mean_ned_mps[1])?;
        finite("wind.mean_ned_mps[2]", self.mean_ned_mps[2])?;
        non_negative("wind.gust_sigma_mps", self.gust_sigma_mps)?;
        positive("wind.gust_length_m", self.gust_length_m)?;
        Ok(())
    }
}

/// What PX4 does when the offboard stream stops for COM_OF_LOSS_T.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OffboardLossAction {
    /// Switch to AUTO.LOITER (hold position).
    Hold,
    /// Switch to Position mode (POSCTL), which without sticks holds x/y and descends at
    /// MPC_LAND_SPEED: what PX4 main does by default (COM_OBL_RC_ACT = 0), measured on PX4
    /// SITL by `tests/conformance.rs`.
    Position,
    /// Switch to AUTO.LAND. The default, as PX4's COM_OBL_ACT = 0 for a vehicle without RC
    /// (a companion-computer vehicle).
    #[default]
    Land,
}

/// Everything a simulation run needs besides the seed and the initial pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The airframe.
    pub vehicle: VehicleParams,
    /// The flight controller's parameters.
    pub px4: Px4Params,
    /// Mean wind and gusts.
    pub wind: WindConfig,
    /// Failsafe after the offboard stream is lost.
    pub offboard_loss: OffboardLossAction,
    /// Physics (and PX4 controller) rate, Hz. Default 250.
    pub physics_rate_hz: f64,
    /// With a downward rangefinder, telemetry carries `height_m` (height of the body origin,
    /// the centre of mass, above the ground) and the land detector checks it is below 1 m.
    pub rangefinder: bool,
}

impl Default for SimConfig {
    /// F450, PX4 defaults, calm air, 250 Hz, rangefinder on, Land on offboard loss.
    fn default() -> Self {
        Self {
            vehicle: VehicleParams::default(),
            px4: Px4Params::default(),
            wind: WindConfig::default(),
            offboard_loss: OffboardLossAction::default(),
            physics_rate_hz: 250.0,
            rangefinder: true,
        }
    }
}

impl SimConfig {
    /// Checks the whole config; the error names the first bad field.
    pub fn validate(&self) -> Result<(), SimError> {
        self.vehicle.validate()?;
        self.px4.validate()?;
        self.wind.validate()?;
        finite("physics_rate_hz", self.physics_rate_hz)?;
        if !(50.0..=2000.0).contains(&self.physics_rate_hz) {
            return Err(SimError::InvalidConfig {
                field: "physics_rate_hz",
                value: self.physics_rate_hz,
                reason: "must be within 50..=2000 Hz",
            });
        }
        if self.px4.mpc_thr_min >= self.vehicle.hover_thrust_fraction() {
            return Err(SimError::InvalidConfig {
                field: "px4.mpc_thr_min",
                value: self.px4.mpc_thr_min,
                reason: "must be below the vehicle's hover thrust",
            });
        }
        if self.px4.mpc_thr_max <= self.vehicle.hover_thrust_fraction() {
            return Err(SimError::InvalidConfig {
                field: "px4.mpc_thr_max",
                value: self.px4.mpc_thr_max,
                reason: "must be above the vehicle's hover thrust",
            });
        }
        Ok(())
    }
}

fn finite(field: &'static str, value: f64) -> Result<(), SimError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(SimError::InvalidConfig {
            field,
            value,
            reason: "must be finite",
        })
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), SimError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(SimError::InvalidConfig {
            field,
            value,
            reason: "must be finite and positive",
        })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), SimError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(SimError::InvalidConfig {
            field,
            value,
            reason: "must be finite and not negative",
        })
    }
}
