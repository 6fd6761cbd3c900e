//! A small MAVLink client for the pilot's side of a real autopilot's SITL: a ground station's
//! link (arming, take-off, mode changes, STATUSTEXT) and the simulator's ground-truth stream.
//! It speaks UDP (bind and answer whoever sends, as PX4 SITL's links expect) or TCP
//! (ArduPilot SITL's serial ports), and reconnects a TCP link that drops (ArduPilot re-executes
//! itself on a reboot).

use config::ClientUrl;
use flight::sync::lock;
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mavlink_link::mavlink::dialects::common::{
    COMMAND_INT_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame,
    MavMessage, MavModeFlag, MavState, MavType,
};
use mavlink_link::{Autopilot, Encoder, PayloadReader, RawFrame, scan_frames};

use super::truth::{Geodetic, TruthSample};

/// Our ids on the pilot's links: a ground station (255, MAV_COMP_ID_MISSIONPLANNER).
const GCS_SYSTEM_ID: u8 = 255;
const GCS_COMPONENT_ID: u8 = 190;
/// The autopilot: system 1, MAV_COMP_ID_AUTOPILOT1.
const FCU_SYSTEM_ID: u8 = 1;
const FCU_COMPONENT_ID: u8 = 1;

const MSG_HEARTBEAT: u32 = 0;
const MSG_PARAM_VALUE: u32 = 22;
const MSG_GLOBAL_POSITION_INT: u32 = 33;
const MSG_COMMAND_ACK: u32 = 77;
const MSG_SIM_STATE: u32 = 108;
const MSG_HIL_STATE_QUATERNION: u32 = 115;
const MSG_HOME_POSITION: u32 = 242;
const MSG_EXTENDED_SYS_STATE: u32 = 245;
const MSG_STATUSTEXT: u32 = 253;

/// MAV_RESULT_IN_PROGRESS: the command goes on; wait for the final answer.
const RESULT_IN_PROGRESS: u8 = 5;

/// A PARAM_VALUE as sent: the value field and MAV_PARAM_TYPE.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamValue {
    pub raw: f32,
    pub param_type: u8,
}

impl ParamValue {
    /// Whether MAV_PARAM_TYPE is an integer (UINT8 = 1 … INT32 = 6).
    fn is_integer(self) -> bool {
        (1..=6).contains(&self.param_type)
    }

    /// The value. PX4 sends integers bit for bit in the float field (its
    /// PARAM_ENCODE_BYTEWISE); ArduPilot converts them to float (C cast).
    pub fn value(self, autopilot: Autopilot) -> f64 {
        match autopilot {
            Autopilot::Px4 if self.is_integer() => f64::from(self.raw.to_bits() as i32),
            _ => f64::from(self.raw),
        }
    }

    /// The float field that sets `value` on `autopilot`, for a parameter of this type.
    pub fn encode(self, autopilot: Autopilot, value: f64) -> f32 {
        match autopilot {
            Autopilot::Px4 if self.is_integer() => f32::from_bits(value.round() as i32 as u32),
            _ => value as f32,
        }
    }
}

/// The flight controller's last HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    pub custom_mode: u32,
    /// MAV_AUTOPILOT.
    pub autopilot: u8,
    pub base_mode: u8,
    /// MAV_STATE.
    pub system_status: u8,
}

impl Heartbeat {
    pub fn armed(&self) -> bool {
        self.base_mode & 128 != 0
    }
}

/// Where the autopilot believes it is (GLOBAL_POSITION_INT).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub received: Instant,
    pub position: Geodetic,
    /// Above home, m.
    pub relative_alt_m: f64,
    /// Heading, rad (None when unknown).
    pub heading_rad: Option<f64>,
    /// NED, m/s.
    pub velocity_ned_mps: [f64; 3],
}

/// A STATUSTEXT, numbered in arrival order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusText {
    pub index: usize,
    pub received: Instant,
    /// MAV_SEVERITY (0 emergency … 7 debug).
    pub severity: u8,
    pub text: String,
}

