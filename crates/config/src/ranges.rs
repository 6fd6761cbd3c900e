//! The range every numeric setting must lie in, checked when a config is loaded.
//!
//! One table for the whole file, keyed by the full dotted key (`control.pid_x.kp`), so that an
//! error names the key as the file spells it and the range it must lie in. The ranges are what
//! a real multicopter and its camera allow, with room to spare: they catch typos and absurd
//! values (`kp = 1e300`), not tuning. Checks between settings (`frame_abort_s` at least
//! `frame_timeout_s`, a vehicle that can lift itself) stay with each section's own `validate`.

use std::fmt;
use std::sync::LazyLock;

use anyhow::{Result, bail};

/// An interval; each end open or closed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    pub min_open: bool,
    pub max: f64,
    pub max_open: bool,
}

impl Range {
    /// `[min, max]`.
    const fn closed(min: f64, max: f64) -> Self {
        Self {
            min,
            min_open: false,
            max,
            max_open: false,
        }
    }

    /// `(min, max]`: above `min` (typically a positive quantity).
    const fn above(min: f64, max: f64) -> Self {
        Self {
            min,
            min_open: true,
            max,
            max_open: false,
        }
    }

    /// `(min, max)`.
    const fn open(min: f64, max: f64) -> Self {
        Self {
            min,
            min_open: true,
            max,
            max_open: true,
        }
    }

    pub fn contains(&self, v: f64) -> bool {
        let above_min = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        let below_max = if self.max_open {
            v < self.max
        } else {
            v <= self.max
        };
        // NaN fails both.
        above_min && below_max
    }
}

/// A number as a person writes it: `1e300`, not three hundred digits.
#[derive(Debug, Clone, Copy)]
pub struct Number(pub f64);

impl fmt::Display for Number {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        if v != 0.0 && v.is_finite() && (v.abs() >= 1e7 || v.abs() < 1e-4) {
            write!(f, "{v:e}")
        } else {
            write!(f, "{v}")
        }
    }
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}{}, {}{}",
            if self.min_open { "(" } else { "[" },
            Number(self.min),
            Number(self.max),
            if self.max_open { ")" } else { "]" }
        )
    }
}

/// Keys whose numbers are not ours to range: autopilot parameters go to the autopilot as
/// given (each must still be finite).
const UNRANGED_TABLES: &[&str] = &["sitl.autopilot.params"];

/// Every numeric key and its range. Arrays take the range of their key for each element.
pub static RANGES: LazyLock<Vec<(String, Range)>> = LazyLock::new(table);

