//! The receive path as a pure state machine: bytes and instants in; telemetry, counters,
//! acknowledgements and events out. No sockets, no clock reads, so it can be driven by tests
//! and fuzzers.
//!
//! Framing follows the MAVLink serialisation spec: a frame starts at 0xFD (MAVLink 2) or 0xFE
//! (MAVLink 1); its checksum (CRC-16/MCRF4XX over everything after the start byte plus the
//! message's CRC_EXTRA) decides whether it is a frame at all. After anything that is not a
//! valid frame the scan resumes one byte later, so garbage, truncated and corrupt frames
//! never hide a good frame behind them.

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavlinkVersion, Message, SigningConfig, SigningData};
use msgs::LandedState;
use serde::{Deserialize, Serialize};

use crate::codec::{PayloadReader, Split, is_start_byte, split_frame};
use crate::config::{Autopilot, AutopilotSetting, LinkConfig};
use crate::events::LinkEvent;
use crate::modes;
use crate::telemetry::{
    Attitude, DistanceSensor, ExtendedSysState, Freshness, Heartbeat, LocalPosition,
    SENSOR_ORIENTATION_DOWNWARD, SysStatus, TelemetryCache, Timestamped,
};
use msgs::Telemetry;

const IFLAG_SIGNED: u8 = 0x01;
/// Events kept for the daemon before the oldest are dropped (it drains them every frame).
const MAX_EVENTS: usize = 4096;
/// Long STATUSTEXTs being put together from their chunks, at most.
const MAX_CHUNKED_TEXTS: usize = 16;
/// Acknowledgements kept for the command machinery.
const MAX_ACKS: usize = 64;
/// Addresses whose impostor frames are counted one by one (more share one counter).
const MAX_FOREIGN_SOURCES: usize = 32;

const MSG_HEARTBEAT: u32 = 0;
const MSG_SET_MODE: u32 = 11;
const MSG_MANUAL_CONTROL: u32 = 69;
const MSG_RC_CHANNELS_OVERRIDE: u32 = 70;
const MSG_COMMAND_INT: u32 = 75;
const MSG_COMMAND_LONG: u32 = 76;
const MSG_SET_ATTITUDE_TARGET: u32 = 82;
const MSG_SET_POSITION_TARGET_LOCAL_NED: u32 = 84;
const MSG_SET_POSITION_TARGET_GLOBAL_INT: u32 = 86;
const MSG_SYS_STATUS: u32 = 1;
const MSG_ATTITUDE: u32 = 30;
const MSG_LOCAL_POSITION_NED: u32 = 32;
const MSG_COMMAND_ACK: u32 = 77;
const MSG_DISTANCE_SENSOR: u32 = 132;
const MSG_EXTENDED_SYS_STATE: u32 = 245;
const MSG_STATUSTEXT: u32 = 253;

/// Counters of the receive path.
///
/// Every received byte is either part of a checksum-valid frame (`frame_bytes`) or skipped
/// (`skipped_bytes`); bytes of a serial stream may also still wait in the buffer
/// (`pending_bytes`). Every checksum-valid frame ends in exactly one of `bad_flags`,
/// `bad_signature`, `unsigned_rejected`, `other_system`, `impostor`, `other_component` or
/// `messages_accepted`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReceiveStats {
    /// UDP datagrams (or serial reads) handled.
    pub datagrams: u64,
    /// Bytes handled.
    pub bytes: u64,
    /// Bytes inside checksum-valid frames.
    pub frame_bytes: u64,
    /// Bytes that were not part of a valid frame (garbage, corrupt or truncated frames).
    pub skipped_bytes: u64,
    /// Bytes of a serial stream waiting for the rest of their frame.
    pub pending_bytes: u64,
    /// Checksum-valid frames.
    pub frames_valid: u64,
    /// Frame starts whose checksum did not match.
    pub bad_crc: u64,
    /// Frame starts cut off by the end of a datagram.
    pub truncated: u64,
    /// Frame starts with a message id outside the common dialect (cannot be checked; counts
    /// random bytes that look like a frame start too, and ArduPilot's own dialect messages).
    pub unknown_message_id: u64,
    /// Valid frames with incompatibility flags we do not support (the spec says drop).
    pub bad_flags: u64,
    /// Signed frames whose signature (or timestamp) did not verify with our key.
    pub bad_signature: u64,
    /// Unsigned frames (MAVLink 1 or 2) while a signing key is set.
    pub unsigned_rejected: u64,
    /// Signed frames accepted without a check because no key is set.
    pub signed_unverified: u64,
    /// Valid frames from another system id.
    pub other_system: u64,
    /// Frames claiming the flight controller's system id from another address than the one
    /// it was found at (a spoofer, or a second link echoing it): counted, never acted on.
    #[serde(default)]
    pub impostor: u64,
    /// Valid frames from the target system but another component.
    pub other_component: u64,
    /// Frames from the flight controller that passed every check.
    pub messages_accepted: u64,
    /// Accepted messages we use whose payload could not be decoded (e.g. an enum value
    /// unknown to our dialect).
    pub decode_errors: u64,
    /// Accepted HEARTBEATs.
    pub heartbeats: u64,
    /// Accepted COMMAND_ACKs.
    pub command_acks: u64,
    /// Messages from the flight controller lost on the way, from gaps in its sequence
    /// numbers.
    pub sequence_gaps: u64,
    /// Events dropped because nobody drained them.
    pub events_dropped: u64,
    /// Setpoints, commands and mode requests for our vehicle from another system id seen on
    /// this link: another commander is talking to the vehicle.
    #[serde(default)]
    pub other_commander_messages: u64,
    /// HEARTBEATs naming a mode that the next HEARTBEAT contradicted: not acted on.
    #[serde(default)]
    pub unconfirmed_mode_claims: u64,
}

impl ReceiveStats {
    /// Frame starts that were not frames: bad checksum, truncated, unknown id.
    pub fn parse_errors(&self) -> u64 {
        self.bad_crc + self.truncated + self.unknown_message_id
    }
}

/// A COMMAND_ACK from the flight controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    /// MAV_CMD acknowledged.
    pub command: u16,
    /// MAV_RESULT.
    pub result: u8,
    pub received: Instant,
}

