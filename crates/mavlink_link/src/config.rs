//! Link configuration: where the flight controller is, who we are, rates and timeouts.

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::LinkError;

/// The flight-controller firmware on the other end; it decides how modes are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Autopilot {
    /// PX4: custom_mode = (main_mode << 16) | (sub_mode << 24); setpoints need OFFBOARD.
    Px4,
    /// ArduPilot (Copter): custom_mode = the mode number; setpoints need GUIDED (4).
    /// Written `ardupilot` in config files (`ardu_pilot` is accepted too).
    #[serde(rename = "ardupilot", alias = "ardu_pilot")]
    ArduPilot,
}

/// MAV_AUTOPILOT_PX4.
pub const MAV_AUTOPILOT_PX4: u8 = 12;
/// MAV_AUTOPILOT_ARDUPILOTMEGA.
pub const MAV_AUTOPILOT_ARDUPILOT: u8 = 3;

impl Autopilot {
    /// The firmware a HEARTBEAT's `autopilot` field (MAV_AUTOPILOT) names, if we fly it.
    pub fn from_heartbeat(mav_autopilot: u8) -> Option<Autopilot> {
        match mav_autopilot {
            MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
            MAV_AUTOPILOT_ARDUPILOT => Some(Autopilot::ArduPilot),
            _ => None,
        }
    }

    /// Its MAV_AUTOPILOT value.
    pub fn mav_autopilot(self) -> u8 {
        match self {
            Autopilot::Px4 => MAV_AUTOPILOT_PX4,
            Autopilot::ArduPilot => MAV_AUTOPILOT_ARDUPILOT,
        }
    }

    /// The name users know it by.
    pub fn name(self) -> &'static str {
        match self {
            Autopilot::Px4 => "PX4",
            Autopilot::ArduPilot => "ArduPilot",
        }
    }

    /// The word that selects it in a config file.
    pub fn config_word(self) -> &'static str {
        match self {
            Autopilot::Px4 => "px4",
            Autopilot::ArduPilot => "ardupilot",
        }
    }
}

impl std::fmt::Display for Autopilot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Autopilot {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "px4" => Ok(Autopilot::Px4),
            "ardupilot" | "ardu_pilot" | "arducopter" => Ok(Autopilot::ArduPilot),
            other => Err(format!("unknown autopilot `{other}` (px4 or ardupilot)")),
        }
    }
}

/// `link.autopilot`: which firmware to expect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotSetting {
    /// Take it from the flight controller's HEARTBEAT (MAV_AUTOPILOT): PX4 or ArduPilot; any
    /// other firmware is refused. The default.
    Auto,
    /// Expect PX4; a heartbeat naming anything else is refused, never flown.
    Px4,
    /// Expect ArduPilot; a heartbeat naming anything else is refused, never flown.
    #[serde(rename = "ardupilot", alias = "ardu_pilot")]
    ArduPilot,
}

impl AutopilotSetting {
    /// The firmware this setting insists on (None: whatever the heartbeat says).
    pub fn expected(self) -> Option<Autopilot> {
        match self {
            AutopilotSetting::Auto => None,
            AutopilotSetting::Px4 => Some(Autopilot::Px4),
            AutopilotSetting::ArduPilot => Some(Autopilot::ArduPilot),
        }
    }

    /// What the flight controller's heartbeat, naming `mav_autopilot`, means under this
    /// setting: the firmware to fly, or why not to fly at all.
    pub fn resolve(self, mav_autopilot: u8) -> Result<Autopilot, String> {
        let seen = Autopilot::from_heartbeat(mav_autopilot);
        match (self.expected(), seen) {
            (None, Some(seen)) => Ok(seen),
            (Some(expected), Some(seen)) if expected == seen => Ok(seen),
            (Some(expected), Some(seen)) => Err(format!(
                "the flight controller is {seen} (HEARTBEAT autopilot {mav_autopilot}) but link.autopilot = \"{}\": refusing to fly it with {expected}'s modes; set link.autopilot = \"{}\" or \"auto\"",
                expected.config_word(),
                seen.config_word()
            )),
            (_, None) => Err(format!(
                "the flight controller's HEARTBEAT names MAV_AUTOPILOT {mav_autopilot}, which touchdown does not fly (PX4 = {MAV_AUTOPILOT_PX4}, ArduPilot = {MAV_AUTOPILOT_ARDUPILOT}): refusing to command it"
            )),
        }
    }
}

impl From<Autopilot> for AutopilotSetting {
    fn from(a: Autopilot) -> Self {
        match a {
            Autopilot::Px4 => AutopilotSetting::Px4,
            Autopilot::ArduPilot => AutopilotSetting::ArduPilot,
        }
    }
}

