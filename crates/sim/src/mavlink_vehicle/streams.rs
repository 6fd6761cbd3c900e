//! Telemetry streams at PX4's onboard-mode rates, and the commands that change them.

use super::*;

/// PX4's Earth radius for the local ↔ global projection (`CONSTANTS_RADIUS_OF_EARTH`), m.
pub(super) const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// The telemetry streams (PX4's onboard-mode defaults, `mavlink_main.cpp`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Stream {
    Heartbeat,
    SysStatus,
    ExtendedSysState,
    Attitude,
    AttitudeQuaternion,
    LocalPositionNed,
    GlobalPositionInt,
    Altitude,
    DistanceSensor,
    HomePosition,
}

pub(super) const STREAMS: [Stream; 10] = [
    Stream::Heartbeat,
    Stream::SysStatus,
    Stream::ExtendedSysState,
    Stream::Attitude,
    Stream::AttitudeQuaternion,
    Stream::LocalPositionNed,
    Stream::GlobalPositionInt,
    Stream::Altitude,
    Stream::DistanceSensor,
    Stream::HomePosition,
];

impl Stream {
    pub(super) fn msg_id(self) -> u32 {
        match self {
            Self::Heartbeat => mav::HEARTBEAT_DATA::ID,
            Self::SysStatus => mav::SYS_STATUS_DATA::ID,
            Self::ExtendedSysState => mav::EXTENDED_SYS_STATE_DATA::ID,
            Self::Attitude => mav::ATTITUDE_DATA::ID,
            Self::AttitudeQuaternion => mav::ATTITUDE_QUATERNION_DATA::ID,
            Self::LocalPositionNed => mav::LOCAL_POSITION_NED_DATA::ID,
            Self::GlobalPositionInt => mav::GLOBAL_POSITION_INT_DATA::ID,
            Self::Altitude => mav::ALTITUDE_DATA::ID,
            Self::DistanceSensor => mav::DISTANCE_SENSOR_DATA::ID,
            Self::HomePosition => mav::HOME_POSITION_DATA::ID,
        }
    }

    /// PX4's rate on the onboard link, Hz.
    pub(super) fn default_rate_hz(self) -> f64 {
        match self {
            Self::Heartbeat => 1.0,
            Self::SysStatus => 5.0,
            Self::ExtendedSysState => 5.0,
            Self::Attitude => 100.0,
            Self::AttitudeQuaternion => 50.0,
            Self::LocalPositionNed => 30.0,
            Self::GlobalPositionInt => 50.0,
            Self::Altitude => 10.0,
            Self::DistanceSensor => 10.0,
            Self::HomePosition => 0.5,
        }
    }

    pub(super) fn default_interval_ns(self) -> u64 {
        (1e9 / self.default_rate_hz()).round() as u64
    }

