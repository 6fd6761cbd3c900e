//! PX4's flight modes as HEARTBEAT and DO_SET_MODE carry them.

use serde::{Deserialize, Serialize};

use crate::FlightMode;

// MAV_MODE_FLAG bits.
pub(super) const MODE_FLAG_CUSTOM_MODE_ENABLED: u8 = 1;
pub(super) const MODE_FLAG_AUTO_ENABLED: u8 = 4;
pub(super) const MODE_FLAG_GUIDED_ENABLED: u8 = 8;
pub(super) const MODE_FLAG_STABILIZE_ENABLED: u8 = 16;
pub(super) const MODE_FLAG_MANUAL_INPUT_ENABLED: u8 = 64;
pub(super) const MODE_FLAG_SAFETY_ARMED: u8 = 128;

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
    /// AUTO.TAKEOFF.
    pub const AUTO_TAKEOFF: Self = Self::new(main_mode::AUTO, auto_sub_mode::TAKEOFF);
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
            FlightMode::Takeoff => Some(Self::AUTO_TAKEOFF),
            FlightMode::ReturnToLaunch => Some(Self::AUTO_RTL),
            FlightMode::Position => Some(Self::POSCTL),
            FlightMode::Disarmed => None,
        }
    }

    /// The simulator's mode for this PX4 mode, if the simulator flies it.
    pub const fn flight_mode(self) -> Option<FlightMode> {
        match (self.main_mode, self.sub_mode) {
            (main_mode::OFFBOARD, _) => Some(FlightMode::Offboard),
            (main_mode::AUTO, auto_sub_mode::LOITER) => Some(FlightMode::Hold),
            (main_mode::AUTO, auto_sub_mode::LAND) => Some(FlightMode::Land),
            (main_mode::AUTO, auto_sub_mode::TAKEOFF) => Some(FlightMode::Takeoff),
            (main_mode::AUTO, auto_sub_mode::RTL) => Some(FlightMode::ReturnToLaunch),
            (main_mode::POSCTL, _) => Some(FlightMode::Position),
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
    pub(super) fn describe(self) -> String {
        match self.name() {
            Some(name) => name.to_string(),
            None => format!("main mode {} sub mode {}", self.main_mode, self.sub_mode),
        }
    }

    /// The MAV_MODE_FLAG bits PX4's heartbeat adds for this mode (from the control mode it
    /// implies): AUTO modes are AUTO | GUIDED | STABILIZE, OFFBOARD is STABILIZE (attitude
    /// control on, neither manual nor auto).
    pub(super) fn base_mode_flags(self) -> u8 {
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, deprecated)]
mod tests {
    use super::*;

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
        assert_eq!(
            Px4CustomMode::POSCTL.flight_mode(),
            Some(FlightMode::Position)
        );
        assert_eq!(Px4CustomMode::new(main_mode::ALTCTL, 0).flight_mode(), None);
    }
}
