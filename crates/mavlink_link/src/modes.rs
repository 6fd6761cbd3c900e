//! Flight modes of PX4 and ArduPilot: how HEARTBEAT.custom_mode encodes them, their names,
//! and which MAVLink messages ask for them.
//!
//! PX4 (`src/modules/commander/px4_custom_mode.h`): custom_mode is a union of
//! `{ u16 reserved; u8 main_mode; u8 sub_mode }`, so custom_mode = (main << 16) | (sub << 24).
//! ArduCopter (`ArduCopter/mode.h`): custom_mode is the mode number.

use mavlink::dialects::common::MavCmd;
use serde::{Deserialize, Serialize};

use crate::config::Autopilot;

/// PX4 main and sub modes.
pub mod px4 {
    pub const MAIN_MANUAL: u8 = 1;
    pub const MAIN_ALTCTL: u8 = 2;
    pub const MAIN_POSCTL: u8 = 3;
    pub const MAIN_AUTO: u8 = 4;
    pub const MAIN_ACRO: u8 = 5;
    pub const MAIN_OFFBOARD: u8 = 6;
    pub const MAIN_STABILIZED: u8 = 7;
    pub const MAIN_RATTITUDE: u8 = 8;

    pub const AUTO_READY: u8 = 1;
    pub const AUTO_TAKEOFF: u8 = 2;
    pub const AUTO_LOITER: u8 = 3;
    pub const AUTO_MISSION: u8 = 4;
    pub const AUTO_RTL: u8 = 5;
    pub const AUTO_LAND: u8 = 6;
    pub const AUTO_RTGS: u8 = 7;
    pub const AUTO_FOLLOW_TARGET: u8 = 8;
    pub const AUTO_PRECLAND: u8 = 9;
    pub const AUTO_VTOL_TAKEOFF: u8 = 10;

    /// HEARTBEAT/SET_MODE custom_mode of a main and sub mode.
    pub const fn custom_mode(main: u8, sub: u8) -> u32 {
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// (main, sub) of a custom_mode.
    pub const fn split(custom_mode: u32) -> (u8, u8) {
        (
            ((custom_mode >> 16) & 0xff) as u8,
            ((custom_mode >> 24) & 0xff) as u8,
        )
    }

    /// Human name, as QGroundControl and MAVSDK print it ("OFFBOARD", "AUTO.LOITER").
    pub fn name(custom_mode: u32) -> String {
        let (main, sub) = split(custom_mode);
        let main_name = match main {
            MAIN_MANUAL => "MANUAL",
            MAIN_ALTCTL => "ALTCTL",
            MAIN_POSCTL => "POSCTL",
            MAIN_AUTO => "AUTO",
            MAIN_ACRO => "ACRO",
            MAIN_OFFBOARD => "OFFBOARD",
            MAIN_STABILIZED => "STABILIZED",
            MAIN_RATTITUDE => "RATTITUDE",
            _ => return format!("PX4({main}.{sub})"),
        };
        let sub_name = match (main, sub) {
            (_, 0) => return main_name.to_string(),
            (MAIN_AUTO, AUTO_READY) => "READY",
            (MAIN_AUTO, AUTO_TAKEOFF) => "TAKEOFF",
            (MAIN_AUTO, AUTO_LOITER) => "LOITER",
            (MAIN_AUTO, AUTO_MISSION) => "MISSION",
            (MAIN_AUTO, AUTO_RTL) => "RTL",
            (MAIN_AUTO, AUTO_LAND) => "LAND",
            (MAIN_AUTO, AUTO_RTGS) => "RTGS",
            (MAIN_AUTO, AUTO_FOLLOW_TARGET) => "FOLLOW_TARGET",
            (MAIN_AUTO, AUTO_PRECLAND) => "PRECLAND",
            (MAIN_AUTO, AUTO_VTOL_TAKEOFF) => "VTOL_TAKEOFF",
            (MAIN_POSCTL, 1) => "ORBIT",
            (MAIN_POSCTL, 2) => "SLOW",
            _ => return format!("{main_name}.{sub}"),
        };
        format!("{main_name}.{sub_name}")
    }
}

/// ArduCopter mode numbers.
pub mod ardupilot {
    pub const STABILIZE: u32 = 0;
    pub const ACRO: u32 = 1;
    pub const ALT_HOLD: u32 = 2;
    pub const AUTO: u32 = 3;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const RTL: u32 = 6;
    pub const CIRCLE: u32 = 7;
    pub const LAND: u32 = 9;
    pub const POSHOLD: u32 = 16;
    pub const BRAKE: u32 = 17;

