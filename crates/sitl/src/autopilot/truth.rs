//! The autopilot's ground truth: where its own physics has the vehicle, on a local tangent
//! plane around the take-off point, and that pose at any instant between two samples.

use std::collections::VecDeque;

/// WGS-84 semi-major axis, m.
const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 flattening.
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// A point on the WGS-84 ellipsoid: latitude and longitude in degrees, height above the
/// ellipsoid (or mean sea level: only differences of heights are used), m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

fn ecef(g: Geodetic) -> [f64; 3] {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let (sl, cl) = g.lat_deg.to_radians().sin_cos();
    let (so, co) = g.lon_deg.to_radians().sin_cos();
    let n = WGS84_A_M / (1.0 - e2 * sl * sl).sqrt();
    [
        (n + g.alt_m) * cl * co,
        (n + g.alt_m) * cl * so,
        (n * (1.0 - e2) + g.alt_m) * sl,
    ]
}

fn geodetic(p: [f64; 3]) -> Geodetic {
    let e2 = WGS84_F * (2.0 - WGS84_F);
    let lon = p[1].atan2(p[0]);
    let r = p[0].hypot(p[1]);
    // Fixed-point iteration on the latitude: converges to below a micrometre in a few steps
    // for points near the surface.
    let mut lat = p[2].atan2(r * (1.0 - e2));
    let mut alt = 0.0;
    for _ in 0..8 {
        let s = lat.sin();
        let n = WGS84_A_M / (1.0 - e2 * s * s).sqrt();
        alt = r / lat.cos() - n;
        lat = p[2].atan2(r * (1.0 - e2 * n / (n + alt)));
    }
    Geodetic {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        alt_m: alt,
    }
}

/// North-east-down coordinates around an origin: the exact transform through Earth-centred
/// coordinates (not degrees times a constant), so that centimetres mean centimetres anywhere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalTangentPlane {
    origin: Geodetic,
    origin_ecef: [f64; 3],
    /// ECEF → NED rotation, row major.
    r: [[f64; 3]; 3],
}

impl LocalTangentPlane {
    pub fn new(origin: Geodetic) -> Self {
        let (sl, cl) = origin.lat_deg.to_radians().sin_cos();
        let (so, co) = origin.lon_deg.to_radians().sin_cos();
        Self {
            origin,
            origin_ecef: ecef(origin),
            r: [
                [-sl * co, -sl * so, cl],
                [-so, co, 0.0],
                [-cl * co, -cl * so, -sl],
            ],
        }
    }

    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// `g` in metres north, east and down of the origin.
    pub fn to_ned(&self, g: Geodetic) -> [f64; 3] {
        let p = ecef(g);
        let d = [
            p[0] - self.origin_ecef[0],
            p[1] - self.origin_ecef[1],
            p[2] - self.origin_ecef[2],
        ];
        std::array::from_fn(|i| self.r[i][0] * d[0] + self.r[i][1] * d[1] + self.r[i][2] * d[2])
    }

    /// The point `ned` metres from the origin.
    pub fn to_geodetic(&self, ned: [f64; 3]) -> Geodetic {
        // ECEF = origin + Rᵀ · ned.
        let p: [f64; 3] = std::array::from_fn(|j| {
            self.origin_ecef[j] + (0..3).map(|i| self.r[i][j] * ned[i]).sum::<f64>()
        });
        geodetic(p)
    }
}

/// One ground-truth sample as the autopilot's simulator sent it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// When it arrived, CLOCK_MONOTONIC ns (the stream carries no usable time: PX4's
    /// HIL_STATE_QUATERNION has time_usec 0 and ArduPilot's SIM_STATE has no time field).
    pub t_ns: u64,
    pub position: Geodetic,
    /// NED, m/s.
    pub velocity_ned_mps: [f64; 3],
    /// Body (FRD) → NED attitude quaternion (w, x, y, z).
    pub q_body_to_ned: [f64; 4],
    /// Body rates (p, q, r), FRD, rad/s.
    pub angular_rate_body_radps: [f64; 3],
}

/// The vehicle's true pose on the local tangent plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub t_ns: u64,
    /// Body origin, NED, m.
    pub position_ned_m: [f64; 3],
    pub velocity_ned_mps: [f64; 3],
    /// Body → NED rotation, row major.
    pub body_to_ned: [[f64; 3]; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub angular_rate_body_radps: [f64; 3],
}

impl Pose {
    /// Height above the origin (the take-off point on the ground), m.
    pub fn height_m(&self) -> f64 {
        -self.position_ned_m[2]
    }

    /// Horizontal speed, m/s.
    pub fn ground_speed_mps(&self) -> f64 {
        self.velocity_ned_mps[0].hypot(self.velocity_ned_mps[1])
    }
}

