//! The simulated vehicle's MAVLink endpoint, checked from outside: real UDP sockets on
//! ephemeral ports, a client written with the `mavlink` crate directly, pymavlink (a peer
//! nobody here wrote), and fuzzed datagrams.
#![allow(clippy::unwrap_used, clippy::expect_used, deprecated)]

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{self as mav, MavMessage};
use mavlink::{MavHeader, MavlinkReader, Message, MessageData};
use proptest::prelude::*;
use sim::mavlink_vehicle::{PEER_TIMEOUT_NS, PX4_SITL_HOME};
use sim::{
    CommandResult, FlightMode, Px4CustomMode, SimConfig, Simulator, SplitMix64, VehicleLink,
    VehicleLinkConfig, VehicleLinkEventKind, VehicleLinkStats,
};

/// One physics period at 250 Hz: the test loops poll and publish every step.
const DT: f64 = 0.004;

const MSG_SET_MODE: u32 = 11;
const RESULT_ACCEPTED: u8 = 0;
const RESULT_TEMPORARILY_REJECTED: u8 = 1;
const RESULT_DENIED: u8 = 2;
const RESULT_UNSUPPORTED: u8 = 3;
/// type_mask for velocity + yaw rate (MAVSDK's set_velocity_body, MAVROS's cmd_vel).
const MASK_VEL_YAWRATE: u16 = 1479;

// ---------------------------------------------------------------------------------------------
// A client written with the mavlink crate.

/// A received datagram: who sent it, the header, the raw payload and (if the crate can
/// decode it) the message.
#[derive(Debug, Clone)]
struct Rx {
    from: SocketAddr,
    t_s: f64,
    system_id: u32,
    component_id: u8,
    sequence: u8,
    msg_id: u32,
    payload: Vec<u8>,
    msg: Option<MavMessage>,
}

impl Rx {
    fn payload_u8(&self, at: usize) -> u8 {
        self.payload.get(at).copied().unwrap_or(0)
    }
    fn payload_u16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.payload_u8(at), self.payload_u8(at + 1)])
    }
}

/// A COMMAND_ACK read from the raw payload (the crate, built without message extensions,
/// does not see target_system / target_component).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Ack {
    command: u16,
    result: u8,
    target_system: u8,
    target_component: u8,
}

struct Client {
    sock: UdpSocket,
    vehicle: SocketAddr,
    system_id: u8,
    component_id: u8,
    seq: u8,
    rx: Vec<Rx>,
}

