//! The telemetry cache: the last message of each kind the flight controller sent, with the
//! instant it arrived, and the pipeline's [`msgs::Telemetry`] made from it.

use std::time::{Duration, Instant};

use msgs::LandedState;
use serde::{Deserialize, Serialize};

use crate::config::Autopilot;
use crate::modes::{self, MODE_FLAG_SAFETY_ARMED};

/// A value with the instant it was received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timestamped<T> {
    /// When the message carrying `value` arrived.
    pub received: Instant,
    pub value: T,
}

impl<T> Timestamped<T> {
    /// Age of the value at `now` (zero if `now` is earlier).
    pub fn age(&self, now: Instant) -> Duration {
        now.saturating_duration_since(self.received)
    }
}

/// HEARTBEAT of the flight controller, raw values kept (they may be newer than our dialect).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    pub custom_mode: u32,
    /// MAV_TYPE.
    pub vehicle_type: u8,
    /// MAV_AUTOPILOT (12 = PX4, 3 = ArduPilot).
    pub autopilot: u8,
    /// MAV_MODE_FLAG bits.
    pub base_mode: u8,
    /// MAV_STATE.
    pub system_status: u8,
    pub mavlink_version: u8,
}

impl Heartbeat {
    /// MAV_MODE_FLAG_SAFETY_ARMED is set.
    pub fn armed(&self) -> bool {
        self.base_mode & MODE_FLAG_SAFETY_ARMED != 0
    }

    /// The flight mode's name on `autopilot`.
    pub fn mode_name(&self, autopilot: Autopilot) -> String {
        modes::mode_name(autopilot, self.custom_mode)
    }
}

/// ATTITUDE: Euler angles (body FRD relative to NED) and body rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Attitude {
    pub time_boot_ms: u32,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub rollspeed_radps: f64,
    pub pitchspeed_radps: f64,
    pub yawspeed_radps: f64,
}

/// LOCAL_POSITION_NED: position and velocity in the local NED frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalPosition {
    pub time_boot_ms: u32,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub vz_mps: f64,
}

/// EXTENDED_SYS_STATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExtendedSysState {
    /// MAV_VTOL_STATE.
    pub vtol_state: u8,
    pub landed_state: LandedState,
}

/// SYS_STATUS: battery and link health (unknown values as `None`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SysStatus {
    /// MAV_SYS_STATUS_SENSOR bits.
    pub sensors_present: u32,
    pub sensors_enabled: u32,
    pub sensors_health: u32,
    /// CPU load, 0..=100 %.
    pub load_pct: f64,
    pub battery_voltage_v: Option<f64>,
    pub battery_current_a: Option<f64>,
    pub battery_remaining_pct: Option<u8>,
    /// Dropped packets on all links, %.
    pub drop_rate_comm_pct: f64,
}

/// DISTANCE_SENSOR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DistanceSensor {
    pub time_boot_ms: u32,
    pub min_distance_m: f64,
    pub max_distance_m: f64,
    pub current_distance_m: f64,
    /// MAV_DISTANCE_SENSOR.
    pub sensor_type: u8,
    pub id: u8,
    /// MAV_SENSOR_ORIENTATION (25 = PITCH_270, looking down).
    pub orientation: u8,
}

/// MAV_SENSOR_ROTATION_PITCH_270: a rangefinder that looks down.
pub const SENSOR_ORIENTATION_DOWNWARD: u8 = 25;

impl DistanceSensor {
    /// The reading if it lies within the sensor's range.
    pub fn in_range_m(&self) -> Option<f64> {
        let d = self.current_distance_m;
        (d >= self.min_distance_m && d <= self.max_distance_m).then_some(d)
    }
}

/// The last message of each kind from the flight controller (target system and component).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TelemetryCache {
    pub heartbeat: Option<Timestamped<Heartbeat>>,
    pub attitude: Option<Timestamped<Attitude>>,
    pub local_position: Option<Timestamped<LocalPosition>>,
    pub extended_sys_state: Option<Timestamped<ExtendedSysState>>,
    pub sys_status: Option<Timestamped<SysStatus>>,
    /// The last downward-looking DISTANCE_SENSOR (other orientations are not a height).
    pub distance_sensor: Option<Timestamped<DistanceSensor>>,
    /// When the last message of any kind from the flight controller arrived.
    pub last_message: Option<Instant>,
}

fn fresh<T: Copy>(v: &Option<Timestamped<T>>, now: Instant, max_age: Duration) -> Option<T> {
    v.as_ref()
        .filter(|t| t.age(now) <= max_age)
        .map(|t| t.value)
}

