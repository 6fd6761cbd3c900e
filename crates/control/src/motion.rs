//! The pad's velocity as the FCU measures velocities: its own velocity estimate plus the rate
//! at which the camera sees the pad move relative to it.
//!
//! Fed forward into every velocity command, it cancels two things the image servo alone only
//! chases: a pad that moves, and the FCU's own velocity-estimate error. An FCU whose estimate
//! is off by ε flies ε off whatever it is told; seen through the camera the pad then seems to
//! move by −ε relative to the estimate, the estimate "moves" the pad by ε, and commanding
//! that velocity on top of the servo's correction makes the true motion the correction alone.
//! (PX4 SIH's EKF on a busy two-core machine is off by 0.1–0.5 m/s for seconds at a time: the
//! servo alone then lands tens of centimetres off.)
//!
//! Everything is in the FCU's own NED frame (turned by its yaw estimate), which does not turn
//! as the vehicle yaws to align with the pad.

use serde::{Deserialize, Serialize};

use crate::mapping::{body_to_ned, image_offset_to_body_m};
use msgs::CameraModel;

/// `[control.feedforward]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedforwardConfig {
    pub enabled: bool,
    /// Low-pass time constant of the estimate, s: longer is smoother and slower to follow.
    pub time_constant_s: f64,
    /// Frames of estimate before it is used.
    pub warmup_frames: u32,
    /// Largest feed-forward ever commanded, m/s (horizontal).
    pub max_mps: f64,
    /// Without a measurement for this long the estimate is dropped, s.
    pub hold_s: f64,
    /// Largest yaw rate of the pad's deck fed forward, rad/s.
    pub max_yaw_rate_radps: f64,
    /// A pad estimated faster than `max_mps` for this long, while the vehicle falls behind
    /// it (below), cannot be followed: the landing is aborted with that reason rather than
    /// touching down behind it, s.
    pub too_fast_abort_s: f64,
    /// Falling behind: the distance to the pad grows faster than this, m/s, or the pad is
    /// held only further off than `descent.zero_speed_centre_error_px` (where the descent
    /// stops). A pad that merely seems fast (the FCU's velocity estimate is off, and the
    /// servo makes up the rest) is followed and landed on.
    pub too_fast_gap_rate_mps: f64,
}

impl Default for FeedforwardConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            time_constant_s: 0.8,
            warmup_frames: 5,
            max_mps: 1.5,
            // Long enough to carry the blind last half metre of the descent.
            hold_s: 3.0,
            max_yaw_rate_radps: 0.3,
            too_fast_abort_s: 1.5,
            too_fast_gap_rate_mps: 0.1,
        }
    }
}

/// One measurement: the pad relative to the vehicle and the FCU's state at that instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSample {
    pub t_ns: u64,
    /// Pad centre minus its setpoint, image axes, px (attitude-levelled).
    pub centre_error_px: [f64; 2],
    /// Height above the pad, m.
    pub height_m: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// The FCU's yaw estimate, rad.
    pub yaw_rad: f64,
    /// The FCU's velocity estimate, body FRD, m/s.
    pub velocity_body_mps: [f64; 3],
}

/// The estimator.
#[derive(Debug, Clone, Default)]
pub struct PadMotion {
    config: FeedforwardConfig,
    last: Option<(u64, [f64; 2])>,
    estimate_ned_mps: Option<[f64; 2]>,
    samples: u32,
    last_update_ns: Option<u64>,
    /// The pad's yaw over the ground (its heading in the image plus the vehicle's yaw) at
    /// the last measurement: (t ns, deg).
    last_yaw: Option<(u64, f64)>,
    /// Its yaw rate, deg/s, low-passed like the velocity.
    yaw_rate_dps: Option<f64>,
    yaw_samples: u32,
    last_yaw_update_ns: Option<u64>,
    /// The rate of change of the velocity estimate, low-passed, (north, east) m/s².
    accel_ned_mps2: Option<[f64; 2]>,
    /// The rate at which the horizontal distance to the pad grows, low-passed, m/s.
    gap_rate_mps: Option<f64>,
    /// The last measurement's centre error, px.
    centre_error_px: f64,
}

