//! Poses, the pad's corners, and projecting them into the camera.

use msgs::{CameraModel, PointPx, wrap_angle_deg};
use serde::{Deserialize, Serialize};

use crate::RenderError;

/// 3 × 3 matrix, row major.
pub type Mat3 = [[f64; 3]; 3];

/// What the camera sees from where: one instant of the vehicle's flight over the pad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct View {
    /// The camera's position, NED, m (the caller adds the mount offset to the vehicle's).
    pub camera_position_ned_m: [f64; 3],
    /// Vehicle attitude, row major: `v_ned = R · v_body`.
    pub body_to_ned: Mat3,
    /// Pad centre on the ground (north, east), m.
    pub pad_centre_ned_m: [f64; 2],
    /// Pad orientation: the template's "up" points along (cos ψ, sin ψ) in (north, east) and
    /// its "right" along (−sin ψ, cos ψ), rad.
    pub pad_yaw_rad: f64,
    /// Camera velocity, NED, m/s (motion blur only).
    pub velocity_ned_mps: [f64; 3],
    /// Body angular rate (roll, pitch, yaw rates about body x, y, z), rad/s (motion blur only).
    pub angular_rate_body_radps: [f64; 3],
}

impl View {
    /// A level, motionless vehicle at `camera_position_ned_m` heading `yaw_rad` (clockwise
    /// from north seen from above), over a pad at the origin with yaw 0.
    pub fn level(camera_position_ned_m: [f64; 3], yaw_rad: f64) -> Self {
        Self {
            camera_position_ned_m,
            body_to_ned: body_to_ned_from_euler(0.0, 0.0, yaw_rad),
            pad_centre_ned_m: [0.0, 0.0],
            pad_yaw_rad: 0.0,
            velocity_ned_mps: [0.0; 3],
            angular_rate_body_radps: [0.0; 3],
        }
    }

    /// Checks that every value is finite and `body_to_ned` is a rotation (orthonormal within
    /// 1e-3, determinant +1).
    pub fn validate(&self) -> Result<(), RenderError> {
        let finite = |field: &'static str, values: &[f64]| {
            if values.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(RenderError::View {
                    field,
                    reason: format!("must be finite, got {values:?}"),
                })
            }
        };
        finite("camera_position_ned_m", &self.camera_position_ned_m)?;
        finite("body_to_ned", self.body_to_ned.as_flattened())?;
        finite("pad_centre_ned_m", &self.pad_centre_ned_m)?;
        finite("pad_yaw_rad", &[self.pad_yaw_rad])?;
        finite("velocity_ned_mps", &self.velocity_ned_mps)?;
        finite("angular_rate_body_radps", &self.angular_rate_body_radps)?;
        let r = &self.body_to_ned;
        let rtr = mat_mul(&transpose(r), r);
        let off = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| (rtr[i][j] - f64::from(u8::from(i == j))).abs())
            .fold(0.0, f64::max);
        if off > 1e-3 || det(r) < 0.0 {
            return Err(RenderError::View {
                field: "body_to_ned",
                reason: format!("is not a rotation matrix (|RᵀR − I| = {off:.2e}): {r:?}"),
            });
        }
        Ok(())
    }
}