impl Client {
    fn new(vehicle: SocketAddr, system_id: u8, component_id: u8) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_nonblocking(true).unwrap();
        Self {
            sock,
            vehicle,
            system_id,
            component_id,
            seq: 0,
            rx: Vec::new(),
        }
    }

    fn addr(&self) -> SocketAddr {
        self.sock.local_addr().unwrap()
    }

    fn header(&mut self) -> MavHeader {
        self.seq = self.seq.wrapping_add(1);
        MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let mut buf = Vec::new();
        let h = self.header();
        mavlink::write_v2_msg(&mut buf, h, msg).unwrap();
        self.sock.send_to(&buf, self.vehicle).unwrap();
    }

    fn send_v1(&mut self, msg: &MavMessage) {
        let mut buf = Vec::new();
        let h = self.header();
        mavlink::write_v1_msg(&mut buf, h, msg).unwrap();
        self.sock.send_to(&buf, self.vehicle).unwrap();
    }

    /// A MAVLink 2 frame built by hand (for payloads the crate cannot express, such as a
    /// command id outside its MavCmd enum), with the crate's CRC.
    fn send_raw(&mut self, msg_id: u32, payload: &[u8]) {
        let h = self.header();
        let id = msg_id.to_le_bytes();
        let mut frame = vec![
            0xFD,
            payload.len() as u8,
            0,
            0,
            h.sequence,
            self.system_id,
            self.component_id,
            id[0],
            id[1],
            id[2],
        ];
        frame.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&frame[1..], MavMessage::extra_crc(msg_id));
        frame.extend_from_slice(&crc.to_le_bytes());
        self.sock.send_to(&frame, self.vehicle).unwrap();
    }

    fn heartbeat(&mut self) {
        self.send(&MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: mav::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: mav::MavModeFlag::empty(),
            system_status: mav::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    fn command_long(&mut self, target: (u8, u8), command: mav::MavCmd, params: [f32; 7]) {
        self.send(&MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: target.0,
            target_component: target.1,
            confirmation: 0,
        }));
    }

    fn set_mode_cmd(&mut self, param1: f32, mode: Px4CustomMode) {
        self.command_long(
            (1, 1),
            mav::MavCmd::MAV_CMD_DO_SET_MODE,
            [
                param1,
                f32::from(mode.main_mode),
                f32::from(mode.sub_mode),
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
    }

    fn velocity(&mut self, frame: mav::MavFrame, v: [f32; 3], yaw_rate: f32) {
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 0,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                vx: v[0],
                vy: v[1],
                vz: v[2],
                afx: 0.0,
                afy: 0.0,
                afz: 0.0,
                yaw: 0.0,
                yaw_rate,
                type_mask: mav::PositionTargetTypemask::from_bits_truncate(MASK_VEL_YAWRATE),
                target_system: 1,
                target_component: 1,
                coordinate_frame: frame,
            },
        ));
    }

    /// Reads every pending datagram (one frame each, as the vehicle sends them).
    fn drain(&mut self, t_s: f64) -> usize {
        let mut n = 0;
        let mut buf = [0u8; 2048];
        loop {
            match self.sock.recv_from(&mut buf) {
                Ok((len, from)) => {
                    n += 1;
                    let mut reader = MavlinkReader::new(&buf[..len]);
                    let raw = reader
                        .read_any_raw_message::<MavMessage>()
                        .expect("the vehicle sent a frame the mavlink crate rejects");
                    let version = raw.version();
                    let msg = MavMessage::parse(version, raw.message_id(), raw.payload()).ok();
                    self.rx.push(Rx {
                        from,
                        t_s,
                        system_id: raw.system_id(),
                        component_id: raw.component_id(),
                        sequence: raw.sequence(),
                        msg_id: raw.message_id(),
                        payload: raw.payload().to_vec(),
                        msg,
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return n,
                Err(e) => panic!("client receive error: {e}"),
            }
        }
    }

    fn acks(&self) -> Vec<(Rx, Ack)> {
        self.rx
            .iter()
            .filter(|r| r.msg_id == mav::COMMAND_ACK_DATA::ID)
            .map(|r| {
                let ack = Ack {
                    command: r.payload_u16(0),
                    result: r.payload_u8(2),
                    target_system: r.payload_u8(8),
                    target_component: r.payload_u8(9),
                };
                (r.clone(), ack)
            })
            .collect()
    }

    fn last_heartbeat(&self) -> Option<mav::HEARTBEAT_DATA> {
        self.rx.iter().rev().find_map(|r| match &r.msg {
            Some(MavMessage::HEARTBEAT(h)) => Some(h.clone()),
            _ => None,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// The simulator and its endpoint.

struct Rig {
    sim: Simulator,
    link: VehicleLink,
    events: Vec<sim::VehicleLinkEvent>,
}

impl Rig {
    fn new(sim: Simulator, remote: SocketAddr) -> Self {
        let config = VehicleLinkConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            remote,
            ..VehicleLinkConfig::default()
        };
        let link = VehicleLink::bind(&config).unwrap();
        Self {
            sim,
            link,
            events: Vec::new(),
        }
    }

    fn hovering(z: f64, yaw: f64, remote: SocketAddr) -> Self {
        Self::new(
            Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, z], yaw, 1).unwrap(),
            remote,
        )
    }

    fn addr(&self) -> SocketAddr {
        self.link.local_addr()
    }

    fn t_s(&self) -> f64 {
        self.sim.time_ns() as f64 * 1e-9
    }

    /// One physics step, then receive, then publish: the `touchdown sim --sitl` loop.
    fn tick(&mut self) {
        self.sim.step(DT);
        let ev = self.link.poll(&mut self.sim);
        self.events.extend(ev);
        self.link.publish_telemetry(&self.sim);
    }

    /// Ticks for `duration_s`, draining `clients` every step and calling `each` after.
    fn run(
        &mut self,
        duration_s: f64,
        clients: &mut [&mut Client],
        mut each: impl FnMut(&mut Self, &mut [&mut Client]),
    ) {
        let n = (duration_s / DT).round() as usize;
        for _ in 0..n {
            self.tick();
            // Loopback delivery is immediate, but give the kernel a moment under load.
            let t = self.t_s();
            for c in clients.iter_mut() {
                c.drain(t);
            }
            each(self, clients);
        }
    }

    /// Ticks until `client` has an ack for `command` (at most 1 s of sim time; the vehicle
    /// answers in the poll that reads the command).
    fn wait_ack(&mut self, client: &mut Client, command: u16) -> (Rx, Ack) {
        let before = client.acks().len();
        for _ in 0..250 {
            self.tick();
            std::thread::sleep(Duration::from_micros(200));
            let t = self.t_s();
            client.drain(t);
            let acks = client.acks();
            if let Some(a) = acks[before..].iter().find(|(_, a)| a.command == command) {
                return a.clone();
            }
        }
        panic!("no COMMAND_ACK for command {command}");
    }

    fn stats(&self) -> VehicleLinkStats {
        self.link.stats()
    }
}

fn assert_stats_add_up(s: &VehicleLinkStats) {
    assert_eq!(
        s.parse_errors,
        s.bad_crc + s.truncated + s.unknown_message + s.bad_flags,
        "{s:?}"
    );
    assert_eq!(
        s.messages_decoded,
        s.handled + s.ignored_wrong_target + s.ignored_loopback + s.unsupported,
        "{s:?}"
    );
    assert_eq!(
        s.unsupported,
        s.unsupported_setpoints + s.unsupported_commands + s.unhandled_messages,
        "{s:?}"
    );
    assert_eq!(s.datagrams_sent, s.sent.values().sum::<u64>(), "{s:?}");
}

fn is_armed(hb: &mav::HEARTBEAT_DATA) -> bool {
    hb.base_mode.bits() & 128 != 0
}

fn mode_of(hb: &mav::HEARTBEAT_DATA) -> Px4CustomMode {
    Px4CustomMode::from_custom_mode(hb.custom_mode)
}

// ---------------------------------------------------------------------------------------------

#[test]
fn heartbeat_and_telemetry_at_px4_onboard_rates() {
    let mut client = Client::new("127.0.0.1:9".parse().unwrap(), 42, 191);
    // The remote address is the client: telemetry flows before it sends anything (as to
    // PX4 SITL's 14540).
    let mut rig = Rig::hovering(-3.5, 0.3, client.addr());
    client.vehicle = rig.addr();
    rig.run(10.0, &mut [&mut client], |_, _| {});

    // Every datagram comes from the socket the vehicle listens on, as system 1 component 1,
    // with a gap-free sequence.
    assert!(client.rx.len() > 2500, "{}", client.rx.len());
    for (i, r) in client.rx.iter().enumerate() {
        assert_eq!(r.from, rig.addr());
        assert_eq!((r.system_id, r.component_id), (1, 1));
        assert_eq!(r.sequence, (i % 256) as u8, "sequence gap at datagram {i}");
    }

    // Rates in sim time over [1 s, 10 s] (PX4 mavlink_main.cpp, MAVLINK_MODE_ONBOARD).
    let mut counts: BTreeMap<u32, usize> = BTreeMap::new();
    for r in client.rx.iter().filter(|r| r.t_s > 1.0 + 1e-9) {
        *counts.entry(r.msg_id).or_default() += 1;
    }
    let window_s = 9.0;
    let expected = [
        (mav::ATTITUDE_DATA::ID, 100.0),
        (mav::ATTITUDE_QUATERNION_DATA::ID, 50.0),
        (mav::GLOBAL_POSITION_INT_DATA::ID, 50.0),
        (mav::LOCAL_POSITION_NED_DATA::ID, 30.0),
        (mav::ALTITUDE_DATA::ID, 10.0),
        (mav::DISTANCE_SENSOR_DATA::ID, 10.0),
        (mav::SYS_STATUS_DATA::ID, 5.0),
        (mav::EXTENDED_SYS_STATE_DATA::ID, 5.0),
        (mav::HEARTBEAT_DATA::ID, 1.0),
        (mav::HOME_POSITION_DATA::ID, 0.5),
    ];
    for (id, hz) in expected {
        let n = counts.get(&id).copied().unwrap_or(0) as f64;
        let rate = n / window_s;
        println!("message {id}: {rate:.2} Hz (PX4 onboard: {hz} Hz)");
        // One message of slack for the slow streams.
        assert!(
            (rate - hz).abs() <= 0.03 * hz + 1.0 / window_s,
            "message {id}: {rate} Hz, want {hz}"
        );
    }

    // Contents.
    let hb = client.last_heartbeat().unwrap();
    assert_eq!(hb.autopilot, mav::MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(hb.mavtype, mav::MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(hb.system_status, mav::MavState::MAV_STATE_ACTIVE);
    assert!(is_armed(&hb));
    assert!(hb.base_mode.bits() & 1 != 0, "CUSTOM_MODE_ENABLED");
    assert_eq!(mode_of(&hb), Px4CustomMode::AUTO_LOITER);
    let st = rig.sim.state();
    let mut seen = 0;
    for r in client.rx.iter().rev().take(400) {
        match &r.msg {
            Some(MavMessage::ATTITUDE(a)) => {
                // time_boot_ms is sim time.
                assert!((f64::from(a.time_boot_ms) * 1e-3 - r.t_s).abs() < 0.005);
                assert!((f64::from(a.yaw) - st.yaw_rad).abs() < 0.01);
                seen |= 1;
            }
            Some(MavMessage::GLOBAL_POSITION_INT(g)) => {
                assert!((f64::from(g.lat) * 1e-7 - PX4_SITL_HOME.0).abs() < 1e-5);
                assert!((f64::from(g.lon) * 1e-7 - PX4_SITL_HOME.1).abs() < 1e-5);
                assert!((g.relative_alt - 3500).abs() < 50, "{}", g.relative_alt);
                assert!((g.alt - 491_500).abs() < 50, "{}", g.alt);
                assert!((f64::from(g.hdg) - 0.3f64.to_degrees() * 100.0).abs() < 100.0);
                seen |= 2;
            }
            Some(MavMessage::LOCAL_POSITION_NED(l)) => {
                assert!((f64::from(l.z) - st.position_ned_m[2]).abs() < 0.05);
                seen |= 4;
            }
            Some(MavMessage::EXTENDED_SYS_STATE(x)) => {
                assert_eq!(x.landed_state, mav::MavLandedState::MAV_LANDED_STATE_IN_AIR);
                seen |= 8;
            }
            Some(MavMessage::DISTANCE_SENSOR(d)) => {
                assert!((i32::from(d.current_distance) - 350).abs() <= 3);
                assert_eq!(
                    d.orientation,
                    mav::MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270
                );
                seen |= 16;
            }
            Some(MavMessage::SYS_STATUS(s)) => {
                assert!(s.onboard_control_sensors_health.bits() & 0x20 != 0, "GPS");
                seen |= 32;
            }
            _ => {}
        }
    }
    assert_eq!(seen, 63, "not every telemetry kind was checked");
    let stats = rig.stats();
    assert_eq!(stats.send_errors, 0);
    assert_stats_add_up(&stats);
}

#[test]
fn set_message_interval_is_honoured() {
    let mut client = Client::new("127.0.0.1:9".parse().unwrap(), 42, 191);
    let mut rig = Rig::hovering(-3.0, 0.0, client.addr());
    client.vehicle = rig.addr();
    let attitude = f32::from(mav::ATTITUDE_DATA::ID as u16);
    let count_attitude = |c: &Client, from_s: f64| {
        c.rx.iter()
            .filter(|r| r.t_s > from_s && r.msg_id == mav::ATTITUDE_DATA::ID)
            .count()
    };

    // 20 Hz.
    client.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [attitude, 50_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let (_, ack) = rig.wait_ack(
        &mut client,
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16,
    );
    assert_eq!(ack.result, RESULT_ACCEPTED);
    let t0 = rig.t_s();
    rig.run(3.0, &mut [&mut client], |_, _| {});
    let n = count_attitude(&client, t0);
    assert!((59..=61).contains(&n), "20 Hz for 3 s gave {n}");

    // GET_MESSAGE_INTERVAL answers with MESSAGE_INTERVAL.
    client.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
        [attitude, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let (_, ack) = rig.wait_ack(
        &mut client,
        mav::MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL as u16,
    );
    assert_eq!(ack.result, RESULT_ACCEPTED);
    rig.run(0.02, &mut [&mut client], |_, _| {});
    let interval = client.rx.iter().rev().find_map(|r| match &r.msg {
        Some(MavMessage::MESSAGE_INTERVAL(m)) => Some((m.message_id, m.interval_us)),
        _ => None,
    });
    assert_eq!(interval, Some((30, 50_000)));

    // Off.
    client.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [attitude, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    rig.wait_ack(
        &mut client,
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16,
    );
    let t1 = rig.t_s();
    rig.run(1.0, &mut [&mut client], |_, _| {});
    assert_eq!(count_attitude(&client, t1), 0);

    // Back to PX4's default.
    client.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [attitude, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    rig.wait_ack(
        &mut client,
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16,
    );
    let t2 = rig.t_s();
    rig.run(1.0, &mut [&mut client], |_, _| {});
    let n = count_attitude(&client, t2);
    assert!((99..=101).contains(&n), "default rate gave {n}/s");

    // A message the vehicle does not stream: DENIED.
    client.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [147.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let (_, ack) = rig.wait_ack(
        &mut client,
        mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL as u16,
    );
    assert_eq!(ack.result, RESULT_DENIED);
}

#[test]
fn offboard_by_do_set_mode_flies_the_setpoints_then_loss_triggers_the_failsafe() {
    let yaw = 0.5f64;
    let mut rig = Rig::hovering(-3.5, yaw, "127.0.0.1:9".parse().unwrap());
    let mut client = Client::new(rig.addr(), 42, 191);
    client.heartbeat();
    rig.run(0.1, &mut [&mut client], |_, _| {});
    assert!(
        rig.events.iter().any(|e| matches!(
            e.kind,
            VehicleLinkEventKind::PeerAdded {
                system_id: 42,
                component_id: 191,
                ..
            }
        )),
        "{:?}",
        rig.events
    );
    // Telemetry reaches the peer now that it has sent something.
    assert!(client.rx.iter().any(|r| r.msg_id == mav::ATTITUDE_DATA::ID));

    // No setpoint stream yet: refused, as PX4 refuses OFFBOARD without one.
    client.set_mode_cmd(1.0, Px4CustomMode::OFFBOARD);
    let (rx, ack) = rig.wait_ack(&mut client, mav::MavCmd::MAV_CMD_DO_SET_MODE as u16);
    assert_eq!(ack.result, RESULT_TEMPORARILY_REJECTED);
    assert_eq!((ack.target_system, ack.target_component), (42, 191));
    assert_eq!(
        rx.from,
        rig.addr(),
        "the ack comes from the socket the vehicle listens on"
    );
    assert_eq!(rig.sim.state().mode, FlightMode::Hold);

    // Stream body-frame setpoints at 20 Hz, then switch with param1 = 129 (armed flag set).
    let mut since_sp = 1.0;
    let mut stream = |rig: &mut Rig, clients: &mut [&mut Client], v: [f32; 3], frame| {
        since_sp += DT;
        if since_sp >= 0.05 - 1e-9 {
            since_sp = 0.0;
            clients[0].velocity(frame, v, 0.0);
        }
        let _ = rig;
    };
    rig.run(0.5, &mut [&mut client], |r, c| {
        stream(r, c, [1.0, 0.0, 0.0], mav::MavFrame::MAV_FRAME_BODY_NED)
    });
    client.set_mode_cmd(129.0, Px4CustomMode::OFFBOARD);
    let (_, ack) = rig.wait_ack(&mut client, mav::MavCmd::MAV_CMD_DO_SET_MODE as u16);
    assert_eq!(ack.result, RESULT_ACCEPTED);
    assert_eq!((ack.target_system, ack.target_component), (42, 191));
    rig.run(4.0, &mut [&mut client], |r, c| {
        stream(r, c, [1.0, 0.0, 0.0], mav::MavFrame::MAV_FRAME_BODY_NED)
    });
    let hb = client.last_heartbeat().unwrap();
    assert_eq!(mode_of(&hb), Px4CustomMode::OFFBOARD);
    assert_eq!(pymavlink_like_name(&hb), "OFFBOARD");
    assert!(is_armed(&hb));
    // Body forward at heading 0.5 rad: NED (cos, sin).
    let v = rig.sim.state().velocity_ned_mps;
    assert!(
        (v[0] - yaw.cos()).abs() < 0.1 && (v[1] - yaw.sin()).abs() < 0.1,
        "{v:?}"
    );
    let lp = client.rx.iter().rev().find_map(|r| match &r.msg {
        Some(MavMessage::LOCAL_POSITION_NED(l)) => Some(l.clone()),
        _ => None,
    });
    let lp = lp.unwrap();
    assert!((f64::from(lp.vx) - yaw.cos()).abs() < 0.1, "{lp:?}");

    // The same in MAV_FRAME_LOCAL_NED: 1 m/s east whatever the heading.
    rig.run(4.0, &mut [&mut client], |r, c| {
        stream(r, c, [0.0, 1.0, 0.0], mav::MavFrame::MAV_FRAME_LOCAL_NED)
    });
    let v = rig.sim.state().velocity_ned_mps;
    assert!(v[0].abs() < 0.1 && (v[1] - 1.0).abs() < 0.1, "{v:?}");
    assert!(rig.stats().setpoints_applied > 150);

    // Stop streaming: COM_OF_LOSS_T = 1 s later the failsafe lands (OffboardLossAction::Land)
    // and the heartbeat says so, with MAV_STATE_CRITICAL.
    rig.run(2.5, &mut [&mut client], |_, _| {});
    let hb = client.last_heartbeat().unwrap();
    assert_eq!(mode_of(&hb), Px4CustomMode::AUTO_LAND);
    assert_eq!(hb.system_status, mav::MavState::MAV_STATE_CRITICAL);
    // ... and it lands and disarms; the disarmed heartbeat keeps AUTO.LAND (PX4 keeps the
    // navigation state).
    let mut landing_seen = false;
    let mut on_ground_at = None;
    let mut cursor = client.rx.len();
    rig.run(12.0, &mut [&mut client], |r, c| {
        for rx in &c[0].rx[cursor..] {
            if let Some(MavMessage::EXTENDED_SYS_STATE(x)) = &rx.msg {
                match x.landed_state {
                    mav::MavLandedState::MAV_LANDED_STATE_LANDING => landing_seen = true,
                    mav::MavLandedState::MAV_LANDED_STATE_ON_GROUND => {
                        on_ground_at.get_or_insert(r.t_s());
                    }
                    _ => {}
                }
            }
        }
        cursor = c[0].rx.len();
    });
    assert!(landing_seen && on_ground_at.is_some());
    let hb = client.last_heartbeat().unwrap();
    assert!(!is_armed(&hb), "{hb:?}");
    assert_eq!(hb.system_status, mav::MavState::MAV_STATE_STANDBY);
    assert_eq!(mode_of(&hb), Px4CustomMode::AUTO_LAND);
    assert!(rig.sim.state().on_ground_contact);
    assert_stats_add_up(&rig.stats());
}

/// pymavlink's `mode_string_v10` for PX4 dispatches on the main and sub mode only.
fn pymavlink_like_name(hb: &mav::HEARTBEAT_DATA) -> &'static str {
    match mode_of(hb) {
        Px4CustomMode::OFFBOARD => "OFFBOARD",
        Px4CustomMode::AUTO_LOITER => "LOITER",
        Px4CustomMode::AUTO_LAND => "LAND",
        _ => "OTHER",
    }
}

#[test]
fn nav_land_with_nan_parameters_lands_and_disarms() {
    let mut rig = Rig::hovering(-2.0, 0.0, "127.0.0.1:9".parse().unwrap());
    let mut client = Client::new(rig.addr(), 245, 190);
    client.command_long((1, 1), mav::MavCmd::MAV_CMD_NAV_LAND, [f32::NAN; 7]);
    let (_, ack) = rig.wait_ack(&mut client, mav::MavCmd::MAV_CMD_NAV_LAND as u16);
    assert_eq!(ack.result, RESULT_ACCEPTED);
    assert_eq!((ack.target_system, ack.target_component), (245, 190));
    assert_eq!(rig.sim.state().mode, FlightMode::Land);
    let mut disarmed_at = None;
    rig.run(12.0, &mut [&mut client], |r, c| {
        if disarmed_at.is_none() && c[0].last_heartbeat().is_some_and(|h| !is_armed(&h)) {
            disarmed_at = Some(r.t_s());
        }
    });
    let t = disarmed_at.expect("the heartbeat never showed the vehicle disarmed");
    println!("NAV_LAND from 2 m: disarmed after {t:.1} s");
    let st = rig.sim.state();
    assert!(!st.armed && st.on_ground_contact, "{st:?}");
    let landed = client.rx.iter().rev().find_map(|r| match &r.msg {
        Some(MavMessage::EXTENDED_SYS_STATE(x)) => Some(x.landed_state),
        _ => None,
    });
    assert_eq!(
        landed,
        Some(mav::MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    );
}

#[test]
fn commands_are_answered_like_px4() {
    let mut rig = Rig::hovering(-3.0, 0.0, "127.0.0.1:9".parse().unwrap());
    let mut c = Client::new(rig.addr(), 200, 1);

    // Unknown command id (not even in the crate's MavCmd enum): UNSUPPORTED, echoed.
    let mut payload = vec![0u8; 33];
    payload[28..30].copy_from_slice(&65000u16.to_le_bytes());
    payload[30] = 1;
    payload[31] = 1;
    c.send_raw(mav::COMMAND_LONG_DATA::ID, &payload);
    let (_, ack) = rig.wait_ack(&mut c, 65000);
    assert_eq!(ack.result, RESULT_UNSUPPORTED);
    assert_eq!((ack.target_system, ack.target_component), (200, 1));
    // A known command the vehicle does not implement.
    c.command_long((1, 1), mav::MavCmd::MAV_CMD_DO_SET_SERVO, [1.0; 7]);
    assert_eq!(rig.wait_ack(&mut c, 183).1.result, RESULT_UNSUPPORTED);
    // RTL: accepted, AUTO.RTL climbs (to 20 m above home: PX4's least return height).
    c.command_long((1, 1), mav::MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]);
    assert_eq!(rig.wait_ack(&mut c, 20).1.result, RESULT_ACCEPTED);
    assert_eq!(rig.sim.state().mode, FlightMode::ReturnToLaunch);
    let z0 = rig.sim.state().position_ned_m[2];
    rig.run(2.0, &mut [&mut c], |_, _| {});
    assert!(
        rig.sim.state().position_ned_m[2] < z0 - 1.0,
        "RTL does not climb"
    );
    c.set_mode_cmd(1.0, Px4CustomMode::AUTO_LOITER);
    assert_eq!(rig.wait_ack(&mut c, 176).1.result, RESULT_ACCEPTED);
    // Modes the simulator lacks: DENIED, mode unchanged.
    for mode in [
        Px4CustomMode::new(sim::mavlink_vehicle::main_mode::ALTCTL, 0),
        Px4CustomMode::new(99, 0),
    ] {
        c.set_mode_cmd(1.0, mode);
        assert_eq!(
            rig.wait_ack(&mut c, 176).1.result,
            RESULT_DENIED,
            "{mode:?}"
        );
        assert_eq!(rig.sim.state().mode, FlightMode::Hold);
    }

    // REQUEST_MESSAGE AUTOPILOT_VERSION: ack, then the message.
    let n_before = c.rx.len();
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut c, 512).1.result, RESULT_ACCEPTED);
    rig.run(0.02, &mut [&mut c], |_, _| {});
    let av = c.rx[n_before..].iter().find_map(|r| match &r.msg {
        Some(MavMessage::AUTOPILOT_VERSION(a)) => Some(a.clone()),
        _ => None,
    });
    let av = av.expect("no AUTOPILOT_VERSION after the ack");
    assert!(
        av.capabilities
            .contains(mav::MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2)
    );
    assert_eq!(av.flight_sw_version >> 24, 1);
    // The deprecated REQUEST_AUTOPILOT_CAPABILITIES too (MAVSDK, QGC).
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut c, 520).1.result, RESULT_ACCEPTED);
    // HOME_POSITION on request.
    let n_before = c.rx.len();
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut c, 512).1.result, RESULT_ACCEPTED);
    rig.run(0.02, &mut [&mut c], |_, _| {});
    let home = c.rx[n_before..].iter().find_map(|r| match &r.msg {
        Some(MavMessage::HOME_POSITION(h)) => Some(h.clone()),
        _ => None,
    });
    let home = home.expect("no HOME_POSITION after the ack");
    assert_eq!(home.latitude, (PX4_SITL_HOME.0 * 1e7).round() as i32);
    assert_eq!(home.altitude, 488_000);
    // A message it cannot produce: DENIED (PX4's answer).
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [9999.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut c, 512).1.result, RESULT_DENIED);

    // Another system's command is ignored and counted; component 0 (broadcast) is ours.
    let ignored = rig.stats().ignored_wrong_target;
    let acks = c.acks().len();
    c.command_long((42, 1), mav::MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
    c.command_long((1, 100), mav::MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
    rig.run(0.1, &mut [&mut c], |_, _| {});
    assert_eq!(
        c.acks().len(),
        acks,
        "commands for others must not be answered"
    );
    assert_eq!(rig.stats().ignored_wrong_target, ignored + 2);
    assert_eq!(rig.sim.state().mode, FlightMode::Hold);

    // Arming while armed: accepted; disarming in the air without force: refused.
    c.command_long(
        (1, 0),
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut c, 400).1.result, RESULT_ACCEPTED);
    c.command_long((1, 1), mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]);
    assert_eq!(
        rig.wait_ack(&mut c, 400).1.result,
        RESULT_TEMPORARILY_REJECTED
    );
    assert!(rig.sim.state().armed);

    // SET_MODE (the message) is handled as MAV_CMD_DO_SET_MODE and acked as that.
    let mut set_mode = vec![0u8; 6];
    set_mode[0..4].copy_from_slice(&Px4CustomMode::AUTO_LOITER.to_custom_mode().to_le_bytes());
    set_mode[4] = 1;
    set_mode[5] = 1 | 128;
    c.send_raw(MSG_SET_MODE, &set_mode);
    assert_eq!(rig.wait_ack(&mut c, 176).1.result, RESULT_ACCEPTED);

    // COMMAND_INT works like COMMAND_LONG: DO_SET_MODE to AUTO.LAND.
    c.send(&MavMessage::COMMAND_INT(mav::COMMAND_INT_DATA {
        param1: 1.0,
        param2: f32::from(Px4CustomMode::AUTO_LAND.main_mode),
        param3: f32::from(Px4CustomMode::AUTO_LAND.sub_mode),
        param4: 0.0,
        x: 0,
        y: 0,
        z: 0.0,
        command: mav::MavCmd::MAV_CMD_DO_SET_MODE,
        target_system: 1,
        target_component: 1,
        frame: mav::MavFrame::MAV_FRAME_GLOBAL,
        current: 0,
        autocontinue: 0,
    }));
    assert_eq!(rig.wait_ack(&mut c, 176).1.result, RESULT_ACCEPTED);
    assert_eq!(rig.sim.state().mode, FlightMode::Land);

    // TIMESYNC requests are answered with sim time.
    c.send(&MavMessage::TIMESYNC(mav::TIMESYNC_DATA {
        tc1: 0,
        ts1: 123_456_789,
    }));
    rig.run(0.02, &mut [&mut c], |_, _| {});
    let ts = c.rx.iter().rev().find_map(|r| match &r.msg {
        Some(MavMessage::TIMESYNC(t)) => Some(t.clone()),
        _ => None,
    });
    let ts = ts.expect("no TIMESYNC reply");
    assert_eq!(ts.ts1, 123_456_789);
    assert!((ts.tc1 as f64 * 1e-9 - rig.t_s()).abs() < 0.05, "{ts:?}");

    // Events name every command with its result.
    let results: Vec<CommandResult> = rig
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            VehicleLinkEventKind::Command { result, .. } => Some(*result),
            _ => None,
        })
        .collect();
    assert!(results.contains(&CommandResult::Unsupported));
    assert!(results.contains(&CommandResult::Denied));
    let stats = rig.stats();
    assert!(stats.unsupported_commands >= 2, "{stats:?}");
    assert_stats_add_up(&stats);
}

