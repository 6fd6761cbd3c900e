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
