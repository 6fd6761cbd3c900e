//! Run logs through the binary: what `touchdown sim` writes opens with an independent reader
//! (the Python `mcap` package), survives a SIGKILL, replays bit for bit with its own config and
//! honestly with another, and `touchdown log info` refuses what is not a log.
//!
//! Python: `$TOUCHDOWN_PYTHON`, else `<workspace>/.venv/bin/python` (made by scripts/setup),
//! with mcap, mcap-protobuf-support, jsonschema, numpy and pillow.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::{PoisonError, RwLock, RwLockReadGuard};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The SIGKILL test measures how fast a run goes: it runs alone, the others side by side.
static MACHINE: RwLock<()> = RwLock::new(());

fn shared_machine() -> RwLockReadGuard<'static, ()> {
    MACHINE.read().unwrap_or_else(PoisonError::into_inner)
}

const PACKAGES: &str = "mcap, mcap-protobuf-support, jsonschema, numpy, pillow";

/// Camera of the short runs: not the default 640×480, so that a size taken from anywhere but
/// the run's config shows.
const WIDTH: u32 = 320;
const HEIGHT: u32 = 240;

/// Every topic a sim log of a landing has.
const SIM_TOPICS: [&str; 12] = [
    "/camera/image",
    "/camera/annotations",
    "/pipeline/input",
    "/pipeline/detection",
    "/pipeline/observation",
    "/pipeline/track",
    "/pipeline/command",
    "/pipeline/phase",
    "/sim/truth",
    "/sim/events",
    "/tf",
    "/scene",
];

fn touchdown(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args(args)
        .output()
        .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn last_json(out: &Output) -> Value {
    let stdout = text(&out.stdout);
    let line = stdout
        .lines()
        .last()
        .unwrap_or_else(|| panic!("no output; stderr: {}", text(&out.stderr)));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {line}"))
}

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// A short landing (2 m up, 0.3–0.6 m off) on a 320×240 camera, plus `extra` TOML.
fn short_config(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(
        &path,
        format!(
            "[camera]\nwidth_px = {WIDTH}\nheight_px = {HEIGHT}\n\n[scenario]\n\
             start_height_m = [2.0, 2.0]\nstart_offset_m = [0.3, 0.6]\n\
             start_yaw_deg = [-20.0, 20.0]\ntimeout_s = 40.0\n\n{extra}"
        ),
    )
    .unwrap();
    path
}

/// `touchdown sim --json` logging to `log`; returns the summary.
fn sim(config: &Path, seed: u64, log: &Path) -> Value {
    let out = touchdown(&[
        "sim",
        "--config",
        s(config),
        "--seed",
        &seed.to_string(),
        "--log",
        s(log),
        "--json",
    ]);
    let summary = last_json(&out);
    assert!(out.status.success(), "{summary}\n{}", text(&out.stderr));
    assert_eq!(summary["log"], s(log), "the summary names the log");
    summary
}

fn log_info(log: &Path) -> Value {
    let out = touchdown(&["log", "info", s(log), "--json"]);
    assert!(
        out.status.success(),
        "log info {}: {}",
        log.display(),
        text(&out.stderr)
    );
    last_json(&out)
}

/// Per-topic message counts of a `log info --json` (topics with messages only).
fn info_counts(info: &Value) -> BTreeMap<String, u64> {
    info["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                c["count"].as_u64().unwrap(),
            )
        })
        .filter(|(_, n)| *n > 0)
        .collect()
}

fn counts(v: &Value) -> BTreeMap<String, u64> {
    serde_json::from_value(v.clone()).unwrap()
}