#[test]
fn arming_on_the_ground_into_an_offboard_mode_selected_while_disarmed() {
    // MAVROS's classic flow: stream, set OFFBOARD, arm; the vehicle climbs.
    let sim = Simulator::new_on_ground(SimConfig::default(), [0.0, 0.0], 0.0, 3).unwrap();
    let mut rig = Rig::new(sim, "127.0.0.1:9".parse().unwrap());
    let mut c = Client::new(rig.addr(), 1, 196); // MAVSDK's companion: same system id.
    c.heartbeat();
    rig.run(1.2, &mut [&mut c], |_, _| {});
    let hb = c.last_heartbeat().unwrap();
    assert!(!is_armed(&hb));
    assert_eq!(hb.system_status, mav::MavState::MAV_STATE_STANDBY);
    assert_eq!(mode_of(&hb), Px4CustomMode::AUTO_LOITER);
    let landed = c.rx.iter().rev().find_map(|r| match &r.msg {
        Some(MavMessage::EXTENDED_SYS_STATE(x)) => Some(x.landed_state),
        _ => None,
    });
    assert_eq!(
        landed,
        Some(mav::MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    );

    // Any mode is accepted while disarmed (PX4's always_allow), AUTO.LAND included.
    c.set_mode_cmd(1.0, Px4CustomMode::AUTO_LAND);
    assert_eq!(rig.wait_ack(&mut c, 176).1.result, RESULT_ACCEPTED);
    // OFFBOARD too, without a stream; but arming into it then is refused, as is arming
    // before the estimator has aligned (PX4_SITL's 5 s).
    c.set_mode_cmd(1.0, Px4CustomMode::OFFBOARD);
    assert_eq!(rig.wait_ack(&mut c, 176).1.result, RESULT_ACCEPTED);
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(
        rig.wait_ack(&mut c, 400).1.result,
        RESULT_TEMPORARILY_REJECTED
    );
    rig.run(4.0, &mut [&mut c], |_, _| {});
    assert!(rig.sim.preflight_wait_s().is_none());
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(
        rig.wait_ack(&mut c, 400).1.result,
        RESULT_TEMPORARILY_REJECTED,
        "armed into OFFBOARD without an offboard signal"
    );

    let mut k = 0usize;
    let mut climb = |_: &mut Rig, cl: &mut [&mut Client]| {
        k += 1;
        if k.is_multiple_of(12) {
            cl[0].velocity(mav::MavFrame::MAV_FRAME_BODY_NED, [0.0, 0.0, -1.0], 0.0);
        }
    };
    rig.run(0.5, &mut [&mut c], &mut climb);
    c.set_mode_cmd(1.0, Px4CustomMode::OFFBOARD);
    assert_eq!(rig.wait_ack(&mut c, 176).1.result, RESULT_ACCEPTED);
    rig.run(0.1, &mut [&mut c], &mut climb);
    c.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut c, 400).1.result, RESULT_ACCEPTED);
    // COM_SPOOLUP_TIME (1 s), then the 3 s takeoff ramp: real PX4 SITL leaves the ground
    // about 2.4 s into the ramp and climbs at 0.7–0.9 m/s a second later.
    rig.run(5.0, &mut [&mut c], &mut climb);
    let st = rig.sim.state();
    assert!(st.armed && st.mode == FlightMode::Offboard, "{st:?}");
    assert!(
        (-2.0..-0.6).contains(&st.position_ned_m[2]),
        "climbed only to {:?}",
        st.position_ned_m
    );
    let hb = c.last_heartbeat().unwrap();
    assert!(is_armed(&hb));
    assert_eq!(mode_of(&hb), Px4CustomMode::OFFBOARD);
    assert_eq!(hb.system_status, mav::MavState::MAV_STATE_ACTIVE);
}

