//! The rendered pad's outer corners, found independently with OpenCV, land where
//! `GroundTruth` says.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use msgs::{CameraModel, PointPx};
use opencv::core::{Mat, Point, Point2f, Size, TermCriteria, Vector};
use opencv::imgproc;
use render::{GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler};

const PAD_SIDE_M: f64 = 0.9;

fn clean_config(ground_contrast: f64) -> RenderConfig {
    RenderConfig {
        ground_contrast,
        noise_sigma: 0.0,
        shot_noise: 0.0,
        vignetting: 0.0,
        ..RenderConfig::default()
    }
}

fn renderer(ground_contrast: f64) -> Renderer {
    let pad = GrayImage::new(1024, 1024, detect::pad::render_default_pad(1024)).unwrap();
    Renderer::new(
        CameraModel::default(),
        &pad,
        PAD_SIDE_M,
        clean_config(ground_contrast),
    )
    .unwrap()
}

/// The pad's outer corners in `image`, two ways: threshold the black border against the
/// (brighter) ground, take the largest outer contour, reduce it to four points; then
/// (1) refine them with cornerSubPix (in a window smaller than the border is wide), and
/// (2) fit a line to each side's sub-pixel edge points and intersect the lines.
///
/// (2) is the precise one: cornerSubPix is biased by the blurred corner and pulled about by
/// the grass texture next to it (a few tenths of a pixel), the edge fit averages over the
/// whole side.
fn find_pad_corners(image: &GrayImage, border_px: f64) -> (Vec<PointPx>, Vec<PointPx>) {
    let gray =
        Mat::new_rows_cols_with_data(image.height_px as i32, image.width_px as i32, &image.pixels)
            .unwrap();
    let mut binary = Mat::default();
    // Black border ≈ 10, ground ≥ 45 (its texture is clamped there): 27 is between.
    imgproc::threshold(&gray, &mut binary, 27.0, 255.0, imgproc::THRESH_BINARY_INV).unwrap();
    let mut contours: Vector<Vector<Point>> = Vector::new();
    imgproc::find_contours(
        &binary,
        &mut contours,
        imgproc::RETR_EXTERNAL,
        imgproc::CHAIN_APPROX_NONE,
        Point::new(0, 0),
    )
    .unwrap();
    let largest = contours
        .iter()
        .max_by(|a, b| {
            let area = |c: &Vector<Point>| imgproc::contour_area(c, false).unwrap();
            area(a).total_cmp(&area(b))
        })
        .expect("a contour");
    let perimeter = imgproc::arc_length(&largest, true).unwrap();
    let mut quad: Vector<Point> = Vector::new();
    imgproc::approx_poly_dp(&largest, &mut quad, 0.02 * perimeter, true).unwrap();
    assert_eq!(
        quad.len(),
        4,
        "the pad's outline reduces to 4 points: {quad:?}"
    );
    let rough: Vec<PointPx> = quad.iter().map(|p| [p.x as f64, p.y as f64]).collect();

    let mut corners: Vector<Point2f> = quad
        .iter()
        .map(|p| Point2f::new(p.x as f32, p.y as f32))
        .collect();
    // The window must stay clear of the border's inner (black → white) edge.
    let half = ((border_px - 2.5).floor() as i32).clamp(2, 5);
    imgproc::corner_sub_pix(
        &gray,
        &mut corners,
        Size::new(half, half),
        Size::new(-1, -1),
        TermCriteria::new(
            opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
            100,
            1e-4,
        )
        .unwrap(),
    )
    .unwrap();
    let sub_pix = corners.iter().map(|p| [p.x as f64, p.y as f64]).collect();

    let lines: Vec<Line> = (0..4)
        .map(|i| fit_edge(image, rough[i], rough[(i + 1) % 4], &rough))
        .collect();
    let fitted = (0..4)
        .map(|i| intersect(&lines[(i + 3) % 4], &lines[i]))
        .collect();
    (sub_pix, fitted)
}

/// A line `a·x + b·y = c` with (a, b) a unit normal.
struct Line {
    a: f64,
    b: f64,
    c: f64,
}

fn intersect(l: &Line, m: &Line) -> PointPx {
    let det = l.a * m.b - l.b * m.a;
    [(l.c * m.b - l.b * m.c) / det, (l.a * m.c - l.c * m.a) / det]
}

