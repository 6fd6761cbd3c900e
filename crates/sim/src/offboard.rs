//! Offboard setpoints as PX4 stores them after its MAVLink receiver: a trajectory setpoint
//! (position, velocity, acceleration, yaw, yaw rate, each axis optional) or an attitude
//! setpoint (attitude or body rates, with a collective thrust), in the local NED frame.
//!
//! The receiver turns SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT / SET_ATTITUDE_TARGET into
//! these (frames, masks, rotations: [`crate::mavlink_vehicle`]); [`Simulator`] checks them as
//! PX4's `PositionControl::_inputValid` does and flies them.
//!
//! [`Simulator`]: crate::Simulator

use serde::{Deserialize, Serialize};

/// PX4's `trajectory_setpoint` in the local NED frame; `None` is PX4's NaN (not controlled).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrajectoryTarget {
    /// Position, NED m.
    pub position_ned_m: [Option<f64>; 3],
    /// Velocity (with a position: its feed-forward), NED m/s.
    pub velocity_ned_mps: [Option<f64>; 3],
    /// Acceleration (with a velocity or position: the velocity loop's feed-forward), NED m/s².
    pub acceleration_ned_mps2: [Option<f64>; 3],
    /// Heading, rad. `None` with no yaw rate either holds nothing: the heading drifts as the
    /// rate loop lets it (PX4 replaces a NaN yaw by the current one).
    pub yaw_rad: Option<f64>,
    /// Yaw rate feed-forward, rad/s.
    pub yaw_rate_radps: Option<f64>,
}

impl TrajectoryTarget {
    /// Velocity control on every axis, with a yaw rate (the daemon's setpoint).
    pub fn velocity(velocity_ned_mps: [f64; 3], yaw_rate_radps: f64) -> Self {
        Self {
            velocity_ned_mps: velocity_ned_mps.map(Some),
            yaw_rate_radps: Some(yaw_rate_radps),
            ..Self::default()
        }
    }

    /// PX4's `PositionControl::_inputValid`: every axis has a position, velocity or
    /// acceleration; x and y come in pairs for each; every value is finite. PX4's position
    /// controller switches to its failsafe setpoint on an invalid one; here it is refused at
    /// reception (it never feeds the offboard stream), with the reason.
    pub fn check(&self) -> Result<(), String> {
        let groups = [
            ("position", self.position_ned_m),
            ("velocity", self.velocity_ned_mps),
            ("acceleration", self.acceleration_ned_mps2),
        ];
        for (name, v) in groups {
            if v.iter().flatten().any(|x| !x.is_finite()) {
                return Err(format!("{name} {v:?} is not finite"));
            }
            if v[0].is_some() != v[1].is_some() {
                return Err(format!(
                    "{name} x and y must be given together (PX4 controls them as a pair)"
                ));
            }
        }
        for (axis, name) in ["x (north)", "y (east)", "z (down)"].iter().enumerate() {
            if groups.iter().all(|(_, v)| v[axis].is_none()) {
                return Err(format!(
                    "axis {name} has no position, velocity or acceleration: PX4 needs one on every axis"
                ));
            }
        }
        for (name, v) in [("yaw", self.yaw_rad), ("yaw rate", self.yaw_rate_radps)] {
            if v.is_some_and(|x| !x.is_finite()) {
                return Err(format!("{name} {v:?} is not finite"));
            }
        }
        Ok(())
    }
}

/// PX4's `vehicle_attitude_setpoint` / `vehicle_rates_setpoint` from SET_ATTITUDE_TARGET.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AttitudeTarget {
    /// Body (FRD) → NED attitude quaternion (w, x, y, z); `None` flies the body rates alone.
    pub attitude: Option<[f64; 4]>,
    /// Body rates (p, q, r), rad/s: with an attitude, PX4 uses only the yaw rate as a
    /// feed-forward; without one, the rate setpoint itself (an absent axis is 0).
    pub body_rates_radps: [Option<f64>; 3],
    /// Collective thrust along body −z, fraction of the maximum, 0..=1.
    pub thrust: f64,
}

