//! Software in the loop over real processes: `touchdown sim --sitl` and `touchdown daemon` as
//! separate processes, talking only MAVLink over UDP and iceoryx2 shared memory.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

/// A free UDP port on localhost (bound, read, released: the race with another process
/// taking it in between is harmless here).
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Setup {
    _dir: tempfile::TempDir,
    sim_config: PathBuf,
    daemon_config: PathBuf,
}

/// Configs for one sim/daemon pair on their own ports and bus namespace, so that tests can run
/// side by side.
fn setup(extra_daemon: &str) -> Setup {
    static N: AtomicU32 = AtomicU32::new(0);
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!(
        "tdtest{}x{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    );
    let (daemon_port, sim_port) = (free_port(), free_port());
    let sim_config = dir.path().join("sim.toml");
    std::fs::write(
        &sim_config,
        format!(
            "[sitl]\nbus_prefix = \"{prefix}\"\n[sitl.mavlink]\nbind = \"127.0.0.1:{sim_port}\"\nremote = \"127.0.0.1:{daemon_port}\"\n"
        ),
    )
    .unwrap();
    let daemon_config = dir.path().join("daemon.toml");
    std::fs::write(
        &daemon_config,
        format!(
            "[link]\nurl = \"udpin:127.0.0.1:{daemon_port}\"\n[daemon]\nengage = \"request_offboard\"\nbus_prefix = \"{prefix}\"\n{extra_daemon}"
        ),
    )
    .unwrap();
    Setup {
        _dir: dir,
        sim_config,
        daemon_config,
    }
}

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn sim(setup: &Setup, seed: &str, extra: &[&str]) -> Child {
    let config = setup.sim_config.to_str().unwrap();
    let mut args = vec![
        "sim", "--sitl", "--config", config, "--seed", seed, "--json", "--no-log",
    ];
    args.extend_from_slice(extra);
    spawn(&args)
}

fn daemon(setup: &Setup, extra: &[&str]) -> Child {
    let config = setup.daemon_config.to_str().unwrap();
    let mut args = vec![
        "--log-level",
        "info",
        "daemon",
        "--config",
        config,
        "--json",
        "--no-log",
    ];
    args.extend_from_slice(extra);
    spawn(&args)
}

/// Waits for a child with a deadline, returning its stdout's last JSON line and its stderr.
fn finish(mut child: Child, deadline: Duration) -> (Value, String) {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > deadline {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!(
                "process still running after {deadline:?}; stderr:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let last = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON summary; stdout:\n{stdout}\nstderr:\n{stderr}"));
    (serde_json::from_str(last).unwrap(), stderr)
}

fn fcu_events(summary: &Value) -> Vec<String> {
    summary["fcu_events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e[1].as_str().unwrap().to_string())
        .collect()
}

fn phases(summary: &Value) -> Vec<String> {
    summary["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| format!("{} {}", p[1].as_str().unwrap(), p[2].as_str().unwrap()))
        .collect()
}

fn _exists(p: &Path) -> bool {
    p.exists()
}

#[test]
fn the_daemon_lands_the_simulated_vehicle_over_mavlink_and_shared_memory() {
    let s = setup("");
    let vehicle = sim(&s, "3", &["--timeout", "45"]);
    let pilot = daemon(&s, &["--once", "--timeout", "60"]);
    let (flown, _) = finish(vehicle, Duration::from_secs(90));
    let (daemon_summary, daemon_log) = finish(pilot, Duration::from_secs(30));
    assert_eq!(flown["landed"], true, "{flown:#}\n{daemon_log}");
    let error = flown["error_m"].as_f64().unwrap();
    assert!(error < 0.10, "touchdown {error:.3} m from the pad centre");
    assert_eq!(daemon_summary["landed"], true, "{daemon_summary:#}");
    // The sim scored the daemon's tracking from what it published on the bus.
    assert!(
        flown["centroid_rmse_px"].as_f64().unwrap() < 3.0,
        "{flown:#}"
    );
    let events = fcu_events(&flown);
    assert!(
        events.iter().any(|e| e.contains("Offboard (requested)")),
        "{events:?}"
    );
    assert!(events.iter().any(|e| e.contains("disarmed")), "{events:?}");
    // The daemon's phases reached the sim over the bus too.
    let p = phases(&flown);
    assert!(p.iter().any(|p| p.starts_with("landed")), "{p:?}");
    eprintln!(
        "SITL landing: {:.1} mm off, {:.1} s; daemon latency {}",
        error * 1e3,
        flown["time_s"].as_f64().unwrap(),
        daemon_summary["latency"]
    );
}

#[test]
fn killing_the_daemon_mid_descent_triggers_the_offboard_loss_failsafe() {
    let s = setup("");
    let vehicle = sim(&s, "4", &["--timeout", "30"]);
    let mut pilot = daemon(&s, &["--once", "--timeout", "60"]);
    // Watch the daemon's log for the descent, then kill it without warning.
    let stderr = pilot.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if line.contains("→ Descend") {
                let _ = tx.send(());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(40))
        .expect("the daemon never started descending");
    std::thread::sleep(Duration::from_millis(500));
    pilot.kill().unwrap();
    pilot.wait().unwrap();
    let (flown, sim_log) = finish(vehicle, Duration::from_secs(60));
    let events = fcu_events(&flown);
    let loss = events
        .iter()
        .position(|e| e.contains("offboard loss"))
        .unwrap_or_else(|| panic!("no offboard-loss failsafe: {events:?}\n{sim_log}"));
    // The failsafe is PX4's default for a vehicle without RC: land where it is.
    assert!(
        events[loss..]
            .iter()
            .any(|e| e.contains("Land (offboard loss failsafe)")),
        "{events:?}"
    );
    // Down, but not landed by the daemon: the run says so.
    assert_eq!(flown["landed"], false, "{flown:#}");
    let reason = flown["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("came down while the daemon was still in Descend"),
        "{reason}"
    );
}

#[test]
fn stopped_camera_makes_the_daemon_hold_then_abort() {
    let s = setup("");
    // Frames stop 3 s into the flight, before the descent.
    let vehicle = sim(&s, "5", &["--timeout", "30", "--camera-stop-s", "3"]);
    let pilot = daemon(&s, &["--once", "--timeout", "60"]);
    let (daemon_summary, daemon_log) = finish(pilot, Duration::from_secs(60));
    let p = phases(&daemon_summary);
    let hold = p
        .iter()
        .position(|p| p.starts_with("hold camera frames stopped"))
        .unwrap_or_else(|| panic!("no hold: {p:?}\n{daemon_log}"));
    assert!(
        p[hold..]
            .iter()
            .any(|p| p.starts_with("aborted no camera frame")),
        "{p:?}"
    );
    assert_eq!(daemon_summary["landed"], false);
    // The configured abort action is land: the simulated PX4 was asked to.
    let (flown, _) = finish(vehicle, Duration::from_secs(60));
    let events = fcu_events(&flown);
    assert!(
        events.iter().any(|e| e.contains("Land (requested)")),
        "{events:?}\n{daemon_summary:#}"
    );
}

/// A UDP proxy between the simulated vehicle and the daemon on one socket: what comes from
/// the vehicle goes to the daemon and back. It drops the vehicle's `drop_heartbeat`-th
/// HEARTBEAT (counting from 1) and counts what it dropped.
fn heartbeat_dropping_proxy(
    daemon_port: u16,
    drop_heartbeat: u32,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> (u16, std::thread::JoinHandle<u32>) {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let port = socket.local_addr().unwrap().port();
    let daemon: std::net::SocketAddr = ([127, 0, 0, 1], daemon_port).into();
    let handle = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let (mut vehicle, mut heartbeats, mut dropped) = (None, 0u32, 0u32);
        while !stop.load(Ordering::Relaxed) {
            let Ok((n, from)) = socket.recv_from(&mut buf) else {
                continue;
            };
            let datagram = &buf[..n];
            if from == daemon {
                if let Some(v) = vehicle {
                    let _ = socket.send_to(datagram, v);
                }
                continue;
            }
            vehicle = Some(from);
            // MAVLink 2 frames from system 1, one per datagram (as the simulated PX4 sends).
            let heartbeat =
                n >= 10 && datagram[0] == 0xFD && datagram[5] == 1 && datagram[7..10] == [0, 0, 0];
            if heartbeat {
                heartbeats += 1;
                if heartbeats == drop_heartbeat {
                    dropped += 1;
                    continue;
                }
            }
            let _ = socket.send_to(datagram, daemon);
        }
        dropped
    });
    (port, handle)
}

/// What a spoofer sends with the autopilot's own ids (1/1) from its own port: "on the
/// ground" and a heartbeat claiming POSCTL, disarmed.
fn forged_frames(encoder: &mut mavlink_link::Encoder) -> Vec<Vec<u8>> {
    use mavlink_link::mavlink::dialects::common::{
        EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA, MavAutopilot, MavLandedState, MavMessage,
        MavModeFlag, MavType,
    };
    vec![
        encoder.encode(&MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            ..Default::default()
        })),
        encoder.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 3 << 16, // PX4 POSCTL
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..Default::default()
        })),
    ]
}

