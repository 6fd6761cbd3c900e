//! Message types that flow through the touchdown pipeline.
//!
//! Plain data, units in every name (`_px`, `_deg`, `_ns`, `_mps`). Time is `t_ns`: monotonic
//! nanoseconds from the frame's capture (sim time in simulation), never the wall clock.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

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

/// A camera looking along body +z (down), as the config describes it: a pinhole with, when
/// calibrated, its own intrinsics and Brown–Conrady lens distortion.
///
/// The pipeline works in the *ideal* image: the pinhole image with the same intrinsics and no
/// distortion. The detector undistorts its keypoints into it, the renderer renders through
/// the distortion out of it, and everything downstream (tracker, controller, LANDING_TARGET)
/// reads rays from it with [`CameraModel::ray_of_ideal_px`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CameraModel {
    pub width_px: u32,
    pub height_px: u32,
    /// Horizontal field of view, radians. Without calibrated intrinsics `fx = fy = (W/2) /
    /// tan(hfov/2)`; square pixels.
    pub hfov_rad: f64,
    /// Calibrated focal lengths, px (`touchdown calibrate` writes them). When set they
    /// replace the focal length derived from `hfov_rad`; set both or neither.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fx_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fy_px: Option<f64>,
    /// Calibrated principal point, px (pixel-centre convention: the first pixel's centre is
    /// 0). Without it the image centre, `((W − 1)/2, (H − 1)/2)`; set both or neither.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cx_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cy_px: Option<f64>,
    /// Brown–Conrady lens distortion in OpenCV's order: radial k1, k2, tangential p1, p2,
    /// radial k3. All zero is the ideal pinhole (and is not written out, so a pinhole's
    /// records read as they did before lenses).
    #[serde(skip_serializing_if = "is_pinhole")]
    pub distortion: [f64; 5],
    /// Frame rate the pipeline is tuned for, Hz.
    pub rate_hz: f64,
    /// Rotation of the camera about its optical axis relative to the body, degrees: 0 means
    /// image up is body forward and image right is body right.
    pub mount_yaw_deg: f64,
    /// Where the camera sits relative to the vehicle's centre, body frame (forward, right), m.
    pub mount_offset_m: [f64; 2],
}

impl Default for CameraModel {
    /// The paper's camera: 640 × 480, hfov 2.0 rad, no distortion, 10 Hz, centred, image up =
    /// forward.
    fn default() -> Self {
        Self {
            width_px: 640,
            height_px: 480,
            hfov_rad: 2.0,
            fx_px: None,
            fy_px: None,
            cx_px: None,
            cy_px: None,
            distortion: [0.0; 5],
            rate_hz: 10.0,
            mount_yaw_deg: 0.0,
            mount_offset_m: [0.0, 0.0],
        }
    }
}

fn is_pinhole(distortion: &[f64; 5]) -> bool {
    distortion.iter().all(|&k| k == 0.0)
}

/// Why a camera model cannot be used, naming its key (within `[camera]`).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModelError {
    pub field: &'static str,
    pub reason: String,
}

impl std::fmt::Display for CameraModelError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.field, self.reason)
    }
}

impl std::error::Error for CameraModelError {}

/// Newton steps allowed to undistort one point; it converges in 3–6 for real lenses.
const UNDISTORT_MAX_STEPS: usize = 30;
/// Undistortion is converged when the point distorts back to within this, normalised units
/// (about 1e-7 px for a 500 px focal length).
const UNDISTORT_TOLERANCE: f64 = 1e-10;

impl CameraModel {
    /// The focal length that `hfov_rad` gives, px.
    fn hfov_focal_px(&self) -> f64 {
        (self.width_px as f64 / 2.0) / (self.hfov_rad / 2.0).tan()
    }

    /// Horizontal focal length, px.
    pub fn focal_x_px(&self) -> f64 {
        self.fx_px.unwrap_or_else(|| self.hfov_focal_px())
    }

    /// Vertical focal length, px.
    pub fn focal_y_px(&self) -> f64 {
        self.fy_px.unwrap_or_else(|| self.hfov_focal_px())
    }

