//! Small f64 vector and quaternion helpers (rapier's glam f32 types stay at the boundary).

/// A 3-vector.
pub(crate) type V3 = [f64; 3];

pub(crate) fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn scale(a: V3, k: f64) -> V3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// `a / |a|`, or `fallback` when `a` is (nearly) zero.
pub(crate) fn normalize_or(a: V3, fallback: V3) -> V3 {
    let n = norm(a);
    if n > 1e-12 {
        scale(a, 1.0 / n)
    } else {
        fallback
    }
}

/// A unit quaternion (Hamilton, `w` first) rotating body vectors into the world (NED) frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Quat {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Quat {
    pub const IDENTITY: Quat = Quat {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// From ZYX Euler angles (yaw about z, then pitch about y, then roll about x).
    #[cfg(test)]
    pub fn from_euler(roll: f64, pitch: f64, yaw: f64) -> Quat {
        let (sr, cr) = (0.5 * roll).sin_cos();
        let (sp, cp) = (0.5 * pitch).sin_cos();
        let (sy, cy) = (0.5 * yaw).sin_cos();
        Quat {
            w: cr * cp * cy + sr * sp * sy,
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
        }
    }

    /// Rotation about the world z axis by `angle`.
    pub fn from_yaw(angle: f64) -> Quat {
        let (s, c) = (0.5 * angle).sin_cos();
        Quat {
            w: c,
            x: 0.0,
            y: 0.0,
            z: s,
        }
    }

    pub fn mul(self, o: Quat) -> Quat {
        Quat {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }

    pub fn conj(self) -> Quat {
        Quat {
            w: self.w,
            x: -self.x,
            y: -self.y,
            z: -self.z,
        }
    }

    pub fn normalized(self) -> Quat {
        let n = (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt();
        if n > 1e-12 {
            Quat {
                w: self.w / n,
                x: self.x / n,
                y: self.y / n,
                z: self.z / n,
            }
        } else {
            Quat::IDENTITY
        }
    }

    /// The same rotation with `w ≥ 0` (resolves the double cover).
    pub fn canonical(self) -> Quat {
        if self.w < 0.0 {
            Quat {
                w: -self.w,
                x: -self.x,
                y: -self.y,
                z: -self.z,
            }
        } else {
            self
        }
    }

    /// Rotates a body vector into the world frame.
    pub fn rotate(self, v: V3) -> V3 {
        let m = self.to_matrix();
        [
            m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
        ]
    }

    /// Rotates a world vector into the body frame.
    pub fn inv_rotate(self, v: V3) -> V3 {
        let m = self.to_matrix();
        [
            m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
            m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
            m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
        ]
    }

    /// Body → world rotation matrix, row major.
    pub fn to_matrix(self) -> [[f64; 3]; 3] {
        let Quat { w, x, y, z } = self;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - w * z),
                2.0 * (x * z + w * y),
            ],
            [
                2.0 * (x * y + w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - w * x),
            ],
            [
                2.0 * (x * z - w * y),
                2.0 * (y * z + w * x),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    /// From a rotation matrix (row major), Shepperd's method.
    pub fn from_matrix(m: [[f64; 3]; 3]) -> Quat {
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > 0.0 {
            let s = 2.0 * (tr + 1.0).sqrt();
            Quat {
                w: 0.25 * s,
                x: (m[2][1] - m[1][2]) / s,
                y: (m[0][2] - m[2][0]) / s,
                z: (m[1][0] - m[0][1]) / s,
            }
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = 2.0 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt();
            Quat {
                w: (m[2][1] - m[1][2]) / s,
                x: 0.25 * s,
                y: (m[0][1] + m[1][0]) / s,
                z: (m[0][2] + m[2][0]) / s,
            }
        } else if m[1][1] > m[2][2] {
            let s = 2.0 * (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt();
            Quat {
                w: (m[0][2] - m[2][0]) / s,
                x: (m[0][1] + m[1][0]) / s,
                y: 0.25 * s,
                z: (m[1][2] + m[2][1]) / s,
            }
        } else {
            let s = 2.0 * (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt();
            Quat {
                w: (m[1][0] - m[0][1]) / s,
                x: (m[0][2] + m[2][0]) / s,
                y: (m[1][2] + m[2][1]) / s,
                z: 0.25 * s,
            }
        };
        q.normalized()
    }

    /// The body z axis in world coordinates (third column of the matrix).
    pub fn dcm_z(self) -> V3 {
        let Quat { w, x, y, z } = self;
        [
            2.0 * (x * z + w * y),
            2.0 * (y * z - w * x),
            1.0 - 2.0 * (x * x + y * y),
        ]
    }

    /// ZYX Euler angles (roll, pitch, yaw).
    pub fn to_euler(self) -> (f64, f64, f64) {
        let Quat { w, x, y, z } = self;
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        (roll, pitch, yaw)
    }

    /// The shortest rotation taking direction `src` to direction `dst` (PX4's
    /// `matrix::Quaternion(src, dst)`, including its 180° corner case).
    pub fn from_two_vectors(src: V3, dst: V3) -> Quat {
        let mut cr = cross(src, dst);
        let d = dot(src, dst);
        let w;
        if norm(cr) < 1e-5 && d < 0.0 {
            let a = [src[0].abs(), src[1].abs(), src[2].abs()];
            let axis = if a[0] < a[1] {
                if a[0] < a[2] {
                    [1.0, 0.0, 0.0]
                } else {
                    [0.0, 0.0, 1.0]
                }
            } else if a[1] < a[2] {
                [0.0, 1.0, 0.0]
            } else {
                [0.0, 0.0, 1.0]
            };
            w = 0.0;
            cr = cross(src, axis);
        } else {
            w = d + (dot(src, src) * dot(dst, dst)).sqrt();
        }
        Quat {
            w,
            x: cr[0],
            y: cr[1],
            z: cr[2],
        }
        .normalized()
    }
}

/// The body → NED rotation matrix (row major) of a unit quaternion `[w, x, y, z]`, for the
/// autopilots' truth stream: the same formula as the simulator's own attitude.
pub fn quat_to_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    Quat { w, x, y, z }.to_matrix()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn euler_round_trip_and_matrix_round_trip() {
        for &(r, p, y) in &[
            (0.1, -0.2, 0.3),
            (-1.0, 0.5, 3.0),
            (0.0, 0.0, -3.1),
            (2.5, -1.2, 1.0),
        ] {
            let q = Quat::from_euler(r, p, y);
            let (r2, p2, y2) = q.to_euler();
            assert!(close(r, r2) && close(p, p2) && close(y, y2), "{r} {p} {y}");
            let q2 = Quat::from_matrix(q.to_matrix());
            let d = q.conj().mul(q2).canonical();
            assert!(close(d.w, 1.0), "{d:?}");
        }
    }

    #[test]
    fn rotation_conventions() {
        // Yaw +90°: body forward points east.
        let q = Quat::from_yaw(std::f64::consts::FRAC_PI_2);
        let f = q.rotate([1.0, 0.0, 0.0]);
        assert!(close(f[0], 0.0) && close(f[1], 1.0) && close(f[2], 0.0));
        // Pitch up: the forward axis points up (−z in NED).
        let q = Quat::from_euler(0.0, 0.3, 0.0);
        assert!(q.rotate([1.0, 0.0, 0.0])[2] < 0.0);
        // Roll right: the right axis points down.
        let q = Quat::from_euler(0.3, 0.0, 0.0);
        assert!(q.rotate([0.0, 1.0, 0.0])[2] > 0.0);
        let v = [0.3, -1.0, 2.0];
        let back = q.inv_rotate(q.rotate(v));
        assert!((0..3).all(|i| close(v[i], back[i])));
        assert!((0..3).all(|i| close(q.dcm_z()[i], q.rotate([0.0, 0.0, 1.0])[i])));
    }

    #[test]
    fn two_vectors_including_opposite() {
        let cases = [
            ([0.0, 0.0, 1.0], [0.0, 0.6, 0.8]),
            ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]),
            ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]),
        ];
        for (a, b) in cases {
            let q = Quat::from_two_vectors(a, b);
            let r = q.rotate(a);
            assert!(
                (0..3).all(|i| (r[i] - b[i]).abs() < 1e-9),
                "{a:?} {b:?} {r:?}"
            );
        }
    }
}
