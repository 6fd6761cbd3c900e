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
//! - **In**: SET_POSITION_TARGET_LOCAL_NED (velocity + yaw rate in MAV_FRAME_BODY_NED or
//!   MAV_FRAME_LOCAL_NED, see below), SET_MODE, COMMAND_LONG and COMMAND_INT (see
//!   [`VehicleLink::handle_datagram`] for the commands), HEARTBEAT (tracks the peer), TIMESYNC
//!   requests (answered with sim time, as PX4 answers with its clock). MAVLink 1 frames are
//!   accepted too; signed frames are accepted without checking the signature (PX4 without a
//!   signing key does the same); frames with unknown incompatibility flags are dropped.
//! - **COMMAND_ACK** for every command addressed to us (target system ours, target component
//!   ours or 0), including unknown ones (MAV_RESULT_UNSUPPORTED): sent from the socket we
//!   listen on, to the address the command came from, with the extension fields
//!   target_system / target_component set to the sender's system and component. Commands for
//!   other systems or components are not answered (PX4 ignores them) and are counted.
//!
//! # Setpoints
//!
//! The simulator follows velocity + yaw-rate setpoints ([`Simulator::set_velocity_setpoint`],
//! which rotates body x/y by the yaw only). Accepted: type_mask with vx, vy, vz used, yaw
//! ignored (bit 10 set), yaw rate used or ignored (0 then); in MAV_FRAME_BODY_NED the position
//! fields are ignored whatever the mask says (as PX4 does); in MAV_FRAME_LOCAL_NED x, y, z must
//! be ignored and the NED velocity is rotated into the yaw frame the simulator expects;
//! acceleration fields may be used only with the value 0 (a zero feed-forward changes nothing).
//! Anything else (position setpoints, non-zero accelerations, force, yaw-angle setpoints, other
//! frames, non-finite values) is ignored — it does not feed the offboard stream, so the offboard
//! failsafe follows, loudly — counted in [`VehicleLinkStats::unsupported_setpoints`] and
//! reported once per distinct reason as [`VehicleLinkEventKind::SetpointRejected`].
//!
//! # Modes
//!
//! The simulator has OFFBOARD ([`FlightMode::Offboard`]), AUTO.LOITER ([`FlightMode::Hold`])
//! and AUTO.LAND ([`FlightMode::Land`]). A request for one of them gets ACCEPTED, or
//! TEMPORARILY_REJECTED when the simulator refuses it (OFFBOARD without a fresh setpoint
//! stream, AUTO.LAND while disarmed) — PX4's answer when a mode cannot be entered now. While
//! disarmed, OFFBOARD (with a stream) and AUTO.LOITER are remembered and entered on arming, as
//! PX4 arms into the selected mode. Any other PX4 mode (POSCTL, ALTCTL, MANUAL, AUTO.MISSION,
//! AUTO.RTL, ...) and unknown mode numbers are DENIED: retrying will not help, the simulator
//! does not fly them (PX4 would accept them). MAV_CMD_DO_SET_MODE reads the main and sub mode
//! from param2 and param3 when param1 has MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, whatever else
//! param1 carries (1, 129 with the armed flag, 29 from pymavlink): like PX4 it never arms.
//! Stopping offboard is a request for AUTO.LOITER.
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

use mavlink::MavlinkVersion;
use mavlink::dialects::common as mav;
use mavlink::{Message, MessageData};
use msgs::{LandedState, Telemetry, VelocityCommand};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::{FlightMode, Simulator, VehicleState};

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
const EARTH_RADIUS_M: f64 = 6_371_000.0;

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;
/// STX, len, seq, sysid, compid, msgid.
const V1_HEADER_LEN: usize = 6;
/// STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes).
const V2_HEADER_LEN: usize = 10;
const CRC_LEN: usize = 2;
const MAX_PAYLOAD: usize = 255;

// MAV_MODE_FLAG bits.
const MODE_FLAG_CUSTOM_MODE_ENABLED: u8 = 1;
const MODE_FLAG_AUTO_ENABLED: u8 = 4;
const MODE_FLAG_GUIDED_ENABLED: u8 = 8;
const MODE_FLAG_STABILIZE_ENABLED: u8 = 16;
const MODE_FLAG_MANUAL_INPUT_ENABLED: u8 = 64;
const MODE_FLAG_SAFETY_ARMED: u8 = 128;

// POSITION_TARGET_TYPEMASK bits (a set bit means "ignore").
const MASK_X: u16 = 1;
const MASK_Y: u16 = 2;
const MASK_Z: u16 = 4;
const MASK_VX: u16 = 8;
const MASK_VY: u16 = 16;
const MASK_VZ: u16 = 32;
const MASK_AX: u16 = 64;
const MASK_AY: u16 = 128;
const MASK_AZ: u16 = 256;
const MASK_FORCE: u16 = 512;
const MASK_YAW: u16 = 1024;
const MASK_YAW_RATE: u16 = 2048;

const FRAME_LOCAL_NED: u8 = mav::MavFrame::MAV_FRAME_LOCAL_NED as u8;
// MAV_FRAME_BODY_NED is deprecated in favour of BODY_FRD, but it is what PX4 and its clients
// use for body velocity setpoints.
const FRAME_BODY_NED: u8 = 8;

const CMD_NAV_RETURN_TO_LAUNCH: u16 = mav::MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH as u16;
const CMD_NAV_LAND: u16 = mav::MavCmd::MAV_CMD_NAV_LAND as u16;
const CMD_DO_SET_MODE: u16 = mav::MavCmd::MAV_CMD_DO_SET_MODE as u16;
const CMD_COMPONENT_ARM_DISARM: u16 = mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
// Superseded by MAV_CMD_REQUEST_MESSAGE(MESSAGE_INTERVAL) in the spec, still sent by clients.
const CMD_GET_MESSAGE_INTERVAL: u16 = 510;
const CMD_SET_MESSAGE_INTERVAL: u16 = mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16;
const CMD_REQUEST_MESSAGE: u16 = mav::MavCmd::MAV_CMD_REQUEST_MESSAGE as u16;
// Superseded by MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION), still sent by MAVSDK and QGC.
const CMD_REQUEST_AUTOPILOT_CAPABILITIES: u16 = 520;
/// SET_MODE (superseded by MAV_CMD_DO_SET_MODE, still sent by MAVROS and QGC).
const MSG_SET_MODE: u32 = 11;

/// MAV_CMD_COMPONENT_ARM_DISARM param2 that forces the action (PX4: skips checks, disarms in
/// the air).
const ARM_DISARM_FORCE_MAGIC: i64 = 21196;

/// PX4 main modes (`PX4_CUSTOM_MAIN_MODE` in `px4_custom_mode.h`).
pub mod main_mode {
    /// MANUAL.
    pub const MANUAL: u8 = 1;
    /// ALTCTL.
    pub const ALTCTL: u8 = 2;
    /// POSCTL.
    pub const POSCTL: u8 = 3;
    /// AUTO (the sub mode says which).
    pub const AUTO: u8 = 4;
    /// ACRO.
    pub const ACRO: u8 = 5;
    /// OFFBOARD.
    pub const OFFBOARD: u8 = 6;
    /// STABILIZED.
    pub const STABILIZED: u8 = 7;
    /// RATTITUDE (legacy).
    pub const RATTITUDE: u8 = 8;
}

/// PX4 AUTO sub modes (`PX4_CUSTOM_SUB_MODE_AUTO` in `px4_custom_mode.h`).
pub mod auto_sub_mode {
    /// AUTO.READY.
    pub const READY: u8 = 1;
    /// AUTO.TAKEOFF.
    pub const TAKEOFF: u8 = 2;
    /// AUTO.LOITER (Hold).
    pub const LOITER: u8 = 3;
    /// AUTO.MISSION.
    pub const MISSION: u8 = 4;
    /// AUTO.RTL.
    pub const RTL: u8 = 5;
    /// AUTO.LAND.
    pub const LAND: u8 = 6;
    /// AUTO.RTGS (legacy).
    pub const RTGS: u8 = 7;
    /// AUTO.FOLLOW_TARGET.
    pub const FOLLOW_TARGET: u8 = 8;
    /// AUTO.PRECLAND.
    pub const PRECLAND: u8 = 9;
    /// AUTO.VTOL_TAKEOFF.
    pub const VTOL_TAKEOFF: u8 = 10;
}