#[test]
fn a_lost_heartbeat_and_a_spoofer_with_the_autopilots_ids_do_not_end_the_landing() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    // The daemon listens on its port; the vehicle talks to the proxy, which drops the 6th
    // heartbeat on its way to the daemon (one packet: HEARTBEAT comes at 1 Hz).
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("tdspoof{}", std::process::id());
    let daemon_port = free_port();
    let stop = Arc::new(AtomicBool::new(false));
    let (proxy_port, proxy) = heartbeat_dropping_proxy(daemon_port, 6, Arc::clone(&stop));
    let sim_config = dir.path().join("sim.toml");
    std::fs::write(
        &sim_config,
        format!(
            "[sitl]\nbus_prefix = \"{prefix}\"\n[sitl.mavlink]\nbind = \"127.0.0.1:{}\"\nremote = \"127.0.0.1:{proxy_port}\"\n",
            free_port()
        ),
    )
    .unwrap();
    let daemon_config = dir.path().join("daemon.toml");
    std::fs::write(
        &daemon_config,
        format!(
            "[link]\nurl = \"udpin:127.0.0.1:{daemon_port}\"\n[daemon]\nengage = \"request_offboard\"\nbus_prefix = \"{prefix}\"\n"
        ),
    )
    .unwrap();
    let s = Setup {
        _dir: dir,
        sim_config,
        daemon_config,
    };
    let vehicle = sim(&s, "3", &["--timeout", "45"]);
    let mut pilot = daemon(&s, &["--once", "--timeout", "60"]);
    // Once the descent starts, a spoofer on another port floods the daemon with the
    // autopilot's ids claiming "on the ground" and a switch to POSCTL.
    let stderr = pilot.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    let log = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if line.contains("→ Descend") {
                let _ = tx.send(());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    rx.recv_timeout(Duration::from_secs(40))
        .expect("the daemon never started descending");
    let spoofer = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut forged = mavlink_link::Encoder::new(1, 1, None, 0);
    let mut sent = 0;
    for _ in 0..20 {
        for f in forged_frames(&mut forged) {
            spoofer.send_to(&f, ("127.0.0.1", daemon_port)).unwrap();
            sent += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let (flown, _) = finish(vehicle, Duration::from_secs(90));
    let out = pilot.wait_with_output().unwrap();
    let daemon_log = log.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    assert_eq!(proxy.join().unwrap(), 1, "the proxy dropped one heartbeat");
    assert!(out.status.success(), "{daemon_log}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: Value =
        serde_json::from_str(stdout.lines().rev().find(|l| l.starts_with('{')).unwrap()).unwrap();
    assert_eq!(flown["landed"], true, "{flown:#}\n{daemon_log}");
    assert_eq!(summary["landed"], true, "{summary:#}");
    let error = flown["error_m"].as_f64().unwrap();
    assert!(error < 0.10, "touchdown {error:.3} m from the pad centre");
    let p = phases(&flown);
    assert!(
        !p.iter()
            .any(|p| p.starts_with("yielded") || p.contains("while descending")),
        "{p:?}"
    );
    assert!(
        !daemon_log.contains("link lost"),
        "one lost heartbeat is no link loss:\n{daemon_log}"
    );
    // The forged frames were counted and reported, none acted on.
    let impostors = summary["trust"]["impostor_frames"].as_u64().unwrap();
    assert!(impostors > 0 && impostors <= sent, "{summary:#}");
    assert!(
        daemon_log.contains("claiming the flight controller's ids from another address"),
        "{daemon_log}"
    );
    eprintln!(
        "landed {:.1} mm off through a dropped heartbeat and {sent} forged frames",
        error * 1e3
    );
}

#[test]
fn a_daemon_without_fcu_or_camera_says_so_and_two_daemons_on_one_bus_are_noticed() {
    let s = setup("");
    // The second daemon on the same bus, with a link of its own.
    let text = std::fs::read_to_string(&s.daemon_config).unwrap();
    let url = text.lines().find(|l| l.starts_with("url")).unwrap();
    let second_config = s.daemon_config.with_file_name("second.toml");
    std::fs::write(
        &second_config,
        text.replace(url, &format!("url = \"udpin:127.0.0.1:{}\"", free_port())),
    )
    .unwrap();
    let first = daemon(&s, &["--timeout", "7"]);
    std::thread::sleep(Duration::from_millis(500));
    let second = spawn(&[
        "daemon",
        "--config",
        second_config.to_str().unwrap(),
        "--json",
        "--no-log",
        "--timeout",
        "7",
    ]);
    for child in [first, second] {
        let out = child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let summary: Value =
            serde_json::from_str(stdout.lines().rev().find(|l| l.starts_with('{')).unwrap())
                .unwrap();
        let warnings: Vec<&str> = summary["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .map(|w| w.as_str().unwrap())
            .collect();
        assert!(
            warnings
                .iter()
                .any(|w| w.starts_with("no heartbeat from the flight controller")),
            "{warnings:?}\n{stderr}"
        );
        assert!(
            warnings.iter().any(|w| w.starts_with("no camera frame")),
            "{warnings:?}"
        );
        assert!(
            warnings.iter().any(|w| w.contains("2 publishers")),
            "{warnings:?}"
        );
    }
}