/// Sub-pixel points of the dark-to-ground edge between rough corners `p` and `q` (middle
/// 70 %), fitted with a line.
///
/// Each point comes from one scanline across the edge (a column for a flat edge, a row for a
/// steep one): with the black level `k` inside and the ground level `g` just outside, each
/// pixel's black fraction is `(g − v) / (g − k)`, and their sum along the scanline is how far
/// the black reaches: the edge position, whatever the blur.
fn fit_edge(image: &GrayImage, p: PointPx, q: PointPx, quad: &[PointPx]) -> Line {
    let at = |x: i64, y: i64| -> f64 {
        let x = x.clamp(0, image.width_px as i64 - 1) as u32;
        let y = y.clamp(0, image.height_px as i64 - 1) as u32;
        f64::from(image.get(x, y).unwrap())
    };
    let centre = [
        quad.iter().map(|c| c[0]).sum::<f64>() / 4.0,
        quad.iter().map(|c| c[1]).sum::<f64>() / 4.0,
    ];
    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
    let flat = dx.abs() >= dy.abs();
    // Along: the major axis (scanline position); across: the scan direction.
    let (along0, along1, across0, slope) = if flat {
        (p[0], q[0], p[1], dy / dx)
    } else {
        (p[1], q[1], p[0], dx / dy)
    };
    let (lo, hi) = (along0.min(along1), along0.max(along1));
    let length = hi - lo;
    let mut points = Vec::new();
    let mut s = (lo + 0.15 * length).ceil() as i64;
    while (s as f64) <= hi - 0.15 * length {
        let e_rough = across0 + (s as f64 - along0) * slope;
        // Inward sign along the scan axis.
        let centre_across = if flat { centre[1] } else { centre[0] };
        let inward = if centre_across > e_rough { 1.0 } else { -1.0 };
        let start = (e_rough + 2.0 * inward).round() as i64;
        let pixel = |k: i64| {
            let t = start - (inward as i64) * k;
            if flat { at(s, t) } else { at(t, s) }
        };
        // Scan from 2 px inside to 2 px outside; ground level from 4–5 px outside. Not
        // clamped at 0: the grass is darker or brighter than its estimate at random, clamping
        // would bias the edge outward.
        let k_level = pixel(0);
        let g_level = 0.5 * (pixel(6) + pixel(7));
        let black: f64 = (0..5)
            .map(|k| ((g_level - pixel(k)) / (g_level - k_level)).min(1.0))
            .sum();
        let edge = start as f64 + 0.5 * inward - inward * black;
        points.push(if flat {
            [s as f64, edge]
        } else {
            [edge, s as f64]
        });
        s += 1;
    }
    assert!(points.len() >= 8, "too few edge points: {}", points.len());
    // Total least squares.
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in &points {
        let (x, y) = (p[0] - mx, p[1] - my);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    // Normal = eigenvector of the smaller eigenvalue of the scatter matrix.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy); // direction of the line
    let (a, b) = (-angle.sin(), angle.cos());
    Line {
        a,
        b,
        c: a * mx + b * my,
    }
}

fn dist(a: PointPx, b: PointPx) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

struct Pose {
    height_m: f64,
    offset_ne_m: [f64; 2],
    roll_deg: f64,
    pitch_deg: f64,
    yaw_deg: f64,
    pad_yaw_deg: f64,
}

fn view_of(p: &Pose) -> View {
    View {
        camera_position_ned_m: [p.offset_ne_m[0], p.offset_ne_m[1], -p.height_m],
        body_to_ned: body_to_ned_from_euler(
            p.roll_deg.to_radians(),
            p.pitch_deg.to_radians(),
            p.yaw_deg.to_radians(),
        ),
        pad_centre_ned_m: [0.0, 0.0],
        pad_yaw_rad: p.pad_yaw_deg.to_radians(),
        velocity_ned_mps: [0.0; 3],
        angular_rate_body_radps: [0.0; 3],
    }
}

/// Flat ground: only the renderer's geometry counts, the edge fit must be exact to a few
/// hundredths of a pixel; cornerSubPix within the brief's half pixel.
#[test]
fn corners_match_on_flat_ground() {
    corners_match(0.0, 0.05, 0.5);
}

/// Grass at half contrast: the texture next to the border moves both estimates about, still
/// within half a pixel for the edge fit.
#[test]
fn corners_match_on_grass() {
    corners_match(0.5, 0.5, 1.0);
}

/// The default grass: the measurement is noisier (the grass is made to fool detectors a
/// little), but the corners still land within a pixel.
#[test]
fn corners_match_on_default_grass() {
    corners_match(1.0, 1.0, 1.5);
}

fn corners_match(contrast: f64, edge_limit_px: f64, sub_pix_limit_px: f64) {
    let mut renderer = renderer(contrast);
    let poses = [
        Pose {
            height_m: 1.5,
            offset_ne_m: [0.2, -0.1],
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
            pad_yaw_deg: 17.0,
        },
        Pose {
            height_m: 2.5,
            offset_ne_m: [-0.3, 0.4],
            roll_deg: 5.0,
            pitch_deg: -3.0,
            yaw_deg: 30.0,
            pad_yaw_deg: -25.0,
        },
        Pose {
            height_m: 4.0,
            offset_ne_m: [0.5, 0.3],
            roll_deg: -8.0,
            pitch_deg: 10.0,
            yaw_deg: -70.0,
            pad_yaw_deg: 55.0,
        },
        Pose {
            height_m: 3.0,
            offset_ne_m: [0.0, 0.0],
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
            pad_yaw_deg: 0.0,
        },
        Pose {
            height_m: 2.0,
            offset_ne_m: [-0.6, -0.5],
            roll_deg: 10.0,
            pitch_deg: 7.0,
            yaw_deg: 30.0,
            pad_yaw_deg: 8.0,
        },
        Pose {
            height_m: 3.5,
            offset_ne_m: [1.0, -0.8],
            roll_deg: -4.0,
            pitch_deg: -9.0,
            yaw_deg: -70.0,
            pad_yaw_deg: -40.0,
        },
    ];
    let mut worst: f64 = 0.0;
    for (k, pose) in poses.iter().enumerate() {
        let view = view_of(pose);
        let (image, truth) = renderer.render_image(&view, k as u64).unwrap();
        assert!(truth.in_view, "pose {k}: the pad is in view");
        let border_px = 0.1 * truth.width_px.min(truth.height_px);
        let (sub_pix, fitted) = find_pad_corners(&image, border_px);
        for (method, found, limit) in [
            ("edge fit", &fitted, edge_limit_px),
            ("cornerSubPix", &sub_pix, sub_pix_limit_px),
        ] {
            let mut used = [false; 4];
            for (c, expected) in truth.corners_px.iter().enumerate() {
                let (j, d) = found
                    .iter()
                    .enumerate()
                    .map(|(j, f)| (j, dist(*f, *expected)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                assert!(
                    !used[j],
                    "pose {k} {method}: two true corners match one found corner"
                );
                used[j] = true;
                eprintln!("pose {k} corner {c} {method}: {d:.3} px");
                if method == "edge fit" {
                    worst = worst.max(d);
                }
                assert!(
                    d < limit,
                    "pose {k} corner {c} {method}: found {:?}, expected {expected:?}, {d:.3} px off",
                    found[j]
                );
            }
        }
    }
    eprintln!("contrast {contrast}: worst edge-fit corner error {worst:.3} px");
}

#[test]
fn in_view_is_false_out_of_frame_or_behind() {
    let renderer = renderer(1.0);
    // Far to the side: outside the image.
    let mut view = View::level([0.0, 0.0, -2.0], 0.0);
    view.pad_centre_ned_m = [20.0, 0.0];
    assert!(!renderer.ground_truth(&view).in_view);
    // Half out of the frame: the centre in view, a corner outside.
    let f = renderer.camera().focal_x_px();
    let half_width_m = 2.0 * 319.5 / f;
    view.pad_centre_ned_m = [0.0, half_width_m];
    let truth = renderer.ground_truth(&view);
    assert!(
        truth.centre_px[0] > 630.0 && truth.centre_px[0] < 640.0,
        "{:?}",
        truth.centre_px
    );
    assert!(!truth.in_view);
    // Upside down: the pad is behind the camera (it looks at the sky).
    let mut view = View::level([0.0, 0.0, -2.0], 0.0);
    view.body_to_ned = body_to_ned_from_euler(std::f64::consts::PI, 0.0, 0.0);
    assert!(!renderer.ground_truth(&view).in_view);
    // Below the ground looking down: the pad is behind too.
    let view = View::level([0.0, 0.0, 2.0], 0.0);
    assert!(!renderer.ground_truth(&view).in_view);
    // And the nominal view is in view.
    assert!(
        renderer
            .ground_truth(&View::level([0.0, 0.0, -2.0], 0.0))
            .in_view
    );
}