/// Everything the link has heard from the flight controller.
#[derive(Debug, Default)]
pub struct Inbox {
    pub heartbeat: Option<(Instant, Heartbeat)>,
    pub heartbeats: u64,
    acks: VecDeque<(Instant, u16, u8)>,
    pub texts: Vec<StatusText>,
    /// STATUSTEXT chunks waiting for the rest of their text, by id.
    chunks: std::collections::HashMap<u16, String>,
    /// MAV_LANDED_STATE of the last EXTENDED_SYS_STATE.
    pub landed_state: Option<u8>,
    pub home: Option<Geodetic>,
    /// The autopilot's own estimate (GLOBAL_POSITION_INT).
    pub estimate: Option<Estimate>,
    /// Ground-truth samples not yet taken by [`Client::take_truth`].
    truth: VecDeque<TruthSample>,
    pub truth_samples: u64,
    pub last_truth: Option<Instant>,
    /// PARAM_VALUEs by name.
    pub params: std::collections::HashMap<String, ParamValue>,
    /// The TCP connection is up (always true for UDP once bound).
    pub connected: bool,
    /// Why the last TCP connection attempt failed.
    pub connect_error: Option<String>,
    /// Frames from the flight controller.
    pub frames: u64,
}

const MAX_ACKS: usize = 64;
const MAX_TRUTH: usize = 1024;
const MAX_TEXTS: usize = 4096;

enum Io {
    Udp {
        socket: UdpSocket,
        peer: Mutex<Option<SocketAddr>>,
    },
    Tcp {
        addr: SocketAddr,
        stream: Mutex<Option<TcpStream>>,
    },
}

struct Shared {
    url: String,
    io: Io,
    encoder: Mutex<Encoder>,
    inbox: Mutex<Inbox>,
    changed: Condvar,
    stop: AtomicBool,
    /// Send a ground station's HEARTBEAT at 1 Hz (PX4 sends STATUSTEXT only to a link that
    /// has heard one).
    heartbeat: bool,
}

/// One MAVLink link of the pilot's.
pub struct Client {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("url", &self.shared.url)
            .finish_non_exhaustive()
    }
}

impl Client {
    /// Opens `url`. UDP: binds at once (an error names a port in use). TCP: connects at once
    /// (an error names a refused connection), and reconnects in the background if it drops.
    pub fn open(url: &str, heartbeat: bool) -> Result<Client> {
        let io = match ClientUrl::parse(url)? {
            ClientUrl::UdpIn(addr) => {
                let socket = UdpSocket::bind(addr).with_context(|| {
                    format!(
                        "cannot bind UDP {addr} ({url}): another `touchdown sim --sitl` or a ground station (QGroundControl, MAVProxy) may be using it"
                    )
                })?;
                socket
                    .set_read_timeout(Some(Duration::from_millis(50)))
                    .context("setting a UDP read timeout")?;
                Io::Udp {
                    socket,
                    peer: Mutex::new(None),
                }
            }
            ClientUrl::Tcp(addr) => {
                let stream = TcpStream::connect_timeout(&addr, Duration::from_secs(2))
                    .with_context(|| format!("cannot connect to TCP {addr} ({url})"))?;
                Io::Tcp {
                    addr,
                    stream: Mutex::new(Some(stream)),
                }
            }
        };
        let shared = Arc::new(Shared {
            url: url.to_string(),
            io,
            encoder: Mutex::new(Encoder::new(GCS_SYSTEM_ID, GCS_COMPONENT_ID, None, 0)),
            inbox: Mutex::new(Inbox {
                connected: true,
                ..Inbox::default()
            }),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
            heartbeat,
        });
        let for_thread = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("pilot-mavlink".into())
            .spawn(move || receive_loop(&for_thread))
            .context("starting the pilot's MAVLink thread")?;
        Ok(Client {
            shared,
            thread: Some(thread),
        })
    }

    pub fn url(&self) -> &str {
        &self.shared.url
    }

