//! A PID controller as the paper discretises it (trapezoidal integration), with what a real
//! loop needs on top: derivative on the measurement through a low-pass filter (a setpoint step
//! does not kick), a clamped integrator that stops integrating into saturation (anti-windup),
//! output limits, and Δt from timestamps.

use serde::{Deserialize, Serialize};

use crate::error::ControlError;

/// Gains and limits of one PID.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidConfig {
    /// Proportional gain, output per unit of error.
    pub kp: f64,
    /// Integral gain, output per unit of error per second.
    pub ki: f64,
    /// Derivative gain, output per unit of error rate (unit/s).
    pub kd: f64,
    /// The output is clamped to ±this.
    pub output_limit: f64,
    /// The integral term is clamped to ±this (same unit as the output).
    pub integrator_limit: f64,
    /// Cut-off of the derivative's first-order low-pass filter, Hz (0: no filter).
    pub derivative_cutoff_hz: f64,
    /// A gap between samples longer than this restarts the derivative and skips integration.
    pub max_dt_s: f64,
}

impl Default for PidConfig {
    fn default() -> Self {
        Self {
            kp: 0.0,
            ki: 0.0,
            kd: 0.0,
            output_limit: 1.0,
            integrator_limit: 0.5,
            derivative_cutoff_hz: 2.0,
            max_dt_s: 0.5,
        }
    }
}

impl PidConfig {
    pub fn validate(&self, name: &str) -> Result<(), ControlError> {
        let check = |field: &str, v: f64, ok: bool| {
            if v.is_finite() && ok {
                Ok(())
            } else {
                Err(ControlError::Config(format!(
                    "{name}.{field} = {v} is out of range"
                )))
            }
        };
        check("kp", self.kp, self.kp >= 0.0)?;
        check("ki", self.ki, self.ki >= 0.0)?;
        check("kd", self.kd, self.kd >= 0.0)?;
        check("output_limit", self.output_limit, self.output_limit > 0.0)?;
        check(
            "integrator_limit",
            self.integrator_limit,
            self.integrator_limit >= 0.0,
        )?;
        check(
            "derivative_cutoff_hz",
            self.derivative_cutoff_hz,
            self.derivative_cutoff_hz >= 0.0,
        )?;
        check("max_dt_s", self.max_dt_s, self.max_dt_s > 0.0)
    }
}

/// One PID loop's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    config: PidConfig,
    integral: f64,
    derivative: f64,
    last: Option<Sample>,
    output: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    t_ns: u64,
    error: f64,
    measurement: f64,
}

impl Pid {
    pub fn new(config: PidConfig) -> Self {
        Self {
            config,
            integral: 0.0,
            derivative: 0.0,
            last: None,
            output: 0.0,
        }
    }

    pub fn config(&self) -> &PidConfig {
        &self.config
    }