fn normalised(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n > 1e-9 && n.is_finite() {
        q.map(|v| v / n)
    } else {
        [1.0, 0.0, 0.0, 0.0]
    }
}

impl TruthSample {
    /// This sample on `plane`.
    pub fn pose(&self, plane: &LocalTangentPlane) -> Pose {
        pose_from(
            self.t_ns,
            plane.to_ned(self.position),
            self.velocity_ned_mps,
            self.q_body_to_ned,
            self.angular_rate_body_radps,
        )
    }
}

fn pose_from(
    t_ns: u64,
    position_ned_m: [f64; 3],
    velocity_ned_mps: [f64; 3],
    q: [f64; 4],
    angular_rate_body_radps: [f64; 3],
) -> Pose {
    let r = sim::quat_to_matrix(normalised(q));
    // ZYX Euler angles of R = Rz(yaw) Ry(pitch) Rx(roll).
    let pitch = (-r[2][0]).clamp(-1.0, 1.0).asin();
    let roll = r[2][1].atan2(r[2][2]);
    let yaw = r[1][0].atan2(r[0][0]);
    Pose {
        t_ns,
        position_ned_m,
        velocity_ned_mps,
        body_to_ned: r,
        roll_rad: roll,
        pitch_rad: pitch,
        yaw_rad: yaw,
        angular_rate_body_radps,
    }
}

/// What [`PoseBuffer::at`] knows about an instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum PoseAt {
    /// Interpolated between the samples around it.
    Known(Pose),
    /// Later than the newest sample: wait for the next one.
    NotYet,
    /// Older than the oldest sample kept.
    Gone,
}

/// The last couple of seconds of ground truth, on the local tangent plane.
#[derive(Debug, Clone)]
pub(crate) struct PoseBuffer {
    samples: VecDeque<Pose>,
    keep_ns: u64,
}

impl PoseBuffer {
    pub fn new(keep_ns: u64) -> Self {
        Self {
            samples: VecDeque::new(),
            keep_ns,
        }
    }

    /// Adds a pose; one older than the newest (reordered on the way) is dropped.
    pub fn push(&mut self, pose: Pose) {
        if self.samples.back().is_some_and(|b| pose.t_ns <= b.t_ns) {
            return;
        }
        self.samples.push_back(pose);
        while self
            .samples
            .front()
            .is_some_and(|f| f.t_ns + self.keep_ns < pose.t_ns)
        {
            self.samples.pop_front();
        }
    }

    pub fn latest(&self) -> Option<&Pose> {
        self.samples.back()
    }

    /// The pose at `t_ns`: positions and velocities interpolated linearly, the attitude along
    /// the shorter arc between the two quaternions.
    pub fn at(&self, t_ns: u64) -> PoseAt {
        let Some(last) = self.samples.back() else {
            return PoseAt::NotYet;
        };
        if t_ns > last.t_ns {
            return PoseAt::NotYet;
        }
        let i = self.samples.partition_point(|p| p.t_ns < t_ns);
        if i == 0 {
            return match self.samples.front() {
                Some(first) if first.t_ns == t_ns => PoseAt::Known(*first),
                _ => PoseAt::Gone,
            };
        }
        let (a, b) = (&self.samples[i - 1], &self.samples[i]);
        let span = (b.t_ns - a.t_ns) as f64;
        let s = (t_ns - a.t_ns) as f64 / span;
        let lerp3 = |u: [f64; 3], v: [f64; 3]| -> [f64; 3] {
            std::array::from_fn(|k| u[k] + (v[k] - u[k]) * s)
        };
        let qa = quaternion(&a.body_to_ned);
        let mut qb = quaternion(&b.body_to_ned);
        if qa.iter().zip(qb.iter()).map(|(x, y)| x * y).sum::<f64>() < 0.0 {
            qb = qb.map(|v| -v);
        }
        let q = std::array::from_fn(|k| qa[k] + (qb[k] - qa[k]) * s);
        PoseAt::Known(pose_from(
            t_ns,
            lerp3(a.position_ned_m, b.position_ned_m),
            lerp3(a.velocity_ned_mps, b.velocity_ned_mps),
            q,
            lerp3(a.angular_rate_body_radps, b.angular_rate_body_radps),
        ))
    }
}

/// The quaternion (w, x, y, z) of a rotation matrix (Shepperd's method: stable for every
/// rotation).
fn quaternion(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let trace = r[0][0] + r[1][1] + r[2][2];
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    };
    normalised(q)
}

