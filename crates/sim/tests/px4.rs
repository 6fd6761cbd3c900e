//! PX4 emulation: step responses, limits, modes, the offboard rules, landing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{cmd, horizontal_distance, offboard_at, step_metrics, stream, tilt_rad};
use msgs::LandedState;
use sim::{
    DisarmReason, FlightMode, OffboardLossAction, SimConfig, SimError, SimEventKind, Simulator,
};

#[test]
fn forward_velocity_step_in_body_frame() {
    let yaw = 0.7;
    let mut s = offboard_at(SimConfig::default(), -3.5, yaw, 1);
    let mut fwd = Vec::new();
    let mut worst_side: f64 = 0.0;
    let mut worst_dz: f64 = 0.0;
    stream(&mut s, &cmd(1.0, 0.0, 0.0, 0.0), 5.0, |t, st| {
        // Body forward / right velocity (the heading does not change).
        let (sy, cy) = yaw.sin_cos();
        let v = st.velocity_ned_mps;
        fwd.push((t, cy * v[0] + sy * v[1]));
        worst_side = worst_side.max((-sy * v[0] + cy * v[1]).abs());
        worst_dz = worst_dz.max((st.position_ned_m[2] + 3.5).abs());
    });
    let m = step_metrics(&fwd, 1.0, 0.1);
    println!("forward 1 m/s step: {m:?}");
    assert!(m.settle_s <= 2.5, "{m:?}");
    assert!(m.overshoot < 0.25, "{m:?}");
    assert!(worst_side < 0.05, "sideways {worst_side}");
    assert!(worst_dz < 0.05, "height changed by {worst_dz}");
}

#[test]
fn sideways_velocity_step_in_body_frame() {
    // Body right with yaw −1.2: the NED direction is (−sin ψ, cos ψ).
    let yaw: f64 = -1.2;
    let mut s = offboard_at(SimConfig::default(), -3.5, yaw, 1);
    stream(&mut s, &cmd(0.0, 1.0, 0.0, 0.0), 4.0, |_, _| {});
    let v = s.state().velocity_ned_mps;
    let (sy, cy) = yaw.sin_cos();
    assert!(
        (v[0] - (-sy)).abs() < 0.1 && (v[1] - cy).abs() < 0.1,
        "{v:?}"
    );
}

#[test]
fn vertical_velocity_step() {
    let mut s = offboard_at(SimConfig::default(), -6.0, 0.0, 1);
    let mut vz = Vec::new();
    stream(&mut s, &cmd(0.0, 0.0, 0.5, 0.0), 4.0, |t, st| {
        vz.push((t, st.velocity_ned_mps[2]))
    });
    let m = step_metrics(&vz, 0.5, 0.1);
    println!("down 0.5 m/s step: {m:?}");
    assert!(m.settle_s <= 2.5, "{m:?}");
    assert!(m.overshoot < 0.25, "{m:?}");
    // And up, limited to MPC_Z_VEL_MAX_UP.
    let mut s = offboard_at(SimConfig::default(), -6.0, 0.0, 1);
    let mut up = Vec::new();
    stream(&mut s, &cmd(0.0, 0.0, -10.0, 0.0), 4.0, |t, st| {
        up.push((t, -st.velocity_ned_mps[2]))
    });
    let peak = up.iter().map(|s| s.1).fold(0.0, f64::max);
    assert!(peak > 2.8 && peak < 3.0 * 1.25, "climb {peak}");
}

#[test]
fn yaw_rate_step() {
    let mut s = offboard_at(SimConfig::default(), -3.5, 0.2, 1);
    let mut rate = Vec::new();
    let mut prev_yaw = s.state().yaw_rad;
    stream(&mut s, &cmd(0.0, 0.0, 0.0, 0.5), 3.0, |t, st| {
        let d = sim_wrap(st.yaw_rad - prev_yaw);
        prev_yaw = st.yaw_rad;
        rate.push((t, d / 0.02));
    });
    let m = step_metrics(&rate, 0.5, 0.1);
    println!("yaw rate 0.5 rad/s step: {m:?}");
    assert!(m.settle_s <= 1.0, "{m:?}");
    // Clockwise seen from above: yaw increases.
    assert!(rate.last().unwrap().1 > 0.45);
}

fn sim_wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