fn table() -> Vec<(String, Range)> {
    use Range as R;
    let mut t: Vec<(String, Range)> = Vec::new();
    let mut add = |key: &str, r: Range| t.push((key.to_string(), r));

    add("pad.side_m", R::closed(0.05, 20.0));
    add("pad.marker.id", R::closed(0.0, 1023.0));
    add("pad.marker.side_frac", R::closed(0.04, 0.6));
    add("pad.marker.min_side_px", R::closed(6.0, 400.0));

    add("camera.width_px", R::closed(16.0, 16384.0));
    add("camera.height_px", R::closed(16.0, 16384.0));
    add("camera.hfov_rad", R::open(0.0, 3.1));
    add("camera.fx_px", R::above(0.0, 1e6));
    add("camera.fy_px", R::above(0.0, 1e6));
    add("camera.cx_px", R::closed(-1.0, 16384.0));
    add("camera.cy_px", R::closed(-1.0, 16384.0));
    add("camera.distortion", R::closed(-100.0, 100.0));
    add("camera.rate_hz", R::above(0.0, 1000.0));
    add("camera.mount_yaw_deg", R::closed(-360.0, 360.0));
    add("camera.mount_offset_m", R::closed(-2.0, 2.0));

    add("detector.template_px", R::closed(32.0, 4096.0));
    add("detector.ratio", R::above(0.0, 1.0));
    add("detector.ransac_reproj_px", R::above(0.0, 50.0));
    add("detector.ransac_max_iters", R::closed(1.0, 100_000.0));
    add("detector.ransac_confidence", R::open(0.0, 1.0));
    add("detector.symmetry_deg", R::above(0.0, 360.0));
    add("detector.min_correlation", R::closed(-1.0, 1.0));
    add("detector.retry_low_contrast_range", R::closed(0.0, 255.0));
    add("detector.retry_level_min_tilt_deg", R::closed(0.0, 90.0));
    add("detector.sanity.min_inliers", R::closed(4.0, 10_000.0));
    add("detector.sanity.min_side_px", R::closed(0.0, 16384.0));
    add("detector.sanity.max_area_fraction", R::above(0.0, 1.0));
    add("detector.sanity.max_side_ratio", R::closed(1.0, 100.0));
    add("detector.sanity.frame_margin_px", R::closed(0.0, 1000.0));
    add("detector.roi.half_window_pad_sizes", R::closed(0.5, 100.0));
    add("detector.roi.min_window_px", R::closed(8.0, 16384.0));
    add("detector.roi.max_pad_px", R::closed(0.0, 16384.0));
    add("detector.sift.max_features", R::closed(0.0, 1e6));
    add("detector.sift.octave_layers", R::closed(1.0, 10.0));
    add("detector.sift.contrast_threshold", R::above(0.0, 1.0));
    add("detector.sift.edge_threshold", R::above(0.0, 1000.0));
    add("detector.sift.sigma", R::above(0.0, 10.0));
    add("detector.sift.tile_px", R::closed(0.0, 16384.0));
    add("detector.orb.max_features", R::closed(1.0, 1e6));
    add("detector.orb.scale_factor", R::above(1.0, 4.0));
    add("detector.orb.levels", R::closed(1.0, 32.0));
    add("detector.orb.fast_threshold", R::closed(1.0, 255.0));
    add("detector.brisk.threshold", R::closed(1.0, 255.0));
    add("detector.brisk.octaves", R::closed(0.0, 10.0));
    add("detector.brisk.pattern_scale", R::above(0.0, 10.0));
    add("detector.akaze.threshold", R::above(0.0, 1.0));
    add("detector.akaze.octaves", R::closed(1.0, 10.0));
    add("detector.akaze.octave_layers", R::closed(1.0, 10.0));

    add("tracker.p0_diag", R::above(0.0, 1e6));
    add("tracker.q_diag", R::above(0.0, 1e6));
    add("tracker.r_diag", R::above(0.0, 1e6));
    add("tracker.coast_time_s", R::closed(0.0, 60.0));
    add("tracker.gate_nis", R::closed(0.0, 1000.0));
    add("tracker.max_gate_rejections", R::closed(0.0, 1000.0));
    add("tracker.theta_symmetry_deg", R::above(0.0, 360.0));

    add("control.max_climb_mps", R::above(0.0, 10.0));
    add("control.gain_schedule_height_m", R::closed(0.0, 100.0));
    // Gains: kp = 1 already asks 1 m/s per pixel of error (200× the paper's); the lateral
    // limits stay under PX4's MPC_XY_VEL_MAX, the yaw limit under MC_YAWRATE_MAX.
    for (axis, limit) in [("pid_x", 12.0), ("pid_y", 12.0), ("pid_yaw", 3.5)] {
        let key = |field: &str| format!("control.{axis}.{field}");
        add(&key("kp"), R::closed(0.0, 1.0));
        add(&key("ki"), R::closed(0.0, 1.0));
        add(&key("kd"), R::closed(0.0, 1.0));
        add(&key("output_limit"), R::above(0.0, limit));
        add(&key("integrator_limit"), R::closed(0.0, limit));
        add(&key("derivative_cutoff_hz"), R::closed(0.0, 100.0));
        add(&key("max_dt_s"), R::above(0.0, 10.0));
    }
    add("control.descent.paper_step_m", R::above(0.0, 0.5));
    add("control.descent.paper_square_tol_px", R::above(0.0, 1000.0));
    add("control.descent.max_speed_mps", R::above(0.0, 5.0));
    add(
        "control.descent.zero_speed_centre_error_px",
        R::above(0.0, 10_000.0),
    );
    add(
        "control.descent.zero_speed_heading_error_deg",
        R::above(0.0, 180.0),
    );
    add("control.descent.slow_band_m", R::closed(0.0, 100.0));
    add("control.descent.min_speed_fraction", R::closed(0.0, 1.0));
    add(
        "control.phases.acquire_locked_frames",
        R::closed(0.0, 1000.0),
    );
    add(
        "control.phases.align_centre_tol_px",
        R::above(0.0, 10_000.0),
    );
    add("control.phases.align_heading_tol_deg", R::above(0.0, 180.0));
    add("control.phases.align_dwell_s", R::closed(0.0, 60.0));
    add("control.phases.realign_factor", R::closed(1.0, 100.0));
    add("control.phases.final_height_m", R::above(0.0, 10.0));
    add(
        "control.phases.final_max_centre_error_px",
        R::above(0.0, 10_000.0),
    );
    add(
        "control.phases.final_max_heading_error_deg",
        R::above(0.0, 180.0),
    );
    add("control.phases.final_align_timeout_s", R::above(0.0, 600.0));
    add(
        "control.phases.final_max_pad_accel_mps2",
        R::above(0.0, 100.0),
    );
    add(
        "control.phases.final_max_speed_over_pad_mps",
        R::above(0.0, 20.0),
    );
    add("control.phases.final_descent_mps", R::above(0.0, 3.0));
    add("control.phases.contact_height_m", R::closed(0.0, 2.0));
    add("control.phases.final_hold_gain_per_s", R::closed(0.0, 10.0));
    add("control.failsafe.final_drift_abort_m", R::above(0.0, 10.0));
    add("control.failsafe.coast_servo_s", R::closed(0.0, 10.0));
    add("control.failsafe.acquire_timeout_s", R::above(0.0, 3600.0));
    add(
        "control.failsafe.blind_commit_max_offset_m",
        R::closed(0.0, 10.0),
    );
    add(
        "control.failsafe.final_drift_min_height_m",
        R::closed(0.0, 10.0),
    );
    add("control.failsafe.hold_time_s", R::closed(0.0, 600.0));
    // 120 m: the usual legal ceiling for small unmanned aircraft.
    add("control.failsafe.search_height_m", R::above(0.0, 120.0));
    add("control.failsafe.search_climb_mps", R::above(0.0, 5.0));
    add("control.failsafe.max_search_retries", R::closed(0.0, 100.0));
    add("control.failsafe.search_timeout_s", R::above(0.0, 600.0));
    add("control.failsafe.frame_timeout_s", R::above(0.0, 60.0));
    add("control.failsafe.frame_abort_s", R::above(0.0, 600.0));
    add(
        "control.failsafe.blind_commit_height_m",
        R::closed(0.0, 10.0),
    );
    add(
        "control.failsafe.ground_claim_max_height_m",
        R::above(0.0, 10.0),
    );
    add("control.height_check.tolerance_m", R::closed(0.0, 100.0));
    add(
        "control.height_check.tolerance_fraction",
        R::closed(0.0, 10.0),
    );
    add(
        "control.height_check.unconfirmed_descent_mps",
        R::above(0.0, 5.0),
    );
    add("control.feedforward.time_constant_s", R::above(0.0, 60.0));
    add("control.feedforward.warmup_frames", R::closed(0.0, 1000.0));
    add("control.feedforward.max_mps", R::closed(0.0, 12.0));
    add("control.feedforward.hold_s", R::above(0.0, 600.0));
    add("control.feedforward.too_fast_abort_s", R::above(0.0, 600.0));
    add(
        "control.feedforward.too_fast_gap_rate_mps",
        R::closed(0.0, 20.0),
    );
    add("control.wind.fcu_time_constant_s", R::above(0.0, 10.0));
    add("control.wind.filter_time_constant_s", R::above(0.0, 60.0));
    add("control.wind.max_mps", R::closed(0.0, 12.0));
    add("control.wind.hold_below_height_m", R::closed(0.0, 100.0));
    add(
        "control.feedforward.max_yaw_rate_radps",
        R::closed(0.0, 6.0),
    );

    add("link.system_id", R::closed(1.0, 255.0));
    add("link.component_id", R::closed(1.0, 255.0));
    add("link.target_system", R::closed(1.0, 255.0));
    add("link.target_component", R::closed(0.0, 255.0));
    add("link.heartbeat_rate_hz", R::above(0.0, 50.0));
    add("link.link_timeout_s", R::above(0.0, 60.0));
    add("link.heartbeat_timeout_s", R::above(0.0, 60.0));
    add("link.telemetry_timeout_s", R::above(0.0, 60.0));
    add("link.command_timeout_s", R::above(0.0, 60.0));
    add("link.command_retries", R::closed(0.0, 20.0));
    add("link.setpoint_rate_hz", R::closed(20.0, 200.0));
    add("link.signing_link_id", R::closed(0.0, 255.0));

    add("daemon.tick_hz", R::closed(1.0, 1000.0));

    add("log.record.image_every_n", R::closed(1.0, 10_000.0));
    add(
        "log.record.image_encoding.jpeg.quality",
        R::closed(1.0, 100.0),
    );
    add("log.record.queue_capacity", R::closed(1.0, 100_000.0));
    add("log.record.flush_interval_s", R::above(0.0, 1.0));
    add("log.record.chunk_size_bytes", R::closed(1.0, 268_435_456.0));

    add("sitl.speed", R::closed(0.05, 20.0));
    add("sitl.mavlink.system_id", R::closed(1.0, 255.0));
    add("sitl.mavlink.component_id", R::closed(1.0, 255.0));
    add("sitl.mavlink.home_lat_deg", R::closed(-90.0, 90.0));
    add("sitl.mavlink.home_lon_deg", R::closed(-180.0, 180.0));
    add("sitl.mavlink.home_alt_m", R::closed(-500.0, 9000.0));
    add("sitl.autopilot.connect_timeout_s", R::closed(0.1, 3600.0));
    add("sitl.autopilot.ready_timeout_s", R::closed(0.1, 3600.0));
    add("sitl.autopilot.pose_timeout_s", R::closed(0.05, 60.0));

    add("render.ground_texel_m", R::above(0.0, 1.0));
    add("render.ground_tile_px", R::closed(16.0, 4096.0));
    add("render.ground_seed", R::closed(0.0, i64::MAX as f64));
    add("render.ground_contrast", R::closed(0.0, 10.0));
    add("render.exposure", R::closed(0.0, 100.0));
    add("render.illumination", R::closed(0.0, 100.0));
    add("render.noise_sigma", R::closed(0.0, 255.0));
    add("render.shot_noise", R::closed(0.0, 16.0));
    add("render.vignetting", R::closed(0.0, 1.0));
    add("render.motion_blur_samples", R::closed(1.0, 64.0));
    add("render.exposure_time_s", R::closed(0.0, 1.0));

    add("sim.physics_rate_hz", R::closed(50.0, 2000.0));
    // The vehicle: anything from a 50 g micro quad to a 50 kg heavy lifter.
    add("sim.vehicle.mass_kg", R::closed(0.05, 50.0));
    add("sim.vehicle.inertia_kgm2", R::above(0.0, 10.0));
    add("sim.vehicle.rotor_arm_x_m", R::above(0.0, 2.0));
    add("sim.vehicle.rotor_arm_y_m", R::above(0.0, 2.0));
    add(
        "sim.vehicle.thrust_coefficient_n_per_radps2",
        R::above(0.0, 0.01),
    );
    add("sim.vehicle.yaw_moment_coefficient_m", R::above(0.0, 1.0));
    add("sim.vehicle.motor_tau_up_s", R::above(0.0, 1.0));
    add("sim.vehicle.motor_tau_down_s", R::above(0.0, 1.0));
    add("sim.vehicle.max_rotor_speed_radps", R::above(0.0, 10_000.0));
    add("sim.vehicle.rotor_drag_coefficient", R::closed(0.0, 0.1));
    add("sim.vehicle.body_drag_area_m2", R::closed(0.0, 10.0));
    add("sim.vehicle.linear_drag_n_per_mps", R::closed(0.0, 50.0));
    add("sim.vehicle.angular_drag_nm_per_radps", R::closed(0.0, 5.0));
    add("sim.vehicle.air_density_kgpm3", R::closed(0.0, 2.0));
    add("sim.vehicle.gravity_mps2", R::closed(1.0, 30.0));
    add("sim.vehicle.frame_half_extents_m", R::above(0.0, 2.0));
    add("sim.vehicle.frame_centre_below_com_m", R::closed(-2.0, 2.0));
    add("sim.vehicle.friction", R::closed(0.0, 2.0));
    // PX4's parameters: about the ranges PX4 itself accepts for them.
    for (key, r) in [
        ("mpc_xy_p", R::closed(0.0, 5.0)),
        ("mpc_z_p", R::closed(0.0, 5.0)),
        ("mpc_xy_vel_p_acc", R::above(0.0, 10.0)),
        ("mpc_xy_vel_i_acc", R::closed(0.0, 60.0)),
        ("mpc_xy_vel_d_acc", R::closed(0.0, 5.0)),
        ("mpc_z_vel_p_acc", R::above(0.0, 30.0)),
        ("mpc_z_vel_i_acc", R::closed(0.0, 10.0)),
        ("mpc_z_vel_d_acc", R::closed(0.0, 5.0)),
        ("mpc_xy_vel_max_mps", R::above(0.0, 30.0)),
        ("mpc_z_vel_max_up_mps", R::above(0.0, 10.0)),
        ("mpc_z_vel_max_dn_mps", R::above(0.0, 10.0)),
        ("mpc_veld_lp_hz", R::above(0.0, 100.0)),
        ("mpc_tiltmax_air_deg", R::open(0.0, 90.0)),
        ("mpc_thr_min", R::closed(0.0, 1.0)),
        ("mpc_thr_max", R::above(0.0, 1.0)),
        ("mpc_thr_xy_marg", R::closed(0.0, 0.5)),
        ("mpc_land_speed_mps", R::above(0.0, 5.0)),
        ("mpc_land_alt1_m", R::closed(0.0, 122.0)),
        ("mpc_land_alt2_m", R::closed(0.0, 122.0)),
        ("mc_roll_p", R::closed(0.0, 20.0)),
        ("mc_pitch_p", R::closed(0.0, 20.0)),
        ("mc_yaw_p", R::closed(0.0, 10.0)),
        ("mc_yaw_weight", R::closed(0.0, 1.0)),
        ("mc_rollrate_p", R::closed(0.0, 2.0)),
        ("mc_rollrate_i", R::closed(0.0, 10.0)),
        ("mc_rollrate_d", R::closed(0.0, 0.1)),
        ("mc_pitchrate_p", R::closed(0.0, 2.0)),
        ("mc_pitchrate_i", R::closed(0.0, 10.0)),
        ("mc_pitchrate_d", R::closed(0.0, 0.1)),
        ("mc_yawrate_p", R::closed(0.0, 2.0)),
        ("mc_yawrate_i", R::closed(0.0, 10.0)),
        ("mc_yawrate_d", R::closed(0.0, 0.1)),
        ("mc_rate_int_lim", R::above(0.0, 10.0)),
        ("mc_rollrate_max_degps", R::above(0.0, 1800.0)),
        ("mc_pitchrate_max_degps", R::above(0.0, 1800.0)),
        ("mc_yawrate_max_degps", R::above(0.0, 1800.0)),
        ("imu_dgyro_cutoff_hz", R::above(0.0, 1000.0)),
        ("com_of_loss_t_s", R::above(0.0, 60.0)),
        ("offboard_stream_max_age_s", R::above(0.0, 10.0)),
        ("com_disarm_land_s", R::closed(0.0, 60.0)),
        ("com_disarm_prflt_s", R::closed(0.0, 600.0)),
        ("lndmc_trig_time_s", R::above(0.0, 10.0)),
        ("lndmc_z_vel_max_mps", R::above(0.0, 10.0)),
        ("lndmc_xy_vel_max_mps", R::above(0.0, 10.0)),
        ("lndmc_rot_max_degps", R::above(0.0, 360.0)),
        ("mpc_tko_ramp_t_s", R::closed(0.0, 10.0)),
        ("mpc_tko_speed_mps", R::above(0.0, 5.0)),
        ("mpc_tiltmax_lnd_deg", R::open(0.0, 90.0)),
        ("com_spoolup_time_s", R::closed(0.0, 30.0)),
        ("mis_takeoff_alt_m", R::above(0.0, 80.0)),
        ("nav_mc_alt_rad_m", R::above(0.0, 10.0)),
        ("nav_acc_rad_m", R::above(0.0, 200.0)),
        ("mpc_xy_cruise_mps", R::above(0.0, 20.0)),
        ("mpc_acc_hor_mps2", R::above(0.0, 15.0)),
        ("mpc_z_v_auto_up_mps", R::above(0.0, 8.0)),
        ("rtl_return_alt_m", R::closed(0.0, 150.0)),
        ("rtl_cone_ang_deg", R::closed(0.0, 89.0)),
        ("preflight_align_s", R::closed(0.0, 120.0)),
    ] {
        add(&format!("sim.px4.{key}"), r);
    }
    // Wind: 30 m/s is a storm no multicopter flies in.
    add("sim.wind.mean_ned_mps", R::closed(-30.0, 30.0));
    add("sim.wind.gust_sigma_mps", R::closed(0.0, 15.0));
    add("sim.wind.gust_length_m", R::above(0.0, 2000.0));

    add("scenario.start_height_m", R::closed(0.3, 120.0));
    add("scenario.start_offset_m", R::closed(0.0, 1000.0));
    add("scenario.start_yaw_deg", R::closed(-360.0, 360.0));
    add("scenario.pad_yaw_deg", R::closed(-360.0, 360.0));
    add("scenario.pad_velocity_ne_mps", R::closed(-10.0, 10.0));
    add("scenario.pad_speed_mps", R::closed(0.0, 20.0));
    add("scenario.pad_heading_deg", R::closed(-360.0, 360.0));
    add("scenario.pad_circle_radius_m", R::above(0.0, 1000.0));
    add("scenario.pad_accel_mps2", R::above(0.0, 20.0));
    add("scenario.pad_go_s", R::closed(0.0, 3600.0));
    add("scenario.pad_stop_s", R::closed(0.0, 3600.0));
    add("scenario.wind_speed_mps", R::closed(0.0, 30.0));
    add("scenario.gust_sigma_mps", R::closed(0.0, 15.0));
    add("scenario.gust_length_m", R::above(0.0, 2000.0));
    add("scenario.timeout_s", R::above(0.0, 3600.0));
    t
}