/// Aerospace Z-Y-X Euler angles to a body → NED rotation: `R = Rz(yaw) · Ry(pitch) · Rx(roll)`.
/// Yaw turns clockwise seen from above (north towards east), pitch raises the nose, roll lowers
/// the right side.
pub fn body_to_ned_from_euler(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Mat3 {
    let (sr, cr) = roll_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let (sy, cy) = yaw_rad.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// Where the pad is in the image, exactly, for one view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// The pad's corners in template order (TL, TR, BR, BL) projected into the ideal image
    /// (the pinhole with the camera's intrinsics, no distortion: where the detector reports
    /// them), pixel centre convention; may lie outside the frame. Meaningless for a corner behind the
    /// camera (then `in_view` is false).
    pub corners_px: [PointPx; 4],
    /// The pad centre projected.
    pub centre_px: PointPx,
    /// All four corners are in front of the camera and inside the camera's image (through
    /// the lens; edges at −0.5 and size − 0.5).
    pub in_view: bool,
    /// Mean length of the top and bottom edges, px (as the detector computes it).
    pub width_px: f64,
    /// Mean length of the left and right edges, px.
    pub height_px: f64,
    /// Angle of the bottom edge (BL → BR) to the image x axis, `atan2(dy, dx)` in degrees,
    /// wrapped with `wrap_angle_deg(_, 90.0)`.
    pub theta_deg: f64,
}

pub(crate) fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

pub(crate) fn transpose(a: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

pub(crate) fn mat_vec(a: &Mat3, v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

fn det(a: &Mat3) -> f64 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

/// Rotation by the rotation vector `w` (axis × angle, rad), Rodrigues' formula.
pub(crate) fn rotation_from_vector(w: [f64; 3]) -> Mat3 {
    let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    if angle < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = w.map(|c| c / angle);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [
            c + k[0] * k[0] * t,
            k[0] * k[1] * t - k[2] * s,
            k[0] * k[2] * t + k[1] * s,
        ],
        [
            k[1] * k[0] * t + k[2] * s,
            c + k[1] * k[1] * t,
            k[1] * k[2] * t - k[0] * s,
        ],
        [
            k[2] * k[0] * t - k[1] * s,
            k[2] * k[1] * t + k[0] * s,
            c + k[2] * k[2] * t,
        ],
    ]
}

/// The pad's corners on the ground (north, east), template order TL, TR, BR, BL.
pub fn pad_corners_ned_m(centre_ned_m: [f64; 2], yaw_rad: f64, side_m: f64) -> [[f64; 2]; 4] {
    let (s, c) = yaw_rad.sin_cos();
    let up = [c, s];
    let right = [-s, c];
    let h = 0.5 * side_m;
    let at = |a: f64, b: f64| {
        [
            centre_ned_m[0] + h * (a * up[0] + b * right[0]),
            centre_ned_m[1] + h * (a * up[1] + b * right[1]),
        ]
    };
    [at(1.0, -1.0), at(1.0, 1.0), at(-1.0, 1.0), at(-1.0, -1.0)]
}

/// A camera at one pose: projects NED points to ideal-image pixels, and through the lens.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    /// NED → camera rotation.
    ned_to_camera: Mat3,
    position_ned_m: [f64; 3],
    camera: CameraModel,
    /// Normalised radius of the ideal image's farthest point that the lens still shows
    /// (infinite for a pinhole): beyond it the distortion polynomial folds back into the
    /// image, so an ideal point there is out of view, not where the polynomial puts it.
    max_ideal_radius: f64,
}

impl Projector {
    pub(crate) fn new(camera: &CameraModel, position_ned_m: [f64; 3], body_to_ned: &Mat3) -> Self {
        let camera_to_ned = mat_mul(body_to_ned, &camera.camera_to_body());
        Self {
            ned_to_camera: transpose(&camera_to_ned),
            position_ned_m,
            camera: *camera,
            max_ideal_radius: camera.max_ideal_radius(),
        }
    }

    /// The ideal-image pixel of a NED point and whether it is in front of the camera.
    pub(crate) fn project(&self, p_ned_m: [f64; 3]) -> (PointPx, bool) {
        let d = std::array::from_fn(|i| p_ned_m[i] - self.position_ned_m[i]);
        let c = mat_vec(&self.ned_to_camera, d);
        (self.camera.ideal_px_of_ray(c), c[2] > 0.0)
    }

    /// Where a NED point appears in the camera's own (distorted) image, or None when the lens
    /// does not show it (behind the camera, or beyond the ideal image the lens covers).
    pub(crate) fn project_image(&self, p_ned_m: [f64; 3]) -> Option<PointPx> {
        let (ideal, in_front) = self.project(p_ned_m);
        in_front
            .then(|| self.camera.image_px_of_ideal(ideal, self.max_ideal_radius))
            .flatten()
    }
}

fn dist(a: PointPx, b: PointPx) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The ground truth of `view` for a pad of `pad_side_m`.
pub(crate) fn ground_truth(camera: &CameraModel, pad_side_m: f64, view: &View) -> GroundTruth {
    let projector = Projector::new(camera, view.camera_position_ned_m, &view.body_to_ned);
    let corners_ned = pad_corners_ned_m(view.pad_centre_ned_m, view.pad_yaw_rad, pad_side_m);
    let mut in_view = true;
    let (w, h) = (camera.width_px as f64, camera.height_px as f64);
    let corners_px = corners_ned.map(|c| {
        let (px, in_front) = projector.project([c[0], c[1], 0.0]);
        // In view is in the camera's own image: through the lens.
        let inside = projector
            .project_image([c[0], c[1], 0.0])
            .is_some_and(|image| {
                (-0.5..=w - 0.5).contains(&image[0]) && (-0.5..=h - 0.5).contains(&image[1])
            });
        in_view &= in_front && inside;
        px
    });
    let (centre_px, _) =
        projector.project([view.pad_centre_ned_m[0], view.pad_centre_ned_m[1], 0.0]);
    let [tl, tr, br, bl] = corners_px;
    GroundTruth {
        corners_px,
        centre_px,
        in_view,
        width_px: 0.5 * (dist(tl, tr) + dist(bl, br)),
        height_px: 0.5 * (dist(tl, bl) + dist(tr, br)),
        theta_deg: wrap_angle_deg((br[1] - bl[1]).atan2(br[0] - bl[0]).to_degrees(), 90.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_yaw_turns_north_to_east() {
        let r = body_to_ned_from_euler(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let fwd = mat_vec(&r, [1.0, 0.0, 0.0]);
        assert!((fwd[0]).abs() < 1e-12 && (fwd[1] - 1.0).abs() < 1e-12);
        // Pitch up: the nose (body x) points up, i.e. negative down.
        let r = body_to_ned_from_euler(0.0, 0.3, 0.0);
        assert!(mat_vec(&r, [1.0, 0.0, 0.0])[2] < 0.0);
        // Roll right: the right side (body y) points down.
        let r = body_to_ned_from_euler(0.3, 0.0, 0.0);
        assert!(mat_vec(&r, [0.0, 1.0, 0.0])[2] > 0.0);
    }

    #[test]
    fn rodrigues_matches_euler_about_z() {
        let a = rotation_from_vector([0.0, 0.0, 0.4]);
        let b = body_to_ned_from_euler(0.0, 0.0, 0.4);
        for i in 0..3 {
            for j in 0..3 {
                assert!((a[i][j] - b[i][j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn nadir_view_sees_pad_upright() {
        let camera = CameraModel::default();
        let gt = ground_truth(&camera, 1.0, &View::level([0.0, 0.0, -2.0], 0.0));
        let [tl, tr, br, bl] = gt.corners_px;
        assert!(tl[0] < tr[0] && tl[1] < bl[1] && br[0] > bl[0] && br[1] > tr[1]);
        let c = camera.principal_point_px();
        assert!((gt.centre_px[0] - c[0]).abs() < 1e-9 && (gt.centre_px[1] - c[1]).abs() < 1e-9);
        let expected = camera.focal_x_px() * 1.0 / 2.0;
        assert!((gt.width_px - expected).abs() < 1e-9 && (gt.height_px - expected).abs() < 1e-9);
        assert!(gt.in_view && gt.theta_deg.abs() < 1e-9);
    }
}
