//! Wind compensation from the commanded versus the measured velocity: a disturbance observer
//! around the FCU's velocity loop.
//!
//! The FCU flies the commanded velocity through its own loop, which a gust pushes off: PX4's
//! (MPC_XY_VEL_P_ACC 1.8, I 0.4) lets a 1 m/s² gust leave it 0.5 m/s off the command for
//! seconds, long enough to carry the vehicle 20 cm off the pad in the last metre. The observer
//! models that loop as a first-order lag (`fcu_time_constant_s`) from the command actually
//! sent: what the FCU should be flying now. The difference from what it measures is the
//! disturbance the loop has not rejected (in calm air, the model's error only), low-passed,
//! and added to the command, so the FCU is asked for what it takes to fly the intended
//! velocity. Gusts are slow (Dryden, L = 50 m: seconds) next to the loop's half a second, so
//! most of them go.
//!
//! Everything is in the FCU's NED frame (the wind does not turn as the vehicle yaws).

use serde::{Deserialize, Serialize};

use crate::mapping::body_to_ned;

/// `[control.wind]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindCompensationConfig {
    pub enabled: bool,
    /// The FCU's velocity loop as a first-order lag, s (PX4: about 1 / MPC_XY_VEL_P_ACC).
    pub fcu_time_constant_s: f64,
    /// Low-pass of the disturbance estimate, s: longer is smoother and slower to follow.
    pub filter_time_constant_s: f64,
    /// Largest compensation ever added, m/s (horizontal).
    pub max_mps: f64,
    /// Below this height the estimate is held, not updated, m: touching down, the ground
    /// stops the vehicle whatever it is told, which is no gust.
    pub hold_below_height_m: f64,
}

impl Default for WindCompensationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            fcu_time_constant_s: 0.5,
            filter_time_constant_s: 0.15,
            max_mps: 1.0,
            hold_below_height_m: 0.2,
        }
    }
}

/// The observer.
#[derive(Debug, Clone, Default)]
pub struct WindCompensation {
    config: WindCompensationConfig,
    /// What the FCU's loop should be flying now, from the commands sent (north, east), m/s.
    predicted_ned_mps: Option<[f64; 2]>,
    /// The last command sent (north, east), m/s, and when.
    last_command: Option<(u64, [f64; 2])>,
    /// The disturbance estimate (north, east), m/s: predicted minus measured, low-passed.
    estimate_ned_mps: [f64; 2],
}