/// What the link sends to steer the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMode {
    /// SET_POSITION_TARGET_LOCAL_NED velocity setpoints, streamed (PX4 OFFBOARD, ArduPilot
    /// GUIDED).
    VelocitySetpoints,
    /// SET_POSITION_TARGET_LOCAL_NED position setpoints in MAV_FRAME_LOCAL_NED, streamed: the
    /// pad's position in the FCU's own local frame (its position estimate plus the pad's offset
    /// seen by the camera, renewed every frame), with the descent speed and the yaw rate as
    /// feed-forward. The FCU's position controller closes the loop, so the drift of its
    /// estimator cancels out. Velocity setpoints where no pad is in view (hold, search).
    PositionSetpoints,
    /// LANDING_TARGET messages for the autopilot's own precision landing (PX4 precland,
    /// ArduPilot PLND with PLND_TYPE = 1, companion); no setpoints are streamed.
    LandingTarget,
}

/// Configuration of a [`crate::Link`].
///
/// Every key has a default (PX4 SITL's onboard link), so a config file names only what it
/// changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// Where the flight controller is:
    /// - `udpin:HOST:PORT`: bind HOST:PORT and answer whoever sends us valid messages from the
    ///   target system (the default, `udpin:0.0.0.0:14540`, is where PX4 SITL's onboard
    ///   link sends);
    /// - `udpout:HOST:PORT`: send to HOST:PORT from an ephemeral port;
    /// - `serial:DEVICE:BAUD`, e.g. `serial:/dev/ttyAMA0:921600` (8N1, no flow control).
    pub url: String,
    /// Our MAVLink system id; a companion computer shares the vehicle's (normally 1).
    pub system_id: u8,
    /// Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The flight controller's system id. Messages from other systems are ignored (counted).
    pub target_system: u8,
    /// The flight controller's component id (1 = MAV_COMP_ID_AUTOPILOT1); 0 accepts every
    /// component of the target system, which lets a gimbal's or camera's heartbeat count as
    /// the FCU's.
    pub target_component: u8,
    /// The firmware on the flight controller: `auto` (the default) takes it from its
    /// HEARTBEAT; `px4` or `ardupilot` insist on it, and a heartbeat naming another firmware
    /// is refused (nothing is commanded; the daemon exits with the reason).
    pub autopilot: AutopilotSetting,
    /// Rate of our HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER), Hz.
    pub heartbeat_rate_hz: f64,
    /// The link is lost when nothing at all came from the flight controller for this long, s
    /// (it streams attitude at 50–100 Hz: silence is a dead link) ...
    pub link_timeout_s: f64,
    /// ... or no HEARTBEAT for this long, s (it comes at 1 Hz: one late or lost heartbeat on a
    /// busy link is not a lost link).
    pub heartbeat_timeout_s: f64,
    /// Telemetry older than this is stale (height and body velocity become `None`), s.
    pub telemetry_timeout_s: f64,
    /// How long to wait for a COMMAND_ACK before sending the command again, s.
    pub command_timeout_s: f64,
    /// How many times a command is sent again after a timeout (0 = sent once).
    pub command_retries: u32,
    /// Rate of the setpoint stream, Hz; PX4 needs more than 2 Hz, we require at least 20.
    pub setpoint_rate_hz: f64,
    /// MAVLink 2 signing key: a file holding the 32-byte secret as 64 hexadecimal characters
    /// (surrounding whitespace ignored) or as exactly 32 raw bytes. When set, outgoing
    /// messages are signed and incoming ones must carry a valid signature; everything else
    /// is rejected and counted. Keys made from a passphrase (MAVProxy, QGroundControl) are
    /// SHA-256(passphrase), written out in hex.
    pub signing_key_file: Option<PathBuf>,
    /// The link id written into our signatures (distinguishes our links to the same FCU).
    pub signing_link_id: u8,
    /// What the link sends to steer the vehicle.
    pub output: OutputMode,
    /// Whether [`crate::Request::Arm`] and [`crate::Request::Disarm`] may be sent. Normally the
    /// pilot arms, so this is off and such requests fail with `NotAllowed`.
    pub allow_arming: bool,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            url: "udpin:0.0.0.0:14540".to_string(),
            system_id: 1,
            component_id: 191,
            target_system: 1,
            target_component: 1,
            autopilot: AutopilotSetting::Auto,
            heartbeat_rate_hz: 1.0,
            link_timeout_s: 1.5,
            heartbeat_timeout_s: 3.5,
            telemetry_timeout_s: 0.5,
            command_timeout_s: 0.5,
            command_retries: 3,
            setpoint_rate_hz: 30.0,
            signing_key_file: None,
            signing_link_id: 0,
            output: OutputMode::VelocitySetpoints,
            allow_arming: false,
        }
    }
}

