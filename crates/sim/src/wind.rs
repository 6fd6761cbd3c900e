//! Wind: a mean vector plus Dryden turbulence.
//!
//! The Dryden model (MIL-F-8785C, MIL-HDBK-1797) shapes white noise into gusts whose spectra
//! depend on a scale length L and the speed V at which the vehicle moves through the (frozen)
//! turbulence field. With T = L / V:
//!
//! - longitudinal (along the mean wind): `H_u(s) = σ·√(2T) / (1 + T s)`
//! - lateral and vertical: `H_v(s) = H_w(s) = σ·√T · (1 + √3·T s) / (1 + T s)²`
//!
//! driven by unit white noise; the gains make each component's variance exactly σ². The
//! filters are discretised exactly (zero-order-hold state transition and the exact process
//! noise covariance), so the gust statistics do not depend on the physics rate. This crate
//! uses one σ and one L for all three axes (a configurable gust intensity rather than the
//! handbook's height-dependent tables).

use crate::config::WindConfig;
use crate::math::{V3, add, norm, sub};
use crate::rng::SplitMix64;

/// Below this the turbulence would freeze (T = L/V → ∞): V is floored here, m/s.
pub const MIN_TURBULENCE_AIRSPEED_MPS: f64 = 1.0;

const SQRT3: f64 = 1.732_050_807_568_877_2;

/// Dryden gusts along the three wind axes (u along the mean wind, v to its right, w down).
#[derive(Debug, Clone, PartialEq)]
pub struct DrydenGust {
    sigma_mps: f64,
    length_m: f64,
    /// The current time constant L / V, s.
    t_s: f64,
    /// Longitudinal first-order state (the u gust itself).
    u: f64,
    /// Lateral second-order states.
    v: [f64; 2],
    /// Vertical second-order states.
    w: [f64; 2],
    rng: SplitMix64,
}

impl DrydenGust {
    /// Gusts of intensity `sigma_mps` and scale length `length_m`, started from the stationary
    /// distribution at `airspeed_mps` (so the statistics hold from t = 0), seeded with `seed`.
    pub fn new(sigma_mps: f64, length_m: f64, airspeed_mps: f64, seed: u64) -> Self {
        let t = length_m / floor_airspeed(airspeed_mps);
        let mut g = Self {
            sigma_mps,
            length_m,
            t_s: t,
            u: 0.0,
            v: [0.0; 2],
            w: [0.0; 2],
            rng: SplitMix64::new(seed),
        };
        if sigma_mps > 0.0 {
            g.u = sigma_mps * g.rng.next_normal();
            g.v = stationary_second_order(t, &mut g.rng);
            g.w = stationary_second_order(t, &mut g.rng);
        }
        g
    }

    /// Advances by `dt_s` at `airspeed_mps` through the turbulence field and returns the gust
    /// `[u, v, w]`, m/s.
    pub fn step(&mut self, dt_s: f64, airspeed_mps: f64) -> V3 {
        if self.sigma_mps <= 0.0 || !dt_s.is_finite() || dt_s <= 0.0 {
            return self.current();
        }
        let t = self.length_m / floor_airspeed(airspeed_mps);
        self.t_s = t;
        // First order: exact Ornstein–Uhlenbeck update, stationary std σ.
        let a = (-dt_s / t).exp();
        self.u = a * self.u + self.sigma_mps * (1.0 - a * a).sqrt() * self.rng.next_normal();
        let disc = SecondOrderStep::new(t, dt_s);
        disc.apply(&mut self.v, &mut self.rng);
        disc.apply(&mut self.w, &mut self.rng);
        self.current()
    }

    /// The gust `[u, v, w]` of the last step, m/s.
    pub fn current(&self) -> V3 {
        if self.sigma_mps <= 0.0 {
            return [0.0; 3];
        }
        let k = self.sigma_mps * self.t_s.sqrt();
        [
            self.u,
            k * second_order_output(self.v),
            k * second_order_output(self.w),
        ]
    }
}

fn floor_airspeed(airspeed_mps: f64) -> f64 {
    if airspeed_mps.is_finite() {
        airspeed_mps.max(MIN_TURBULENCE_AIRSPEED_MPS)
    } else {
        MIN_TURBULENCE_AIRSPEED_MPS
    }
}

/// Output of `(1 + √3 T s)/(1 + T s)²` from its two cascaded first-order states.
fn second_order_output(x: [f64; 2]) -> f64 {
    SQRT3 * x[0] + (1.0 - SQRT3) * x[1]
}