fn python() -> PathBuf {
    let python = match std::env::var_os("TOUCHDOWN_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"),
    };
    assert!(
        python.exists(),
        "no Python interpreter at {} (set TOUCHDOWN_PYTHON, or run scripts/setup to create the \
         workspace venv with {PACKAGES})",
        python.display()
    );
    let probe = Command::new(&python)
        .args(["-c", "import mcap, mcap_protobuf, jsonschema, numpy, PIL"])
        .output()
        .unwrap();
    assert!(
        probe.status.success(),
        "{} lacks packages ({PACKAGES}); run scripts/setup: {}",
        python.display(),
        text(&probe.stderr)
    );
    python
}

/// tests/py/check_sim_log.py on `log`: its JSON report (panics with its reason if a check fails).
fn check_sim_log(log: &Path, width: u32, height: u32, non_seeking: bool) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/check_sim_log.py");
    let mut command = Command::new(python());
    command.arg(&script).arg(log).args([
        "--width",
        &width.to_string(),
        "--height",
        &height.to_string(),
    ]);
    if non_seeking {
        command.arg("--non-seeking");
    }
    let out = command.output().unwrap();
    assert!(
        out.status.success(),
        "check_sim_log.py failed on {}: {}",
        log.display(),
        text(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn sim_logs_read_with_the_python_mcap_package_and_agree_with_log_info() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    for (encoding, schema) in [
        ("raw", "foxglove.RawImage"),
        ("png", "foxglove.CompressedImage"),
    ] {
        let config = short_config(
            dir.path(),
            &format!("{encoding}.toml"),
            &format!("[log.record]\nimage_encoding = \"{encoding}\"\n"),
        );
        let log = dir.path().join(format!("{encoding}.mcap"));
        let summary = sim(&config, 3, &log);
        let frames = summary["frames"].as_u64().unwrap();
        assert!(summary["landed"].as_bool().unwrap(), "{summary}");

        let py = check_sim_log(&log, WIDTH, HEIGHT, false);
        let info = log_info(&log);
        let topics = counts(&py["topics"]);
        let ctx = format!("{encoding}: python {py}\nlog info {info}");

        // Both readers, and the file's own summary section, count the same messages.
        assert_eq!(topics, info_counts(&info), "{ctx}");
        assert_eq!(counts(&py["summary_topic_counts"]), topics, "{ctx}");
        assert_eq!(py["messages"], info["messages"], "{ctx}");
        assert_eq!(py["summary_message_count"], info["messages"], "{ctx}");
        assert_eq!(info["complete"], true, "{ctx}");
        for topic in SIM_TOPICS {
            assert!(
                topics.get(topic).is_some_and(|n| *n > 0),
                "{topic} missing: {ctx}"
            );
        }
        // Every message passed a check: JSON validated against its schema, protobuf decoded.
        let checked =
            py["json_validated"].as_u64().unwrap() + py["protobuf_decoded"].as_u64().unwrap();
        assert_eq!(checked, py["messages"].as_u64().unwrap(), "{ctx}");
        // Every frame logged, and every image decoded to the camera's size.
        for topic in [
            "/camera/image",
            "/pipeline/input",
            "/pipeline/command",
            "/sim/truth",
        ] {
            assert_eq!(topics[topic], frames, "{topic}: {ctx}");
        }
        assert_eq!(py["images_checked"].as_u64().unwrap(), frames, "{ctx}");
        assert_eq!(py["schemas"]["/camera/image"], schema, "{ctx}");
        assert_eq!(
            py["schemas"]["/pipeline/input"], "touchdown.FrameInput",
            "{ctx}"
        );
        // The last frame was at (frames − 1) camera periods.
        let last_ns = py["last_log_time_ns"]["/pipeline/input"].as_u64().unwrap();
        assert_eq!(last_ns, (frames - 1) * 100_000_000, "{ctx}");
        assert!(
            (info["duration_s"].as_f64().unwrap() - last_ns as f64 * 1e-9).abs() < 1e-6,
            "{ctx}"
        );

        // The metadata: the run, its seed, its config, and the summary the run printed.
        let run = &py["metadata"]["touchdown"];
        assert_eq!(run["seed"], "3", "{ctx}");
        assert_eq!(run["run"], "sim", "{ctx}");
        assert_eq!(run["version"], env!("CARGO_PKG_VERSION"), "{ctx}");
        assert!(
            run["command_line"].as_str().unwrap().contains(s(&log)),
            "{ctx}"
        );
        let logged: Value =
            serde_json::from_str(py["metadata"]["summary"]["json"].as_str().unwrap()).unwrap();
        for key in ["frames", "frames_hash", "landed", "error_m", "phases"] {
            assert_eq!(logged[key], summary[key], "{key}: {ctx}");
        }
    }
}

/// A child process that is killed if the test ends first (a failed assertion must not leave a
/// 10-minute simulation running).
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if self.0.try_wait().is_ok_and(|status| status.is_none()) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Copies the growing `log` to `copy` and reads the copy: frames (`/pipeline/input` messages)
/// already on disk at the time of the copy.
fn frames_on_disk(log: &Path, copy: &Path) -> u64 {
    std::fs::copy(log, copy).unwrap();
    let info = log_info(copy);
    info_counts(&info)
        .get("/pipeline/input")
        .copied()
        .unwrap_or(0)
}

/// Watches a growing file: when its size changed, polled every 5 ms.
struct Growth<'a> {
    path: &'a Path,
    started: Instant,
    size: u64,
    /// When the size changed, and to what.
    changes: Vec<(Instant, u64)>,
}

