//! The link against a vehicle over real UDP sockets: the wire format of what we send,
//! commands with ack, retry and timeout, link loss and regain, takeover.
#![allow(clippy::unwrap_used, clippy::expect_used, deprecated)] // MAV_FRAME_BODY_NED and SET_MODE are what PX4 uses.

mod common;

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use common::{ARDUPILOT, PX4, Vehicle, decode_all, test_config, wait_event, wait_for};
use mavlink_link::mavlink::dialects::common::{MavCmd, MavFrame, MavMessage, MavType};
use mavlink_link::modes::px4;
use mavlink_link::{
    Autopilot, CommandError, LandingTarget, Link, LinkConfig, LinkError, LinkEvent, OutputMode,
    Request, VELOCITY_TYPE_MASK,
};
use msgs::VelocityCommand;

const POSCTL: u32 = 3 << 16;
const OFFBOARD: u32 = 6 << 16;
const SECOND: Duration = Duration::from_secs(1);

fn connected(config: &LinkConfig, autopilot: u8, mode: u32) -> (Link, Vehicle) {
    let link = Link::connect(config).unwrap();
    let vehicle = Vehicle::start(link.local_addr().unwrap(), autopilot, mode);
    wait_for("link up", SECOND, || link.snapshot(0).link_ok);
    (link, vehicle)
}

fn command_longs(
    v: &Vehicle,
) -> Vec<(
    Instant,
    mavlink_link::mavlink::dialects::common::COMMAND_LONG_DATA,
)> {
    v.messages(|_, m| match m {
        MavMessage::COMMAND_LONG(c) => Some(c.clone()),
        _ => None,
    })
}

fn setpoints(
    v: &Vehicle,
) -> Vec<(
    Instant,
    mavlink_link::mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA,
)> {
    v.messages(|_, m| match m {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s.clone()),
        _ => None,
    })
}

#[test]
fn heartbeat_and_setpoint_stream_on_the_wire() {
    let config = LinkConfig {
        setpoint_rate_hz: 30.0,
        ..test_config()
    };
    let (link, vehicle) = connected(&config, PX4, POSCTL);
    let command = VelocityCommand {
        vx_mps: 1.0,
        vy_mps: -2.0,
        vz_mps: 0.5,
        yaw_rate_radps: 0.25,
    };
    let t_start = Instant::now();
    link.set_velocity(command);
    std::thread::sleep(Duration::from_millis(1000));
    link.stop_stream();
    let t_stop = Instant::now();
    std::thread::sleep(Duration::from_millis(200));

    let sps = setpoints(&vehicle);
    let during: Vec<_> = sps.iter().filter(|(t, _)| *t <= t_stop).collect();
    assert!(
        (28..=34).contains(&during.len()),
        "{} setpoints in 1 s at 30 Hz",
        during.len()
    );
    assert!(
        sps.iter()
            .all(|(t, _)| *t <= t_stop + Duration::from_millis(20)),
        "stream stopped"
    );
    let first = sps.first().unwrap().0;
    assert!(
        first - t_start < Duration::from_millis(20),
        "first setpoint at once"
    );
    let max_gap = during.windows(2).map(|w| w[1].0 - w[0].0).max().unwrap();
    assert!(max_gap < Duration::from_millis(60), "gap {max_gap:?}");
    for (_, s) in &during {
        assert_eq!(s.coordinate_frame, MavFrame::MAV_FRAME_BODY_NED);
        assert_eq!(s.type_mask.bits(), VELOCITY_TYPE_MASK);
        assert_eq!(VELOCITY_TYPE_MASK, 1479);
        assert_eq!((s.vx, s.vy, s.vz, s.yaw_rate), (1.0, -2.0, 0.5, 0.25));
        assert_eq!((s.target_system, s.target_component), (1, 1));
    }
    let heartbeats = vehicle.messages(|h, m| match m {
        MavMessage::HEARTBEAT(hb) => Some((*h, hb.clone())),
        _ => None,
    });
    assert!(
        heartbeats.len() >= 10,
        "{} heartbeats at 10 Hz",
        heartbeats.len()
    );
    for (_, (h, hb)) in &heartbeats {
        assert_eq!((h.system_id, h.component_id), (1, 191));
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    }
    let stats = link.stats();
    assert_eq!(stats.tx.setpoints as usize, sps.len());
    assert!(stats.rx.heartbeats > 10);
    link.close();
}