/// The range of `key`, if it has one.
pub(crate) fn range_of(key: &str) -> Option<Range> {
    RANGES.iter().find(|(k, _)| k == key).map(|(_, r)| *r)
}

/// A numeric setting found in a config: its full key (`a.b[2]` for an array element), the
/// key its range is under, and its value.
#[derive(Debug, Clone)]
pub struct Setting {
    pub key: String,
    pub range_key: String,
    pub value: f64,
}

/// Every numeric setting of `value` (a config as TOML), in file order.
pub fn settings(value: &toml::Value) -> Vec<Setting> {
    let mut out = Vec::new();
    walk(value, "", &mut out);
    out
}

fn walk(value: &toml::Value, key: &str, out: &mut Vec<Setting>) {
    let number = |v: &toml::Value| match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(f) => Some(*f),
        _ => None,
    };
    match value {
        toml::Value::Table(table) => {
            for (k, v) in table {
                let sub = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                walk(v, &sub, out);
            }
        }
        toml::Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                if let Some(v) = number(item) {
                    out.push(Setting {
                        key: format!("{key}[{i}]"),
                        range_key: key.to_string(),
                        value: v,
                    });
                } else {
                    walk(item, &format!("{key}[{i}]"), out);
                }
            }
        }
        other => {
            if let Some(v) = number(other) {
                out.push(Setting {
                    key: key.to_string(),
                    range_key: key.to_string(),
                    value: v,
                });
            }
        }
    }
}

/// Checks every numeric setting of `value` against its range; the error names the first one
/// outside its range with the range. A setting without a range must still be finite.
pub fn check(value: &toml::Value) -> Result<()> {
    for s in settings(value) {
        match range_of(&s.range_key) {
            Some(range) if !range.contains(s.value) => {
                bail!("{} = {} must be within {range}", s.key, Number(s.value))
            }
            None if !s.value.is_finite() => {
                bail!("{} = {} must be finite", s.key, Number(s.value))
            }
            _ => {}
        }
    }
    Ok(())
}

/// Numeric settings of `value` that have no range (and are not exempt): what the table misses.
pub fn unranged(value: &toml::Value) -> Vec<String> {
    settings(value)
        .into_iter()
        .filter(|s| range_of(&s.range_key).is_none())
        .filter(|s| {
            !UNRANGED_TABLES
                .iter()
                .any(|t| s.key.starts_with(&format!("{t}.")))
        })
        .map(|s| s.key)
        .collect()
}
