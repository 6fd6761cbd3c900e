//! Differential conformance: one scripted MAVLink offboard client flown live against real PX4
//! SITL (PX4's SIH physics, from TOUCHDOWN_PX4_SITL) and against touchdown's simulated PX4
//! (`touchdown sim --sitl`, started on the ground), then compared metric by metric.
//!
//! The script (the same for both): arm too early, mode requests while disarmed, arm when
//! ready, NAV_TAKEOFF, six setpoint forms in OFFBOARD (LOCAL_NED velocity with a yaw angle,
//! BODY_NED forward, sideways and yaw rate, a LOCAL_NED position target, a GLOBAL_INT
//! position target), an unsupported frame that doubles as the setpoint-stream loss, a hold
//! and NAV_LAND. Everything the vehicle says is recorded in a [`Trace`], reduced to
//! [`Metric`]s per run and compared in [`Row`]s: one side-by-side table, then the assertion.
//!
//! Run it (both targets bind 14540/14580, so in a private network namespace):
//!
//! ```text
//! cargo build --release
//! TOUCHDOWN_PX4_SITL=/work/shared/px4-sitl/run unshare -n sh -c \
//!   'ip link set lo up && cargo test --release --test conformance -- --nocapture'
//! ```
//!
//! `TOUCHDOWN_CONFORMANCE_PX4_RUNS=N` flies real PX4 N times (tolerances widen to PX4's own
//! spread, which is printed); `TOUCHDOWN_CONFORMANCE_OUT=DIR` keeps the processes' logs and
//! each run's position track (CSV) there. Unset TOUCHDOWN_PX4_SITL: the test says so and passes.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]
// MAV_FRAME_BODY_NED, _BODY_OFFSET_NED and _GLOBAL_RELATIVE_ALT_INT are deprecated in the
// dialect, and what offboard clients send.
#![allow(deprecated)]

use std::collections::HashMap;
use std::fmt::Write as _;
use std::fs::File;
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mavlink_link::mavlink::dialects::common::{self as mav, MavMessage};
use mavlink_link::mavlink::{self, MavHeader, MavlinkReader};

// ---------------------------------------------------------------------------------------------
// Tolerances. Measured against real PX4 with
//   TOUCHDOWN_CONFORMANCE_PX4_RUNS=3 unshare -n sh -c \
//     'ip link set lo up && cargo test --release --test conformance -- --nocapture'
// (see the spread table it prints); the figures are in the comments below.

/// Distances: 20 % of PX4's, at least 0.3 m.
const DISTANCE: Tol = Tol::Rel {
    rel: 0.2,
    floor: 0.3,
};
/// Settling and reaction times: 20 % of PX4's, at least 0.5 s.
const TIME: Tol = Tol::Rel {
    rel: 0.2,
    floor: 0.5,
};
/// Time to ready: the script retries ARM once a second, so 1 s is its resolution.
const READY: Tol = Tol::Rel {
    rel: 0.2,
    floor: 1.0,
};
/// Yaw changes: 20 %, at least 5°.
const YAW: Tol = Tol::Rel {
    rel: 0.2,
    floor: 5.0,
};
/// Speeds: 15 % of PX4's, at least 0.1 m/s. PX4's hover-thrust estimator (MPC_USE_HTE) lets
/// a climb against SIH's drag settle up to 10 % above the command (1.09–1.11 m/s for 1 m/s);
/// the simulator's hover thrust is exact and its integrator alone makes up the drag.
const SPEED: Tol = Tol::Rel {
    rel: 0.15,
    floor: 0.1,
};
/// Directions of travel.
const DIRECTION: Tol = Tol::Angle { deg: 10.0 };
/// Heading while flying a body velocity with yaw rate 0: PX4 holds no heading then and SIH's
/// creeps 4–10° in 4 s (eight runs); the simulator's has no disturbance to creep from.
const YAW_CREEP: Tol = Tol::Rel {
    rel: 0.2,
    floor: 12.0,
};
/// Where a position target ends up: PX4's position estimate in SIH wanders about 0.5 m
/// (EKF2 fusing SIH's noisy GPS), and it ended 0.47–0.64 m from a LOCAL_NED target after 6 s
/// in five runs; the simulator's estimate is the truth.
const TARGET_ERROR: Tol = Tol::Rel {
    rel: 0.2,
    floor: 0.5,
};

/// What real PX4 did over every run measured (min, max), for the rows where it varied from
/// run to run by more than the tolerances above: the simulator passes such a row if it is
/// within the tolerance of this run's PX4 or of that range. Filled in from
///   TOUCHDOWN_CONFORMANCE_PX4_RUNS=3 cargo test --release --test conformance -- --nocapture
/// (its "real PX4 over 3 runs" table), 14 PX4 runs in all on 2026-12-22 with PX4 SITL from
/// /work/shared/px4-sitl, 4 more on 2026-12-23 (one a CI run in which PX4's yaw crept 5.5°
/// in the climb and its sideways rise took 1.47 s, outside the tolerances alone) and 4 on
/// 2026-12-24 (one a CI run, below). PX4 SIH's position estimate (EKF2 on SIH's noisy GPS and
/// baro) wanders by up to a metre and its landing detection waits for the estimate to
/// settle, which is most of this spread.
const PX4_RANGE: &[(&str, f64, f64)] = &[
    ("4 takeoff: height at AUTO.LOITER (m)", 1.71, 1.99),
    ("5a climb: height gained (m)", 3.19, 3.60),
    ("5a climb: speed, last 2 s (m/s)", 1.00, 1.17),
    ("5a climb: yaw change (°)", -3.05, 5.54),
    ("5b forward: distance (m)", 2.42, 3.19),
    ("5b forward: height change (m)", -0.43, 0.48),
    // Eight runs, two of them CI's (2026-12-23 and 24): 12.7° and 10.7° when the heading crept
    // −7.5° and −8.6° in the segment, −1.8° to 5.0° otherwise. Its velocity keeps closer to the
    // heading the segment began with (−2.2° to 5.8° from it) than to the crept one.
    (
        "5b forward: velocity direction, last 2 s (° from heading)",
        -1.83,
        12.7,
    ),
    ("5c sideways: distance (m)", 0.87, 2.80),
    ("5c sideways: time to 80 % of final speed (s)", 1.01, 1.48),
    ("5c sideways: speed, last 2 s (m/s)", 0.67, 0.83),
    (
        "5c sideways: velocity direction, last 2 s (° from heading)",
        77.5,
        94.0,
    ),
    ("5c sideways: height change (m)", -0.38, 0.46),
    ("5d yaw rate: yaw change (°)", 57.65, 75.0),
    ("5e local position: distance (m)", 2.39, 3.08),
    ("5e local position: direction (° from north)", 13.48, 28.1),
    ("5e local position: time to 90 % of the way (s)", 2.35, 3.00),
    ("5e local position: error to target (m)", 0.10, 0.67),
    ("5f global position: distance (m)", 1.86, 2.97),
    ("5f global position: error to target (m)", 0.25, 2.34),
    ("5g stream loss: drift in 3 s (m)", 1.88, 2.20),
    ("7 land: time to ON_GROUND (s)", 5.7, 18.47),
    ("7 land: disarmed after ON_GROUND (s)", 2.0, 2.84),
];

fn observed_range(key: &str) -> Option<(f64, f64)> {
    PX4_RANGE
        .iter()
        .find(|(k, _, _)| *k == key)
        .map(|(_, lo, hi)| (*lo, *hi))
}

/// `x` within `slack` of [lo, hi].
fn near_range(x: f64, (lo, hi): (f64, f64), slack: f64) -> bool {
    x >= lo - slack && x <= hi + slack
}

// ---------------------------------------------------------------------------------------------
// MAVLink: ids, modes, the link.

/// Where both targets' offboard link is: they listen on 14580 and send to 14540.
const LOCAL: &str = "0.0.0.0:14540";
const AUTOPILOT: &str = "127.0.0.1:14580";
/// A ground station (PX4 sends STATUSTEXT only to a link that heard a GCS heartbeat).
const GCS_SYSTEM: u8 = 255;
const GCS_COMPONENT: u8 = 190;
const TARGET: (u8, u8) = (1, 1);

const SETPOINT_PERIOD: Duration = Duration::from_millis(50);
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
const ACK_TIMEOUT: Duration = Duration::from_secs(3);

const MSG_HEARTBEAT: u32 = 0;
const MSG_SYS_STATUS: u32 = 1;
const MSG_ATTITUDE: u32 = 30;
const MSG_LOCAL_POSITION_NED: u32 = 32;
const MSG_GLOBAL_POSITION_INT: u32 = 33;
const MSG_COMMAND_ACK: u32 = 77;
const MSG_EXTENDED_SYS_STATE: u32 = 245;
const MSG_STATUSTEXT: u32 = 253;

/// MAV_RESULT_IN_PROGRESS: not the final answer.
const RESULT_IN_PROGRESS: u8 = 5;
const LANDED_ON_GROUND: u8 = 1;
/// MAV_SYS_STATUS_PREARM_CHECK: what MAVSDK's `health().is_armable` reads.
const SENSOR_PREARM_CHECK: u32 = 0x1000_0000;