#[test]
fn peers_and_mavlink1_and_unsupported_setpoints() {
    let mut rig = Rig::hovering(-3.0, 0.0, "127.0.0.1:9".parse().unwrap());
    let mut quiet = Client::new(rig.addr(), 10, 1);
    let mut v1 = Client::new(rig.addr(), 11, 1);
    rig.run(0.5, &mut [&mut quiet, &mut v1], |_, _| {});
    assert!(
        quiet.rx.is_empty() && v1.rx.is_empty(),
        "telemetry before saying hello"
    );
    // A MAVLink 1 heartbeat is enough to become a peer; replies are MAVLink 2.
    v1.send_v1(&MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_GCS,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mav::MavModeFlag::empty(),
        system_status: mav::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }));
    rig.run(1.1, &mut [&mut quiet, &mut v1], |_, _| {});
    assert!(quiet.rx.is_empty());
    assert!(v1.rx.iter().any(|r| r.msg_id == mav::HEARTBEAT_DATA::ID));
    let peers = rig.link.peers();
    assert_eq!(peers.len(), 1);
    assert_eq!(peers[0].mav_type, Some(mav::MavType::MAV_TYPE_GCS as u8));

    // A frame PX4 does not take (BODY_OFFSET_NED): ignored, counted, reported once.
    for _ in 0..5 {
        v1.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 0,
                x: 1.0,
                y: 2.0,
                z: -3.0,
                vx: 0.0,
                vy: 0.0,
                vz: 0.0,
                afx: 0.0,
                afy: 0.0,
                afz: 0.0,
                yaw: 0.0,
                yaw_rate: 0.0,
                type_mask: mav::PositionTargetTypemask::from_bits_truncate(0x0DF8),
                target_system: 1,
                target_component: 1,
                coordinate_frame: mav::MavFrame::MAV_FRAME_BODY_OFFSET_NED,
            },
        ));
    }
    rig.run(0.1, &mut [&mut v1], |_, _| {});
    let s = rig.stats();
    assert_eq!(s.unsupported_setpoints, 5);
    assert_eq!(s.setpoints_applied, 0);
    let rejections = rig
        .events
        .iter()
        .filter(|e| matches!(e.kind, VehicleLinkEventKind::SetpointRejected { .. }))
        .count();
    assert_eq!(rejections, 1);

    // A silent peer is dropped after PEER_TIMEOUT_NS.
    rig.run(
        PEER_TIMEOUT_NS as f64 * 1e-9 + 0.5,
        &mut [&mut v1],
        |_, _| {},
    );
    assert!(rig.link.peers().is_empty());
    assert!(
        rig.events
            .iter()
            .any(|e| matches!(e.kind, VehicleLinkEventKind::PeerRemoved { .. }))
    );
    assert_stats_add_up(&rig.stats());
}