/// A sample of the stationary state of the cascade driven by unit white noise:
/// covariance [[1/(2T), 1/(4T)], [1/(4T), 1/(4T)]].
fn stationary_second_order(t: f64, rng: &mut SplitMix64) -> [f64; 2] {
    let (p11, p12, p22) = (0.5 / t, 0.25 / t, 0.25 / t);
    let l11 = p11.sqrt();
    let l21 = p12 / l11;
    let l22 = (p22 - l21 * l21).max(0.0).sqrt();
    let (g1, g2) = (rng.next_normal(), rng.next_normal());
    [l11 * g1, l21 * g1 + l22 * g2]
}

/// The exact discretisation of x1' = (w − x1)/T, x2' = (x1 − x2)/T over one step.
struct SecondOrderStep {
    /// e^{−h/T}
    e: f64,
    /// h/T
    h_over_t: f64,
    /// Cholesky factor of the process noise covariance.
    l11: f64,
    l21: f64,
    l22: f64,
}

impl SecondOrderStep {
    fn new(t: f64, h: f64) -> Self {
        let c = 2.0 / t;
        let x = c * h;
        let ex = (-x).exp();
        let one_minus = -(-x).exp_m1();
        // ∫₀ʰ τⁿ e^{−cτ} dτ for n = 0, 1, 2, written to avoid cancellation at small x.
        let i0 = one_minus / c;
        let i1 = (one_minus - x * ex) / (c * c);
        let i2 = (2.0 * one_minus - ex * (x * x + 2.0 * x)) / (c * c * c);
        let q11 = i0 / (t * t);
        let q12 = i1 / (t * t * t);
        let q22 = i2 / (t * t * t * t);
        let l11 = q11.sqrt();
        let l21 = if l11 > 0.0 { q12 / l11 } else { 0.0 };
        let l22 = (q22 - l21 * l21).max(0.0).sqrt();
        Self {
            e: (-h / t).exp(),
            h_over_t: h / t,
            l11,
            l21,
            l22,
        }
    }

    fn apply(&self, s: &mut [f64; 2], rng: &mut SplitMix64) {
        let (g1, g2) = (rng.next_normal(), rng.next_normal());
        let x1 = self.e * s[0];
        let x2 = self.e * (self.h_over_t * s[0] + s[1]);
        s[0] = x1 + self.l11 * g1;
        s[1] = x2 + self.l21 * g1 + self.l22 * g2;
    }
}

/// The wind acting on the vehicle: the mean plus Dryden gusts, in NED.
#[derive(Debug, Clone, PartialEq)]
pub struct WindModel {
    mean_ned_mps: V3,
    /// Unit vector (north, east) of the longitudinal gust axis: the mean wind's horizontal
    /// direction, north in calm air.
    axis_ne: [f64; 2],
    gust: DrydenGust,
    current_ned_mps: V3,
}

impl WindModel {
    /// A wind model for `config`, its gusts seeded with `seed`.
    pub fn new(config: &WindConfig, seed: u64) -> Self {
        let m = config.mean_ned_mps;
        let h = (m[0] * m[0] + m[1] * m[1]).sqrt();
        let axis_ne = if h > 1e-6 {
            [m[0] / h, m[1] / h]
        } else {
            [1.0, 0.0]
        };
        let gust = DrydenGust::new(config.gust_sigma_mps, config.gust_length_m, norm(m), seed);
        let mut w = Self {
            mean_ned_mps: m,
            axis_ne,
            gust,
            current_ned_mps: m,
        };
        w.current_ned_mps = add(m, w.gust_to_ned(w.gust.current()));
        w
    }

    fn gust_to_ned(&self, g: V3) -> V3 {
        let [cn, ce] = self.axis_ne;
        // u along the axis, v 90° to its right (clockwise seen from above), w down.
        [cn * g[0] - ce * g[1], ce * g[0] + cn * g[1], g[2]]
    }

    /// Advances the gusts by `dt_s` for a vehicle moving at `vehicle_velocity_ned_mps`, and
    /// returns the wind (mean + gust), NED m/s.
    pub fn step(&mut self, dt_s: f64, vehicle_velocity_ned_mps: V3) -> V3 {
        // The vehicle moves through the frozen field at its speed relative to the mean air.
        let airspeed = norm(sub(vehicle_velocity_ned_mps, self.mean_ned_mps));
        let g = self.gust.step(dt_s, airspeed);
        self.current_ned_mps = add(self.mean_ned_mps, self.gust_to_ned(g));
        self.current_ned_mps
    }

    /// The wind of the last step, NED m/s.
    pub fn current_ned_mps(&self) -> V3 {
        self.current_ned_mps
    }
}