/// type_masks (a set bit ignores the field).
const MASK_VEL_YAW: u16 = 2503;
const MASK_VEL_YAWRATE: u16 = 1479;
const MASK_POS_YAW: u16 = 2552;

/// A PX4 custom mode (HEARTBEAT custom_mode: main in bits 16..24, sub in 24..32).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mode {
    main: u8,
    sub: u8,
}

impl Mode {
    const LOITER: Mode = Mode { main: 4, sub: 3 };
    const OFFBOARD: Mode = Mode { main: 6, sub: 0 };

    fn from_custom(custom_mode: u32) -> Mode {
        Mode {
            main: ((custom_mode >> 16) & 0xff) as u8,
            sub: ((custom_mode >> 24) & 0xff) as u8,
        }
    }

    fn name(self) -> String {
        let auto = |sub: u8| match sub {
            1 => "READY",
            2 => "TAKEOFF",
            3 => "LOITER",
            4 => "MISSION",
            5 => "RTL",
            6 => "LAND",
            8 => "FOLLOW",
            9 => "PRECLAND",
            _ => "?",
        };
        match self.main {
            1 => "MANUAL".into(),
            2 => "ALTCTL".into(),
            3 => "POSCTL".into(),
            4 => format!("AUTO.{}", auto(self.sub)),
            5 => "ACRO".into(),
            6 => "OFFBOARD".into(),
            7 => "STABILIZED".into(),
            _ => format!("{}.{}", self.main, self.sub),
        }
    }

    /// DO_SET_MODE's params: custom mode flag, main, sub.
    fn command(self) -> [f32; 7] {
        [
            1.0,
            f32::from(self.main),
            f32::from(self.sub),
            0.,
            0.,
            0.,
            0.,
        ]
    }
}

fn landed_name(state: u8) -> String {
    match state {
        0 => "UNDEFINED".into(),
        1 => "ON_GROUND".into(),
        2 => "IN_AIR".into(),
        3 => "TAKEOFF".into(),
        4 => "LANDING".into(),
        s => format!("{s}?"),
    }
}

fn result_name(result: Option<u8>) -> String {
    let Some(r) = result else {
        return "no ACK".into();
    };
    let name = match r {
        0 => "ACCEPTED",
        1 => "TEMPORARILY_REJECTED",
        2 => "DENIED",
        3 => "UNSUPPORTED",
        4 => "FAILED",
        5 => "IN_PROGRESS",
        _ => "?",
    };
    format!("{r} {name}")
}

/// A LOCAL_POSITION_NED: position and velocity (NED, m, m/s) at receive time t (s).
#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    p: [f64; 3],
    v: [f64; 3],
}

/// GLOBAL_POSITION_INT: degE7 and metres above home.
#[derive(Debug, Clone, Copy)]
struct Global {
    lat_e7: i32,
    lon_e7: i32,
    relative_alt_m: f64,
}

/// A change of mode or armed state (from HEARTBEAT).
#[derive(Debug, Clone, Copy)]
struct ModeChange {
    t: f64,
    mode: Mode,
    armed: bool,
}

/// Everything one run heard from the vehicle, with receive times in s since the script started.
#[derive(Debug, Default)]
struct Trace {
    positions: Vec<Sample>,
    /// ATTITUDE: (t, yaw rad, yaw rate rad/s).
    attitudes: Vec<(f64, f64, f64)>,
    global: Option<Global>,
    modes: Vec<ModeChange>,
    /// EXTENDED_SYS_STATE landed_state changes: (t, state).
    landed: Vec<(f64, u8)>,
    /// SYS_STATUS: changes of "armable" (the pre-arm check's bit in `health`, which PX4 sets
    /// without listing it as present): (t, armable).
    armable: Vec<(f64, bool)>,
    /// COMMAND_ACK: (t, command, result).
    acks: Vec<(f64, u16, u8)>,
    /// STATUSTEXT, chunks joined: (t, text).
    texts: Vec<(f64, String)>,
    chunks: HashMap<u16, String>,
}

/// Little-endian fields of a payload that MAVLink 2 may have truncated (trailing zeros).
struct Payload<'a>(&'a [u8]);

impl Payload<'_> {
    fn bytes<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut out = [0; N];
        for (i, b) in out.iter_mut().enumerate() {
            *b = self.0.get(at + i).copied().unwrap_or(0);
        }
        out
    }
    fn u8(&self, at: usize) -> u8 {
        self.bytes::<1>(at)[0]
    }
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes(self.bytes(at))
    }
    fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.bytes(at))
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.bytes(at))
    }
    fn f32(&self, at: usize) -> f64 {
        f64::from(f32::from_le_bytes(self.bytes(at)))
    }
}

impl Trace {
    fn record(&mut self, t: f64, component: u8, msg_id: u32, payload: &[u8]) {
        let p = Payload(payload);
        match msg_id {
            MSG_HEARTBEAT if component == TARGET.1 => {
                let mode = Mode::from_custom(p.u32(0));
                let armed = p.u8(6) & 128 != 0;
                let last = self.modes.last();
                if last.is_none_or(|m| m.mode != mode || m.armed != armed) {
                    self.modes.push(ModeChange { t, mode, armed });
                }
            }
            MSG_LOCAL_POSITION_NED => self.positions.push(Sample {
                t,
                p: [p.f32(4), p.f32(8), p.f32(12)],
                v: [p.f32(16), p.f32(20), p.f32(24)],
            }),
            MSG_ATTITUDE => self.attitudes.push((t, p.f32(12), p.f32(24))),
            MSG_GLOBAL_POSITION_INT => {
                self.global = Some(Global {
                    lat_e7: p.i32(4),
                    lon_e7: p.i32(8),
                    relative_alt_m: f64::from(p.i32(16)) * 1e-3,
                });
            }
            MSG_SYS_STATUS => {
                let armable = p.u32(8) & SENSOR_PREARM_CHECK != 0;
                if self.armable.last().is_none_or(|a| a.1 != armable) {
                    self.armable.push((t, armable));
                }
            }
            MSG_COMMAND_ACK => self.acks.push((t, p.u16(0), p.u8(2))),
            MSG_EXTENDED_SYS_STATE => {
                let state = p.u8(1);
                if self.landed.last().is_none_or(|l| l.1 != state) {
                    self.landed.push((t, state));
                }
            }
            MSG_STATUSTEXT => self.statustext(t, &p),
            _ => {}
        }
    }

    /// Joins chunked STATUSTEXT (id ≠ 0): a chunk shorter than 50 characters ends the text.
    fn statustext(&mut self, t: f64, p: &Payload) {
        let raw: [u8; 50] = p.bytes(1);
        let len = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
        let chunk = String::from_utf8_lossy(&raw[..len]).to_string();
        let done = len < raw.len();
        let id = p.u16(51);
        let text = if id == 0 {
            chunk
        } else {
            self.chunks.entry(id).or_default().push_str(&chunk);
            if !done {
                return;
            }
            self.chunks.remove(&id).unwrap_or_default()
        };
        self.texts.push((t, text.trim().to_string()));
    }

    fn mode(&self) -> Option<Mode> {
        self.modes.last().map(|m| m.mode)
    }

    /// What SYS_STATUS said of arming over [t0, t1]: "no", "yes", "no → yes", ... ("(no
    /// SYS_STATUS)" before the first one).
    fn armable_between(&self, t0: f64, t1: f64) -> String {
        let name = |a: bool| if a { "yes" } else { "no" };
        let mut seen: Vec<&str> = self
            .armable
            .iter()
            .rev()
            .find(|a| a.0 <= t0)
            .map(|a| name(a.1))
            .into_iter()
            .collect();
        for a in self.armable.iter().filter(|a| a.0 > t0 && a.0 <= t1) {
            seen.push(name(a.1));
        }
        if seen.is_empty() {
            "(no SYS_STATUS)".into()
        } else {
            seen.join(" → ")
        }
    }

    fn armed(&self) -> bool {
        self.modes.last().is_some_and(|m| m.armed)
    }

    fn position(&self) -> Option<Sample> {
        self.positions.last().copied()
    }

    fn position_at(&self, t: f64) -> Option<Sample> {
        self.positions.iter().rev().find(|s| s.t <= t).copied()
    }

    fn yaw(&self) -> f64 {
        self.attitudes.last().map_or(0.0, |a| a.1)
    }

    /// The first time after `after` the vehicle entered `mode` (from another).
    fn entered(&self, mode: Mode, after: f64) -> Option<f64> {
        self.modes
            .windows(2)
            .find(|w| w[1].t > after && w[1].mode == mode && w[0].mode != mode)
            .map(|w| w[1].t)
    }

    /// The first time after `after` the vehicle left `mode`, and into which.
    fn left(&self, mode: Mode, after: f64) -> Option<(f64, Mode)> {
        self.modes
            .iter()
            .find(|m| m.t > after && m.mode != mode)
            .map(|m| (m.t, m.mode))
    }

    fn disarmed_after(&self, after: f64) -> Option<f64> {
        self.modes
            .iter()
            .find(|m| m.t > after && !m.armed)
            .map(|m| m.t)
    }

    fn landed_after(&self, state: u8, after: f64) -> Option<f64> {
        self.landed
            .iter()
            .find(|l| l.0 > after && l.1 == state)
            .map(|l| l.0)
    }

