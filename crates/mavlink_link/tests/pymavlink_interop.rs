//! Interoperability with pymavlink, a MAVLink implementation nobody here wrote: it decodes
//! our HEARTBEAT, setpoints, commands and LANDING_TARGET, and our link decodes its telemetry
//! and COMMAND_ACKs (tests/py/vehicle.py acts as a minimal vehicle), unsigned and signed.
//!
//! The interpreter is `$TOUCHDOWN_PYTHON`, else `<workspace>/.venv/bin/python`; it must have
//! pymavlink (scripts/setup installs it). These tests fail, not skip, without it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::wait_for;
use mavlink_link::{LandingTarget, Link, LinkConfig, LinkEvent, OutputMode, Request, ned_to_body};
use msgs::{LandedState, VelocityCommand};
use serde_json::Value;

const KEY_HEX: &str = "00112233445566778899aabbccddeeff102132435465768798a9bacbdcedfe0f";
const OTHER_KEY_HEX: &str = "ffeeddccbbaa99887766554433221100f0e1d2c3b4a5968778695a4b3c2d1e0f";

fn python() -> PathBuf {
    let candidate = match std::env::var_os("TOUCHDOWN_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"),
    };
    let ok = Command::new(&candidate)
        .args(["-c", "import pymavlink"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "no Python with pymavlink at {} (set TOUCHDOWN_PYTHON or run scripts/setup to create \
         <workspace>/.venv with pymavlink)",
        candidate.display()
    );
    candidate
}

/// The pymavlink vehicle as a child process; killed if the test ends early.
struct PyVehicle {
    child: Child,
    lines: std::sync::mpsc::Receiver<String>,
}