    /// Human name as ArduPilot's ground stations print it ("GUIDED", "LOITER").
    pub fn name(custom_mode: u32) -> String {
        let name = match custom_mode {
            0 => "STABILIZE",
            1 => "ACRO",
            2 => "ALT_HOLD",
            3 => "AUTO",
            4 => "GUIDED",
            5 => "LOITER",
            6 => "RTL",
            7 => "CIRCLE",
            9 => "LAND",
            11 => "DRIFT",
            13 => "SPORT",
            14 => "FLIP",
            15 => "AUTOTUNE",
            16 => "POSHOLD",
            17 => "BRAKE",
            18 => "THROW",
            19 => "AVOID_ADSB",
            20 => "GUIDED_NOGPS",
            21 => "SMART_RTL",
            22 => "FLOWHOLD",
            23 => "FOLLOW",
            24 => "ZIGZAG",
            25 => "SYSTEMID",
            26 => "AUTOROTATE",
            27 => "AUTO_RTL",
            28 => "TURTLE",
            other => return format!("MODE({other})"),
        };
        name.to_string()
    }
}

/// The name of `custom_mode` on `autopilot`.
pub fn mode_name(autopilot: Autopilot, custom_mode: u32) -> String {
    match autopilot {
        Autopilot::Px4 => px4::name(custom_mode),
        Autopilot::ArduPilot => ardupilot::name(custom_mode),
    }
}

/// Whether `custom_mode` is the mode that follows our setpoints (PX4 OFFBOARD, ArduPilot
/// GUIDED).
pub fn is_setpoint_mode(autopilot: Autopilot, custom_mode: u32) -> bool {
    match autopilot {
        Autopilot::Px4 => px4::split(custom_mode).0 == px4::MAIN_OFFBOARD,
        Autopilot::ArduPilot => custom_mode == ardupilot::GUIDED,
    }
}

/// Whether `custom_mode` is the autopilot's own landing (PX4 AUTO.LAND or AUTO.PRECLAND,
/// ArduPilot LAND).
pub fn is_landing_mode(autopilot: Autopilot, custom_mode: u32) -> bool {
    match autopilot {
        Autopilot::Px4 => matches!(
            px4::split(custom_mode),
            (px4::MAIN_AUTO, px4::AUTO_LAND | px4::AUTO_PRECLAND)
        ),
        Autopilot::ArduPilot => custom_mode == ardupilot::LAND,
    }
}

/// Whether two custom modes are the same flight mode (PX4 ignores the reserved low 16 bits).
pub fn same_mode(autopilot: Autopilot, a: u32, b: u32) -> bool {
    match autopilot {
        Autopilot::Px4 => px4::split(a) == px4::split(b),
        Autopilot::ArduPilot => a == b,
    }
}

/// What the daemon can ask of the flight controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Request {
    /// The mode that follows our setpoints: PX4 OFFBOARD (same as `Guided` on ArduPilot).
    /// PX4 accepts it only while the setpoint stream is already running.
    Offboard,
    /// The mode that follows our setpoints: ArduPilot GUIDED (same as `Offboard` on PX4).
    Guided,
    /// Hold position: PX4 AUTO.LOITER, ArduPilot LOITER.
    Hold,
    /// Land where we are: PX4 MAV_CMD_NAV_LAND (AUTO.LAND), ArduPilot LAND.
    Land,
    /// Return to launch: PX4 AUTO.RTL, ArduPilot RTL.
    ReturnToLaunch,
    /// The autopilot's own precision landing on LANDING_TARGET messages: PX4 AUTO.PRECLAND,
    /// ArduPilot LAND (which follows the target when PLND_ENABLED = 1).
    PrecisionLand,
    /// MAV_CMD_SET_MESSAGE_INTERVAL: stream `message_id` every `interval_us` µs (ArduPilot
    /// streams nothing on a link until asked).
    MessageInterval { message_id: u32, interval_us: i32 },
    /// MAV_CMD_COMPONENT_ARM_DISARM(1); needs `allow_arming`.
    Arm,
    /// MAV_CMD_COMPONENT_ARM_DISARM(0); needs `allow_arming`.
    Disarm,
}