/// What one call to [`Receiver::handle_datagram`] or [`Receiver::handle_stream`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Handled {
    /// Valid (and, with signing, authentic) frames from the target system, any component:
    /// the sender is a peer worth answering.
    pub from_target_system: u32,
    /// Messages accepted from the flight controller.
    pub accepted: u32,
}

enum Scan {
    /// Not enough bytes for the frame its header announces.
    Incomplete,
    /// Not a frame: skip the start byte and look further.
    NotAFrame,
    /// A checksum-valid frame of this many bytes (accepted or not).
    Frame(usize),
}

/// The receive side of a link and the link state it drives: telemetry cache, counters,
/// link loss and takeover detection.
pub struct Receiver {
    /// What the configuration expects.
    configured: AutopilotSetting,
    /// The firmware flown: known from the flight controller's first heartbeat.
    autopilot: Option<Autopilot>,
    /// Why nothing may be commanded on this link (the heartbeat named another firmware).
    refused: Option<String>,
    target_system: u8,
    target_component: u8,
    limits: Freshness,
    verify: Option<SigningData>,
    cache: TelemetryCache,
    stats: ReceiveStats,
    events: VecDeque<LinkEvent>,
    acks: VecDeque<Ack>,
    stream: Vec<u8>,
    /// STATUSTEXT chunks waiting for the rest of their text, by id.
    chunks: std::collections::HashMap<u16, String>,
    connected: bool,
    lost: bool,
    last_sequence: Option<u8>,
    /// We stream setpoints.
    streaming: bool,
    /// We asked for the setpoint mode (and have not asked for another mode since).
    engaged: bool,
    /// The mode we last asked for; reaching it is not a takeover.
    expected_mode: Option<u32>,
    /// Link loss or takeover stopped the stream; the owner must stop sending setpoints.
    yielded: bool,
    /// Where the flight controller was found (UDP): frames claiming its ids from elsewhere are
    /// impostors.
    autopilot_addr: Option<SocketAddr>,
    /// Impostor frames by the address they came from.
    impostors: HashMap<SocketAddr, u64>,
    /// Other commanders seen, by (system, component), with their message count.
    commanders: HashMap<(u8, u8), u64>,
    /// A heartbeat that would end the landing (the setpoint mode left for a mode we did not
    /// ask for, or a disarm), waiting for the next heartbeat to confirm it.
    pending_claim: Option<String>,
    /// A takeover was confirmed: queued requests are cancelled.
    cancel_requests: bool,
}

impl std::fmt::Debug for Receiver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Receiver")
            .field("configured", &self.configured)
            .field("autopilot", &self.autopilot)
            .field("refused", &self.refused)
            .field("target_system", &self.target_system)
            .field("target_component", &self.target_component)
            .field("signing", &self.verify.is_some())
            .field("connected", &self.connected)
            .field("lost", &self.lost)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// Seconds as a Duration; an unvalidated config must not panic here (negative or NaN → 0,
/// too large → the largest Duration).
pub(crate) fn duration_s(seconds: f64) -> Duration {
    if seconds.is_nan() || seconds <= 0.0 {
        Duration::ZERO
    } else {
        Duration::try_from_secs_f64(seconds).unwrap_or(Duration::MAX)
    }
}

/// 1, 10, 100, …: when a repeated warning is worth repeating.
fn is_power_of_ten(mut n: u64) -> bool {
    while n >= 10 && n.is_multiple_of(10) {
        n /= 10;
    }
    n == 1
}

fn landed_state(value: u8) -> LandedState {
    match value {
        1 => LandedState::OnGround,
        2 => LandedState::InAir,
        3 => LandedState::Takeoff,
        4 => LandedState::Landing,
        _ => LandedState::Unknown,
    }
}

impl Receiver {
    /// A receiver for `config`'s target, verifying signatures with `signing_key` when given
    /// (then unsigned frames are rejected).
    pub fn new(config: &LinkConfig, signing_key: Option<[u8; 32]>) -> Self {
        Self {
            configured: config.autopilot,
            autopilot: None,
            refused: None,
            target_system: config.target_system,
            target_component: config.target_component,
            limits: Freshness {
                link_timeout: duration_s(config.link_timeout_s),
                heartbeat_timeout: duration_s(config.heartbeat_timeout_s),
                telemetry_timeout: duration_s(config.telemetry_timeout_s),
            },
            verify: signing_key.map(|key| {
                SigningData::from_config(SigningConfig::new(
                    key,
                    config.signing_link_id,
                    false,
                    false,
                ))
            }),
            cache: TelemetryCache::default(),
            stats: ReceiveStats::default(),
            events: VecDeque::new(),
            acks: VecDeque::new(),
            stream: Vec::new(),
            chunks: std::collections::HashMap::new(),
            connected: false,
            lost: false,
            last_sequence: None,
            streaming: false,
            engaged: false,
            expected_mode: None,
            yielded: false,
            autopilot_addr: None,
            impostors: HashMap::new(),
            commanders: HashMap::new(),
            pending_claim: None,
            cancel_requests: false,
        }
    }

    /// Handles one UDP datagram: frames never span datagrams, so a frame cut off at its end
    /// is counted as truncated.
    pub fn handle_datagram(&mut self, bytes: &[u8], now: Instant) -> Handled {
        self.stats.datagrams += 1;
        self.stats.bytes += bytes.len() as u64;
        let mut handled = Handled::default();
        self.scan(bytes, true, None, now, &mut handled);
        handled
    }

    /// Handles one UDP datagram from `from`. The first address the flight controller is heard
    /// from is its address from then on: frames claiming its system id from anywhere else are
    /// counted as impostors ([`ReceiveStats::impostor`]) and never acted on. Only after the
    /// link was declared lost may a heartbeat from a new address take its place (the
    /// autopilot restarted on another port).
    pub fn handle_datagram_from(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        now: Instant,
    ) -> Handled {
        self.stats.datagrams += 1;
        self.stats.bytes += bytes.len() as u64;
        let mut handled = Handled::default();
        self.scan(bytes, true, Some(from), now, &mut handled);
        handled
    }

    /// Where the flight controller was found (UDP links), if it was.
    pub fn autopilot_addr(&self) -> Option<SocketAddr> {
        self.autopilot_addr
    }

