//! Message types that flow through the touchdown pipeline.
//!
//! Plain data, units in every name (`_px`, `_deg`, `_ns`, `_mps`). Time is `t_ns`: monotonic
//! nanoseconds from the frame's capture (sim time in simulation), never the wall clock.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Pixel layout of a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
#[repr(u32)]
pub enum PixelFormat {
    /// One byte per pixel, luminance.
    Gray8 = 0,
    /// Three bytes per pixel, R, G, B.
    Rgb8 = 1,
    /// Three bytes per pixel, B, G, R (OpenCV's order).
    Bgr8 = 2,
}

impl PixelFormat {
    /// Bytes that one pixel occupies.
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
        }
    }
}

/// Wraps `angle_deg` into `[-symmetry_deg/2, symmetry_deg/2)`.
///
/// A pad that looks the same after a rotation by `symmetry_deg` (90° for a square) has its
/// angle defined only modulo that. Angles already in range are returned bit-for-bit unchanged.
/// A non-finite angle is returned as is; a `symmetry_deg` that is not finite and positive
/// means "no symmetry" and also returns the angle unchanged.
pub fn wrap_angle_deg(angle_deg: f64, symmetry_deg: f64) -> f64 {
    if !angle_deg.is_finite() || !symmetry_deg.is_finite() || symmetry_deg <= 0.0 {
        return angle_deg;
    }
    let half = 0.5 * symmetry_deg;
    if (-half..half).contains(&angle_deg) {
        return angle_deg;
    }
    let mut wrapped = (angle_deg + half).rem_euclid(symmetry_deg) - half;
    // rem_euclid can round up to exactly `symmetry_deg` for tiny negative inputs.
    if wrapped >= half {
        wrapped -= symmetry_deg;
    }
    if wrapped < -half {
        wrapped += symmetry_deg;
    }
    wrapped
}

/// A point in image coordinates: origin top-left, x right, y down, pixels.
pub type PointPx = [f64; 2];

/// Where the detector found the pad in one frame.
///
/// `corners_px` keep the template's identity: template top-left, top-right, bottom-right,
/// bottom-left, wherever they land in the image (they are never re-sorted).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PadObservation {
    /// Capture time of the frame.
    pub t_ns: u64,
    /// The template's centre mapped through the homography.
    pub centre_px: PointPx,
    /// Template corners TL, TR, BR, BL mapped through the homography.
    pub corners_px: [PointPx; 4],
    /// Mean length of the top and bottom edges (the paper's w).
    pub width_px: f64,
    /// Mean length of the left and right edges (the paper's h).
    pub height_px: f64,
    /// Angle of the bottom edge (BL → BR) to the image x axis, wrapped by the pad's symmetry.
    pub theta_deg: f64,
    /// RANSAC inliers behind the homography.
    pub inliers: u32,
}

impl PadObservation {
    /// The measurement vector the tracker uses: `[xc, yc, w, h, θ]`.
    pub fn measurement(&self) -> [f64; 5] {
        [
            self.centre_px[0],
            self.centre_px[1],
            self.width_px,
            self.height_px,
            self.theta_deg,
        ]
    }
}

/// How much the tracker currently trusts its estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum TrackStatus {
    /// No estimate yet: waiting for a first valid observation.
    Uninitialised,
    /// The last frame was corrected by a detection that passed the gate.
    Locked,
    /// Predicting without detections, within the coast time.
    Coasting,
    /// No detection for longer than the coast time: the estimate is not to be used.
    Lost,
}

/// The tracker's estimate of the pad after one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrackState {
    /// Time of the frame this estimate belongs to.
    pub t_ns: u64,
    pub status: TrackStatus,
    pub centre_px: PointPx,
    pub width_px: f64,
    pub height_px: f64,
    pub theta_deg: f64,
    /// Rates of the five measured quantities: px/s, px/s, px/s, px/s, deg/s.
    pub velocity: [f64; 5],
    /// Diagonal of the state covariance (same order as the state).
    pub covariance_diag: [f64; 10],
    /// Time since the last accepted detection (0 when Locked).
    pub since_detection_ns: u64,
    /// Normalised innovation squared of the last update (None if there was no detection).
    pub nis: Option<f64>,
}

/// A pinhole camera looking along body +z (down), as the config describes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CameraModel {
    pub width_px: u32,
    pub height_px: u32,
    /// Horizontal field of view, radians. `fx = (W/2) / tan(hfov/2)`; square pixels.
    pub hfov_rad: f64,
    /// Frame rate the pipeline is tuned for, Hz.
    pub rate_hz: f64,
    /// Rotation of the camera about its optical axis relative to the body, degrees: 0 means
    /// image up is body forward and image right is body right.
    pub mount_yaw_deg: f64,
    /// Where the camera sits relative to the vehicle's centre, body frame (forward, right), m.
    pub mount_offset_m: [f64; 2],
}

impl Default for CameraModel {
    /// The paper's camera: 640 × 480, hfov 2.0 rad, 10 Hz, centred, image up = forward.
    fn default() -> Self {
        Self {
            width_px: 640,
            height_px: 480,
            hfov_rad: 2.0,
            rate_hz: 10.0,
            mount_yaw_deg: 0.0,
            mount_offset_m: [0.0, 0.0],
        }
    }
}

