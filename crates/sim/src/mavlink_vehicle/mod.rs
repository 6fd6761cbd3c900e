//! The simulated vehicle as a MAVLink 2 endpoint on UDP, standing where PX4 SITL's
//! offboard-API link stands, so that a client written for PX4 SITL (MAVSDK, MAVROS,
//! QGroundControl, pymavlink scripts, the touchdown daemon) works against [`Simulator`]
//! unchanged.
//!
//! PX4 SITL starts that link as `mavlink start -x -u 14580 -r 4000000 -f -m onboard -o 14540`
//! (`ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink`): it listens on 14580 and sends to 14540,
//! in the "onboard" stream mode. [`VehicleLinkConfig::default`] is that. Telemetry also goes to
//! every address that has sent a valid MAVLink message (up to [`MAX_PEERS`]), so a client may
//! bind any port.
//!
//! # What it speaks
//!
//! - **Out** (MAVLink 2, system 1 component 1 by default), at PX4's onboard-mode rates from
//!   `Mavlink::configure_streams_to_default` (`src/modules/mavlink/mavlink_main.cpp`, case
//!   `MAVLINK_MODE_ONBOARD`), in sim time: HEARTBEAT 1 Hz (PX4 sends it at 1 Hz on every
//!   link), ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50 Hz, GLOBAL_POSITION_INT 50 Hz,
//!   LOCAL_POSITION_NED 30 Hz, ALTITUDE 10 Hz, DISTANCE_SENSOR 10 Hz (only when the
//!   simulator's rangefinder is configured), SYS_STATUS 5 Hz, EXTENDED_SYS_STATE 5 Hz,
//!   HOME_POSITION 0.5 Hz. Each stream sends at most once per [`VehicleLink::publish_telemetry`]
//!   call, so the rates hold when it is called at least every 10 ms of sim time (every physics
//!   step is best). MAV_CMD_SET_MESSAGE_INTERVAL changes them.
//! - **HEARTBEAT** as PX4's `HEARTBEAT.hpp`: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode
//!   = CUSTOM_MODE_ENABLED | SAFETY_ARMED (armed) | AUTO+GUIDED+STABILIZE (AUTO modes) or
//!   STABILIZE (OFFBOARD); custom_mode = `main_mode << 16 | sub_mode << 24`
//!   ([`Px4CustomMode`]); system_status STANDBY disarmed, ACTIVE armed, CRITICAL while the
//!   offboard-loss failsafe is in charge (until a mode is requested or the vehicle disarms).
//!   While disarmed the heartbeat keeps the mode the vehicle was in (PX4 keeps its navigation
//!   state across a disarm), or the mode requested while disarmed; before any, AUTO.LOITER
//!   (what the simulator enters on arming; PX4 would boot in POSCTL).
//! - **In**: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT and
//!   SET_ATTITUDE_TARGET (see *Setpoints*), SET_MODE, COMMAND_LONG and COMMAND_INT (see
//!   [`VehicleLink::handle_datagram`] for the commands), HEARTBEAT (tracks the peer and
//!   whether it is a ground station), TIMESYNC requests (answered with sim time, as PX4
//!   answers with its clock). MAVLink 1 frames are accepted too; signed frames are accepted
//!   without checking the signature (PX4 without a signing key does the same); frames with
//!   unknown incompatibility flags are dropped.
//! - **COMMAND_ACK** for every command addressed to us (target system ours, target component
//!   ours or 0), including unknown ones (MAV_RESULT_UNSUPPORTED): sent from the socket we
//!   listen on, to the address the command came from, with the extension fields
//!   target_system / target_component set to the sender's system and component. Commands for
//!   other systems or components are not answered (PX4 ignores them) and are counted.
//! - **STATUSTEXT** with PX4's texts and severities (arming denied, armed / disarmed by
//!   external command, takeoff and landing detected, disarmed by landing, using the default
//!   takeoff altitude, failsafe activated, refused setpoint frames, ...), only to peers that
//!   sent a GCS heartbeat in the last 2.5 s (PX4's `is_gcs_connected`), split into 50-byte
//!   chunks with `id` and `chunk_seq` as PX4 does.
//!
//! The code is split by concern: `wire.rs` frames and decodes, `modes.rs` names PX4's modes,
//! `commands.rs` answers commands and mode requests, `setpoints.rs` reads offboard setpoints,
//! `streams.rs` publishes telemetry.
//!
//! # Setpoints
//!
//! As PX4's `mavlink_receiver.cpp` (main, 2025) reads them, into an [`crate::OffboardTarget`]
//! for [`Simulator::set_offboard_target`]:
//!
//! - SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED takes every field its type_mask
//!   bit leaves in (position, velocity, acceleration per axis; yaw; yaw rate). In
//!   MAV_FRAME_BODY_NED the position is ignored, the velocity is taken only whole and rotated
//!   by the yaw alone, the acceleration only whole and rotated by the full attitude. Every
//!   other frame (LOCAL_OFFSET_NED, BODY_OFFSET_NED, ...) is refused with PX4's STATUSTEXT
//!   "coordinate frame N unsupported", as are force setpoints and messages that use nothing.
//! - SET_POSITION_TARGET_GLOBAL_INT: the position only whole, projected around home,
//!   altitude by frame (GLOBAL_INT AMSL, GLOBAL_RELATIVE_ALT_INT above home,
//!   GLOBAL_TERRAIN_ALT_INT above the flat ground); velocity and acceleration NED.
//! - SET_ATTITUDE_TARGET: the attitude (with the yaw rate as feed-forward) unless bit 7, else
//!   the body rates when roll and pitch rates are used; thrust from `thrust`, or from
//!   `thrust_body` when bit 5 is set.
//!
//! Each valid setpoint feeds the offboard stream, in any mode (PX4's offboard signal). The
//! simulator then checks what PX4's position controller checks (every axis controlled, x
//! and y in pairs, finite): a setpoint failing that is refused here, where PX4 would fly its
//! failsafe setpoint. Refusals are counted in [`VehicleLinkStats::unsupported_setpoints`] and
//! reported once per distinct reason as [`VehicleLinkEventKind::SetpointRejected`].
//!
//! # Modes and commands
//!
//! The simulator flies OFFBOARD, AUTO.LOITER (with a DO_REPOSITION target or not),
//! AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL and POSCTL as PX4 flies it without sticks (hold x/y,
//! descend at MPC_LAND_SPEED) ([`FlightMode`]). While disarmed every mode switch
//! to one of them is accepted, OFFBOARD without a stream too (PX4's `always_allow`), and
//! entered on arming; arming then refuses (TEMPORARILY_REJECTED, "Arming denied: Resolve
//! system health failures first") before the estimator has aligned (5 s after boot, as PX4
//! SITL), in OFFBOARD without an offboard signal, and in AUTO.RTL. Armed, OFFBOARD needs a
//! fresh stream, else TEMPORARILY_REJECTED. MAV_CMD_NAV_TAKEOFF (param7 AMSL or NaN for
//! MIS_TAKEOFF_ALT = 2.5 m) climbs at MPC_TKO_SPEED after PX4's spool-up and takeoff ramp,
//! then holds; MAV_CMD_DO_REPOSITION (param2 = 1) flies to its latitude, longitude and
//! altitude and holds; MAV_CMD_NAV_RETURN_TO_LAUNCH climbs to PX4's return height (at least
//! 2 · NAV_ACC_RAD), flies home and lands; MAV_CMD_NAV_LAND lands where it is. The
//! offboard-loss failsafe enters POSCTL with `offboard_loss = "position"` (PX4 main's
//! default), else AUTO.LOITER or AUTO.LAND. Any other PX4 mode (ALTCTL, MANUAL, AUTO.MISSION, ...)
//! and unknown mode numbers are DENIED: the simulator does not fly them. MAV_CMD_DO_SET_MODE
//! reads the main and sub mode from param2 and param3 when param1 has
//! MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, whatever else param1 carries (1, 129 with the armed
//! flag, 29 from pymavlink): like PX4 it never arms. Stopping offboard is a request for
//! AUTO.LOITER.
//!
//! # Robustness
//!
//! Every datagram is scanned for frames; bytes outside frames, truncated frames, bad CRCs,
//! unknown message ids and unknown flags are counted in [`VehicleLinkStats`], never panic and
//! never stall: at most [`MAX_DATAGRAMS_PER_POLL`] datagrams are read per [`VehicleLink::poll`].
//! Sockets are non-blocking; send errors are counted.

