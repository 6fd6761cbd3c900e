//! `[sitl]`: the simulated vehicle as a process, and `[sitl.autopilot]`, a real autopilot's
//! SITL in its place.

use std::collections::BTreeMap;
use std::net::{SocketAddr, ToSocketAddrs};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sim::mavlink_vehicle::VehicleLinkConfig;

/// `[sitl]`: the simulated vehicle as a process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SitlConfig {
    /// Where the simulated PX4 listens and sends (PX4 SITL's onboard link: 14580 → 14540).
    pub mavlink: VehicleLinkConfig,
    /// Simulated seconds per wall-clock second (1: real time).
    pub speed: f64,
    /// Name prefix of the iceoryx2 services it publishes (`<prefix>/camera`).
    pub bus_prefix: String,
    /// A real autopilot's SITL instead of the built-in vehicle (`--autopilot`).
    pub autopilot: AutopilotSitlConfig,
}

impl Default for SitlConfig {
    fn default() -> Self {
        Self {
            mavlink: VehicleLinkConfig::default(),
            speed: 1.0,
            bus_prefix: "touchdown".into(),
            autopilot: Default::default(),
        }
    }
}

impl SitlConfig {
    /// What the range table cannot check (`sitl.speed` and the timeouts are in
    /// [`crate::ranges`]).
    pub fn validate(&self) -> Result<()> {
        bus::validate_namespace(&self.bus_prefix).context("sitl.bus_prefix")?;
        self.autopilot.validate()?;
        Ok(())
    }
}

/// `[sitl.autopilot]`: where a real autopilot's SITL is, for `touchdown sim --sitl --autopilot`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotSitlConfig {
    /// PX4's ground-station link (PX4 SITL sends to 14550 and listens on 18570); the pilot
    /// arms, takes off and hears STATUSTEXT there. The daemon uses the offboard link (14540).
    pub px4_gcs: String,
    /// Where PX4 SIH sends its ground truth (HIL_STATE_QUATERNION, from 19450).
    pub px4_truth: String,
    /// An ArduPilot SITL MAVLink port for the pilot and the ground truth (SIM_STATE): SERIAL1
    /// on TCP 5762 (SERIAL0, UDP 14550, is the daemon's).
    pub ardupilot: String,
    /// How long to wait for the autopilot's first heartbeat and ground truth, s.
    pub connect_timeout_s: f64,
    /// How long the autopilot may refuse to arm (PX4 is ready about 5 s after start,
    /// ArduPilot about 30-40 s, once its EKF uses GPS), s.
    pub ready_timeout_s: f64,
    /// Ground truth older than this stops the camera, s.
    pub pose_timeout_s: f64,
    /// Parameters set before arming (ArduPilot is rebooted when one changed: PLND_* and
    /// many others apply only then), e.g. `{ PLND_ENABLED = 1, PLND_TYPE = 1 }`.
    pub params: BTreeMap<String, f64>,
}

impl Default for AutopilotSitlConfig {
    fn default() -> Self {
        Self {
            px4_gcs: "udpin:0.0.0.0:14550".into(),
            px4_truth: "udpin:0.0.0.0:19410".into(),
            ardupilot: "tcp:127.0.0.1:5762".into(),
            connect_timeout_s: 10.0,
            ready_timeout_s: 120.0,
            pose_timeout_s: 0.5,
            params: BTreeMap::new(),
        }
    }
}

impl AutopilotSitlConfig {
    /// What the range table cannot check: the links' addresses and the parameters' names.
    pub fn validate(&self) -> Result<()> {
        for (key, url) in [
            ("px4_gcs", &self.px4_gcs),
            ("px4_truth", &self.px4_truth),
            ("ardupilot", &self.ardupilot),
        ] {
            ClientUrl::parse(url).with_context(|| format!("sitl.autopilot.{key}"))?;
        }
        for (name, v) in &self.params {
            if name.is_empty() || name.len() > 16 || !v.is_finite() {
                bail!(
                    "sitl.autopilot.params: `{name}` = {v}: a parameter name has 1 to 16 characters and a finite value"
                );
            }
        }
        Ok(())
    }
}

/// Where a pilot's link goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClientUrl {
    /// Bind this address and answer whoever sends (PX4 SITL's ground-station and
    /// ground-truth links send to fixed ports).
    UdpIn(SocketAddr),
    /// Connect to this TCP address (ArduPilot SITL's SERIAL1 and SERIAL2: 5762, 5763).
    Tcp(SocketAddr),
}

impl ClientUrl {
    pub fn parse(url: &str) -> Result<Self> {
        let (scheme, rest) = url
            .split_once(':')
            .with_context(|| format!("`{url}`: expected udpin:HOST:PORT or tcp:HOST:PORT"))?;
        let tcp = match scheme {
            "udpin" | "udp" => false,
            "tcp" | "tcpout" => true,
            other => bail!("`{url}`: unknown scheme `{other}` (udpin:HOST:PORT or tcp:HOST:PORT)"),
        };
        let addr = rest
            .to_socket_addrs()
            .with_context(|| format!("`{url}`: `{rest}` is not HOST:PORT"))?
            .next()
            .with_context(|| format!("`{url}`: `{rest}` resolves to no address"))?;
        Ok(if tcp {
            Self::Tcp(addr)
        } else {
            Self::UdpIn(addr)
        })
    }
}
