//! What the link reports to the daemon.

use serde::{Deserialize, Serialize};

use crate::error::CommandError;
use crate::modes::Request;

/// Identifies one [`crate::Link::request`]; its result comes back as
/// [`LinkEvent::CommandResult`] with the same id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct RequestId(pub u64);

/// Something that happened on the link, in the order it happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum LinkEvent {
    /// The first heartbeat from the flight controller (MAV_AUTOPILOT and MAV_TYPE values).
    Connected { autopilot: u8, vehicle_type: u8 },
    /// Nothing from the flight controller for `link_timeout_s`, or no heartbeat for
    /// `heartbeat_timeout_s`: the setpoint stream was stopped.
    Lost { silent_s: f64 },
    /// A heartbeat again after [`LinkEvent::Lost`].
    Regained,
    /// The flight mode changed (`from` is None for the first heartbeat).
    ModeChanged { from: Option<String>, to: String },
    /// The flight controller left the setpoint mode (OFFBOARD/GUIDED) for a mode we had not
    /// asked for, while we were streaming or had asked for the setpoint mode: the pilot (or a
    /// failsafe) took over. The setpoint stream was stopped.
    Takeover { mode: String },
    /// The vehicle armed.
    Armed,
    /// The vehicle disarmed.
    Disarmed,
    /// A request finished.
    CommandResult {
        id: RequestId,
        request: Request,
        result: Result<(), CommandError>,
    },
    /// STATUSTEXT from the flight controller (MAV_SEVERITY: 0 emergency .. 7 debug).
    StatusText { severity: u8, text: String },
    /// The flight controller is a firmware the configuration does not allow (or one we do not
    /// fly): nothing is commanded on this link, ever. `reason` says what was seen and what to
    /// configure.
    AutopilotRefused { reason: String },
    /// The flight controller sends no `message` although it was asked to stream it
    /// (MAV_CMD_SET_MESSAGE_INTERVAL); `consequence` says what the daemon does without it.
    TelemetryMissing {
        message: String,
        consequence: String,
    },
    /// A frame claiming the flight controller's system id came from another address than the
    /// one it was found at; it was ignored. Reported for the first frame from an address,
    /// then at every power of ten (`count`).
    Impostor {
        from: String,
        message_id: u32,
        count: u64,
    },
    /// The flight controller was heard from a new address after the link was lost (an
    /// autopilot restarted on another port); the link follows it.
    AutopilotMoved { from: String, to: String },
    /// Another system (`system`, `component`) sends commands or setpoints for our vehicle on
    /// this link: a second commander (another daemon, a ground station flying it). Reported
    /// once per sender.
    OtherCommander {
        system: u8,
        component: u8,
        message_id: u32,
    },
    /// A heartbeat claimed a mode (or a disarm) that would end the landing, and the next
    /// heartbeat contradicted it: ignored.
    UnconfirmedModeClaim { claim: String },
    /// Messages the flight controller did not stream by itself were asked for
    /// (MAV_CMD_SET_MESSAGE_INTERVAL), by name.
    TelemetryRequested { messages: Vec<String> },
}