    /// Mean focal length, px: for sizes that are not along one image axis (a pad's side at
    /// any heading). Calibrated cameras differ by well under 1 % between the axes.
    pub fn focal_mean_px(&self) -> f64 {
        0.5 * (self.focal_x_px() + self.focal_y_px())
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

    /// Principal point, px: calibrated, or the image centre in the pixel-centre convention.
    pub fn principal_point_px(&self) -> PointPx {
        [
            self.cx_px.unwrap_or((self.width_px as f64 - 1.0) / 2.0),
            self.cy_px.unwrap_or((self.height_px as f64 - 1.0) / 2.0),
        ]
    }

    /// Whether the lens has any distortion.
    pub fn is_distorted(&self) -> bool {
        self.distortion.iter().any(|&k| k != 0.0)
    }

    /// The ray of an ideal-image pixel in the camera frame, with z = 1: `K⁻¹ · (x, y, 1)`.
    pub fn ray_of_ideal_px(&self, p: PointPx) -> [f64; 3] {
        let [cx, cy] = self.principal_point_px();
        [
            (p[0] - cx) / self.focal_x_px(),
            (p[1] - cy) / self.focal_y_px(),
            1.0,
        ]
    }

    /// The ideal-image pixel of a camera-frame ray (z > 0).
    pub fn ideal_px_of_ray(&self, ray: [f64; 3]) -> PointPx {
        let [cx, cy] = self.principal_point_px();
        [
            self.focal_x_px() * ray[0] / ray[2] + cx,
            self.focal_y_px() * ray[1] / ray[2] + cy,
        ]
    }

    /// Distorts normalised ideal coordinates (x/z, y/z) as the lens does, and gives the
    /// Jacobian ∂distorted/∂ideal (row major).
    pub fn distort_normalised(&self, p: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let [x, y] = p;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d radial / d r2
        let radial_r2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let j = [
            [
                radial + 2.0 * x * x * radial_r2 + 2.0 * p1 * y + 6.0 * p2 * x,
                2.0 * x * y * radial_r2 + 2.0 * p1 * x + 2.0 * p2 * y,
            ],
            [
                2.0 * x * y * radial_r2 + 2.0 * p1 * x + 2.0 * p2 * y,
                radial + 2.0 * y * y * radial_r2 + 6.0 * p1 * y + 2.0 * p2 * x,
            ],
        ];
        ([xd, yd], j)
    }

    /// Where an ideal-image pixel lands in the camera's (distorted) image.
    pub fn distort_px(&self, ideal: PointPx) -> PointPx {
        if !self.is_distorted() {
            return ideal;
        }
        let ray = self.ray_of_ideal_px(ideal);
        let ([xd, yd], _) = self.distort_normalised([ray[0], ray[1]]);
        self.ideal_px_of_ray([xd, yd, 1.0])
    }

    /// The largest normalised radius of an ideal point the lens shows: that of the image
    /// corner farthest out once undistorted (infinite for a pinhole). Beyond it the
    /// distortion polynomial may fold back into the image, so an ideal point there is out of
    /// view, not where [`CameraModel::distort_px`] would put it.
    pub fn max_ideal_radius(&self) -> f64 {
        if !self.is_distorted() {
            return f64::INFINITY;
        }
        let (w, h) = (self.width_px as f64, self.height_px as f64);
        [
            [-0.5, -0.5],
            [w - 0.5, -0.5],
            [w - 0.5, h - 0.5],
            [-0.5, h - 0.5],
        ]
        .iter()
        .filter_map(|&p| {
            let r = self.ray_of_ideal_px(p);
            self.undistort_normalised([r[0], r[1]])
        })
        .map(|p| p[0].hypot(p[1]))
        .fold(0.0, f64::max)
    }

    /// Where an ideal-image pixel appears in the camera's image, or None when it lies beyond
    /// what the lens shows (`max_ideal_radius`, passed in so that callers compute it once).
    pub fn image_px_of_ideal(&self, ideal: PointPx, max_ideal_radius: f64) -> Option<PointPx> {
        let ray = self.ray_of_ideal_px(ideal);
        (ray[0].hypot(ray[1]) <= max_ideal_radius).then(|| self.distort_px(ideal))
    }

    /// The ideal-image pixel of a camera-image pixel (Newton's method on the distortion), or
    /// None where it does not converge (outside the region the model is valid in).
    pub fn undistort_px(&self, distorted: PointPx) -> Option<PointPx> {
        if !self.is_distorted() {
            return Some(distorted);
        }
        let target = self.ray_of_ideal_px(distorted);
        let target = [target[0], target[1]];
        let p = self.undistort_normalised(target)?;
        Some(self.ideal_px_of_ray([p[0], p[1], 1.0]))
    }

    /// The ideal normalised coordinates that distort to `target`, or None.
    pub fn undistort_normalised(&self, target: [f64; 2]) -> Option<[f64; 2]> {
        let mut p = target;
        for _ in 0..UNDISTORT_MAX_STEPS {
            let (d, j) = self.distort_normalised(p);
            let e = [d[0] - target[0], d[1] - target[1]];
            if e[0].abs() < UNDISTORT_TOLERANCE && e[1].abs() < UNDISTORT_TOLERANCE {
                return Some(p);
            }
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !(det.is_finite() && det > 0.0) {
                return None;
            }
            // Newton step −J⁻¹·e, at most halving the distance to the centre per step so
            // that a strong barrel lens does not throw the iterate past its fold.
            let step = [
                (j[1][1] * e[0] - j[0][1] * e[1]) / det,
                (j[0][0] * e[1] - j[1][0] * e[0]) / det,
            ];
            let limit = 0.5 * (p[0] * p[0] + p[1] * p[1]).sqrt().max(1e-3);
            let norm = (step[0] * step[0] + step[1] * step[1]).sqrt();
            let s = if norm > limit { limit / norm } else { 1.0 };
            p = [p[0] - s * step[0], p[1] - s * step[1]];
        }
        None
    }

    /// Checks what the config cannot type-check: intrinsics that are set in pairs, positive and
    /// inside the image, and a distortion that stays invertible over the whole image (the lens
    /// model folds over beyond some radius for strong barrel coefficients; a fold inside the
    /// image would send two pixels to one ray).
    pub fn validate(&self) -> Result<(), CameraModelError> {
        let bad = |field: &'static str, reason: String| Err(CameraModelError { field, reason });
        if self.fx_px.is_some() != self.fy_px.is_some() {
            return bad(
                "fx_px",
                "and fy_px must be set together (a calibration gives both)".into(),
            );
        }
        if self.cx_px.is_some() != self.cy_px.is_some() {
            return bad(
                "cx_px",
                "and cy_px must be set together (a calibration gives both)".into(),
            );
        }
        for (field, v) in [("fx_px", self.fx_px), ("fy_px", self.fy_px)] {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                return bad(field, format!("= {v} must be a positive focal length"));
            }
        }
        let (w, h) = (self.width_px as f64, self.height_px as f64);
        for (field, v, size) in [("cx_px", self.cx_px, w), ("cy_px", self.cy_px, h)] {
            if let Some(v) = v
                && !(v.is_finite() && v > -0.5 && v < size - 0.5)
            {
                return bad(
                    field,
                    format!(
                        "= {v} must lie inside the {}x{} image",
                        self.width_px, self.height_px
                    ),
                );
            }
        }
        if let Some(i) = self.distortion.iter().position(|k| !k.is_finite()) {
            return bad("distortion", format!("coefficient {i} must be finite"));
        }
        if !self.is_distorted() {
            return Ok(());
        }
        // Every border pixel (and so, the map being continuous, the whole image) must undistort,
        // and the lens must not fold anywhere on the way from the centre to it.
        const STEPS: usize = 64;
        let (x1, y1) = (w - 0.5, h - 0.5);
        let border = (0..=STEPS).flat_map(|i| {
            let s = i as f64 / STEPS as f64;
            [
                [-0.5 + s * w, -0.5],
                [-0.5 + s * w, y1],
                [-0.5, -0.5 + s * h],
                [x1, -0.5 + s * h],
            ]
        });
        let coefficients = self.distortion;
        for p in border {
            let fold = || {
                bad(
                    "distortion",
                    format!(
                        "{coefficients:?} is not invertible inside the {}x{} image: the lens \
                         model folds over before pixel ({:.0}, {:.0})",
                        self.width_px, self.height_px, p[0], p[1]
                    ),
                )
            };
            let ray = self.ray_of_ideal_px(p);
            let Some(ideal) = self.undistort_normalised([ray[0], ray[1]]) else {
                return fold();
            };
            for k in 1..=32 {
                let s = k as f64 / 32.0;
                let (_, j) = self.distort_normalised([s * ideal[0], s * ideal[1]]);
                let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
                // The radial derivative along the ray must stay positive too (det > 0 alone
                // misses a fold where both eigenvalues turn negative).
                let radial = j[0][0] * ideal[0] * ideal[0]
                    + (j[0][1] + j[1][0]) * ideal[0] * ideal[1]
                    + j[1][1] * ideal[1] * ideal[1];
                if !(det > 0.0 && radial > 0.0) {
                    return fold();
                }
            }
        }
        Ok(())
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

/// What the daemon publishes on the events topic.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DaemonEvent {
    Phase(PhaseEvent),
    Link { what: String },
}

/// The ground truth of one rendered frame, for scoring and logs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Truth {
    pub t_ns: u64,
    pub sequence: u64,
    /// The pad fully in view.
    pub in_view: bool,
    /// The pad's centre in the image, px.
    pub centre_px: [f64; 2],
    /// Body origin, NED, m.
    pub position_ned_m: [f64; 3],
    pub velocity_ned_mps: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub pad_centre_ned_m: [f64; 2],
    pub pad_yaw_rad: f64,
    /// Wind at the vehicle, NED, m/s.
    pub wind_ned_mps: [f64; 3],
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wide_angle() -> CameraModel {
        CameraModel {
            hfov_rad: 1.9,
            fx_px: Some(400.0),
            fy_px: Some(401.5),
            cx_px: Some(322.0),
            cy_px: Some(236.5),
            distortion: [-0.3, 0.09, 0.001, -0.0005, -0.01],
            ..CameraModel::default()
        }
    }