/// A PX4 flight mode as HEARTBEAT.custom_mode carries it: `main_mode << 16 | sub_mode << 24`
/// (PX4's `px4_custom_mode` union, little endian: reserved u16, main u8, sub u8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Px4CustomMode {
    /// [`main_mode`].
    pub main_mode: u8,
    /// [`auto_sub_mode`] under AUTO, 0 otherwise.
    pub sub_mode: u8,
}

impl Px4CustomMode {
    /// OFFBOARD.
    pub const OFFBOARD: Self = Self::new(main_mode::OFFBOARD, 0);
    /// AUTO.LOITER (Hold).
    pub const AUTO_LOITER: Self = Self::new(main_mode::AUTO, auto_sub_mode::LOITER);
    /// AUTO.LAND.
    pub const AUTO_LAND: Self = Self::new(main_mode::AUTO, auto_sub_mode::LAND);
    /// AUTO.RTL.
    pub const AUTO_RTL: Self = Self::new(main_mode::AUTO, auto_sub_mode::RTL);
    /// AUTO.MISSION.
    pub const AUTO_MISSION: Self = Self::new(main_mode::AUTO, auto_sub_mode::MISSION);
    /// POSCTL.
    pub const POSCTL: Self = Self::new(main_mode::POSCTL, 0);
    /// ALTCTL.
    pub const ALTCTL: Self = Self::new(main_mode::ALTCTL, 0);
    /// MANUAL.
    pub const MANUAL: Self = Self::new(main_mode::MANUAL, 0);
    /// STABILIZED.
    pub const STABILIZED: Self = Self::new(main_mode::STABILIZED, 0);

    /// A mode from its main and sub mode.
    pub const fn new(main_mode: u8, sub_mode: u8) -> Self {
        Self {
            main_mode,
            sub_mode,
        }
    }

    /// HEARTBEAT.custom_mode.
    pub const fn to_custom_mode(self) -> u32 {
        ((self.main_mode as u32) << 16) | ((self.sub_mode as u32) << 24)
    }

    /// From HEARTBEAT.custom_mode or SET_MODE.custom_mode.
    pub const fn from_custom_mode(custom_mode: u32) -> Self {
        Self {
            main_mode: ((custom_mode >> 16) & 0xFF) as u8,
            sub_mode: ((custom_mode >> 24) & 0xFF) as u8,
        }
    }

    /// The PX4 mode the simulator's mode is (`None` for [`FlightMode::Disarmed`], which is not
    /// a PX4 mode).
    pub const fn of_flight_mode(mode: FlightMode) -> Option<Self> {
        match mode {
            FlightMode::Offboard => Some(Self::OFFBOARD),
            FlightMode::Hold => Some(Self::AUTO_LOITER),
            FlightMode::Land => Some(Self::AUTO_LAND),
            FlightMode::Disarmed => None,
        }
    }

    /// The simulator's mode for this PX4 mode, if the simulator flies it.
    pub const fn flight_mode(self) -> Option<FlightMode> {
        match (self.main_mode, self.sub_mode) {
            (main_mode::OFFBOARD, _) => Some(FlightMode::Offboard),
            (main_mode::AUTO, auto_sub_mode::LOITER) => Some(FlightMode::Hold),
            (main_mode::AUTO, auto_sub_mode::LAND) => Some(FlightMode::Land),
            _ => None,
        }
    }

    /// The name PX4, MAVROS and QGroundControl use ("OFFBOARD", "AUTO.LOITER", "POSCTL"), or
    /// `None` for numbers that are no PX4 mode.
    pub fn name(self) -> Option<&'static str> {
        let name = match (self.main_mode, self.sub_mode) {
            (main_mode::MANUAL, _) => "MANUAL",
            (main_mode::ALTCTL, _) => "ALTCTL",
            (main_mode::POSCTL, _) => "POSCTL",
            (main_mode::ACRO, _) => "ACRO",
            (main_mode::OFFBOARD, _) => "OFFBOARD",
            (main_mode::STABILIZED, _) => "STABILIZED",
            (main_mode::RATTITUDE, _) => "RATTITUDE",
            (main_mode::AUTO, auto_sub_mode::READY) => "AUTO.READY",
            (main_mode::AUTO, auto_sub_mode::TAKEOFF) => "AUTO.TAKEOFF",
            (main_mode::AUTO, auto_sub_mode::LOITER) => "AUTO.LOITER",
            (main_mode::AUTO, auto_sub_mode::MISSION) => "AUTO.MISSION",
            (main_mode::AUTO, auto_sub_mode::RTL) => "AUTO.RTL",
            (main_mode::AUTO, auto_sub_mode::LAND) => "AUTO.LAND",
            (main_mode::AUTO, auto_sub_mode::RTGS) => "AUTO.RTGS",
            (main_mode::AUTO, auto_sub_mode::FOLLOW_TARGET) => "AUTO.FOLLOW_TARGET",
            (main_mode::AUTO, auto_sub_mode::PRECLAND) => "AUTO.PRECLAND",
            (main_mode::AUTO, auto_sub_mode::VTOL_TAKEOFF) => "AUTO.VTOL_TAKEOFF",
            _ => return None,
        };
        Some(name)
    }

    /// The name, or the numbers when it is no PX4 mode.
    fn describe(self) -> String {
        match self.name() {
            Some(name) => name.to_string(),
            None => format!("main mode {} sub mode {}", self.main_mode, self.sub_mode),
        }
    }

    /// The MAV_MODE_FLAG bits PX4's heartbeat adds for this mode (from the control mode it
    /// implies): AUTO modes are AUTO | GUIDED | STABILIZE, OFFBOARD is STABILIZE (attitude
    /// control on, neither manual nor auto).
    fn base_mode_flags(self) -> u8 {
        match self.main_mode {
            main_mode::AUTO => {
                MODE_FLAG_AUTO_ENABLED | MODE_FLAG_GUIDED_ENABLED | MODE_FLAG_STABILIZE_ENABLED
            }
            main_mode::OFFBOARD => MODE_FLAG_STABILIZE_ENABLED,
            main_mode::MANUAL | main_mode::ACRO => MODE_FLAG_MANUAL_INPUT_ENABLED,
            main_mode::ALTCTL | main_mode::POSCTL | main_mode::STABILIZED => {
                MODE_FLAG_MANUAL_INPUT_ENABLED | MODE_FLAG_STABILIZE_ENABLED
            }
            _ => 0,
        }
    }
}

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
    /// A SET_POSITION_TARGET_LOCAL_NED was ignored (reported once per distinct reason).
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
    /// Valid messages received from it.
    pub messages: u64,
}

/// The telemetry streams (PX4's onboard-mode defaults, `mavlink_main.cpp`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Heartbeat,
    SysStatus,
    ExtendedSysState,
    Attitude,
    AttitudeQuaternion,
    LocalPositionNed,
    GlobalPositionInt,
    Altitude,
    DistanceSensor,
    HomePosition,
}

const STREAMS: [Stream; 10] = [
    Stream::Heartbeat,
    Stream::SysStatus,
    Stream::ExtendedSysState,
    Stream::Attitude,
    Stream::AttitudeQuaternion,
    Stream::LocalPositionNed,
    Stream::GlobalPositionInt,
    Stream::Altitude,
    Stream::DistanceSensor,
    Stream::HomePosition,
];

impl Stream {
    fn msg_id(self) -> u32 {
        match self {
            Self::Heartbeat => mav::HEARTBEAT_DATA::ID,
            Self::SysStatus => mav::SYS_STATUS_DATA::ID,
            Self::ExtendedSysState => mav::EXTENDED_SYS_STATE_DATA::ID,
            Self::Attitude => mav::ATTITUDE_DATA::ID,
            Self::AttitudeQuaternion => mav::ATTITUDE_QUATERNION_DATA::ID,
            Self::LocalPositionNed => mav::LOCAL_POSITION_NED_DATA::ID,
            Self::GlobalPositionInt => mav::GLOBAL_POSITION_INT_DATA::ID,
            Self::Altitude => mav::ALTITUDE_DATA::ID,
            Self::DistanceSensor => mav::DISTANCE_SENSOR_DATA::ID,
            Self::HomePosition => mav::HOME_POSITION_DATA::ID,
        }
    }