/// A parsed connection URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Bind this address; reply to the last peer that sent a valid message.
    UdpIn(SocketAddr),
    /// Send to this address from an ephemeral port.
    UdpOut(SocketAddr),
    /// A serial device at a baud rate.
    Serial { device: String, baud: u32 },
}

fn positive(key: &'static str, value: f64) -> Result<(), LinkError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(LinkError::InvalidConfig {
            key,
            reason: format!("must be a finite number > 0, got {value}"),
        })
    }
}

impl LinkConfig {
    /// Checks every key; the error names the first bad one. Resolves host names in the URL.
    pub fn validate(&self) -> Result<(), LinkError> {
        self.endpoint()?;
        for (key, id) in [
            ("system_id", self.system_id),
            ("component_id", self.component_id),
            ("target_system", self.target_system),
        ] {
            if id == 0 {
                return Err(LinkError::InvalidConfig {
                    key,
                    reason: "0 is the broadcast id; use 1..=255".to_string(),
                });
            }
        }
        positive("heartbeat_rate_hz", self.heartbeat_rate_hz)?;
        if self.heartbeat_rate_hz > 50.0 {
            return Err(LinkError::InvalidConfig {
                key: "heartbeat_rate_hz",
                reason: format!("at most 50 Hz, got {}", self.heartbeat_rate_hz),
            });
        }
        positive("link_timeout_s", self.link_timeout_s)?;
        positive("heartbeat_timeout_s", self.heartbeat_timeout_s)?;
        positive("telemetry_timeout_s", self.telemetry_timeout_s)?;
        positive("command_timeout_s", self.command_timeout_s)?;
        if self.command_timeout_s > 60.0 {
            return Err(LinkError::InvalidConfig {
                key: "command_timeout_s",
                reason: format!("at most 60 s, got {}", self.command_timeout_s),
            });
        }
        if self.command_retries > 20 {
            return Err(LinkError::InvalidConfig {
                key: "command_retries",
                reason: format!("at most 20, got {}", self.command_retries),
            });
        }
        if !(self.setpoint_rate_hz.is_finite()
            && self.setpoint_rate_hz >= 20.0
            && self.setpoint_rate_hz <= 200.0)
        {
            return Err(LinkError::InvalidConfig {
                key: "setpoint_rate_hz",
                reason: format!(
                    "must be within 20..=200 Hz (PX4 drops offboard below 2 Hz; we keep a margin), got {}",
                    self.setpoint_rate_hz
                ),
            });
        }
        Ok(())
    }

    /// Parses and resolves [`LinkConfig::url`].
    pub fn endpoint(&self) -> Result<Endpoint, LinkError> {
        parse_url(&self.url)
    }

    /// Loads the signing key named by `signing_key_file`, if any.
    pub fn signing_key(&self) -> Result<Option<[u8; 32]>, LinkError> {
        match &self.signing_key_file {
            None => Ok(None),
            Some(path) => load_signing_key(path).map(Some),
        }
    }
}

fn bad_url(url: &str, reason: impl Into<String>) -> LinkError {
    LinkError::BadUrl {
        url: url.to_string(),
        reason: reason.into(),
    }
}

fn resolve(url: &str, host_port: &str) -> Result<SocketAddr, LinkError> {
    if host_port.rsplit_once(':').is_none() {
        return Err(bad_url(url, "missing :PORT"));
    }
    let mut addrs = host_port
        .to_socket_addrs()
        .map_err(|e| bad_url(url, format!("cannot resolve `{host_port}`: {e}")))?;
    addrs
        .next()
        .ok_or_else(|| bad_url(url, format!("`{host_port}` resolves to no address")))
}

/// Parses a connection URL (see [`LinkConfig::url`]).
pub fn parse_url(url: &str) -> Result<Endpoint, LinkError> {
    let (scheme, rest) = url
        .split_once(':')
        .ok_or_else(|| bad_url(url, "no scheme"))?;
    match scheme {
        "udpin" => Ok(Endpoint::UdpIn(resolve(url, rest)?)),
        "udpout" => Ok(Endpoint::UdpOut(resolve(url, rest)?)),
        "serial" => {
            // rsplit: the device path may itself contain ':'.
            let (device, baud) = rest
                .rsplit_once(':')
                .ok_or_else(|| bad_url(url, "missing :BAUD"))?;
            if device.is_empty() {
                return Err(bad_url(url, "empty device"));
            }
            let baud: u32 = baud
                .parse()
                .map_err(|_| bad_url(url, format!("baud rate `{baud}` is not a number")))?;
            if baud == 0 {
                return Err(bad_url(url, "baud rate 0"));
            }
            Ok(Endpoint::Serial {
                device: device.to_string(),
                baud,
            })
        }
        other => Err(bad_url(url, format!("unknown scheme `{other}`"))),
    }
}

