//! From a homography to a pad observation, and the tests that reject a wrong homography.
//! Pure arithmetic on `[[f64; 3]; 3]`, independent of OpenCV.

use msgs::PointPx;
use serde::{Deserialize, Serialize};

/// A 3 × 3 homography, row major, mapping template pixels to frame pixels.
pub type Homography = [[f64; 3]; 3];

/// Maps a point through `h`. None when it lands at infinity (w = 0) or on non-finite values.
pub fn apply(h: &Homography, p: PointPx) -> Option<PointPx> {
    let x = h[0][0] * p[0] + h[0][1] * p[1] + h[0][2];
    let y = h[1][0] * p[0] + h[1][1] * p[1] + h[1][2];
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    let out = [x / w, y / w];
    (w.abs() > 1e-12 && out.iter().all(|v| v.is_finite())).then_some(out)
}

/// `h` scaled so that the template centre has w > 0. H and −H are the same homography; with
/// this sign a template that crosses the line at infinity shows up as a non-convex quad.
fn oriented(h: &Homography, centre: PointPx) -> Homography {
    let w = h[2][0] * centre[0] + h[2][1] * centre[1] + h[2][2];
    let sign = if w < 0.0 { -1.0 } else { 1.0 };
    h.map(|row| row.map(|v| v * sign))
}

pub use msgs::wrap_angle_deg;

/// The template's four corners in OpenCV's pixel-centre convention: pixel (0, 0) is centred at
/// (0, 0), so the image's outer edge is at -0.5 and size - 0.5. Order TL, TR, BR, BL.
pub fn template_corners(width_px: f64, height_px: f64) -> [PointPx; 4] {
    [
        [-0.5, -0.5],
        [width_px - 0.5, -0.5],
        [width_px - 0.5, height_px - 0.5],
        [-0.5, height_px - 0.5],
    ]
}

/// The plausibility limits a homography has to pass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SanityLimits {
    /// RANSAC inliers required.
    pub min_inliers: u32,
    /// Shortest side the pad may have in the frame, px.
    pub min_side_px: f64,
    /// Largest fraction of the frame area the pad may cover.
    pub max_area_fraction: f64,
    /// Longest side over shortest side; a square pad tilted 30° with perspective stays near 1.3.
    pub max_side_ratio: f64,
    /// Accept a pad whose corners fall outside the frame (its centre then rests on an
    /// extrapolation from the visible part).
    pub allow_partial: bool,
    /// How far a corner may lie outside the frame before the pad counts as partial, px.
    pub frame_margin_px: f64,
}

impl Default for SanityLimits {
    fn default() -> Self {
        Self {
            min_inliers: 8,
            min_side_px: 12.0,
            max_area_fraction: 0.95,
            max_side_ratio: 2.5,
            allow_partial: true,
            frame_margin_px: 2.0,
        }
    }
}

/// Which plausibility test a homography failed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "test", rename_all = "snake_case")]
pub enum Degenerate {
    /// H has NaN or infinite entries, or a corner maps to infinity.
    NonFinite,
    /// The quad's orientation is reversed: a mirror image of the pad, or a folded solution.
    Mirrored,
    /// The four corners do not form a convex quadrilateral.
    NonConvex,
    /// A side is shorter than `min_side_px`.
    TooSmall { side_px: f64 },
    /// The quad covers more than `max_area_fraction` of the frame.
    TooLarge { area_fraction: f64 },
    /// The ratio of the longest to the shortest side is implausible for the pad.
    SideRatio { ratio: f64 },
    /// Too few RANSAC inliers support H.
    TooFewInliers { inliers: u32, required: u32 },
    /// A corner lies outside the frame and partial pads are not accepted.
    OutOfFrame,
}

impl std::fmt::Display for Degenerate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Degenerate::NonFinite => write!(f, "homography is not finite"),
            Degenerate::Mirrored => write!(f, "quad is mirrored (its corners turn the wrong way)"),
            Degenerate::NonConvex => write!(f, "quad is not convex"),
            Degenerate::TooSmall { side_px } => write!(f, "side of {side_px:.1} px is too small"),
            Degenerate::TooLarge { area_fraction } => {
                write!(f, "pad covers {:.0} % of the frame", area_fraction * 100.0)
            }
            Degenerate::SideRatio { ratio } => write!(f, "side ratio {ratio:.2} is implausible"),
            Degenerate::TooFewInliers { inliers, required } => {
                write!(f, "{inliers} inliers, {required} required")
            }
            Degenerate::OutOfFrame => write!(f, "pad is partly outside the frame"),
        }
    }
}

/// The geometric part of an observation: corners, centre, size and angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadGeometry {
    pub corners_px: [PointPx; 4],
    pub centre_px: PointPx,
    pub width_px: f64,
    pub height_px: f64,
    pub theta_deg: f64,
}

