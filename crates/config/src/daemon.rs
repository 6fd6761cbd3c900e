//! `[daemon]`: how the daemon engages.

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// When the daemon's commands reach the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Engage {
    /// The pilot decides: the daemon streams setpoints while the vehicle is armed and in the
    /// air, and they take effect when the pilot switches the FCU to offboard (guided). The
    /// default: nothing happens without the pilot's switch.
    WhenOffboard,
    /// The daemon asks the FCU for offboard (guided) itself once the pad is locked.
    RequestOffboard,
}

/// `[daemon]`: how the daemon engages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    pub engage: Engage,
    /// Control steps per second while frames are late, Hz.
    pub tick_hz: f64,
    /// Name prefix of the iceoryx2 services (`<prefix>/camera`, ...).
    pub bus_prefix: String,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            engage: Engage::WhenOffboard,
            tick_hz: 20.0,
            bus_prefix: "touchdown".into(),
        }
    }
}

impl DaemonConfig {
    /// What the range table cannot check (`daemon.tick_hz` is in [`crate::ranges`]).
    pub fn validate(&self) -> Result<()> {
        bus::validate_namespace(&self.bus_prefix).context("daemon.bus_prefix")?;
        Ok(())
    }
}