/// Reads a 32-byte signing key: 64 hex characters (whitespace around them ignored) or 32 raw
/// bytes.
pub fn load_signing_key(path: &Path) -> Result<[u8; 32], LinkError> {
    let err = |reason: String| LinkError::SigningKey {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read: {e}")))?;
    if let Ok(text) = std::str::from_utf8(&bytes) {
        let hex = text.trim();
        if hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            let mut key = [0u8; 32];
            for (i, k) in key.iter_mut().enumerate() {
                let pair = &hex[2 * i..2 * i + 2];
                *k = u8::from_str_radix(pair, 16)
                    .map_err(|_| err(format!("bad hex pair `{pair}`")))?;
            }
            return Ok(key);
        }
    }
    if bytes.len() == 32 {
        let mut key = [0u8; 32];
        key.copy_from_slice(&bytes);
        return Ok(key);
    }
    Err(err(format!(
        "expected 64 hex characters or 32 raw bytes, found {} bytes",
        bytes.len()
    )))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_points_at_px4_sitl() {
        let c = LinkConfig::default();
        c.validate().unwrap();
        assert_eq!(
            c.endpoint().unwrap(),
            Endpoint::UdpIn("0.0.0.0:14540".parse().unwrap())
        );
    }

    #[test]
    fn urls_parse() {
        assert_eq!(
            parse_url("udpout:127.0.0.1:14580").unwrap(),
            Endpoint::UdpOut("127.0.0.1:14580".parse().unwrap())
        );
        assert_eq!(
            parse_url("serial:/dev/ttyAMA0:921600").unwrap(),
            Endpoint::Serial {
                device: "/dev/ttyAMA0".into(),
                baud: 921600
            }
        );
        for bad in [
            "tcp:1.2.3.4:5",
            "udpin:nope",
            "serial:/dev/x",
            "serial:/dev/x:fast",
            "udpout:127.0.0.1:99999",
            "nothing",
        ] {
            let e = parse_url(bad).unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
    }

    #[test]
    fn validate_names_the_bad_key() {
        let cases: Vec<(&str, LinkConfig)> = vec![
            (
                "setpoint_rate_hz",
                LinkConfig {
                    setpoint_rate_hz: 10.0,
                    ..Default::default()
                },
            ),
            (
                "setpoint_rate_hz",
                LinkConfig {
                    setpoint_rate_hz: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "system_id",
                LinkConfig {
                    system_id: 0,
                    ..Default::default()
                },
            ),
            (
                "link_timeout_s",
                LinkConfig {
                    link_timeout_s: -1.0,
                    ..Default::default()
                },
            ),
            (
                "command_retries",
                LinkConfig {
                    command_retries: 100,
                    ..Default::default()
                },
            ),
            (
                "url",
                LinkConfig {
                    url: "udp://x".into(),
                    ..Default::default()
                },
            ),
        ];
        for (key, c) in cases {
            let e = c.validate().unwrap_err();
            assert!(e.to_string().contains(key), "{key}: {e}");
        }
    }

    #[test]
    fn config_from_toml_rejects_unknown_keys() {
        let c: LinkConfig = toml::from_str(
            "url = \"udpout:127.0.0.1:14580\"\nautopilot = \"ardupilot\"\noutput = \"landing_target\"",
        )
        .unwrap();
        assert_eq!(c.autopilot, AutopilotSetting::ArduPilot);
        assert_eq!(c.output, OutputMode::LandingTarget);
        assert_eq!(c.setpoint_rate_hz, 30.0);
        assert!(toml::from_str::<LinkConfig>("urll = \"x\"").is_err());
    }

    #[test]
    fn signing_key_hex_and_raw() {
        let dir = tempfile::tempdir().unwrap();
        let hex = dir.path().join("hex.key");
        let key: Vec<u8> = (0u8..32).collect();
        let text: String = key.iter().map(|b| format!("{b:02x}")).collect();
        std::fs::write(&hex, format!("  {text}\n")).unwrap();
        assert_eq!(load_signing_key(&hex).unwrap().to_vec(), key);
        let raw = dir.path().join("raw.key");
        std::fs::write(&raw, &key).unwrap();
        assert_eq!(load_signing_key(&raw).unwrap().to_vec(), key);
        let short = dir.path().join("short.key");
        std::fs::write(&short, "abcd").unwrap();
        let e = load_signing_key(&short).unwrap_err().to_string();
        assert!(
            e.contains("signing_key_file") && e.contains("short.key"),
            "{e}"
        );
        let missing = dir.path().join("missing.key");
        assert!(load_signing_key(&missing).is_err());
    }
}