    #[test]
    fn undistort_inverts_distort_over_the_whole_image() {
        let cam = wide_angle();
        cam.validate().unwrap();
        let mut worst = 0.0f64;
        for y in (0..480).step_by(16).chain([479]) {
            for x in (0..640).step_by(16).chain([639]) {
                let d = [x as f64, y as f64];
                let ideal = cam.undistort_px(d).unwrap();
                let back = cam.distort_px(ideal);
                worst = worst.max((back[0] - d[0]).hypot(back[1] - d[1]));
            }
        }
        assert!(worst < 1e-6, "round trip off by {worst} px");
        // Barrel: a corner's ideal pixel lies farther out than the pixel itself.
        let corner = cam.undistort_px([0.0, 0.0]).unwrap();
        assert!(corner[0] < -20.0 && corner[1] < -20.0, "{corner:?}");
    }

    #[test]
    fn an_ideal_point_beyond_the_lens_is_out_of_view_not_folded_back() {
        let cam = wide_angle();
        let r = cam.max_ideal_radius();
        // The image corner's ideal point is the farthest the lens shows.
        let corner = cam.undistort_px([-0.5, -0.5]).unwrap();
        assert!(cam.image_px_of_ideal(corner, r).is_some());
        // 1000 px out the polynomial would put the point back near the centre.
        let far = [
            cam.principal_point_px()[0] + 1000.0,
            cam.principal_point_px()[1],
        ];
        let folded = cam.distort_px(far);
        assert!((0.0..640.0).contains(&folded[0]), "{folded:?}");
        assert_eq!(cam.image_px_of_ideal(far, r), None);
        assert_eq!(CameraModel::default().max_ideal_radius(), f64::INFINITY);
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let cam = wide_angle();
        let p = [0.41, -0.27];
        let (_, j) = cam.distort_normalised(p);
        let h = 1e-6;
        for (axis, column) in [[h, 0.0], [0.0, h]].iter().enumerate() {
            let (a, _) = cam.distort_normalised([p[0] + column[0], p[1] + column[1]]);
            let (b, _) = cam.distort_normalised([p[0] - column[0], p[1] - column[1]]);
            for row in 0..2 {
                let numeric = (a[row] - b[row]) / (2.0 * h);
                assert!((numeric - j[row][axis]).abs() < 1e-6, "J[{row}][{axis}]");
            }
        }
    }

