//! Files cut short — by a truncation or by killing the writer — read back as a prefix.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use common::*;
use msgs::Command;
use record::{RecordConfig, Recorder, topics};

/// Messages as (topic, log time, data), in file order.
fn messages(log: &record::Log) -> Vec<(String, u64, Vec<u8>)> {
    log.messages
        .iter()
        .map(|m| {
            (
                log.channels[m.channel].topic.clone(),
                m.log_time_ns,
                m.data.clone(),
            )
        })
        .collect()
}

#[test]
fn every_cut_reads_back_a_prefix_and_says_it_is_incomplete() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    // Small chunks, so that a cut falls between many chunks.
    let config = RecordConfig {
        chunk_size_bytes: 8 << 10,
        ..RecordConfig::default()
    };
    write_full_log(&path, &config);
    let bytes = std::fs::read(&path).unwrap();
    let full = record::read(&path).unwrap();
    assert!(full.recovery.complete);
    let all = messages(&full);

    let cut_path = dir.path().join("cut.mcap");
    let mut recovered_counts = Vec::new();
    // Offsets from just past the magic to a byte before the end, with the middle sampled
    // densely enough to land inside and between chunks.
    let mut cuts: Vec<usize> = vec![
        8,
        9,
        30,
        200,
        bytes.len() - 1,
        bytes.len() - 9,
        bytes.len() - 100,
    ];
    cuts.extend((1..40).map(|k| bytes.len() * k / 40));
    cuts.sort_unstable();
    for &cut in &cuts {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let log = record::read(&cut_path).unwrap();
        assert!(!log.recovery.complete, "cut at {cut}");
        assert!(log.recovery.error.is_some(), "cut at {cut}");
        let got = messages(&log);
        assert_eq!(log.recovery.messages, got.len() as u64);
        assert_eq!(got[..], all[..got.len()], "cut at {cut}: not a prefix");
        // Channel counts agree with the messages.
        let counted: u64 = log.channels.iter().map(|c| c.count).sum();
        assert_eq!(counted, got.len() as u64);
        recovered_counts.push(got.len());
        // The run's metadata comes first in the file: any cut past it keeps it.
        if cut > 400 {
            assert_eq!(
                log.metadata[record::METADATA_RUN],
                run_metadata(),
                "cut at {cut}"
            );
        }
    }
    assert!(
        recovered_counts.windows(2).all(|w| w[0] <= w[1]),
        "{recovered_counts:?}"
    );
    assert_eq!(recovered_counts[0], 0);
    // A cut in the summary section loses no message.
    assert_eq!(*recovered_counts.last().unwrap(), all.len());
    // Cuts in the middle recover something but not everything.
    let middle = recovered_counts[recovered_counts.len() / 2];
    assert!(middle > 0 && middle < all.len(), "{recovered_counts:?}");
}

/// Environment variable that turns `child_writer` into the writer process of the kill test.
const CHILD_PATH_VAR: &str = "RECORD_KILL_TEST_PATH";
const FLUSH_INTERVAL_S: f64 = 0.2;

