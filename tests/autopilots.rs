//! The daemon against the real autopilots: PX4 SITL (PX4's SIH physics) and ArduPilot SITL,
//! builds nobody here wrote, started from the `run` scripts named by TOUCHDOWN_PX4_SITL and
//! TOUCHDOWN_ARDUPILOT_SITL (`.ci/run` sets both; unset, these tests say so and pass).
//!
//! `touchdown sim --sitl --autopilot X` renders the camera from the autopilot's ground truth,
//! flies the vehicle to the start and scores the landing; `touchdown daemon` flies it, as a
//! user runs them. Real time and real ports (14540, 14550, 19410, 5762): the tests hold one
//! lock, so they run one at a time, and never beside another binary's use of those ports
//! (cargo runs test binaries one after the other).
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fs::File;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

/// One autopilot on the machine's ports at a time.
static PORTS: Mutex<()> = Mutex::new(());

fn ports() -> std::sync::MutexGuard<'static, ()> {
    PORTS.lock().unwrap_or_else(|e| e.into_inner())
}

/// The `run` script a variable names; None (and a note) when it is unset. Set but wrong is a
/// failure: CI must not skip silently.
fn run_script(var: &str) -> Option<PathBuf> {
    match std::env::var_os(var) {
        None => {
            eprintln!("{var} is not set: skipping this test against a real autopilot");
            None
        }
        Some(p) => {
            let p = PathBuf::from(p);
            assert!(p.is_file(), "{var}={} is not a file", p.display());
            Some(p)
        }
    }
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A process killed (and reaped) when dropped, its output in a file.
struct Proc {
    name: String,
    child: Child,
    stderr: PathBuf,
}

impl Proc {
    fn spawn(name: &str, mut command: Command, dir: &Path, stdout_piped: bool) -> Proc {
        let stderr = dir.join(format!("{name}.log"));
        let err = File::create(&stderr).unwrap();
        command.stdin(Stdio::null()).stderr(err);
        if stdout_piped {
            command.stdout(Stdio::piped());
        } else {
            command.stdout(File::create(dir.join(format!("{name}.out"))).unwrap());
        }
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.into(),
            child,
            stderr,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Waits for `what` in its log; panics with the log on timeout or exit.
    fn wait_log(&mut self, what: &str, timeout: Duration) {
        let start = Instant::now();
        loop {
            if self.log().contains(what) {
                return;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!(
                    "{} exited ({status}) before \"{what}\"; its log:\n{}",
                    self.name,
                    tail(&self.log())
                );
            }
            assert!(
                start.elapsed() < timeout,
                "no \"{what}\" from {} within {timeout:?}; its log:\n{}",
                self.name,
                tail(&self.log())
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Waits for the exit: (success, stdout).
    fn wait(mut self, timeout: Duration) -> (bool, String) {
        let start = Instant::now();
        while self.child.try_wait().unwrap().is_none() {
            assert!(
                start.elapsed() < timeout,
                "{} still running after {timeout:?}; its log:\n{}",
                self.name,
                tail(&self.log())
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let mut stdout = String::new();
        if let Some(mut out) = self.child.stdout.take() {
            std::io::Read::read_to_string(&mut out, &mut stdout).unwrap();
        }
        let ok = self.child.wait().unwrap().success();
        (ok, stdout)
    }

    /// SIGKILL: a crash.
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then SIGKILL after a few seconds: a clean stop (PX4 releases its lock and
    /// socket, the sim finishes its log).
    fn stop(&mut self) {
        if self.child.try_wait().ok().flatten().is_some() {
            return;
        }
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(5) {
            if self.child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.kill();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop();
    }
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

fn touchdown(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_touchdown"));
    c.args(["--log-level", "info"]).args(args);
    c.current_dir(repo());
    c
}

/// PX4, fresh (a long-running SIH instance drifts; every case starts from the same boot).
fn px4(run: &Path, dir: &Path, name: &str, params: &[(&str, &str)]) -> Proc {
    let mut c = Command::new(repo().join("scripts/px4-sitl"));
    c.env("TOUCHDOWN_PX4_SITL", run).env("TMPDIR", dir);
    for (name, value) in params {
        c.env(format!("PX4_PARAM_{name}"), value);
    }
    Proc::spawn(name, c, dir, false)
}

fn ardupilot(run: &Path, dir: &Path) -> Proc {
    let mut c = Command::new(run);
    c.args(["--workdir", dir.join("ardupilot").to_str().unwrap()]);
    Proc::spawn("ardupilot", c, dir, false)
}

fn sim(autopilot: &str, seed: u32, dir: &Path, extra: &[&str]) -> Proc {
    let seed = seed.to_string();
    let log = dir.join(format!("sim-{autopilot}-{seed}.mcap"));
    let mut args = vec![
        "sim",
        "--sitl",
        "--autopilot",
        autopilot,
        "--seed",
        &seed,
        "--json",
        "--log",
        log.to_str().unwrap(),
        "--bus-prefix",
        "tdautopilots",
    ];
    args.extend_from_slice(extra);
    Proc::spawn(
        &format!("sim-{autopilot}-{seed}"),
        touchdown(&args),
        dir,
        true,
    )
}

fn daemon(config: &Path, dir: &Path, name: &str) -> Proc {
    let c = touchdown(&[
        "daemon",
        "--once",
        "--config",
        config.to_str().unwrap(),
        "--bus-prefix",
        "tdautopilots",
        "--json",
        "--no-log",
    ]);
    Proc::spawn(name, c, dir, true)
}

/// The sim's JSON summary.
fn summary(stdout: &str, log: &str) -> Value {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON summary; stdout:\n{stdout}\nstderr:\n{}", tail(log)));
    serde_json::from_str(line).unwrap()
}

/// The mode the autopilot was in when the sim began its hold, from the sim's events: the first
/// heartbeat's ("ArduPilot in GUIDED, disarmed") or the last change before ("mode A → B").
fn mode_at_hold(events: &[String]) -> Option<String> {
    let mut mode = None;
    for e in events {
        if e.starts_with("holding at the start") {
            return mode;
        }
        if let Some(change) = e.strip_prefix("mode ") {
            mode = change.split(" → ").nth(1).map(str::to_string);
        } else if let Some(first) = e
            .strip_prefix("ArduPilot in ")
            .or_else(|| e.strip_prefix("PX4 in "))
        {
            mode = first.split_once(", ").map(|(m, _)| m.to_string());
        }
    }
    None
}

fn events(summary: &Value) -> Vec<String> {
    summary["fcu_events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e[1].as_str().unwrap().to_string())
        .collect()
}

const HOLD_TIMEOUT: Duration = Duration::from_secs(240);
const FLIGHT_TIMEOUT: Duration = Duration::from_secs(240);

/// One landing flown by the daemon with `config`: the sim's summary.
fn landing(autopilot: &str, seed: u32, config: &Path, dir: &Path, sim_extra: &[&str]) -> Value {
    let mut s = sim(autopilot, seed, dir, sim_extra);
    s.wait_log("holding at the start", HOLD_TIMEOUT);
    let d = daemon(config, dir, &format!("daemon-{autopilot}-{seed}"));
    let sim_log = s.stderr.clone();
    let (_, out) = s.wait(FLIGHT_TIMEOUT);
    let log = std::fs::read_to_string(&sim_log).unwrap_or_default();
    drop(d);
    summary(&out, &log)
}

fn assert_landed_on_pad(s: &Value, within_m: f64) {
    assert_eq!(s["landed"], true, "not landed: {s}");
    let error_m = s["error_m"].as_f64().unwrap();
    assert!(
        error_m < within_m,
        "{error_m:.3} m from the pad centre: {s}"
    );
    assert!(s["time_s"].as_f64().unwrap() > 1.0, "{s}");
}

/// The daemon killed mid-descent: the sim's summary and the daemon's log.
fn killed_mid_descent(autopilot: &str, seed: u32, config: &Path, dir: &Path) -> Value {
    let mut s = sim(autopilot, seed, dir, &["--timeout", "45"]);
    s.wait_log("holding at the start", HOLD_TIMEOUT);
    let mut d = daemon(config, dir, &format!("daemon-{autopilot}-killed"));
    d.wait_log("→ Descend", Duration::from_secs(90));
    // Early in the descent: ArduPilot flies the last velocity setpoint for 3 s before GUIDED
    // stops and holds, and killed 2 s in (about 2 m up, descending 0.6 m/s) it once reached
    // the ground within those 3 s.
    std::thread::sleep(Duration::from_millis(500));
    d.kill();
    let sim_log = s.stderr.clone();
    let (_, out) = s.wait(FLIGHT_TIMEOUT);
    summary(&out, &std::fs::read_to_string(&sim_log).unwrap_or_default())
}

/// Forwards PX4 SIH's ground truth (UDP 19410) to `to` until `cut` is set: a pose stream that
/// stops mid-flight.
fn truth_relay(to: u16, cut: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    let socket = UdpSocket::bind("0.0.0.0:19410").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        loop {
            if Arc::strong_count(&cut) == 1 {
                return; // the test is over
            }
            if let Ok(n) = socket.recv(&mut buf)
                && !cut.load(Ordering::Relaxed)
            {
                let _ = socket.send_to(&buf[..n], ("127.0.0.1", to));
            }
        }
    })
}

#[test]
fn px4_landings_failsafes_and_refusals() {
    let Some(run) = run_script("TOUCHDOWN_PX4_SITL") else {
        return;
    };
    let _ports = ports();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = repo().join("configs/sitl-px4.toml");

    // Not running: a clear error, non-zero exit.
    let (ok, _) = sim("px4", 1, dir, &[]).wait(Duration::from_secs(60));
    let log = std::fs::read_to_string(dir.join("sim-px4-1.log")).unwrap();
    assert!(!ok && log.contains("no heartbeat from PX4"), "{log}");

    // It refuses to arm (it waits for an arming authority that does not exist): the refusal,
    // named, and a non-zero exit; nothing flew.
    {
        let _px4 = px4(&run, dir, "px4-refuses", &[("COM_ARM_AUTH_REQ", "1")]);
        let (ok, _) = sim("px4", 1, dir, &["--ready-timeout", "10"]).wait(Duration::from_secs(90));
        let log = std::fs::read_to_string(dir.join("sim-px4-1.log")).unwrap();
        assert!(
            !ok && log.contains("did not become ready to arm") && log.contains("Arm auth"),
            "{log}"
        );
    }

    // A landing through the daemon (OFFBOARD velocity setpoints, then Land); while the pilot
    // holds, a second sim on the same ports is refused.
    {
        let _px4 = px4(&run, dir, "px4-landing", &[]);
        let mut s = sim("px4", 1, dir, &[]);
        s.wait_log("holding at the start", HOLD_TIMEOUT);
        let second = Proc::spawn(
            "sim-second",
            touchdown(&["sim", "--sitl", "--autopilot", "px4", "--no-log"]),
            dir,
            true,
        );
        let second_log = second.stderr.clone();
        let (ok, _) = second.wait(Duration::from_secs(30));
        let log = std::fs::read_to_string(second_log).unwrap();
        assert!(!ok && log.contains("already flying"), "{log}");
        let d = daemon(&config, dir, "daemon-px4-1");
        let sim_log = s.stderr.clone();
        let (_, out) = s.wait(FLIGHT_TIMEOUT);
        drop(d);
        let s = summary(&out, &std::fs::read_to_string(sim_log).unwrap_or_default());
        assert_landed_on_pad(&s, 0.25);
        let events = events(&s);
        assert!(
            events.iter().any(|e| e.contains("→ OFFBOARD")),
            "{events:?}"
        );
    }

    // Through PX4's own precision landing, fed LANDING_TARGET.
    {
        let _px4 = px4(&run, dir, "px4-landing-target", &[]);
        let s = landing(
            "px4",
            2,
            &repo().join("configs/sitl-px4-landing-target.toml"),
            dir,
            &[],
        );
        assert_landed_on_pad(&s, 0.6);
        let events = events(&s);
        assert!(events.iter().any(|e| e.contains("PRECLAND")), "{events:?}");
    }

    // The daemon killed mid-descent: PX4's offboard-loss failsafe takes over, and the vehicle
    // comes down softly (PX4 lands, or holds until the pilot lands it at the timeout).
    {
        let _px4 = px4(&run, dir, "px4-killed", &[]);
        let s = killed_mid_descent("px4", 3, &config, dir);
        let events = events(&s);
        assert!(
            events.iter().any(|e| e.contains("mode OFFBOARD →")),
            "PX4 did not leave OFFBOARD by itself: {events:?}"
        );
        let reason = s["reason"].as_str().unwrap();
        assert!(!reason.contains("hit the ground"), "{s}");
    }

    // The pose stream stops mid-descent: the camera stops, the daemon fails safe on its own,
    // and the summary says so.
    {
        let _px4 = px4(&run, dir, "px4-truth-stops", &[]);
        let relay_port = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let cut = Arc::new(AtomicBool::new(false));
        let relay = truth_relay(relay_port, Arc::clone(&cut));
        let truth = format!("udpin:127.0.0.1:{relay_port}");
        let mut s = sim("px4", 4, dir, &["--truth", &truth]);
        s.wait_log("holding at the start", HOLD_TIMEOUT);
        let mut d = daemon(&config, dir, "daemon-px4-truth-stops");
        d.wait_log("→ Descend", Duration::from_secs(90));
        cut.store(true, Ordering::Relaxed);
        let sim_log = s.stderr.clone();
        let (ok, out) = s.wait(FLIGHT_TIMEOUT);
        let daemon_log = d.log();
        drop(d);
        drop(cut);
        relay.join().unwrap();
        let s = summary(&out, &std::fs::read_to_string(sim_log).unwrap_or_default());
        assert!(!ok, "{s}");
        assert!(
            s["reason"]
                .as_str()
                .unwrap()
                .contains("ground truth stopped"),
            "{s}"
        );
        let events = events(&s);
        assert!(
            events.iter().any(|e| e.contains("the camera stopped")),
            "{events:?}"
        );
        // The daemon saw the camera go and left the descent for a failsafe.
        let after_cut = daemon_log.rsplit("→ Descend").next().unwrap_or_default();
        assert!(
            after_cut.contains("phase Descend →"),
            "the daemon descended on without a camera:\n{daemon_log}"
        );
    }
}

#[test]
fn ardupilot_landings_refusal_and_guided_timeout() {
    let Some(run) = run_script("TOUCHDOWN_ARDUPILOT_SITL") else {
        return;
    };
    let _ports = ports();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let _ardupilot = ardupilot(&run, dir);

    // The daemon configured for PX4 refuses to fly ArduPilot, and changes nothing; the same
    // daemon with autopilot = "auto" takes ArduPilot from its heartbeat and lands it.
    let auto = dir.join("auto.toml");
    std::fs::write(
        &auto,
        "[link]\nurl = \"udpin:0.0.0.0:14550\"\nautopilot = \"auto\"\n[daemon]\nengage = \"request_offboard\"\n",
    )
    .unwrap();
    let wrong = dir.join("px4-on-14550.toml");
    std::fs::write(
        &wrong,
        "[link]\nurl = \"udpin:0.0.0.0:14550\"\nautopilot = \"px4\"\n[daemon]\nengage = \"request_offboard\"\n",
    )
    .unwrap();
    {
        let mut s = sim("ardupilot", 1, dir, &[]);
        s.wait_log("holding at the start", HOLD_TIMEOUT);
        let refused = daemon(&wrong, dir, "daemon-refused");
        let refused_log = refused.stderr.clone();
        let (ok, _) = refused.wait(Duration::from_secs(30));
        let log = std::fs::read_to_string(refused_log).unwrap();
        assert!(!ok, "the daemon flew ArduPilot with PX4's modes:\n{log}");
        assert!(
            log.contains("ArduPilot") && log.contains("refusing"),
            "{log}"
        );
        let d = daemon(&auto, dir, "daemon-auto");
        let sim_log = s.stderr.clone();
        let (_, out) = s.wait(FLIGHT_TIMEOUT);
        drop(d);
        let s = summary(&out, &std::fs::read_to_string(sim_log).unwrap_or_default());
        assert_landed_on_pad(&s, 0.25);
        let events = events(&s);
        // GUIDED from the hold on: the sim takes off in it, and its first heartbeat may
        // already show it (then there is no "→ GUIDED" event to look for).
        assert_eq!(
            mode_at_hold(&events).as_deref(),
            Some("GUIDED"),
            "{events:?}"
        );
        // The refused daemon changed nothing: after the hold, no mode but the daemon's GUIDED
        // and LAND (ArduPilot boots in STABILIZE; flown with PX4's numbers it went there).
        let after_hold = events
            .iter()
            .skip_while(|e| !e.starts_with("holding at the start"));
        let modes: Vec<&String> = after_hold.filter(|e| e.starts_with("mode ")).collect();
        assert!(
            modes
                .iter()
                .all(|e| e.ends_with("→ GUIDED") || e.ends_with("→ LAND")),
            "modes after the hold: {modes:?}"
        );
    }

    // The daemon killed mid-descent: GUIDED stops without setpoints and holds; at the run's
    // timeout the pilot lands it.
    {
        let s = killed_mid_descent(
            "ardupilot",
            2,
            &repo().join("configs/sitl-ardupilot.toml"),
            dir,
        );
        assert_eq!(s["landed"], false, "{s}");
        assert!(s["reason"].as_str().unwrap().contains("timed out"), "{s}");
        let events = events(&s);
        // How the run ended is named (the pilot landed it, or why it had nothing to land).
        assert!(
            events
                .iter()
                .any(|e| e.starts_with("the run ended with the vehicle")),
            "{s}"
        );
        assert!(
            !events
                .iter()
                .any(|e| e.contains("touchdown (ground truth)")),
            "it came down without the daemon: {events:?}"
        );
    }

    // Through ArduPilot's PrecLand, fed LANDING_TARGET (PLND_* take a reboot).
    {
        // Straight after the killed case: its vehicle may still be settling (ArduPilot
        // disarms DISARM_DELAY, 10 s, after landing), and the new run waits for the disarm.
        let s = landing(
            "ardupilot",
            3,
            &repo().join("configs/sitl-ardupilot-landing-target.toml"),
            dir,
            &["--param", "PLND_ENABLED=1", "--param", "PLND_TYPE=1"],
        );
        assert_landed_on_pad(&s, 0.25);
    }
}

#[test]
fn ardupilot_takes_a_signing_key_and_a_wrong_key_hears_nothing() {
    let Some(run) = run_script("TOUCHDOWN_ARDUPILOT_SITL") else {
        return;
    };
    let _ports = ports();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // Its own ArduPilot: the key stays in that one's eeprom.
    let _ardupilot = ardupilot(&run, dir);
    let key = dir.join("signing.key");
    let out = touchdown(&[
        "signing",
        "--link",
        "udpin:0.0.0.0:14550",
        "--key-file",
        key.to_str().unwrap(),
        "--generate",
        "--timeout",
        "30",
        "--json",
    ])
    .output()
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(report["autopilot"], "ArduPilot", "{report}");
    assert!(
        report["signed_messages_verified"].as_u64().unwrap() >= 1,
        "{report}"
    );
    // A daemon with another key verifies nothing from it: no connection, and it says so.
    let wrong = dir.join("wrong.key");
    std::fs::write(&wrong, format!("{}\n", "ab".repeat(32))).unwrap();
    let config = dir.join("wrong.toml");
    std::fs::write(
        &config,
        format!(
            "[link]\nurl = \"udpin:0.0.0.0:14550\"\nsigning_key_file = \"{}\"\n",
            wrong.display()
        ),
    )
    .unwrap();
    let out = touchdown(&[
        "daemon",
        "--config",
        config.to_str().unwrap(),
        "--json",
        "--no-log",
        "--timeout",
        "7",
    ])
    .output()
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: Value =
        serde_json::from_str(stdout.lines().rev().find(|l| l.starts_with('{')).unwrap()).unwrap();
    let events = summary["link_events"].to_string();
    assert!(!events.contains("connected"), "{summary:#}");
    assert!(
        summary["warnings"]
            .to_string()
            .contains("no heartbeat from the flight controller"),
        "{summary:#}"
    );
}