    /// The modes entered in (t0, t1], in order (the 1 Hz heartbeat may miss a short one).
    fn modes_entered(&self, t0: f64, t1: f64) -> Vec<String> {
        let before = self
            .modes
            .iter()
            .rev()
            .find(|m| m.t <= t0)
            .map(|m| m.mode.name());
        let before_known = before.is_some();
        let mut names: Vec<String> = before.into_iter().collect();
        for m in self.modes.iter().filter(|m| m.t > t0 && m.t <= t1) {
            let name = m.mode.name();
            if names.last() != Some(&name) {
                names.push(name);
            }
        }
        let skip = usize::from(before_known);
        names.into_iter().skip(skip).collect()
    }

    /// Landed-state names from the one in force at `t0` through every change until `t1`.
    fn landed_between(&self, t0: f64, t1: f64) -> Vec<String> {
        let at_start = self.landed.iter().rev().find(|l| l.0 <= t0);
        let during = self.landed.iter().filter(|l| l.0 > t0 && l.0 <= t1);
        at_start
            .into_iter()
            .chain(during)
            .map(|l| landed_name(l.1))
            .collect()
    }

    /// The final answer to `command` sent at `sent`.
    fn ack_after(&self, command: u16, sent: f64) -> Option<u8> {
        self.acks
            .iter()
            .find(|a| a.0 >= sent && a.1 == command && a.2 != RESULT_IN_PROGRESS)
            .map(|a| a.2)
    }

    /// The texts received in [t0, t1], each once, joined (PX4's log-file notices left out).
    fn texts_between(&self, t0: f64, t1: f64) -> Option<String> {
        let mut texts: Vec<&str> = Vec::new();
        for (t, text) in &self.texts {
            let noise = text.starts_with("[logger]");
            if *t >= t0 && *t <= t1 && !noise && !texts.contains(&text.as_str()) {
                texts.push(text);
            }
        }
        (!texts.is_empty()).then(|| texts.join(" | "))
    }
}

/// The offboard client: one UDP socket, GCS heartbeats at 1 Hz and the current setpoint at
/// 20 Hz while it waits, and everything received recorded in its [`Trace`].
struct Link {
    socket: UdpSocket,
    peer: SocketAddr,
    seq: u8,
    start: Instant,
    next_heartbeat: Instant,
    setpoint: Option<MavMessage>,
    next_setpoint: Instant,
    trace: Trace,
}

impl Link {
    fn open() -> Link {
        let socket = UdpSocket::bind(LOCAL).unwrap_or_else(|e| panic!("binding {LOCAL}: {e}"));
        let now = Instant::now();
        Link {
            socket,
            peer: AUTOPILOT.parse().unwrap(),
            seq: 0,
            start: now,
            next_heartbeat: now,
            setpoint: None,
            next_setpoint: now,
            trace: Trace::default(),
        }
    }

    /// Waits for the vehicle's first heartbeat; the script's clock starts there.
    fn connect(&mut self, timeout: Duration) -> bool {
        let connected = self.wait_for(timeout, |t| !t.modes.is_empty()).is_some();
        // The clock starts at the first heartbeat, which stays as the mode at t = 0.
        self.start = Instant::now();
        let first = self.trace.modes.last().copied();
        self.trace = Trace::default();
        self.trace
            .modes
            .extend(first.map(|m| ModeChange { t: 0.0, ..m }));
        connected
    }

    /// Seconds since the script started.
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn send(&mut self, msg: &MavMessage) {
        self.seq = self.seq.wrapping_add(1);
        let header = MavHeader {
            system_id: u32::from(GCS_SYSTEM),
            component_id: GCS_COMPONENT,
            sequence: self.seq,
        };
        let mut buf = Vec::new();
        mavlink::write_v2_msg(&mut buf, header, msg).expect("encoding a frame");
        // A send to a port nobody listens on yet is not an error worth stopping for.
        let _ = self.socket.send_to(&buf, self.peer);
    }

    fn heartbeat(&mut self) {
        self.send(&MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: mav::MavType::MAV_TYPE_GCS,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: mav::MavModeFlag::empty(),
            system_status: mav::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    /// Streams `setpoint` at 20 Hz from now on (None: stop streaming).
    fn stream(&mut self, setpoint: Option<MavMessage>) {
        self.setpoint = setpoint;
        self.next_setpoint = Instant::now();
    }

    /// Receives (and keeps the heartbeat and setpoint going) until `deadline`.
    fn pump_until(&mut self, deadline: Instant) {
        let mut buf = [0u8; 65536];
        loop {
            let now = Instant::now();
            if now >= self.next_heartbeat {
                self.heartbeat();
                self.next_heartbeat = now + HEARTBEAT_PERIOD;
            }
            if now >= self.next_setpoint
                && let Some(sp) = self.setpoint.clone()
            {
                self.send(&sp);
                self.next_setpoint = now + SETPOINT_PERIOD;
            }
            if now >= deadline {
                return;
            }
            let mut wake = deadline.min(self.next_heartbeat);
            if self.setpoint.is_some() {
                wake = wake.min(self.next_setpoint);
            }
            let wait = wake
                .saturating_duration_since(now)
                .max(Duration::from_millis(1));
            self.socket.set_read_timeout(Some(wait)).unwrap();
            if let Ok((n, _)) = self.socket.recv_from(&mut buf) {
                self.receive(&buf[..n]);
            }
        }
    }

    /// Every frame in a datagram (PX4 packs several into one).
    fn receive(&mut self, datagram: &[u8]) {
        let t = self.now();
        let mut reader = MavlinkReader::new(datagram);
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            if raw.system_id() == u32::from(TARGET.0) {
                let component = raw.component_id();
                self.trace
                    .record(t, component, raw.message_id(), raw.payload());
            }
        }
    }

    fn wait(&mut self, d: Duration) {
        self.pump_until(Instant::now() + d);
    }

    /// Waits until `done` holds (checked every 20 ms): the time it did, None on timeout.
    fn wait_for(&mut self, timeout: Duration, done: impl Fn(&Trace) -> bool) -> Option<f64> {
        let deadline = Instant::now() + timeout;
        loop {
            if done(&self.trace) {
                return Some(self.now());
            }
            if Instant::now() >= deadline {
                return None;
            }
            self.wait(Duration::from_millis(20));
        }
    }

    /// Sends a COMMAND_LONG and waits for its final ACK: the result.
    fn command(&mut self, command: mav::MavCmd, params: [f32; 7]) -> Option<u8> {
        let id = command as u32 as u16;
        let sent = self.now();
        self.send(&MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: TARGET.0,
            target_component: TARGET.1,
            confirmation: 0,
        }));
        self.wait_for(ACK_TIMEOUT, |t| t.ack_after(id, sent).is_some());
        self.trace.ack_after(id, sent)
    }

    fn arm(&mut self, arm: bool) -> Option<u8> {
        let p1 = if arm { 1.0 } else { 0.0 };
        self.command(
            mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [p1, 0., 0., 0., 0., 0., 0.],
        )
    }

    fn set_mode(&mut self, mode: Mode) -> Option<u8> {
        self.command(mav::MavCmd::MAV_CMD_DO_SET_MODE, mode.command())
    }
}

/// SET_POSITION_TARGET_LOCAL_NED.
fn local_setpoint(
    frame: mav::MavFrame,
    mask: u16,
    p: [f64; 3],
    v: [f64; 3],
    yaw: f64,
    yaw_rate: f64,
) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: 0,
        x: p[0] as f32,
        y: p[1] as f32,
        z: p[2] as f32,
        vx: v[0] as f32,
        vy: v[1] as f32,
        vz: v[2] as f32,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: yaw as f32,
        yaw_rate: yaw_rate as f32,
        type_mask: mav::PositionTargetTypemask::from_bits_truncate(mask),
        target_system: TARGET.0,
        target_component: TARGET.1,
        coordinate_frame: frame,
    })
}

fn body_velocity(v: [f64; 3], yaw_rate: f64) -> MavMessage {
    local_setpoint(
        mav::MavFrame::MAV_FRAME_BODY_NED,
        MASK_VEL_YAWRATE,
        [0.0; 3],
        v,
        0.0,
        yaw_rate,
    )
}

/// SET_POSITION_TARGET_GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT: a position and a yaw.
fn global_setpoint(lat_e7: i32, lon_e7: i32, alt_m: f64, yaw: f64) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(mav::SET_POSITION_TARGET_GLOBAL_INT_DATA {
        time_boot_ms: 0,
        lat_int: lat_e7,
        lon_int: lon_e7,
        alt: alt_m as f32,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: yaw as f32,
        yaw_rate: 0.0,
        type_mask: mav::PositionTargetTypemask::from_bits_truncate(MASK_POS_YAW),
        target_system: TARGET.0,
        target_component: TARGET.1,
        coordinate_frame: mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    })
}

// ---------------------------------------------------------------------------------------------
// The script.