use std::collections::BTreeMap;
use std::io;
use std::net::{SocketAddr, UdpSocket};

use mavlink::MessageData;
use mavlink::dialects::common as mav;
use msgs::{LandedState, Telemetry};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::{FlightMode, Simulator, VehicleState};

mod commands;
mod modes;
mod setpoints;
mod streams;
mod wire;

use commands::{Outcome, float_to_msg_id};
use modes::*;
pub use modes::{Px4CustomMode, auto_sub_mode, main_mode};
use streams::{STREAMS, Stream, StreamState};
use wire::*;

/// At most this many datagrams are read per [`VehicleLink::poll`], so a flood cannot stall the
/// simulation loop (the rest wait in the socket for the next poll).
pub const MAX_DATAGRAMS_PER_POLL: usize = 4096;

/// At most this many peers (addresses that sent us a valid message) receive telemetry; a new one
/// replaces the one heard from least recently.
pub const MAX_PEERS: usize = 16;

/// A peer silent for this long (sim time) stops receiving telemetry, ns.
pub const PEER_TIMEOUT_NS: u64 = 10_000_000_000;

/// PX4 SITL's default home (`PX4_HOME_LAT`, `PX4_HOME_LON`, `PX4_HOME_ALT`): Zürich.
pub const PX4_SITL_HOME: (f64, f64, f64) = (47.397742, 8.545594, 488.0);