    /// Handles bytes read from a stream (serial): a frame may continue in the next call.
    pub fn handle_stream(&mut self, bytes: &[u8], now: Instant) -> Handled {
        self.stats.datagrams += 1;
        self.stats.bytes += bytes.len() as u64;
        let mut handled = Handled::default();
        let mut buffer = std::mem::take(&mut self.stream);
        buffer.extend_from_slice(bytes);
        let consumed = self.scan(&buffer, false, None, now, &mut handled);
        buffer.drain(..consumed);
        self.stats.pending_bytes = buffer.len() as u64;
        self.stream = buffer;
        handled
    }

    /// Scans `buf`; returns how many bytes were used up (all of them when `complete`).
    fn scan(
        &mut self,
        buf: &[u8],
        complete: bool,
        from: Option<SocketAddr>,
        now: Instant,
        handled: &mut Handled,
    ) -> usize {
        let mut i = 0;
        while i < buf.len() {
            let rest = &buf[i..];
            if !is_start_byte(rest[0]) {
                let run = rest
                    .iter()
                    .position(|&b| is_start_byte(b))
                    .unwrap_or(rest.len());
                self.stats.skipped_bytes += run as u64;
                i += run;
                continue;
            }
            match self.frame_at(rest, from, now, handled) {
                Scan::Frame(len) => {
                    self.stats.frame_bytes += len as u64;
                    i += len;
                }
                Scan::NotAFrame => {
                    self.stats.skipped_bytes += 1;
                    i += 1;
                }
                Scan::Incomplete if complete => {
                    self.stats.truncated += 1;
                    self.stats.skipped_bytes += 1;
                    i += 1;
                }
                Scan::Incomplete => break,
            }
        }
        i
    }

    /// Looks at the frame candidate at the start of `buf` (which begins with a start byte).
    fn frame_at(
        &mut self,
        buf: &[u8],
        from: Option<SocketAddr>,
        now: Instant,
        handled: &mut Handled,
    ) -> Scan {
        let f = match split_frame(buf) {
            Split::Incomplete => return Scan::Incomplete,
            Split::UnknownMessage => {
                self.stats.unknown_message_id += 1;
                return Scan::NotAFrame;
            }
            Split::BadCrc => {
                self.stats.bad_crc += 1;
                return Scan::NotAFrame;
            }
            Split::Frame(f) => f,
        };
        let total = f.bytes.len();
        self.stats.frames_valid += 1;
        if f.incompat_flags & !IFLAG_SIGNED != 0 {
            self.stats.bad_flags += 1;
            return Scan::Frame(total);
        }
        match &self.verify {
            Some(verify) if f.signed => {
                let mut raw = [0u8; mavlink::consts::MAX_FRAME_SIZE];
                raw[..total].copy_from_slice(f.bytes);
                if !verify.verify_signature(&MAVLinkV2MessageRaw::from_bytes_unparsed(raw)) {
                    self.stats.bad_signature += 1;
                    return Scan::Frame(total);
                }
            }
            Some(_) => {
                self.stats.unsigned_rejected += 1;
                return Scan::Frame(total);
            }
            None if f.signed => self.stats.signed_unverified += 1,
            None => {}
        }
        if f.system_id != self.target_system {
            self.stats.other_system += 1;
            self.watch_other_commander(&f);
            return Scan::Frame(total);
        }
        if let Some(from) = from
            && !self.trusted_source(from, &f)
        {
            self.stats.impostor += 1;
            self.impostor(from, f.message_id);
            return Scan::Frame(total);
        }
        handled.from_target_system += 1;
        if self.target_component != 0 && f.component_id != self.target_component {
            self.stats.other_component += 1;
            return Scan::Frame(total);
        }
        self.stats.messages_accepted += 1;
        handled.accepted += 1;
        self.cache.last_message = Some(now);
        if let Some(last) = self.last_sequence {
            let gap = f.sequence.wrapping_sub(last).wrapping_sub(1);
            // A huge gap is a reboot or reordering, not loss.
            if gap < 128 {
                self.stats.sequence_gaps += u64::from(gap);
            }
        }
        self.last_sequence = Some(f.sequence);
        self.dispatch(f.version, f.message_id, f.payload, now);
        Scan::Frame(total)
    }

    /// Whether a frame with the flight controller's system id from `from` may be believed;
    /// binds the flight controller's address on its first frame.
    fn trusted_source(&mut self, from: SocketAddr, f: &crate::codec::RawFrame<'_>) -> bool {
        let own_component = self.target_component == 0 || f.component_id == self.target_component;
        match self.autopilot_addr {
            Some(bound) if bound == from => true,
            // Before anything was heard, the first frame from its own component decides.
            None if own_component => {
                self.autopilot_addr = Some(from);
                tracing::info!(%from, "flight controller found at this address; frames claiming its ids from elsewhere will be ignored");
                true
            }
            None => true,
            Some(bound) => {
                // A restarted autopilot may come back on another port: once the link is lost
                // (the stream stopped, the landing handed over), its heartbeat may rebind.
                if (self.lost || !self.connected) && own_component && f.message_id == MSG_HEARTBEAT
                {
                    self.autopilot_addr = Some(from);
                    tracing::warn!(%from, was = %bound, "flight controller heard from a new address after the link was lost: following it");
                    self.push_event(LinkEvent::AutopilotMoved {
                        from: bound.to_string(),
                        to: from.to_string(),
                    });
                    true
                } else {
                    false
                }
            }
        }
    }

    fn impostor(&mut self, from: SocketAddr, message_id: u32) {
        let count =
            if self.impostors.len() < MAX_FOREIGN_SOURCES || self.impostors.contains_key(&from) {
                let c = self.impostors.entry(from).or_insert(0);
                *c += 1;
                *c
            } else {
                self.stats.impostor
            };
        // The first frame from an address, then every power of ten: logged, not flooded.
        if is_power_of_ten(count) {
            let autopilot = self
                .autopilot_addr
                .map_or_else(|| "?".to_string(), |a| a.to_string());
            tracing::warn!(%from, %autopilot, message_id, count, "ignored a frame claiming the flight controller's ids from another address");
            self.push_event(LinkEvent::Impostor {
                from: from.to_string(),
                message_id,
                count,
            });
        }
    }