#[test]
fn tilt_and_speed_are_limited_for_a_huge_setpoint() {
    let p = SimConfig::default().px4;
    let mut s = offboard_at(SimConfig::default(), -20.0, 0.0, 1);
    let mut max_tilt: f64 = 0.0;
    let mut max_speed: f64 = 0.0;
    let mut max_dz: f64 = 0.0;
    stream(&mut s, &cmd(20.0, 0.0, 0.0, 0.0), 12.0, |_, st| {
        max_tilt = max_tilt.max(tilt_rad(st));
        let v = st.velocity_ned_mps;
        max_speed = max_speed.max((v[0] * v[0] + v[1] * v[1]).sqrt());
        max_dz = max_dz.max((st.position_ned_m[2] + 20.0).abs());
    });
    println!(
        "20 m/s setpoint: max tilt {:.2}°, max speed {max_speed:.2} m/s, max height change {max_dz:.2} m",
        max_tilt.to_degrees()
    );
    assert!(
        max_tilt.to_degrees() <= p.mpc_tiltmax_air_deg + 1.5,
        "{}",
        max_tilt.to_degrees()
    );
    assert!(
        max_tilt.to_degrees() > p.mpc_tiltmax_air_deg - 3.0,
        "limit never reached"
    );
    assert!(max_speed <= p.mpc_xy_vel_max_mps * 1.05, "{max_speed}");
    assert!(max_speed > p.mpc_xy_vel_max_mps * 0.9, "{max_speed}");
    assert!(max_dz < 2.0, "{max_dz}");
}

#[test]
fn hold_keeps_position_in_calm_air() {
    let start = [5.0, -3.0, -3.5];
    let mut s = Simulator::new_hovering(SimConfig::default(), start, 1.0, 1).unwrap();
    assert_eq!(s.state().mode, FlightMode::Hold);
    let mut worst: f64 = 0.0;
    for _ in 0..500 {
        s.step(0.02);
        let p = s.state().position_ned_m;
        let d = ((p[0] - start[0]).powi(2) + (p[1] - start[1]).powi(2) + (p[2] - start[2]).powi(2))
            .sqrt();
        worst = worst.max(d);
    }
    assert!(worst < 0.1, "{worst}");
    assert!((s.state().yaw_rad - 1.0).abs() < 0.01);
    // Hold after flying: it goes back to where Hold was entered and stays there.
    let mut s = offboard_at(SimConfig::default(), -3.5, 0.0, 1);
    stream(&mut s, &cmd(1.0, 0.5, 0.0, 0.0), 3.0, |_, _| {});
    let entry = s.state().position_ned_m;
    s.request_mode(FlightMode::Hold).unwrap();
    s.step(8.0);
    let d = horizontal_distance(s.state().position_ned_m, entry);
    assert!(d < 0.1, "{d}");
    assert!((s.state().position_ned_m[2] - entry[2]).abs() < 0.1);
}

#[test]
fn land_descends_at_land_speed_detects_landing_and_disarms() {
    let mut s = Simulator::new_hovering(SimConfig::default(), [1.0, 1.0, -3.0], 0.5, 1).unwrap();
    s.request_mode(FlightMode::Land).unwrap();
    let mut t_25 = None;
    let mut t_10 = None;
    let mut saw_landing_state = false;
    let mut t: f64 = 0.0;
    while t < 20.0 && s.state().armed {
        s.step(0.02);
        t += 0.02;
        let st = s.state();
        let h = -st.position_ned_m[2];
        if h < 2.0 && t_25.is_none() {
            t_25 = Some(t);
        }
        if h < 0.5 && t_10.is_none() {
            t_10 = Some(t);
        }
        if s.telemetry().landed == LandedState::Landing {
            saw_landing_state = true;
        }
        assert!(horizontal_distance(st.position_ned_m, [1.0, 1.0, 0.0]) < 0.1);
    }
    let rate: f64 = 1.5 / (t_10.unwrap() - t_25.unwrap());
    println!("land: descent {rate:.3} m/s between 2.0 m and 0.5 m");
    assert!((rate - 0.7).abs() < 0.05, "{rate}");
    assert!(saw_landing_state);
    let events = s.drain_events();
    let landed_at = events
        .iter()
        .find(|e| e.kind == SimEventKind::LandDetected)
        .expect("land detected")
        .t_ns;
    let disarmed_at = events
        .iter()
        .find(|e| {
            e.kind
                == SimEventKind::Disarmed {
                    reason: DisarmReason::AutoLanded,
                }
        })
        .expect("auto disarm")
        .t_ns;
    let gap = (disarmed_at - landed_at) as f64 * 1e-9;
    assert!((gap - 2.0).abs() < 0.01, "disarmed {gap} s after landing");
    // The vehicle reached the ground at ~ (3 − 0.1) / 0.7 s; detection within ~1.5 s of that.
    let landed_s = landed_at as f64 * 1e-9;
    println!(
        "land: touchdown + detection at {landed_s:.2} s, disarm at {:.2} s",
        disarmed_at as f64 * 1e-9
    );
    assert!(landed_s > 4.0 && landed_s < 7.5, "{landed_s}");
    let st = s.state();
    assert!(!st.armed && st.mode == FlightMode::Disarmed && st.landed && st.on_ground_contact);
    assert!(st.position_ned_m[2] > -0.15 && st.position_ned_m[2] < 0.0);
    assert_eq!(s.telemetry().landed, LandedState::OnGround);
    assert!(!s.telemetry().armed);
}