/// The PX4 version announced in AUTOPILOT_VERSION: 1.14.0, official (the parameters the
/// simulator emulates are v1.14's defaults). PX4 encodes major, minor, patch, type in bytes.
pub const ANNOUNCED_PX4_VERSION: u32 = (1 << 24) | (14 << 16) | 0xFF;

/// PX4's Earth radius for the local ↔ global projection (`CONSTANTS_RADIUS_OF_EARTH`), m.
/// Where the endpoint listens and sends, who it is, and where home is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleLinkConfig {
    /// The socket the vehicle listens on and sends from. PX4 SITL's onboard link: 14580.
    pub bind: SocketAddr,
    /// Where telemetry goes even before anyone has sent anything. PX4 SITL's onboard link
    /// sends to 14540, where MAVSDK and the offboard API listen.
    pub remote: SocketAddr,
    /// Our MAVLink system id (MAV_SYS_ID), 1..=255.
    pub system_id: u8,
    /// Our MAVLink component id (MAV_COMP_ID), 1..=255 (1: the autopilot).
    pub component_id: u8,
    /// Latitude of home, the local frame's origin (the ground below the vehicle's start at
    /// north = east = 0), degrees.
    pub home_lat_deg: f64,
    /// Longitude of home, degrees.
    pub home_lon_deg: f64,
    /// Altitude of the ground at home above mean sea level, m.
    pub home_alt_m: f64,
}

impl Default for VehicleLinkConfig {
    /// PX4 SITL's onboard link (0.0.0.0:14580 → 127.0.0.1:14540), system 1 component 1,
    /// PX4 SITL's default home.
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([0, 0, 0, 0], 14580)),
            remote: SocketAddr::from(([127, 0, 0, 1], 14540)),
            system_id: 1,
            component_id: 1,
            home_lat_deg: PX4_SITL_HOME.0,
            home_lon_deg: PX4_SITL_HOME.1,
            home_alt_m: PX4_SITL_HOME.2,
        }
    }
}

impl VehicleLinkConfig {
    /// Home as (latitude °, longitude °, altitude AMSL m).
    pub fn home(&self) -> (f64, f64, f64) {
        (self.home_lat_deg, self.home_lon_deg, self.home_alt_m)
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), VehicleLinkError> {
        let bad = |field: &'static str, value: String, reason: &'static str| {
            Err(VehicleLinkError::InvalidConfig {
                field,
                value,
                reason,
            })
        };
        if self.system_id == 0 {
            return bad("system_id", "0".into(), "is the broadcast id: use 1..=255");
        }
        if self.component_id == 0 {
            return bad(
                "component_id",
                "0".into(),
                "is the broadcast id: use 1..=255",
            );
        }
        if !(self.home_lat_deg.is_finite() && (-90.0..=90.0).contains(&self.home_lat_deg)) {
            return bad(
                "home_lat_deg",
                self.home_lat_deg.to_string(),
                "must be within -90..=90",
            );
        }
        if !(self.home_lon_deg.is_finite() && (-180.0..=180.0).contains(&self.home_lon_deg)) {
            return bad(
                "home_lon_deg",
                self.home_lon_deg.to_string(),
                "must be within -180..=180",
            );
        }
        if !self.home_alt_m.is_finite() {
            return bad("home_alt_m", self.home_alt_m.to_string(), "must be finite");
        }
        Ok(())
    }
}

/// What went wrong setting up the endpoint.
#[derive(Debug, Error)]
pub enum VehicleLinkError {
    /// A config field is out of range.
    #[error("vehicle link config field `{field}` = {value} {reason}")]
    InvalidConfig {
        /// The field, as in a config file.
        field: &'static str,
        /// Its value.
        value: String,
        /// Why it is wrong.
        reason: &'static str,
    },
    /// The socket could not be bound (the port is taken, the address is not local).
    #[error("cannot bind the vehicle's MAVLink socket to {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: io::Error,
    },
    /// The bound socket could not be set up.
    #[error("cannot {what} on the vehicle's MAVLink socket {addr}: {source}")]
    Socket {
        /// The address it was bound to.
        addr: SocketAddr,
        /// What was attempted.
        what: &'static str,
        /// The OS error.
        source: io::Error,
    },
}

/// MAV_RESULT of a command, as sent in COMMAND_ACK.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandResult {
    /// MAV_RESULT_ACCEPTED.
    Accepted,
    /// MAV_RESULT_TEMPORARILY_REJECTED: valid, but not now.
    TemporarilyRejected,
    /// MAV_RESULT_DENIED: valid command, cannot be done (here: a mode the simulator lacks).
    Denied,
    /// MAV_RESULT_UNSUPPORTED: unknown or not implemented.
    Unsupported,
    /// MAV_RESULT_FAILED.
    Failed,
}