    #[test]
    fn the_ideal_pinhole_is_untouched_and_uses_the_hfov() {
        let cam = CameraModel::default();
        assert!(!cam.is_distorted());
        assert_eq!(cam.distort_px([3.0, 4.0]), [3.0, 4.0]);
        assert_eq!(cam.undistort_px([3.0, 4.0]), Some([3.0, 4.0]));
        assert!((cam.focal_x_px() - 320.0 / 1f64.tan()).abs() < 1e-9);
        assert_eq!(cam.principal_point_px(), [319.5, 239.5]);
        let ray = cam.ray_of_ideal_px([400.0, 100.0]);
        let back = cam.ideal_px_of_ray(ray);
        assert!((back[0] - 400.0).abs() < 1e-9 && (back[1] - 100.0).abs() < 1e-9);
    }

    #[test]
    fn a_lens_that_folds_inside_the_image_is_rejected_with_the_reason() {
        // k1 = −0.6 with no higher terms folds at r = 1/√(3·0.6) ≈ 0.75, inside a 640 px
        // image at fx 400 (the corners are at r ≈ 1.0).
        let cam = CameraModel {
            distortion: [-0.6, 0.0, 0.0, 0.0, 0.0],
            ..wide_angle()
        };
        let err = cam.validate().unwrap_err();
        assert_eq!(err.field, "distortion");
        assert!(err.reason.contains("not invertible"), "{err}");
        // The same lens on a narrow crop never reaches its fold.
        let narrow = CameraModel {
            fx_px: Some(1200.0),
            fy_px: Some(1200.0),
            ..cam
        };
        narrow.validate().unwrap();
    }

    #[test]
    fn intrinsics_come_in_pairs_inside_the_image() {
        let half = CameraModel {
            fy_px: None,
            ..wide_angle()
        };
        assert_eq!(half.validate().unwrap_err().field, "fx_px");
        let outside = CameraModel {
            cx_px: Some(700.0),
            ..wide_angle()
        };
        let err = outside.validate().unwrap_err();
        assert_eq!(err.field, "cx_px");
        assert!(err.reason.contains("640x480"), "{err}");
        let negative = CameraModel {
            fx_px: Some(-3.0),
            ..wide_angle()
        };
        assert_eq!(negative.validate().unwrap_err().field, "fx_px");
    }
}