    pub(super) fn of_msg_id(id: u32) -> Option<Self> {
        STREAMS.into_iter().find(|s| s.msg_id() == id)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct StreamState {
    /// `None`: disabled.
    pub(super) interval_ns: Option<u64>,
    pub(super) next_due_ns: u64,
}

/// PX4's map projection (azimuthal equidistant, `MapProjection::reproject`): local north/east
/// around home → latitude/longitude, degrees.
pub(super) fn local_to_global(
    home_lat_deg: f64,
    home_lon_deg: f64,
    north_m: f64,
    east_m: f64,
) -> (f64, f64) {
    let lat0 = home_lat_deg.to_radians();
    let lon0 = home_lon_deg.to_radians();
    let x = north_m / EARTH_RADIUS_M;
    let y = east_m / EARTH_RADIUS_M;
    let c = x.hypot(y);
    if c <= 0.0 || !c.is_finite() {
        return (home_lat_deg, home_lon_deg);
    }
    let (sin_c, cos_c) = c.sin_cos();
    let (sin_lat0, cos_lat0) = lat0.sin_cos();
    let lat = (cos_c * sin_lat0 + x * sin_c * cos_lat0 / c).asin();
    let lon = lon0 + (y * sin_c).atan2(c * cos_lat0 * cos_c - x * sin_lat0 * sin_c);
    let lon_deg = (lon.to_degrees() + 180.0).rem_euclid(360.0) - 180.0;
    (lat.to_degrees(), lon_deg)
}

/// PX4's map projection the other way (`MapProjection::project`): latitude/longitude,
/// degrees → local north/east around home, m.
pub(super) fn global_to_local(
    home_lat_deg: f64,
    home_lon_deg: f64,
    lat_deg: f64,
    lon_deg: f64,
) -> (f64, f64) {
    let (lat0, lon0) = (home_lat_deg.to_radians(), home_lon_deg.to_radians());
    let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
    let (sin_lat0, cos_lat0) = lat0.sin_cos();
    let (sin_lat, cos_lat) = lat.sin_cos();
    let cos_d_lon = (lon - lon0).cos();
    let arg = (sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_d_lon).clamp(-1.0, 1.0);
    let c = arg.acos();
    let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
    (
        k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_d_lon) * EARTH_RADIUS_M,
        k * cos_lat * (lon - lon0).sin() * EARTH_RADIUS_M,
    )
}

/// ZYX Euler angles → quaternion (w, x, y, z), body → NED.
pub(super) fn euler_to_quat(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

pub(super) fn time_boot_ms(t_ns: u64) -> u32 {
    // MAVLink's time_boot_ms wraps after 49.7 days.
    (t_ns / 1_000_000) as u32
}

pub(super) fn landed_state(l: LandedState) -> mav::MavLandedState {
    match l {
        LandedState::Unknown => mav::MavLandedState::MAV_LANDED_STATE_UNDEFINED,
        LandedState::OnGround => mav::MavLandedState::MAV_LANDED_STATE_ON_GROUND,
        LandedState::InAir => mav::MavLandedState::MAV_LANDED_STATE_IN_AIR,
        LandedState::Takeoff => mav::MavLandedState::MAV_LANDED_STATE_TAKEOFF,
        LandedState::Landing => mav::MavLandedState::MAV_LANDED_STATE_LANDING,
    }
}

/// The rangefinder's limits as announced in DISTANCE_SENSOR, cm (a Lidar-Lite class sensor;
/// the simulator's rangefinder itself has no limits).
pub(super) const RANGEFINDER_MIN_CM: u16 = 5;
pub(super) const RANGEFINDER_MAX_CM: u16 = 4000;

impl VehicleLink {
    pub(super) fn request_message(&mut self, sim: &Simulator, param1: f32) -> Outcome {
        let Some(id) = float_to_msg_id(param1) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param1 = {param1} is no message id"),
            );
        };
        let reply = if id == mav::AUTOPILOT_VERSION_DATA::ID {
            Some(self.autopilot_version())
        } else {
            match Stream::of_msg_id(id) {
                Some(Stream::DistanceSensor) if !sim.config().rangefinder => None,
                Some(stream) => {
                    let st = sim.state();
                    let tel = sim.telemetry();
                    Some(self.encode_stream(stream, &st, &tel, sim))
                }
                None => None,
            }
        };
        match reply {
            Some(out) => {
                let mut o = Outcome::new(CommandResult::Accepted, format!("{} follows", out.name));
                o.reply = Some(out);
                o
            }
            None => Outcome::new(
                CommandResult::Denied,
                format!("message {id} is not available from the simulated vehicle"),
            ),
        }
    }

    pub(super) fn stream_index(&self, sim: &Simulator, id: u32) -> Option<usize> {
        let stream = Stream::of_msg_id(id)?;
        if stream == Stream::DistanceSensor && !sim.config().rangefinder {
            return None;
        }
        STREAMS.iter().position(|s| *s == stream)
    }