    /// PX4's rate on the onboard link, Hz.
    fn default_rate_hz(self) -> f64 {
        match self {
            Self::Heartbeat => 1.0,
            Self::SysStatus => 5.0,
            Self::ExtendedSysState => 5.0,
            Self::Attitude => 100.0,
            Self::AttitudeQuaternion => 50.0,
            Self::LocalPositionNed => 30.0,
            Self::GlobalPositionInt => 50.0,
            Self::Altitude => 10.0,
            Self::DistanceSensor => 10.0,
            Self::HomePosition => 0.5,
        }
    }

    fn default_interval_ns(self) -> u64 {
        (1e9 / self.default_rate_hz()).round() as u64
    }

    fn of_msg_id(id: u32) -> Option<Self> {
        STREAMS.into_iter().find(|s| s.msg_id() == id)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct StreamState {
    /// `None`: disabled.
    interval_ns: Option<u64>,
    next_due_ns: u64,
}

/// A message ready to be framed: id, CRC extra, truncated MAVLink 2 payload.
#[derive(Clone, Copy)]
struct Outgoing {
    id: u32,
    extra_crc: u8,
    name: &'static str,
    payload: [u8; MAX_PAYLOAD],
    len: usize,
}

impl Outgoing {
    fn of<D: MessageData>(data: &D) -> Self {
        let mut payload = [0u8; MAX_PAYLOAD];
        // The buffer holds the largest payload, so `ser` cannot run out of room.
        let len = data.ser(MavlinkVersion::V2, &mut payload);
        Self {
            id: D::ID,
            extra_crc: D::EXTRA_CRC,
            name: D::NAME,
            payload,
            len: truncated_len(&payload[..len]),
        }
    }

    /// COMMAND_ACK written by hand: the crate (without `mav2-message-extensions`) has neither
    /// the target_system/target_component extension fields nor a way to ack a command id that
    /// is not in its MavCmd enum.
    fn command_ack(command: u16, result: CommandResult, target_system: u8, target: u8) -> Self {
        let mut payload = [0u8; MAX_PAYLOAD];
        // Wire order: command u16, result u8, then the extensions progress u8,
        // result_param2 i32, target_system u8, target_component u8.
        payload[0..2].copy_from_slice(&command.to_le_bytes());
        payload[2] = result.mav_result();
        payload[8] = target_system;
        payload[9] = target;
        Self {
            id: mav::COMMAND_ACK_DATA::ID,
            extra_crc: mav::COMMAND_ACK_DATA::EXTRA_CRC,
            name: mav::COMMAND_ACK_DATA::NAME,
            payload,
            len: truncated_len(&payload[..10]),
        }
    }
}

/// MAVLink 2 drops trailing zero bytes of the payload (keeping at least one).
fn truncated_len(payload: &[u8]) -> usize {
    let mut len = payload.len();
    while len > 1 && payload[len - 1] == 0 {
        len -= 1;
    }
    len
}

/// A frame found in a datagram.
#[derive(Debug, Clone, Copy)]
struct Frame<'a> {
    system_id: u8,
    component_id: u8,
    msg_id: u32,
    payload: &'a [u8],
    /// Bytes the frame occupies, from its start-of-frame byte.
    len: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameError {
    Truncated,
    BadFlags,
    UnknownMessage,
    BadCrc,
}

fn known_message(id: u32) -> bool {
    mav::MavMessage::default_message_from_id(id).is_some()
}

/// Parses the frame starting at `buf[0]` (a start-of-frame byte).
fn parse_frame(buf: &[u8]) -> Result<Frame<'_>, FrameError> {
    let stx = buf.first().copied().ok_or(FrameError::Truncated)?;
    let payload_len = usize::from(*buf.get(1).ok_or(FrameError::Truncated)?);
    let (header_len, signature_len) = match stx {
        STX_V2 => {
            let incompat = *buf.get(2).ok_or(FrameError::Truncated)?;
            if incompat & !IFLAG_SIGNED != 0 {
                return Err(FrameError::BadFlags);
            }
            let sig = if incompat & IFLAG_SIGNED != 0 {
                SIGNATURE_LEN
            } else {
                0
            };
            (V2_HEADER_LEN, sig)
        }
        STX_V1 => (V1_HEADER_LEN, 0),
        _ => return Err(FrameError::Truncated),
    };
    let total = header_len + payload_len + CRC_LEN + signature_len;
    let frame = buf.get(..total).ok_or(FrameError::Truncated)?;
    let (system_id, component_id, msg_id) = if stx == STX_V2 {
        (
            frame[5],
            frame[6],
            u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
        )
    } else {
        (frame[3], frame[4], u32::from(frame[5]))
    };
    if !known_message(msg_id) {
        return Err(FrameError::UnknownMessage);
    }
    let crc_at = header_len + payload_len;
    let crc = u16::from_le_bytes([frame[crc_at], frame[crc_at + 1]]);
    let extra = <mav::MavMessage as mavlink::Message>::extra_crc(msg_id);
    if mavlink::calculate_crc(&frame[1..crc_at], extra) != crc {
        return Err(FrameError::BadCrc);
    }
    Ok(Frame {
        system_id,
        component_id,
        msg_id,
        payload: &frame[header_len..crc_at],
        len: total,
    })
}

/// A payload, zero-extended to the largest size (MAVLink 2 truncates trailing zeros; older
/// senders omit extension fields).
struct Payload([u8; MAX_PAYLOAD]);

impl Payload {
    fn new(bytes: &[u8]) -> Self {
        let mut p = [0u8; MAX_PAYLOAD];
        let n = bytes.len().min(MAX_PAYLOAD);
        p[..n].copy_from_slice(&bytes[..n]);
        Self(p)
    }

    fn array<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(src) = self.0.get(at..at + N) {
            out.copy_from_slice(src);
        }
        out
    }

    fn u8(&self, at: usize) -> u8 {
        self.0.get(at).copied().unwrap_or(0)
    }

    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes(self.array(at))
    }

    fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.array(at))
    }

    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.array(at))
    }

    fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.array(at))
    }

    fn f32(&self, at: usize) -> f32 {
        f32::from_le_bytes(self.array(at))
    }
}

/// A command from COMMAND_LONG or COMMAND_INT, decoded by hand so that command ids outside
/// the crate's MavCmd enum can still be answered UNSUPPORTED.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    command: u16,
    target_system: u8,
    target_component: u8,
    /// param1..param7; for COMMAND_INT, 5 and 6 are the integers x and y.
    params: [f32; 7],
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct PositionTarget {
    target_system: u8,
    target_component: u8,
    frame: u8,
    type_mask: u16,
    pos: [f32; 3],
    vel: [f32; 3],
    acc: [f32; 3],
    yaw: f32,
    yaw_rate: f32,
}

/// The messages the endpoint acts on, decoded from raw payloads (MAVLink wire order: fields
/// sorted by size, extensions after).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Inbound {
    Heartbeat {
        mav_type: u8,
    },
    Command(Command),
    SetPositionTarget(PositionTarget),
    SetMode {
        target_system: u8,
        base_mode: u8,
        custom_mode: u32,
    },
    Timesync {
        tc1: i64,
        ts1: i64,
    },
    Other,
}

fn decode(msg_id: u32, payload: &[u8]) -> Inbound {
    let p = Payload::new(payload);
    match msg_id {
        mav::HEARTBEAT_DATA::ID => Inbound::Heartbeat { mav_type: p.u8(4) },
        mav::COMMAND_LONG_DATA::ID => Inbound::Command(Command {
            command: p.u16(28),
            target_system: p.u8(30),
            target_component: p.u8(31),
            params: std::array::from_fn(|i| p.f32(4 * i)),
        }),
        mav::COMMAND_INT_DATA::ID => {
            let mut params = [0f32; 7];
            for (i, v) in params.iter_mut().take(4).enumerate() {
                *v = p.f32(4 * i);
            }
            params[4] = p.i32(16) as f32;
            params[5] = p.i32(20) as f32;
            params[6] = p.f32(24);
            Inbound::Command(Command {
                command: p.u16(28),
                target_system: p.u8(30),
                target_component: p.u8(31),
                params,
            })
        }
        mav::SET_POSITION_TARGET_LOCAL_NED_DATA::ID => Inbound::SetPositionTarget(PositionTarget {
            pos: [p.f32(4), p.f32(8), p.f32(12)],
            vel: [p.f32(16), p.f32(20), p.f32(24)],
            acc: [p.f32(28), p.f32(32), p.f32(36)],
            yaw: p.f32(40),
            yaw_rate: p.f32(44),
            type_mask: p.u16(48),
            target_system: p.u8(50),
            target_component: p.u8(51),
            frame: p.u8(52),
        }),
        MSG_SET_MODE => Inbound::SetMode {
            custom_mode: p.u32(0),
            target_system: p.u8(4),
            base_mode: p.u8(5),
        },
        mav::TIMESYNC_DATA::ID => Inbound::Timesync {
            tc1: p.i64(0),
            ts1: p.i64(8),
        },
        _ => Inbound::Other,
    }
}