#[test]
fn offboard_request_sends_set_mode_then_do_set_mode() {
    let (link, vehicle) = connected(&test_config(), PX4, POSCTL);
    link.set_velocity(VelocityCommand::default());
    assert_eq!(link.request_blocking(Request::Offboard), Ok(()));
    let set_modes = vehicle.messages(|_, m| match m {
        #[allow(deprecated)]
        MavMessage::SET_MODE(s) => Some((s.custom_mode, s.base_mode.bits(), s.target_system)),
        _ => None,
    });
    assert_eq!(set_modes[0].1, (OFFBOARD, 1, 1));
    let c = &command_longs(&vehicle)[0].1;
    assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!((c.param1, c.param2, c.param3), (1.0, 6.0, 0.0));
    assert_eq!(
        (c.target_system, c.target_component, c.confirmation),
        (1, 1, 0)
    );
    wait_for("offboard in snapshot", SECOND, || link.snapshot(0).offboard);
    let events = wait_event(&link, SECOND, |e| {
        matches!(e, LinkEvent::CommandResult { .. })
    });
    assert!(events.iter().any(|e| matches!(
        e,
        LinkEvent::CommandResult {
            request: Request::Offboard,
            result: Ok(()),
            ..
        }
    )));
    link.close();
}

#[test]
fn retries_increment_confirmation_until_acked() {
    let (link, vehicle) = connected(&test_config(), PX4, OFFBOARD);
    vehicle.control.ignore_commands.store(2, Ordering::Relaxed);
    let t0 = Instant::now();
    assert_eq!(link.request_blocking(Request::Hold), Ok(()));
    let cmds = command_longs(&vehicle);
    let confirmations: Vec<u8> = cmds.iter().map(|(_, c)| c.confirmation).collect();
    assert_eq!(confirmations, vec![0, 1, 2]);
    assert!(cmds.iter().all(|(_, c)| (c.param2, c.param3) == (4.0, 3.0)));
    let spacing = cmds[2].0 - cmds[1].0;
    assert!(
        spacing >= Duration::from_millis(90) && spacing < Duration::from_millis(200),
        "{spacing:?}"
    );
    assert!(t0.elapsed() < Duration::from_millis(500));
    wait_for("AUTO.LOITER", SECOND, || {
        link.telemetry().heartbeat.unwrap().value.custom_mode == px4::custom_mode(4, 3)
    });
    link.close();
}

#[test]
fn timeout_after_every_attempt_and_rejection() {
    let (link, vehicle) = connected(&test_config(), PX4, OFFBOARD);
    vehicle
        .control
        .ignore_commands
        .store(1000, Ordering::Relaxed);
    let t0 = Instant::now();
    assert_eq!(
        link.request_blocking(Request::Land),
        Err(CommandError::Timeout { attempts: 3 })
    );
    let elapsed = t0.elapsed();
    assert!(
        elapsed >= Duration::from_millis(290) && elapsed < Duration::from_millis(600),
        "{elapsed:?}"
    );
    let cmds = command_longs(&vehicle);
    assert_eq!(cmds.len(), 3);
    assert!(
        cmds.iter()
            .all(|(_, c)| c.command == MavCmd::MAV_CMD_NAV_LAND)
    );
    assert!(cmds[0].1.param4.is_nan() && cmds[0].1.param5.is_nan());

    vehicle.control.ignore_commands.store(0, Ordering::Relaxed);
    vehicle.control.result.store(2, Ordering::Relaxed);
    assert_eq!(
        link.request_blocking(Request::ReturnToLaunch),
        Err(CommandError::Rejected { result: 2 })
    );
    link.close();
}

