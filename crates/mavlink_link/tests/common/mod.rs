//! Test helpers: a minimal vehicle over a real UDP socket, written with the mavlink crate
//! (not with our receive path), and a frame decoder for what the link sends.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink_link::mavlink::dialects::common::{
    COMMAND_ACK_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult,
    MavState, MavType,
};
use mavlink_link::mavlink::{MavHeader, MavlinkReader};
use mavlink_link::{Encoder, LinkConfig, LinkEvent};

pub const PX4: u8 = 12;
pub const ARDUPILOT: u8 = 3;

/// Every frame in a datagram, decoded by the mavlink crate.
pub fn decode_all(datagram: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut reader = MavlinkReader::new(datagram);
    let mut out = Vec::new();
    while let Ok(m) = reader.read_any_message::<MavMessage>() {
        out.push(m);
    }
    out
}

/// A link config for tests: udpin on an ephemeral loopback port, short timeouts.
pub fn test_config() -> LinkConfig {
    LinkConfig {
        url: "udpin:127.0.0.1:0".into(),
        heartbeat_rate_hz: 10.0,
        link_timeout_s: 0.3,
        command_timeout_s: 0.1,
        command_retries: 2,
        ..Default::default()
    }
}

/// How the fake vehicle answers commands.
#[derive(Debug)]
pub struct Control {
    pub heartbeats_on: AtomicBool,
    pub custom_mode: AtomicU32,
    pub armed: AtomicBool,
    /// COMMAND_LONGs to ignore before answering.
    pub ignore_commands: AtomicU32,
    /// MAV_RESULT to answer with.
    pub result: AtomicU32,
    /// Whether an accepted command changes the vehicle's mode / arming.
    pub obey: AtomicBool,
    /// Acknowledge SET_MODE as MAV_CMD_DO_SET_MODE, as PX4 does.
    pub ack_set_mode: AtomicBool,
    /// Deny mode changes (SET_MODE and DO_SET_MODE) to this PX4 main mode (0: none).
    pub deny_main_mode: AtomicU32,
    /// Delay before acknowledging a COMMAND_LONG, ms.
    pub command_ack_delay_ms: AtomicU32,
}