impl PyVehicle {
    fn start(connect: &str, duration_s: f64, key: Option<&str>) -> PyVehicle {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/py/vehicle.py");
        let mut cmd = Command::new(python());
        cmd.arg(script)
            .args(["--connect", connect, "--duration", &duration_s.to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(key) = key {
            cmd.args(["--key", key]);
        }
        let mut child = cmd.spawn().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        PyVehicle { child, lines }
    }

    /// The first line: the port the script's socket has.
    fn ready_port(&self) -> u16 {
        let line = self.lines.recv_timeout(Duration::from_secs(20)).unwrap();
        let v: Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["event"], "ready", "{line}");
        v["port"].as_u64().unwrap() as u16
    }

    /// Waits for the script to finish; returns the messages it decoded and its summary.
    fn finish(mut self) -> (Vec<Value>, Value) {
        let t0 = Instant::now();
        let mut rx = Vec::new();
        loop {
            match self.lines.recv_timeout(Duration::from_secs(30)) {
                Ok(line) => {
                    let v: Value = serde_json::from_str(&line).unwrap();
                    match v["event"].as_str() {
                        Some("rx") => rx.push(v),
                        Some("done") => {
                            assert!(self.child.wait().unwrap().success());
                            return (rx, v);
                        }
                        _ => {}
                    }
                }
                Err(e) => panic!(
                    "vehicle.py produced no summary after {:?}: {e}",
                    t0.elapsed()
                ),
            }
        }
    }
}

impl Drop for PyVehicle {
    fn drop(&mut self) {
        // Only our own child, by its handle; harmless when it already exited.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn of_type<'a>(rx: &'a [Value], kind: &str) -> Vec<&'a Value> {
    rx.iter().filter(|v| v["type"] == kind).collect()
}

fn f(v: &Value, field: &str) -> f64 {
    v["fields"][field].as_f64().unwrap_or(f64::NAN)
}

fn key_file(dir: &tempfile::TempDir, hex: &str) -> PathBuf {
    let path = dir.path().join("signing.key");
    std::fs::write(&path, format!("{hex}\n")).unwrap();
    path
}

fn base_config() -> LinkConfig {
    LinkConfig {
        url: "udpin:127.0.0.1:0".into(),
        heartbeat_rate_hz: 10.0,
        command_timeout_s: 0.3,
        command_retries: 3,
        allow_arming: true,
        ..Default::default()
    }
}

/// pymavlink as the vehicle, our link listening (udpin), no signing: telemetry in, our
/// heartbeat, setpoints and commands out, commands acknowledged.
#[test]
fn pymavlink_vehicle_unsigned() {
    let link = Link::connect(&base_config()).unwrap();
    let port = link.local_addr().unwrap().port();
    let vehicle = PyVehicle::start(&format!("udpout:127.0.0.1:{port}"), 3.0, None);
    let t_start = Instant::now();
    wait_for("telemetry from pymavlink", Duration::from_secs(20), || {
        let c = link.telemetry();
        c.heartbeat.is_some()
            && c.attitude.is_some()
            && c.local_position.is_some()
            && c.extended_sys_state.is_some()
            && c.sys_status.is_some()
            && c.distance_sensor.is_some()
    });
    let python_startup = t_start.elapsed();
    let c = link.telemetry();
    let hb = c.heartbeat.unwrap().value;
    assert_eq!(
        (hb.autopilot, hb.vehicle_type, hb.custom_mode),
        (12, 2, 3 << 16)
    );
    let a = c.attitude.unwrap().value;
    assert_eq!(
        (a.roll_rad, a.pitch_rad, a.yaw_rad),
        (f64::from(0.1f32), f64::from(-0.2f32), 1.5)
    );
    let p = c.local_position.unwrap().value;
    assert_eq!(
        (p.x_m, p.y_m, p.z_m, p.vx_mps, p.vz_mps),
        (1.0, 2.0, -3.0, 1.0, 0.5)
    );
    let s = c.sys_status.unwrap().value;
    assert_eq!(s.battery_voltage_v, Some(15.8));
    assert_eq!(s.battery_current_a, Some(12.34));
    assert_eq!(s.battery_remaining_pct, Some(77));
    let snap = link.snapshot(42);
    assert!(snap.link_ok && !snap.armed && !snap.offboard);
    assert_eq!(snap.landed, LandedState::InAir);
    assert_eq!(snap.height_m, Some(3.5));
    let v = snap.velocity_body_mps.unwrap();
    let expect = ned_to_body([1.0, 0.0, 0.5], a.roll_rad, a.pitch_rad, a.yaw_rad);
    assert!(
        v.iter().zip(expect).all(|(x, y)| (x - y).abs() < 1e-12),
        "{v:?}"
    );
    let events = common::wait_event(
        &link,
        Duration::from_secs(2),
        |e| matches!(e, LinkEvent::StatusText { text, .. } if text == "touchdown interop"),
    );
    assert!(events.contains(&LinkEvent::Connected {
        autopilot: 12,
        vehicle_type: 2
    }));
    assert!(events.contains(&LinkEvent::ModeChanged {
        from: None,
        to: "POSCTL".into()
    }));

    link.set_velocity(VelocityCommand {
        vx_mps: 0.5,
        vy_mps: -0.25,
        vz_mps: 0.125,
        yaw_rate_radps: 0.0625,
    });
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(link.request_blocking(Request::Offboard), Ok(()));
    wait_for("OFFBOARD", Duration::from_secs(2), || {
        link.snapshot(0).offboard
    });
    assert_eq!(link.request_blocking(Request::Arm), Ok(()));
    wait_for("armed", Duration::from_secs(2), || link.snapshot(0).armed);
    assert_eq!(link.request_blocking(Request::Land), Ok(()));
    link.stop_stream();
    wait_event_mode(&link, "AUTO.LAND");
    let stats = link.stats();
    let (rx, summary) = vehicle.finish();
    link.close();

    assert!(
        of_type(&rx, "BAD_DATA").is_empty(),
        "{:?}",
        of_type(&rx, "BAD_DATA")
    );
    assert!(rx.iter().all(|v| v["src"] == serde_json::json!([1, 191])));
    let heartbeats = of_type(&rx, "HEARTBEAT");
    assert!(heartbeats.len() >= 10, "{} heartbeats", heartbeats.len());
    for h in &heartbeats {
        assert_eq!(h["fields"]["type"], 18, "MAV_TYPE_ONBOARD_CONTROLLER");
        assert_eq!(h["fields"]["autopilot"], 8, "MAV_AUTOPILOT_INVALID");
        assert_eq!(h["fields"]["mavlink_version"], 3);
    }
    let setpoints = of_type(&rx, "SET_POSITION_TARGET_LOCAL_NED");
    assert!(setpoints.len() >= 9, "{} setpoints", setpoints.len());
    for s in &setpoints {
        assert_eq!(s["fields"]["coordinate_frame"], 8, "MAV_FRAME_BODY_NED");
        assert_eq!(s["fields"]["type_mask"], 1479);
        assert_eq!(
            (
                s["fields"]["target_system"].as_u64(),
                s["fields"]["target_component"].as_u64()
            ),
            (Some(1), Some(1))
        );
        assert_eq!(
            (f(s, "vx"), f(s, "vy"), f(s, "vz"), f(s, "yaw_rate")),
            (0.5, -0.25, 0.125, 0.0625)
        );
        assert_eq!((f(s, "x"), f(s, "afx"), f(s, "yaw")), (0.0, 0.0, 0.0));
    }
    let set_modes = of_type(&rx, "SET_MODE");
    assert_eq!(set_modes[0]["fields"]["custom_mode"], 6 << 16);
    assert_eq!(set_modes[0]["fields"]["base_mode"], 1);
    let commands = of_type(&rx, "COMMAND_LONG");
    let find = |cmd: u64| {
        commands
            .iter()
            .find(|c| c["fields"]["command"] == cmd)
            .copied()
            .unwrap()
    };
    let c = find(176);
    assert_eq!(
        (f(c, "param1"), f(c, "param2"), f(c, "param3")),
        (1.0, 6.0, 0.0)
    );
    assert_eq!(c["fields"]["confirmation"], 0);
    assert_eq!(f(find(400), "param1"), 1.0);
    let land = find(21);
    assert_eq!(land["fields"]["param4"], "NaN");
    assert_eq!(land["fields"]["target_system"], 1);
    assert!(rx.iter().all(|v| v["signed"] == false));
    assert_eq!(summary["signing"]["badsig"], 0);
    assert_eq!(
        stats.rx.bad_crc + stats.rx.decode_errors + stats.rx.unsigned_rejected,
        0,
        "{:?}",
        stats.rx
    );
    eprintln!(
        "pymavlink started in {python_startup:?}; link saw {:?}",
        stats.rx
    );
}

fn wait_event_mode(link: &Link, mode: &str) {
    wait_for(mode, Duration::from_secs(2), || {
        link.telemetry().heartbeat.is_some_and(|h| {
            link.autopilot()
                .is_some_and(|a| h.value.mode_name(a) == mode)
        })
    });
}

/// Signing on both sides with the same key, our link sending (udpout) LANDING_TARGET:
/// pymavlink verifies our signatures and decodes the target; we accept its signed frames.
#[test]
fn pymavlink_signed_landing_target() {
    let dir = tempfile::tempdir().unwrap();
    let vehicle = PyVehicle::start("udpin:127.0.0.1:0", 2.5, Some(KEY_HEX));
    let port = vehicle.ready_port();
    let config = LinkConfig {
        url: format!("udpout:127.0.0.1:{port}"),
        output: OutputMode::LandingTarget,
        signing_key_file: Some(key_file(&dir, KEY_HEX)),
        signing_link_id: 7,
        ..base_config()
    };
    let link = Link::connect(&config).unwrap();
    wait_for("signed telemetry", Duration::from_secs(10), || {
        let c = link.telemetry();
        c.heartbeat.is_some() && c.attitude.is_some()
    });
    assert_eq!(link.request_blocking(Request::Hold), Ok(()));
    for i in 0..5u64 {
        link.send_landing_target(&LandingTarget {
            time_usec: 1_000_000 + i,
            angle_x_rad: 0.125,
            angle_y_rad: -0.0625,
            distance_m: 2.5,
            size_x_rad: 0.25,
            size_y_rad: 0.375,
            position_ned_m: None,
        });
        std::thread::sleep(Duration::from_millis(20));
    }
    let (rx, summary) = vehicle.finish();
    let stats = link.stats();
    link.close();

    assert!(
        stats.rx.messages_accepted > 50 && stats.rx.heartbeats >= 10,
        "{:?}",
        stats.rx
    );
    assert_eq!(
        (stats.rx.bad_signature, stats.rx.unsigned_rejected),
        (0, 0),
        "{:?}",
        stats.rx
    );
    assert!(
        of_type(&rx, "BAD_DATA").is_empty(),
        "{:?}",
        of_type(&rx, "BAD_DATA")
    );
    assert!(
        rx.iter().all(|v| v["signed"] == true),
        "every frame of ours is signed"
    );
    assert!(
        summary["signing"]["goodsig"].as_u64().unwrap() >= 10,
        "{summary}"
    );
    assert_eq!(summary["signing"]["badsig"], 0);
    let targets = of_type(&rx, "LANDING_TARGET");
    assert_eq!(targets.len(), 5);
    for (i, t) in targets.iter().enumerate() {
        assert_eq!(t["fields"]["time_usec"], 1_000_000 + i as u64);
        assert_eq!(t["fields"]["frame"], 12, "MAV_FRAME_BODY_FRD");
        assert_eq!(
            (
                f(t, "angle_x"),
                f(t, "angle_y"),
                f(t, "distance"),
                f(t, "size_x"),
                f(t, "size_y")
            ),
            (0.125, -0.0625, 2.5, 0.25, 0.375)
        );
    }
    let hold = of_type(&rx, "COMMAND_LONG");
    assert_eq!((f(hold[0], "param2"), f(hold[0], "param3")), (4.0, 3.0));
    assert!(of_type(&rx, "SET_POSITION_TARGET_LOCAL_NED").is_empty());
}

/// Different keys: each side rejects the other's frames and counts them.
#[test]
fn pymavlink_wrong_key_rejected_both_ways() {
    let dir = tempfile::tempdir().unwrap();
    let vehicle = PyVehicle::start("udpin:127.0.0.1:0", 1.5, Some(OTHER_KEY_HEX));
    let port = vehicle.ready_port();
    let config = LinkConfig {
        url: format!("udpout:127.0.0.1:{port}"),
        signing_key_file: Some(key_file(&dir, KEY_HEX)),
        ..base_config()
    };
    let link = Link::connect(&config).unwrap();
    wait_for("rejected frames", Duration::from_secs(10), || {
        link.stats().rx.bad_signature >= 10
    });
    let (rx, summary) = vehicle.finish();
    let stats = link.stats();
    link.close();
    assert!(link_saw_nothing(&stats), "{:?}", stats.rx);
    assert!(
        summary["signing"]["badsig"].as_u64().unwrap() >= 5,
        "{summary}"
    );
    assert_eq!(summary["signing"]["goodsig"], 0);
    assert!(
        rx.iter().all(|v| v["type"] == "BAD_DATA"),
        "pymavlink accepted a frame signed with another key"
    );
}

fn link_saw_nothing(stats: &mavlink_link::LinkStats) -> bool {
    stats.rx.messages_accepted == 0 && stats.rx.heartbeats == 0
}

/// pymavlink without signing against a link that requires it: unsigned frames rejected.
#[test]
fn pymavlink_unsigned_rejected_by_signed_link() {
    let dir = tempfile::tempdir().unwrap();
    let config = LinkConfig {
        signing_key_file: Some(key_file(&dir, KEY_HEX)),
        ..base_config()
    };
    let link = Link::connect(&config).unwrap();
    let port = link.local_addr().unwrap().port();
    let vehicle = PyVehicle::start(&format!("udpout:127.0.0.1:{port}"), 1.5, None);
    wait_for("rejected frames", Duration::from_secs(10), || {
        link.stats().rx.unsigned_rejected >= 10
    });
    drop(vehicle);
    let stats = link.stats();
    assert!(link_saw_nothing(&stats), "{:?}", stats.rx);
    assert!(!link.snapshot(0).link_ok);
    // Nothing verified came from the vehicle, so udpin never learnt whom to answer.
    assert_eq!(link.peer_addr(), None);
    link.close();
}