    pub(super) fn set_message_interval(
        &mut self,
        sim: &Simulator,
        param1: f32,
        param2: f32,
    ) -> Outcome {
        let Some(id) = float_to_msg_id(param1) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param1 = {param1} is no message id"),
            );
        };
        let Some(i) = self.stream_index(sim, id) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("message {id} is not streamed by the simulated vehicle"),
            );
        };
        let interval_us = f64::from(param2);
        let (interval_ns, what) = if interval_us == -1.0 {
            (None, "disabled".to_string())
        } else if interval_us == 0.0 {
            let d = STREAMS[i].default_interval_ns();
            (Some(d), format!("default interval {} µs", d / 1000))
        } else if interval_us.is_finite() && interval_us > 0.0 {
            let ns = (interval_us * 1e3).round().max(1.0) as u64;
            (Some(ns), format!("interval {interval_us} µs"))
        } else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param2 = {param2}: use an interval in µs, -1 (off) or 0 (default)"),
            );
        };
        self.streams[i] = StreamState {
            interval_ns,
            next_due_ns: sim.time_ns(),
        };
        Outcome::new(CommandResult::Accepted, format!("message {id}: {what}"))
    }

    pub(super) fn get_message_interval(&mut self, sim: &Simulator, param1: f32) -> Outcome {
        let Some(id) = float_to_msg_id(param1) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param1 = {param1} is no message id"),
            );
        };
        // MESSAGE_INTERVAL: -1 disabled, 0 not available, > 0 the interval.
        let interval_us = match self.stream_index(sim, id) {
            Some(i) => match self.streams[i].interval_ns {
                Some(ns) => i32::try_from(ns / 1000).unwrap_or(i32::MAX),
                None => -1,
            },
            None => 0,
        };
        let Ok(message_id) = u16::try_from(id) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("message id {id} does not fit MESSAGE_INTERVAL"),
            );
        };
        let mut o = Outcome::new(
            CommandResult::Accepted,
            format!("message {id}: interval {interval_us} µs"),
        );
        o.reply = Some(Outgoing::of(&mav::MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id,
        }));
        o
    }

    pub(super) fn autopilot_version(&self) -> Outgoing {
        let caps = mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2;
        Outgoing::of(&mav::AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            // "touchdow" in ASCII, made unique per system id.
            uid: 0x746f_7563_6864_6f77 ^ u64::from(self.config.system_id),
            flight_sw_version: ANNOUNCED_PX4_VERSION,
            middleware_sw_version: 0,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: *b"tdsim\0\0\0",
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
        })
    }

    /// The current message of one stream, from the vehicle state and the telemetry.
    pub(super) fn encode_stream(
        &self,
        stream: Stream,
        st: &VehicleState,
        tel: &Telemetry,
        sim: &Simulator,
    ) -> Outgoing {
        let t_ms = time_boot_ms(st.t_ns);
        match stream {
            Stream::Heartbeat => self.encode_heartbeat(st),
            Stream::SysStatus => Self::encode_sys_status(sim),
            Stream::ExtendedSysState => Outgoing::of(&mav::EXTENDED_SYS_STATE_DATA {
                vtol_state: mav::MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: landed_state(tel.landed),
            }),
            Stream::Attitude => Self::encode_attitude(st, t_ms),
            Stream::AttitudeQuaternion => Self::encode_attitude_quaternion(st, t_ms),
            Stream::LocalPositionNed => Self::encode_local_position_ned(st, t_ms),
            Stream::GlobalPositionInt => self.encode_global_position_int(st, t_ms),
            Stream::Altitude => self.encode_altitude(st, tel),
            Stream::DistanceSensor => Self::encode_distance_sensor(st, tel, t_ms),
            Stream::HomePosition => self.encode_home_position(),
        }
    }

    /// HEARTBEAT: the PX4 mode and the armed / failsafe state.
    fn encode_heartbeat(&self, st: &VehicleState) -> Outgoing {
        let mode = self.mode_for(st);
        let mut base = MODE_FLAG_CUSTOM_MODE_ENABLED | mode.base_mode_flags();
        if st.armed {
            base |= MODE_FLAG_SAFETY_ARMED;
        }
        let system_status = if !st.armed {
            mav::MavState::MAV_STATE_STANDBY
        } else if self.failsafe {
            mav::MavState::MAV_STATE_CRITICAL
        } else {
            mav::MavState::MAV_STATE_ACTIVE
        };
        Outgoing::of(&mav::HEARTBEAT_DATA {
            custom_mode: mode.to_custom_mode(),
            mavtype: mav::MavType::MAV_TYPE_QUADROTOR,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: mav::MavModeFlag::from_bits_truncate(base),
            system_status,
            mavlink_version: 3,
        })
    }

    /// SYS_STATUS: the sensors present, enabled and healthy, and no battery.
    fn encode_sys_status(sim: &Simulator) -> Outgoing {
        use mav::MavSysStatusSensor as S;
        // Truth-fed estimator: every sensor the state needs is present and healthy.
        let mut sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG
            | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S::MAV_SYS_STATUS_SENSOR_GPS
            | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S::MAV_SYS_STATUS_AHRS;
        if sim.config().rangefinder {
            sensors |= S::MAV_SYS_STATUS_SENSOR_LASER_POSITION;
        }
        // PX4 sets the pre-arm check in `health` alone (never in present or enabled), once
        // arming would be accepted (EKF2 aligned): MAVSDK's `is_armable` reads that bit, so
        // it must agree with `Simulator::arm`.
        let mut health = sensors;
        if sim.preflight_wait_s().is_none() {
            health |= S::MAV_SYS_STATUS_PREARM_CHECK;
        }
        Outgoing::of(&mav::SYS_STATUS_DATA {
            onboard_control_sensors_present: sensors,
            onboard_control_sensors_enabled: sensors,
            onboard_control_sensors_health: health,
            load: 0,
            // No battery is simulated: "not sent" / "unknown".
            voltage_battery: u16::MAX,
            current_battery: -1,
            drop_rate_comm: 0,
            errors_comm: 0,
            errors_count1: 0,
            errors_count2: 0,
            errors_count3: 0,
            errors_count4: 0,
            battery_remaining: -1,
        })
    }

    /// ATTITUDE: Euler angles and body rates, rad and rad/s.
    fn encode_attitude(st: &VehicleState, t_ms: u32) -> Outgoing {
        let [p, q, r] = st.angular_rate_body_radps;
        Outgoing::of(&mav::ATTITUDE_DATA {
            time_boot_ms: t_ms,
            roll: st.roll_rad as f32,
            pitch: st.pitch_rad as f32,
            yaw: st.yaw_rad as f32,
            rollspeed: p as f32,
            pitchspeed: q as f32,
            yawspeed: r as f32,
        })
    }

    /// ATTITUDE_QUATERNION: the body → NED quaternion and body rates, rad/s.
    fn encode_attitude_quaternion(st: &VehicleState, t_ms: u32) -> Outgoing {
        let [p, q, r] = st.angular_rate_body_radps;
        let [w, x, y, z] = euler_to_quat(st.roll_rad, st.pitch_rad, st.yaw_rad);
        Outgoing::of(&mav::ATTITUDE_QUATERNION_DATA {
            time_boot_ms: t_ms,
            q1: w as f32,
            q2: x as f32,
            q3: y as f32,
            q4: z as f32,
            rollspeed: p as f32,
            pitchspeed: q as f32,
            yawspeed: r as f32,
        })
    }

    /// LOCAL_POSITION_NED: position, m, and velocity, m/s, around home.
    fn encode_local_position_ned(st: &VehicleState, t_ms: u32) -> Outgoing {
        let [n, e, d] = st.position_ned_m;
        let [vn, ve, vd] = st.velocity_ned_mps;
        Outgoing::of(&mav::LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x: n as f32,
            y: e as f32,
            z: d as f32,
            vx: vn as f32,
            vy: ve as f32,
            vz: vd as f32,
        })
    }

    /// GLOBAL_POSITION_INT: the local position projected around home, in MAVLink's integer units.
    fn encode_global_position_int(&self, st: &VehicleState, t_ms: u32) -> Outgoing {
        let [n, e, d] = st.position_ned_m;
        let [vn, ve, vd] = st.velocity_ned_mps;
        let c = &self.config;
        let (lat, lon) = local_to_global(c.home_lat_deg, c.home_lon_deg, n, e);
        let heading_cdeg = (st.yaw_rad.to_degrees().rem_euclid(360.0) * 100.0).round();
        Outgoing::of(&mav::GLOBAL_POSITION_INT_DATA {
            time_boot_ms: t_ms,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((c.home_alt_m - d) * 1e3).round() as i32,
            relative_alt: (-d * 1e3).round() as i32,
            vx: (vn * 100.0).round() as i16,
            vy: (ve * 100.0).round() as i16,
            vz: (vd * 100.0).round() as i16,
            hdg: (heading_cdeg as u16) % 36000,
        })
    }

    /// ALTITUDE: AMSL and local altitudes, m, and the height above the terrain if known.
    fn encode_altitude(&self, st: &VehicleState, tel: &Telemetry) -> Outgoing {
        let d = st.position_ned_m[2];
        let c = &self.config;
        let height = tel.height_m.map_or(f32::NAN, |h| h as f32);
        Outgoing::of(&mav::ALTITUDE_DATA {
            time_usec: st.t_ns / 1000,
            altitude_monotonic: (c.home_alt_m - d) as f32,
            altitude_amsl: (c.home_alt_m - d) as f32,
            altitude_local: -d as f32,
            altitude_relative: -d as f32,
            altitude_terrain: height,
            bottom_clearance: height,
        })
    }

    /// DISTANCE_SENSOR: the downward rangefinder's slant range, cm.
    fn encode_distance_sensor(st: &VehicleState, tel: &Telemetry, t_ms: u32) -> Outgoing {
        let d = st.position_ned_m[2];
        // A downward rangefinder at the centre of mass measures along body z: the
        // slant range height / cos(tilt).
        let cos_tilt = st.body_to_ned[2][2];
        let height = tel.height_m.unwrap_or(-d);
        let out_of_range = RANGEFINDER_MAX_CM + 1;
        let current = if cos_tilt > 0.1 && height.is_finite() {
            let cm = (height / cos_tilt * 100.0).round();
            if cm > f64::from(RANGEFINDER_MAX_CM) {
                out_of_range
            } else {
                cm.max(0.0) as u16
            }
        } else {
            out_of_range
        };
        Outgoing::of(&mav::DISTANCE_SENSOR_DATA {
            time_boot_ms: t_ms,
            min_distance: RANGEFINDER_MIN_CM,
            max_distance: RANGEFINDER_MAX_CM,
            current_distance: current,
            mavtype: mav::MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
            id: 0,
            orientation: mav::MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
            covariance: 0,
        })
    }

    /// HOME_POSITION: the configured home, in MAVLink's integer units.
    fn encode_home_position(&self) -> Outgoing {
        let c = &self.config;
        Outgoing::of(&mav::HOME_POSITION_DATA {
            latitude: (c.home_lat_deg * 1e7).round() as i32,
            longitude: (c.home_lon_deg * 1e7).round() as i32,
            altitude: (c.home_alt_m * 1e3).round() as i32,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            q: [1.0, 0.0, 0.0, 0.0],
            approach_x: 0.0,
            approach_y: 0.0,
            approach_z: 0.0,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, deprecated)]
mod tests {
    use super::*;

    #[test]
    fn projection_is_metric_near_home() {
        let (lat0, lon0, _) = PX4_SITL_HOME;
        let (lat, lon) = local_to_global(lat0, lon0, 100.0, 0.0);
        let north_m = (lat - lat0).to_radians() * EARTH_RADIUS_M;
        assert!((north_m - 100.0).abs() < 1e-6, "{north_m}");
        assert!((lon - lon0).abs() < 1e-12);
        let (lat, lon) = local_to_global(lat0, lon0, 0.0, 100.0);
        let east_m = (lon - lon0).to_radians() * EARTH_RADIUS_M * lat0.to_radians().cos();
        assert!((east_m - 100.0).abs() < 1e-3, "{east_m}");
        assert!((lat - lat0).abs() < 1e-8);
        assert_eq!(local_to_global(lat0, lon0, 0.0, 0.0), (lat0, lon0));
    }

    /// SYS_STATUS's pre-arm health, as MAVSDK's `is_armable` reads it.
    fn armable(sim: &Simulator) -> bool {
        let out = VehicleLink::encode_sys_status(sim);
        let status =
            mav::SYS_STATUS_DATA::deser(mavlink::MavlinkVersion::V2, &out.payload[..out.len])
                .unwrap();
        let prearm = mav::MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        assert!(
            !status.onboard_control_sensors_present.contains(prearm),
            "as PX4: health only"
        );
        status.onboard_control_sensors_health.contains(prearm)
    }

    #[test]
    fn sys_status_says_armable_exactly_when_arming_is_accepted() {
        let config = crate::SimConfig::default();
        let align_s = config.px4.preflight_align_s;
        assert!(align_s > 0.5, "the default aligns for a while: {align_s}");
        let mut sim = Simulator::new_on_ground(config, [0.0, 0.0], 0.0, 1).unwrap();
        assert!(
            !armable(&sim),
            "not armable at boot, while the estimator aligns"
        );
        assert!(sim.arm().is_err(), "and the arm is refused");
        while sim.preflight_wait_s().is_some() {
            assert!(!armable(&sim));
            sim.step(0.01);
        }
        assert!(armable(&sim), "armable once aligned");
        sim.arm().unwrap();
    }
}