/// What a setpoint segment asked for, to score it by.
#[derive(Debug, Clone, Copy)]
enum Kind {
    /// Velocity straight up (NED z negative), m/s.
    Climb { speed: f64 },
    /// Horizontal body-frame velocity: direction from the heading (°) and speed.
    Body { direction_deg: f64, speed: f64 },
    /// Yaw rate, rad/s, no motion.
    Yaw { rate: f64 },
    /// A position target (local NED).
    Target { p: [f64; 3] },
}

#[derive(Debug, Clone)]
struct Segment {
    name: &'static str,
    kind: Kind,
    t0: f64,
    t1: f64,
    /// The heading at t0, rad.
    yaw0: f64,
}

/// One flight of the script: the trace and what each step found.
#[derive(Debug, Default)]
struct Flight {
    trace: Trace,
    /// Where the script had to deviate to go on (e.g. disarming after an ARM it expected
    /// refused).
    notes: Vec<String>,
    boot_arm: Option<u8>,
    boot_text: Option<String>,
    /// What SYS_STATUS said of arming from the boot ARM to 1.5 s after it.
    boot_armable: String,
    offboard_unstreamed: Option<u8>,
    /// The mode a second after that request.
    mode_after_offboard: Option<Mode>,
    arm_after_offboard: Option<u8>,
    arm_after_offboard_text: Option<String>,
    loiter_disarmed: Option<u8>,
    mode_after_loiter: Option<Mode>,
    ready_s: Option<f64>,
    takeoff_ack: Option<u8>,
    /// (command time, time AUTO.LOITER was entered, end of the settle).
    takeoff: Option<(f64, Option<f64>, f64)>,
    offboard_ack: Option<u8>,
    segments: Vec<Segment>,
    frame9_start: Option<f64>,
    frame9_text: Option<String>,
    /// When the vehicle left OFFBOARD after the valid setpoints stopped, and into which mode.
    failsafe: Option<(f64, Mode)>,
    failsafe_drift_m: Option<f64>,
    hold_ack: Option<u8>,
    land_ack: Option<u8>,
    /// (command time, ON_GROUND time, disarm time).
    land: Option<(f64, Option<f64>, Option<f64>)>,
}

fn fly(link: &mut Link) -> Flight {
    let mut f = Flight::default();
    boot(link, &mut f);
    refusals_while_disarmed(link, &mut f);
    wait_ready(link, &mut f);
    takeoff(link, &mut f);
    setpoint_forms(link, &mut f);
    stream_loss(link, &mut f);
    hold(link, &mut f);
    land(link, &mut f);
    f.trace = std::mem::take(&mut link.trace);
    f
}

/// An ARM the script expected refused was accepted: disarm, so that the rest runs as planned.
fn disarm_if_armed(link: &mut Link, f: &mut Flight, step: &str) {
    link.wait(Duration::from_millis(300));
    if link.trace.armed() {
        f.notes.push(format!("{step}: armed; disarmed to go on"));
        link.arm(false);
    }
}

/// 1. ARM straight after the first heartbeat (before the estimator is ready).
fn boot(link: &mut Link, f: &mut Flight) {
    let t = link.now();
    f.boot_arm = link.arm(true);
    link.wait(Duration::from_millis(1500));
    f.boot_text = link.trace.texts_between(t, link.now());
    f.boot_armable = link.trace.armable_between(t, link.now());
    disarm_if_armed(link, f, "1 boot ARM");
}

/// 2. OFFBOARD without a setpoint stream, ARM, AUTO.LOITER, all disarmed.
fn refusals_while_disarmed(link: &mut Link, f: &mut Flight) {
    f.offboard_unstreamed = link.set_mode(Mode::OFFBOARD);
    link.wait(Duration::from_millis(1200)); // a heartbeat or so
    f.mode_after_offboard = link.trace.mode();
    let t = link.now();
    f.arm_after_offboard = link.arm(true);
    link.wait(Duration::from_millis(500));
    f.arm_after_offboard_text = link.trace.texts_between(t, link.now());
    disarm_if_armed(link, f, "2 ARM after OFFBOARD");
    f.loiter_disarmed = link.set_mode(Mode::LOITER);
    link.wait(Duration::from_millis(1200));
    f.mode_after_loiter = link.trace.mode();
}

/// 3. ARM once a second until accepted (at most 30 s).
fn wait_ready(link: &mut Link, f: &mut Flight) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        let tried = Instant::now();
        if link.arm(true) == Some(0) {
            f.ready_s = Some(link.now());
            return;
        }
        link.pump_until(tried + Duration::from_secs(1));
    }
    f.notes.push("3 never ready to arm within 30 s".into());
}

/// 4. NAV_TAKEOFF (PX4: MIS_TAKEOFF_ALT), until AUTO.LOITER, then 3 s to settle.
fn takeoff(link: &mut Link, f: &mut Flight) {
    let t = link.now();
    f.takeoff_ack = link.command(mav::MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]);
    let mut loiter = None;
    if f.takeoff_ack == Some(0) {
        let entered = |tr: &Trace| tr.entered(Mode::LOITER, t);
        link.wait_for(Duration::from_secs(20), |tr| entered(tr).is_some());
        loiter = entered(&link.trace);
    }
    link.wait(Duration::from_secs(3));
    f.takeoff = Some((t, loiter, link.now()));
    if !link.trace.armed() {
        f.notes
            .push("4 disarmed after NAV_TAKEOFF; armed again to go on".into());
        link.arm(true);
    }
}

/// 5a–f: each setpoint form for a few seconds in OFFBOARD, entered once after 1 s of the first.
fn setpoint_forms(link: &mut Link, f: &mut Flight) {
    let yaw = link.trace.yaw();
    let climb = local_setpoint(
        mav::MavFrame::MAV_FRAME_LOCAL_NED,
        MASK_VEL_YAW,
        [0.0; 3],
        [0.0, 0.0, -1.0],
        yaw,
        0.0,
    );
    link.stream(Some(climb.clone()));
    link.wait(Duration::from_secs(1));
    f.offboard_ack = link.set_mode(Mode::OFFBOARD);

    let secs = Duration::from_secs;
    let climb_kind = Kind::Climb { speed: 1.0 };
    f.segments
        .push(segment(link, "5a climb", climb_kind, climb, secs(4)));
    let forward = Kind::Body {
        direction_deg: 0.0,
        speed: 1.0,
    };
    let sp = body_velocity([1.0, 0.0, 0.0], 0.0);
    f.segments
        .push(segment(link, "5b forward", forward, sp, secs(4)));
    let sideways = Kind::Body {
        direction_deg: 90.0,
        speed: 1.0,
    };
    let sp = body_velocity([0.0, 1.0, 0.0], 0.0);
    f.segments
        .push(segment(link, "5c sideways", sideways, sp, secs(4)));
    let sp = body_velocity([0.0; 3], 0.5);
    let yaw_kind = Kind::Yaw { rate: 0.5 };
    f.segments
        .push(segment(link, "5d yaw rate", yaw_kind, sp, secs(3)));

    let here = link.trace.position().map_or([0.0; 3], |s| s.p);
    let target = [here[0] + 2.0, here[1] + 1.0, here[2]];
    let sp = local_setpoint(
        mav::MavFrame::MAV_FRAME_LOCAL_NED,
        MASK_POS_YAW,
        target,
        [0.0; 3],
        link.trace.yaw(),
        0.0,
    );
    let kind = Kind::Target { p: target };
    f.segments
        .push(segment(link, "5e local position", kind, sp, secs(6)));

    let here = link.trace.position().map_or([0.0; 3], |s| s.p);
    let target = [here[0] - 2.0, here[1], here[2]];
    let sp = match link.trace.global {
        Some(g) => {
            let south_e7 = (2.0 / 6_378_137.0_f64).to_degrees() * 1e7;
            let lat = g.lat_e7 - south_e7.round() as i32;
            global_setpoint(lat, g.lon_e7, g.relative_alt_m, link.trace.yaw())
        }
        None => {
            f.notes
                .push("5f no GLOBAL_POSITION_INT: the global target was not sent".into());
            body_velocity([0.0; 3], 0.0)
        }
    };
    let kind = Kind::Target { p: target };
    f.segments
        .push(segment(link, "5f global position", kind, sp, secs(6)));
}

/// The hover before each setpoint form.
const SETTLE_BETWEEN_FORMS: Duration = Duration::from_secs(2);

/// One segment: streams `setpoint` for `duration` and records when.
fn segment(
    link: &mut Link,
    name: &'static str,
    kind: Kind,
    setpoint: MavMessage,
    duration: Duration,
) -> Segment {
    // Each form starts from a steady hover (2 s of zero velocity), so that it is measured
    // as a step response and not as the tail of the one before.
    link.stream(Some(body_velocity([0.0; 3], 0.0)));
    link.wait(SETTLE_BETWEEN_FORMS);
    let t0 = link.now();
    let yaw0 = link.trace.yaw();
    link.stream(Some(setpoint));
    link.wait(duration);
    Segment {
        name,
        kind,
        t0,
        t1: link.now(),
        yaw0,
    }
}