impl WindCompensation {
    pub fn new(config: WindCompensationConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// Forgets everything (nothing commanded: not flying, or someone else flies).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    /// The FCU's velocity at `t_ns` (body FRD and its attitude) at `height_m` above the
    /// ground (None: unknown): updates the estimate.
    pub fn measure(
        &mut self,
        t_ns: u64,
        velocity_body_mps: [f64; 3],
        roll_rad: f64,
        pitch_rad: f64,
        yaw_rad: f64,
        height_m: Option<f64>,
    ) {
        if !self.config.enabled || height_m.is_some_and(|h| h < self.config.hold_below_height_m) {
            return;
        }
        let v = velocity_body_mps;
        if !(v.iter().all(|x| x.is_finite())
            && roll_rad.is_finite()
            && pitch_rad.is_finite()
            && yaw_rad.is_finite())
        {
            return;
        }
        let r = body_to_ned(roll_rad, pitch_rad, yaw_rad);
        let measured = [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        ];
        let Some((t_cmd, command)) = self.last_command else {
            // Nothing sent yet: the loop is where it is.
            self.predicted_ned_mps = Some(measured);
            return;
        };
        let dt = t_ns.saturating_sub(t_cmd) as f64 * 1e-9;
        if !(0.0..=0.5).contains(&dt) {
            // A gap: the model has lost track of the loop.
            self.reset();
            self.predicted_ned_mps = Some(measured);
            return;
        }
        let predicted = self.predicted_ned_mps.unwrap_or(measured);
        let a = 1.0 - (-dt / self.config.fcu_time_constant_s).exp();
        let predicted = [
            predicted[0] + a * (command[0] - predicted[0]),
            predicted[1] + a * (command[1] - predicted[1]),
        ];
        self.predicted_ned_mps = Some(predicted);
        let b = 1.0 - (-dt / self.config.filter_time_constant_s).exp();
        let mut e = [
            self.estimate_ned_mps[0] + b * (predicted[0] - measured[0] - self.estimate_ned_mps[0]),
            self.estimate_ned_mps[1] + b * (predicted[1] - measured[1] - self.estimate_ned_mps[1]),
        ];
        let norm = e[0].hypot(e[1]);
        if norm > self.config.max_mps {
            e = e.map(|x| x * self.config.max_mps / norm);
        }
        self.estimate_ned_mps = e;
    }

    /// The compensation to add to a command, body (forward, right), m/s.
    pub fn compensation_body(&self, yaw_rad: f64) -> [f64; 2] {
        let [n, e] = self.estimate_ned_mps;
        if !self.config.enabled || !yaw_rad.is_finite() {
            return [0.0, 0.0];
        }
        let (s, c) = yaw_rad.sin_cos();
        [c * n + s * e, -s * n + c * e]
    }

    /// The estimate (north, east), m/s.
    pub fn estimate_ned_mps(&self) -> [f64; 2] {
        self.estimate_ned_mps
    }

    /// The command sent at `t_ns`, body (forward, right), m/s, with the FCU's yaw.
    pub fn commanded(&mut self, t_ns: u64, body_mps: [f64; 2], yaw_rad: f64) {
        if !self.config.enabled || !yaw_rad.is_finite() || !body_mps.iter().all(|v| v.is_finite()) {
            return;
        }
        let (s, c) = yaw_rad.sin_cos();
        let [x, y] = body_mps;
        self.last_command = Some((t_ns, [c * x - s * y, s * x + c * y]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A first-order loop with time constant τ that a steady disturbance pushes at `push`
    /// m/s: the observer's compensation cancels the push.
    fn fly(push_mps: f64, tau_s: f64, seconds: f64) -> (f64, [f64; 2]) {
        let mut w = WindCompensation::new(WindCompensationConfig::default());
        let dt = 0.05;
        let mut v = [0.0, 0.0];
        let desired = [0.2, 0.0];
        let mut t_ns = 0u64;
        for _ in 0..(seconds / dt) as usize {
            w.measure(t_ns, [v[0], v[1], 0.0], 0.0, 0.0, 0.0, None);
            let comp = w.compensation_body(0.0);
            let cmd = [desired[0] + comp[0], desired[1] + comp[1]];
            w.commanded(t_ns, cmd, 0.0);
            // The loop flies toward the command, pushed east by the disturbance (which its
            // own integrator has not caught up with).
            let a = 1.0 - (-dt / tau_s).exp();
            v = [
                v[0] + a * (cmd[0] - v[0]),
                v[1] + a * (cmd[1] - push_mps - v[1]),
            ];
            t_ns += (dt * 1e9) as u64;
        }
        (
            (v[0] - desired[0]).hypot(v[1] - desired[1]),
            w.estimate_ned_mps(),
        )
    }

    #[test]
    fn a_steady_push_is_cancelled_and_calm_air_leaves_the_command_alone() {
        let (err, est) = fly(0.5, 0.5, 5.0);
        assert!(err < 0.02, "still {err} m/s off with the observer");
        assert!((est[1] - 0.5).abs() < 0.03, "estimate {est:?}");
        let (err, est) = fly(0.0, 0.5, 5.0);
        assert!(
            err < 1e-4 && est[0].abs() < 1e-9 && est[1].abs() < 1e-9,
            "{err} {est:?}"
        );
    }

    #[test]
    fn a_wrong_model_still_converges_and_the_estimate_is_bounded() {
        // The loop twice as slow as modelled: the transient error is the model's, the push
        // still goes.
        let (err, _) = fly(0.5, 1.0, 10.0);
        assert!(err < 0.05, "{err}");
        let (_, est) = fly(5.0, 0.5, 10.0);
        assert!(est[0].hypot(est[1]) <= 1.0 + 1e-9, "{est:?}");
    }

    #[test]
    fn a_gap_in_the_commands_restarts_the_model() {
        let mut w = WindCompensation::new(WindCompensationConfig::default());
        w.measure(0, [0.0; 3], 0.0, 0.0, 0.0, None);
        w.commanded(0, [1.0, 0.0], 0.0);
        w.measure(50_000_000, [0.0; 3], 0.0, 0.0, 0.0, None);
        assert!(w.estimate_ned_mps()[0] > 0.0);
        w.measure(2_000_000_000, [0.0; 3], 0.0, 0.0, 0.0, None);
        assert_eq!(w.estimate_ned_mps(), [0.0, 0.0]);
        let nan = [f64::NAN; 3];
        w.measure(2_050_000_000, nan, 0.0, 0.0, 0.0, None);
        assert_eq!(w.estimate_ned_mps(), [0.0, 0.0]);
    }
}