    /// The integral term (for tests and logs).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Forgets the past: integral, derivative and the last sample.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.derivative = 0.0;
        self.last = None;
        self.output = 0.0;
    }

    /// One step: error = setpoint − measurement at time `t_ns`. Returns the output, always
    /// finite and within ±output_limit. A non-finite input returns 0 and leaves the state as
    /// it was; a timestamp that does not advance returns the previous output.
    pub fn update(&mut self, t_ns: u64, setpoint: f64, measurement: f64) -> f64 {
        let c = self.config;
        if !(setpoint.is_finite() && measurement.is_finite()) {
            return 0.0;
        }
        let error = setpoint - measurement;
        let p = c.kp * error;
        let dt_s = match self.last {
            Some(last) if t_ns <= last.t_ns => return self.output,
            Some(last) => Some((t_ns - last.t_ns) as f64 * 1e-9).filter(|dt| *dt <= c.max_dt_s),
            None => None,
        };
        if let (Some(dt), Some(last)) = (dt_s, self.last) {
            // Derivative of the measurement, not the error: a setpoint step does not kick.
            let raw = -(measurement - last.measurement) / dt;
            let alpha = if c.derivative_cutoff_hz > 0.0 {
                let tau = 1.0 / (std::f64::consts::TAU * c.derivative_cutoff_hz);
                dt / (tau + dt)
            } else {
                1.0
            };
            self.derivative += alpha * (raw - self.derivative);
            // Trapezoidal integration, as the paper discretises it.
            let step = c.ki * 0.5 * (error + last.error) * dt;
            let unsaturated = p + self.integral + step + c.kd * self.derivative;
            // Anti-windup: do not integrate further into saturation.
            let winding = (unsaturated > c.output_limit && step > 0.0)
                || (unsaturated < -c.output_limit && step < 0.0);
            if !winding {
                self.integral =
                    (self.integral + step).clamp(-c.integrator_limit, c.integrator_limit);
            }
        } else {
            // First sample or after a long gap: no rate to speak of.
            self.derivative = 0.0;
        }
        self.last = Some(Sample {
            t_ns,
            error,
            measurement,
        });
        let out =
            (p + self.integral + c.kd * self.derivative).clamp(-c.output_limit, c.output_limit);
        self.output = if out.is_finite() { out } else { 0.0 };
        self.output
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn pid(kp: f64, ki: f64, kd: f64) -> Pid {
        Pid::new(PidConfig {
            kp,
            ki,
            kd,
            output_limit: 10.0,
            integrator_limit: 5.0,
            derivative_cutoff_hz: 0.0,
            max_dt_s: 1.0,
        })
    }

    #[test]
    fn proportional_only() {
        let mut p = pid(2.0, 0.0, 0.0);
        assert_eq!(p.update(0, 1.0, 0.25), 1.5);
    }

    #[test]
    fn trapezoidal_integral() {
        let mut p = pid(0.0, 1.0, 0.0);
        p.update(0, 0.0, 0.0); // error 0
        let out = p.update(100 * MS, 0.0, -2.0); // error 2 → area (0 + 2)/2 · 0.1
        assert!((out - 0.1).abs() < 1e-12, "{out}");
        let out = p.update(200 * MS, 0.0, -2.0); // + (2 + 2)/2 · 0.1
        assert!((out - 0.3).abs() < 1e-12, "{out}");
    }

    #[test]
    fn setpoint_step_does_not_kick_the_derivative() {
        let mut p = pid(0.0, 0.0, 1.0);
        p.update(0, 0.0, 5.0);
        let out = p.update(100 * MS, 100.0, 5.0);
        assert_eq!(out, 0.0, "measurement did not move");
        let out = p.update(200 * MS, 100.0, 6.0);
        assert!(
            (out + 10.0).abs() < 1e-9,
            "rising measurement: −kd·rate, {out}"
        );
    }

    #[test]
    fn integrator_is_clamped_and_does_not_wind_into_saturation() {
        let mut p = pid(1.0, 10.0, 0.0);
        let mut t = 0;
        for _ in 0..1000 {
            t += 10 * MS;
            let out = p.update(t, 100.0, 0.0);
            assert!(out <= 10.0);
            assert!(p.integral() <= 5.0);
        }
        // P alone saturates: the integral must not have grown while saturated.
        assert_eq!(p.integral(), 0.0);
        // Error reverses: the output follows at once instead of unwinding a huge integral.
        // P −10 plus one fresh trapezoid 10·½·(100 − 10)·0.01 = 4.5 on an empty integral: −5.5.
        // (A wound-up integral at its clamp of 5 would give −0.5.)
        let out = p.update(t + 10 * MS, 0.0, 10.0);
        assert!((out + 5.5).abs() < 1e-9, "{out}");
    }

    #[test]
    fn bad_time_and_bad_numbers() {
        let mut p = pid(1.0, 1.0, 1.0);
        let first = p.update(1000, 1.0, 0.0);
        assert_eq!(p.update(1000, 5.0, 0.0), first, "repeated timestamp");
        assert_eq!(p.update(500, 5.0, 0.0), first, "time going backwards");
        assert_eq!(p.update(2000, f64::NAN, 0.0), 0.0);
        assert_eq!(p.update(3000, 1.0, f64::INFINITY), 0.0);
        // After a gap longer than max_dt, no derivative spike from the jump.
        let mut p = pid(0.0, 0.0, 1.0);
        p.update(0, 0.0, 0.0);
        assert_eq!(p.update(5_000 * MS, 0.0, 50.0), 0.0);
    }

    #[test]
    fn derivative_filter_smooths_a_measurement_step() {
        let mut p = Pid::new(PidConfig {
            kp: 0.0,
            ki: 0.0,
            kd: 1.0,
            output_limit: 1e9,
            integrator_limit: 0.0,
            derivative_cutoff_hz: 1.0,
            max_dt_s: 1.0,
        });
        p.update(0, 0.0, 0.0);
        let first = p.update(100 * MS, 0.0, 1.0);
        // Unfiltered this is −10; a 1 Hz filter at 10 Hz lets through 0.1/(0.159 + 0.1).
        assert!(first < 0.0 && first > -5.0, "{first}");
    }
}