impl<'a> Growth<'a> {
    fn new(path: &'a Path) -> Self {
        Self {
            path,
            started: Instant::now(),
            size: 0,
            changes: Vec::new(),
        }
    }

    fn poll(&mut self) {
        let size = std::fs::metadata(self.path).map_or(0, |m| m.len());
        if size != self.size {
            self.size = size;
            self.changes.push((Instant::now(), size));
        }
        std::thread::sleep(Duration::from_millis(5));
    }

    fn watch_until(&mut self, until: Instant) {
        while Instant::now() < until {
            self.poll();
        }
    }

    /// Waits for the next flush: the file grows, then stays put for 20 ms (the chunk is
    /// whole). Returns when it grew.
    fn next_flush(&mut self) -> Instant {
        let before = self.size;
        loop {
            assert!(
                self.started.elapsed() < Duration::from_secs(30),
                "{} stopped growing at {} bytes",
                self.path.display(),
                self.size
            );
            self.poll();
            if self.size > before {
                let (grew, size) = *self.changes.last().unwrap();
                while grew.elapsed() < Duration::from_millis(20) {
                    self.poll();
                }
                if self.size == size {
                    return grew;
                }
            }
        }
    }

    /// Flush times: size changes less than 50 ms apart are one chunk written in pieces.
    fn flushes(&self) -> Vec<Instant> {
        let mut out: Vec<Instant> = Vec::new();
        for (t, _) in &self.changes {
            if out
                .last()
                .is_none_or(|last| *t - *last > Duration::from_millis(50))
            {
                out.push(*t);
            }
        }
        out
    }
}