#[test]
fn arming_only_when_allowed() {
    let (link, vehicle) = connected(&test_config(), PX4, POSCTL);
    vehicle.control.armed.store(false, Ordering::Relaxed);
    assert_eq!(
        link.request_blocking(Request::Arm),
        Err(CommandError::NotAllowed)
    );
    std::thread::sleep(Duration::from_millis(50));
    assert!(command_longs(&vehicle).is_empty());
    link.close();
    drop(vehicle);

    let config = LinkConfig {
        allow_arming: true,
        ..test_config()
    };
    let (link, vehicle) = connected(&config, PX4, POSCTL);
    vehicle.control.armed.store(false, Ordering::Relaxed);
    wait_for("disarmed", SECOND, || !link.snapshot(0).armed);
    link.drain_events();
    assert_eq!(link.request_blocking(Request::Arm), Ok(()));
    let c = &command_longs(&vehicle)[0].1;
    assert_eq!(
        (c.command, c.param1),
        (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    );
    wait_event(&link, SECOND, |e| *e == LinkEvent::Armed);
    link.close();
}

#[test]
fn no_link_fails_fast() {
    let link = Link::connect(&test_config()).unwrap();
    let t0 = Instant::now();
    assert_eq!(
        link.request_blocking(Request::Land),
        Err(CommandError::NoLink)
    );
    assert!(t0.elapsed() < Duration::from_millis(100));
    assert!(!link.snapshot(0).link_ok);
    link.close();
}

#[test]
fn link_loss_stops_the_stream_and_regains() {
    let (link, vehicle) = connected(&test_config(), PX4, OFFBOARD);
    let events = wait_event(&link, SECOND, |e| matches!(e, LinkEvent::Connected { .. }));
    assert!(events.contains(&LinkEvent::Connected {
        autopilot: PX4,
        vehicle_type: 2
    }));
    link.set_velocity(VelocityCommand {
        vx_mps: 0.3,
        ..Default::default()
    });
    wait_for("setpoints", SECOND, || setpoints(&vehicle).len() > 5);
    vehicle
        .control
        .heartbeats_on
        .store(false, Ordering::Relaxed);
    let t_off = Instant::now();
    let events = wait_event(&link, SECOND, |e| matches!(e, LinkEvent::Lost { .. }));
    let t_lost = Instant::now();
    let silent = events
        .iter()
        .find_map(|e| match e {
            LinkEvent::Lost { silent_s } => Some(*silent_s),
            _ => None,
        })
        .unwrap();
    assert!((0.3..0.45).contains(&silent), "silent {silent}");
    let detect = t_lost - t_off;
    assert!(
        detect < Duration::from_millis(450),
        "loss noticed after {detect:?}"
    );
    assert!(!link.streaming());
    assert!(!link.snapshot(0).link_ok && !link.snapshot(0).offboard);
    std::thread::sleep(Duration::from_millis(100));
    let late = setpoints(&vehicle)
        .into_iter()
        .filter(|(t, _)| *t > t_lost + Duration::from_millis(10))
        .count();
    assert_eq!(late, 0, "setpoints after link loss");
    vehicle.control.heartbeats_on.store(true, Ordering::Relaxed);
    wait_event(&link, SECOND, |e| *e == LinkEvent::Regained);
    assert!(link.snapshot(0).link_ok);
    assert!(
        !link.streaming(),
        "the stream stays stopped until the daemon restarts it"
    );
    link.close();
}

#[test]
fn pilot_leaving_offboard_is_a_takeover() {
    let (link, vehicle) = connected(&test_config(), PX4, OFFBOARD);
    link.set_velocity(VelocityCommand {
        vy_mps: 0.2,
        ..Default::default()
    });
    wait_for("setpoints", SECOND, || setpoints(&vehicle).len() > 3);
    link.drain_events();
    vehicle.control.custom_mode.store(POSCTL, Ordering::Relaxed);
    let events = wait_event(&link, SECOND, |e| matches!(e, LinkEvent::Takeover { .. }));
    let t_takeover = Instant::now();
    assert!(events.contains(&LinkEvent::ModeChanged {
        from: Some("OFFBOARD".into()),
        to: "POSCTL".into()
    }));
    assert!(events.contains(&LinkEvent::Takeover {
        mode: "POSCTL".into()
    }));
    assert!(!link.streaming());
    std::thread::sleep(Duration::from_millis(100));
    let late = setpoints(&vehicle)
        .into_iter()
        .filter(|(t, _)| *t > t_takeover + Duration::from_millis(10))
        .count();
    assert_eq!(late, 0);
    link.close();
}

#[test]
fn our_own_mode_change_is_not_a_takeover() {
    let (link, vehicle) = connected(&test_config(), PX4, POSCTL);
    link.set_velocity(VelocityCommand::default());
    assert_eq!(link.request_blocking(Request::Offboard), Ok(()));
    wait_for("offboard", SECOND, || link.snapshot(0).offboard);
    assert_eq!(link.request_blocking(Request::Land), Ok(()));
    let events = wait_event(
        &link,
        SECOND,
        |e| matches!(e, LinkEvent::ModeChanged { to, .. } if to == "AUTO.LAND"),
    );
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, LinkEvent::Takeover { .. })),
        "{events:?}"
    );
    assert!(
        command_longs(&vehicle)
            .iter()
            .any(|(_, c)| c.command == MavCmd::MAV_CMD_NAV_LAND)
    );
    link.close();
}