impl CommandResult {
    /// The MAV_RESULT value.
    pub const fn mav_result(self) -> u8 {
        match self {
            Self::Accepted => mav::MavResult::MAV_RESULT_ACCEPTED as u8,
            Self::TemporarilyRejected => mav::MavResult::MAV_RESULT_TEMPORARILY_REJECTED as u8,
            Self::Denied => mav::MavResult::MAV_RESULT_DENIED as u8,
            Self::Unsupported => mav::MavResult::MAV_RESULT_UNSUPPORTED as u8,
            Self::Failed => mav::MavResult::MAV_RESULT_FAILED as u8,
        }
    }
}

/// Something the endpoint did, for the run's log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleLinkEvent {
    /// Sim time, ns.
    pub t_ns: u64,
    /// In words.
    pub what: String,
    /// The same, for programs.
    pub kind: VehicleLinkEventKind,
}

/// What kind of thing happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum VehicleLinkEventKind {
    /// A new address sent a valid message: it receives telemetry from now on.
    PeerAdded {
        /// Its address.
        addr: SocketAddr,
        /// The sender's system id.
        system_id: u8,
        /// The sender's component id.
        component_id: u8,
    },
    /// A peer was silent for [`PEER_TIMEOUT_NS`] or was replaced (more than [`MAX_PEERS`]).
    PeerRemoved {
        /// Its address.
        addr: SocketAddr,
    },
    /// A command (COMMAND_LONG, COMMAND_INT, or SET_MODE as MAV_CMD_DO_SET_MODE) was answered.
    Command {
        /// The sender's address (the ack went there).
        addr: SocketAddr,
        /// The sender's system id.
        system_id: u8,
        /// The sender's component id.
        component_id: u8,
        /// MAV_CMD id.
        command_id: u16,
        /// Its name ("MAV_CMD_DO_SET_MODE", "MAV_CMD(31000)").
        command: String,
        /// The answer.
        result: CommandResult,
        /// Why, in words.
        detail: String,
    },
    /// An offboard setpoint (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, SET_ATTITUDE_TARGET)
    /// was ignored (reported once per distinct reason).
    SetpointRejected {
        /// The sender's address.
        addr: SocketAddr,
        /// MAV_FRAME.
        frame: u8,
        /// The type_mask.
        type_mask: u16,
        /// Why.
        reason: String,
    },
    /// A STATUSTEXT went out (or would have: `ground_stations` = 0 when no peer has sent a
    /// GCS heartbeat lately).
    StatusText {
        /// Its severity.
        severity: Severity,
        /// The text (PX4's trailing tab removed).
        text: String,
        /// How many peers received it.
        ground_stations: usize,
    },
}

/// Counters of the endpoint. Invariants: `parse_errors = bad_crc + truncated +
/// unknown_message + bad_flags`; `messages_decoded = handled + ignored_wrong_target +
/// ignored_loopback + unsupported`; `unsupported = unsupported_setpoints +
/// unsupported_commands + unhandled_messages`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct VehicleLinkStats {
    /// Datagrams read (or given to [`VehicleLink::handle_datagram`]).
    pub datagrams_received: u64,
    /// Their bytes.
    pub bytes_received: u64,
    /// Bytes outside any frame candidate (not a start-of-frame byte).
    pub bytes_skipped: u64,
    /// Frames with a valid CRC of a known message.
    pub messages_decoded: u64,
    /// Frame candidates rejected.
    pub parse_errors: u64,
    /// ... because the CRC did not match.
    pub bad_crc: u64,
    /// ... because the datagram ended inside the frame.
    pub truncated: u64,
    /// ... because the message id is not in the common dialect (its CRC cannot be checked).
    pub unknown_message: u64,
    /// ... because of unknown MAVLink 2 incompatibility flags.
    pub bad_flags: u64,
    /// Decoded messages addressed to another system or component.
    pub ignored_wrong_target: u64,
    /// Decoded messages carrying our own system and component id (a loop).
    pub ignored_loopback: u64,
    /// Decoded messages acted on (setpoints applied, commands answered other than
    /// UNSUPPORTED, SET_MODE, heartbeats, timesync requests).
    pub handled: u64,
    /// Decoded messages not acted on.
    pub unsupported: u64,
    /// ... setpoints of a kind the simulator cannot follow.
    pub unsupported_setpoints: u64,
    /// ... commands answered MAV_RESULT_UNSUPPORTED.
    pub unsupported_commands: u64,
    /// ... message types the endpoint does not process.
    pub unhandled_messages: u64,
    /// Setpoints given to the simulator.
    pub setpoints_applied: u64,
    /// Commands addressed to us (COMMAND_LONG, COMMAND_INT, SET_MODE).
    pub commands_received: u64,
    /// Errors reading the socket (other than "nothing pending").
    pub receive_errors: u64,
    /// Datagrams that could not be sent (including a full send buffer).
    pub send_errors: u64,
    /// Datagrams sent.
    pub datagrams_sent: u64,
    /// Datagrams sent per message name ("HEARTBEAT", "COMMAND_ACK", ...).
    pub sent: BTreeMap<String, u64>,
}