/// A SIGKILLed `touchdown sim` leaves a log that reads up to about a second before the kill.
///
/// The run is a long one (the pad never in view, a 10-minute timeout, and no search: engaged
/// without a lock it would search and abort after 18 s) so that it is still flying when killed;
/// big chunks leave the flush timer (`flush_interval_s` = 0.5 s) as the only thing that puts
/// data on disk. Lockstep runs faster than real time, at a pace that depends on the machine's
/// load, so the pace is measured on this very run, from the file: copies of the growing file
/// taken right after a flush, ≈ 1.5 s apart (A and B), give the frames on disk then, and `pace
/// = (N_B − N_A) / (t_B − t_A)` frames per wall second. The run is killed 2 s after B (later if
/// the pace is under 6 frames per second, so that what the check asks beyond B stays at least 3
/// frames). Losing at most about a second means the killed file has the frames up to about
/// `t_kill − 1 s`; the check allows 1.5 s: `N_kill ≥ N_B + pace × (t_kill − t_B − 1.5 s)`. A
/// writer that stopped flushing, or fell seconds behind, fails it; a run that slows to a third
/// of its measured pace after B (0.5 s flushes) still passes. Besides, watching the file's size
/// shows the flushes themselves: every 0.5 s (checked: none more than 1.5 s apart, the last one
/// less than 1.5 s before the kill).
#[test]
fn a_killed_sim_leaves_a_log_readable_up_to_about_a_second_before_the_kill() {
    let _machine = MACHINE.write().unwrap_or_else(PoisonError::into_inner);
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("long.toml");
    std::fs::write(
        &config,
        format!(
            "[camera]\nwidth_px = {WIDTH}\nheight_px = {HEIGHT}\n\n[scenario]\n\
             start_height_m = [3.0, 3.0]\nstart_offset_m = [40.0, 40.0]\ntimeout_s = 600.0\n\n\
             [control.failsafe]\nacquire_timeout_s = 3600.0\n\n\
             [log.record]\nflush_interval_s = 0.5\nchunk_size_bytes = 67108864\n"
        ),
    )
    .unwrap();
    let log = dir.path().join("killed.mcap");
    let mut child = Reaped(
        Command::new(env!("CARGO_BIN_EXE_touchdown"))
            .args([
                "sim",
                "--config",
                s(&config),
                "--seed",
                "1",
                "--log",
                s(&log),
                "--json",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut growth = Growth::new(&log);

    // A: the first flush with frames in it (the file starts with the header and the config,
    // written before the first frame).
    let (t_a, n_a) = loop {
        let t = growth.next_flush();
        let n = frames_on_disk(&log, &dir.path().join("a.mcap"));
        if n > 0 {
            break (t, n);
        }
    };
    // B: a flush at least 1.5 s after A with frames of its own since A (on a loaded machine
    // the lockstep run is slow: 3.9 frames per wall second beside CI's real-time flights).
    growth.watch_until(t_a + Duration::from_millis(1500));
    let (t_b, n_b) = loop {
        let t = growth.next_flush();
        let n = frames_on_disk(&log, &dir.path().join("b.mcap"));
        if n >= n_a + 4 {
            break (t, n);
        }
    };
    let pace = (n_b - n_a) as f64 / (t_b - t_a).as_secs_f64();
    // Killed 2 s after B, or later on a run so slow that 0.5 s past the check's allowance
    // would hold fewer than 3 frames: what the check asks beyond B is then still 3 frames.
    let after_b_s = 1.5 + (3.0 / pace).clamp(0.5, 8.0);
    growth.watch_until(t_b + Duration::from_secs_f64(after_b_s));
    assert!(
        child.0.try_wait().unwrap().is_none(),
        "the run ended before the kill: make it longer"
    );
    let t_kill = Instant::now();
    child.0.kill().unwrap(); // SIGKILL
    let status = child.0.wait().unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(status.signal(), Some(9), "{status:?}");

    let info = log_info(&log);
    let topics = info_counts(&info);
    let n_kill = topics.get("/pipeline/input").copied().unwrap_or(0);
    let since_b_s = (t_kill - t_b).as_secs_f64();
    let needed = n_b as f64 + pace * (since_b_s - 1.5);
    let flushes: Vec<f64> = growth
        .flushes()
        .iter()
        .filter_map(|t| t.checked_duration_since(t_a))
        .map(|d| d.as_secs_f64())
        .collect();
    let kill_s = (t_kill - t_a).as_secs_f64();
    let ctx = format!(
        "A {n_a} frames, B {n_b} frames {:.2} s later ({pace:.1} frames per wall second), \
         killed {since_b_s:.2} s after B with {n_kill} frames readable (need {needed:.0}); \
         flushes at {flushes:.2?} s after A, the kill at {kill_s:.2} s",
        (t_b - t_a).as_secs_f64()
    );
    eprintln!("{ctx}");
    let ctx = format!("{ctx}\n{info}");
    assert_eq!(info["complete"], false, "{ctx}");
    assert!(info["error"].is_string(), "{ctx}");
    assert!(info["messages"].as_u64().unwrap() > 0, "{ctx}");
    assert!(
        n_kill >= n_b,
        "frames on disk before the kill were lost: {ctx}"
    );
    assert!(n_kill as f64 >= needed, "{ctx}");
    // Flushes every 0.5 s; 1.5 s allows for a machine so busy that the writer thread waits.
    let gaps = flushes.windows(2).map(|w| w[1] - w[0]);
    assert!(gaps.into_iter().all(|gap| gap < 1.5), "{ctx}");
    assert!(kill_s - flushes.last().unwrap() < 1.5, "{ctx}");
    // The metadata at the front survived; the summary (written at the end) never came.
    assert_eq!(info["metadata"]["touchdown"]["seed"], "1", "{ctx}");
    assert!(info["metadata"].get("summary").is_none(), "{ctx}");

    // The Python stream reader reads the same prefix and stops at the cut.
    let py = check_sim_log(&log, WIDTH, HEIGHT, true);
    assert_eq!(counts(&py["topics"]), topics, "python {py}\n{ctx}");
    assert!(py["error"].is_string(), "the cut is reported: {py}");
    // The readable frames are the first n, 10 Hz apart.
    assert_eq!(
        py["last_log_time_ns"]["/pipeline/input"].as_u64(),
        Some((n_kill - 1) * 100_000_000),
        "{py}"
    );
}

#[test]
fn replay_reproduces_a_sim_log_with_its_config_and_compares_honestly_with_orb() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    let config = short_config(dir.path(), "short.toml", "");
    let log = dir.path().join("run.mcap");
    let summary = sim(&config, 4, &log);
    let frames = summary["frames"].as_u64().unwrap();

    let out = touchdown(&["replay", s(&log), "--json"]);
    let own = last_json(&out);
    assert!(out.status.success(), "{own}\n{}", text(&out.stderr));
    assert_eq!(own["identical"], true, "{own}");
    assert!(own["first_difference"].is_null(), "{own}");
    assert_eq!(own["differences"], 0, "{own}");
    assert_eq!(own["frames"].as_u64(), Some(frames), "{own}");
    assert_eq!(own["log_complete"], true, "{own}");
    assert_eq!(own["frames_without_image"], 0, "{own}");
    assert_eq!(own["config"], "log", "{own}");
    // The same outputs give the same metrics, and the logged ones agree with the run's summary.
    assert_eq!(own["logged"], own["replayed"], "{own}");
    let rmse = own["logged"]["detection_rmse_px"].as_f64().unwrap();
    assert!(
        (rmse - summary["detection_rmse_px"].as_f64().unwrap()).abs() < 1e-9,
        "{own}\n{summary}"
    );
    // One name, one definition: replay's detection rate is the simulator's (over the frames
    // with the pad in view); the per-frame-searched figure has its own name.
    let rate = own["logged"]["detection_rate"].as_f64().unwrap();
    assert!(
        (rate - summary["detection_rate"].as_f64().unwrap()).abs() < 1e-12,
        "{own}\n{summary}"
    );
    assert!(own["logged"]["search_hit_rate"].as_f64().is_some(), "{own}");

    let orb = dir.path().join("orb.toml");
    std::fs::write(&orb, "[detector]\nkind = \"orb\"\n").unwrap();
    let out = touchdown(&["replay", s(&log), "--config", s(&orb), "--json"]);
    let r = last_json(&out);
    assert!(
        out.status.success(),
        "another config is a comparison, not a failure: {r}"
    );
    assert_eq!(r["identical"], false, "{r}");
    assert!(r["differences"].as_u64().unwrap() > 0, "{r}");
    let first = &r["first_difference"];
    assert!(
        first["topic"].as_str().unwrap().starts_with("/pipeline/"),
        "{r}"
    );
    assert!(first["t_ns"].is_u64(), "{r}");
    assert_ne!(first["logged"], first["replayed"], "{r}");
    assert_eq!(r["config"], s(&orb), "{r}");
    // Same frames, both columns measured against the truth, and they differ.
    let (logged, replayed) = (&r["logged"], &r["replayed"]);
    assert_eq!(
        logged, &own["logged"],
        "the logged column is the log's, whatever the config"
    );
    assert_eq!(replayed["frames"].as_u64(), Some(frames), "{r}");
    for key in [
        "detection_rate",
        "detection_rmse_px",
        "track_rmse_px",
        "mean_speed_command_mps",
    ] {
        for side in [logged, replayed] {
            let v = side[key].as_f64();
            assert!(v.is_some_and(f64::is_finite), "{key} not finite: {r}");
        }
    }
    assert_ne!(logged, replayed, "ORB and SIFT gave the same metrics: {r}");
    assert_ne!(logged["detection_rate"], replayed["detection_rate"], "{r}");
    // Text mode prints the same table.
    let out = touchdown(&["replay", s(&log), "--config", s(&orb)]);
    assert!(out.status.success());
    let table = text(&out.stdout);
    assert!(
        table.contains("detection rmse (truth), px") && table.contains("differences"),
        "{table}"
    );
}

#[test]
fn a_log_cut_at_sixty_percent_replays_its_readable_part() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    // The writer closes the chunk of numeric channels by wall time: a run faster than the
    // default 0.5 s would leave them all in one chunk at the end, past any cut.
    let config = short_config(
        dir.path(),
        "short.toml",
        "[log.record]\nflush_interval_s = 0.05\n",
    );
    let log = dir.path().join("run.mcap");
    let summary = sim(&config, 5, &log);
    let frames = summary["frames"].as_u64().unwrap();
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();

    let info = log_info(&cut);
    assert_eq!(info["complete"], false, "{info}");
    let readable = info_counts(&info)
        .get("/pipeline/input")
        .copied()
        .unwrap_or(0);
    assert!(
        readable > 0 && readable < frames,
        "{readable} of {frames}: {info}"
    );

    let out = touchdown(&["replay", s(&cut), "--json"]);
    let r = last_json(&out);
    assert!(out.status.success(), "{r}\n{}", text(&out.stderr));
    assert_eq!(r["log_complete"], false, "{r}");
    // Every readable frame with its image replayed, and reproduced.
    let replayed = r["frames"].as_u64().unwrap();
    assert!(replayed > 0, "{r}");
    assert_eq!(
        replayed + r["frames_without_image"].as_u64().unwrap(),
        readable,
        "{r}"
    );
    assert_eq!(r["identical"], true, "{r}");
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("incomplete") && stderr.contains(s(&cut)),
        "{stderr}"
    );
}