/// Rotates a NED vector into the body FRD frame of ZYX Euler angles (roll, pitch, yaw).
pub fn ned_to_body(v_ned: [f64; 3], roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> [f64; 3] {
    let (sr, cr) = roll_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let (sy, cy) = yaw_rad.sin_cos();
    // R (body → NED) = Rz(yaw) Ry(pitch) Rx(roll); body = Rᵀ · ned.
    let r = [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ];
    let mut out = [0.0; 3];
    for (j, o) in out.iter_mut().enumerate() {
        *o = (0..3).map(|i| r[i][j] * v_ned[i]).sum();
    }
    out
}

/// Freshness limits for [`TelemetryCache::to_telemetry`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Freshness {
    /// A message younger than this (and a heartbeat younger than `heartbeat_timeout`) means
    /// the link is up.
    pub link_timeout: Duration,
    pub heartbeat_timeout: Duration,
    /// Attitude, position and rangefinder older than this are not used.
    pub telemetry_timeout: Duration,
}

impl TelemetryCache {
    /// Whether the flight controller is heard: any message within `link_timeout` and a
    /// heartbeat within `heartbeat_timeout`.
    pub fn link_ok(&self, now: Instant, limits: Freshness) -> bool {
        self.silence(now, limits).is_none()
    }

    /// How long the flight controller has been silent past its limit, when it has: the
    /// messages' silence if they stopped, else the heartbeats'. None while it is heard.
    pub fn silence(&self, now: Instant, limits: Freshness) -> Option<Duration> {
        let (Some(hb), Some(last)) = (self.heartbeat.as_ref(), self.last_message) else {
            return Some(Duration::MAX);
        };
        let quiet = now.saturating_duration_since(last);
        if quiet > limits.link_timeout {
            return Some(quiet);
        }
        let hb_age = hb.age(now);
        (hb_age > limits.heartbeat_timeout).then_some(hb_age)
    }

    /// When the link will count as lost if nothing more arrives.
    pub fn loss_deadline(&self, limits: Freshness) -> Option<Instant> {
        let hb = self.heartbeat.as_ref()?;
        let last = self.last_message?;
        Some((last + limits.link_timeout).min(hb.received + limits.heartbeat_timeout))
    }

