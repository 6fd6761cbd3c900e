//! The crate's error type.

use thiserror::Error;

use crate::FlightMode;

/// What went wrong, naming the input that was wrong.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// A config field is out of range.
    #[error("config field `{field}` = {value} {reason}")]
    InvalidConfig {
        /// The field, as written in a config file (`vehicle.mass_kg`).
        field: &'static str,
        /// The value it had.
        value: f64,
        /// Why it is wrong.
        reason: &'static str,
    },
    /// An initial pose is not usable.
    #[error("initial pose `{field}` = {value} {reason}")]
    InvalidPose {
        /// The argument (`position_ned_m[2]`, `yaw_rad`).
        field: &'static str,
        /// The value it had.
        value: f64,
        /// Why it is wrong.
        reason: &'static str,
    },
    /// OFFBOARD needs a setpoint stream first (PX4 refuses the switch without one).
    #[error(
        "offboard refused: no velocity setpoint within the last {max_age_s} s (last one {age})"
    )]
    OffboardRefused {
        /// How old the last setpoint may be.
        max_age_s: f64,
        /// The last setpoint's age in words ("0.73 s ago", "never").
        age: String,
    },
    /// A mode other than Disarmed was requested while disarmed.
    #[error("mode {requested:?} refused: the vehicle is disarmed")]
    NotArmed {
        /// The mode that was asked for.
        requested: FlightMode,
    },
    /// An offboard setpoint or an AUTO-mode target that PX4 would not fly.
    #[error("setpoint refused: {reason}")]
    InvalidSetpoint {
        /// What is wrong with it.
        reason: String,
    },
    /// Arming refused.
    #[error("arming refused: {reason}")]
    ArmRefused {
        /// Why (airborne, moving).
        reason: String,
    },
}