    /// The inbox, locked.
    pub fn inbox(&self) -> MutexGuard<'_, Inbox> {
        lock(&self.shared.inbox)
    }

    /// Waits until `ready` holds for the inbox or `timeout` passes; returns whether it held.
    pub fn wait_for(&self, timeout: Duration, mut ready: impl FnMut(&Inbox) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        let mut inbox = self.inbox();
        loop {
            if ready(&inbox) {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            inbox = match self.shared.changed.wait_timeout(inbox, deadline - now) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
    }

    /// The ground-truth samples received since the last call, oldest first.
    pub fn take_truth(&self) -> Vec<TruthSample> {
        self.inbox().truth.drain(..).collect()
    }

    /// Sends `message` to the flight controller (UDP: to whoever sent to us last; nothing
    /// before anyone has).
    pub fn send(&self, message: &MavMessage) {
        let frame = lock(&self.shared.encoder).encode(message);
        send_frame(&self.shared, &frame);
    }

    /// COMMAND_LONG with its COMMAND_ACK: sent up to `attempts` times, `timeout` apart;
    /// returns the MAV_RESULT (IN_PROGRESS answers extend the wait).
    pub fn command_long(
        &self,
        command: MavCmd,
        params: [f32; 7],
        timeout: Duration,
        attempts: u32,
    ) -> Result<u8> {
        self.command(command, attempts, timeout, |confirmation| {
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                param5: params[4],
                param6: params[5],
                param7: params[6],
                command,
                target_system: FCU_SYSTEM_ID,
                target_component: FCU_COMPONENT_ID,
                confirmation,
            })
        })
    }

    /// COMMAND_INT (a position in degE7) with its COMMAND_ACK, as [`Client::command_long`].
    #[allow(clippy::too_many_arguments)]
    pub fn command_int(
        &self,
        command: MavCmd,
        frame: MavFrame,
        params: [f32; 4],
        lat_e7: i32,
        lon_e7: i32,
        alt_m: f32,
        timeout: Duration,
    ) -> Result<u8> {
        self.command(command, 3, timeout, |_| {
            MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                x: lat_e7,
                y: lon_e7,
                z: alt_m,
                command,
                target_system: FCU_SYSTEM_ID,
                target_component: FCU_COMPONENT_ID,
                frame,
                current: 0,
                autocontinue: 0,
            })
        })
    }

    fn command(
        &self,
        command: MavCmd,
        attempts: u32,
        timeout: Duration,
        message: impl Fn(u8) -> MavMessage,
    ) -> Result<u8> {
        let id = command as u16;
        for attempt in 0..attempts.max(1) {
            let sent = Instant::now();
            self.send(&message(u8::try_from(attempt).unwrap_or(u8::MAX)));
            let mut deadline = sent + timeout;
            loop {
                let mut answer = None;
                let now = Instant::now();
                let remaining = deadline.saturating_duration_since(now);
                self.wait_for(remaining, |inbox| {
                    answer = inbox
                        .acks
                        .iter()
                        .rev()
                        .find(|(at, c, _)| *c == id && *at >= sent)
                        .map(|(_, _, r)| *r);
                    answer.is_some()
                });
                match answer {
                    Some(RESULT_IN_PROGRESS) => {
                        let mut inbox = self.inbox();
                        inbox.acks.retain(|(_, c, _)| *c != id);
                        deadline = Instant::now() + timeout;
                    }
                    Some(result) => {
                        self.inbox().acks.retain(|(_, c, _)| *c != id);
                        return Ok(result);
                    }
                    None if Instant::now() >= deadline => break,
                    None => {}
                }
            }
        }
        bail!(
            "no COMMAND_ACK for {command:?} after {} attempts on {}",
            attempts.max(1),
            self.shared.url
        )
    }

    /// STATUSTEXTs with an index of at least `from`.
    pub fn texts_since(&self, from: usize) -> Vec<StatusText> {
        let inbox = self.inbox();
        inbox
            .texts
            .iter()
            .filter(|t| t.index >= from)
            .cloned()
            .collect()
    }

    /// The index the next STATUSTEXT will get.
    pub fn next_text_index(&self) -> usize {
        self.inbox().texts.last().map_or(0, |t| t.index + 1)
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Io::Tcp { stream, .. } = &self.shared.io
            && let Some(s) = lock(stream).as_ref()
        {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the pilot's MAVLink thread panicked");
        }
    }
}