    /// Commands and setpoints for our vehicle from another system: a second commander (a
    /// second daemon, a ground station flying it) would fight ours.
    fn watch_other_commander(&mut self, f: &crate::codec::RawFrame<'_>) {
        // Where each message carries its target system (first byte after the fields that
        // sort before it, per the MAVLink wire order).
        let target_offset = match f.message_id {
            MSG_SET_MODE => Some(4),
            MSG_MANUAL_CONTROL => Some(10),
            MSG_RC_CHANNELS_OVERRIDE => Some(16),
            MSG_COMMAND_INT => Some(30),
            MSG_COMMAND_LONG => Some(30),
            MSG_SET_ATTITUDE_TARGET => Some(36),
            MSG_SET_POSITION_TARGET_LOCAL_NED => Some(50),
            MSG_SET_POSITION_TARGET_GLOBAL_INT => Some(50),
            _ => None,
        };
        let Some(offset) = target_offset else {
            return;
        };
        // MAVLink 2 trims trailing zero bytes: a missing target byte is 0 (broadcast).
        let target = f.payload.get(offset).copied().unwrap_or(0);
        if target != self.target_system && target != 0 {
            return;
        }
        self.stats.other_commander_messages += 1;
        let key = (f.system_id, f.component_id);
        if !self.commanders.contains_key(&key) && self.commanders.len() >= MAX_FOREIGN_SOURCES {
            return;
        }
        let count = self.commanders.entry(key).or_insert(0);
        *count += 1;
        if *count == 1 {
            tracing::warn!(
                system = f.system_id,
                component = f.component_id,
                message_id = f.message_id,
                "another commander is sending commands or setpoints to the vehicle on this link"
            );
            self.push_event(LinkEvent::OtherCommander {
                system: f.system_id,
                component: f.component_id,
                message_id: f.message_id,
            });
        }
    }

    fn dispatch(&mut self, version: MavlinkVersion, message_id: u32, payload: &[u8], now: Instant) {
        let mut r = PayloadReader::new(payload);
        // The messages that drive the link's state are read by hand: an enum value newer
        // than our dialect must not make a heartbeat or an ack disappear.
        match message_id {
            MSG_HEARTBEAT => {
                let hb = Heartbeat {
                    custom_mode: r.u32(),
                    vehicle_type: r.u8(),
                    autopilot: r.u8(),
                    base_mode: r.u8(),
                    system_status: r.u8(),
                    mavlink_version: r.u8(),
                };
                self.on_heartbeat(hb, now);
                return;
            }
            MSG_COMMAND_ACK => {
                self.stats.command_acks += 1;
                let ack = Ack {
                    command: r.u16(),
                    result: r.u8(),
                    received: now,
                };
                if self.acks.len() >= MAX_ACKS {
                    self.acks.pop_front();
                }
                self.acks.push_back(ack);
                return;
            }
            MSG_EXTENDED_SYS_STATE => {
                let vtol_state = r.u8();
                let landed = landed_state(r.u8());
                self.cache.extended_sys_state = Some(Timestamped {
                    received: now,
                    value: ExtendedSysState {
                        vtol_state,
                        landed_state: landed,
                    },
                });
                return;
            }
            MSG_DISTANCE_SENSOR => {
                let d = DistanceSensor {
                    time_boot_ms: r.u32(),
                    min_distance_m: f64::from(r.u16()) / 100.0,
                    max_distance_m: f64::from(r.u16()) / 100.0,
                    current_distance_m: f64::from(r.u16()) / 100.0,
                    sensor_type: r.u8(),
                    id: r.u8(),
                    orientation: r.u8(),
                };
                if d.orientation == SENSOR_ORIENTATION_DOWNWARD {
                    self.cache.distance_sensor = Some(Timestamped {
                        received: now,
                        value: d,
                    });
                }
                return;
            }
            MSG_STATUSTEXT => {
                let severity = r.u8();
                let raw = r.text(50);
                // MAVLink 2 extensions: a long text comes in chunks sharing a non-zero id;
                // a chunk shorter than 50 bytes is the last.
                let id = r.u16();
                let text = if id == 0 {
                    raw
                } else {
                    let last_chunk = raw.len() < 50;
                    let mut joined = self.chunks.remove(&id).unwrap_or_default();
                    joined.push_str(&raw);
                    if !last_chunk {
                        if self.chunks.len() < MAX_CHUNKED_TEXTS {
                            self.chunks.insert(id, joined);
                        }
                        return;
                    }
                    joined
                };
                // PX4 ends its texts with a tab (its events' separator).
                self.push_event(LinkEvent::StatusText {
                    severity,
                    text: text.trim_end().to_string(),
                });
                return;
            }
            MSG_ATTITUDE | MSG_LOCAL_POSITION_NED | MSG_SYS_STATUS => {}
            _ => return,
        }
        let message = match MavMessage::parse(version, message_id, payload) {
            Ok(m) => m,
            Err(e) => {
                self.stats.decode_errors += 1;
                tracing::debug!(message_id, error = %e, "undecodable message from the FCU");
                return;
            }
        };
        match message {
            MavMessage::ATTITUDE(a) => {
                self.cache.attitude = Some(Timestamped {
                    received: now,
                    value: Attitude {
                        time_boot_ms: a.time_boot_ms,
                        roll_rad: f64::from(a.roll),
                        pitch_rad: f64::from(a.pitch),
                        yaw_rad: f64::from(a.yaw),
                        rollspeed_radps: f64::from(a.rollspeed),
                        pitchspeed_radps: f64::from(a.pitchspeed),
                        yawspeed_radps: f64::from(a.yawspeed),
                    },
                });
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.cache.local_position = Some(Timestamped {
                    received: now,
                    value: LocalPosition {
                        time_boot_ms: p.time_boot_ms,
                        x_m: f64::from(p.x),
                        y_m: f64::from(p.y),
                        z_m: f64::from(p.z),
                        vx_mps: f64::from(p.vx),
                        vy_mps: f64::from(p.vy),
                        vz_mps: f64::from(p.vz),
                    },
                });
            }
            MavMessage::SYS_STATUS(s) => {
                self.cache.sys_status = Some(Timestamped {
                    received: now,
                    value: SysStatus {
                        sensors_present: s.onboard_control_sensors_present.bits(),
                        sensors_enabled: s.onboard_control_sensors_enabled.bits(),
                        sensors_health: s.onboard_control_sensors_health.bits(),
                        load_pct: f64::from(s.load) / 10.0,
                        battery_voltage_v: (s.voltage_battery != u16::MAX)
                            .then(|| f64::from(s.voltage_battery) / 1000.0),
                        battery_current_a: (s.current_battery >= 0)
                            .then(|| f64::from(s.current_battery) / 100.0),
                        battery_remaining_pct: u8::try_from(s.battery_remaining).ok(),
                        drop_rate_comm_pct: f64::from(s.drop_rate_comm) / 100.0,
                    },
                });
            }
            _ => {}
        }
    }