#[test]
fn ardupilot_guided_by_do_set_mode_and_takeover_to_loiter() {
    let config = LinkConfig {
        autopilot: Autopilot::ArduPilot.into(),
        ..test_config()
    };
    let (link, vehicle) = connected(&config, ARDUPILOT, 5);
    link.set_velocity(VelocityCommand::default());
    assert_eq!(link.request_blocking(Request::Guided), Ok(()));
    let c = &command_longs(&vehicle)[0].1;
    assert_eq!(
        (c.command, c.param1, c.param2),
        (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0)
    );
    #[allow(deprecated)]
    let set_modes = vehicle.messages(|_, m| matches!(m, MavMessage::SET_MODE(_)).then_some(()));
    assert!(
        set_modes.is_empty(),
        "ArduPilot modes go by MAV_CMD_DO_SET_MODE only"
    );
    let events = wait_event(
        &link,
        SECOND,
        |e| matches!(e, LinkEvent::ModeChanged { to, .. } if to == "GUIDED"),
    );
    assert!(events.contains(&LinkEvent::ModeChanged {
        from: None,
        to: "LOITER".into()
    }));
    assert!(link.snapshot(0).offboard);
    vehicle.control.custom_mode.store(5, Ordering::Relaxed);
    wait_event(&link, SECOND, |e| {
        *e == LinkEvent::Takeover {
            mode: "LOITER".into(),
        }
    });
    assert!(!link.streaming());
    link.close();
}

#[test]
fn landing_target_output_mode() {
    let config = LinkConfig {
        output: OutputMode::LandingTarget,
        ..test_config()
    };
    let (link, vehicle) = connected(&config, PX4, POSCTL);
    link.set_velocity(VelocityCommand {
        vx_mps: 1.0,
        ..Default::default()
    });
    let target = LandingTarget {
        time_usec: 123_456_789,
        angle_x_rad: 0.1,
        angle_y_rad: -0.05,
        distance_m: 3.5,
        size_x_rad: 0.2,
        size_y_rad: 0.21,
        position_ned_m: None,
    };
    link.send_landing_target(&target);
    std::thread::sleep(Duration::from_millis(100));
    assert!(setpoints(&vehicle).is_empty());
    let lts = vehicle.messages(|_, m| match m {
        MavMessage::LANDING_TARGET(l) => Some(l.clone()),
        _ => None,
    });
    assert_eq!(lts.len(), 1);
    let l = &lts[0].1;
    assert_eq!(l.frame, MavFrame::MAV_FRAME_BODY_FRD);
    assert_eq!(
        (
            l.time_usec,
            l.angle_x,
            l.angle_y,
            l.distance,
            l.size_x,
            l.size_y
        ),
        (123_456_789, 0.1, -0.05, 3.5, 0.2, 0.21)
    );
    let stats = link.stats();
    assert_eq!(
        (
            stats.tx.wrong_output_mode,
            stats.tx.landing_targets,
            stats.tx.setpoints
        ),
        (1, 1, 0)
    );
    link.close();
}