#[test]
fn config_defaults_are_px4_sitl_and_toml_reads_it() {
    let c = VehicleLinkConfig::default();
    assert_eq!(c.bind, "0.0.0.0:14580".parse().unwrap());
    assert_eq!(c.remote, "127.0.0.1:14540".parse().unwrap());
    assert_eq!((c.system_id, c.component_id), (1, 1));
    assert_eq!(
        (c.home_lat_deg, c.home_lon_deg, c.home_alt_m),
        PX4_SITL_HOME
    );
    c.validate().unwrap();
    let t: VehicleLinkConfig =
        toml::from_str("bind = \"127.0.0.1:14581\"\nsystem_id = 2\nhome_alt_m = 10.0\n").unwrap();
    assert_eq!(t.bind.port(), 14581);
    assert_eq!(t.system_id, 2);
    assert_eq!(t.remote, c.remote, "unnamed fields keep their defaults");
    assert!(
        toml::from_str::<VehicleLinkConfig>("sysid = 2").is_err(),
        "unknown fields are refused"
    );
    let bad = VehicleLinkConfig {
        system_id: 0,
        ..c.clone()
    };
    let e = VehicleLink::bind(&bad).unwrap_err().to_string();
    assert!(e.contains("system_id"), "{e}");
    let bad = VehicleLinkConfig {
        home_lat_deg: 95.0,
        ..c
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("home_lat_deg")
    );
    // A taken port is an error naming the address.
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let cfg = VehicleLinkConfig {
        bind: taken.local_addr().unwrap(),
        ..VehicleLinkConfig::default()
    };
    let e = VehicleLink::bind(&cfg).unwrap_err().to_string();
    assert!(e.contains(&cfg.bind.to_string()), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Fuzzing the receive path.

fn frame_v2(msg: &MavMessage, sys: u8, comp: u8) -> Vec<u8> {
    let mut out = Vec::new();
    let h = MavHeader {
        system_id: u32::from(sys),
        component_id: comp,
        sequence: 3,
    };
    mavlink::write_v2_msg(&mut out, h, msg).unwrap();
    out
}

/// Valid frames to mutate: harmless for a hovering vehicle (targets elsewhere, requests,
/// heartbeats, broadcast setpoints that only feed the stream).
fn templates() -> Vec<Vec<u8>> {
    let hb = MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_GCS,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mav::MavModeFlag::empty(),
        system_status: mav::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let land_elsewhere = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command: mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 42,
        target_component: 1,
        confirmation: 0,
    });
    let request = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
        param1: 148.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command: mav::MavCmd::MAV_CMD_REQUEST_MESSAGE,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    });
    let setpoint =
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 1,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: 0.2,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: mav::PositionTargetTypemask::from_bits_truncate(MASK_VEL_YAWRATE),
            target_system: 0,
            target_component: 0,
            coordinate_frame: mav::MavFrame::MAV_FRAME_BODY_NED,
        });
    let set_mode_elsewhere = {
        let mut p = vec![0u8; 6];
        p[..4].copy_from_slice(&Px4CustomMode::AUTO_LAND.to_custom_mode().to_le_bytes());
        p[4] = 42;
        p[5] = 1;
        let mut f = vec![0xFD, 6, 0, 0, 9, 200, 1, MSG_SET_MODE as u8, 0, 0];
        f.extend_from_slice(&p);
        let crc = mavlink::calculate_crc(&f[1..], MavMessage::extra_crc(MSG_SET_MODE));
        f.extend_from_slice(&crc.to_le_bytes());
        f
    };
    let timesync = MavMessage::TIMESYNC(mav::TIMESYNC_DATA { tc1: 0, ts1: 77 });
    let mut v1 = Vec::new();
    mavlink::write_v1_msg(
        &mut v1,
        MavHeader {
            system_id: 201,
            component_id: 1,
            sequence: 0,
        },
        &hb,
    )
    .unwrap();
    vec![
        frame_v2(&hb, 200, 1),
        frame_v2(&land_elsewhere, 200, 1),
        frame_v2(&request, 200, 1),
        frame_v2(&setpoint, 200, 1),
        set_mode_elsewhere,
        frame_v2(&timesync, 200, 1),
        v1,
    ]
}

