//! Errors of the link: configuration and connection ([`LinkError`]) and commands
//! ([`CommandError`]).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Why a link could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A configuration key holds a value the link cannot use.
    #[error("mavlink config `{key}`: {reason}")]
    InvalidConfig {
        /// The key in [`crate::LinkConfig`] that is wrong.
        key: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// The connection URL could not be parsed or resolved.
    #[error(
        "mavlink url `{url}`: {reason} (expected udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD)"
    )]
    BadUrl {
        /// The URL as configured.
        url: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The UDP socket could not be bound.
    #[error("mavlink url `{url}`: cannot bind UDP socket to {addr}: {source}")]
    Bind {
        url: String,
        addr: std::net::SocketAddr,
        #[source]
        source: std::io::Error,
    },
    /// The serial device could not be opened.
    #[error("mavlink url `{url}`: cannot open serial device `{device}` at {baud} baud: {reason}")]
    Serial {
        url: String,
        device: String,
        baud: u32,
        reason: String,
    },
    /// The signing key file could not be read or does not hold a key.
    #[error("mavlink config `signing_key_file` ({path}): {reason}")]
    SigningKey { path: PathBuf, reason: String },
    /// A background thread could not be started.
    #[error("mavlink link: cannot start the {thread} thread: {source}")]
    Thread {
        thread: &'static str,
        #[source]
        source: std::io::Error,
    },
}

/// Why a command to the flight controller did not succeed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CommandError {
    /// No COMMAND_ACK (nor the requested mode in a heartbeat) within the timeout, after every
    /// retry.
    #[error("no acknowledgement after {attempts} attempts")]
    Timeout { attempts: u32 },
    /// The flight controller answered with a result other than MAV_RESULT_ACCEPTED.
    #[error("rejected by the flight controller: {}", result_name(*result))]
    Rejected {
        /// The MAV_RESULT value.
        result: u8,
    },
    /// The link has no fresh heartbeat from the flight controller: nothing was sent.
    #[error("no link to the flight controller")]
    NoLink,
    /// Arming and disarming are disabled in the configuration (`allow_arming = false`).
    #[error("arming and disarming are disabled (allow_arming = false)")]
    NotAllowed,
    /// The link was closed before the command finished.
    #[error("the link was closed")]
    Closed,
    /// The flight controller runs a firmware this link refuses to command (see
    /// [`crate::LinkEvent::AutopilotRefused`]): nothing was sent.
    #[error("refused: {reason}")]
    Refused { reason: String },
    /// The pilot took over (the flight controller left the setpoint mode for `mode`) before
    /// this request was sent: it was dropped, so as not to override them.
    #[error("not sent: the pilot took over (mode {mode})")]
    TakenOver { mode: String },
}

/// The MAV_RESULT name of `result`, for messages.
pub fn result_name(result: u8) -> String {
    let name = match result {
        0 => "MAV_RESULT_ACCEPTED",
        1 => "MAV_RESULT_TEMPORARILY_REJECTED",
        2 => "MAV_RESULT_DENIED",
        3 => "MAV_RESULT_UNSUPPORTED",
        4 => "MAV_RESULT_FAILED",
        5 => "MAV_RESULT_IN_PROGRESS",
        6 => "MAV_RESULT_CANCELLED",
        7 => "MAV_RESULT_COMMAND_LONG_ONLY",
        8 => "MAV_RESULT_COMMAND_INT_ONLY",
        9 => "MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME",
        10 => "MAV_RESULT_NOT_IN_CONTROL",
        other => return format!("MAV_RESULT {other}"),
    };
    name.to_string()
}