fn send_frame(shared: &Shared, frame: &[u8]) {
    match &shared.io {
        Io::Udp { socket, peer } => {
            if let Some(peer) = *lock(peer)
                && let Err(e) = socket.send_to(frame, peer)
            {
                tracing::debug!(error = %e, "pilot: UDP send failed");
            }
        }
        Io::Tcp { stream, .. } => {
            let mut guard = lock(stream);
            if let Some(s) = guard.as_mut()
                && let Err(e) = s.write_all(frame)
            {
                tracing::debug!(error = %e, "pilot: TCP send failed");
                *guard = None;
            }
        }
    }
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn receive_loop(shared: &Shared) {
    let mut buf = vec![0u8; 65_536];
    let mut pending: Vec<u8> = Vec::new();
    let mut next_heartbeat = Instant::now();
    let mut tcp_reader: Option<TcpStream> = None;
    while !shared.stop.load(Ordering::Acquire) {
        if shared.heartbeat && Instant::now() >= next_heartbeat {
            next_heartbeat = Instant::now() + Duration::from_secs(1);
            let frame = lock(&shared.encoder).encode(&gcs_heartbeat());
            send_frame(shared, &frame);
        }
        match &shared.io {
            Io::Udp { socket, peer } => match socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let got = handle(shared, &buf[..n], true);
                    if got {
                        *lock(peer) = Some(from);
                    }
                }
                Err(e) if timed_out(&e) => {}
                Err(e) => {
                    tracing::debug!(error = %e, "pilot: UDP receive failed");
                    std::thread::sleep(Duration::from_millis(10));
                }
            },
            Io::Tcp { addr, stream } => {
                if tcp_reader.is_none() {
                    tcp_reader = tcp_reader_for(shared, *addr, stream, &mut pending);
                    if tcp_reader.is_none() {
                        std::thread::sleep(Duration::from_millis(300));
                        continue;
                    }
                }
                let Some(reader) = tcp_reader.as_mut() else {
                    continue;
                };
                match reader.read(&mut buf) {
                    Ok(0) => {
                        // The autopilot closed the connection (a reboot re-executes it).
                        tracing::info!("pilot: {} closed the connection", shared.url);
                        tcp_reader = None;
                        disconnected(shared, stream);
                    }
                    Ok(n) => {
                        pending.extend_from_slice(&buf[..n]);
                        let used = scan_into(shared, &pending, false);
                        pending.drain(..used);
                        // A stream that never frames does not grow without bound.
                        if pending.len() > 1 << 16 {
                            pending.clear();
                        }
                    }
                    Err(e) if timed_out(&e) => {}
                    Err(e) => {
                        tracing::debug!(error = %e, "pilot: TCP receive failed");
                        tcp_reader = None;
                        disconnected(shared, stream);
                    }
                }
            }
        }
    }
}

/// A read that only timed out (the sockets have a read timeout): nothing came, no error.
fn timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

/// The TCP link is gone: forgets the stream and wakes whoever waits for the connection.
fn disconnected(shared: &Shared, stream: &Mutex<Option<TcpStream>>) {
    *lock(stream) = None;
    lock(&shared.inbox).connected = false;
    shared.changed.notify_all();
}

/// The reading half of the TCP link, connecting again if the link has none.
fn tcp_reader_for(
    shared: &Shared,
    addr: SocketAddr,
    stream: &Mutex<Option<TcpStream>>,
    pending: &mut Vec<u8>,
) -> Option<TcpStream> {
    let mut guard = lock(stream);
    if guard.is_none() {
        match TcpStream::connect_timeout(&addr, Duration::from_millis(500)) {
            Ok(s) => {
                tracing::info!("pilot: connected to {addr} again");
                *guard = Some(s);
                pending.clear();
                let mut inbox = lock(&shared.inbox);
                inbox.connected = true;
                inbox.connect_error = None;
            }
            Err(e) => {
                lock(&shared.inbox).connect_error = Some(e.to_string());
                return None;
            }
        }
    }
    let s = guard.as_ref()?;
    let reader = s.try_clone().ok()?;
    reader
        .set_read_timeout(Some(Duration::from_millis(50)))
        .ok()?;
    Some(reader)
}

