//! The Foxglove messages touchdown writes: images, image annotations, transforms, the 3D scene.

use foxglove::Encode;
use foxglove::bytes::Bytes;
use foxglove::messages::{
    ArrowPrimitive, CircleAnnotation, Color, CompressedImage, CubePrimitive, FrameTransform,
    FrameTransforms, ImageAnnotations, LinePrimitive, Point2, Point3, PointsAnnotation, Pose,
    Quaternion, RawImage, SceneEntity, SceneUpdate, Timestamp, Vector3, line_primitive,
    points_annotation,
};
use serde::{Deserialize, Serialize};

use crate::frames;

/// The tracker's estimate as a box in the image: centre, size and angle (the paper's
/// `[xc, yc, w, h, θ]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackedBox {
    pub centre_px: [f64; 2],
    pub width_px: f64,
    pub height_px: f64,
    /// Angle of the box's bottom edge to the image x axis (x right, y down), degrees.
    pub theta_deg: f64,
}

impl From<&msgs::TrackState> for TrackedBox {
    fn from(track: &msgs::TrackState) -> Self {
        Self {
            centre_px: track.centre_px,
            width_px: track.width_px,
            height_px: track.height_px,
            theta_deg: track.theta_deg,
        }
    }
}

impl TrackedBox {
    /// Corners TL, TR, BR, BL: the axis-aligned box rotated by θ about its centre, so that
    /// the bottom edge BL → BR points along θ as the detector measures it.
    pub fn corners_px(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.theta_deg.to_radians().sin_cos();
        let (hw, hh) = (self.width_px / 2.0, self.height_px / 2.0);
        [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)].map(|(dx, dy)| {
            [
                self.centre_px[0] + c * dx - s * dy,
                self.centre_px[1] + s * dx + c * dy,
            ]
        })
    }
}

/// Colour of the detected quad: green.
const DETECTED_COLOUR: Color = Color {
    r: 0.1,
    g: 0.9,
    b: 0.2,
    a: 1.0,
};
/// Colour of the tracked estimate: orange.
const TRACKED_COLOUR: Color = Color {
    r: 1.0,
    g: 0.55,
    b: 0.0,
    a: 1.0,
};

/// A Foxglove timestamp for a `t_ns` (saturating past 2106).
pub(crate) fn timestamp(t_ns: u64) -> Timestamp {
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    let nsec = (t_ns % 1_000_000_000) as u32;
    Timestamp::new_checked(sec, nsec).unwrap_or(Timestamp::MAX)
}

/// Protobuf bytes of a Foxglove message.
pub(crate) fn encode<M: Encode>(message: &M) -> Result<Vec<u8>, String> {
    let mut buf = Vec::with_capacity(message.encoded_len().unwrap_or(256));
    message
        .encode(&mut buf)
        .map_err(|e| format!("protobuf encoding: {e}"))?;
    Ok(buf)
}

/// (name, encoding, data) of a Foxglove message's schema.
pub(crate) fn schema_of<M: Encode>() -> (String, String, Vec<u8>) {
    match M::get_schema() {
        Some(schema) => (schema.name, schema.encoding, schema.data.into_owned()),
        None => (String::new(), String::new(), Vec::new()),
    }
}

pub(crate) fn raw_image(
    t_ns: u64,
    frame_id: &str,
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data: Vec<u8>,
) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(t_ns)),
        frame_id: frame_id.to_string(),
        width,
        height,
        encoding: encoding.to_string(),
        step,
        data: Bytes::from(data),
    }
}

pub(crate) fn compressed_image(
    t_ns: u64,
    frame_id: &str,
    format: &str,
    data: Vec<u8>,
) -> CompressedImage {
    CompressedImage {
        timestamp: Some(timestamp(t_ns)),
        frame_id: frame_id.to_string(),
        data: Bytes::from(data),
        format: format.to_string(),
    }
}