#[test]
fn offboard_loss_triggers_land_after_com_of_loss_t() {
    let mut s = offboard_at(SimConfig::default(), -3.5, 0.0, 1);
    stream(&mut s, &cmd(0.3, 0.0, 0.0, 0.0), 2.0, |_, _| {});
    let last_sp_ns = s.time_ns() - 20_000_000; // the last setpoint went in before the last 20 ms
    s.drain_events();
    for _ in 0..400 {
        s.step(0.004);
    }
    let events = s.drain_events();
    let loss = events
        .iter()
        .find(|e| matches!(e.kind, SimEventKind::OffboardLoss { .. }))
        .expect("offboard loss event");
    let after = (loss.t_ns - last_sp_ns) as f64 * 1e-9;
    assert!(
        (1.0..=1.0 + 0.004 + 1e-9).contains(&after),
        "failsafe after {after} s"
    );
    assert!(matches!(
        loss.kind,
        SimEventKind::OffboardLoss {
            action: OffboardLossAction::Land,
            ..
        }
    ));
    assert!(events.iter().any(|e| e.kind
        == SimEventKind::ModeChanged {
            from: FlightMode::Offboard,
            to: FlightMode::Land
        }));
    assert_eq!(s.state().mode, FlightMode::Land);
    assert!(!s.telemetry().offboard);
}

#[test]
fn offboard_loss_can_hold_instead() {
    let config = SimConfig {
        offboard_loss: OffboardLossAction::Hold,
        ..SimConfig::default()
    };
    let mut s = offboard_at(config, -3.5, 0.0, 1);
    stream(&mut s, &cmd(0.0, 0.0, 0.0, 0.0), 1.0, |_, _| {});
    s.step(0.9);
    assert_eq!(s.state().mode, FlightMode::Offboard);
    s.step(0.2);
    assert_eq!(s.state().mode, FlightMode::Hold);
    let p = s.state().position_ned_m;
    s.step(5.0);
    assert!(horizontal_distance(p, s.state().position_ned_m) < 0.1);
}

#[test]
fn offboard_needs_a_setpoint_stream() {
    let mut s = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -3.0], 0.0, 1).unwrap();
    let err = s.request_mode(FlightMode::Offboard).unwrap_err();
    assert!(matches!(err, SimError::OffboardRefused { .. }), "{err}");
    assert!(err.to_string().contains("never"), "{err}");
    s.set_velocity_setpoint(&cmd(0.0, 0.0, 0.0, 0.0));
    s.step(0.6);
    let err = s.request_mode(FlightMode::Offboard).unwrap_err();
    assert!(err.to_string().contains("0.600 s ago"), "{err}");
    assert_eq!(s.state().mode, FlightMode::Hold);
    s.set_velocity_setpoint(&cmd(0.0, 0.0, 0.0, 0.0));
    s.step(0.3);
    s.request_mode(FlightMode::Offboard).unwrap();
    assert_eq!(s.state().mode, FlightMode::Offboard);
    assert!(s.telemetry().offboard);
    let kinds: Vec<_> = s.drain_events().into_iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds,
        vec![SimEventKind::ModeChanged {
            from: FlightMode::Hold,
            to: FlightMode::Offboard
        }]
    );
}

#[test]
fn non_finite_setpoints_are_ignored_and_counted() {
    let mut s = offboard_at(SimConfig::default(), -3.0, 0.0, 1);
    s.set_velocity_setpoint(&cmd(f64::NAN, 0.0, 0.0, 0.0));
    s.set_velocity_setpoint(&cmd(0.0, f64::INFINITY, 0.0, 0.0));
    assert_eq!(s.rejected_setpoints(), 2);
    // They do not feed the stream: the failsafe still fires.
    for _ in 0..60 {
        s.set_velocity_setpoint(&cmd(0.0, 0.0, f64::NAN, 0.0));
        s.step(0.02);
    }
    assert_eq!(s.state().mode, FlightMode::Land);
    assert_eq!(s.rejected_setpoints(), 62);
}