fn command_name(id: u16) -> String {
    let name = match id {
        CMD_NAV_RETURN_TO_LAUNCH => "MAV_CMD_NAV_RETURN_TO_LAUNCH",
        CMD_NAV_LAND => "MAV_CMD_NAV_LAND",
        CMD_DO_SET_MODE => "MAV_CMD_DO_SET_MODE",
        CMD_COMPONENT_ARM_DISARM => "MAV_CMD_COMPONENT_ARM_DISARM",
        CMD_GET_MESSAGE_INTERVAL => "MAV_CMD_GET_MESSAGE_INTERVAL",
        CMD_SET_MESSAGE_INTERVAL => "MAV_CMD_SET_MESSAGE_INTERVAL",
        CMD_REQUEST_MESSAGE => "MAV_CMD_REQUEST_MESSAGE",
        CMD_REQUEST_AUTOPILOT_CAPABILITIES => "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
        _ => return format!("MAV_CMD({id})"),
    };
    name.to_string()
}

/// What a command handler decided.
struct Outcome {
    result: CommandResult,
    detail: String,
    /// Sent to the requester after the ack (REQUEST_MESSAGE and friends).
    reply: Option<Outgoing>,
}

impl Outcome {
    fn new(result: CommandResult, detail: impl Into<String>) -> Self {
        Self {
            result,
            detail: detail.into(),
            reply: None,
        }
    }
}

/// PX4's map projection (azimuthal equidistant, `MapProjection::reproject`): local north/east
/// around home → latitude/longitude, degrees.
fn local_to_global(home_lat_deg: f64, home_lon_deg: f64, north_m: f64, east_m: f64) -> (f64, f64) {
    let lat0 = home_lat_deg.to_radians();
    let lon0 = home_lon_deg.to_radians();
    let x = north_m / EARTH_RADIUS_M;
    let y = east_m / EARTH_RADIUS_M;
    let c = x.hypot(y);
    if c <= 0.0 || !c.is_finite() {
        return (home_lat_deg, home_lon_deg);
    }
    let (sin_c, cos_c) = c.sin_cos();
    let (sin_lat0, cos_lat0) = lat0.sin_cos();
    let lat = (cos_c * sin_lat0 + x * sin_c * cos_lat0 / c).asin();
    let lon = lon0 + (y * sin_c).atan2(c * cos_lat0 * cos_c - x * sin_lat0 * sin_c);
    let lon_deg = (lon.to_degrees() + 180.0).rem_euclid(360.0) - 180.0;
    (lat.to_degrees(), lon_deg)
}