/// 5g: only BODY_OFFSET_NED setpoints (which PX4 rejects): its complaint, then the
/// offboard-loss failsafe (COM_OF_LOSS_T) and the drift in the 3 s after it.
fn stream_loss(link: &mut Link, f: &mut Flight) {
    let t0 = link.now();
    f.frame9_start = Some(t0);
    let frame9 = local_setpoint(
        mav::MavFrame::MAV_FRAME_BODY_OFFSET_NED,
        MASK_VEL_YAWRATE,
        [0.0; 3],
        [0.0; 3],
        0.0,
        0.0,
    );
    link.stream(Some(frame9));
    if link.trace.mode() != Some(Mode::OFFBOARD) {
        f.notes
            .push("5g not in OFFBOARD when the valid setpoints stopped".into());
        link.wait(Duration::from_secs(1));
        f.frame9_text = link.trace.texts_between(t0, link.now());
        link.stream(None);
        return;
    }
    link.wait_for(Duration::from_secs(6), |t| {
        t.left(Mode::OFFBOARD, t0).is_some()
    });
    f.failsafe = link.trace.left(Mode::OFFBOARD, t0);
    let before = link.trace.position();
    link.wait(Duration::from_secs(3));
    f.frame9_text = link.trace.texts_between(t0, link.now());
    if let (Some(_), Some(a), Some(b)) = (f.failsafe, before, link.trace.position()) {
        f.failsafe_drift_m = Some(norm(sub(b.p, a.p)));
    }
    link.stream(None);
}

/// 6. AUTO.LOITER, 2 s.
fn hold(link: &mut Link, f: &mut Flight) {
    f.hold_ack = link.set_mode(Mode::LOITER);
    link.wait(Duration::from_secs(2));
}

/// 7. NAV_LAND, until ON_GROUND (40 s) and the auto-disarm (10 s).
fn land(link: &mut Link, f: &mut Flight) {
    let t = link.now();
    let nan = f32::NAN;
    f.land_ack = link.command(
        mav::MavCmd::MAV_CMD_NAV_LAND,
        [0.0, 0.0, 0.0, nan, nan, nan, nan],
    );
    if f.land_ack != Some(0) {
        f.land = Some((t, None, None));
        return;
    }
    let ground = |tr: &Trace| tr.landed_after(LANDED_ON_GROUND, t);
    link.wait_for(Duration::from_secs(40), |tr| ground(tr).is_some());
    let disarm = |tr: &Trace| tr.disarmed_after(t);
    link.wait_for(Duration::from_secs(10), |tr| disarm(tr).is_some());
    f.land = Some((t, ground(&link.trace), disarm(&link.trace)));
}

// ---------------------------------------------------------------------------------------------
// Geometry.

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn wrap_deg(a: f64) -> f64 {
    let w = (a + 180.0).rem_euclid(360.0) - 180.0;
    if w == -180.0 { 180.0 } else { w }
}

/// The yaw change over [t0, t1], unwrapped, in degrees.
fn yaw_change_deg(trace: &Trace, t0: f64, t1: f64) -> f64 {
    let yaws: Vec<f64> = trace
        .attitudes
        .iter()
        .filter(|a| a.0 >= t0 && a.0 <= t1)
        .map(|a| a.1.to_degrees())
        .collect();
    yaws.windows(2).map(|w| wrap_deg(w[1] - w[0])).sum()
}

/// The mean heading over the last 2 s of a segment, degrees (unwrapped around its first).
fn mean_yaw_deg(trace: &Trace, s: &Segment) -> Option<f64> {
    let yaws: Vec<f64> = trace
        .attitudes
        .iter()
        .filter(|a| a.0 >= s.t1 - 2.0 && a.0 <= s.t1)
        .map(|a| a.1.to_degrees())
        .collect();
    let first = *yaws.first()?;
    let sum: f64 = yaws.iter().map(|y| wrap_deg(y - first)).sum();
    Some(first + sum / yaws.len() as f64)
}

/// The time from t0 until `reached` first held for a sample in [t0, t1].
fn first_time(
    samples: &[Sample],
    t0: f64,
    t1: f64,
    reached: impl Fn(&Sample) -> bool,
) -> Option<f64> {
    samples
        .iter()
        .filter(|s| s.t >= t0 && s.t <= t1)
        .find(|s| reached(s))
        .map(|s| s.t - t0)
}

/// The mean velocity reported in the last 2 s of a segment (NED, m/s).
fn mean_velocity(samples: &[Sample], s: &Segment) -> Option<[f64; 3]> {
    let last: Vec<[f64; 3]> = samples
        .iter()
        .filter(|x| x.t >= s.t1 - 2.0 && x.t <= s.t1)
        .map(|x| x.v)
        .collect();
    let n = last.len() as f64;
    (!last.is_empty()).then(|| {
        let sum = last
            .iter()
            .fold([0.0; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]]);
        [sum[0] / n, sum[1] / n, sum[2] / n]
    })
}

/// Settling: the time from t0 after which the position stays within 10 % of the final
/// displacement (at least 5 cm) of where it ends.
fn settling_s(samples: &[Sample], t0: f64, t1: f64, start: [f64; 3]) -> Option<f64> {
    let within: Vec<&Sample> = samples.iter().filter(|s| s.t >= t0 && s.t <= t1).collect();
    let end = within.last()?.p;
    let band = (0.1 * norm(sub(end, start))).max(0.05);
    let last_out = within.iter().rposition(|s| norm(sub(s.p, end)) > band);
    let settled = match last_out {
        None => within.first()?,
        Some(i) => within.get(i + 1)?,
    };
    Some(settled.t - t0)
}

// ---------------------------------------------------------------------------------------------
// Metrics and comparison.

#[derive(Debug, Clone, Copy)]
enum Tol {
    /// Equal.
    Exact,
    /// Within `rel` of PX4's value, at least `floor`.
    Rel { rel: f64, floor: f64 },
    /// Within `deg` (directions, degrees).
    Angle { deg: f64 },
    /// Shown, not compared.
    Info,
}

#[derive(Debug, Clone, PartialEq)]
enum Val {
    Num(f64),
    Text(String),
    /// The run never got there (no ACK, never settled, …).
    Missing(String),
}

impl Val {
    fn show(&self) -> String {
        match self {
            Val::Num(x) => format!("{x:.2}"),
            Val::Text(s) => s.clone(),
            Val::Missing(why) => format!("({why})"),
        }
    }
}

#[derive(Debug, Clone)]
struct Metric {
    key: String,
    val: Val,
    tol: Tol,
}

#[derive(Default)]
struct Metrics(Vec<Metric>);

impl Metrics {
    fn push(&mut self, key: &str, val: Val, tol: Tol) {
        self.0.push(Metric {
            key: key.into(),
            val,
            tol,
        });
    }
    fn num(&mut self, key: &str, x: Option<f64>, missing: &str, tol: Tol) {
        let val = x.map_or_else(|| Val::Missing(missing.into()), Val::Num);
        self.push(key, val, tol);
    }
    fn text(&mut self, key: &str, s: impl Into<String>, tol: Tol) {
        self.push(key, Val::Text(s.into()), tol);
    }
    fn ack(&mut self, key: &str, result: Option<u8>) {
        self.text(key, result_name(result), Tol::Exact);
    }
}

fn metrics(f: &Flight) -> Vec<Metric> {
    let mut m = Metrics::default();
    let tr = &f.trace;
    m.ack("1 boot: ARM ack", f.boot_arm);
    m.text(
        "1 boot: STATUSTEXT",
        f.boot_text.clone().unwrap_or_else(|| "(none)".into()),
        Tol::Info,
    );
    m.ack(
        "2 disarmed: OFFBOARD, no stream, ack",
        f.offboard_unstreamed,
    );
    let mode = f
        .mode_after_offboard
        .map_or("(no heartbeat)".into(), Mode::name);
    m.text("2 disarmed: mode 1 s after OFFBOARD", mode, Tol::Exact);
    m.ack("2 disarmed: ARM after it, ack", f.arm_after_offboard);
    let text = f.arm_after_offboard_text.clone();
    m.text(
        "2 disarmed: ARM STATUSTEXT",
        text.unwrap_or_else(|| "(none)".into()),
        Tol::Info,
    );
    m.ack("2 disarmed: AUTO.LOITER ack", f.loiter_disarmed);
    let mode = f
        .mode_after_loiter
        .map_or("(no heartbeat)".into(), Mode::name);
    m.text("2 disarmed: mode 1 s after AUTO.LOITER", mode, Tol::Exact);
    m.num("3 ready: ARM accepted at (s)", f.ready_s, "never", READY);
    // The health a client reads (MAVSDK's is_armable) agrees with the arming check: not
    // armable while the ARM is refused, armable once it is accepted (SYS_STATUS comes about
    // once a second, hence the 1.5 s). Real PX4 here became armable 3.7 s and 4.0 s into the
    // script (two runs, 2026-12-25); the boot ARM goes at about 0.6 s.
    m.text(
        "1 boot: SYS_STATUS armable, boot ARM to 1.5 s after",
        f.boot_armable.clone(),
        Tol::Exact,
    );
    m.text(
        "3 ready: SYS_STATUS armable 1.5 s after the accepted ARM",
        f.ready_s.map_or("never".into(), |t| {
            let said = tr.armable_between(t, t + 1.5);
            said.rsplit(" → ").next().unwrap_or_default().to_string()
        }),
        Tol::Exact,
    );
    let armable_from = tr.armable.iter().find(|a| a.1).map(|a| a.0);
    m.num(
        "3 ready: SYS_STATUS armable from (s)",
        armable_from,
        "never",
        Tol::Info,
    );
    takeoff_metrics(&mut m, f);
    m.ack("5 OFFBOARD ack", f.offboard_ack);
    for s in &f.segments {
        segment_metrics(&mut m, tr, s);
    }
    loss_metrics(&mut m, f);
    m.ack("6 hold: AUTO.LOITER ack", f.hold_ack);
    landing_metrics(&mut m, f);
    m.0
}