/// The writer process of `a_killed_writer_loses_at_most_the_flush_interval` (does nothing
/// when run on its own). Logs a command every 5 ms with its wall-clock age as the time, and
/// prints that age every 50 ms, until it is killed.
#[test]
#[ignore = "run by a_killed_writer_loses_at_most_the_flush_interval as a child process"]
fn child_writer() {
    let Some(path) = std::env::var_os(CHILD_PATH_VAR) else {
        return;
    };
    let config = RecordConfig {
        flush_interval_s: FLUSH_INTERVAL_S,
        ..RecordConfig::default()
    };
    let recorder = Recorder::create(Path::new(&path), &config, &run_metadata()).unwrap();
    let start = Instant::now();
    let frame = tight(WIDTH, HEIGHT, msgs::PixelFormat::Gray8, 1);
    for i in 0.. {
        let age_ns = start.elapsed().as_nanos() as u64;
        recorder
            .json(topics::PIPELINE_COMMAND, age_ns, &command(i))
            .unwrap();
        recorder.image(
            topics::CAMERA_IMAGE,
            age_ns,
            "camera",
            WIDTH,
            HEIGHT,
            WIDTH,
            msgs::PixelFormat::Gray8,
            &frame,
        );
        if i.is_multiple_of(10) {
            println!("age_ns {age_ns}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_killed_writer_loses_at_most_the_flush_interval() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut child = Process::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_writer",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_PATH_VAR, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Keep the pipe open until the kill: a closed pipe would make the child's println! panic
    // and unwind, which finishes the file cleanly.
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut last_age_ns = 0u64;
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Some(age) = line.strip_prefix("age_ns ") {
            last_age_ns = age.trim().parse().unwrap();
            if last_age_ns >= 1_000_000_000 {
                break;
            }
        }
        assert!(
            Instant::now() < deadline,
            "the child writer did not get going"
        );
    }
    // SIGKILL: no destructor, no finish().
    child.kill().unwrap();
    child.wait().unwrap();
    drop(lines);

    let log = record::read(&path).unwrap();
    assert!(!log.recovery.complete);
    assert_eq!(log.metadata[record::METADATA_RUN], run_metadata());
    let commands: Vec<(u64, Command)> = log.json(topics::PIPELINE_COMMAND).unwrap();
    let last_ns = commands.last().map_or(0, |(t, _)| *t);
    // Everything older than one flush interval (plus scheduling slack on a busy machine)
    // before the kill reached the file.
    let slack_ns = 500_000_000;
    let lost_ns = last_age_ns.saturating_sub(last_ns);
    assert!(
        lost_ns <= (FLUSH_INTERVAL_S * 1e9) as u64 + slack_ns,
        "lost {:.3} s: last message at {:.3} s, killed after {:.3} s",
        lost_ns as f64 * 1e-9,
        last_ns as f64 * 1e-9,
        last_age_ns as f64 * 1e-9
    );
    for (i, (_, c)) in commands.iter().enumerate() {
        assert_eq!(*c, command(i as u64), "message {i}");
    }
    let images = log.images(topics::CAMERA_IMAGE).count();
    assert!(images > 0);
    for image in log.images(topics::CAMERA_IMAGE) {
        assert_eq!(image.unwrap().data.len(), (WIDTH * HEIGHT) as usize);
    }
}

#[test]
fn a_quiet_writer_still_flushes_within_the_interval() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("quiet.mcap");
    let config = RecordConfig {
        flush_interval_s: 0.1,
        ..RecordConfig::default()
    };
    let recorder = Recorder::create(&path, &config, &run_metadata()).unwrap();
    // Before any message: header and metadata are on disk already.
    let early = record::read(&path).unwrap();
    assert_eq!(early.metadata[record::METADATA_RUN], run_metadata());
    assert_eq!(early.recovery.messages, 0);

    let logged = Instant::now();
    recorder
        .json(topics::PIPELINE_COMMAND, 7, &command(3))
        .unwrap();
    // One small message never fills a chunk: only the timer can put it on disk.
    let seen_after = loop {
        let log = record::read(&path).unwrap();
        if log.recovery.messages == 1 {
            assert_eq!(
                log.json::<Command>(topics::PIPELINE_COMMAND).unwrap(),
                [(7, command(3))]
            );
            break logged.elapsed();
        }
        assert!(
            logged.elapsed() < Duration::from_secs(5),
            "the message never reached the file"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    assert!(
        seen_after < Duration::from_millis(100 + 600),
        "{seen_after:?}"
    );
    recorder.finish().unwrap();
}

#[test]
fn an_empty_log_is_complete_with_its_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.mcap");
    Recorder::create(&path, &RecordConfig::default(), &run_metadata())
        .unwrap()
        .finish()
        .unwrap();
    let log = record::read(&path).unwrap();
    assert!(log.recovery.complete);
    assert_eq!((log.recovery.messages, log.channels.len()), (0, 0));
    assert_eq!(log.metadata[record::METADATA_RUN], run_metadata());
    let _: BTreeMap<String, String> = log.metadata[record::METADATA_RUN].clone();
}