/// An address that has sent us a valid message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VehiclePeer {
    /// Its address.
    pub addr: SocketAddr,
    /// System id of its last message.
    pub system_id: u8,
    /// Component id of its last message.
    pub component_id: u8,
    /// MAV_TYPE of its last HEARTBEAT, if it sent one.
    pub mav_type: Option<u8>,
    /// Sim time of its last message, ns.
    pub last_seen_ns: u64,
    /// Sim time of its last HEARTBEAT with MAV_TYPE_GCS, ns: STATUSTEXT goes to it while
    /// that is at most [`GCS_HEARTBEAT_TIMEOUT_NS`] old (PX4's `is_gcs_connected`).
    pub last_gcs_heartbeat_ns: Option<u64>,
    /// Valid messages received from it.
    pub messages: u64,
}

/// A peer's GCS heartbeat counts this long (PX4's HEARTBEAT_TIMEOUT_US), ns.
pub const GCS_HEARTBEAT_TIMEOUT_NS: u64 = 2_500_000_000;

/// MAV_SEVERITY of a STATUSTEXT, as PX4 uses them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    /// MAV_SEVERITY_CRITICAL (2): `mavlink_log_critical`, refusals and failsafes.
    Critical,
    /// MAV_SEVERITY_WARNING (4).
    Warning,
    /// MAV_SEVERITY_INFO (6): `mavlink_log_info`.
    Info,
}