impl CameraModel {
    /// Focal length in pixels (fx = fy).
    pub fn focal_px(&self) -> f64 {
        (self.width_px as f64 / 2.0) / (self.hfov_rad / 2.0).tan()
    }
    /// Camera → body rotation (row major). Camera frame: x right in the image, y down, z along
    /// the optical axis; the camera looks along body +z (down). With `mount_yaw_deg = 0` image
    /// right is body right and image up is body forward: camera x = body y, camera y = −body
    /// x, camera z = body z. The mount yaw turns that about body z.
    pub fn camera_to_body(&self) -> [[f64; 3]; 3] {
        let (s, c) = self.mount_yaw_deg.to_radians().sin_cos();
        // Rz(ψ) · [[0, −1, 0], [1, 0, 0], [0, 0, 1]]
        [[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 1.0]]
    }

    /// Principal point: the image centre in the pixel-centre convention.
    pub fn principal_point_px(&self) -> PointPx {
        [
            (self.width_px as f64 - 1.0) / 2.0,
            (self.height_px as f64 - 1.0) / 2.0,
        ]
    }
}

/// PX4's / MAVLink's landed state (EXTENDED_SYS_STATE).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LandedState {
    Unknown,
    OnGround,
    InAir,
    Takeoff,
    Landing,
}

/// What the flight controller tells the pipeline, with the time it was received.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Telemetry {
    pub t_ns: u64,
    /// A heartbeat arrived recently enough.
    pub link_ok: bool,
    pub armed: bool,
    /// The FCU is in the mode that accepts our setpoints (PX4 OFFBOARD, ArduPilot GUIDED).
    pub offboard: bool,
    pub landed: LandedState,
    /// Height above the ground from the FCU (rangefinder or local position), None when the
    /// FCU has no usable height.
    pub height_m: Option<f64>,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// The vehicle's velocity in the body frame (FRD), m/s, when the FCU reports it
    /// (LOCAL_POSITION_NED rotated by the attitude).
    pub velocity_body_mps: Option<[f64; 3]>,
    /// The vehicle's position in the FCU's local NED frame (LOCAL_POSITION_NED), m, when fresh.
    /// Its origin is where the estimator started, normally the take-off point: −z is the
    /// height above that point, a second opinion beside the rangefinder and the pad's size.
    #[serde(default)]
    pub position_ned_m: Option<[f64; 3]>,
    /// The FCU flies its own landing (PX4 AUTO.LAND or AUTO.PRECLAND, ArduPilot LAND).
    #[serde(default)]
    pub fcu_landing: bool,
}

impl Default for Telemetry {
    fn default() -> Self {
        Self {
            t_ns: 0,
            link_ok: false,
            armed: false,
            offboard: false,
            landed: LandedState::Unknown,
            height_m: None,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
            velocity_body_mps: None,
            position_ned_m: None,
            fcu_landing: false,
        }
    }
}

impl Telemetry {
    /// Height above the FCU's local origin (−z of its local position), m, when fresh.
    pub fn height_local_m(&self) -> Option<f64> {
        self.position_ned_m.map(|p| -p[2])
    }
}

/// Velocities in the body frame (FRD): forward, right, down, and yaw rate (positive turns
/// clockwise seen from above). MAVLink's MAV_FRAME_BODY_NED as PX4 ≥ 1.12 and ArduPilot read it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct VelocityCommand {
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub vz_mps: f64,
    pub yaw_rate_radps: f64,
}

/// What the pipeline asks of the flight controller after one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Command {
    /// Send nothing: the pilot or the FCU has control.
    None,
    /// Stream this velocity setpoint.
    Velocity(VelocityCommand),
    /// Switch the FCU to its own landing (MAV_CMD_NAV_LAND).
    Land,
    /// Switch the FCU to hold position (PX4 AUTO.LOITER, ArduPilot LOITER/BRAKE).
    Hold,
    /// Switch the FCU to return to launch.
    ReturnToLaunch,
}

impl Command {
    /// Zero velocity: hold position through the offboard stream.
    pub const STOP: Command = Command::Velocity(VelocityCommand {
        vx_mps: 0.0,
        vy_mps: 0.0,
        vz_mps: 0.0,
        yaw_rate_radps: 0.0,
    });
}

/// The phases of a landing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Engaged, waiting for a steady track of the pad.
    #[default]
    Idle,
    /// Centring over the pad at constant height.
    Acquire,
    /// Centred and aligned: holding until it is steady.
    Align,
    /// Descending while keeping centred.
    Descend,
    /// Below the final height: committed to touch down without needing the pad.
    Final,
    /// On the ground.
    Landed,
    /// The track is coasting: holding position, waiting for the pad to come back.
    Hold,
    /// The pad is lost (or was never locked): going to the search height to find it again.
    Search,
    /// Gave up: the configured abort action was sent.
    Aborted,
    /// The link is lost or the pilot took over: commanding nothing.
    Yielded,
}

/// A phase change, with why and when.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PhaseEvent {
    pub t_ns: u64,
    pub from: Phase,
    pub to: Phase,
    pub reason: String,
}