fn line_loop(t_ns: u64, corners: &[[f64; 2]; 4], colour: Color) -> PointsAnnotation {
    PointsAnnotation {
        timestamp: Some(timestamp(t_ns)),
        r#type: points_annotation::Type::LineLoop as i32,
        points: corners
            .iter()
            .map(|p| Point2 { x: p[0], y: p[1] })
            .collect(),
        outline_color: Some(colour),
        outline_colors: Vec::new(),
        fill_color: None,
        thickness: 2.0,
        metadata: Vec::new(),
    }
}

/// The detected quad (green) and the tracked box with its centre (orange).
pub(crate) fn annotations(
    t_ns: u64,
    detected_quad_px: Option<[[f64; 2]; 4]>,
    tracked: Option<TrackedBox>,
) -> ImageAnnotations {
    let mut points = Vec::new();
    let mut circles = Vec::new();
    if let Some(quad) = detected_quad_px {
        points.push(line_loop(t_ns, &quad, DETECTED_COLOUR));
    }
    if let Some(tracked) = tracked {
        points.push(line_loop(t_ns, &tracked.corners_px(), TRACKED_COLOUR));
        circles.push(CircleAnnotation {
            timestamp: Some(timestamp(t_ns)),
            position: Some(Point2 {
                x: tracked.centre_px[0],
                y: tracked.centre_px[1],
            }),
            diameter: 6.0,
            thickness: 2.0,
            fill_color: Some(TRACKED_COLOUR),
            outline_color: Some(TRACKED_COLOUR),
            metadata: Vec::new(),
        });
    }
    ImageAnnotations {
        timestamp: Some(timestamp(t_ns)),
        circles,
        points,
        texts: Vec::new(),
        metadata: Vec::new(),
    }
}

/// Unit quaternion of a rotation matrix (row major), Shepperd's method. A matrix with a
/// non-finite entry gives the identity (Foxglove cannot draw NaN).
pub(crate) fn quaternion(m: &[[f64; 3]; 3]) -> Quaternion {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        };
    }
    let trace = m[0][0] + m[1][1] + m[2][2];
    let (x, y, z, w) = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        (
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
            0.25 * s,
        )
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        (
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[2][1] - m[1][2]) / s,
        )
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        (
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
            (m[0][2] - m[2][0]) / s,
        )
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        (
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
            (m[1][0] - m[0][1]) / s,
        )
    };
    let norm = (x * x + y * y + z * z + w * w).sqrt();
    if norm > 0.0 && norm.is_finite() {
        Quaternion {
            x: x / norm,
            y: y / norm,
            z: z / norm,
            w: w / norm,
        }
    } else {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// Rotation of NED axes in ENU: north = ENU y, east = ENU x, down = −ENU z.
const NED_IN_ENU: [[f64; 3]; 3] = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]];

fn transform(
    t_ns: u64,
    parent: &str,
    child: &str,
    translation: [f64; 3],
    rotation: &[[f64; 3]; 3],
) -> FrameTransform {
    FrameTransform {
        timestamp: Some(timestamp(t_ns)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 {
            x: translation[0],
            y: translation[1],
            z: translation[2],
        }),
        rotation: Some(quaternion(rotation)),
    }
}

/// map → world (fixed), and world → body when the pose is known, body → camera when the
/// camera is known.
pub(crate) fn transforms(
    t_ns: u64,
    pose: Option<([f64; 3], [[f64; 3]; 3])>,
    camera: Option<&msgs::CameraModel>,
) -> FrameTransforms {
    let mut transforms = vec![transform(
        t_ns,
        frames::MAP,
        frames::WORLD,
        [0.0; 3],
        &NED_IN_ENU,
    )];
    if let Some((position_ned_m, body_to_ned)) = pose {
        transforms.push(transform(
            t_ns,
            frames::WORLD,
            frames::BODY,
            position_ned_m,
            &body_to_ned,
        ));
    }
    if let Some(camera) = camera {
        let offset = [camera.mount_offset_m[0], camera.mount_offset_m[1], 0.0];
        transforms.push(transform(
            t_ns,
            frames::BODY,
            frames::CAMERA,
            offset,
            &camera.camera_to_body(),
        ));
    }
    FrameTransforms { transforms }
}