impl Severity {
    fn mav_severity(self) -> u8 {
        match self {
            Self::Critical => 2,
            Self::Warning => 4,
            Self::Info => 6,
        }
    }
}
/// The simulated vehicle's MAVLink endpoint. See the module docs.
#[derive(Debug)]
pub struct VehicleLink {
    config: VehicleLinkConfig,
    socket: UdpSocket,
    local_addr: SocketAddr,
    peers: Vec<VehiclePeer>,
    /// Sequence number per destination, so that each sees a gap-free sequence (clients
    /// estimate link loss from gaps).
    seq: BTreeMap<SocketAddr, u8>,
    streams: [StreamState; STREAMS.len()],
    /// Armed and mode at the last look at the simulator.
    observed: Option<(bool, FlightMode)>,
    /// The mode the heartbeat reports while disarmed.
    disarmed_mode: Px4CustomMode,
    /// The simulator left OFFBOARD on its own (offboard loss): PX4's failsafe flag.
    failsafe: bool,
    last_setpoint_ns: Option<u64>,
    last_setpoint_rejection: Option<String>,
    last_publish_ns: Option<u64>,
    /// STATUSTEXT id of the last multi-chunk text.
    statustext_id: u16,
    /// The land detector's state at the last look (for "Takeoff detected" / "Landing
    /// detected").
    observed_landed: Option<bool>,
    /// The vehicle left the ground since it was armed (auto-disarm says why).
    taken_off: bool,
    /// The height above home of a takeoff commanded while disarmed (`None`: MIS_TAKEOFF_ALT).
    takeoff_height_m: Option<f64>,
    stats: VehicleLinkStats,
    /// Datagrams sent per message name (kept apart from `stats` to avoid an allocation per
    /// send).
    sent: BTreeMap<&'static str, u64>,
    recv_buf: Vec<u8>,
    events: Vec<VehicleLinkEvent>,
}
impl VehicleLink {
    /// Binds the UDP socket (non-blocking).
    pub fn bind(config: &VehicleLinkConfig) -> Result<Self, VehicleLinkError> {
        config.validate()?;
        let socket = UdpSocket::bind(config.bind).map_err(|source| VehicleLinkError::Bind {
            addr: config.bind,
            source,
        })?;
        let socket_err = |what: &'static str| {
            let addr = config.bind;
            move |source| VehicleLinkError::Socket { addr, what, source }
        };
        socket
            .set_nonblocking(true)
            .map_err(socket_err("set non-blocking mode"))?;
        let local_addr = socket
            .local_addr()
            .map_err(socket_err("read the local address"))?;
        let streams = STREAMS.map(|s| StreamState {
            interval_ns: Some(s.default_interval_ns()),
            next_due_ns: 0,
        });
        tracing::info!(
            %local_addr,
            remote = %config.remote,
            system_id = config.system_id,
            component_id = config.component_id,
            "simulated vehicle speaks MAVLink 2"
        );
        Ok(Self {
            config: config.clone(),
            socket,
            local_addr,
            peers: Vec::new(),
            seq: BTreeMap::new(),
            streams,
            observed: None,
            disarmed_mode: Px4CustomMode::AUTO_LOITER,
            failsafe: false,
            last_setpoint_ns: None,
            last_setpoint_rejection: None,
            last_publish_ns: None,
            statustext_id: 0,
            observed_landed: None,
            taken_off: false,
            takeoff_height_m: None,
            stats: VehicleLinkStats::default(),
            sent: BTreeMap::new(),
            recv_buf: vec![0u8; 65536],
            events: Vec::new(),
        })
    }

    /// The address the socket is bound to (the port, when bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The config it was bound with.
    pub fn config(&self) -> &VehicleLinkConfig {
        &self.config
    }

    /// The addresses that receive telemetry besides [`VehicleLinkConfig::remote`].
    pub fn peers(&self) -> &[VehiclePeer] {
        &self.peers
    }

    /// The counters.
    pub fn stats(&self) -> VehicleLinkStats {
        let mut stats = self.stats.clone();
        stats.sent = self
            .sent
            .iter()
            .map(|(name, n)| ((*name).to_string(), *n))
            .collect();
        stats
    }

    /// The mode the heartbeat reports for `sim` now.
    pub fn reported_mode(&self, sim: &Simulator) -> Px4CustomMode {
        let st = sim.state();
        // A disarm not yet observed keeps the mode it happened in, as `observe` will record.
        if let (false, Some((true, was))) = (st.armed, self.observed)
            && let Some(m) = Px4CustomMode::of_flight_mode(was)
        {
            return m;
        }
        self.mode_for(&st)
    }

    /// Receives every pending datagram (at most [`MAX_DATAGRAMS_PER_POLL`]) without blocking
    /// and applies each with [`VehicleLink::handle_datagram`]; returns what happened.
    pub fn poll(&mut self, sim: &mut Simulator) -> Vec<VehicleLinkEvent> {
        self.observe(&sim.state());
        let mut buf = std::mem::take(&mut self.recv_buf);
        let mut consecutive_errors = 0;
        for _ in 0..MAX_DATAGRAMS_PER_POLL {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    consecutive_errors = 0;
                    let datagram = buf.get(..n).unwrap_or(&[]);
                    self.handle(from, datagram, sim);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    // E.g. ECONNREFUSED from an ICMP error of an earlier send: count it and
                    // keep draining, but do not spin on a broken socket.
                    self.stats.receive_errors += 1;
                    tracing::debug!(error = %e, "vehicle MAVLink socket receive error");
                    consecutive_errors += 1;
                    if consecutive_errors >= 8 {
                        break;
                    }
                }
            }
        }
        self.recv_buf = buf;
        self.expire_peers(sim.time_ns());
        std::mem::take(&mut self.events)
    }

    /// What [`VehicleLink::poll`] does with one datagram from `from`: finds every frame in it
    /// and acts on each; replies (COMMAND_ACK, requested messages, TIMESYNC) go to `from`.
    /// Public so that captured traffic and fuzzers can be fed in without a socket.
    ///
    /// Commands (COMMAND_LONG or COMMAND_INT; all answered with COMMAND_ACK):
    /// - MAV_CMD_DO_SET_MODE: see the module docs (SET_MODE is handled the same way and acked
    ///   as MAV_CMD_DO_SET_MODE, as PX4 does).
    /// - MAV_CMD_NAV_LAND: AUTO.LAND at the current position; all parameters (NaN or not) are
    ///   ignored. TEMPORARILY_REJECTED while disarmed.
    /// - MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arms (on the ground at rest, else
    ///   TEMPORARILY_REJECTED), 0 disarms (only when landed unless param2 = 21196, as PX4);
    ///   other param1 values UNSUPPORTED, as PX4.
    /// - MAV_CMD_NAV_RETURN_TO_LAUNCH: UNSUPPORTED (the simulator has no RTL).
    /// - MAV_CMD_REQUEST_MESSAGE: AUTOPILOT_VERSION, HOME_POSITION and every
    ///   streamed message are sent once after the ack; others DENIED (PX4's answer).
    /// - MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (AUTOPILOT_VERSION follows). The deprecated
    ///   MAV_CMD_REQUEST_PROTOCOL_VERSION is UNSUPPORTED.
    /// - MAV_CMD_SET_MESSAGE_INTERVAL (param2 µs; −1 off, 0 default) and
    ///   MAV_CMD_GET_MESSAGE_INTERVAL (MESSAGE_INTERVAL reply) for the streamed messages;
    ///   other messages DENIED.
    /// - anything else: UNSUPPORTED.
    pub fn handle_datagram(
        &mut self,
        from: SocketAddr,
        datagram: &[u8],
        sim: &mut Simulator,
    ) -> Vec<VehicleLinkEvent> {
        self.observe(&sim.state());
        self.handle(from, datagram, sim);
        std::mem::take(&mut self.events)
    }

    /// Sends every stream that is due at `sim.time_ns()` (each at most once per call) to the
    /// remote address and to every peer.
    pub fn publish_telemetry(&mut self, sim: &Simulator) {
        let now = sim.time_ns();
        if self.last_publish_ns.is_some_and(|t| now < t) {
            // The clock went back (a new simulator): start every stream over.
            for s in &mut self.streams {
                s.next_due_ns = now;
            }
        }
        self.last_publish_ns = Some(now);
        let st = sim.state();
        self.observe(&st);
        self.expire_peers(now);
        let tel = sim.telemetry();
        let dests = self.destinations();
        for (i, stream) in STREAMS.into_iter().enumerate() {
            let state = self.streams[i];
            let Some(interval) = state.interval_ns else {
                continue;
            };
            if now < state.next_due_ns {
                continue;
            }
            if stream == Stream::DistanceSensor && !sim.config().rangefinder {
                continue;
            }
            let next = state.next_due_ns.saturating_add(interval);
            // Behind by more than one interval (called less often than the rate): resync
            // instead of bursting.
            self.streams[i].next_due_ns = if next <= now {
                now.saturating_add(interval)
            } else {
                next
            };
            let out = self.encode_stream(stream, &st, &tel, sim);
            for dest in &dests {
                self.send(*dest, &out);
            }
        }
    }

    // ---------------------------------------------------------------------------------------

    fn handle(&mut self, from: SocketAddr, datagram: &[u8], sim: &mut Simulator) {
        self.stats.datagrams_received += 1;
        self.stats.bytes_received += datagram.len() as u64;
        let mut at = 0;
        while at < datagram.len() {
            let rest = &datagram[at..];
            if rest[0] != STX_V1 && rest[0] != STX_V2 {
                self.stats.bytes_skipped += 1;
                at += 1;
                continue;
            }
            match parse_frame(rest) {
                Ok(frame) => {
                    at += frame.len;
                    self.stats.messages_decoded += 1;
                    self.on_frame(from, &frame, sim);
                }
                Err(e) => {
                    self.stats.parse_errors += 1;
                    match e {
                        FrameError::Truncated => self.stats.truncated += 1,
                        FrameError::BadFlags => self.stats.bad_flags += 1,
                        FrameError::UnknownMessage => self.stats.unknown_message += 1,
                        FrameError::BadCrc => self.stats.bad_crc += 1,
                    }
                    // Resynchronise on the next start-of-frame byte: a corrupt length must
                    // not swallow the frames after it.
                    at += 1;
                }
            }
        }
    }

    fn on_frame(&mut self, from: SocketAddr, frame: &Frame<'_>, sim: &mut Simulator) {
        if frame.system_id == self.config.system_id
            && frame.component_id == self.config.component_id
        {
            self.stats.ignored_loopback += 1;
            return;
        }
        let now = sim.time_ns();
        self.note_peer(from, frame, now);
        let (sys, comp) = (frame.system_id, frame.component_id);
        match decode(frame.msg_id, frame.payload) {
            Inbound::Heartbeat { mav_type } => {
                if let Some(p) = self.peers.iter_mut().find(|p| p.addr == from) {
                    p.mav_type = Some(mav_type);
                    if mav_type == mav::MavType::MAV_TYPE_GCS as u8 {
                        p.last_gcs_heartbeat_ns = Some(now);
                    }
                }
                self.stats.handled += 1;
            }
            Inbound::Command(cmd) => {
                let cmd = Command {
                    source_component: comp,
                    ..cmd
                };
                self.on_command(from, sys, comp, &cmd, sim)
            }
            Inbound::SetPositionTarget(sp) => self.on_setpoint(from, &sp, false, sim),
            Inbound::SetPositionTargetGlobal(sp) => self.on_setpoint(from, &sp, true, sim),
            Inbound::SetAttitudeTarget(at) => self.on_attitude_target(from, &at, sim),
            Inbound::SetMode {
                target_system,
                base_mode,
                custom_mode,
            } => {
                if target_system != self.config.system_id {
                    self.stats.ignored_wrong_target += 1;
                    return;
                }
                self.stats.commands_received += 1;
                self.stats.handled += 1;
                let mode = Px4CustomMode::from_custom_mode(custom_mode);
                let outcome = self.request_mode(sim, base_mode, mode);
                // PX4 turns SET_MODE into MAV_CMD_DO_SET_MODE and acks that.
                self.answer(from, sys, comp, CMD_DO_SET_MODE, "SET_MODE", outcome, now);
            }
            Inbound::Timesync { tc1, ts1 } => {
                if tc1 == 0 {
                    // A request: answer with our clock (sim time), as PX4's MavlinkTimesync.
                    let reply = Outgoing::of(&mav::TIMESYNC_DATA {
                        tc1: i64::try_from(now).unwrap_or(i64::MAX),
                        ts1,
                    });
                    self.send(from, &reply);
                }
                self.stats.handled += 1;
            }
            Inbound::Other => {
                self.stats.unhandled_messages += 1;
                self.stats.unsupported += 1;
            }
        }
    }

    fn note_peer(&mut self, from: SocketAddr, frame: &Frame<'_>, now: u64) {
        if let Some(p) = self.peers.iter_mut().find(|p| p.addr == from) {
            p.system_id = frame.system_id;
            p.component_id = frame.component_id;
            p.last_seen_ns = now;
            p.messages += 1;
            return;
        }
        if self.peers.len() >= MAX_PEERS {
            let oldest = self
                .peers
                .iter()
                .enumerate()
                .min_by_key(|(_, p)| p.last_seen_ns)
                .map(|(i, _)| i);
            if let Some(i) = oldest {
                let gone = self.peers.remove(i);
                self.forget_peer(gone.addr, now, "replaced by a newer peer");
            }
        }
        self.peers.push(VehiclePeer {
            addr: from,
            system_id: frame.system_id,
            component_id: frame.component_id,
            mav_type: None,
            last_seen_ns: now,
            last_gcs_heartbeat_ns: None,
            messages: 1,
        });
        self.events.push(VehicleLinkEvent {
            t_ns: now,
            what: format!(
                "peer {from} (system {} component {}) added: it receives telemetry",
                frame.system_id, frame.component_id
            ),
            kind: VehicleLinkEventKind::PeerAdded {
                addr: from,
                system_id: frame.system_id,
                component_id: frame.component_id,
            },
        });
    }

    fn forget_peer(&mut self, addr: SocketAddr, now: u64, why: &str) {
        if addr != self.config.remote {
            self.seq.remove(&addr);
        }
        self.events.push(VehicleLinkEvent {
            t_ns: now,
            what: format!("peer {addr} removed: {why}"),
            kind: VehicleLinkEventKind::PeerRemoved { addr },
        });
    }

    fn expire_peers(&mut self, now: u64) {
        let mut i = 0;
        while i < self.peers.len() {
            if now.saturating_sub(self.peers[i].last_seen_ns) > PEER_TIMEOUT_NS {
                let gone = self.peers.remove(i);
                self.forget_peer(gone.addr, now, "silent for 10 s");
            } else {
                i += 1;
            }
        }
    }

    fn destinations(&self) -> Vec<SocketAddr> {
        let mut dests = Vec::with_capacity(self.peers.len() + 1);
        dests.push(self.config.remote);
        for p in &self.peers {
            if !dests.contains(&p.addr) {
                dests.push(p.addr);
            }
        }
        dests
    }

    fn send(&mut self, dest: SocketAddr, out: &Outgoing) {
        let seq_slot = self.seq.entry(dest).or_insert(0);
        let seq = *seq_slot;
        *seq_slot = seq.wrapping_add(1);
        let len = out.len.min(MAX_PAYLOAD);
        let mut frame = [0u8; V2_HEADER_LEN + MAX_PAYLOAD + CRC_LEN];
        let id = out.id.to_le_bytes();
        frame[..V2_HEADER_LEN].copy_from_slice(&[
            STX_V2,
            len as u8,
            0,
            0,
            seq,
            self.config.system_id,
            self.config.component_id,
            id[0],
            id[1],
            id[2],
        ]);
        frame[V2_HEADER_LEN..V2_HEADER_LEN + len].copy_from_slice(&out.payload[..len]);
        let crc = mavlink::calculate_crc(&frame[1..V2_HEADER_LEN + len], out.extra_crc);
        frame[V2_HEADER_LEN + len..V2_HEADER_LEN + len + CRC_LEN]
            .copy_from_slice(&crc.to_le_bytes());
        match self
            .socket
            .send_to(&frame[..V2_HEADER_LEN + len + CRC_LEN], dest)
        {
            Ok(_) => {
                self.stats.datagrams_sent += 1;
                *self.sent.entry(out.name).or_insert(0) += 1;
            }
            Err(e) => {
                self.stats.send_errors += 1;
                tracing::trace!(%dest, error = %e, msg = out.name, "vehicle MAVLink send failed");
            }
        }
    }

    /// Sends a STATUSTEXT as PX4's mavlink_log does: to every peer with a GCS heartbeat in
    /// the last 2.5 s, split into 50-byte chunks (numbered by `id` and `chunk_seq`) when
    /// longer; also logged and kept as an event.
    pub(super) fn statustext(&mut self, severity: Severity, text: &str, now: u64) {
        let bytes = text.as_bytes();
        let chunks: Vec<&[u8]> = if bytes.is_empty() {
            vec![bytes]
        } else {
            bytes.chunks(STATUSTEXT_LEN).collect()
        };
        // A single-chunk text has id 0, as PX4 sends it.
        let id = if chunks.len() > 1 {
            self.statustext_id = self.statustext_id.wrapping_add(1).max(1);
            self.statustext_id
        } else {
            0
        };
        let gcs: Vec<SocketAddr> = self
            .peers
            .iter()
            .filter(|p| {
                p.last_gcs_heartbeat_ns
                    .is_some_and(|t| now.saturating_sub(t) <= GCS_HEARTBEAT_TIMEOUT_NS)
            })
            .map(|p| p.addr)
            .collect();
        for (seq, chunk) in chunks.iter().enumerate() {
            let out = Outgoing::statustext(severity.mav_severity(), chunk, id, seq as u8);
            for dest in &gcs {
                self.send(*dest, &out);
            }
        }
        let clean = text.trim_end_matches('\t').to_string();
        tracing::info!(?severity, "STATUSTEXT {clean}");
        self.events.push(VehicleLinkEvent {
            t_ns: now,
            what: format!("STATUSTEXT ({severity:?}): {clean}"),
            kind: VehicleLinkEventKind::StatusText {
                severity,
                text: clean,
                ground_stations: gcs.len(),
            },
        });
    }
}