/// ZYX Euler angles → quaternion (w, x, y, z), body → NED.
fn euler_to_quat(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

fn time_boot_ms(t_ns: u64) -> u32 {
    // MAVLink's time_boot_ms wraps after 49.7 days.
    (t_ns / 1_000_000) as u32
}

fn landed_state(l: LandedState) -> mav::MavLandedState {
    match l {
        LandedState::Unknown => mav::MavLandedState::MAV_LANDED_STATE_UNDEFINED,
        LandedState::OnGround => mav::MavLandedState::MAV_LANDED_STATE_ON_GROUND,
        LandedState::InAir => mav::MavLandedState::MAV_LANDED_STATE_IN_AIR,
        LandedState::Takeoff => mav::MavLandedState::MAV_LANDED_STATE_TAKEOFF,
        LandedState::Landing => mav::MavLandedState::MAV_LANDED_STATE_LANDING,
    }
}

/// The rangefinder's limits as announced in DISTANCE_SENSOR, cm (a Lidar-Lite class sensor;
/// the simulator's rangefinder itself has no limits).
const RANGEFINDER_MIN_CM: u16 = 5;
const RANGEFINDER_MAX_CM: u16 = 4000;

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
                }
                self.stats.handled += 1;
            }
            Inbound::Command(cmd) => self.on_command(from, sys, comp, &cmd, sim),
            Inbound::SetPositionTarget(sp) => self.on_setpoint(from, &sp, sim),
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

    /// Keeps track of armed/mode changes the simulator made on its own: a disarm (PX4 keeps
    /// the mode) and leaving OFFBOARD without being asked (the offboard-loss failsafe).
    fn observe(&mut self, st: &VehicleState) {
        if let Some((was_armed, was_mode)) = self.observed {
            if was_armed && !st.armed {
                if let Some(m) = Px4CustomMode::of_flight_mode(was_mode) {
                    self.disarmed_mode = m;
                }
                self.failsafe = false;
            }
            if was_armed && st.armed && was_mode == FlightMode::Offboard && st.mode != was_mode {
                self.failsafe = true;
            }
        }
        self.observed = Some((st.armed, st.mode));
    }

    /// After a change we asked for: no failsafe.
    fn observe_requested(&mut self, sim: &Simulator) {
        let st = sim.state();
        self.observed = Some((st.armed, st.mode));
        self.failsafe = false;
    }

    fn mode_for(&self, st: &VehicleState) -> Px4CustomMode {
        if st.armed {
            Px4CustomMode::of_flight_mode(st.mode).unwrap_or(self.disarmed_mode)
        } else {
            self.disarmed_mode
        }
    }

    fn targets_us(&self, system: u8, component: u8) -> bool {
        system == self.config.system_id && (component == self.config.component_id || component == 0)
    }

    #[allow(clippy::too_many_arguments)]
    fn answer(
        &mut self,
        from: SocketAddr,
        sys: u8,
        comp: u8,
        command_id: u16,
        via: &str,
        outcome: Outcome,
        now: u64,
    ) {
        let ack = Outgoing::command_ack(command_id, outcome.result, sys, comp);
        self.send(from, &ack);
        if let Some(reply) = outcome.reply {
            self.send(from, &reply);
        }
        let command = command_name(command_id);
        let what = format!(
            "{via} {command} from {from} (system {sys} component {comp}): {:?}, {}",
            outcome.result, outcome.detail
        );
        tracing::debug!("{what}");
        self.events.push(VehicleLinkEvent {
            t_ns: now,
            what,
            kind: VehicleLinkEventKind::Command {
                addr: from,
                system_id: sys,
                component_id: comp,
                command_id,
                command,
                result: outcome.result,
                detail: outcome.detail,
            },
        });
    }

    fn on_command(
        &mut self,
        from: SocketAddr,
        sys: u8,
        comp: u8,
        cmd: &Command,
        sim: &mut Simulator,
    ) {
        // PX4's evaluate_target_ok: capability requests may be broadcast (any component); the
        // rest need our system and our component or MAV_COMP_ID_ALL.
        // (MAV_CMD_REQUEST_PROTOCOL_VERSION, the other one, is deprecated and answered
        // UNSUPPORTED, which clients take as "MAVLink 2 not confirmed, keep going".)
        let broadcast_ok = cmd.command == CMD_REQUEST_AUTOPILOT_CAPABILITIES;
        let ok = if broadcast_ok {
            cmd.target_system == 0 || cmd.target_system == self.config.system_id
        } else {
            self.targets_us(cmd.target_system, cmd.target_component)
        };
        if !ok {
            self.stats.ignored_wrong_target += 1;
            return;
        }
        self.stats.commands_received += 1;
        let outcome = self.execute(cmd, sim);
        if outcome.result == CommandResult::Unsupported {
            self.stats.unsupported_commands += 1;
            self.stats.unsupported += 1;
        } else {
            self.stats.handled += 1;
        }
        let now = sim.time_ns();
        self.answer(from, sys, comp, cmd.command, "command", outcome, now);
    }

    fn execute(&mut self, cmd: &Command, sim: &mut Simulator) -> Outcome {
        let p = cmd.params;
        match cmd.command {
            CMD_DO_SET_MODE => {
                let base_mode = float_to_u8(p[0]);
                let mode = Px4CustomMode::new(float_to_u8(p[1]), float_to_u8(p[2]));
                self.request_mode(sim, base_mode, mode)
            }
            CMD_NAV_LAND => self.switch_mode(sim, Px4CustomMode::AUTO_LAND),
            CMD_COMPONENT_ARM_DISARM => self.arm_disarm(sim, p[0], p[1]),
            CMD_NAV_RETURN_TO_LAUNCH => Outcome::new(
                CommandResult::Unsupported,
                "the simulator has no return-to-launch",
            ),
            CMD_REQUEST_MESSAGE => self.request_message(sim, p[0]),
            CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                if p[0].round() == 1.0 {
                    let mut o = Outcome::new(CommandResult::Accepted, "AUTOPILOT_VERSION follows");
                    o.reply = Some(self.autopilot_version());
                    o
                } else {
                    Outcome::new(CommandResult::Accepted, "param1 ≠ 1: nothing requested")
                }
            }
            CMD_SET_MESSAGE_INTERVAL => self.set_message_interval(sim, p[0], p[1]),
            CMD_GET_MESSAGE_INTERVAL => self.get_message_interval(sim, p[0]),
            other => Outcome::new(
                CommandResult::Unsupported,
                format!("command {other} is not implemented by the simulated vehicle"),
            ),
        }
    }

    /// MAV_CMD_DO_SET_MODE / SET_MODE, read as PX4's Commander does.
    fn request_mode(&mut self, sim: &mut Simulator, base_mode: u8, mode: Px4CustomMode) -> Outcome {
        if base_mode & MODE_FLAG_CUSTOM_MODE_ENABLED == 0 {
            // Base-mode-only requests, mapped as PX4 maps them; none is a mode the simulator
            // flies.
            let wanted = if base_mode & MODE_FLAG_AUTO_ENABLED != 0 {
                Px4CustomMode::AUTO_MISSION
            } else if base_mode & MODE_FLAG_MANUAL_INPUT_ENABLED != 0 {
                if base_mode & MODE_FLAG_GUIDED_ENABLED != 0 {
                    Px4CustomMode::POSCTL
                } else if base_mode & MODE_FLAG_STABILIZE_ENABLED != 0 {
                    Px4CustomMode::STABILIZED
                } else {
                    Px4CustomMode::MANUAL
                }
            } else {
                return Outcome::new(
                    CommandResult::Accepted,
                    format!(
                        "base_mode 0x{base_mode:02x} names no mode and PX4 does not arm by mode: nothing changed"
                    ),
                );
            };
            return self.switch_mode(sim, wanted);
        }
        // PX4: AUTO without a sub mode is AUTO.MISSION.
        let mode = if mode.main_mode == main_mode::AUTO && mode.sub_mode == 0 {
            Px4CustomMode::AUTO_MISSION
        } else if mode.main_mode != main_mode::AUTO {
            Px4CustomMode::new(mode.main_mode, 0)
        } else {
            mode
        };
        self.switch_mode(sim, mode)
    }

    fn switch_mode(&mut self, sim: &mut Simulator, mode: Px4CustomMode) -> Outcome {
        let Some(flight_mode) = mode.flight_mode() else {
            let detail = match mode.name() {
                Some(name) => format!(
                    "{name} is not simulated (the simulator flies OFFBOARD, AUTO.LOITER and AUTO.LAND)"
                ),
                None => format!("{} is no PX4 mode", mode.describe()),
            };
            return Outcome::new(CommandResult::Denied, detail);
        };
        let name = mode.describe();
        if !sim.state().armed {
            return match flight_mode {
                FlightMode::Hold => {
                    self.disarmed_mode = mode;
                    Outcome::new(
                        CommandResult::Accepted,
                        format!("{name} selected (disarmed: entered when armed)"),
                    )
                }
                FlightMode::Offboard => {
                    let max_age_s = sim.config().px4.offboard_stream_max_age_s;
                    let fresh = self.last_setpoint_ns.is_some_and(|t| {
                        sim.time_ns().saturating_sub(t) <= (max_age_s * 1e9) as u64
                    });
                    if fresh {
                        self.disarmed_mode = mode;
                        Outcome::new(
                            CommandResult::Accepted,
                            format!("{name} selected (disarmed: entered when armed)"),
                        )
                    } else {
                        Outcome::new(
                            CommandResult::TemporarilyRejected,
                            format!(
                                "{name} refused: no velocity setpoint within the last {max_age_s} s"
                            ),
                        )
                    }
                }
                _ => Outcome::new(
                    CommandResult::TemporarilyRejected,
                    format!("{name} refused: the vehicle is disarmed"),
                ),
            };
        }
        match sim.request_mode(flight_mode) {
            Ok(()) => {
                self.observe_requested(sim);
                Outcome::new(CommandResult::Accepted, format!("mode {name}"))
            }
            Err(e) => Outcome::new(
                CommandResult::TemporarilyRejected,
                format!("{name} refused: {e}"),
            ),
        }
    }

    fn arm_disarm(&mut self, sim: &mut Simulator, param1: f32, param2: f32) -> Outcome {
        if !param1.is_finite() || (param1.round() != 0.0 && param1.round() != 1.0) {
            // PX4 logs "Unsupported ARM_DISARM param" and leaves the result UNSUPPORTED.
            return Outcome::new(
                CommandResult::Unsupported,
                format!("param1 = {param1}: 1 arms, 0 disarms"),
            );
        }
        let forced = param2.is_finite() && (param2.round() as i64) == ARM_DISARM_FORCE_MAGIC;
        let st = sim.state();
        if param1.round() == 1.0 {
            if st.armed {
                return Outcome::new(CommandResult::Accepted, "already armed");
            }
            return match sim.arm() {
                Ok(()) => {
                    let mut detail = String::from("armed");
                    if self.disarmed_mode == Px4CustomMode::OFFBOARD {
                        match sim.request_mode(FlightMode::Offboard) {
                            Ok(()) => detail.push_str(" into OFFBOARD"),
                            Err(e) => detail.push_str(&format!(
                                " into AUTO.LOITER (OFFBOARD was selected, but {e})"
                            )),
                        }
                    } else {
                        detail.push_str(" into AUTO.LOITER");
                    }
                    self.observe_requested(sim);
                    Outcome::new(CommandResult::Accepted, detail)
                }
                Err(e) => Outcome::new(CommandResult::TemporarilyRejected, e.to_string()),
            };
        }
        if !st.armed {
            return Outcome::new(CommandResult::Accepted, "already disarmed");
        }
        if !st.landed && !forced {
            return Outcome::new(
                CommandResult::TemporarilyRejected,
                "disarming refused: not landed (param2 = 21196 forces it)",
            );
        }
        if let Some(m) = Px4CustomMode::of_flight_mode(st.mode) {
            self.disarmed_mode = m;
        }
        sim.disarm();
        self.observe_requested(sim);
        Outcome::new(
            CommandResult::Accepted,
            if forced && !st.landed {
                "disarmed in the air (forced): the vehicle falls"
            } else {
                "disarmed"
            },
        )
    }

    fn request_message(&mut self, sim: &Simulator, param1: f32) -> Outcome {
        let Some(id) = float_to_msg_id(param1) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param1 = {param1} is no message id"),
            );
        };
        let reply = if id == mav::AUTOPILOT_VERSION_DATA::ID {
            Some(self.autopilot_version())
        } else {
            match Stream::of_msg_id(id) {
                Some(Stream::DistanceSensor) if !sim.config().rangefinder => None,
                Some(stream) => {
                    let st = sim.state();
                    let tel = sim.telemetry();
                    Some(self.encode_stream(stream, &st, &tel, sim))
                }
                None => None,
            }
        };
        match reply {
            Some(out) => {
                let mut o = Outcome::new(CommandResult::Accepted, format!("{} follows", out.name));
                o.reply = Some(out);
                o
            }
            None => Outcome::new(
                CommandResult::Denied,
                format!("message {id} is not available from the simulated vehicle"),
            ),
        }
    }

    fn stream_index(&self, sim: &Simulator, id: u32) -> Option<usize> {
        let stream = Stream::of_msg_id(id)?;
        if stream == Stream::DistanceSensor && !sim.config().rangefinder {
            return None;
        }
        STREAMS.iter().position(|s| *s == stream)
    }

    fn set_message_interval(&mut self, sim: &Simulator, param1: f32, param2: f32) -> Outcome {
        let Some(id) = float_to_msg_id(param1) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param1 = {param1} is no message id"),
            );
        };
        let Some(i) = self.stream_index(sim, id) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("message {id} is not streamed by the simulated vehicle"),
            );
        };
        let interval_us = f64::from(param2);
        let (interval_ns, what) = if interval_us == -1.0 {
            (None, "disabled".to_string())
        } else if interval_us == 0.0 {
            let d = STREAMS[i].default_interval_ns();
            (Some(d), format!("default interval {} µs", d / 1000))
        } else if interval_us.is_finite() && interval_us > 0.0 {
            let ns = (interval_us * 1e3).round().max(1.0) as u64;
            (Some(ns), format!("interval {interval_us} µs"))
        } else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param2 = {param2}: use an interval in µs, -1 (off) or 0 (default)"),
            );
        };
        self.streams[i] = StreamState {
            interval_ns,
            next_due_ns: sim.time_ns(),
        };
        Outcome::new(CommandResult::Accepted, format!("message {id}: {what}"))
    }

    fn get_message_interval(&mut self, sim: &Simulator, param1: f32) -> Outcome {
        let Some(id) = float_to_msg_id(param1) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("param1 = {param1} is no message id"),
            );
        };
        // MESSAGE_INTERVAL: -1 disabled, 0 not available, > 0 the interval.
        let interval_us = match self.stream_index(sim, id) {
            Some(i) => match self.streams[i].interval_ns {
                Some(ns) => i32::try_from(ns / 1000).unwrap_or(i32::MAX),
                None => -1,
            },
            None => 0,
        };
        let Ok(message_id) = u16::try_from(id) else {
            return Outcome::new(
                CommandResult::Denied,
                format!("message id {id} does not fit MESSAGE_INTERVAL"),
            );
        };
        let mut o = Outcome::new(
            CommandResult::Accepted,
            format!("message {id}: interval {interval_us} µs"),
        );
        o.reply = Some(Outgoing::of(&mav::MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id,
        }));
        o
    }

    fn on_setpoint(&mut self, from: SocketAddr, sp: &PositionTarget, sim: &mut Simulator) {
        // PX4 accepts setpoints for its system or broadcast, its component or broadcast.
        let sys_ok = sp.target_system == self.config.system_id || sp.target_system == 0;
        let comp_ok = sp.target_component == self.config.component_id || sp.target_component == 0;
        if !(sys_ok && comp_ok) {
            self.stats.ignored_wrong_target += 1;
            return;
        }
        match velocity_setpoint(sp, sim.state().yaw_rad) {
            Ok(cmd) => {
                sim.set_velocity_setpoint(&cmd);
                self.last_setpoint_ns = Some(sim.time_ns());
                self.last_setpoint_rejection = None;
                self.stats.setpoints_applied += 1;
                self.stats.handled += 1;
            }
            Err(reason) => {
                self.stats.unsupported_setpoints += 1;
                self.stats.unsupported += 1;
                if self.last_setpoint_rejection.as_deref() != Some(reason.as_str()) {
                    self.last_setpoint_rejection = Some(reason.clone());
                    tracing::warn!(%from, frame = sp.frame, type_mask = sp.type_mask, "setpoint ignored: {reason}");
                    self.events.push(VehicleLinkEvent {
                        t_ns: sim.time_ns(),
                        what: format!(
                            "SET_POSITION_TARGET_LOCAL_NED from {from} ignored (frame {}, type_mask 0x{:04x}): {reason}",
                            sp.frame, sp.type_mask
                        ),
                        kind: VehicleLinkEventKind::SetpointRejected {
                            addr: from,
                            frame: sp.frame,
                            type_mask: sp.type_mask,
                            reason,
                        },
                    });
                }
            }
        }
    }

    fn autopilot_version(&self) -> Outgoing {
        let caps = mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2;
        Outgoing::of(&mav::AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            // "touchdow" in ASCII, made unique per system id.
            uid: 0x746f_7563_6864_6f77 ^ u64::from(self.config.system_id),
            flight_sw_version: ANNOUNCED_PX4_VERSION,
            middleware_sw_version: 0,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: *b"tdsim\0\0\0",
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
        })
    }

    fn encode_stream(
        &self,
        stream: Stream,
        st: &VehicleState,
        tel: &Telemetry,
        sim: &Simulator,
    ) -> Outgoing {
        let t_ms = time_boot_ms(st.t_ns);
        let [n, e, d] = st.position_ned_m;
        let [vn, ve, vd] = st.velocity_ned_mps;
        let c = &self.config;
        match stream {
            Stream::Heartbeat => {
                let mode = self.mode_for(st);
                let mut base = MODE_FLAG_CUSTOM_MODE_ENABLED | mode.base_mode_flags();
                if st.armed {
                    base |= MODE_FLAG_SAFETY_ARMED;
                }
                let system_status = if !st.armed {
                    mav::MavState::MAV_STATE_STANDBY
                } else if self.failsafe {
                    mav::MavState::MAV_STATE_CRITICAL
                } else {
                    mav::MavState::MAV_STATE_ACTIVE
                };
                Outgoing::of(&mav::HEARTBEAT_DATA {
                    custom_mode: mode.to_custom_mode(),
                    mavtype: mav::MavType::MAV_TYPE_QUADROTOR,
                    autopilot: mav::MavAutopilot::MAV_AUTOPILOT_PX4,
                    base_mode: mav::MavModeFlag::from_bits_truncate(base),
                    system_status,
                    mavlink_version: 3,
                })
            }
            Stream::SysStatus => {
                use mav::MavSysStatusSensor as S;
                // Truth-fed estimator: every sensor the state needs is present and healthy.
                let mut sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_AHRS
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                if sim.config().rangefinder {
                    sensors |= S::MAV_SYS_STATUS_SENSOR_LASER_POSITION;
                }
                Outgoing::of(&mav::SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 0,
                    // No battery is simulated: "not sent" / "unknown".
                    voltage_battery: u16::MAX,
                    current_battery: -1,
                    drop_rate_comm: 0,
                    errors_comm: 0,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    battery_remaining: -1,
                })
            }
            Stream::ExtendedSysState => Outgoing::of(&mav::EXTENDED_SYS_STATE_DATA {
                vtol_state: mav::MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: landed_state(tel.landed),
            }),
            Stream::Attitude => {
                let [p, q, r] = st.angular_rate_body_radps;
                Outgoing::of(&mav::ATTITUDE_DATA {
                    time_boot_ms: t_ms,
                    roll: st.roll_rad as f32,
                    pitch: st.pitch_rad as f32,
                    yaw: st.yaw_rad as f32,
                    rollspeed: p as f32,
                    pitchspeed: q as f32,
                    yawspeed: r as f32,
                })
            }
            Stream::AttitudeQuaternion => {
                let [p, q, r] = st.angular_rate_body_radps;
                let [w, x, y, z] = euler_to_quat(st.roll_rad, st.pitch_rad, st.yaw_rad);
                Outgoing::of(&mav::ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: t_ms,
                    q1: w as f32,
                    q2: x as f32,
                    q3: y as f32,
                    q4: z as f32,
                    rollspeed: p as f32,
                    pitchspeed: q as f32,
                    yawspeed: r as f32,
                })
            }
            Stream::LocalPositionNed => Outgoing::of(&mav::LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                x: n as f32,
                y: e as f32,
                z: d as f32,
                vx: vn as f32,
                vy: ve as f32,
                vz: vd as f32,
            }),
            Stream::GlobalPositionInt => {
                let (lat, lon) = local_to_global(c.home_lat_deg, c.home_lon_deg, n, e);
                let heading_cdeg = (st.yaw_rad.to_degrees().rem_euclid(360.0) * 100.0).round();
                Outgoing::of(&mav::GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t_ms,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: ((c.home_alt_m - d) * 1e3).round() as i32,
                    relative_alt: (-d * 1e3).round() as i32,
                    vx: (vn * 100.0).round() as i16,
                    vy: (ve * 100.0).round() as i16,
                    vz: (vd * 100.0).round() as i16,
                    hdg: (heading_cdeg as u16) % 36000,
                })
            }
            Stream::Altitude => {
                let height = tel.height_m.map_or(f32::NAN, |h| h as f32);
                Outgoing::of(&mav::ALTITUDE_DATA {
                    time_usec: st.t_ns / 1000,
                    altitude_monotonic: (c.home_alt_m - d) as f32,
                    altitude_amsl: (c.home_alt_m - d) as f32,
                    altitude_local: -d as f32,
                    altitude_relative: -d as f32,
                    altitude_terrain: height,
                    bottom_clearance: height,
                })
            }
            Stream::DistanceSensor => {
                // A downward rangefinder at the centre of mass measures along body z: the
                // slant range height / cos(tilt).
                let cos_tilt = st.body_to_ned[2][2];
                let height = tel.height_m.unwrap_or(-d);
                let out_of_range = RANGEFINDER_MAX_CM + 1;
                let current = if cos_tilt > 0.1 && height.is_finite() {
                    let cm = (height / cos_tilt * 100.0).round();
                    if cm > f64::from(RANGEFINDER_MAX_CM) {
                        out_of_range
                    } else {
                        cm.max(0.0) as u16
                    }
                } else {
                    out_of_range
                };
                Outgoing::of(&mav::DISTANCE_SENSOR_DATA {
                    time_boot_ms: t_ms,
                    min_distance: RANGEFINDER_MIN_CM,
                    max_distance: RANGEFINDER_MAX_CM,
                    current_distance: current,
                    mavtype: mav::MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                    id: 0,
                    orientation: mav::MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    covariance: 0,
                })
            }
            Stream::HomePosition => Outgoing::of(&mav::HOME_POSITION_DATA {
                latitude: (c.home_lat_deg * 1e7).round() as i32,
                longitude: (c.home_lon_deg * 1e7).round() as i32,
                altitude: (c.home_alt_m * 1e3).round() as i32,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                q: [1.0, 0.0, 0.0, 0.0],
                approach_x: 0.0,
                approach_y: 0.0,
                approach_z: 0.0,
            }),
        }
    }
}

