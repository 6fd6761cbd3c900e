//! Helpers shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use msgs::VelocityCommand;
use sim::{FlightMode, SimConfig, Simulator, VehicleState};

/// Physics period at the default 250 Hz, s.
pub const DT: f64 = 0.004;

pub fn cmd(vx: f64, vy: f64, vz: f64, yaw_rate: f64) -> VelocityCommand {
    VelocityCommand {
        vx_mps: vx,
        vy_mps: vy,
        vz_mps: vz,
        yaw_rate_radps: yaw_rate,
    }
}

/// Hovering at `z` with `yaw`, switched to Offboard with a zero setpoint.
pub fn offboard_at(config: SimConfig, z: f64, yaw: f64, seed: u64) -> Simulator {
    let mut s = Simulator::new_hovering(config, [0.0, 0.0, z], yaw, seed).unwrap();
    s.set_velocity_setpoint(&cmd(0.0, 0.0, 0.0, 0.0));
    s.request_mode(FlightMode::Offboard).unwrap();
    s
}

/// Streams `c` at 50 Hz for `duration_s`, calling `f` after each 20 ms.
pub fn stream(
    s: &mut Simulator,
    c: &VelocityCommand,
    duration_s: f64,
    mut f: impl FnMut(f64, &VehicleState),
) {
    let n = (duration_s / 0.02).round() as usize;
    for i in 0..n {
        s.set_velocity_setpoint(c);
        s.step(0.02);
        f((i + 1) as f64 * 0.02, &s.state());
    }
}

/// Step-response figures of a recorded response to a unit-normalised step.
#[derive(Debug, Clone, Copy)]
pub struct StepMetrics {
    /// 10 % → 90 %, s.
    pub rise_s: f64,
    /// Last time outside ±`band` of the target, s.
    pub settle_s: f64,
    /// Peak above the target, fraction of the step.
    pub overshoot: f64,
}

pub fn step_metrics(samples: &[(f64, f64)], target: f64, band: f64) -> StepMetrics {
    let t10 = samples
        .iter()
        .find(|(_, v)| *v >= 0.1 * target)
        .map_or(f64::INFINITY, |s| s.0);
    let t90 = samples
        .iter()
        .find(|(_, v)| *v >= 0.9 * target)
        .map_or(f64::INFINITY, |s| s.0);
    let settle_s = samples
        .iter()
        .filter(|(_, v)| ((v - target) / target).abs() > band)
        .map(|s| s.0)
        .fold(0.0, f64::max);
    let peak = samples
        .iter()
        .map(|s| s.1)
        .fold(f64::NEG_INFINITY, f64::max);
    StepMetrics {
        rise_s: t90 - t10,
        settle_s,
        overshoot: ((peak - target) / target).max(0.0),
    }
}

pub fn tilt_rad(s: &VehicleState) -> f64 {
    s.body_to_ned[2][2].clamp(-1.0, 1.0).acos()
}

pub fn horizontal_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