fn takeoff_metrics(m: &mut Metrics, f: &Flight) {
    let tr = &f.trace;
    m.ack("4 takeoff: NAV_TAKEOFF ack", f.takeoff_ack);
    let Some((t, loiter, settled)) = f.takeoff else {
        return;
    };
    m.text(
        "4 takeoff: modes after NAV_TAKEOFF",
        tr.modes_entered(t, settled).join(" → "),
        Tol::Exact,
    );
    m.text(
        "4 takeoff: landed states",
        tr.landed_between(t, settled).join(" → "),
        Tol::Exact,
    );
    let z0 = tr.position_at(t).map(|s| s.p[2]);
    let height = |at: f64| Some(z0? - tr.position_at(at)?.p[2]);
    m.num(
        "4 takeoff: time to AUTO.LOITER (s)",
        loiter.map(|l| l - t),
        "never",
        TIME,
    );
    m.num(
        "4 takeoff: height at AUTO.LOITER (m)",
        loiter.and_then(height),
        "never",
        DISTANCE,
    );
    m.num(
        "4 takeoff: height 3 s later (m)",
        height(settled),
        "no position",
        DISTANCE,
    );
}

fn segment_metrics(m: &mut Metrics, tr: &Trace, s: &Segment) {
    let key = |what: &str| format!("{}: {what}", s.name);
    let (Some(a), Some(b)) = (tr.position_at(s.t0), tr.position_at(s.t1)) else {
        m.push(
            &key("displacement"),
            Val::Missing("no position".into()),
            DISTANCE,
        );
        return;
    };
    let d = sub(b.p, a.p);
    let horizontal = d[0].hypot(d[1]);
    let azimuth = d[1].atan2(d[0]).to_degrees();
    let yaw = yaw_change_deg(tr, s.t0, s.t1);
    // The rise time to 80 % of the speed the segment settles at (its last 2 s): SIH's drag
    // leaves a slow creep after the first rise (PX4's integrator and hover-thrust estimator
    // work it off), so a 90 % mark lands somewhere in the creep.
    let speed_time = |dir: [f64; 3], _commanded: f64| {
        let final_speed = mean_velocity(&tr.positions, s)
            .map(|v| v[0] * dir[0] + v[1] * dir[1] + v[2] * dir[2])?;
        first_time(&tr.positions, s.t0, s.t1, |x| {
            x.v[0] * dir[0] + x.v[1] * dir[1] + x.v[2] * dir[2] >= 0.8 * final_speed
        })
    };
    match s.kind {
        Kind::Climb { speed } => {
            m.num(&key("height gained (m)"), Some(-d[2]), "", DISTANCE);
            m.text(
                &key("direction"),
                if d[2] < 0.0 { "up" } else { "down" },
                Tol::Exact,
            );
            let t90 = speed_time([0.0, 0.0, -1.0], speed);
            m.num(&key("time to 80 % of final speed (s)"), t90, "never", TIME);
            let v = mean_velocity(&tr.positions, s).map(|v| -v[2]);
            m.num(&key("speed, last 2 s (m/s)"), v, "no position", SPEED);
            // Shown, not compared: with no horizontal velocity asked for, what moves is PX4's
            // position estimate (0.4–0.8 m in SIH), not a control response.
            m.num(
                &key("horizontal drift (m)"),
                Some(horizontal),
                "",
                Tol::Info,
            );
            m.num(&key("yaw change (°)"), Some(yaw), "", YAW);
        }
        Kind::Body {
            direction_deg,
            speed,
        } => {
            m.num(&key("distance (m)"), Some(norm(d)), "", DISTANCE);
            // The displacement's direction is shown, not compared: PX4 SIH's position
            // estimate wanders up to ~1 m in 2 s against its own velocity estimate (seen in
            // every run), so the velocity's direction below is the compared one.
            let heading = wrap_deg(azimuth - s.yaw0.to_degrees());
            m.push(
                &key("displacement direction from heading (°)"),
                Val::Num(heading),
                Tol::Info,
            );
            let az = (s.yaw0.to_degrees() + direction_deg).to_radians();
            let dir = [az.cos(), az.sin(), 0.0];
            let t90 = speed_time(dir, speed);
            m.num(&key("time to 80 % of final speed (s)"), t90, "never", TIME);
            let v = mean_velocity(&tr.positions, s);
            let along = v.map(|v| v[0] * dir[0] + v[1] * dir[1]);
            m.num(&key("speed, last 2 s (m/s)"), along, "no position", SPEED);
            // Against the heading of the same 2 s. SIH's heading creeps while it flies (no
            // heading hold), and PX4's velocity does not follow all of the creep: the range
            // in PX4_RANGE.
            let yaw_now = mean_yaw_deg(tr, s).unwrap_or(s.yaw0.to_degrees());
            let v_heading = v.map(|v| wrap_deg(v[1].atan2(v[0]).to_degrees() - yaw_now));
            let k = key("velocity direction, last 2 s (° from heading)");
            m.num(&k, v_heading, "no position", DIRECTION);
            m.num(&key("height change (m)"), Some(-d[2]), "", DISTANCE);
            m.num(&key("yaw change (°)"), Some(yaw), "", YAW_CREEP);
        }
        Kind::Yaw { rate } => {
            m.num(&key("yaw change (°)"), Some(yaw), "", YAW);
            let t90 = tr
                .attitudes
                .iter()
                .filter(|x| x.0 >= s.t0 && x.0 <= s.t1)
                .find(|x| x.2 >= 0.9 * rate)
                .map(|x| x.0 - s.t0);
            m.num(&key("time to 90 % yaw rate (s)"), t90, "never", TIME);
            // Shown, not compared: with no velocity asked for, PX4 SIH's position estimate
            // moves about a metre while the heading turns (0.96–1.38 m in eight runs),
            // which is EKF2's heading fusion, not a control response.
            m.num(&key("drift (m)"), Some(norm(d)), "", Tol::Info);
        }
        Kind::Target { p } => {
            m.num(&key("distance (m)"), Some(norm(d)), "", DISTANCE);
            m.push(
                &key("direction (° from north)"),
                Val::Num(azimuth),
                DIRECTION,
            );
            // Rise time (90 % of the way to the target, first reached): PX4's wandering estimate
            // keeps it from "staying within 10 %" for long, which made a settling time
            // measure the estimator's noise.
            // Horizontally: PX4 reads a GLOBAL_RELATIVE_ALT_INT altitude against its EKF
            // origin, not home (1–2 m apart after a flight), so its global target's height is off.
            let to_target = [p[0] - a.p[0], p[1] - a.p[1]];
            let way2 = to_target[0] * to_target[0] + to_target[1] * to_target[1];
            let t90 = first_time(&tr.positions, s.t0, s.t1, |x| {
                let done = (x.p[0] - a.p[0]) * to_target[0] + (x.p[1] - a.p[1]) * to_target[1];
                done >= 0.9 * way2
            });
            // A global target's rise time is shown, not compared: PX4 reads the relative
            // altitude against its EKF origin rather than home, so it also climbs or sinks
            // 1–2 m on the way and covers the last half metre slowly (3.1–5.5 s against
            // 2.7–3.0 s for the same move as a local target).
            let rise_tol = if matches!(s.name, "5f global position") {
                Tol::Info
            } else {
                TIME
            };
            m.num(&key("time to 90 % of the way (s)"), t90, "never", rise_tol);
            let settle = settling_s(&tr.positions, s.t0, s.t1, a.p);
            m.num(&key("settling time (s)"), settle, "never", Tol::Info);
            m.num(
                &key("error to target (m)"),
                Some(norm(sub(b.p, p))),
                "",
                TARGET_ERROR,
            );
            m.num(&key("yaw change (°)"), Some(yaw), "", YAW);
        }
    }
}

fn loss_metrics(m: &mut Metrics, f: &Flight) {
    let text = f.frame9_text.clone().unwrap_or_else(|| "(none)".into());
    m.text("5g frame 9: STATUSTEXT", text, Tol::Info);
    let Some(t0) = f.frame9_start else {
        return;
    };
    // Timed by "Failsafe activated" (sent the moment it happens), not by the 1 Hz heartbeat,
    // whose phase would decide the figure; the heartbeat's time is shown.
    let failsafe_text = f
        .trace
        .texts
        .iter()
        .find(|(t, text)| *t >= t0 && text.starts_with("Failsafe activated"))
        .map(|(t, _)| t - t0);
    m.num(
        "5g stream loss: \"Failsafe activated\" after (s)",
        failsafe_text,
        "never",
        TIME,
    );
    let after = f.failsafe.map(|(t, _)| t - t0);
    m.num(
        "5g stream loss: heartbeat left OFFBOARD after (s)",
        after,
        "stayed",
        Tol::Info,
    );
    let mode = f
        .failsafe
        .map_or("(stayed in OFFBOARD)".into(), |(_, m)| m.name());
    m.text("5g stream loss: into mode", mode, Tol::Exact);
    m.num(
        "5g stream loss: drift in 3 s (m)",
        f.failsafe_drift_m,
        "no failsafe",
        DISTANCE,
    );
}

