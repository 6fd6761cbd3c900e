//! MAVLink 2 link from a companion computer to a PX4 or ArduPilot flight controller.
//!
//! - Connections: `udpin:HOST:PORT`, `udpout:HOST:PORT`, `serial:DEVICE:BAUD` ([`LinkConfig`]).
//! - Our HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at `heartbeat_rate_hz`; optional MAVLink 2
//!   signing with a key file.
//! - A telemetry cache with arrival instants ([`TelemetryCache`]) of the target system's
//!   HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE, SYS_STATUS and
//!   DISTANCE_SENSOR; everything else (other systems, garbage) is ignored and counted
//!   ([`ReceiveStats`]).
//! - Commands with COMMAND_ACK, timeout and bounded retries ([`Request`]), mapped per
//!   autopilot ([`CommandPlan`]).
//! - The offboard stream: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED at
//!   `setpoint_rate_hz`, repeating the last command ([`Link::set_velocity`]); or, in the
//!   other output mode, LANDING_TARGET for the autopilot's own precision landing
//!   ([`Link::send_landing_target`]).
//! - Link loss and pilot takeover are events ([`LinkEvent`]) and stop the stream at once.
//!
//! The receive path is a pure state machine, [`Receiver`], that tests drive with bytes and
//! instants.

mod codec;
mod config;
mod error;
mod events;
mod link;
pub mod modes;
mod receiver;
mod telemetry;
mod transport;

pub use codec::{
    Encoder, LandingTargetFull, PayloadReader, RawFrame, Split, is_start_byte, scan_frames,
    split_frame,
};
pub use config::{
    Autopilot, AutopilotSetting, Endpoint, LinkConfig, MAV_AUTOPILOT_ARDUPILOT, MAV_AUTOPILOT_PX4,
    OutputMode, load_signing_key, parse_url,
};
pub use error::{CommandError, LinkError, result_name};
pub use events::{LinkEvent, RequestId};
pub use link::{
    LandingTarget, Link, LinkStats, POSITION_TYPE_MASK, PositionTarget, SendStats,
    VELOCITY_TYPE_MASK,
};
pub use modes::{CommandPlan, Request};
pub use receiver::{Ack, Handled, ReceiveStats, Receiver};
pub use telemetry::{
    Attitude, DistanceSensor, ExtendedSysState, Freshness, Heartbeat, LocalPosition,
    SENSOR_ORIENTATION_DOWNWARD, SysStatus, TelemetryCache, Timestamped, ned_to_body,
};

/// The mavlink crate this link is built on (for tests and tools that speak to it).
pub use mavlink;

/// Locks a mutex, recovering the data if a thread panicked while holding it (our state stays
/// consistent between statements, and a link must keep running).
pub(crate) fn lock<T>(mutex: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[cfg(test)]
mod tests {
    #[test]
    fn link_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<crate::Link>();
        check::<crate::Receiver>();
    }
}