impl AttitudeTarget {
    /// Finite values, a quaternion of non-zero norm (normalised when flown), thrust in 0..=1,
    /// and an attitude or at least one rate.
    pub fn check(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.thrust) {
            return Err(format!(
                "thrust {} is outside 0..=1 (a fraction of the maximum)",
                self.thrust
            ));
        }
        if let Some(q) = self.attitude {
            let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !n.is_finite() || n < 1e-6 {
                return Err(format!("attitude quaternion {q:?} has no usable norm"));
            }
        }
        if self
            .body_rates_radps
            .iter()
            .flatten()
            .any(|x| !x.is_finite())
        {
            return Err(format!(
                "body rates {:?} are not finite",
                self.body_rates_radps
            ));
        }
        if self.attitude.is_none() && self.body_rates_radps.iter().all(Option::is_none) {
            return Err("neither an attitude nor a body rate is given".to_string());
        }
        Ok(())
    }
}

/// An offboard setpoint of either kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum OffboardTarget {
    /// Position / velocity / acceleration control.
    Trajectory(TrajectoryTarget),
    /// Attitude or rate control with a thrust.
    Attitude(AttitudeTarget),
}

impl OffboardTarget {
    /// The check of its kind.
    pub fn check(&self) -> Result<(), String> {
        match self {
            Self::Trajectory(t) => t.check(),
            Self::Attitude(a) => a.check(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn px4_input_rules() {
        assert!(
            TrajectoryTarget::velocity([1.0, 0.0, -0.5], 0.0)
                .check()
                .is_ok()
        );
        let pos = TrajectoryTarget {
            position_ned_m: [Some(1.0), Some(2.0), Some(-3.0)],
            yaw_rad: Some(0.5),
            ..Default::default()
        };
        assert!(pos.check().is_ok());
        // Position x/y with a vertical velocity: valid (PX4's "position xy, velocity z").
        let mixed = TrajectoryTarget {
            position_ned_m: [Some(1.0), Some(2.0), None],
            velocity_ned_mps: [None, None, Some(-1.0)],
            ..Default::default()
        };
        assert!(mixed.check().is_ok());
        let acc = TrajectoryTarget {
            acceleration_ned_mps2: [Some(0.0), Some(0.0), Some(-1.0)],
            ..Default::default()
        };
        assert!(acc.check().is_ok());
        let no_z = TrajectoryTarget {
            position_ned_m: [Some(1.0), Some(2.0), None],
            ..Default::default()
        };
        assert!(no_z.check().unwrap_err().contains("axis z"));
        let unpaired = TrajectoryTarget {
            position_ned_m: [Some(1.0), None, Some(-2.0)],
            velocity_ned_mps: [None, Some(0.0), None],
            ..Default::default()
        };
        assert!(unpaired.check().unwrap_err().contains("together"));
        let nan = TrajectoryTarget::velocity([f64::NAN, 0.0, 0.0], 0.0);
        assert!(nan.check().unwrap_err().contains("not finite"));
    }

    #[test]
    fn attitude_rules() {
        let ok = AttitudeTarget {
            attitude: Some([1.0, 0.0, 0.0, 0.0]),
            body_rates_radps: [None; 3],
            thrust: 0.5,
        };
        assert!(ok.check().is_ok());
        let high = AttitudeTarget { thrust: 1.5, ..ok };
        assert!(high.check().unwrap_err().contains("thrust"));
        let zero_q = AttitudeTarget {
            attitude: Some([0.0; 4]),
            ..ok
        };
        assert!(zero_q.check().unwrap_err().contains("quaternion"));
        let nothing = AttitudeTarget {
            attitude: None,
            ..ok
        };
        assert!(nothing.check().is_err());
        let rates = AttitudeTarget {
            attitude: None,
            body_rates_radps: [Some(0.0), Some(0.0), Some(0.3)],
            ..ok
        };
        assert!(rates.check().is_ok());
    }
}