/// Handles one datagram; returns whether it held a frame from the flight controller.
fn handle(shared: &Shared, bytes: &[u8], complete: bool) -> bool {
    let before = lock(&shared.inbox).frames;
    scan_into(shared, bytes, complete);
    lock(&shared.inbox).frames > before
}

fn scan_into(shared: &Shared, bytes: &[u8], complete: bool) -> usize {
    let mut inbox = lock(&shared.inbox);
    let mut any = false;
    let used = scan_frames(bytes, complete, |frame| {
        if frame.system_id == FCU_SYSTEM_ID && frame.component_id == FCU_COMPONENT_ID {
            inbox.frames += 1;
            dispatch(&mut inbox, &frame);
            any = true;
        }
    });
    drop(inbox);
    if any {
        shared.changed.notify_all();
    }
    used
}

/// Files one frame from the flight controller in the inbox, by its message.
fn dispatch(inbox: &mut Inbox, frame: &RawFrame<'_>) {
    let now = Instant::now();
    let mut r = PayloadReader::new(frame.payload);
    match frame.message_id {
        MSG_HEARTBEAT => on_heartbeat(inbox, &mut r, now),
        MSG_COMMAND_ACK => on_command_ack(inbox, &mut r, now),
        MSG_STATUSTEXT => on_statustext(inbox, &mut r, now),
        MSG_EXTENDED_SYS_STATE => on_extended_sys_state(inbox, &mut r),
        MSG_HOME_POSITION => on_home_position(inbox, &mut r),
        MSG_GLOBAL_POSITION_INT => on_global_position_int(inbox, &mut r, now),
        MSG_PARAM_VALUE => on_param_value(inbox, &mut r),
        MSG_HIL_STATE_QUATERNION => on_hil_state_quaternion(inbox, &mut r, now),
        MSG_SIM_STATE => on_sim_state(inbox, &mut r, now),
        _ => {}
    }
}

/// A position given in degE7 and millimetres, in degrees and metres.
fn geodetic_e7(lat: i32, lon: i32, alt_mm: i32) -> Geodetic {
    Geodetic {
        lat_deg: f64::from(lat) * 1e-7,
        lon_deg: f64::from(lon) * 1e-7,
        alt_m: f64::from(alt_mm) * 1e-3,
    }
}

/// HEARTBEAT: the flight controller's mode, arming and state.
fn on_heartbeat(inbox: &mut Inbox, r: &mut PayloadReader<'_>, now: Instant) {
    let custom_mode = r.u32();
    let _vehicle_type = r.u8();
    let autopilot = r.u8();
    let base_mode = r.u8();
    let system_status = r.u8();
    inbox.heartbeats += 1;
    inbox.heartbeat = Some((
        now,
        Heartbeat {
            custom_mode,
            autopilot,
            base_mode,
            system_status,
        },
    ));
}

/// COMMAND_ACK: kept (the last [`MAX_ACKS`]) for the command that waits for it.
fn on_command_ack(inbox: &mut Inbox, r: &mut PayloadReader<'_>, now: Instant) {
    let command = r.u16();
    let result = r.u8();
    if inbox.acks.len() >= MAX_ACKS {
        inbox.acks.pop_front();
    }
    inbox.acks.push_back((now, command, result));
}

/// STATUSTEXT: a text (once all its chunks are in), numbered and logged.
fn on_statustext(inbox: &mut Inbox, r: &mut PayloadReader<'_>, now: Instant) {
    let severity = r.u8();
    let raw = r.text(50);
    // MAVLink 2 extensions: a long text comes in chunks sharing a non-zero id; a chunk
    // shorter than 50 bytes is the last.
    let id = r.u16();
    let last_chunk = raw.len() < 50;
    let text = if id == 0 {
        raw
    } else {
        let mut joined = inbox.chunks.remove(&id).unwrap_or_default();
        joined.push_str(&raw);
        if !last_chunk {
            inbox.chunks.insert(id, joined);
            return;
        }
        joined
    };
    // PX4 ends its texts with a tab (its events' separator).
    let text = text.trim_end().to_string();
    let index = inbox.texts.last().map_or(0, |t| t.index + 1);
    if inbox.texts.len() >= MAX_TEXTS {
        inbox.texts.remove(0);
    }
    tracing::info!("autopilot says ({severity}): {text}");
    inbox.texts.push(StatusText {
        index,
        received: now,
        severity,
        text,
    });
}