fn bytes(rng: &mut SplitMix64, n: usize) -> Vec<u8> {
    (0..n).map(|_| rng.next_u64() as u8).collect()
}

/// Random bytes without start-of-frame markers.
fn plain_bytes(rng: &mut SplitMix64, n: usize) -> Vec<u8> {
    (0..n)
        .map(|_| {
            let b = rng.next_u64() as u8;
            if b == 0xFD || b == 0xFE { 0x55 } else { b }
        })
        .collect()
}

#[test]
fn receive_path_survives_random_and_mutated_datagrams() {
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let from = sink.local_addr().unwrap();
    let mut rig = Rig::hovering(-3.0, 0.0, from);
    let templates = templates();
    let mut rng = SplitMix64::new(0x5EED);
    let n = 200_000usize;
    let mut controls = 0u64;
    let started = Instant::now();
    for _ in 0..n {
        let pick = (rng.next_u64() % templates.len() as u64) as usize;
        let t = &templates[pick];
        let len_rand = (rng.next_u64() % 300) as usize;
        let datagram = match rng.next_u64() % 7 {
            0 => bytes(&mut rng, len_rand),
            1 => {
                // Random bytes dense in start-of-frame markers and plausible lengths.
                let mut d = bytes(&mut rng, len_rand);
                for b in d.iter_mut() {
                    if rng.next_u64().is_multiple_of(8) {
                        *b = if rng.next_u64().is_multiple_of(2) {
                            0xFD
                        } else {
                            0xFE
                        };
                    }
                }
                d
            }
            2 => {
                let mut d = t.clone();
                for _ in 0..1 + rng.next_u64() % 4 {
                    let i = (rng.next_u64() % d.len() as u64) as usize;
                    d[i] = rng.next_u64() as u8;
                }
                d
            }
            3 => t[..(rng.next_u64() % t.len() as u64) as usize].to_vec(),
            4 => {
                // Control: a valid frame with garbage around it (no markers before it).
                controls += 1;
                let mut d = plain_bytes(&mut rng, len_rand % 40);
                d.extend_from_slice(t);
                d.extend(bytes(&mut rng, len_rand % 40));
                d
            }
            5 => {
                // Several frames, some corrupted, back to back.
                let mut d = Vec::new();
                for _ in 0..1 + rng.next_u64() % 4 {
                    let mut f =
                        templates[(rng.next_u64() % templates.len() as u64) as usize].clone();
                    if rng.next_u64().is_multiple_of(2) {
                        let i = (rng.next_u64() % f.len() as u64) as usize;
                        f[i] ^= 1 << (rng.next_u64() % 8);
                    }
                    d.extend(f);
                }
                d
            }
            _ => {
                // A frame whose length byte lies.
                let mut d = t.clone();
                d[1] = rng.next_u64() as u8;
                d
            }
        };
        let _ = rig.link.handle_datagram(from, &datagram, &mut rig.sim);
    }
    let elapsed = started.elapsed();
    let s = rig.stats();
    println!("{n} datagrams in {elapsed:?}: {s:?}");
    assert_eq!(s.datagrams_received, n as u64);
    assert_stats_add_up(&s);
    assert!(
        s.messages_decoded >= controls,
        "{} < {controls}",
        s.messages_decoded
    );
    assert!(
        s.bad_crc > 1000 && s.truncated > 1000 && s.unknown_message > 1000,
        "{s:?}"
    );
    assert!(s.ignored_wrong_target > 1000, "{s:?}");
    // The flood changed nothing it should not have.
    let st = rig.sim.state();
    assert!(st.armed && st.mode == FlightMode::Hold, "{st:?}");

    // Over the socket too, in batches the loopback buffer holds.
    let mut fuzzer = Client::new(rig.addr(), 200, 1);
    let before = rig.stats().datagrams_received;
    let batches = 50;
    for _ in 0..batches {
        for _ in 0..100 {
            let len = (rng.next_u64() % 280) as usize;
            let mut d = bytes(&mut rng, len);
            if rng.next_u64().is_multiple_of(3) {
                d.extend_from_slice(&templates[0]);
            }
            fuzzer.sock.send_to(&d, rig.addr()).unwrap();
        }
        std::thread::sleep(Duration::from_millis(2));
        rig.tick();
    }
    for _ in 0..20 {
        rig.tick();
    }
    assert_eq!(rig.stats().datagrams_received - before, batches * 100);
    // And the endpoint still answers.
    fuzzer.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut fuzzer, 512).1.result, RESULT_ACCEPTED);
    assert_stats_add_up(&rig.stats());
}