    /// The pipeline's view at `now`, stamped `t_ns`.
    ///
    /// - `link_ok`: a message younger than `link_timeout` and a heartbeat younger than
    ///   `heartbeat_timeout` ([`TelemetryCache::link_ok`]);
    /// - `armed`: the last heartbeat's armed flag;
    /// - `offboard`: link up and the last heartbeat in the setpoint mode (PX4 OFFBOARD,
    ///   ArduPilot GUIDED);
    /// - `landed`: EXTENDED_SYS_STATE (Unknown if never received);
    /// - `height_m`: a fresh downward DISTANCE_SENSOR reading within its min/max;
    /// - roll/pitch/yaw: the last ATTITUDE (zeros before the first);
    /// - `velocity_body_mps`: fresh LOCAL_POSITION_NED velocity rotated into body FRD by a
    ///   fresh ATTITUDE;
    /// - `position_ned_m`: fresh LOCAL_POSITION_NED position;
    /// - `fcu_landing`: link up and the last heartbeat in the autopilot's landing mode.
    ///
    /// `autopilot` is the firmware the link flies (None until a heartbeat said which, or when
    /// it is refused): without it no mode counts as offboard or landing.
    pub fn to_telemetry(
        &self,
        autopilot: Option<Autopilot>,
        t_ns: u64,
        now: Instant,
        limits: Freshness,
    ) -> msgs::Telemetry {
        let heartbeat = self.heartbeat.as_ref();
        let link_ok = self.link_ok(now, limits);
        let attitude = self.attitude.as_ref().map(|a| a.value);
        let fresh_attitude = fresh(&self.attitude, now, limits.telemetry_timeout);
        let position = fresh(&self.local_position, now, limits.telemetry_timeout);
        let mode = heartbeat.filter(|_| link_ok).map(|h| h.value.custom_mode);
        let in_mode = |test: fn(Autopilot, u32) -> bool| match (autopilot, mode) {
            (Some(a), Some(m)) => test(a, m),
            _ => false,
        };
        let velocity_body_mps = match (position, fresh_attitude) {
            (Some(p), Some(a)) => Some(ned_to_body(
                [p.vx_mps, p.vy_mps, p.vz_mps],
                a.roll_rad,
                a.pitch_rad,
                a.yaw_rad,
            )),
            _ => None,
        };
        msgs::Telemetry {
            t_ns,
            link_ok,
            armed: heartbeat.is_some_and(|h| h.value.armed()),
            offboard: in_mode(modes::is_setpoint_mode),
            landed: self
                .extended_sys_state
                .as_ref()
                .map_or(LandedState::Unknown, |s| s.value.landed_state),
            height_m: fresh(&self.distance_sensor, now, limits.telemetry_timeout)
                .and_then(|d| d.in_range_m()),
            roll_rad: attitude.map_or(0.0, |a| a.roll_rad),
            pitch_rad: attitude.map_or(0.0, |a| a.pitch_rad),
            yaw_rad: attitude.map_or(0.0, |a| a.yaw_rad),
            velocity_body_mps,
            position_ned_m: position.map(|p| [p.x_m, p.y_m, p.z_m]),
            fcu_landing: in_mode(modes::is_landing_mode),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn ned_to_body_rotations() {
        // Heading east: NED north velocity is to the body's left.
        let v = ned_to_body([1.0, 0.0, 0.0], 0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!(close(v, [0.0, -1.0, 0.0]), "{v:?}");
        // Pitched up 90°: body x points up, so NED down is body -x.
        let v = ned_to_body([0.0, 0.0, 1.0], 0.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert!(close(v, [-1.0, 0.0, 0.0]), "{v:?}");
        // Rolled right 90°: body y points down, so NED down is body +y.
        let v = ned_to_body([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        assert!(close(v, [0.0, 1.0, 0.0]), "{v:?}");
        // Length is preserved for any attitude.
        let v = ned_to_body([1.0, -2.0, 0.5], 0.3, -0.2, 2.0);
        let n: f64 = v.iter().map(|x| x * x).sum();
        assert!((n - 5.25).abs() < 1e-9);
    }

    #[test]
    fn snapshot_freshness() {
        let t0 = Instant::now();
        let limits = Freshness {
            link_timeout: Duration::from_millis(1500),
            heartbeat_timeout: Duration::from_millis(3500),
            telemetry_timeout: Duration::from_millis(500),
        };
        let mut c = TelemetryCache::default();
        let s = c.to_telemetry(Some(Autopilot::Px4), 5, t0, limits);
        assert!(!s.link_ok && !s.offboard && s.landed == LandedState::Unknown);
        assert_eq!(s.height_m, None);
        c.heartbeat = Some(Timestamped {
            received: t0,
            value: Heartbeat {
                custom_mode: 6 << 16,
                vehicle_type: 2,
                autopilot: 12,
                base_mode: 129,
                system_status: 4,
                mavlink_version: 3,
            },
        });
        c.last_message = Some(t0);
        c.distance_sensor = Some(Timestamped {
            received: t0,
            value: DistanceSensor {
                time_boot_ms: 0,
                min_distance_m: 0.1,
                max_distance_m: 10.0,
                current_distance_m: 2.5,
                sensor_type: 0,
                id: 0,
                orientation: SENSOR_ORIENTATION_DOWNWARD,
            },
        });
        let s = c.to_telemetry(
            Some(Autopilot::Px4),
            5,
            t0 + Duration::from_millis(100),
            limits,
        );
        assert!(s.link_ok && s.armed && s.offboard);
        assert_eq!(s.height_m, Some(2.5));
        assert_eq!(s.t_ns, 5);
        let later = t0 + Duration::from_millis(1000);
        let s = c.to_telemetry(Some(Autopilot::Px4), 5, later, limits);
        assert!(s.link_ok);
        assert_eq!(s.height_m, None, "stale rangefinder");
        let s = c.to_telemetry(Some(Autopilot::Px4), 5, t0 + Duration::from_secs(2), limits);
        assert!(!s.link_ok && !s.offboard && s.armed);
        // Messages still flowing but no heartbeat for longer than its own limit: lost too.
        c.last_message = Some(t0 + Duration::from_secs(3));
        let at = |ms| {
            c.to_telemetry(
                Some(Autopilot::Px4),
                5,
                t0 + Duration::from_millis(ms),
                limits,
            )
        };
        assert!(at(3400).link_ok, "a heartbeat 3.4 s old, messages flowing");
        assert!(!at(3600).link_ok, "no heartbeat for 3.6 s");
        let s = c.to_telemetry(Some(Autopilot::ArduPilot), 5, t0, limits);
        assert!(!s.offboard, "6<<16 is not GUIDED");
    }
}