    /// Queues an event for [`Receiver::drain_events`] (the link adds command results).
    pub fn push_event(&mut self, event: LinkEvent) {
        if self.events.len() >= MAX_EVENTS {
            self.events.pop_front();
            self.stats.events_dropped += 1;
        }
        self.events.push_back(event);
    }

    fn stop_stream(&mut self) {
        if self.streaming || self.engaged {
            self.yielded = true;
        }
        self.streaming = false;
        self.engaged = false;
    }

    fn on_heartbeat(&mut self, hb: Heartbeat, now: Instant) {
        self.stats.heartbeats += 1;
        let previous = self.cache.heartbeat.map(|t| t.value);
        if !self.connected {
            self.connected = true;
            self.push_event(LinkEvent::Connected {
                autopilot: hb.autopilot,
                vehicle_type: hb.vehicle_type,
            });
            // The firmware decides how modes are encoded and asked for: it must be known, and
            // what the configuration expects, before anything is commanded.
            match self.configured.resolve(hb.autopilot) {
                Ok(autopilot) => {
                    self.autopilot = Some(autopilot);
                    tracing::info!(%autopilot, "flight controller identified by its heartbeat");
                }
                Err(reason) => {
                    self.autopilot = Autopilot::from_heartbeat(hb.autopilot);
                    tracing::error!("{reason}");
                    self.refused = Some(reason.clone());
                    self.stop_stream();
                    self.push_event(LinkEvent::AutopilotRefused { reason });
                }
            }
        }
        if self.lost {
            self.lost = false;
            self.push_event(LinkEvent::Regained);
        }
        // A heartbeat that would end our landing (the setpoint mode left for a mode we did not
        // ask for, or a disarm) must be confirmed by the next one before it is believed: one
        // forged or corrupted heartbeat must not hand the landing over. Until then the link
        // counts as alive and the last believed mode stands; the autopilot ignores our
        // setpoints outside its setpoint mode anyway, and no command is sent meanwhile.
        let ends_landing = |p: &Heartbeat, a: Autopilot| {
            let left = modes::is_setpoint_mode(a, p.custom_mode)
                && !modes::is_setpoint_mode(a, hb.custom_mode)
                && !self
                    .expected_mode
                    .is_some_and(|m| modes::same_mode(a, m, hb.custom_mode));
            left || (p.armed() && !hb.armed())
        };
        if let (Some(p), Some(a)) = (previous, self.autopilot)
            && (self.streaming || self.engaged)
            && ends_landing(&p, a)
        {
            let claim = format!(
                "{}{}",
                self.mode_name(hb.custom_mode),
                if hb.armed() { "" } else { ", disarmed" }
            );
            match self.pending_claim.take() {
                // Two in a row: the autopilot means it.
                Some(_) => {}
                None => {
                    self.pending_claim = Some(claim);
                    if let Some(h) = self.cache.heartbeat.as_mut() {
                        h.received = now;
                    }
                    return;
                }
            }
        } else if let Some(claim) = self.pending_claim.take() {
            self.stats.unconfirmed_mode_claims += 1;
            tracing::warn!(
                claim,
                "a heartbeat claimed a mode change that the next heartbeat contradicted: ignored"
            );
            self.push_event(LinkEvent::UnconfirmedModeClaim { claim });
        }
        self.cache.heartbeat = Some(Timestamped {
            received: now,
            value: hb,
        });
        let to = self.mode_name(hb.custom_mode);
        match (previous, self.autopilot) {
            (None, _) => self.push_event(LinkEvent::ModeChanged { from: None, to }),
            (Some(p), Some(a)) if !modes::same_mode(a, p.custom_mode, hb.custom_mode) => {
                let left_setpoint_mode = modes::is_setpoint_mode(a, p.custom_mode)
                    && !modes::is_setpoint_mode(a, hb.custom_mode);
                self.push_event(LinkEvent::ModeChanged {
                    from: Some(self.mode_name(p.custom_mode)),
                    to: to.clone(),
                });
                let asked_for = self
                    .expected_mode
                    .is_some_and(|m| modes::same_mode(a, m, hb.custom_mode));
                if left_setpoint_mode && (self.streaming || self.engaged) && !asked_for {
                    self.stop_stream();
                    self.cancel_requests = true;
                    self.push_event(LinkEvent::Takeover { mode: to });
                }
            }
            (Some(p), None) if p.custom_mode != hb.custom_mode => {
                self.push_event(LinkEvent::ModeChanged {
                    from: Some(self.mode_name(p.custom_mode)),
                    to,
                });
            }
            _ => {}
        }
        let was_armed = previous.is_some_and(|p| p.armed());
        if hb.armed() != was_armed {
            self.push_event(if hb.armed() {
                LinkEvent::Armed
            } else {
                LinkEvent::Disarmed
            });
        }
    }

    /// Whether a heartbeat that would end the landing waits for the next one to confirm it
    /// (commands wait with it).
    pub fn claim_pending(&self) -> bool {
        self.pending_claim.is_some()
    }

    /// True once after a confirmed takeover: requests queued before it must not be sent.
    pub fn take_cancel_requests(&mut self) -> bool {
        std::mem::take(&mut self.cancel_requests)
    }

    /// Declares the link lost when nothing came from the flight controller for
    /// `link_timeout_s`, or no heartbeat for `heartbeat_timeout_s`, at `now`; call it
    /// regularly (the link does, at least every 50 ms).
    pub fn check_timeouts(&mut self, now: Instant) {
        if !self.connected || self.lost {
            return;
        }
        if let Some(silent) = self.cache.silence(now, self.limits) {
            self.lost = true;
            self.stop_stream();
            self.push_event(LinkEvent::Lost {
                silent_s: silent.as_secs_f64(),
            });
        }
    }

    /// When the link will be declared lost if nothing comes (None before the first heartbeat
    /// or while lost).
    pub fn loss_deadline(&self) -> Option<Instant> {
        if !self.connected || self.lost {
            return None;
        }
        self.cache.loss_deadline(self.limits)
    }