#[test]
fn every_single_bit_flip_of_a_valid_frame_is_rejected() {
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let from = sink.local_addr().unwrap();
    let mut rig = Rig::hovering(-3.0, 0.0, from);
    let mut cases = 0;
    for t in templates() {
        for i in 1..t.len() {
            for bit in 0..8 {
                let mut d = t.clone();
                d[i] ^= 1 << bit;
                let before = rig.stats().messages_decoded;
                let _ = rig.link.handle_datagram(from, &d, &mut rig.sim);
                assert_eq!(
                    rig.stats().messages_decoded,
                    before,
                    "flip of byte {i} bit {bit} of {t:02x?} was accepted"
                );
                cases += 1;
            }
        }
    }
    println!("{cases} single-bit flips rejected");
    assert!(cases > 1500, "{cases}");
    assert_stats_add_up(&rig.stats());
}

proptest! {
    // No regression files: the cases are cheap to regenerate from the printed seed.
    #![proptest_config(ProptestConfig {
        cases: 2000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Any bytes: no panic, the counters add up, and a valid frame appended after garbage
    /// without markers is still found.
    #[test]
    fn arbitrary_datagrams_keep_the_books(
        garbage in proptest::collection::vec(any::<u8>(), 0..400),
        tail in any::<bool>(),
    ) {
        let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
        let from = sink.local_addr().unwrap();
        let sim = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -3.0], 0.0, 1).unwrap();
        let mut rig = Rig::new(sim, from);
        let _ = rig.link.handle_datagram(from, &garbage, &mut rig.sim);
        let s = rig.stats();
        assert_stats_add_up(&s);
        prop_assert_eq!(s.datagrams_received, 1);
        prop_assert!(s.bytes_skipped <= garbage.len() as u64);
        if tail {
            let clean: Vec<u8> = garbage.iter().map(|&b| if b == 0xFD || b == 0xFE { 0 } else { b }).collect();
            let mut d = clean;
            d.extend_from_slice(&templates()[0]);
            let before = rig.stats().messages_decoded;
            let _ = rig.link.handle_datagram(from, &d, &mut rig.sim);
            prop_assert_eq!(rig.stats().messages_decoded, before + 1);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// pymavlink.

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("TOUCHDOWN_PYTHON") {
        return PathBuf::from(p);
    }
    let workspace = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let venv = workspace.join(".venv/bin/python");
    assert!(
        venv.exists(),
        "no Python for the pymavlink interop test: {} does not exist. Run scripts/setup (it \
         creates <workspace>/.venv with pymavlink) or set TOUCHDOWN_PYTHON to an interpreter \
         that has pymavlink",
        venv.display()
    );
    venv
}

