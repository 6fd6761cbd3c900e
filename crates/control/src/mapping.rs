//! Geometry between the image and the body frame, in one place.
//!
//! Camera frame: x right in the image, y down in the image, z along the optical axis. The
//! camera looks along body +z (down). With `mount_yaw_deg = 0`, image right is body right and
//! image up is body forward, so the image is the scene seen from above with the nose up:
//! camera x = body y, camera y = −body x, camera z = body z. A mount rotated by ψ about the
//! optical axis turns that by ψ about body z.

use msgs::{CameraModel, PointPx};

/// A 3 × 3 rotation, row major.
type Mat3 = [[f64; 3]; 3];

fn mul(a: &Mat3, v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

fn transpose(a: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn matmul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Body → level rotation for roll and pitch (yaw left out: the level frame turns with the
/// vehicle's heading). FRD: roll about x (right wing down positive), then pitch about y.
pub fn body_to_level(roll_rad: f64, pitch_rad: f64) -> Mat3 {
    let (sr, cr) = roll_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]];
    let ry = [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]];
    matmul(&ry, &rx)
}

/// Where `p_px` would be if the camera were level: the image shift that comes from the
/// vehicle's own roll and pitch taken out, so that tilting to move is not read as the pad
/// moving. None for a point at or behind the level horizon, or non-finite input.
pub fn level_image_point(
    camera: &CameraModel,
    p_px: PointPx,
    roll_rad: f64,
    pitch_rad: f64,
) -> Option<PointPx> {
    if ![p_px[0], p_px[1], roll_rad, pitch_rad]
        .iter()
        .all(|v| v.is_finite())
    {
        return None;
    }
    let ray_cam = camera.ray_of_ideal_px(p_px);
    let r_bc = camera.camera_to_body();
    let ray_level = mul(&body_to_level(roll_rad, pitch_rad), mul(&r_bc, ray_cam));
    let ray_cam_level = mul(&transpose(&r_bc), ray_level);
    (ray_cam_level[2] > 1e-6).then(|| camera.ideal_px_of_ray(ray_cam_level))
}

/// A vector along the image axes (x right, y down) expressed in the body frame
/// (forward, right).
pub fn image_to_body(camera: &CameraModel, v_img: [f64; 2]) -> [f64; 2] {
    let b = mul(&camera.camera_to_body(), [v_img[0], v_img[1], 0.0]);
    [b[0], b[1]]
}

/// An offset in the ideal image (x right, y down, px) seen from `height_m`, as metres on the
/// ground along the body axes (forward, right).
pub fn image_offset_to_body_m(
    camera: &CameraModel,
    offset_px: [f64; 2],
    height_m: f64,
) -> [f64; 2] {
    let (fx, fy) = (camera.focal_x_px(), camera.focal_y_px());
    if fx == fy {
        // Rotate, then scale: as before calibrated intrinsics, bit for bit.
        return image_to_body(camera, offset_px).map(|v| v * height_m / fx);
    }
    image_to_body(
        camera,
        [
            offset_px[0] * height_m / camera.focal_x_px(),
            offset_px[1] * height_m / camera.focal_y_px(),
        ],
    )
}

/// A body-frame (forward, right) vector expressed along the image axes.
pub fn body_to_image(camera: &CameraModel, v_body: [f64; 2]) -> [f64; 2] {
    let c = mul(
        &transpose(&camera.camera_to_body()),
        [v_body[0], v_body[1], 0.0],
    );
    [c[0], c[1]]
}