/// The quaternion (w, x, y, z) of ZYX Euler angles.
pub fn quaternion_from_euler(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> [f64; 4] {
    let (sr, cr) = (roll_rad / 2.0).sin_cos();
    let (sp, cp) = (pitch_rad / 2.0).sin_cos();
    let (sy, cy) = (yaw_rad / 2.0).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const ZURICH: Geodetic = Geodetic {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    #[test]
    fn tangent_plane_round_trips_and_measures_metres() {
        let plane = LocalTangentPlane::new(ZURICH);
        let origin = plane.to_ned(ZURICH);
        assert!(origin.iter().all(|v| v.abs() < 1e-6), "{origin:?}");
        for ned in [[1.5, -0.7, -3.5], [120.0, 80.0, -10.0], [-0.01, 0.02, 0.0]] {
            let back = plane.to_ned(plane.to_geodetic(ned));
            for k in 0..3 {
                assert!((back[k] - ned[k]).abs() < 1e-6, "{ned:?} → {back:?}");
            }
        }
        // One arc-second of latitude at 47.4°, 488 m up, is 30.885 m on WGS-84 (the meridian
        // radius of curvature there is 6 370.06 km, plus the height), not 111 320 m / 3600 =
        // 30.92 m.
        let north = plane.to_ned(Geodetic {
            lat_deg: ZURICH.lat_deg + 1.0 / 3600.0,
            ..ZURICH
        });
        assert!((north[0] - 30.885).abs() < 0.001, "{north:?}");
        // 10 m up is 10 m up (minus the Earth's curvature over nothing).
        let up = plane.to_ned(Geodetic {
            alt_m: ZURICH.alt_m + 10.0,
            ..ZURICH
        });
        assert!((up[2] + 10.0).abs() < 1e-6 && up[0].abs() < 1e-6);
    }

    fn sample(t_ns: u64, north_m: f64, yaw_deg: f64, plane: &LocalTangentPlane) -> Pose {
        TruthSample {
            t_ns,
            position: plane.to_geodetic([north_m, 0.0, -3.0]),
            velocity_ned_mps: [1.0, 0.0, 0.0],
            q_body_to_ned: quaternion_from_euler(0.0, 0.0, yaw_deg.to_radians()),
            angular_rate_body_radps: [0.0; 3],
        }
        .pose(plane)
    }

    #[test]
    fn poses_interpolate_between_samples_and_wait_for_the_next() {
        let plane = LocalTangentPlane::new(ZURICH);
        let mut buf = PoseBuffer::new(2_000_000_000);
        assert_eq!(buf.at(0), PoseAt::NotYet);
        buf.push(sample(1_000_000_000, 0.0, 170.0, &plane));
        buf.push(sample(1_040_000_000, 0.04, -170.0, &plane));
        let PoseAt::Known(mid) = buf.at(1_020_000_000) else {
            panic!("between two samples");
        };
        assert!((mid.position_ned_m[0] - 0.02).abs() < 1e-6);
        assert!((mid.height_m() - 3.0).abs() < 1e-6);
        // 170° → −170° goes through 180°, not through 0°.
        assert!(
            (mid.yaw_rad.abs() - std::f64::consts::PI).abs() < 1e-6,
            "{}",
            mid.yaw_rad.to_degrees()
        );
        assert_eq!(buf.at(1_050_000_000), PoseAt::NotYet);
        assert_eq!(buf.at(900_000_000), PoseAt::Gone);
        // A sample from the past (reordered) changes nothing.
        buf.push(sample(1_010_000_000, 5.0, 0.0, &plane));
        assert_eq!(buf.at(1_020_000_000), PoseAt::Known(mid));
        // Old samples go.
        buf.push(sample(4_000_000_000, 1.0, 0.0, &plane));
        assert_eq!(buf.at(1_020_000_000), PoseAt::Gone);
    }

    #[test]
    fn euler_angles_survive_the_quaternion() {
        let plane = LocalTangentPlane::new(ZURICH);
        let (r, p, y) = (0.1, -0.2, 2.5);
        let pose = TruthSample {
            t_ns: 0,
            position: ZURICH,
            velocity_ned_mps: [0.0; 3],
            q_body_to_ned: quaternion_from_euler(r, p, y),
            angular_rate_body_radps: [0.0; 3],
        }
        .pose(&plane);
        assert!((pose.roll_rad - r).abs() < 1e-9);
        assert!((pose.pitch_rad - p).abs() < 1e-9);
        assert!((pose.yaw_rad - y).abs() < 1e-9);
        let q = quaternion(&pose.body_to_ned);
        let q0 = quaternion_from_euler(r, p, y);
        let dot: f64 = q.iter().zip(q0).map(|(a, b)| a * b).sum();
        assert!((dot.abs() - 1.0).abs() < 1e-9);
    }
}
