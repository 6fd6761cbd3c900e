//! Control: image-based visual servoing, the descent logic and the landing state machine.
//!
//! [`Controller::step`] turns the tracker's estimate of the pad ([`msgs::TrackState`]) and the
//! FCU's [`msgs::Telemetry`] into one [`msgs::Command`] per step: body-frame velocities while
//! it servos, or a mode change (land, hold, return) when it hands over or gives up. Every phase
//! change is a [`msgs::PhaseEvent`] with its reason. Image-to-body geometry lives in
//! [`mapping`]; the PID in [`pid`].

pub mod config;
mod controller;
mod error;
pub mod mapping;
pub mod motion;
pub mod pid;
pub mod wind;

pub use config::{
    AbortAction, AltitudeSource, ControlConfig, DescentConfig, DescentMode, FailsafeConfig,
    FinalAction, HeightCheckConfig, PaperTerms, PhaseConfig,
};
pub use controller::{CommandLimits, ControlInput, ControlOutput, Controller, Diagnostics};
pub use error::ControlError;
pub use motion::{FeedforwardConfig, MotionSample, PadMotion};
pub use pid::{Pid, PidConfig};
pub use wind::{WindCompensation, WindCompensationConfig};