fn dist(a: PointPx, b: PointPx) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// z component of (b − a) × (c − b).
fn turn(a: PointPx, b: PointPx, c: PointPx) -> f64 {
    (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
}

/// What a homography is judged against besides itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeometryContext {
    /// Template size (width, height), px.
    pub template_px: [f64; 2],
    /// Frame size (width, height), px.
    pub frame_px: [f64; 2],
    /// The pad's rotational symmetry, degrees.
    pub symmetry_deg: f64,
    /// RANSAC inliers behind the homography.
    pub inliers: u32,
    /// The camera when its lens distorts, with its `max_ideal_radius`: the homography is
    /// then in the ideal image, and whether a corner is in the frame is asked through the
    /// lens (a corner beyond what the lens shows is outside).
    pub lens: Option<(msgs::CameraModel, f64)>,
}

/// Maps the template through `h` and checks that the result is a plausible view of the pad.
pub fn pad_geometry(
    h: &Homography,
    context: &GeometryContext,
    limits: &SanityLimits,
) -> Result<PadGeometry, Degenerate> {
    let [template_w_px, template_h_px] = context.template_px;
    let [frame_w_px, frame_h_px] = context.frame_px;
    let (symmetry_deg, inliers) = (context.symmetry_deg, context.inliers);
    if h.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Degenerate::NonFinite);
    }
    let template_centre = [(template_w_px - 1.0) / 2.0, (template_h_px - 1.0) / 2.0];
    let h = &oriented(h, template_centre);
    let tc = template_corners(template_w_px, template_h_px);
    let mut corners = [[0.0; 2]; 4];
    for (out, t) in corners.iter_mut().zip(tc) {
        *out = apply(h, t).ok_or(Degenerate::NonFinite)?;
    }
    let centre = apply(h, template_centre).ok_or(Degenerate::NonFinite)?;

    // In image coordinates (y down) TL → TR → BR → BL turns the same way at every corner,
    // positively; a mirror image turns the other way, a bow tie both ways.
    let turns: [f64; 4] =
        std::array::from_fn(|i| turn(corners[i], corners[(i + 1) % 4], corners[(i + 2) % 4]));
    if turns.iter().all(|t| *t < 0.0) {
        return Err(Degenerate::Mirrored);
    }
    if !turns.iter().all(|t| *t > 0.0) {
        return Err(Degenerate::NonConvex);
    }
    let sides: [f64; 4] = std::array::from_fn(|i| dist(corners[i], corners[(i + 1) % 4]));
    let shortest = sides.iter().copied().fold(f64::INFINITY, f64::min);
    let longest = sides.iter().copied().fold(0.0, f64::max);
    if shortest < limits.min_side_px {
        return Err(Degenerate::TooSmall { side_px: shortest });
    }
    // Shoelace area of the convex quad.
    let area = 0.5
        * (0..4)
            .map(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum::<f64>()
            .abs();
    let area_fraction = area / (frame_w_px * frame_h_px);
    if area_fraction > limits.max_area_fraction {
        return Err(Degenerate::TooLarge { area_fraction });
    }
    // The template's own aspect ratio is part of what a side ratio should be.
    let aspect = (template_w_px / template_h_px).max(template_h_px / template_w_px);
    let ratio = longest / shortest / aspect;
    if ratio > limits.max_side_ratio {
        return Err(Degenerate::SideRatio { ratio });
    }
    if inliers < limits.min_inliers {
        return Err(Degenerate::TooFewInliers {
            inliers,
            required: limits.min_inliers,
        });
    }
    if !limits.allow_partial {
        let m = limits.frame_margin_px;
        let outside = corners.iter().any(|&c| {
            let c = match &context.lens {
                None => c,
                Some((lens, radius)) => match lens.image_px_of_ideal(c, *radius) {
                    Some(image) => image,
                    None => return true,
                },
            };
            c[0] < -0.5 - m
                || c[1] < -0.5 - m
                || c[0] > frame_w_px - 0.5 + m
                || c[1] > frame_h_px - 0.5 + m
        });
        if outside {
            return Err(Degenerate::OutOfFrame);
        }
    }
    let [tl, tr, br, bl] = corners;
    let width_px = 0.5 * (dist(tl, tr) + dist(bl, br));
    let height_px = 0.5 * (dist(tl, bl) + dist(tr, br));
    let theta_deg = wrap_angle_deg(
        (br[1] - bl[1]).atan2(br[0] - bl[0]).to_degrees(),
        symmetry_deg,
    );
    Ok(PadGeometry {
        corners_px: corners,
        centre_px: centre,
        width_px,
        height_px,
        theta_deg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME: (f64, f64) = (640.0, 480.0);

    fn similarity(scale: f64, angle_deg: f64, tx: f64, ty: f64) -> Homography {
        let (s, c) = angle_deg.to_radians().sin_cos();
        [
            [scale * c, -scale * s, tx],
            [scale * s, scale * c, ty],
            [0.0, 0.0, 1.0],
        ]
    }

    fn context(inliers: u32) -> GeometryContext {
        GeometryContext {
            template_px: [100.0, 100.0],
            frame_px: [FRAME.0, FRAME.1],
            symmetry_deg: 90.0,
            inliers,
            lens: None,
        }
    }

    fn geometry(h: &Homography) -> Result<PadGeometry, Degenerate> {
        pad_geometry(h, &context(50), &SanityLimits::default())
    }

    #[test]
    fn corner_identity_survives_any_rotation() {
        for angle in (0..360).step_by(15) {
            let h = similarity(1.0, angle as f64, 320.0, 240.0);
            let g = geometry(&h).unwrap_or_else(|e| panic!("{angle}°: {e}"));
            // TL of the template is where the rotation sends (-0.5, -0.5).
            let expect = apply(&h, [-0.5, -0.5]).unwrap_or_default();
            assert!(dist(g.corners_px[0], expect) < 1e-9, "{angle}°");
            assert!((g.width_px - 100.0).abs() < 1e-9 && (g.height_px - 100.0).abs() < 1e-9);
            let diff = wrap_angle_deg(g.theta_deg - angle as f64, 90.0);
            assert!(diff.abs() < 1e-9, "{angle}°: θ {}", g.theta_deg);
            assert!((-45.0..45.0).contains(&g.theta_deg));
        }
    }

    #[test]
    fn centre_is_the_projective_centre_not_the_corner_mean() {
        let mut h = similarity(1.0, 0.0, 300.0, 200.0);
        h[2][0] = 0.002; // strong perspective
        let g = geometry(&h).unwrap_or_else(|e| panic!("{e}"));
        let expect = apply(&h, [49.5, 49.5]).unwrap_or_default();
        assert!(dist(g.centre_px, expect) < 1e-9);
        let mean_x = g.corners_px.iter().map(|c| c[0]).sum::<f64>() / 4.0;
        assert!(
            (mean_x - g.centre_px[0]).abs() > 0.1,
            "perspective moves the centre"
        );
    }

    #[test]
    fn each_sanity_test_fires() {
        let mut mirrored = similarity(1.0, 10.0, 320.0, 240.0);
        mirrored[0][0] = -mirrored[0][0];
        mirrored[1][0] = -mirrored[1][0];
        assert_eq!(geometry(&mirrored), Err(Degenerate::Mirrored));
        let mut nan = similarity(1.0, 0.0, 320.0, 240.0);
        nan[1][1] = f64::NAN;
        assert_eq!(geometry(&nan), Err(Degenerate::NonFinite));
        assert!(matches!(
            geometry(&similarity(0.05, 0.0, 320.0, 240.0)),
            Err(Degenerate::TooSmall { .. })
        ));
        assert!(matches!(
            geometry(&similarity(8.0, 0.0, -80.0, -160.0)),
            Err(Degenerate::TooLarge { .. })
        ));
        let stretched = [[3.0, 0.0, 100.0], [0.0, 0.8, 100.0], [0.0, 0.0, 1.0]];
        assert!(matches!(
            geometry(&stretched),
            Err(Degenerate::SideRatio { .. })
        ));
        // Partly out of the frame: accepted by default, a miss when partial pads are not.
        let partial = similarity(1.0, 0.0, 600.0, 240.0);
        assert!(geometry(&partial).is_ok());
        let whole_only = SanityLimits {
            allow_partial: false,
            ..SanityLimits::default()
        };
        assert_eq!(
            pad_geometry(&partial, &context(50), &whole_only),
            Err(Degenerate::OutOfFrame)
        );
        let few = pad_geometry(
            &similarity(1.0, 0.0, 320.0, 240.0),
            &context(5),
            &SanityLimits::default(),
        );
        assert_eq!(
            few,
            Err(Degenerate::TooFewInliers {
                inliers: 5,
                required: 8
            })
        );
    }

    #[test]
    fn a_template_across_the_horizon_is_rejected() {
        // w = 1 − 0.012 x changes sign inside the template: part of it maps through infinity
        // and the corners fold into a bow tie.
        let h = [[1.0, 0.0, 300.0], [0.0, 1.0, 200.0], [-0.012, 0.0, 1.0]];
        assert!(
            matches!(
                geometry(&h),
                Err(Degenerate::NonConvex | Degenerate::Mirrored)
            ),
            "{:?}",
            geometry(&h)
        );
    }

    #[test]
    fn negated_homography_is_the_same_pad() {
        let h = similarity(1.0, 20.0, 320.0, 240.0);
        let neg = h.map(|row| row.map(|v| -v));
        assert_eq!(geometry(&h), geometry(&neg));
    }

    #[test]
    fn wrap_is_half_open() {
        assert_eq!(wrap_angle_deg(45.0, 90.0), -45.0);
        assert_eq!(wrap_angle_deg(-45.0, 90.0), -45.0);
        assert!((wrap_angle_deg(-37.2 + 180.0, 90.0) + 37.2).abs() < 1e-9);
        assert!((wrap_angle_deg(400.0, 90.0) - 40.0).abs() < 1e-9);
    }
}