fn landing_metrics(m: &mut Metrics, f: &Flight) {
    m.ack("7 land: NAV_LAND ack", f.land_ack);
    let Some((t, ground, disarm)) = f.land else {
        return;
    };
    let end = disarm.or(ground).unwrap_or(t + 50.0);
    m.text(
        "7 land: landed states",
        f.trace.landed_between(t, end).join(" → "),
        Tol::Exact,
    );
    m.num(
        "7 land: time to ON_GROUND (s)",
        ground.map(|g| g - t),
        "never",
        TIME,
    );
    let disarm_after = ground.zip(disarm).map(|(g, d)| d - g);
    m.num(
        "7 land: disarmed after ON_GROUND (s)",
        disarm_after,
        "never",
        TIME,
    );
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    Pass,
    Fail,
    Info,
}

/// One compared metric: PX4's value (over its runs), the simulator's, the tolerance applied.
#[derive(Debug, Clone)]
struct Row {
    key: String,
    px4: String,
    sim: String,
    tol: String,
    verdict: Verdict,
}

/// PX4's figure for one metric over its runs.
struct Reference {
    vals: Vec<Val>,
    tol: Tol,
}

impl Reference {
    fn nums(&self) -> Option<Vec<f64>> {
        self.vals
            .iter()
            .map(|v| match v {
                Val::Num(x) => Some(*x),
                _ => None,
            })
            .collect()
    }

    /// Mean (circular for angles) and spread (max − min; for angles, the widest deviation
    /// from the mean, twice).
    fn centre_and_spread(&self) -> Option<(f64, f64)> {
        let xs = self.nums()?;
        let n = xs.len() as f64;
        if let Tol::Angle { .. } = self.tol {
            let (s, c) = xs.iter().fold((0.0, 0.0), |(s, c), x| {
                (s + x.to_radians().sin(), c + x.to_radians().cos())
            });
            let mean = s.atan2(c).to_degrees();
            let dev = xs
                .iter()
                .map(|x| wrap_deg(x - mean).abs())
                .fold(0.0, f64::max);
            return Some((mean, 2.0 * dev));
        }
        let mean = xs.iter().sum::<f64>() / n;
        let (lo, hi) = xs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(*x), hi.max(*x))
            });
        Some((mean, hi - lo))
    }
}

fn compare(key: &str, reference: &Reference, sim: Option<&Val>) -> Row {
    let sim_val = sim.cloned().unwrap_or(Val::Missing("not reached".into()));
    let first = &reference.vals[0];
    let all_equal = reference.vals.iter().all(|v| v == first);
    let row = |px4: String, tol: String, verdict| Row {
        key: key.into(),
        px4,
        sim: sim_val.show(),
        tol,
        verdict,
    };
    let shown_px4 = || {
        let mut shown: Vec<String> = reference.vals.iter().map(Val::show).collect();
        shown.dedup();
        shown.join(" / ")
    };
    match reference.tol {
        Tol::Info => row(shown_px4(), "—".into(), Verdict::Info),
        Tol::Exact if !all_equal => row(shown_px4(), "PX4 varies".into(), Verdict::Info),
        Tol::Exact => {
            let ok = &sim_val == first;
            row(
                first.show(),
                "equal".into(),
                if ok { Verdict::Pass } else { Verdict::Fail },
            )
        }
        Tol::Rel { rel, floor } => {
            let Some((mean, spread)) = reference.centre_and_spread() else {
                let ok = all_equal && &sim_val == first;
                return row(
                    shown_px4(),
                    "equal".into(),
                    if ok { Verdict::Pass } else { Verdict::Fail },
                );
            };
            let tol = (rel * mean.abs()).max(floor).max(spread);
            let range = observed_range(key);
            let ok = matches!(sim_val, Val::Num(x) if (x - mean).abs() <= tol
            || range.is_some_and(|r| {
                near_range(x, r, (rel * r.0.abs().max(r.1.abs())).max(floor))
            }));
            let verdict = if ok { Verdict::Pass } else { Verdict::Fail };
            let tol_text = match range {
                Some((lo, hi)) => format!("±{tol:.2} or {lo:.2}–{hi:.2}"),
                None => format!("±{tol:.2}"),
            };
            row(format!("{mean:.2}"), tol_text, verdict)
        }
        Tol::Angle { deg } => {
            let Some((mean, spread)) = reference.centre_and_spread() else {
                return row(shown_px4(), "equal".into(), Verdict::Fail);
            };
            let tol = deg.max(spread);
            let range = observed_range(key);
            let ok = matches!(sim_val, Val::Num(x) if wrap_deg(x - mean).abs() <= tol
                || range.is_some_and(|r| near_range(x, r, deg)));
            let verdict = if ok { Verdict::Pass } else { Verdict::Fail };
            let tol_text = match range {
                Some((lo, hi)) => format!("±{tol:.1}° or {lo:.1}–{hi:.1}°"),
                None => format!("±{tol:.1}°"),
            };
            row(format!("{mean:.1}"), tol_text, verdict)
        }
    }
}

/// PX4's runs, metric by metric, in the order they were recorded.
fn references(px4: &[Vec<Metric>]) -> Vec<(String, Reference)> {
    let mut out: Vec<(String, Reference)> = Vec::new();
    for run in px4 {
        for metric in run {
            match out.iter_mut().find(|(k, _)| *k == metric.key) {
                Some((_, r)) => r.vals.push(metric.val.clone()),
                None => out.push((
                    metric.key.clone(),
                    Reference {
                        vals: vec![metric.val.clone()],
                        tol: metric.tol,
                    },
                )),
            }
        }
    }
    // A metric a run never reached counts as missing in that run.
    for (_, r) in &mut out {
        while r.vals.len() < px4.len() {
            r.vals.push(Val::Missing("not reached".into()));
        }
    }
    out
}

fn rows(px4: &[Vec<Metric>], sim: &[Metric]) -> Vec<Row> {
    references(px4)
        .iter()
        .map(|(key, r)| {
            let s = sim.iter().find(|m| m.key == *key).map(|m| &m.val);
            compare(key, r, s)
        })
        .collect()
}

fn table(rows: &[Row]) -> String {
    let header = [
        "step / metric",
        "real PX4",
        "simulated",
        "tolerance",
        "verdict",
    ];
    let cells: Vec<[String; 5]> = rows
        .iter()
        .map(|r| {
            let verdict = match r.verdict {
                Verdict::Pass => "ok",
                Verdict::Fail => "FAIL",
                Verdict::Info => "info",
            };
            [
                r.key.clone(),
                r.px4.clone(),
                r.sim.clone(),
                r.tol.clone(),
                verdict.into(),
            ]
        })
        .collect();
    let mut widths = header.map(|h| h.chars().count());
    for c in &cells {
        for (w, cell) in widths.iter_mut().zip(c) {
            *w = (*w).max(cell.chars().count()).min(60);
        }
    }
    let line = |c: &[String]| {
        let mut s = String::new();
        for (cell, w) in c.iter().zip(widths) {
            let _ = write!(s, "| {cell:<w$} ");
        }
        s.push_str("|\n");
        s
    };
    let mut out = line(&header.map(String::from));
    out.push_str(&line(&widths.map(|w| "-".repeat(w))));
    for c in &cells {
        out.push_str(&line(c));
    }
    out
}

/// PX4's run-to-run spread, for writing the tolerances.
fn spread_table(px4: &[Vec<Metric>]) -> String {
    let mut out = String::from("| metric | min | max | spread | runs |\n|---|---|---|---|---|\n");
    for (key, r) in references(px4) {
        let runs: Vec<String> = r.vals.iter().map(Val::show).collect();
        let (lo, hi, spread) = match (r.nums(), r.centre_and_spread()) {
            (Some(xs), Some((_, spread))) => {
                let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (
                    format!("{lo:.2}"),
                    format!("{hi:.2}"),
                    format!("{spread:.2}"),
                )
            }
            _ => ("".into(), "".into(), "".into()),
        };
        let _ = writeln!(
            out,
            "| {key} | {lo} | {hi} | {spread} | {} |",
            runs.join(" / ")
        );
    }
    out
}

/// Per-segment start/end positions and headings, and the notes, of one flight.
fn describe(name: &str, f: &Flight) -> String {
    let mut out = format!(
        "{name}: {} positions, {} mode changes\n",
        f.trace.positions.len(),
        f.trace.modes.len()
    );
    for s in &f.segments {
        let a = f.trace.position_at(s.t0).map_or([f64::NAN; 3], |x| x.p);
        let b = f.trace.position_at(s.t1).map_or([f64::NAN; 3], |x| x.p);
        let _ = writeln!(
            out,
            "  {:<20} t {:6.1}–{:6.1} s  NED ({:6.2}, {:6.2}, {:6.2}) → ({:6.2}, {:6.2}, {:6.2})  yaw {:6.1}°",
            s.name,
            s.t0,
            s.t1,
            a[0],
            a[1],
            a[2],
            b[0],
            b[1],
            b[2],
            s.yaw0.to_degrees()
        );
    }
    let modes: Vec<String> = f
        .trace
        .modes
        .iter()
        .map(|m| {
            format!(
                "{:.1} {}{}",
                m.t,
                m.mode.name(),
                if m.armed { "" } else { " (disarmed)" }
            )
        })
        .collect();
    let _ = writeln!(out, "  modes: {}", modes.join(", "));
    for n in &f.notes {
        let _ = writeln!(out, "  note: {n}");
    }
    out
}