    /// Whether the flight controller is heard at `now` (see [`TelemetryCache::link_ok`]).
    pub fn link_ok(&self, now: Instant) -> bool {
        self.cache.link_ok(now, self.limits)
    }

    /// The name of `custom_mode` on the firmware flown ("custom mode N" before it is known).
    pub fn mode_name(&self, custom_mode: u32) -> String {
        match self.autopilot {
            Some(a) => modes::mode_name(a, custom_mode),
            None => format!("custom mode {custom_mode}"),
        }
    }

    /// The firmware flown, once the flight controller's heartbeat named it (also when it is
    /// refused: then it is what was seen).
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.autopilot
    }

    /// Why this link must command nothing (the heartbeat named a firmware the configuration
    /// does not allow), if so.
    pub fn refused(&self) -> Option<&str> {
        self.refused.as_deref()
    }

    /// Whether the flight controller's first heartbeat has arrived.
    pub fn connected(&self) -> bool {
        self.connected
    }

    /// Whether the link is currently declared lost.
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Tells the receiver whether setpoints are streamed (a takeover stops them).
    pub fn set_streaming(&mut self, streaming: bool) {
        self.streaming = streaming;
    }

    /// We asked for the setpoint mode `custom_mode`.
    pub fn engage(&mut self, custom_mode: u32) {
        self.engaged = true;
        self.expected_mode = Some(custom_mode);
    }

    /// We asked for `custom_mode`, a mode other than the setpoint mode: leaving the setpoint
    /// mode for it is not a takeover.
    pub fn expect_mode(&mut self, custom_mode: u32) {
        self.engaged = false;
        self.expected_mode = Some(custom_mode);
    }

    /// True once after link loss or a takeover stopped the stream.
    pub fn take_yield(&mut self) -> bool {
        std::mem::take(&mut self.yielded)
    }

    /// The telemetry cache.
    pub fn telemetry(&self) -> &TelemetryCache {
        &self.cache
    }

    /// The counters.
    pub fn stats(&self) -> &ReceiveStats {
        &self.stats
    }

    /// Events since the last call, oldest first.
    pub fn drain_events(&mut self) -> Vec<LinkEvent> {
        self.events.drain(..).collect()
    }

    /// Acknowledgements since the last call, oldest first.
    pub fn drain_acks(&mut self) -> Vec<Ack> {
        self.acks.drain(..).collect()
    }

    /// The pipeline's telemetry at `now`, stamped `t_ns`.
    pub fn snapshot(&self, t_ns: u64, now: Instant) -> Telemetry {
        let autopilot = self.autopilot.filter(|_| self.refused.is_none());
        self.cache.to_telemetry(autopilot, t_ns, now, self.limits)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::codec::Encoder;
    use mavlink::dialects::common::{
        DISTANCE_SENSOR_DATA, HEARTBEAT_DATA, MavModeFlag, MavSensorOrientation, STATUSTEXT_DATA,
    };

    const OFFBOARD: u32 = 6 << 16;
    const POSCTL: u32 = 3 << 16;
    const LOITER: u32 = (4 << 16) | (3 << 24);

    fn heartbeat(enc: &mut Encoder, custom_mode: u32, armed: bool) -> Vec<u8> {
        enc.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            autopilot: mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::from_bits_retain(if armed { 129 } else { 1 }),
            ..Default::default()
        }))
    }

    fn setup() -> (Receiver, Encoder, Instant) {
        let config = LinkConfig {
            link_timeout_s: 1.5,
            ..Default::default()
        };
        (
            Receiver::new(&config, None),
            Encoder::new(1, 1, None, 0),
            Instant::now(),
        )
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    #[test]
    fn loss_after_timeout_and_regain() {
        let (mut rx, mut fcu, t0) = setup();
        rx.check_timeouts(ms(t0, 10_000));
        assert!(
            rx.drain_events().is_empty(),
            "no loss before the first heartbeat"
        );
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), t0);
        let events = rx.drain_events();
        assert_eq!(
            events,
            vec![
                LinkEvent::Connected {
                    autopilot: 12,
                    vehicle_type: 0
                },
                LinkEvent::ModeChanged {
                    from: None,
                    to: "OFFBOARD".into()
                },
                LinkEvent::Armed,
            ]
        );
        rx.set_streaming(true);
        assert_eq!(rx.loss_deadline(), Some(ms(t0, 1500)));
        rx.check_timeouts(ms(t0, 1500));
        assert!(rx.drain_events().is_empty() && !rx.take_yield());
        rx.check_timeouts(ms(t0, 1501));
        assert_eq!(rx.drain_events(), vec![LinkEvent::Lost { silent_s: 1.501 }]);
        assert!(rx.take_yield() && !rx.take_yield());
        assert!(rx.is_lost() && !rx.link_ok(ms(t0, 1501)));
        rx.check_timeouts(ms(t0, 5000));
        assert!(rx.drain_events().is_empty(), "lost once");
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), ms(t0, 6000));
        assert_eq!(rx.drain_events(), vec![LinkEvent::Regained]);
        assert!(rx.link_ok(ms(t0, 6000)));
    }

    #[test]
    fn takeover_only_when_engaged_and_not_asked_for() {
        let (mut rx, mut fcu, t0) = setup();
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), t0);
        rx.drain_events();
        // Not streaming, not engaged: leaving OFFBOARD is only a mode change.
        rx.handle_datagram(&heartbeat(&mut fcu, POSCTL, true), ms(t0, 100));
        assert_eq!(
            rx.drain_events(),
            vec![LinkEvent::ModeChanged {
                from: Some("OFFBOARD".into()),
                to: "POSCTL".into()
            }]
        );
        // Engaged: the pilot's POSCTL, confirmed by the next heartbeat, is a takeover.
        rx.engage(OFFBOARD);
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), ms(t0, 200));
        rx.handle_datagram(&heartbeat(&mut fcu, POSCTL, true), ms(t0, 300));
        assert!(!rx.take_yield(), "one heartbeat is not yet a takeover");
        rx.handle_datagram(&heartbeat(&mut fcu, POSCTL, true), ms(t0, 350));
        let events = rx.drain_events();
        assert_eq!(
            events.last(),
            Some(&LinkEvent::Takeover {
                mode: "POSCTL".into()
            })
        );
        assert!(rx.take_yield());
        // We asked for AUTO.LOITER while streaming: no takeover.
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), ms(t0, 400));
        rx.set_streaming(true);
        rx.expect_mode(LOITER);
        rx.handle_datagram(&heartbeat(&mut fcu, LOITER, false), ms(t0, 500));
        // (A disarm while streaming waits for the next heartbeat to confirm it.)
        rx.handle_datagram(&heartbeat(&mut fcu, LOITER, false), ms(t0, 600));
        let events = rx.drain_events();
        assert!(
            !events
                .iter()
                .any(|e| matches!(e, LinkEvent::Takeover { .. })),
            "{events:?}"
        );
        assert!(events.contains(&LinkEvent::Disarmed));
        assert!(!rx.take_yield());
    }

    #[test]
    fn other_components_and_sensors_do_not_count() {
        let (mut rx, mut fcu, t0) = setup();
        let mut gimbal = Encoder::new(1, 154, None, 0);
        let h = rx.handle_datagram(&heartbeat(&mut gimbal, 0, false), t0);
        assert_eq!((h.from_target_system, h.accepted), (1, 0));
        assert!(rx.telemetry().heartbeat.is_none() && !rx.link_ok(t0));
        assert_eq!(rx.stats().other_component, 1);
        let mut other = Encoder::new(2, 1, None, 0);
        let h = rx.handle_datagram(&heartbeat(&mut other, 0, false), t0);
        assert_eq!(h, Handled::default());
        assert_eq!(rx.stats().other_system, 1);
        let sensor = |orientation| {
            MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                min_distance: 20,
                max_distance: 400,
                current_distance: 150,
                orientation,
                ..Default::default()
            })
        };
        rx.handle_datagram(
            &fcu.encode(&sensor(MavSensorOrientation::MAV_SENSOR_ROTATION_NONE)),
            t0,
        );
        assert!(
            rx.telemetry().distance_sensor.is_none(),
            "forward rangefinder"
        );
        rx.handle_datagram(
            &fcu.encode(&sensor(MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270)),
            t0,
        );
        let d = rx.telemetry().distance_sensor.unwrap().value;
        assert_eq!(
            (d.min_distance_m, d.current_distance_m, d.max_distance_m),
            (0.2, 1.5, 4.0)
        );
        rx.handle_datagram(
            &fcu.encode(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                text: "Takeoff detected".into(),
                ..Default::default()
            })),
            t0,
        );
        assert_eq!(
            rx.drain_events(),
            vec![LinkEvent::StatusText {
                severity: 0,
                text: "Takeoff detected".into()
            }]
        );
    }

    #[test]
    fn unknown_enum_values_do_not_hide_heartbeats() {
        let (mut rx, mut fcu, t0) = setup();
        let mut f = heartbeat(&mut fcu, OFFBOARD, true);
        // MAV_TYPE 250 is not in our dialect; re-checksum the frame by hand.
        f[10 + 4] = 250;
        let crc_at = f.len() - 2;
        let crc = mavlink::calculate_crc(&f[1..crc_at], MavMessage::extra_crc(0));
        f[crc_at..].copy_from_slice(&crc.to_le_bytes());
        rx.handle_datagram(&f, t0);
        assert_eq!(rx.telemetry().heartbeat.unwrap().value.vehicle_type, 250);
        assert_eq!(rx.stats().decode_errors, 0);
    }
    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    fn on_ground(enc: &mut Encoder) -> Vec<u8> {
        enc.encode(&MavMessage::EXTENDED_SYS_STATE(
            mavlink::dialects::common::EXTENDED_SYS_STATE_DATA {
                landed_state: mavlink::dialects::common::MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                ..Default::default()
            },
        ))
    }

    #[test]
    fn frames_with_the_autopilots_ids_from_elsewhere_are_counted_and_ignored() {
        let (mut rx, mut fcu, t0) = setup();
        let (autopilot, spoofer) = (addr(14580), addr(40000));
        rx.handle_datagram_from(&heartbeat(&mut fcu, OFFBOARD, true), autopilot, t0);
        assert_eq!(rx.autopilot_addr(), Some(autopilot));
        rx.engage(OFFBOARD);
        rx.drain_events();
        // The spoofer uses the autopilot's own ids (1/1) and its own sequence.
        let mut forged = Encoder::new(1, 1, None, 0);
        for i in 0..12u64 {
            let h = rx.handle_datagram_from(&on_ground(&mut forged), spoofer, ms(t0, 10 + i));
            assert_eq!(
                h,
                Handled::default(),
                "an impostor is no peer worth answering"
            );
            rx.handle_datagram_from(
                &heartbeat(&mut forged, POSCTL, false),
                spoofer,
                ms(t0, 20 + i),
            );
        }
        assert_eq!(rx.stats().impostor, 24);
        assert_eq!(rx.stats().messages_accepted, 1);
        assert!(rx.telemetry().extended_sys_state.is_none());
        let heartbeat = rx.telemetry().heartbeat.unwrap().value;
        assert!(heartbeat.armed() && heartbeat.custom_mode == OFFBOARD);
        assert!(!rx.take_yield());
        let events = rx.drain_events();
        // The first from the address, then at 10 (and 100, ...): reported, never flooding.
        let counts: Vec<u64> = events
            .iter()
            .filter_map(|e| match e {
                LinkEvent::Impostor { count, from, .. } => {
                    assert_eq!(from, "127.0.0.1:40000");
                    Some(*count)
                }
                _ => None,
            })
            .collect();
        assert_eq!(counts, vec![1, 10], "{events:?}");
        assert!(
            !events
                .iter()
                .any(|e| matches!(e, LinkEvent::Takeover { .. } | LinkEvent::Disarmed)),
            "{events:?}"
        );
        // The real autopilot is still believed.
        rx.handle_datagram_from(&on_ground(&mut fcu), autopilot, ms(t0, 100));
        assert_eq!(
            rx.telemetry()
                .extended_sys_state
                .unwrap()
                .value
                .landed_state,
            LandedState::OnGround
        );
    }

    #[test]
    fn a_restarted_autopilot_may_come_back_on_another_port_only_after_a_loss() {
        let (mut rx, mut fcu, t0) = setup();
        rx.handle_datagram_from(&heartbeat(&mut fcu, OFFBOARD, true), addr(1000), t0);
        rx.handle_datagram_from(
            &heartbeat(&mut fcu, OFFBOARD, true),
            addr(2000),
            ms(t0, 500),
        );
        assert_eq!(rx.autopilot_addr(), Some(addr(1000)));
        rx.check_timeouts(ms(t0, 4000));
        assert!(rx.is_lost());
        rx.drain_events();
        rx.handle_datagram_from(
            &heartbeat(&mut fcu, OFFBOARD, true),
            addr(2000),
            ms(t0, 5000),
        );
        assert_eq!(rx.autopilot_addr(), Some(addr(2000)));
        let events = rx.drain_events();
        assert!(events.contains(&LinkEvent::AutopilotMoved {
            from: "127.0.0.1:1000".into(),
            to: "127.0.0.1:2000".into()
        }));
        assert!(events.contains(&LinkEvent::Regained), "{events:?}");
    }

    #[test]
    fn one_heartbeat_claiming_a_takeover_or_disarm_waits_for_the_next() {
        let (mut rx, mut fcu, t0) = setup();
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), t0);
        rx.engage(OFFBOARD);
        rx.set_streaming(true);
        rx.drain_events();
        // One heartbeat says POSCTL, the next OFFBOARD again: not a takeover.
        rx.handle_datagram(&heartbeat(&mut fcu, POSCTL, true), ms(t0, 1000));
        assert!(rx.claim_pending());
        assert!(rx.snapshot(0, ms(t0, 1000)).offboard, "not believed yet");
        assert!(
            rx.link_ok(ms(t0, 2400)),
            "the claim still counts as a heartbeat"
        );
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), ms(t0, 2000));
        assert!(!rx.claim_pending() && !rx.take_yield());
        assert_eq!(
            rx.drain_events(),
            vec![LinkEvent::UnconfirmedModeClaim {
                claim: "POSCTL".into()
            }]
        );
        assert_eq!(rx.stats().unconfirmed_mode_claims, 1);
        // A disarm claim likewise.
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, false), ms(t0, 3000));
        assert!(rx.snapshot(0, ms(t0, 3000)).armed);
        rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), ms(t0, 4000));
        assert_eq!(rx.stats().unconfirmed_mode_claims, 2);
        // Two in a row: the pilot took over.
        rx.handle_datagram(&heartbeat(&mut fcu, POSCTL, true), ms(t0, 5000));
        rx.handle_datagram(&heartbeat(&mut fcu, POSCTL, true), ms(t0, 6000));
        let events = rx.drain_events();
        assert_eq!(
            events.last(),
            Some(&LinkEvent::Takeover {
                mode: "POSCTL".into()
            }),
            "{events:?}"
        );
        assert!(rx.take_yield() && rx.take_cancel_requests());
        assert!(!rx.snapshot(0, ms(t0, 6000)).offboard);
    }

    #[test]
    fn a_lost_heartbeat_among_other_messages_is_no_link_loss() {
        let (mut rx, mut fcu, t0) = setup();
        rx.set_streaming(true);
        // 12 s of telemetry at 50 Hz and heartbeats at 1 Hz, the 6th heartbeat lost.
        for step in 0..600u64 {
            let now = ms(t0, step * 20);
            if step % 50 == 0 && step != 250 {
                rx.handle_datagram(&heartbeat(&mut fcu, OFFBOARD, true), now);
            } else {
                rx.handle_datagram(&on_ground(&mut fcu), now);
            }
            rx.check_timeouts(now);
        }
        assert!(!rx.is_lost());
        assert!(
            !rx.drain_events()
                .iter()
                .any(|e| matches!(e, LinkEvent::Lost { .. })),
        );
        // Heartbeats alone stopping for longer than heartbeat_timeout_s is a loss.
        let last = ms(t0, 12_000);
        for step in 0..200u64 {
            let now = last + Duration::from_millis(step * 20);
            rx.handle_datagram(&on_ground(&mut fcu), now);
            rx.check_timeouts(now);
        }
        assert!(rx.is_lost());
    }

    #[test]
    // SET_MODE is deprecated, but ground stations and scripts still send it.
    #[allow(deprecated)]
    fn another_commander_on_the_link_is_reported_once() {
        use mavlink::dialects::common::{
            COMMAND_INT_DATA, COMMAND_LONG_DATA, MANUAL_CONTROL_DATA, RC_CHANNELS_OVERRIDE_DATA,
            SET_ATTITUDE_TARGET_DATA, SET_MODE_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA,
            SET_POSITION_TARGET_LOCAL_NED_DATA,
        };
        let commands = |target: u8| {
            vec![
                MavMessage::SET_MODE(SET_MODE_DATA {
                    target_system: target,
                    custom_mode: 0x1234_5678,
                    ..Default::default()
                }),
                MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
                    target,
                    x: 300,
                    buttons: 7,
                    ..Default::default()
                }),
                MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
                    target_system: target,
                    chan1_raw: 1500,
                    ..Default::default()
                }),
                MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                    target_system: target,
                    param1: 1.0,
                    z: 3.0,
                    ..Default::default()
                }),
                MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    target_system: target,
                    param7: 1.0,
                    ..Default::default()
                }),
                MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                    target_system: target,
                    thrust: 0.5,
                    ..Default::default()
                }),
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    target_system: target,
                    yaw_rate: 0.1,
                    type_mask: mavlink::dialects::common::PositionTargetTypemask::from_bits_retain(
                        0xff,
                    ),
                    ..Default::default()
                }),
                MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
                    target_system: target,
                    yaw_rate: 0.1,
                    type_mask: mavlink::dialects::common::PositionTargetTypemask::from_bits_retain(
                        0xff,
                    ),
                    ..Default::default()
                }),
            ]
        };
        let (mut rx, _, t0) = setup();
        let mut gcs = Encoder::new(255, 190, None, 0);
        // For another vehicle: none of our business.
        for m in commands(7) {
            rx.handle_datagram(&gcs.encode(&m), t0);
            assert_eq!(rx.stats().other_commander_messages, 0, "{m:?}");
        }
        for m in commands(1) {
            rx.handle_datagram(&gcs.encode(&m), t0);
        }
        assert_eq!(
            rx.stats().other_commander_messages,
            8,
            "every form is recognised"
        );
        assert_eq!(
            rx.drain_events(),
            vec![LinkEvent::OtherCommander {
                system: 255,
                component: 190,
                message_id: 11
            }]
        );
    }
}