/// Body → NED rotation of ZYX Euler angles (roll, pitch, yaw).
pub fn body_to_ned(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Mat3 {
    let (sy, cy) = yaw_rad.sin_cos();
    let rz = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
    matmul(&rz, &body_to_level(roll_rad, pitch_rad))
}

/// Where the ground point seen at `p_px` lies in the NED frame: the pixel's ray from the
/// camera at `camera_ned_m` (attitude roll, pitch, yaw), followed down to `height_m` below the
/// camera. None for a ray that does not point down, or non-finite input.
pub fn ground_point_ned(
    camera: &CameraModel,
    p_px: PointPx,
    attitude_rad: [f64; 3],
    camera_ned_m: [f64; 3],
    height_m: f64,
) -> Option<[f64; 3]> {
    let ray_cam = camera.ray_of_ideal_px(p_px);
    let [roll, pitch, yaw] = attitude_rad;
    let ray_ned = mul(
        &body_to_ned(roll, pitch, yaw),
        mul(&camera.camera_to_body(), ray_cam),
    );
    let scale = height_m / ray_ned[2];
    let point: [f64; 3] = std::array::from_fn(|i| camera_ned_m[i] + ray_ned[i] * scale);
    (ray_ned[2] > 1e-6 && point.iter().all(|v| v.is_finite())).then_some(point)
}

/// The camera's position in NED: the body origin plus the mount offset (forward, right)
/// turned by the attitude.
pub fn camera_position_ned(
    camera: &CameraModel,
    body_ned_m: [f64; 3],
    attitude_rad: [f64; 3],
) -> [f64; 3] {
    let [roll, pitch, yaw] = attitude_rad;
    let [fwd, right] = camera.mount_offset_m;
    let offset = mul(&body_to_ned(roll, pitch, yaw), [fwd, right, 0.0]);
    std::array::from_fn(|i| body_ned_m[i] + offset[i])
}

/// Height above the pad from its apparent size: h ≈ f · side / w (f the mean of fx and fy:
/// the pad's sides lie at any heading). None when the width is not a usable number of pixels.
pub fn vision_height_m(camera: &CameraModel, pad_side_m: f64, width_px: f64) -> Option<f64> {
    (width_px.is_finite() && width_px > 1.0 && pad_side_m > 0.0)
        .then(|| camera.focal_mean_px() * pad_side_m / width_px)
}

/// The image point the pad's centre should sit at so that the vehicle's centre (not the
/// camera) ends up over it: the principal point, shifted by the camera's mounting offset seen
/// from `height_m`.
pub fn centre_setpoint_px(camera: &CameraModel, height_m: Option<f64>) -> PointPx {
    let [cx, cy] = camera.principal_point_px();
    let [fwd, right] = camera.mount_offset_m;
    match height_m.filter(|h| h.is_finite() && *h > 0.05) {
        Some(h) if fwd != 0.0 || right != 0.0 => {
            // With the vehicle centred over the pad, the pad lies at −offset from the camera.
            let d = body_to_image(camera, [-fwd, -right]);
            [
                cx + camera.focal_x_px() * d[0] / h,
                cy + camera.focal_y_px() * d[1] / h,
            ]
        }
        _ => [cx, cy],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9
    }

    #[test]
    fn image_axes_to_body_axes() {
        let cam = CameraModel::default();
        assert!(
            close(image_to_body(&cam, [1.0, 0.0]), [0.0, 1.0]),
            "image right = body right"
        );
        assert!(
            close(image_to_body(&cam, [0.0, -1.0]), [1.0, 0.0]),
            "image up = body forward"
        );
        let turned = CameraModel {
            mount_yaw_deg: 90.0,
            ..cam
        };
        // Camera turned 90° clockwise (seen from above): image up now points body right.
        assert!(close(image_to_body(&turned, [0.0, -1.0]), [0.0, 1.0]));
        for v in [[1.0, 2.0], [-3.0, 0.5]] {
            assert!(close(body_to_image(&turned, image_to_body(&turned, v)), v));
        }
    }

    #[test]
    fn ground_points_follow_the_pixel_and_the_heading() {
        let cam = CameraModel::default();
        let c = cam.principal_point_px();
        let f = cam.focal_x_px();
        let at = |p: PointPx, yaw_deg: f64| {
            ground_point_ned(
                &cam,
                p,
                [0.0, 0.0, yaw_deg.to_radians()],
                [1.0, 2.0, -3.0],
                3.0,
            )
            .unwrap_or([f64::NAN; 3])
        };
        let below = at(c, 0.0);
        assert!((below[0] - 1.0).abs() < 1e-9 && (below[1] - 2.0).abs() < 1e-9);
        assert!(below[2].abs() < 1e-9, "on the ground: {below:?}");
        // f px above the centre at 3 m: 3 m ahead; heading east, ahead is east.
        let ahead = at([c[0], c[1] - f], 0.0);
        assert!((ahead[0] - 4.0).abs() < 1e-9 && (ahead[1] - 2.0).abs() < 1e-9);
        let east = at([c[0], c[1] - f], 90.0);
        assert!((east[0] - 1.0).abs() < 1e-9 && (east[1] - 5.0).abs() < 1e-9);
        // Pitched up 90°: the ray looks forward, never reaches the ground.
        assert!(
            ground_point_ned(&cam, c, [0.0, 1.6, 0.0], [0.0; 3], 3.0).is_none(),
            "a ray above the horizon"
        );
        let moved = CameraModel {
            mount_offset_m: [0.2, 0.0],
            ..cam
        };
        let p = camera_position_ned(&moved, [0.0; 3], [0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!(p[0].abs() < 1e-9 && (p[1] - 0.2).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn roll_right_moves_the_ground_right_in_the_image() {
        let cam = CameraModel::default();
        let c = cam.principal_point_px();
        let f = cam.focal_x_px();
        // Rolled 10° right, the point straight below shows right of centre by f·tan(10°);
        // levelling it brings it back to the centre.
        let seen = [c[0] + f * 10f64.to_radians().tan(), c[1]];
        let level = level_image_point(&cam, seen, 10f64.to_radians(), 0.0).unwrap_or([0.0; 2]);
        assert!(close(level, c), "{level:?}");
        // Pitched 10° nose up, the belly (and the camera) faces forward of the point below,
        // which shows below the centre.
        let seen = [c[0], c[1] + f * 10f64.to_radians().tan()];
        let level = level_image_point(&cam, seen, 0.0, 10f64.to_radians()).unwrap_or([0.0; 2]);
        assert!(close(level, c), "{level:?}");
        assert!(level_image_point(&cam, [f64::NAN, 0.0], 0.0, 0.0).is_none());
    }

    #[test]
    fn vision_height_from_width() {
        let cam = CameraModel::default();
        let f = cam.focal_x_px();
        assert!((f - 205.5).abs() < 0.1, "paper camera fx {f}");
        let w = f * 0.9 / 3.5;
        assert!((vision_height_m(&cam, 0.9, w).unwrap_or(0.0) - 3.5).abs() < 1e-9);
        assert!(vision_height_m(&cam, 0.9, 0.0).is_none());
        assert!(vision_height_m(&cam, 0.9, f64::NAN).is_none());
    }

    #[test]
    fn offset_camera_puts_the_vehicle_centre_over_the_pad() {
        // Camera 0.2 m forward of the centre: over the pad, the pad is 0.2 m behind the camera,
        // i.e. below the image centre.
        let cam = CameraModel {
            mount_offset_m: [0.2, 0.0],
            ..CameraModel::default()
        };
        let sp = centre_setpoint_px(&cam, Some(2.0));
        let c = cam.principal_point_px();
        assert!((sp[0] - c[0]).abs() < 1e-9);
        assert!(
            (sp[1] - (c[1] + cam.focal_x_px() * 0.2 / 2.0)).abs() < 1e-9,
            "{sp:?}"
        );
        assert_eq!(centre_setpoint_px(&cam, None), c);
    }
}