#[test]
fn pymavlink_flies_offboard_and_lands() {
    let py = python();
    let probe = Command::new(&py)
        .args(["-c", "import pymavlink"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e} (run scripts/setup)", py.display()));
    assert!(
        probe.status.success(),
        "{} cannot import pymavlink (run scripts/setup): {}",
        py.display(),
        String::from_utf8_lossy(&probe.stderr)
    );
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/py/px4_offboard_land.py");
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut rig = Rig::hovering(-2.5, 0.0, sink.local_addr().unwrap());
    let mut child = Command::new(&py)
        .arg(&script)
        .args(["--port", &rig.addr().port().to_string(), "--timeout", "18"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The script runs on the wall clock: run the simulator in real time.
    let start = Instant::now();
    let limit = Duration::from_secs(22);
    let status = loop {
        rig.tick();
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "pymavlink script did not finish in {limit:?}\nstdout:\n{}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let ahead = Duration::from_secs_f64(rig.t_s()).saturating_sub(start.elapsed());
        std::thread::sleep(ahead);
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("pymavlink stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(
        status.success(),
        "pymavlink script failed ({status}):\n{stderr}"
    );
    assert!(stdout.contains("\"ok\": true"), "{stdout}");
    let st = rig.sim.state();
    assert!(!st.armed && st.on_ground_contact, "{st:?}");
    let s = rig.stats();
    assert!(
        s.commands_received >= 3 && s.setpoints_applied > 20,
        "{s:?}"
    );
    assert_stats_add_up(&s);
    // Keep the real-time budget in view.
    println!(
        "pymavlink run: {:.1} s wall, {:.1} s sim",
        start.elapsed().as_secs_f64(),
        rig.t_s()
    );
}

/// STATUSTEXT payloads a client received (severity, text; chunks as sent).
fn statustexts(c: &Client) -> Vec<(u8, String)> {
    c.rx.iter()
        .filter(|r| r.msg_id == mav::STATUSTEXT_DATA::ID)
        .map(|r| {
            let text: Vec<u8> = (1..51)
                .map(|i| r.payload_u8(i))
                .take_while(|b| *b != 0)
                .collect();
            (r.payload_u8(0), String::from_utf8_lossy(&text).into_owned())
        })
        .collect()
}

#[test]
fn takeoff_reposition_position_and_attitude_targets_as_px4() {
    let sim = Simulator::new_on_ground(SimConfig::default(), [0.0, 0.0], 0.0, 4).unwrap();
    let mut rig = Rig::new(sim, "127.0.0.1:9".parse().unwrap());
    // A ground station (GCS heartbeat) gets STATUSTEXT; a companion does not.
    let mut gcs = Client::new(rig.addr(), 255, 190);
    let mut companion = Client::new(rig.addr(), 1, 196);
    let gcs_heartbeat = |c: &mut Client| {
        c.send(&MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: mav::MavType::MAV_TYPE_GCS,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: mav::MavModeFlag::empty(),
            system_status: mav::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
    };
    gcs_heartbeat(&mut gcs);
    companion.heartbeat();
    let mut k = 0usize;
    let mut keep_alive = |_: &mut Rig, cl: &mut [&mut Client]| {
        k += 1;
        if k.is_multiple_of(250) {
            gcs_heartbeat(cl[0]);
        }
    };
    rig.run(5.1, &mut [&mut gcs, &mut companion], &mut keep_alive);

    // NAV_TAKEOFF with NaN altitude while disarmed: selected; arming enters it.
    let nan = f32::NAN;
    gcs.command_long((1, 1), mav::MavCmd::MAV_CMD_NAV_TAKEOFF, [nan; 7]);
    assert_eq!(rig.wait_ack(&mut gcs, 22).1.result, RESULT_ACCEPTED);
    gcs.command_long(
        (1, 1),
        mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(rig.wait_ack(&mut gcs, 400).1.result, RESULT_ACCEPTED);
    assert_eq!(rig.sim.state().mode, FlightMode::Takeoff);
    let mut saw_takeoff_state = false;
    rig.run(9.0, &mut [&mut gcs, &mut companion], |r, cl| {
        keep_alive(r, cl);
        saw_takeoff_state |= cl[0].rx.iter().rev().take(20).any(|x| {
            matches!(&x.msg, Some(MavMessage::EXTENDED_SYS_STATE(s))
                if s.landed_state == mav::MavLandedState::MAV_LANDED_STATE_TAKEOFF)
        });
    });
    let st = rig.sim.state();
    let height = rig.sim.home_ned_m()[2] - st.position_ned_m[2];
    assert_eq!(
        st.mode,
        FlightMode::Hold,
        "AUTO.TAKEOFF hands over to AUTO.LOITER"
    );
    assert!(
        (height - 2.5).abs() < 0.3,
        "took off to {height:.2} m, not MIS_TAKEOFF_ALT"
    );
    assert!(
        saw_takeoff_state,
        "no MAV_LANDED_STATE_TAKEOFF while climbing"
    );
    let texts = statustexts(&gcs);
    for want in [
        "Armed by external command",
        "Using default takeoff altitude: 2.5 m",
        "Takeoff detected",
    ] {
        assert!(
            texts
                .iter()
                .any(|(sev, t)| t.starts_with(want) && *sev == 6),
            "no INFO \"{want}\" in {texts:?}"
        );
    }
    assert!(
        statustexts(&companion).is_empty(),
        "STATUSTEXT went to a non-GCS peer"
    );

    // DO_REPOSITION 6 m north at 2 m/s (COMMAND_INT, degE7), keeping the altitude.
    let (lat0, lon0, _) = rig.link.config().home();
    let dlat = (6.0 / 6_371_000.0_f64).to_degrees();
    let mut p = vec![0u8; 35];
    p[0..4].copy_from_slice(&2.0f32.to_le_bytes()); // param1 speed
    p[4..8].copy_from_slice(&1.0f32.to_le_bytes()); // param2 CHANGE_MODE
    p[12..16].copy_from_slice(&f32::NAN.to_le_bytes()); // param4 yaw
    p[16..20].copy_from_slice(&(((lat0 + dlat) * 1e7).round() as i32).to_le_bytes());
    p[20..24].copy_from_slice(&((lon0 * 1e7).round() as i32).to_le_bytes());
    p[24..28].copy_from_slice(&f32::NAN.to_le_bytes()); // z: keep
    p[28..30].copy_from_slice(&192u16.to_le_bytes());
    p[30] = 1;
    p[31] = 1;
    p[32] = 6; // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    gcs.send_raw(mav::COMMAND_INT_DATA::ID, &p);
    assert_eq!(rig.wait_ack(&mut gcs, 192).1.result, RESULT_ACCEPTED);
    rig.run(7.0, &mut [&mut gcs], &mut keep_alive);
    let st = rig.sim.state();
    assert_eq!(st.mode, FlightMode::Hold);
    assert!(
        (st.position_ned_m[0] - 6.0).abs() < 0.3 && st.position_ned_m[1].abs() < 0.3,
        "reposition ended at {:?}",
        st.position_ned_m
    );

    // OFFBOARD with a LOCAL_NED position target and a yaw angle (mask 2552).
    let target = [4.0f32, 2.0, -3.0];
    let mut j = 0usize;
    let mut stream_target = |r: &mut Rig, cl: &mut [&mut Client]| {
        keep_alive(r, cl);
        j += 1;
        if j.is_multiple_of(12) {
            cl[0].send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms: 0,
                    x: target[0],
                    y: target[1],
                    z: target[2],
                    vx: 0.0,
                    vy: 0.0,
                    vz: 0.0,
                    afx: 0.0,
                    afy: 0.0,
                    afz: 0.0,
                    yaw: 0.5,
                    yaw_rate: 0.0,
                    type_mask: mav::PositionTargetTypemask::from_bits_truncate(2552),
                    target_system: 1,
                    target_component: 1,
                    coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
                },
            ));
        }
    };
    rig.run(0.5, &mut [&mut gcs], &mut stream_target);
    gcs.set_mode_cmd(1.0, Px4CustomMode::OFFBOARD);
    assert_eq!(rig.wait_ack(&mut gcs, 176).1.result, RESULT_ACCEPTED);
    rig.run(8.0, &mut [&mut gcs], &mut stream_target);
    let st = rig.sim.state();
    let err: f64 = (0..3)
        .map(|i| (st.position_ned_m[i] - f64::from(target[i])).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        err < 0.2,
        "position target missed by {err:.2} m: {:?}",
        st.position_ned_m
    );
    assert!((st.yaw_rad - 0.5).abs() < 0.05, "yaw {:.3}", st.yaw_rad);

    // SET_ATTITUDE_TARGET: level, at hover thrust, keeps it up (within a metre over 2 s).
    let hover = rig.sim.config().vehicle.hover_thrust_fraction() as f32;
    let mut n = 0usize;
    let z0 = rig.sim.state().position_ned_m[2];
    rig.run(2.0, &mut [&mut gcs], |r, cl| {
        keep_alive(r, cl);
        n += 1;
        if n.is_multiple_of(12) {
            cl[0].send(&MavMessage::SET_ATTITUDE_TARGET(
                mav::SET_ATTITUDE_TARGET_DATA {
                    time_boot_ms: 0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    body_roll_rate: 0.0,
                    body_pitch_rate: 0.0,
                    body_yaw_rate: 0.0,
                    thrust: hover,
                    target_system: 1,
                    target_component: 1,
                    type_mask: mav::AttitudeTargetTypemask::from_bits_truncate(7),
                },
            ));
        }
    });
    let st = rig.sim.state();
    assert_eq!(
        st.mode,
        FlightMode::Offboard,
        "attitude setpoints keep OFFBOARD"
    );
    assert!(
        (st.position_ned_m[2] - z0).abs() < 1.0,
        "{z0} → {:?}",
        st.position_ned_m
    );
    assert!(
        st.roll_rad.abs() < 0.05 && st.pitch_rad.abs() < 0.05,
        "{st:?}"
    );

    // BODY_OFFSET_NED: PX4's CRITICAL text for every message, and with no valid setpoint the
    // offboard-loss failsafe follows (the default config's action: land).
    let before = statustexts(&gcs).len();
    let mut m = 0usize;
    rig.run(2.0, &mut [&mut gcs], |r, cl| {
        keep_alive(r, cl);
        m += 1;
        if m.is_multiple_of(12) {
            cl[0].velocity(mav::MavFrame::MAV_FRAME_BODY_OFFSET_NED, [0.0; 3], 0.0);
        }
    });
    // 61 bytes: two chunks, as PX4 splits it.
    let texts = statustexts(&gcs);
    let new = &texts[before..];
    assert!(
        new.windows(2).any(|w| w[0]
            == (
                2,
                "SET_POSITION_TARGET_LOCAL_NED coordinate frame 9 u".to_string()
            )
            && w[1] == (2, "nsupported\t".to_string())),
        "{texts:?}"
    );
    assert!(
        texts[before..]
            .iter()
            .any(|(_, t)| t.starts_with("Failsafe activated"))
    );
    assert_eq!(rig.sim.state().mode, FlightMode::Land);
    assert_stats_add_up(&rig.stats());
}