#[test]
fn arming_rules_takeoff_and_preflight_disarm() {
    // Disarmed: modes are refused, arming in the air is refused.
    let mut s = Simulator::new_dropped(SimConfig::default(), [0.0, 0.0, -5.0], 0.0, 1).unwrap();
    assert!(matches!(
        s.request_mode(FlightMode::Hold),
        Err(SimError::NotArmed { .. })
    ));
    assert!(matches!(s.arm(), Err(SimError::ArmRefused { .. })));

    // On the ground: arm, stay landed in Hold, take off on a climb setpoint, fly, land.
    let mut s = Simulator::new_on_ground(SimConfig::default(), [0.0, 0.0], 0.0, 1).unwrap();
    assert_eq!(s.telemetry().landed, LandedState::OnGround);
    // Not before the estimator has aligned (PX4 SITL: about 5 s after boot).
    let err = s.arm().unwrap_err();
    assert!(
        err.to_string()
            .contains("Resolve system health failures first"),
        "{err}"
    );
    s.step(s.preflight_wait_s().unwrap());
    assert!(s.preflight_wait_s().is_none());
    s.arm().unwrap();
    assert_eq!(s.state().mode, FlightMode::Hold);
    s.step(2.0);
    let st = s.state();
    assert!(st.armed && st.landed && st.on_ground_contact, "{st:?}");
    s.set_velocity_setpoint(&cmd(0.0, 0.0, -1.0, 0.0));
    s.request_mode(FlightMode::Offboard).unwrap();
    // The takeoff ramp (MPC_TKO_RAMP_T = 3 s from −2.45 m/s): off the ground about 2 s in,
    // then climbing at 1 m/s.
    stream(&mut s, &cmd(0.0, 0.0, -1.0, 0.0), 1.5, |_, _| {});
    assert!(
        s.state().on_ground_contact,
        "left the ground before the ramp allowed it"
    );
    stream(&mut s, &cmd(0.0, 0.0, -1.0, 0.0), 4.5, |_, _| {});
    let st = s.state();
    assert!(!st.landed && st.position_ned_m[2] < -2.0, "{st:?}");
    assert_eq!(s.telemetry().landed, LandedState::InAir);
    s.request_mode(FlightMode::Land).unwrap();
    s.step(12.0);
    assert!(!s.state().armed);
    let kinds: Vec<_> = s.drain_events().into_iter().map(|e| e.kind).collect();
    let pos = |k: SimEventKind| kinds.iter().position(|x| *x == k).unwrap();
    assert!(pos(SimEventKind::Armed) < pos(SimEventKind::Takeoff));
    assert!(pos(SimEventKind::Takeoff) < pos(SimEventKind::LandDetected));

    // Armed on the ground and never taking off: COM_DISARM_PRFLT.
    let mut s = Simulator::new_on_ground(SimConfig::default(), [0.0, 0.0], 0.0, 1).unwrap();
    s.step(5.0);
    s.arm().unwrap();
    s.step(9.9);
    assert!(s.state().armed);
    s.step(0.2);
    assert!(!s.state().armed);
    assert!(s.drain_events().iter().any(|e| e.kind
        == SimEventKind::Disarmed {
            reason: DisarmReason::AutoPreflight
        }));
}

#[test]
fn disarm_in_the_air_falls() {
    let mut s = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -3.0], 0.0, 1).unwrap();
    s.disarm();
    assert_eq!(s.state().mode, FlightMode::Disarmed);
    s.step(0.5);
    assert!(s.state().velocity_ned_mps[2] > 3.0);
    assert_eq!(s.telemetry().landed, LandedState::InAir);
}

#[test]
fn telemetry_reports_height_and_attitude() {
    let mut s = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -3.5], 0.3, 1).unwrap();
    s.step(0.1);
    let t = s.telemetry();
    assert!(t.link_ok && t.armed && !t.offboard);
    assert_eq!(t.t_ns, s.time_ns());
    assert!((t.height_m.unwrap() - 3.5).abs() < 0.01);
    assert!((t.yaw_rad - 0.3).abs() < 0.01);
    assert_eq!(t.landed, LandedState::InAir);
    let config = SimConfig {
        rangefinder: false,
        ..SimConfig::default()
    };
    let s = Simulator::new_hovering(config, [0.0, 0.0, -3.5], 0.3, 1).unwrap();
    assert_eq!(s.telemetry().height_m, None);
}
