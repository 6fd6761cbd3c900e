//! `GroundTruth` is consistent with the geometry: size, angle, orientation, mount yaw.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::{CameraModel, PointPx, wrap_angle_deg};
use render::{
    GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler, pad_corners_ned_m,
    project_point_px,
};

const SIDE_M: f64 = 0.9;

fn renderer(camera: CameraModel) -> Renderer {
    let pad = GrayImage::new(512, 512, detect::pad::render_default_pad(512)).unwrap();
    let config = RenderConfig {
        ground_tile_px: 256,
        noise_sigma: 0.0,
        shot_noise: 0.0,
        vignetting: 0.0,
        ..RenderConfig::default()
    };
    Renderer::new(camera, &pad, SIDE_M, config).unwrap()
}

fn dist(a: PointPx, b: PointPx) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn theta_is_pad_yaw_minus_vehicle_yaw() {
    let r = renderer(CameraModel::default());
    // The brief's example: the vehicle turned 30° clockwise from the pad sees the pad turned
    // 30° counter-clockwise: θ = −30°.
    let gt = r.ground_truth(&View::level([0.0, 0.0, -2.0], 30f64.to_radians()));
    assert!((gt.theta_deg + 30.0).abs() < 1e-9, "θ {}", gt.theta_deg);
    for (pad_yaw, yaw) in [
        (0.0, 0.0),
        (20.0, 0.0),
        (0.0, -70.0),
        (50.0, 10.0),
        (-100.0, 33.0),
        (170.0, -170.0),
    ] {
        let mut view = View::level([0.3, -0.2, -2.5], f64::to_radians(yaw));
        view.pad_yaw_rad = f64::to_radians(pad_yaw);
        view.pad_centre_ned_m = [0.3, -0.2];
        let gt = r.ground_truth(&view);
        let expected = wrap_angle_deg(pad_yaw - yaw, 90.0);
        assert!(
            wrap_angle_deg(gt.theta_deg - expected, 90.0).abs() < 1e-9,
            "pad {pad_yaw}°, vehicle {yaw}°: θ {} expected {expected}",
            gt.theta_deg
        );
        assert!((-45.0..45.0).contains(&gt.theta_deg));
        // Straight above the centre and level: a square of f · s / h, centred.
        let side = r.camera().focal_x_px() * SIDE_M / 2.5;
        assert!((gt.width_px - side).abs() < 1e-9 && (gt.height_px - side).abs() < 1e-9);
        let c = r.camera().principal_point_px();
        assert!(dist(gt.centre_px, c) < 1e-9);
    }
}

#[test]
fn mount_yaw_turns_the_image_like_vehicle_yaw() {
    let camera = CameraModel {
        mount_yaw_deg: 20.0,
        ..CameraModel::default()
    };
    let r = renderer(camera);
    let gt = r.ground_truth(&View::level([0.0, 0.0, -2.0], 0.0));
    assert!((gt.theta_deg + 20.0).abs() < 1e-9, "θ {}", gt.theta_deg);
    let gt = r.ground_truth(&View::level([0.0, 0.0, -2.0], (-20f64).to_radians()));
    assert!(gt.theta_deg.abs() < 1e-9, "θ {}", gt.theta_deg);
}

#[test]
fn size_and_angle_follow_from_the_corners() {
    let r = renderer(CameraModel::default());
    let mut view = View::level([0.4, 0.1, -3.0], 0.5);
    view.body_to_ned = body_to_ned_from_euler(0.1, -0.15, 0.5);
    view.pad_yaw_rad = -0.3;
    let gt = r.ground_truth(&view);
    let [tl, tr, br, bl] = gt.corners_px;
    // The corners are the projections of the pad's corners on the ground.
    let corners = pad_corners_ned_m(view.pad_centre_ned_m, view.pad_yaw_rad, SIDE_M);
    for (c, px) in corners.iter().zip(gt.corners_px) {
        let p = project_point_px(r.camera(), &view, [c[0], c[1], 0.0]).unwrap();
        assert!(dist(p, px) < 1e-9);
    }
    // A point behind the camera does not project.
    assert!(project_point_px(r.camera(), &view, [0.4, 0.1, -10.0]).is_none());
    assert!((gt.width_px - 0.5 * (dist(tl, tr) + dist(bl, br))).abs() < 1e-12);
    assert!((gt.height_px - 0.5 * (dist(tl, bl) + dist(tr, br))).abs() < 1e-12);
    let theta = (br[1] - bl[1]).atan2(br[0] - bl[0]).to_degrees();
    assert!((gt.theta_deg - wrap_angle_deg(theta, 90.0)).abs() < 1e-12);
    // Tilted, the perspective makes the sides unequal but the pad stays roughly square.
    assert!(gt.in_view);
    assert!((gt.width_px / gt.height_px - 1.0).abs() < 0.3);
    // Higher up, smaller, in proportion.
    let mut high = view;
    high.camera_position_ned_m[2] = -6.0;
    let gt_high = r.ground_truth(&high);
    assert!(gt_high.width_px < 0.6 * gt.width_px && gt_high.width_px > 0.4 * gt.width_px);
}

/// The rendered image has the pad the right way round: the disc (template top left) and the
/// triangle (template top right) where the ground truth's corners say.
#[test]
fn rendered_pad_is_not_mirrored_or_turned() {
    let mut r = renderer(CameraModel::default());
    for (yaw_deg, pad_yaw_deg) in [(0.0, 0.0), (30.0, -20.0), (-70.0, 45.0), (120.0, 10.0)] {
        let mut view = View::level([0.1, 0.2, -1.8], f64::to_radians(yaw_deg));
        view.pad_yaw_rad = f64::to_radians(pad_yaw_deg);
        let (image, gt) = r.render_image(&view, 0).unwrap();
        let [tl, tr, _, bl] = gt.corners_px;
        // Level and nadir: the image of the pad is a similarity, exact with this interpolation.
        let at_pad = |u: f64, v: f64| {
            let p = [
                tl[0] + u * (tr[0] - tl[0]) + v * (bl[0] - tl[0]),
                tl[1] + u * (tr[1] - tl[1]) + v * (bl[1] - tl[1]),
            ];
            image.get(p[0].round() as u32, p[1].round() as u32).unwrap()
        };
        // Disc centre (black), the mirrored spot across the vertical axis (white), the
        // triangle's solid part (black) and its mirror across the horizontal axis (white).
        assert!(at_pad(0.27, 0.33) < 60, "yaw {yaw_deg}: disc");
        assert!(
            at_pad(0.73, 0.33) > 180,
            "yaw {yaw_deg}: no disc at the mirrored spot"
        );
        assert!(at_pad(0.78, 0.30) < 60, "yaw {yaw_deg}: triangle");
        assert!(
            at_pad(0.78, 0.70) > 180,
            "yaw {yaw_deg}: no triangle at the mirrored spot"
        );
        assert!(
            at_pad(0.73, 0.67) > 180,
            "yaw {yaw_deg}: no disc at the 180° spot"
        );
        // Bottom left is the block code, whose centre cell is black.
        assert!(at_pad(0.305, 0.695) < 60, "yaw {yaw_deg}: code centre");
    }
}