/// A vehicle endpoint: sends heartbeats at 20 Hz to the link, answers COMMAND_LONG, records
/// everything it receives.
pub struct Vehicle {
    pub control: Arc<Control>,
    pub received: Arc<Mutex<Vec<(Instant, MavHeader, MavMessage)>>>,
    pub addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Vehicle {
    /// A vehicle (system 1, component 1, `autopilot` = MAV_AUTOPILOT value) that talks to
    /// the link at `link_addr`.
    pub fn start(link_addr: SocketAddr, autopilot: u8, custom_mode: u32) -> Vehicle {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        let addr = socket.local_addr().unwrap();
        let control = Arc::new(Control {
            heartbeats_on: AtomicBool::new(true),
            custom_mode: AtomicU32::new(custom_mode),
            armed: AtomicBool::new(true),
            ignore_commands: AtomicU32::new(0),
            result: AtomicU32::new(0),
            obey: AtomicBool::new(true),
            ack_set_mode: AtomicBool::new(false),
            deny_main_mode: AtomicU32::new(0),
            command_ack_delay_ms: AtomicU32::new(0),
        });
        let received = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (control, received, stop) = (control.clone(), received.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut enc = Encoder::new(1, 1, None, 0);
                let mut next_hb = Instant::now();
                let mut buf = [0u8; 2048];
                let autopilot = if autopilot == PX4 {
                    MavAutopilot::MAV_AUTOPILOT_PX4
                } else {
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
                };
                while !stop.load(Ordering::Relaxed) {
                    if Instant::now() >= next_hb {
                        next_hb += Duration::from_millis(50);
                        if control.heartbeats_on.load(Ordering::Relaxed) {
                            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                            if control.armed.load(Ordering::Relaxed) {
                                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                            }
                            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                                custom_mode: control.custom_mode.load(Ordering::Relaxed),
                                mavtype: MavType::MAV_TYPE_QUADROTOR,
                                autopilot,
                                base_mode: base,
                                system_status: MavState::MAV_STATE_ACTIVE,
                                mavlink_version: 3,
                            });
                            let _ = socket.send_to(&enc.encode(&hb), link_addr);
                        }
                    }
                    let Ok((n, _)) = socket.recv_from(&mut buf) else {
                        continue;
                    };
                    let now = Instant::now();
                    for (header, msg) in decode_all(&buf[..n]) {
                        // Recorded before any answer, so a test that got the answer sees it.
                        received.lock().unwrap().push((now, header, msg.clone()));
                        let deny = control.deny_main_mode.load(Ordering::Relaxed);
                        #[allow(deprecated)]
                        if let MavMessage::SET_MODE(m) = &msg
                            && control.ack_set_mode.load(Ordering::Relaxed)
                        {
                            let denied = deny != 0 && (m.custom_mode >> 16) & 0xff == deny;
                            let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                                command: MavCmd::MAV_CMD_DO_SET_MODE,
                                result: if denied {
                                    MavResult::MAV_RESULT_DENIED
                                } else {
                                    MavResult::MAV_RESULT_ACCEPTED
                                },
                            });
                            let _ = socket.send_to(&enc.encode(&ack), link_addr);
                        }
                        if let MavMessage::COMMAND_LONG(c) = &msg {
                            let ignore = control.ignore_commands.load(Ordering::Relaxed);
                            if ignore > 0 {
                                control.ignore_commands.store(ignore - 1, Ordering::Relaxed);
                            } else {
                                let mut code = control.result.load(Ordering::Relaxed);
                                if c.command == MavCmd::MAV_CMD_DO_SET_MODE
                                    && deny != 0
                                    && c.param2 as u32 == deny
                                {
                                    code = 2;
                                }
                                let delay = control.command_ack_delay_ms.load(Ordering::Relaxed);
                                std::thread::sleep(Duration::from_millis(u64::from(delay)));
                                let result = match code {
                                    0 => MavResult::MAV_RESULT_ACCEPTED,
                                    1 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                                    2 => MavResult::MAV_RESULT_DENIED,
                                    5 => MavResult::MAV_RESULT_IN_PROGRESS,
                                    _ => MavResult::MAV_RESULT_FAILED,
                                };
                                if code == 0 && control.obey.load(Ordering::Relaxed) {
                                    match c.command {
                                        MavCmd::MAV_CMD_DO_SET_MODE => {
                                            let mode =
                                                if autopilot == MavAutopilot::MAV_AUTOPILOT_PX4 {
                                                    ((c.param2 as u32) << 16)
                                                        | ((c.param3 as u32) << 24)
                                                } else {
                                                    c.param2 as u32
                                                };
                                            control.custom_mode.store(mode, Ordering::Relaxed);
                                        }
                                        MavCmd::MAV_CMD_NAV_LAND => control
                                            .custom_mode
                                            .store((4 << 16) | (6 << 24), Ordering::Relaxed),
                                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                                            control.armed.store(c.param1 == 1.0, Ordering::Relaxed)
                                        }
                                        _ => {}
                                    }
                                }
                                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                                    command: c.command,
                                    result,
                                });
                                let _ = socket.send_to(&enc.encode(&ack), link_addr);
                            }
                        }
                    }
                }
            })
        };
        Vehicle {
            control,
            received,
            addr,
            stop,
            thread: Some(thread),
        }
    }

    /// Messages received so far that `select` picks.
    pub fn messages<T>(
        &self,
        mut select: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> Vec<(Instant, T)> {
        self.received
            .lock()
            .unwrap()
            .iter()
            .filter_map(|(t, h, m)| select(h, m).map(|v| (*t, v)))
            .collect()
    }

    pub fn clear(&self) {
        self.received.lock().unwrap().clear();
    }
}

impl Drop for Vehicle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

/// Waits until `pred` holds (polling every 5 ms) or panics after `timeout`.
pub fn wait_for(what: &str, timeout: Duration, mut pred: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !pred() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Collects link events until `pred` matches one (returns all collected) or panics.
pub fn wait_event(
    link: &mavlink_link::Link,
    timeout: Duration,
    mut pred: impl FnMut(&LinkEvent) -> bool,
) -> Vec<LinkEvent> {
    let t0 = Instant::now();
    let mut seen = Vec::new();
    loop {
        let events = link.drain_events();
        let found = events.iter().any(&mut pred);
        seen.extend(events);
        if found {
            return seen;
        }
        assert!(
            t0.elapsed() < timeout,
            "timed out waiting for an event; saw {seen:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}