impl PadMotion {
    pub fn new(config: FeedforwardConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// Forgets everything (a new approach, or the pad lost).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    /// Takes one measurement.
    pub fn update(&mut self, camera: &CameraModel, s: &MotionSample) {
        let values = [
            s.centre_error_px[0],
            s.centre_error_px[1],
            s.height_m,
            s.roll_rad,
            s.pitch_rad,
            s.yaw_rad,
        ];
        if !self.config.enabled
            || !values.iter().all(|v| v.is_finite())
            || !s.velocity_body_mps.iter().all(|v| v.is_finite())
            || s.height_m <= 0.05
        {
            return;
        }
        // The pad relative to the vehicle, m, levelled body axes, then the FCU's NED.
        let rel_body = image_offset_to_body_m(camera, s.centre_error_px, s.height_m);
        let (sy, cy) = s.yaw_rad.sin_cos();
        let rel_ned = [
            cy * rel_body[0] - sy * rel_body[1],
            sy * rel_body[0] + cy * rel_body[1],
        ];
        let v = s.velocity_body_mps;
        let r = body_to_ned(s.roll_rad, s.pitch_rad, s.yaw_rad);
        let v_ned = [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        ];
        if let Some((t_prev, rel_prev)) = self.last {
            let dt = s.t_ns.saturating_sub(t_prev) as f64 * 1e-9;
            if dt > 0.02 && dt <= 0.5 {
                let sample = [
                    v_ned[0] + (rel_ned[0] - rel_prev[0]) / dt,
                    v_ned[1] + (rel_ned[1] - rel_prev[1]) / dt,
                ];
                let a = dt / (self.config.time_constant_s + dt);
                let e = self.estimate_ned_mps.get_or_insert(sample);
                let before = *e;
                e[0] += a * (sample[0] - e[0]);
                e[1] += a * (sample[1] - e[1]);
                let dv = [(e[0] - before[0]) / dt, (e[1] - before[1]) / dt];
                let acc = self.accel_ned_mps2.get_or_insert([0.0, 0.0]);
                acc[0] += a * (dv[0] - acc[0]);
                acc[1] += a * (dv[1] - acc[1]);
                let gap_sample =
                    (rel_ned[0].hypot(rel_ned[1]) - rel_prev[0].hypot(rel_prev[1])) / dt;
                let gap = self.gap_rate_mps.get_or_insert(gap_sample);
                *gap += a * (gap_sample - *gap);
                self.centre_error_px = s.centre_error_px[0].hypot(s.centre_error_px[1]);
                self.samples = self.samples.saturating_add(1);
                self.last_update_ns = Some(s.t_ns);
            } else if dt > 0.5 {
                // Too far apart to difference: start again from here.
                self.estimate_ned_mps = None;
                self.gap_rate_mps = None;
                self.samples = 0;
            }
        }
        if self.last.is_none_or(|(t, _)| s.t_ns > t) {
            self.last = Some((s.t_ns, rel_ned));
        }
    }

    /// The feed-forward at `t_ns` in the FCU's NED frame (north, east), m/s, limited to
    /// `max_mps`; zero until the estimate is warm, and after it went stale.
    pub fn feedforward_ned(&self, t_ns: u64) -> [f64; 2] {
        let Some(e) = self.usable_estimate(t_ns) else {
            return [0.0, 0.0];
        };
        let n = e[0].hypot(e[1]);
        if n > self.config.max_mps {
            e.map(|v| v * self.config.max_mps / n)
        } else {
            e
        }
    }

    /// [`PadMotion::feedforward_ned`] in the vehicle's yaw-rotated body axes (forward, right)
    /// for a vehicle whose FCU reports `yaw_rad`.
    pub fn feedforward_body(&self, t_ns: u64, yaw_rad: f64) -> [f64; 2] {
        if !yaw_rad.is_finite() {
            return [0.0, 0.0];
        }
        let e = self.feedforward_ned(t_ns);
        let (sy, cy) = yaw_rad.sin_cos();
        [cy * e[0] + sy * e[1], -sy * e[0] + cy * e[1]]
    }

    /// Takes one measurement of the pad's heading: `theta_deg` in the (levelled) image, as
    /// the controller servoes it to zero, with the FCU's yaw then. A deck that turns (a
    /// rover on a curve) turns the pad with it; the yaw servo alone lags it by rate / gain.
    pub fn update_yaw(&mut self, t_ns: u64, theta_deg: f64, vehicle_yaw_rad: f64) {
        if !self.config.enabled || !theta_deg.is_finite() || !vehicle_yaw_rad.is_finite() {
            return;
        }
        let yaw_deg = theta_deg + vehicle_yaw_rad.to_degrees();
        if let Some((t_prev, prev)) = self.last_yaw {
            let dt = t_ns.saturating_sub(t_prev) as f64 * 1e-9;
            if dt > 0.02 && dt <= 0.5 {
                // θ is wrapped by the pad's symmetry (±45° for a square): a change is taken
                // as the smallest turn that explains it.
                let d = (yaw_deg - prev + 45.0).rem_euclid(90.0) - 45.0;
                let sample = d / dt;
                let a = dt / (self.config.time_constant_s + dt);
                let e = self.yaw_rate_dps.get_or_insert(sample);
                *e += a * (sample - *e);
                self.yaw_samples = self.yaw_samples.saturating_add(1);
                self.last_yaw_update_ns = Some(t_ns);
            } else if dt > 0.5 {
                self.yaw_rate_dps = None;
                self.yaw_samples = 0;
            }
        }
        if self.last_yaw.is_none_or(|(t, _)| t_ns > t) {
            self.last_yaw = Some((t_ns, yaw_deg));
        }
    }

    /// The pad's yaw rate to feed forward at `t_ns`, rad/s (clockwise seen from above, as
    /// NED yaw), limited to `max_yaw_rate_radps`; zero until warm and once stale.
    pub fn yaw_rate_feedforward_radps(&self, t_ns: u64) -> f64 {
        match self.yaw_rate_dps {
            Some(r) if self.usable(self.last_yaw_update_ns, self.yaw_samples, t_ns) => {
                let m = self.config.max_yaw_rate_radps;
                r.to_radians().clamp(-m, m)
            }
            _ => 0.0,
        }
    }

    /// How fast the pad's velocity is changing at `t_ns` (a rover braking, accelerating or
    /// turning), m/s²: 0 until warm and once stale.
    pub fn acceleration_mps2(&self, t_ns: u64) -> f64 {
        match (self.speed_mps(t_ns), self.accel_ned_mps2) {
            (Some(_), Some(a)) => a[0].hypot(a[1]),
            _ => 0.0,
        }
    }

    /// The pad's speed over the ground at `t_ns`, m/s, not limited: None until the estimate
    /// is warm and once it went stale.
    pub fn speed_mps(&self, t_ns: u64) -> Option<f64> {
        self.usable_estimate(t_ns).map(|e| e[0].hypot(e[1]))
    }

    /// Whether the vehicle is falling behind the pad at `t_ns`: the distance to it growing
    /// faster than `too_fast_gap_rate_mps`, or the last centre error above
    /// `stop_error_px`. False until the estimate is warm and once it went stale.
    pub fn falling_behind(&self, t_ns: u64, stop_error_px: f64) -> bool {
        self.usable_estimate(t_ns).is_some()
            && (self
                .gap_rate_mps
                .is_some_and(|r| r > self.config.too_fast_gap_rate_mps)
                || self.centre_error_px > stop_error_px)
    }

    /// The velocity estimate when it may be used at `t_ns`.
    fn usable_estimate(&self, t_ns: u64) -> Option<[f64; 2]> {
        self.estimate_ned_mps
            .filter(|_| self.usable(self.last_update_ns, self.samples, t_ns))
    }

    /// An estimate updated last at `updated_ns` from `samples` measurements may be used at
    /// `t_ns`: enabled, warm (`warmup_frames`) and not stale (`hold_s`).
    fn usable(&self, updated_ns: Option<u64>, samples: u32, t_ns: u64) -> bool {
        let fresh =
            updated_ns.is_some_and(|t| t_ns.saturating_sub(t) as f64 * 1e-9 <= self.config.hold_s);
        self.config.enabled && fresh && samples >= self.config.warmup_frames
    }

    /// The estimate in the FCU's NED frame, m/s (None before the first).
    pub fn estimate_ned_mps(&self) -> Option<[f64; 2]> {
        self.estimate_ned_mps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vehicle that believes it moves at `v_fcu` (NED) while truly moving at `v_true`,
    /// over a static pad: the estimate converges to v_fcu − v_true, the FCU's error.
    #[test]
    fn the_estimate_is_the_fcu_error_over_a_static_pad() {
        let camera = CameraModel::default();
        let f = camera.focal_x_px();
        let mut m = PadMotion::new(FeedforwardConfig::default());
        let (yaw, h) = (0.7_f64, 2.0);
        let v_true = [0.2, -0.1];
        let v_fcu = [0.5, 0.1];
        let mut vehicle = [-1.0, 0.5];
        for k in 0..100u64 {
            let t_ns = k * 100_000_000;
            // Pad at the origin: relative position −vehicle, in NED; to body (yaw), to image.
            let rel = [-vehicle[0], -vehicle[1]];
            let (sy, cy) = yaw.sin_cos();
            let body = [cy * rel[0] + sy * rel[1], -sy * rel[0] + cy * rel[1]];
            // image x = body right, image y = −body forward.
            let err_px = [body[1] * f / h, -body[0] * f / h];
            let vb = [
                cy * v_fcu[0] + sy * v_fcu[1],
                -sy * v_fcu[0] + cy * v_fcu[1],
                0.0,
            ];
            m.update(
                &camera,
                &MotionSample {
                    t_ns,
                    centre_error_px: err_px,
                    height_m: h,
                    roll_rad: 0.0,
                    pitch_rad: 0.0,
                    yaw_rad: yaw,
                    velocity_body_mps: vb,
                },
            );
            vehicle[0] += v_true[0] * 0.1;
            vehicle[1] += v_true[1] * 0.1;
        }
        let e = m.estimate_ned_mps().unwrap_or([f64::NAN; 2]);
        assert!(
            (e[0] - 0.3).abs() < 1e-6 && (e[1] - 0.2).abs() < 1e-6,
            "{e:?}"
        );
        // In body axes, as a command: the same vector turned by the yaw.
        let ff = m.feedforward_body(9_900_000_000, yaw);
        let (sy, cy) = yaw.sin_cos();
        assert!((ff[0] - (cy * 0.3 + sy * 0.2)).abs() < 1e-6);
        // Stale after hold_s without a measurement.
        assert_eq!(m.feedforward_body(13_000_000_000, yaw), [0.0, 0.0]);
    }

    #[test]
    fn warm_up_limit_and_garbage() {
        let camera = CameraModel::default();
        let mut m = PadMotion::new(FeedforwardConfig::default());
        let sample = |k: u64, x: f64| MotionSample {
            t_ns: k * 100_000_000,
            centre_error_px: [x, 0.0],
            height_m: 3.0,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
            velocity_body_mps: [0.0; 3],
        };
        // The pad sweeps right at 100 px per frame at 3 m: 15 m/s, far over the limit.
        for k in 0..3 {
            m.update(&camera, &sample(k, 100.0 * k as f64));
        }
        assert_eq!(
            m.feedforward_body(300_000_000, 0.0),
            [0.0, 0.0],
            "warming up"
        );
        for k in 3..20 {
            m.update(&camera, &sample(k, 100.0 * k as f64));
        }
        let ff = m.feedforward_body(1_900_000_000, 0.0);
        assert!((ff[0].hypot(ff[1]) - 1.5).abs() < 1e-9, "{ff:?}");
        let before = m.estimate_ned_mps();
        m.update(
            &camera,
            &MotionSample {
                height_m: f64::NAN,
                ..sample(20, 0.0)
            },
        );
        assert_eq!(m.estimate_ned_mps(), before, "a NaN changes nothing");
    }

    /// A pad that only seems fast (the FCU believes it flies 1.7 m/s while keeping 0.4 m
    /// behind a 1.1 m/s pad) is being followed; one that pulls away, or is held only far off
    /// in the image, is not.
    #[test]
    fn falling_behind_is_the_gap_growing_not_the_speed() {
        let camera = CameraModel::default();
        let f = camera.focal_x_px();
        let h = 2.0;
        // The pad 0.4 m ahead (body forward = image −y), gap growing at `gap_rate` m/s.
        let run = |gap_rate: f64, v_fcu: f64| {
            let mut m = PadMotion::new(FeedforwardConfig::default());
            for k in 0..30u64 {
                let gap_m = 0.4 + gap_rate * k as f64 * 0.1;
                m.update(
                    &camera,
                    &MotionSample {
                        t_ns: k * 100_000_000,
                        centre_error_px: [0.0, -gap_m * f / h],
                        height_m: h,
                        roll_rad: 0.0,
                        pitch_rad: 0.0,
                        yaw_rad: 0.0,
                        velocity_body_mps: [v_fcu, 0.0, 0.0],
                    },
                );
            }
            m
        };
        let t = 2_900_000_000;
        let seems_fast = run(0.0, 1.7);
        assert!(seems_fast.speed_mps(t).is_some_and(|s| s > 1.5));
        assert!(!seems_fast.falling_behind(t, 90.0));
        let pulling_away = run(0.5, 1.5);
        assert!(pulling_away.speed_mps(t).is_some_and(|s| s > 1.9));
        assert!(pulling_away.falling_behind(t, 1e9));
        // Held still but 0.4 m off at 2 m: further than a descent continues at.
        assert!(seems_fast.falling_behind(t, 0.3 * f / h));
        // Stale: nothing is claimed.
        assert!(!pulling_away.falling_behind(t + 4_000_000_000, 1e9));
    }
}