/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
pub const MODE_FLAG_CUSTOM_MODE_ENABLED: u8 = 1;
/// MAV_MODE_FLAG_SAFETY_ARMED.
pub const MODE_FLAG_SAFETY_ARMED: u8 = 128;

/// The messages one request sends on each attempt and how success shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandPlan {
    /// A SET_MODE(custom_mode) sent before the COMMAND_LONG (PX4 mode changes, as MAVROS and
    /// QGroundControl do it; PX4 acknowledges it as MAV_CMD_DO_SET_MODE).
    pub set_mode: Option<u32>,
    /// The COMMAND_LONG command.
    pub command: MavCmd,
    /// Its seven parameters.
    pub params: [f32; 7],
    /// The mode that, once seen in a heartbeat, also counts as success.
    pub target_mode: Option<u32>,
}

impl CommandPlan {
    fn set_mode(custom_mode: u32, main_or_number: f32, sub: f32, with_set_mode: bool) -> Self {
        Self {
            set_mode: with_set_mode.then_some(custom_mode),
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            params: [
                f32::from(MODE_FLAG_CUSTOM_MODE_ENABLED),
                main_or_number,
                sub,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            target_mode: Some(custom_mode),
        }
    }

    fn px4(main: u8, sub: u8) -> Self {
        Self::set_mode(
            px4::custom_mode(main, sub),
            f32::from(main),
            f32::from(sub),
            true,
        )
    }

    fn ardupilot(number: u32) -> Self {
        // Mode numbers are small, so the conversion to f32 is exact.
        Self::set_mode(number, number as f32, 0.0, false)
    }

    /// How `request` is carried out on `autopilot`.
    pub fn for_request(autopilot: Autopilot, request: Request) -> Self {
        match (autopilot, request) {
            (Autopilot::Px4, Request::Offboard | Request::Guided) => {
                Self::px4(px4::MAIN_OFFBOARD, 0)
            }
            (Autopilot::Px4, Request::Hold) => Self::px4(px4::MAIN_AUTO, px4::AUTO_LOITER),
            (Autopilot::Px4, Request::ReturnToLaunch) => Self::px4(px4::MAIN_AUTO, px4::AUTO_RTL),
            (Autopilot::Px4, Request::PrecisionLand) => {
                Self::px4(px4::MAIN_AUTO, px4::AUTO_PRECLAND)
            }
            (Autopilot::ArduPilot, Request::PrecisionLand) => Self::ardupilot(ardupilot::LAND),
            (
                _,
                Request::MessageInterval {
                    message_id,
                    interval_us,
                },
            ) => Self {
                set_mode: None,
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                // Message ids are below 2^24 and intervals below 2^24 µs in practice: exact.
                params: [
                    message_id as f32,
                    interval_us as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
                target_mode: None,
            },
            (Autopilot::Px4, Request::Land) => Self {
                set_mode: None,
                command: MavCmd::MAV_CMD_NAV_LAND,
                // abort alt, land mode, -, yaw, lat, lon, alt: NaN = "current / unchanged".
                params: [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
                target_mode: Some(px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_LAND)),
            },
            (Autopilot::ArduPilot, Request::Offboard | Request::Guided) => {
                Self::ardupilot(ardupilot::GUIDED)
            }
            (Autopilot::ArduPilot, Request::Hold) => Self::ardupilot(ardupilot::LOITER),
            (Autopilot::ArduPilot, Request::Land) => Self::ardupilot(ardupilot::LAND),
            (Autopilot::ArduPilot, Request::ReturnToLaunch) => Self::ardupilot(ardupilot::RTL),
            (_, Request::Arm | Request::Disarm) => Self {
                set_mode: None,
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                params: [
                    if request == Request::Arm { 1.0 } else { 0.0 },
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
                target_mode: None,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_encoding_matches_px4_custom_mode_h() {
        assert_eq!(px4::custom_mode(6, 0), 0x0006_0000);
        assert_eq!(px4::custom_mode(4, 3), 0x0304_0000);
        assert_eq!(px4::split(0x0604_1234), (4, 6));
        assert_eq!(px4::name(px4::custom_mode(6, 0)), "OFFBOARD");
        assert_eq!(px4::name(px4::custom_mode(4, 3)), "AUTO.LOITER");
        assert_eq!(px4::name(px4::custom_mode(4, 6)), "AUTO.LAND");
        assert_eq!(px4::name(px4::custom_mode(4, 5)), "AUTO.RTL");
        assert_eq!(px4::name(px4::custom_mode(3, 0)), "POSCTL");
        assert_eq!(px4::name(px4::custom_mode(7, 0)), "STABILIZED");
        assert_eq!(px4::name(px4::custom_mode(42, 1)), "PX4(42.1)");
        assert!(is_setpoint_mode(Autopilot::Px4, 6 << 16));
        assert!(!is_setpoint_mode(Autopilot::Px4, px4::custom_mode(4, 3)));
        assert!(same_mode(Autopilot::Px4, 6 << 16, (6 << 16) | 7));
    }

    #[test]
    fn ardupilot_names() {
        assert_eq!(ardupilot::name(4), "GUIDED");
        assert_eq!(ardupilot::name(9), "LAND");
        assert_eq!(ardupilot::name(17), "BRAKE");
        assert_eq!(ardupilot::name(99), "MODE(99)");
        assert!(is_setpoint_mode(Autopilot::ArduPilot, 4));
        assert!(!is_setpoint_mode(Autopilot::ArduPilot, 6 << 16));
    }

    #[test]
    fn plans() {
        let p = CommandPlan::for_request(Autopilot::Px4, Request::Offboard);
        assert_eq!(p.set_mode, Some(6 << 16));
        assert_eq!(p.command as u16, 176);
        assert_eq!(&p.params[..3], &[1.0, 6.0, 0.0]);
        let p = CommandPlan::for_request(Autopilot::Px4, Request::Hold);
        assert_eq!(&p.params[..3], &[1.0, 4.0, 3.0]);
        let p = CommandPlan::for_request(Autopilot::Px4, Request::Land);
        assert_eq!((p.command as u16, p.set_mode), (21, None));
        let p = CommandPlan::for_request(Autopilot::ArduPilot, Request::Offboard);
        assert_eq!(
            (p.command as u16, p.set_mode, p.params[1]),
            (176, None, 4.0)
        );
        let p = CommandPlan::for_request(Autopilot::ArduPilot, Request::Land);
        assert_eq!(p.params[1], 9.0);
        let p = CommandPlan::for_request(Autopilot::ArduPilot, Request::Arm);
        assert_eq!((p.command as u16, p.params[0]), (400, 1.0));
        let p = CommandPlan::for_request(Autopilot::Px4, Request::Disarm);
        assert_eq!((p.command as u16, p.params[0]), (400, 0.0));
    }
}