fn write_track(path: &Path, f: &Flight) {
    let mut csv = String::from("t_s,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps\n");
    for s in &f.trace.positions {
        let _ = writeln!(
            csv,
            "{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
            s.t, s.p[0], s.p[1], s.p[2], s.v[0], s.v[1], s.v[2]
        );
    }
    std::fs::write(path, csv).unwrap();
}

// ---------------------------------------------------------------------------------------------
// The two targets as processes.

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A process in its own process group, killed with the whole group when dropped (PX4 leaves
/// a child behind otherwise).
struct Proc {
    name: String,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn spawn(name: &str, mut command: Command, dir: &Path) -> Proc {
        let log = dir.join(format!("{name}.log"));
        command
            .stdin(Stdio::null())
            .stdout(File::create(dir.join(format!("{name}.out"))).unwrap())
            .stderr(File::create(&log).unwrap())
            .process_group(0);
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.into(),
            child,
            log,
        }
    }

    fn signal_group(&self, signal: i32) -> bool {
        // SAFETY: kill(2) on our own child's process group.
        unsafe { libc::kill(-(self.child.id() as i32), signal) == 0 }
    }

    /// SIGTERM to the group, SIGKILL after 5 s; true when nothing of the group is left.
    fn stop(&mut self) -> bool {
        self.signal_group(libc::SIGTERM);
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(5) {
            if self.child.try_wait().ok().flatten().is_some() && !self.signal_group(0) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.signal_group(libc::SIGKILL);
        let _ = self.child.wait();
        std::thread::sleep(Duration::from_millis(200));
        !self.signal_group(0)
    }

    fn log_tail(&self) -> String {
        let log = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = log.lines().collect();
        lines[lines.len().saturating_sub(30)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if !self.stop() {
            eprintln!("{}: processes left in its group after SIGKILL", self.name);
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Target {
    Px4,
    Sim,
}

impl Target {
    fn start(self, run: &Path, dir: &Path, name: &str) -> Proc {
        match self {
            Target::Px4 => {
                let tmp = dir.join(format!("{name}-tmp"));
                std::fs::create_dir_all(&tmp).unwrap();
                let mut c = Command::new(repo().join("scripts/px4-sitl"));
                c.env("TOUCHDOWN_PX4_SITL", run).env("TMPDIR", &tmp);
                Proc::spawn(name, c, dir)
            }
            Target::Sim => {
                let config = dir.join(format!("{name}.toml"));
                std::fs::write(&config, sim_config()).unwrap();
                let mut c = Command::new(env!("CARGO_BIN_EXE_touchdown"));
                c.args(["--log-level", "info", "sim", "--sitl", "--config"])
                    .arg(&config)
                    .args(["--timeout", "300", "--json", "--no-log"])
                    .current_dir(repo());
                Proc::spawn(name, c, dir)
            }
        }
    }

    fn connect_timeout(self) -> Duration {
        match self {
            Target::Px4 => Duration::from_secs(60),
            Target::Sim => Duration::from_secs(30),
        }
    }
}

/// The simulated PX4 on the ground, heading north, for longer than the script flies; its own
/// iceoryx2 namespace.
/// The simulated PX4 with SIH's airframe and that build's parameters
/// (`configs/px4-sih.toml`, on the ground), on a bus of its own.
fn sim_config() -> String {
    let sih =
        std::fs::read_to_string(repo().join("configs/px4-sih.toml")).expect("configs/px4-sih.toml");
    format!(
        "{sih}\n[sitl]\nbus_prefix = \"tdconformance{}\"\n",
        std::process::id()
    )
}

/// One flight of the script against a freshly started target.
fn run_once(target: Target, run: &Path, dir: &Path, name: &str) -> Flight {
    let mut link = Link::open();
    let mut proc = target.start(run, dir, name);
    let started = Instant::now();
    assert!(
        link.connect(target.connect_timeout()),
        "{name}: no heartbeat on {LOCAL} within {:?}; its log:\n{}",
        target.connect_timeout(),
        proc.log_tail()
    );
    let connected = started.elapsed();
    let flight = fly(&mut link);
    drop(link);
    let clean = proc.stop();
    println!(
        "{name}: heartbeat after {:.1} s, script {:.1} s{}",
        connected.as_secs_f64(),
        flight.trace.positions.last().map_or(0.0, |s| s.t),
        if clean { "" } else { "; PROCESSES LEFT BEHIND" }
    );
    assert!(clean, "{name} left processes running");
    flight
}

fn no_px4_left() {
    let out = Command::new("pgrep").args(["-f", "bin/px4"]).output();
    if let Ok(out) = out {
        let left = String::from_utf8_lossy(&out.stdout);
        assert!(left.trim().is_empty(), "PX4 processes left running: {left}");
    }
}

/// Moves the calling thread (and the processes it starts) into a network namespace of its
/// own with the loopback up, so that two targets can both use PX4's ports at once.
fn enter_own_network_namespace() -> Result<(), String> {
    // SAFETY: unshare only changes the calling thread's namespaces.
    if unsafe { libc::unshare(libc::CLONE_NEWNET) } != 0 {
        return Err(format!("unshare: {}", std::io::Error::last_os_error()));
    }
    let up = Command::new("ip")
        .args(["link", "set", "lo", "up"])
        .status()
        .map_err(|e| format!("ip link set lo up: {e}"))?;
    if !up.success() {
        return Err(format!("ip link set lo up: {up}"));
    }
    Ok(())
}

#[test]
fn the_simulated_px4_flies_the_offboard_script_like_real_px4() {
    let Some(run) = std::env::var_os("TOUCHDOWN_PX4_SITL").map(PathBuf::from) else {
        eprintln!("TOUCHDOWN_PX4_SITL is not set: skipping the conformance run against real PX4");
        return;
    };
    assert!(
        run.is_file(),
        "TOUCHDOWN_PX4_SITL={} is not a file",
        run.display()
    );
    let runs: usize = std::env::var("TOUCHDOWN_CONFORMANCE_PX4_RUNS")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(1)
        .max(1);
    let tmp = tempfile::tempdir().unwrap();
    let dir = match std::env::var_os("TOUCHDOWN_CONFORMANCE_OUT") {
        Some(d) => PathBuf::from(d),
        None => tmp.path().to_path_buf(),
    };
    std::fs::create_dir_all(&dir).unwrap();

    let fly_px4 = |run: &Path, dir: &Path| {
        let mut px4 = Vec::new();
        for i in 1..=runs {
            let name = format!("px4-{i}");
            let flight = run_once(Target::Px4, run, dir, &name);
            no_px4_left();
            print!("{}", describe(&name, &flight));
            write_track(&dir.join(format!("{name}.csv")), &flight);
            px4.push(metrics(&flight));
        }
        px4
    };
    let fly_sim = |run: &Path, dir: &Path| {
        let flight = run_once(Target::Sim, run, dir, "sim");
        print!("{}", describe("sim", &flight));
        write_track(&dir.join("sim.csv"), &flight);
        metrics(&flight)
    };
    // One after the other, never side by side: PX4 SITL runs in real time without lockstep,
    // and on two cores a simulator rendering beside it starves it into flying worse (seen:
    // half the sideways distance, twice the landing time). In a network namespace of the
    // test's own when it may make one (root), so that nothing else on the machine shares
    // PX4's ports.
    let isolated = std::thread::scope(|scope| {
        scope
            .spawn(|| {
                let isolated = enter_own_network_namespace();
                if let Err(e) = &isolated {
                    println!("flying on the host network ({e})");
                }
                (fly_px4(&run, &dir), fly_sim(&run, &dir))
            })
            .join()
            .expect("the flights")
    });
    let (px4, sim) = isolated;

    if runs > 1 {
        println!("\nreal PX4 over {runs} runs:\n{}", spread_table(&px4));
    }
    let rows = rows(&px4, &sim);
    let table = table(&rows);
    let count = |v| rows.iter().filter(|r| r.verdict == v).count();
    let failed = count(Verdict::Fail);
    println!("\n{table}");
    println!(
        "conformance: {} rows, {} ok, {failed} failed, {} info (PX4 runs: {runs}; logs in {})",
        rows.len(),
        count(Verdict::Pass),
        count(Verdict::Info),
        dir.display()
    );
    let failing: Vec<&str> = rows
        .iter()
        .filter(|r| r.verdict == Verdict::Fail)
        .map(|r| r.key.as_str())
        .collect();
    assert!(
        failing.is_empty(),
        "the simulated PX4 differs from real PX4 in {failed} rows: {failing:#?}\n{table}"
    );
}