fn pose(position: [f64; 3], orientation: Quaternion) -> Pose {
    Pose {
        position: Some(Vector3 {
            x: position[0],
            y: position[1],
            z: position[2],
        }),
        orientation: Some(orientation),
    }
}

const IDENTITY: Quaternion = Quaternion {
    x: 0.0,
    y: 0.0,
    z: 0.0,
    w: 1.0,
};

fn entity(t_ns: u64, frame_id: &str, id: &str, frame_locked: bool) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(t_ns)),
        frame_id: frame_id.to_string(),
        id: id.to_string(),
        lifetime: None,
        frame_locked,
        metadata: Vec::new(),
        arrows: Vec::new(),
        cubes: Vec::new(),
        spheres: Vec::new(),
        cylinders: Vec::new(),
        lines: Vec::new(),
        triangles: Vec::new(),
        texts: Vec::new(),
        models: Vec::new(),
    }
}

/// Depth at which the camera frustum is drawn, m.
const FRUSTUM_DEPTH_M: f64 = 1.0;

/// The pad (a thin cube on the ground with an arrow along its x axis), the vehicle (a box the
/// size of an F450 with an arrow forward) and the camera frustum.
pub(crate) fn scene(
    t_ns: u64,
    pad_centre_ned_m: [f64; 2],
    pad_yaw_rad: f64,
    pad_side_m: f64,
    camera: &msgs::CameraModel,
) -> SceneUpdate {
    let (s, c) = (0.5 * pad_yaw_rad).sin_cos();
    // A yaw about NED down (+z).
    let pad_rotation = Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    };
    let mut pad = entity(t_ns, frames::WORLD, "pad", false);
    let thickness_m = 0.01;
    pad.cubes.push(CubePrimitive {
        pose: Some(pose(
            [pad_centre_ned_m[0], pad_centre_ned_m[1], -thickness_m / 2.0],
            pad_rotation,
        )),
        size: Some(Vector3 {
            x: pad_side_m,
            y: pad_side_m,
            z: thickness_m,
        }),
        color: Some(Color {
            r: 0.9,
            g: 0.9,
            b: 0.9,
            a: 1.0,
        }),
    });
    pad.arrows.push(ArrowPrimitive {
        pose: Some(pose(
            [pad_centre_ned_m[0], pad_centre_ned_m[1], -thickness_m],
            pad_rotation,
        )),
        shaft_length: 0.3 * pad_side_m,
        shaft_diameter: 0.02,
        head_length: 0.1 * pad_side_m,
        head_diameter: 0.06,
        color: Some(Color {
            r: 0.9,
            g: 0.1,
            b: 0.1,
            a: 1.0,
        }),
    });

    let mut vehicle = entity(t_ns, frames::BODY, "vehicle", true);
    vehicle.cubes.push(CubePrimitive {
        pose: Some(pose([0.0; 3], IDENTITY)),
        size: Some(Vector3 {
            x: 0.45,
            y: 0.45,
            z: 0.08,
        }),
        color: Some(Color {
            r: 0.2,
            g: 0.3,
            b: 0.8,
            a: 0.8,
        }),
    });
    vehicle.arrows.push(ArrowPrimitive {
        pose: Some(pose([0.0; 3], IDENTITY)),
        shaft_length: 0.3,
        shaft_diameter: 0.02,
        head_length: 0.08,
        head_diameter: 0.05,
        color: Some(Color {
            r: 0.9,
            g: 0.1,
            b: 0.1,
            a: 1.0,
        }),
    });

    let mut frustum = entity(t_ns, frames::CAMERA, "camera_frustum", true);
    let half_x = FRUSTUM_DEPTH_M * camera.width_px as f64 / 2.0 / camera.focal_x_px();
    let half_y = FRUSTUM_DEPTH_M * camera.height_px as f64 / 2.0 / camera.focal_y_px();
    let corners = [
        (-half_x, -half_y),
        (half_x, -half_y),
        (half_x, half_y),
        (-half_x, half_y),
    ]
    .map(|(x, y)| Point3 {
        x,
        y,
        z: FRUSTUM_DEPTH_M,
    });
    let origin = Point3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };
    let mut segments = Vec::with_capacity(16);
    for i in 0..4 {
        segments.extend([origin, corners[i], corners[i], corners[(i + 1) % 4]]);
    }
    frustum.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineList as i32,
        pose: Some(pose([0.0; 3], IDENTITY)),
        thickness: 2.0,
        scale_invariant: true,
        points: segments,
        color: Some(Color {
            r: 1.0,
            g: 0.85,
            b: 0.1,
            a: 1.0,
        }),
        colors: Vec::new(),
        indices: Vec::new(),
    });

    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![pad, vehicle, frustum],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rotates v by the unit quaternion q (q v q*).
    fn rotate(q: &Quaternion, v: [f64; 3]) -> [f64; 3] {
        let (x, y, z, w) = (q.x, q.y, q.z, q.w);
        // t = 2 q_vec × v; v' = v + w t + q_vec × t
        let t = [
            2.0 * (y * v[2] - z * v[1]),
            2.0 * (z * v[0] - x * v[2]),
            2.0 * (x * v[1] - y * v[0]),
        ];
        [
            v[0] + w * t[0] + (y * t[2] - z * t[1]),
            v[1] + w * t[1] + (z * t[0] - x * t[2]),
            v[2] + w * t[2] + (x * t[1] - y * t[0]),
        ]
    }

    fn matmul_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
    }

    /// R = Rz(yaw) Ry(pitch) Rx(roll).
    fn euler(roll: f64, pitch: f64, yaw: f64) -> [[f64; 3]; 3] {
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sy, cy) = yaw.sin_cos();
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }

    #[test]
    fn quaternion_rotates_like_its_matrix() {
        let mut matrices = vec![NED_IN_ENU, msgs::CameraModel::default().camera_to_body()];
        for (r, p, y) in [
            (0.1, -0.2, 3.0),
            (3.1, 0.0, 0.0),
            (0.0, 3.1, 0.0),
            (0.0, 0.0, 3.1),
            (-2.0, 1.2, -2.5),
        ] {
            matrices.push(euler(r, p, y));
        }
        for m in &matrices {
            let q = quaternion(m);
            assert!(((q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) - 1.0).abs() < 1e-12);
            for v in [
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.3, -0.5, 0.8],
            ] {
                let (a, b) = (rotate(&q, v), matmul_vec(m, v));
                for k in 0..3 {
                    assert!((a[k] - b[k]).abs() < 1e-12, "{m:?} {v:?}: {a:?} vs {b:?}");
                }
            }
        }
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(quaternion(&nan).w, 1.0);
    }

    #[test]
    fn tracked_box_bottom_edge_points_along_theta() {
        let tracked = TrackedBox {
            centre_px: [100.0, 50.0],
            width_px: 40.0,
            height_px: 20.0,
            theta_deg: 30.0,
        };
        let [tl, tr, br, bl] = tracked.corners_px();
        let angle = (br[1] - bl[1]).atan2(br[0] - bl[0]).to_degrees();
        assert!((angle - 30.0).abs() < 1e-9, "{angle}");
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        assert!((dist(bl, br) - 40.0).abs() < 1e-9 && (dist(tl, bl) - 20.0).abs() < 1e-9);
        // Top edge is above the bottom edge (y down) when θ = 0.
        let flat = TrackedBox {
            theta_deg: 0.0,
            ..tracked
        }
        .corners_px();
        assert_eq!(flat[0], [80.0, 40.0]);
        assert_eq!(flat[2], [120.0, 60.0]);
        let centre = [0, 1].map(|k| (tl[k] + tr[k] + br[k] + bl[k]) / 4.0);
        assert!((centre[0] - 100.0).abs() < 1e-9 && (centre[1] - 50.0).abs() < 1e-9);
    }
}