/// The top-level records of an MCAP file: (offset, opcode, body).
fn records(bytes: &[u8]) -> Vec<(usize, u8, &[u8])> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        out.push((at, bytes[at], &bytes[at + 9..at + 9 + len]));
        if bytes[at] == 0x02 {
            break; // the footer
        }
        at += 9 + len;
    }
    out
}

/// Messages a chunk holds, by the message index records that follow it (MCAP's own index: a
/// channel id, then a byte length and 16 bytes per message).
fn messages_indexed_after(records: &[(usize, u8, &[u8])], chunk: usize) -> u64 {
    records[chunk + 1..]
        .iter()
        .take_while(|(_, op, _)| *op == 0x07)
        .map(|(_, _, body)| u64::from(u32::from_le_bytes(body[2..6].try_into().unwrap())) / 16)
        .sum()
}

/// Issue 15: one flipped byte inside a chunk hid everything after it (420 of 895 messages).
#[test]
fn a_flipped_byte_in_a_log_hides_only_its_chunk() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    // Small chunks, so that the damaged one is one of many.
    let config = short_config(
        dir.path(),
        "short.toml",
        "[log.record]\nchunk_size_bytes = 262144\n",
    );
    let log = dir.path().join("run.mcap");
    let summary = sim(&config, 2, &log);
    let full = log_info(&log);
    assert_eq!(full["complete"], true, "{full}");
    let bytes = std::fs::read(&log).unwrap();
    let recs = records(&bytes);
    let chunks: Vec<usize> = (0..recs.len()).filter(|&i| recs[i].1 == 0x06).collect();
    assert!(chunks.len() >= 5, "{} chunks", chunks.len());
    let k = chunks[chunks.len() / 2];
    let (offset, _, body) = recs[k];
    let lost = messages_indexed_after(&recs, k);
    assert!(lost > 0);
    let mut damaged = bytes.clone();
    // The middle of the chunk's zstd-compressed records.
    damaged[offset + 9 + body.len() / 2] ^= 0x01;
    let bad = dir.path().join("flipped.mcap");
    std::fs::write(&bad, &damaged).unwrap();

    // log info: every other chunk's messages, and the skip with where it was.
    let info = log_info(&bad);
    assert_eq!(info["error"], Value::Null, "read to the end: {info}");
    assert_eq!(info["complete"], false, "{info}");
    let total = |i: &Value| i["messages"].as_u64().unwrap();
    assert_eq!(total(&info), total(&full) - lost, "{info}");
    let skipped = info["skipped_chunks"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{info}");
    assert_eq!(skipped[0]["offset"], offset, "{info}");
    assert_eq!(skipped[0]["length"], 9 + body.len(), "{info}");
    assert!(skipped[0]["end_s"].as_f64() >= skipped[0]["start_s"].as_f64());
    // Only that chunk's messages are missing, on every topic; the run's summary, written
    // after the damage, is there.
    for (topic, n) in info_counts(&full) {
        assert!(
            info_counts(&info).get(&topic).copied().unwrap_or(0) <= n,
            "{topic}"
        );
    }
    assert!(info["metadata"]["summary"]["json"].is_string(), "{info}");
    let out = touchdown(&["log", "info", s(&bad)]);
    let printed = text(&out.stdout);
    assert!(
        printed.contains("1 damaged chunk skipped")
            && printed.contains(&format!("bytes {offset}..")),
        "{printed}"
    );

    // The Python mcap package, skipping the chunks whose CRC fails, reads the same.
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/record/tests/py/skip_damaged.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&bad)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let theirs: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(theirs["messages"].as_u64(), Some(total(&info)), "{theirs}");
    assert_eq!(counts(&theirs["topics"]), info_counts(&info));

    // replay: the frames outside the chunk, reproduced, and the skip said.
    let out = touchdown(&["replay", s(&bad), "--json"]);
    let r = last_json(&out);
    assert!(out.status.success(), "{r}\n{}", text(&out.stderr));
    assert_eq!(r["skipped_chunks"], 1, "{r}");
    assert_eq!(r["log_cut_short"], false, "{r}");
    // Identical up to the damage; after it the pipeline has missed frames, so the rest is
    // replayed but not compared.
    assert_eq!(r["identical"], true, "{r}");
    assert!(r["frames_not_compared"].as_u64().unwrap() > 0, "{r}");
    let inputs = info_counts(&info)["/pipeline/input"];
    assert_eq!(
        r["frames"].as_u64().unwrap() + r["frames_without_image"].as_u64().unwrap(),
        inputs,
        "{r}"
    );
    assert!(r["frames"].as_u64().unwrap() < summary["frames"].as_u64().unwrap());
    let stderr = text(&out.stderr);
    assert!(stderr.contains("skipped a damaged chunk"), "{stderr}");
    let out = touchdown(&["replay", s(&bad)]);
    assert!(text(&out.stdout).contains("1 damaged chunk of the log was skipped"));
    eprintln!(
        "flipped byte at {}: log info reads {} of {} messages ({lost} in the damaged chunk)",
        offset + 9 + body.len() / 2,
        total(&info),
        total(&full)
    );
}

