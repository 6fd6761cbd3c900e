//! Campaigns that stream and stop: SIGINT into a huge campaign, CSV rows flushed as episodes
//! finish, and a full disk (a small tmpfs) under the CSV and under a log.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A short landing (as in tests/sim.rs): 2 m up, 0.3–0.6 m off; logs go into `dir`.
fn short_config(dir: &Path) -> PathBuf {
    let path = dir.join("short.toml");
    let logs = dir.join("runs");
    std::fs::write(
        &path,
        format!(
            "[scenario]\nstart_height_m = [2.0, 2.0]\nstart_offset_m = [0.3, 0.6]\n\
             start_yaw_deg = [-20.0, 20.0]\ntimeout_s = 40.0\n[log]\ndir = {:?}\n",
            logs.display().to_string()
        ),
    )
    .unwrap();
    path
}

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Reads a pipe to the end in a thread; the text so far is readable at any time.
fn collect(mut pipe: impl Read + Send + 'static) -> Arc<Mutex<String>> {
    let text = Arc::new(Mutex::new(String::new()));
    let sink = Arc::clone(&text);
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = pipe.read(&mut buf) {
            if n == 0 {
                break;
            }
            sink.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
    text
}

fn signal(child: &Child, name: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -{name} failed");
}

/// Waits for the child to exit, at most `limit`; kills it (and fails) after that.
fn wait_at_most(child: &mut Child, limit: Duration) -> (std::process::ExitStatus, Duration) {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return (status, t0.elapsed());
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("still running {limit:?} after the signal");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits until `done` holds, at most `limit` (failing with `what` after that).
fn wait_until(limit: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "waited {limit:?} for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The CSV's data rows, checking that it has the header and only complete lines.
fn csv_rows(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(
        text.is_empty() || text.ends_with('\n'),
        "half a line at the end:\n{text}"
    );
    let mut lines = text.lines();
    if let Some(header) = lines.next() {
        assert!(header.starts_with("seed,landed,reason,"), "{header}");
    }
    lines.map(str::to_string).collect()
}

/// A data row's fields: seed, landed, reason, and the ten numbers after the reason (the
/// reason is quoted and may hold commas).
fn fields(row: &str) -> (u64, bool, String, Vec<String>) {
    let open = row
        .find(",\"")
        .unwrap_or_else(|| panic!("no reason in {row}"));
    let close = row
        .rfind("\",")
        .unwrap_or_else(|| panic!("no reason in {row}"));
    let head: Vec<&str> = row[..open].split(',').collect();
    let rest: Vec<String> = row[close + 2..].split(',').map(str::to_string).collect();
    assert_eq!(head.len(), 2, "{row}");
    assert_eq!(rest.len(), 10, "{row}");
    (
        head[0].parse().unwrap(),
        head[1].parse().unwrap(),
        row[open + 2..close].to_string(),
        rest,
    )
}

fn csv_path(out: &Path, seed: u64, episodes: u64) -> PathBuf {
    out.join(format!("campaign-seed{seed}-n{episodes}.csv"))
}

#[test]
fn sigint_stops_a_billion_episode_campaign_within_2_s() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    let out = dir.path().join("out");
    let episodes: u64 = 1_000_000_000;
    let mut child = spawn(&[
        "campaign",
        "--config",
        cfg.to_str().unwrap(),
        "--episodes",
        &episodes.to_string(),
        "--workers",
        "2",
        "--seed",
        "7",
        "--no-log",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let stdout = collect(child.stdout.take().unwrap());
    let stderr = collect(child.stderr.take().unwrap());
    let csv = csv_path(&out, 7, episodes);
    // Running: the CSV's header is there (before it, the old code was still allocating room
    // for a billion results). Then 2 s of flying, with two episodes in flight.
    wait_until(Duration::from_secs(60), "the CSV header", || {
        std::fs::read_to_string(&csv).is_ok_and(|t| t.starts_with("seed,"))
    });
    std::thread::sleep(Duration::from_secs(2));
    // At least one episode flown, so that the CSV's rows are checked too; the next two are
    // in flight when the signal comes.
    wait_until(Duration::from_secs(60), "a CSV row", || {
        !csv_rows(&csv).is_empty()
    });
    assert!(child.try_wait().unwrap().is_none(), "it ended by itself");
    signal(&child, "INT");
    let (status, took) = wait_at_most(&mut child, Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(100));
    let stderr = stderr.lock().unwrap().clone();
    assert!(
        took <= Duration::from_secs(2),
        "{took:?} from SIGINT to the exit\n{stderr}"
    );
    assert_eq!(status.code(), Some(130), "{stderr}");
    let stdout = stdout.lock().unwrap().clone();
    let s: Value = serde_json::from_str(stdout.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"));
    assert_eq!(s["interrupted"], "SIGINT", "{s}");
    assert_eq!(s["episodes"].as_u64(), Some(episodes), "{s}");
    let flown = s["flown"].as_u64().unwrap();
    let not_flown = s["not_flown"].as_u64().unwrap();
    assert_eq!(flown + not_flown, episodes, "{s}");
    assert_eq!(
        s["landed"].as_u64().unwrap() + s["failed"].as_u64().unwrap(),
        flown,
        "{s}"
    );
    // The CSV has exactly the episodes flown, in seed order, each a real result.
    let rows = csv_rows(&csv);
    assert_eq!(rows.len() as u64, flown, "{s}");
    let mut failed = 0;
    let mut last_seed = None;
    for row in &rows {
        let (seed, landed, reason, numbers) = fields(row);
        assert!(last_seed < Some(seed), "out of seed order: {rows:?}");
        last_seed = Some(seed);
        assert!(
            !reason.contains("interrupted"),
            "not flown, in the CSV: {row}"
        );
        if landed {
            let error_m: f64 = numbers[3].parse().unwrap();
            assert!(error_m.is_finite() && error_m < 1.0, "{row}");
        } else {
            failed += 1;
        }
    }
    assert_eq!(s["failed"].as_u64(), Some(failed), "{s}");
    assert!(flown >= 1 && s["success_rate"].as_f64().is_some(), "{s}");
    // Two workers were flying: their episodes are not flown, not failed.
    assert!(not_flown >= 2, "{s}");
}

#[test]
fn csv_rows_are_flushed_as_episodes_finish_and_the_table_says_what_was_not_flown() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    let out = dir.path().join("out");
    let mut child = spawn(&[
        "campaign",
        "--config",
        cfg.to_str().unwrap(),
        "--episodes",
        "1000",
        "--workers",
        "1",
        "--seed",
        "3",
        "--no-log",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = collect(child.stdout.take().unwrap());
    let stderr = collect(child.stderr.take().unwrap());
    let csv = csv_path(&out, 3, 1000);
    // Two finished episodes reach the file while the campaign runs.
    wait_until(Duration::from_secs(120), "two CSV rows", || {
        csv.is_file() && csv_rows(&csv).len() >= 2
    });
    assert!(child.try_wait().unwrap().is_none(), "it ended by itself");
    let rows = csv_rows(&csv);
    assert_eq!(fields(&rows[0]).0, 3, "{rows:?}");
    assert_eq!(fields(&rows[1]).0, 4, "{rows:?}");
    // stderr is a pipe, not a terminal: plain progress lines.
    wait_until(Duration::from_secs(30), "a progress line", || {
        stderr.lock().unwrap().lines().any(|l| {
            l.starts_with("campaign: ") && l.contains("/1000 episodes, ") && l.contains(" left")
        })
    });
    signal(&child, "INT");
    let (status, took) = wait_at_most(&mut child, Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(100));
    let stdout = stdout.lock().unwrap().clone();
    let stderr = stderr.lock().unwrap().clone();
    assert!(took <= Duration::from_secs(2), "{took:?}\n{stderr}");
    assert_eq!(status.code(), Some(130), "{stdout}\n{stderr}");
    let flown = csv_rows(&csv).len();
    assert!(flown >= 2);
    assert!(
        stdout.contains(&format!("{flown} of 1000 episodes flown")),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "interrupted by SIGINT: {} episodes not flown",
            1000 - flown
        )),
        "{stdout}"
    );
    assert!(
        !stdout.contains("interrupted (SIGINT"),
        "a not-flown episode listed as failed:\n{stdout}"
    );
}

/// Runs `script` (sh, with "$1" a fresh 1 MB tmpfs, private to it) or says why it cannot.
fn in_small_tmpfs(dir: &Path, script: &str, args: &[&str]) -> Option<std::process::Output> {
    let is_root = std::fs::read_to_string("/proc/self/status")
        .map(|s| {
            s.lines()
                .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false);
    if !is_root {
        println!("skipped: a tmpfs needs root");
        return None;
    }
    let probe = Command::new("unshare")
        .args(["-m", "true"])
        .output()
        .map(|o| o.status.success());
    if !matches!(probe, Ok(true)) {
        println!("skipped: unshare -m does not work here ({probe:?})");
        return None;
    }
    let mount = dir.join("small");
    std::fs::create_dir_all(&mount).unwrap();
    let wrapped = format!("mount -t tmpfs -o size=1m tmpfs \"$1\" || exit 97\n{script}");
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", &wrapped, "sh", mount.to_str().unwrap()])
        .args(args)
        .env("TOUCHDOWN", env!("CARGO_BIN_EXE_touchdown"))
        .output()
        .unwrap();
    if out.status.code() == Some(97) {
        println!(
            "skipped: cannot mount a tmpfs: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    Some(out)
}

#[test]
fn a_full_disk_under_the_log_names_enospc_and_the_file_and_the_summary_still_prints() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    // Raw frames fill 1 MB within the first seconds of the landing.
    let Some(out) = in_small_tmpfs(
        dir.path(),
        "exec \"$TOUCHDOWN\" sim --config \"$2\" --seed 3 --log \"$1/sim-seed3.mcap\"",
        &[cfg.to_str().unwrap()],
    ) else {
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The landing went on and its whole summary is on stdout.
    assert!(stdout.contains("landed in"), "{stdout}\n{stderr}");
    assert!(stdout.contains("touchdown error"), "{stdout}");
    assert!(stdout.contains("wall time"), "{stdout}");
    assert!(
        stdout.contains("sim-seed3.mcap (INCOMPLETE:")
            && stdout.contains("No space left on device"),
        "{stdout}"
    );
    assert!(
        stderr.contains("No space left on device") && stderr.contains("sim-seed3.mcap"),
        "{stderr}"
    );
    assert_eq!(out.status.code(), Some(2), "{stdout}\n{stderr}");
}

#[test]
fn a_full_disk_under_the_csv_names_enospc_and_the_file_and_the_table_still_prints() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    // Full before the campaign starts: the CSV's header already fails.
    let Some(out) = in_small_tmpfs(
        dir.path(),
        "head -c 2000000 /dev/zero > \"$1/filler\" 2>/dev/null\n\
         exec \"$TOUCHDOWN\" campaign --config \"$2\" --episodes 2 --workers 2 --seed 5 --no-log --out \"$1\"",
        &[cfg.to_str().unwrap()],
    ) else {
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stdout.contains("2 episodes, "), "{stdout}\n{stderr}");
    assert!(stdout.contains("error (m)"), "{stdout}");
    let csv = "campaign-seed5-n2.csv";
    assert!(
        stderr.contains("No space left on device") && stderr.contains(csv),
        "{stderr}"
    );
    assert!(
        stdout.contains("not written: cannot write ") && stdout.contains(csv),
        "{stdout}"
    );
    assert_eq!(out.status.code(), Some(2), "{stdout}\n{stderr}");
}