/// A float command parameter as PX4 reads an 8-bit field (NaN and out of range: 0).
fn float_to_u8(v: f32) -> u8 {
    if v.is_finite() && (0.0..=255.0).contains(&v) {
        v as u8
    } else {
        0
    }
}

fn float_to_msg_id(v: f32) -> Option<u32> {
    let r = v.round();
    (v.is_finite() && (0.0..=16_777_215.0).contains(&r)).then_some(r as u32)
}

/// The velocity setpoint the simulator can follow, or why not. See the module docs.
fn velocity_setpoint(sp: &PositionTarget, yaw_rad: f64) -> Result<VelocityCommand, String> {
    let m = sp.type_mask;
    let vel_ignored = m & (MASK_VX | MASK_VY | MASK_VZ) != 0;
    match sp.frame {
        FRAME_BODY_NED => {
            if vel_ignored {
                return Err(format!(
                    "velocity not used (type_mask 0x{m:04x}): only velocity + yaw-rate setpoints are simulated"
                ));
            }
        }
        FRAME_LOCAL_NED => {
            if m & (MASK_X | MASK_Y | MASK_Z) != (MASK_X | MASK_Y | MASK_Z) {
                return Err(format!(
                    "position setpoint (type_mask 0x{m:04x}): only velocity + yaw-rate setpoints are simulated"
                ));
            }
            if vel_ignored {
                return Err(format!(
                    "velocity axis not used (type_mask 0x{m:04x}): vx, vy and vz are all needed"
                ));
            }
        }
        other => {
            return Err(format!(
                "coordinate frame {other} unsupported (MAV_FRAME_LOCAL_NED = 1 and MAV_FRAME_BODY_NED = 8 are)"
            ));
        }
    }
    let acc_axes = [MASK_AX, MASK_AY, MASK_AZ];
    let acc_used = acc_axes.iter().any(|bit| m & bit == 0);
    if acc_used {
        if m & MASK_FORCE != 0 {
            return Err("force setpoints are unsupported".to_string());
        }
        let nonzero = acc_axes
            .iter()
            .zip(sp.acc)
            .any(|(bit, a)| m & bit == 0 && a != 0.0);
        if nonzero {
            return Err(format!(
                "acceleration feed-forward {:?} unsupported (only zero, or ignore it)",
                sp.acc
            ));
        }
    }
    if m & MASK_YAW == 0 {
        return Err(format!(
            "yaw angle setpoint ({} rad) unsupported: ignore yaw (type_mask bit 10) and use yaw_rate",
            sp.yaw
        ));
    }
    let yaw_rate = if m & MASK_YAW_RATE == 0 {
        f64::from(sp.yaw_rate)
    } else {
        0.0
    };
    let [vx, vy, vz] = sp.vel.map(f64::from);
    if ![vx, vy, vz, yaw_rate].iter().all(|v| v.is_finite()) {
        return Err("non-finite velocity or yaw rate".to_string());
    }
    let (vx_b, vy_b) = if sp.frame == FRAME_LOCAL_NED {
        // NED → the yaw-rotated frame the simulator takes (it rotates back by the same yaw).
        let (s, c) = yaw_rad.sin_cos();
        (c * vx + s * vy, -s * vx + c * vy)
    } else {
        (vx, vy)
    };
    Ok(VelocityCommand {
        vx_mps: vx_b,
        vy_mps: vy_b,
        vz_mps: vz,
        yaw_rate_radps: yaw_rate,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, deprecated)]
mod tests {
    use super::*;
    use mavlink::{MavHeader, Message};

    fn frame_of(msg: &mav::MavMessage, sys: u8, comp: u8) -> Vec<u8> {
        let mut out = Vec::new();
        let header = MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: 7,
        };
        mavlink::write_v2_msg(&mut out, header, msg).unwrap();
        out
    }

    fn frame_v1_of(msg: &mav::MavMessage, sys: u8, comp: u8) -> Vec<u8> {
        let mut out = Vec::new();
        let header = MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: 7,
        };
        mavlink::write_v1_msg(&mut out, header, msg).unwrap();
        out
    }

    #[test]
    fn custom_mode_layout_matches_px4() {
        // OFFBOARD = 6 << 16 = 393216 (the number PX4 guides quote).
        assert_eq!(Px4CustomMode::OFFBOARD.to_custom_mode(), 393_216);
        assert_eq!(
            Px4CustomMode::AUTO_LOITER.to_custom_mode(),
            (4 << 16) | (3 << 24)
        );
        assert_eq!(
            Px4CustomMode::AUTO_LAND.to_custom_mode(),
            (4 << 16) | (6 << 24)
        );
        for m in [
            Px4CustomMode::OFFBOARD,
            Px4CustomMode::AUTO_LOITER,
            Px4CustomMode::AUTO_LAND,
            Px4CustomMode::POSCTL,
        ] {
            assert_eq!(Px4CustomMode::from_custom_mode(m.to_custom_mode()), m);
        }
        assert_eq!(Px4CustomMode::AUTO_RTL.name(), Some("AUTO.RTL"));
        assert_eq!(Px4CustomMode::new(42, 0).name(), None);
        assert_eq!(
            Px4CustomMode::AUTO_LAND.flight_mode(),
            Some(FlightMode::Land)
        );
        assert_eq!(Px4CustomMode::POSCTL.flight_mode(), None);
    }

    #[test]
    fn parser_accepts_crate_frames_v1_and_v2() {
        let msg = mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: mav::MavType::MAV_TYPE_GCS,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: mav::MavModeFlag::empty(),
            system_status: mav::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        for bytes in [frame_of(&msg, 255, 190), frame_v1_of(&msg, 255, 190)] {
            let f = parse_frame(&bytes).unwrap();
            assert_eq!((f.system_id, f.component_id, f.msg_id), (255, 190, 0));
            assert_eq!(f.len, bytes.len());
            assert_eq!(
                decode(f.msg_id, f.payload),
                Inbound::Heartbeat {
                    mav_type: mav::MavType::MAV_TYPE_GCS as u8
                }
            );
            // Every single-bit flip after the start byte is caught.
            for i in 1..bytes.len() {
                for bit in 0..8 {
                    let mut b = bytes.clone();
                    b[i] ^= 1 << bit;
                    if let Ok(f) = parse_frame(&b) {
                        panic!("flip of byte {i} bit {bit} accepted: {f:?}");
                    }
                }
            }
            assert_eq!(
                parse_frame(&bytes[..bytes.len() - 1]).unwrap_err(),
                FrameError::Truncated
            );
        }
    }

    #[test]
    fn hand_decoders_agree_with_the_crate() {
        let long = mav::COMMAND_LONG_DATA {
            param1: 1.0,
            param2: 6.0,
            param3: f32::NAN,
            param4: 4.5,
            param5: -5.0,
            param6: 6.25,
            param7: 7.0,
            command: mav::MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 0,
            confirmation: 3,
        };
        let bytes = frame_of(&mav::MavMessage::COMMAND_LONG(long.clone()), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        let Inbound::Command(c) = decode(f.msg_id, f.payload) else {
            panic!("not a command");
        };
        assert_eq!(c.command, CMD_DO_SET_MODE);
        assert_eq!((c.target_system, c.target_component), (1, 0));
        assert_eq!(c.params[0], 1.0);
        assert_eq!(c.params[1], 6.0);
        assert!(c.params[2].is_nan());
        assert_eq!(&c.params[3..], &[4.5, -5.0, 6.25, 7.0]);

        let int = mav::COMMAND_INT_DATA {
            param1: 2.0,
            param2: 3.0,
            param3: 4.0,
            param4: 5.0,
            x: 473_977_420,
            y: -85_455_940,
            z: 12.5,
            command: mav::MavCmd::MAV_CMD_NAV_LAND,
            target_system: 1,
            target_component: 1,
            frame: mav::MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 0,
        };
        let bytes = frame_of(&mav::MavMessage::COMMAND_INT(int), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        let Inbound::Command(c) = decode(f.msg_id, f.payload) else {
            panic!("not a command");
        };
        assert_eq!(c.command, CMD_NAV_LAND);
        assert_eq!(&c.params[..4], &[2.0, 3.0, 4.0, 5.0]);
        assert_eq!(c.params[4], 473_977_420f32);
        assert_eq!(c.params[6], 12.5);

        let sp = mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 5,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            vx: 0.5,
            vy: -0.25,
            vz: 0.125,
            afx: 7.0,
            afy: 8.0,
            afz: 9.0,
            yaw: 1.5,
            yaw_rate: -0.3,
            type_mask: mav::PositionTargetTypemask::from_bits_truncate(1479),
            target_system: 1,
            target_component: 1,
            coordinate_frame: mav::MavFrame::MAV_FRAME_BODY_NED,
        };
        let bytes = frame_of(&mav::MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        let Inbound::SetPositionTarget(p) = decode(f.msg_id, f.payload) else {
            panic!("not a setpoint");
        };
        assert_eq!(p.pos, [1.0, 2.0, 3.0]);
        assert_eq!(p.vel, [0.5, -0.25, 0.125]);
        assert_eq!(p.acc, [7.0, 8.0, 9.0]);
        assert_eq!((p.yaw, p.yaw_rate), (1.5, -0.3));
        assert_eq!(p.type_mask, 1479);
        assert_eq!(p.frame, FRAME_BODY_NED);

        let set_mode = mav::SET_MODE_DATA {
            custom_mode: Px4CustomMode::OFFBOARD.to_custom_mode(),
            target_system: 1,
            base_mode: mav::MavModeFlag::from_bits_truncate(129),
        };
        let bytes = frame_of(&mav::MavMessage::SET_MODE(set_mode), 9, 9);
        let f = parse_frame(&bytes).unwrap();
        assert_eq!(
            decode(f.msg_id, f.payload),
            Inbound::SetMode {
                target_system: 1,
                base_mode: 129,
                custom_mode: 393_216
            }
        );
    }

    #[test]
    fn command_ack_decodes_with_the_crate() {
        let ack = Outgoing::command_ack(CMD_NAV_LAND, CommandResult::Denied, 255, 190);
        let data =
            mav::COMMAND_ACK_DATA::deser(MavlinkVersion::V2, &ack.payload[..ack.len]).unwrap();
        assert_eq!(data.command, mav::MavCmd::MAV_CMD_NAV_LAND);
        assert_eq!(data.result, mav::MavResult::MAV_RESULT_DENIED);
        // The extension bytes carry the target.
        assert_eq!(ack.len, 10);
        assert_eq!((ack.payload[8], ack.payload[9]), (255, 190));
        assert_eq!(
            mav::MavMessage::extra_crc(mav::COMMAND_ACK_DATA::ID),
            ack.extra_crc
        );
    }

    #[test]
    fn projection_is_metric_near_home() {
        let (lat0, lon0, _) = PX4_SITL_HOME;
        let (lat, lon) = local_to_global(lat0, lon0, 100.0, 0.0);
        let north_m = (lat - lat0).to_radians() * EARTH_RADIUS_M;
        assert!((north_m - 100.0).abs() < 1e-6, "{north_m}");
        assert!((lon - lon0).abs() < 1e-12);
        let (lat, lon) = local_to_global(lat0, lon0, 0.0, 100.0);
        let east_m = (lon - lon0).to_radians() * EARTH_RADIUS_M * lat0.to_radians().cos();
        assert!((east_m - 100.0).abs() < 1e-3, "{east_m}");
        assert!((lat - lat0).abs() < 1e-8);
        assert_eq!(local_to_global(lat0, lon0, 0.0, 0.0), (lat0, lon0));
    }

    fn target(frame: u8, mask: u16) -> PositionTarget {
        PositionTarget {
            target_system: 1,
            target_component: 1,
            frame,
            type_mask: mask,
            pos: [9.0; 3],
            vel: [1.0, 2.0, 0.5],
            acc: [0.0; 3],
            yaw: 0.0,
            yaw_rate: 0.25,
        }
    }

    #[test]
    fn setpoint_rules() {
        // MAVSDK's / MAVROS's velocity + yaw rate mask.
        let body = velocity_setpoint(&target(FRAME_BODY_NED, 1479), 0.7).unwrap();
        assert_eq!(
            (body.vx_mps, body.vy_mps, body.vz_mps, body.yaw_rate_radps),
            (1.0, 2.0, 0.5, 0.25)
        );
        // Yaw rate ignored → 0.
        let r = velocity_setpoint(&target(FRAME_BODY_NED, 1479 | MASK_YAW_RATE), 0.0).unwrap();
        assert_eq!(r.yaw_rate_radps, 0.0);
        // LOCAL_NED: rotated into the yaw frame.
        let yaw: f64 = 0.7;
        let l = velocity_setpoint(&target(FRAME_LOCAL_NED, 1479), yaw).unwrap();
        let (s, c) = yaw.sin_cos();
        let north = c * l.vx_mps - s * l.vy_mps;
        let east = s * l.vx_mps + c * l.vy_mps;
        assert!((north - 1.0).abs() < 1e-12 && (east - 2.0).abs() < 1e-12);
        // Position in LOCAL_NED, yaw angle, non-zero acceleration, force, frame: refused.
        assert!(velocity_setpoint(&target(FRAME_LOCAL_NED, 1479 & !MASK_Z), 0.0).is_err());
        assert!(velocity_setpoint(&target(FRAME_BODY_NED, 1479 & !MASK_YAW), 0.0).is_err());
        let mut a = target(FRAME_BODY_NED, 1479 & !MASK_AX);
        assert!(
            velocity_setpoint(&a, 0.0).is_ok(),
            "zero acceleration is fine"
        );
        a.acc[0] = 0.5;
        assert!(velocity_setpoint(&a, 0.0).is_err());
        assert!(
            velocity_setpoint(&target(FRAME_BODY_NED, (1479 & !MASK_AX) | MASK_FORCE), 0.0)
                .is_err()
        );
        assert!(velocity_setpoint(&target(9, 1479), 0.0).is_err());
        assert!(velocity_setpoint(&target(FRAME_BODY_NED, 1479 | MASK_VZ), 0.0).is_err());
        // Body frame ignores the position fields whatever the mask says (as PX4).
        assert!(velocity_setpoint(&target(FRAME_BODY_NED, 1479 & !MASK_Z), 0.0).is_ok());
        let mut nan = target(FRAME_BODY_NED, 1479);
        nan.vel[1] = f32::NAN;
        assert!(velocity_setpoint(&nan, 0.0).is_err());
    }
}