#[test]
fn log_info_refuses_what_is_not_a_log_and_names_the_file() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    let text_file = dir.path().join("notes.mcap");
    std::fs::write(&text_file, "this is not an MCAP file\n").unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, "").unwrap();
    let missing = dir.path().join("no-such-run.mcap");
    for file in [&text_file, &empty, &missing] {
        for args in [
            vec!["log", "info", s(file)],
            vec!["log", "info", s(file), "--json"],
            vec!["replay", s(file)],
        ] {
            let out = touchdown(&args);
            let err = text(&out.stderr);
            assert!(!out.status.success(), "{args:?} succeeded");
            assert!(
                out.stdout.is_empty(),
                "{args:?} printed {}",
                text(&out.stdout)
            );
            assert!(err.contains(s(file)), "{args:?}: {err}");
        }
    }
    let err = text(&touchdown(&["log", "info", s(&text_file)]).stderr);
    assert!(err.contains("not an MCAP file"), "{err}");
}

/// DESIGN/issue 6: a run finishes its log on SIGINT/SIGTERM.
#[test]
fn a_terminated_sim_finishes_its_log() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("long.toml");
    std::fs::write(
        &config,
        "[camera]\nwidth_px = 320\nheight_px = 240\n[scenario]\nstart_offset_m = [40.0, 40.0]\n\
         timeout_s = 600.0\n[control.failsafe]\nacquire_timeout_s = 3600.0\n",
    )
    .unwrap();
    let log = dir.path().join("terminated.mcap");
    let mut child = Reaped(
        Command::new(env!("CARGO_BIN_EXE_touchdown"))
            .args([
                "sim",
                "--config",
                s(&config),
                "--seed",
                "1",
                "--log",
                s(&log),
                "--json",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_secs(2));
    let pid = child.0.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = child.0.wait().unwrap();
    assert!(status.code().is_some(), "killed by the signal: {status:?}");
    let info = log_info(&log);
    assert_eq!(info["complete"], true, "{info}");
    assert!(info["metadata"].get("summary").is_some(), "{info}");
}

#[cfg(feature = "marker")]
#[test]
fn a_log_with_the_nested_marker_replays_bit_for_bit_and_carries_its_sightings() {
    let _machine = shared_machine();
    let dir = tempfile::tempdir().unwrap();
    let config = short_config(dir.path(), "marker.toml", "[pad.marker]\nid = 0\n");
    let log = dir.path().join("run.mcap");
    let summary = sim(&config, 3, &log);
    assert_eq!(summary["landed"], true, "{summary}");
    let out = touchdown(&["replay", s(&log), "--json"]);
    let own = last_json(&out);
    assert!(out.status.success(), "{own}\n{}", text(&out.stderr));
    assert_eq!(own["identical"], true, "{own}");
    // The detection records carry the marker's searches, readable by the `mcap` package.
    let script = "import json, sys\nfrom mcap.reader import make_reader\n\
                  r = make_reader(open(sys.argv[1], 'rb'))\n\
                  m = [json.loads(x.data).get('marker') for _, _, x in \
                  r.iter_messages(topics=['/pipeline/detection'])]\n\
                  print(json.dumps({'searched': sum(1 for v in m if v is not None), \
                  'seen': sum(1 for v in m if v and v.get('observation'))}))";
    let out = Command::new(python())
        .args(["-c", script, s(&log)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let counts = last_json(&out);
    let seen = counts["seen"].as_u64().unwrap();
    assert!(
        seen >= 3 && counts["searched"].as_u64().unwrap() >= seen,
        "{counts}"
    );
}
