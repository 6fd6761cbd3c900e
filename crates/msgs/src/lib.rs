//! Message types that flow through the touchdown pipeline.
//!
//! Plain data, units in every name (`_px`, `_deg`, `_ns`, `_mps`). Time is `t_ns`: monotonic
//! nanoseconds from the frame's capture (sim time in simulation), never the wall clock.

use serde::{Deserialize, Serialize};

/// Pixel layout of a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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
