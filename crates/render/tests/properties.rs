//! Properties over random poses: rendering never fails for a valid view and is repeatable;
//! the ground truth obeys projective geometry.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::{CameraModel, PointPx};
use proptest::prelude::*;
use render::{GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler};

fn small_renderer() -> Renderer {
    let camera = CameraModel {
        width_px: 64,
        height_px: 48,
        ..CameraModel::default()
    };
    let pad = GrayImage::new(64, 64, detect::pad::render_default_pad(64)).unwrap();
    let config = RenderConfig {
        ground_tile_px: 64,
        motion_blur: true,
        motion_blur_samples: 3,
        ..RenderConfig::default()
    };
    Renderer::new(camera, &pad, 0.9, config).unwrap()
}

/// Intersection of the lines a–c and b–d.
fn diagonals_cross(a: PointPx, b: PointPx, c: PointPx, d: PointPx) -> PointPx {
    let (r, s) = ([c[0] - a[0], c[1] - a[1]], [d[0] - b[0], d[1] - b[1]]);
    let det = r[0] * s[1] - r[1] * s[0];
    let t = ((b[0] - a[0]) * s[1] - (b[1] - a[1]) * s[0]) / det;
    [a[0] + t * r[0], a[1] + t * r[1]]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn any_valid_view_renders_repeatably(
        north in -100.0..100.0f64,
        east in -100.0..100.0f64,
        down in -60.0..2.0f64,
        roll in -3.2..3.2f64,
        pitch in -1.6..1.6f64,
        yaw in -7.0..7.0f64,
        pad_yaw in -7.0..7.0f64,
        speed in -5.0..5.0f64,
        rate in -3.0..3.0f64,
        frame in 0u64..1000,
        extra_stride in 0usize..9,
    ) {
        let mut r = small_renderer();
        let view = View {
            camera_position_ned_m: [north, east, down],
            body_to_ned: body_to_ned_from_euler(roll, pitch, yaw),
            pad_centre_ned_m: [north * 0.9, east * 1.1],
            pad_yaw_rad: pad_yaw,
            velocity_ned_mps: [speed, -speed, 0.3 * speed],
            angular_rate_body_radps: [rate, -0.5 * rate, 0.7 * rate],
        };
        let stride = 64 + extra_stride;
        let mut a = vec![7u8; stride * 48];
        let mut b = vec![9u8; stride * 48];
        let truth = r.render(&view, frame, &mut a, stride).unwrap();
        r.render(&view, frame, &mut b, stride).unwrap();
        for y in 0..48 {
            prop_assert_eq!(&a[y * stride..y * stride + 64], &b[y * stride..y * stride + 64]);
        }
        prop_assert_eq!(truth, r.ground_truth(&view));
    }

    #[test]
    fn pad_centre_is_where_the_diagonals_cross(
        north in -3.0..3.0f64,
        east in -3.0..3.0f64,
        height in 0.5..20.0f64,
        roll in -0.4..0.4f64,
        pitch in -0.4..0.4f64,
        yaw in -3.2..3.2f64,
        pad_yaw in -3.2..3.2f64,
    ) {
        let r = small_renderer();
        let view = View {
            camera_position_ned_m: [north, east, -height],
            body_to_ned: body_to_ned_from_euler(roll, pitch, yaw),
            pad_centre_ned_m: [0.0, 0.0],
            pad_yaw_rad: pad_yaw,
            velocity_ned_mps: [0.0; 3],
            angular_rate_body_radps: [0.0; 3],
        };
        let gt = r.ground_truth(&view);
        // Corners behind the camera have no image position to check.
        let camera = *r.camera();
        let in_front = render::pad_corners_ned_m([0.0, 0.0], pad_yaw, r.pad_side_m())
            .iter()
            .all(|c| render::project_point_px(&camera, &view, [c[0], c[1], 0.0]).is_some());
        if !in_front {
            return Ok(());
        }
        let [tl, tr, br, bl] = gt.corners_px;
        let cross = diagonals_cross(tl, tr, br, bl);
        let scale = gt.width_px.max(1.0);
        prop_assert!(
            (cross[0] - gt.centre_px[0]).hypot(cross[1] - gt.centre_px[1]) < 1e-6 * scale,
            "centre {:?}, diagonals cross at {:?}", gt.centre_px, cross
        );
        // Projected corners keep the template's turning direction (not mirrored).
        let turn = (tr[0] - tl[0]) * (br[1] - tr[1]) - (tr[1] - tl[1]) * (br[0] - tr[0]);
        prop_assert!(turn > 0.0);
    }
}