/// EXTENDED_SYS_STATE: the landed state.
fn on_extended_sys_state(inbox: &mut Inbox, r: &mut PayloadReader<'_>) {
    let _vtol = r.u8();
    inbox.landed_state = Some(r.u8());
}

/// HOME_POSITION: where home is.
fn on_home_position(inbox: &mut Inbox, r: &mut PayloadReader<'_>) {
    let lat = r.i32();
    let lon = r.i32();
    let alt_mm = r.i32();
    inbox.home = Some(geodetic_e7(lat, lon, alt_mm));
}

/// GLOBAL_POSITION_INT: the autopilot's own estimate.
fn on_global_position_int(inbox: &mut Inbox, r: &mut PayloadReader<'_>, now: Instant) {
    let _time_boot_ms = r.u32();
    let lat = r.i32();
    let lon = r.i32();
    let alt_mm = r.i32();
    let relative_alt_mm = r.i32();
    let v = [r.i16(), r.i16(), r.i16()].map(|c| f64::from(c) * 0.01);
    let hdg_cdeg = r.u16();
    inbox.estimate = Some(Estimate {
        received: now,
        position: geodetic_e7(lat, lon, alt_mm),
        relative_alt_m: f64::from(relative_alt_mm) * 1e-3,
        heading_rad: (hdg_cdeg != u16::MAX).then(|| (f64::from(hdg_cdeg) * 0.01).to_radians()),
        velocity_ned_mps: v,
    });
}

/// PARAM_VALUE: a parameter's value, by its name.
fn on_param_value(inbox: &mut Inbox, r: &mut PayloadReader<'_>) {
    let raw = r.f32();
    r.skip(4);
    let name = r.text(16);
    let param_type = r.u8();
    inbox.params.insert(name, ParamValue { raw, param_type });
}

/// HIL_STATE_QUATERNION: a ground-truth sample (PX4's simulator).
fn on_hil_state_quaternion(inbox: &mut Inbox, r: &mut PayloadReader<'_>, now: Instant) {
    let _time_usec = r.u64();
    let q = [r.f32(), r.f32(), r.f32(), r.f32()].map(f64::from);
    let rates = [r.f32(), r.f32(), r.f32()].map(f64::from);
    let lat = r.i32();
    let lon = r.i32();
    let alt_mm = r.i32();
    let v = [r.i16(), r.i16(), r.i16()].map(|c| f64::from(c) * 0.01);
    push_truth(
        inbox,
        TruthSample {
            t_ns: 0,
            position: geodetic_e7(lat, lon, alt_mm),
            velocity_ned_mps: v,
            q_body_to_ned: q,
            angular_rate_body_radps: rates,
        },
        now,
    );
}

/// SIM_STATE: a ground-truth sample (ArduPilot's simulator).
fn on_sim_state(inbox: &mut Inbox, r: &mut PayloadReader<'_>, now: Instant) {
    let q = [r.f32(), r.f32(), r.f32(), r.f32()].map(f64::from);
    // roll, pitch, yaw, xacc, yacc, zacc: the quaternion says the same.
    r.skip(6 * 4);
    let rates = [r.f32(), r.f32(), r.f32()].map(f64::from);
    let lat_f = f64::from(r.f32());
    let lon_f = f64::from(r.f32());
    let alt_m = f64::from(r.f32());
    r.skip(2 * 4);
    let v = [r.f32(), r.f32(), r.f32()].map(f64::from);
    // The extension fields lat_int and lon_int (degE7) are exact to a centimetre; the
    // float fields (degE7 in a float on ArduPilot) only to about a metre.
    let (lat_int, lon_int) = (r.i32(), r.i32());
    let (lat_deg, lon_deg) = if lat_int != 0 || lon_int != 0 {
        (f64::from(lat_int) * 1e-7, f64::from(lon_int) * 1e-7)
    } else {
        (lat_f * 1e-7, lon_f * 1e-7)
    };
    push_truth(
        inbox,
        TruthSample {
            t_ns: 0,
            position: Geodetic {
                lat_deg,
                lon_deg,
                alt_m,
            },
            velocity_ned_mps: v,
            q_body_to_ned: q,
            angular_rate_body_radps: rates,
        },
        now,
    );
}

