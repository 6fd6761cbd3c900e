//! Helpers shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use msgs::PadObservation;
use track::{CHI2_5DOF_999, PadTracker, TrackerConfig};

/// 10 Hz frame interval, the paper's fixed rate.
pub const FRAME_10HZ_NS: u64 = 100_000_000;

/// An observation with measurement `z = [xc, yc, w, h, θ]`.
pub fn obs(t_ns: u64, z: [f64; 5]) -> PadObservation {
    let [xc, yc, w, h, _] = z;
    PadObservation {
        t_ns,
        centre_px: [xc, yc],
        corners_px: [
            [xc - w / 2.0, yc - h / 2.0],
            [xc + w / 2.0, yc - h / 2.0],
            [xc + w / 2.0, yc + h / 2.0],
            [xc - w / 2.0, yc + h / 2.0],
        ],
        width_px: w,
        height_px: h,
        theta_deg: z[4],
        inliers: 40,
    }
}

/// Paper preset with the gate off (the default).
pub fn paper_tracker() -> PadTracker {
    PadTracker::new(TrackerConfig::default()).unwrap()
}

/// Paper preset with the 99.9 % χ² gate on.
pub fn gated_tracker() -> PadTracker {
    PadTracker::new(TrackerConfig {
        gate_nis: CHI2_5DOF_999,
        ..TrackerConfig::default()
    })
    .unwrap()
}

/// Small deterministic PRNG (xorshift64*) so tests need no extra dependency.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.max(1))
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn gauss(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Standard deviations matching the paper's R: sqrt(diag(R)).
pub const PAPER_R_STD: [f64; 5] = [0.01, 0.01, 0.1, 0.1, 0.1];

/// A pad moving at constant image velocity, observed with noise `noise_std` per component.
#[derive(Debug, Clone)]
pub struct CvTarget {
    pub z0: [f64; 5],
    pub rate_per_s: [f64; 5],
    pub noise_std: [f64; 5],
    pub rng: Rng,
}

impl CvTarget {
    /// True `[xc, yc, w, h, θ]` at `t_s` (θ not wrapped).
    pub fn truth(&self, t_s: f64) -> [f64; 5] {
        std::array::from_fn(|i| self.z0[i] + self.rate_per_s[i] * t_s)
    }

    pub fn measure(&mut self, t_s: f64) -> [f64; 5] {
        let truth = self.truth(t_s);
        std::array::from_fn(|i| truth[i] + self.noise_std[i] * self.rng.gauss())
    }
}

/// The canonical moving pad: (12, −7) px/s, fixed size and angle.
pub fn moving_pad(seed: u64) -> CvTarget {
    CvTarget {
        z0: [320.0, 240.0, 80.0, 78.0, 10.0],
        rate_per_s: [12.0, -7.0, 0.0, 0.0, 0.0],
        noise_std: PAPER_R_STD,
        rng: Rng::new(seed),
    }
}

pub fn ns_to_s(t_ns: u64) -> f64 {
    t_ns as f64 / 1e9
}