#[test]
fn udpout_sends_to_the_given_address() {
    let fcu = UdpSocket::bind("127.0.0.1:0").unwrap();
    fcu.set_read_timeout(Some(SECOND)).unwrap();
    let config = LinkConfig {
        url: format!("udpout:{}", fcu.local_addr().unwrap()),
        ..test_config()
    };
    let link = Link::connect(&config).unwrap();
    let mut buf = [0u8; 512];
    let (n, from) = fcu.recv_from(&mut buf).unwrap();
    assert_eq!(from.port(), link.local_addr().unwrap().port());
    let msgs = decode_all(&buf[..n]);
    assert!(matches!(msgs[0].1, MavMessage::HEARTBEAT(_)));
    // Answer as a vehicle; the link counts us.
    let mut enc = mavlink_link::Encoder::new(1, 1, None, 0);
    let hb = mavlink_link::mavlink::dialects::common::HEARTBEAT_DATA {
        custom_mode: OFFBOARD,
        autopilot: mavlink_link::mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_PX4,
        ..Default::default()
    };
    fcu.send_to(&enc.encode(&MavMessage::HEARTBEAT(hb)), from)
        .unwrap();
    wait_for("link up", SECOND, || link.snapshot(0).link_ok);
    assert!(link.snapshot(0).offboard);
    link.close();
}

#[test]
fn serial_open_error_names_the_device() {
    let config = LinkConfig {
        url: "serial:/dev/touchdown-no-such-tty:921600".into(),
        ..Default::default()
    };
    let e = Link::connect(&config).unwrap_err();
    assert!(matches!(e, LinkError::Serial { .. }), "{e:?}");
    assert!(e.to_string().contains("/dev/touchdown-no-such-tty"), "{e}");
    let bad = LinkConfig {
        setpoint_rate_hz: 5.0,
        ..Default::default()
    };
    assert!(
        Link::connect(&bad)
            .unwrap_err()
            .to_string()
            .contains("setpoint_rate_hz")
    );
}

#[test]
fn close_is_prompt() {
    let (link, _vehicle) = connected(&test_config(), PX4, OFFBOARD);
    link.set_velocity(VelocityCommand::default());
    let t0 = Instant::now();
    link.close();
    assert!(
        t0.elapsed() < Duration::from_millis(200),
        "{:?}",
        t0.elapsed()
    );
}

#[test]
fn late_twin_ack_is_not_taken_for_the_next_command() {
    // PX4 answers both SET_MODE and DO_SET_MODE. The second ACK of an accepted OFFBOARD
    // arrives after the next request (HOLD, which this vehicle denies) was sent.
    let (link, vehicle) = connected(&test_config(), PX4, POSCTL);
    vehicle.control.ack_set_mode.store(true, Ordering::Relaxed);
    vehicle.control.deny_main_mode.store(4, Ordering::Relaxed);
    vehicle
        .control
        .command_ack_delay_ms
        .store(30, Ordering::Relaxed);
    link.set_velocity(VelocityCommand::default());
    let offboard = link.request(Request::Offboard);
    let hold = link.request(Request::Hold);
    let mut results = Vec::new();
    wait_event(&link, 2 * SECOND, |e| {
        if let LinkEvent::CommandResult { id, result, .. } = e {
            results.push((*id, result.clone()));
        }
        results.len() == 2
    });
    assert_eq!(
        results,
        vec![
            (offboard, Ok(())),
            (hold, Err(CommandError::Rejected { result: 2 }))
        ]
    );
    link.close();
}