fn push_truth(inbox: &mut Inbox, mut sample: TruthSample, now: Instant) {
    // Stamped on arrival with the clock the camera frames carry.
    sample.t_ns = bus::monotonic_ns();
    inbox.truth_samples += 1;
    inbox.last_truth = Some(now);
    if inbox.truth.len() >= MAX_TRUTH {
        inbox.truth.pop_front();
    }
    inbox.truth.push_back(sample);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn parameters_as_each_autopilot_encodes_them() {
        // PX4 puts an INT32's bits in the float field; ArduPilot its value.
        let px4_int = ParamValue {
            raw: f32::from_bits(2),
            param_type: 6,
        };
        assert_eq!(px4_int.value(Autopilot::Px4), 2.0);
        assert_eq!(px4_int.encode(Autopilot::Px4, 1.0).to_bits(), 1);
        let ardupilot_int = ParamValue {
            raw: 1.0,
            param_type: 2,
        };
        assert_eq!(ardupilot_int.value(Autopilot::ArduPilot), 1.0);
        assert_eq!(ardupilot_int.encode(Autopilot::ArduPilot, 3.0), 3.0);
        let real = ParamValue {
            raw: 488.5,
            param_type: 9,
        };
        assert_eq!(real.value(Autopilot::Px4), 488.5);
        assert_eq!(real.encode(Autopilot::Px4, 0.25), 0.25);
    }

    #[test]
    fn urls() {
        assert_eq!(
            ClientUrl::parse("udpin:0.0.0.0:14550").unwrap(),
            ClientUrl::UdpIn("0.0.0.0:14550".parse().unwrap())
        );
        assert_eq!(
            ClientUrl::parse("tcp:127.0.0.1:5762").unwrap(),
            ClientUrl::Tcp("127.0.0.1:5762".parse().unwrap())
        );
        let e = ClientUrl::parse("serial:/dev/ttyUSB0:57600").unwrap_err();
        assert!(
            format!("{e:#}").contains("unknown scheme `serial`"),
            "{e:#}"
        );
        assert!(ClientUrl::parse("tcp:nowhere").is_err());
    }

    #[test]
    fn sim_state_uses_the_exact_extension_fields() {
        let mut payload = Vec::new();
        let floats: [f32; 21] = [
            1.0,
            0.0,
            0.0,
            0.0, // q
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -9.8, // euler, acc
            0.1,
            0.2,
            0.3, // gyro
            -353632608.0,
            1491652352.0,
            584.09, // lat, lon (degE7 in floats), alt
            0.0,
            0.0, // std devs
            0.5,
            -0.25,
            0.125, // vn, ve, vd
        ];
        for f in floats {
            payload.extend_from_slice(&f.to_le_bytes());
        }
        payload.extend_from_slice(&(-353632610i32).to_le_bytes());
        payload.extend_from_slice(&1491652299i32.to_le_bytes());
        let frame = RawFrame {
            bytes: &[],
            version: mavlink_link::mavlink::MavlinkVersion::V2,
            incompat_flags: 0,
            signed: false,
            sequence: 0,
            system_id: 1,
            component_id: 1,
            message_id: MSG_SIM_STATE,
            payload: &payload,
        };
        let mut inbox = Inbox::default();
        dispatch(&mut inbox, &frame);
        let s = inbox.truth.pop_front().unwrap();
        assert!((s.position.lat_deg - -35.363_261_0).abs() < 1e-9);
        assert!((s.position.lon_deg - 149.165_229_9).abs() < 1e-9);
        assert!((s.position.alt_m - 584.09).abs() < 1e-4);
        assert_eq!(s.velocity_ned_mps, [0.5, -0.25, 0.125]);
        assert!((s.angular_rate_body_radps[2] - 0.3).abs() < 1e-7);
    }
}
