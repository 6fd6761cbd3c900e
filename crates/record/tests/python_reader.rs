//! The Python `mcap` package reads our files: every JSON message validates against its
//! channel's schema, every protobuf message decodes with its channel's descriptors, images
//! decode to the right size, and a truncated file reads with the non-seeking reader.
//!
//! Interpreter: `$TOUCHDOWN_PYTHON`, else `<workspace>/.venv/bin/python` (made by
//! scripts/setup), with mcap, mcap-protobuf-support, jsonschema, numpy and pillow.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command as Process;

use common::*;
use record::{ImageEncoding, RecordConfig};

const PACKAGES: &str = "mcap, mcap-protobuf-support, jsonschema, numpy, pillow";

fn python() -> PathBuf {
    let python = match std::env::var_os("TOUCHDOWN_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"),
    };
    assert!(
        python.exists(),
        "no Python interpreter at {} (set TOUCHDOWN_PYTHON, or run scripts/setup to create the \
         workspace venv with {PACKAGES})",
        python.display()
    );
    let probe = Process::new(&python)
        .args(["-c", "import mcap, mcap_protobuf, jsonschema, numpy, PIL"])
        .output()
        .unwrap();
    assert!(
        probe.status.success(),
        "{} lacks packages ({PACKAGES}); run scripts/setup: {}",
        python.display(),
        String::from_utf8_lossy(&probe.stderr)
    );
    python
}

fn check(python: &Path, file: &Path, non_seeking: bool) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/check_log.py");
    let mut command = Process::new(python);
    command.arg(&script).arg(file).args([
        "--width",
        &WIDTH.to_string(),
        "--height",
        &HEIGHT.to_string(),
    ]);
    if non_seeking {
        command.arg("--non-seeking");
    }
    let output = command.output().unwrap();
    assert!(
        output.status.success(),
        "check_log.py failed on {}: {}",
        file.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn topic_counts(log: &record::Log) -> serde_json::Value {
    let counts: BTreeMap<String, u64> = log
        .channels
        .iter()
        .map(|c| (c.topic.clone(), c.count))
        .collect();
    serde_json::to_value(counts).unwrap()
}

#[test]
fn python_mcap_reads_validates_and_decodes_our_logs() {
    let python = python();
    let dir = tempfile::tempdir().unwrap();
    for (name, encoding) in [
        ("raw", ImageEncoding::Raw),
        ("png", ImageEncoding::Png),
        ("jpeg", ImageEncoding::Jpeg { quality: 80 }),
    ] {
        let path = dir.path().join(format!("{name}.mcap"));
        let config = RecordConfig {
            image_encoding: encoding,
            chunk_size_bytes: 16 << 10,
            ..RecordConfig::default()
        };
        write_full_log(&path, &config);
        let ours = record::read(&path).unwrap();
        let json_messages: u64 = ours
            .channels
            .iter()
            .filter(|c| c.message_encoding == "json")
            .map(|c| c.count)
            .sum();

        let report = check(&python, &path, false);
        assert_eq!(report["messages"], ours.recovery.messages, "{name}");
        assert_eq!(
            report["summary_message_count"], ours.recovery.messages,
            "{name}"
        );
        assert_eq!(report["topics"], topic_counts(&ours), "{name}");
        assert_eq!(report["json_validated"], json_messages, "{name}");
        assert_eq!(
            report["protobuf_decoded"],
            ours.recovery.messages - json_messages,
            "{name}"
        );
        assert_eq!(report["images_checked"], 2 * FRAMES, "{name}");
        assert_eq!(
            report["metadata"][record::METADATA_RUN],
            serde_json::to_value(run_metadata()).unwrap()
        );
        assert!(report["metadata"][record::METADATA_SUMMARY][record::SUMMARY_KEY].is_string());

        // The non-seeking reader agrees on the complete file…
        let linear = check(&python, &path, true);
        assert_eq!(linear["error"], serde_json::Value::Null, "{name}: {linear}");
        assert_eq!(linear["messages"], ours.recovery.messages);

        // …and on a truncated one: the same whole chunks, an error where it stops.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join(format!("{name}-cut.mcap"));
        for fraction in [0.3, 0.55] {
            std::fs::write(&cut, &bytes[..(bytes.len() as f64 * fraction) as usize]).unwrap();
            let ours_cut = record::read(&cut).unwrap();
            assert!(!ours_cut.recovery.complete);
            assert!(ours_cut.recovery.messages > 0, "{name} at {fraction}");
            let theirs = check(&python, &cut, true);
            assert!(
                theirs["error"].is_string(),
                "{name} at {fraction}: {theirs}"
            );
            assert_eq!(
                theirs["messages"], ours_cut.recovery.messages,
                "{name} at {fraction}"
            );
            assert_eq!(
                theirs["topics"],
                topic_counts(&ours_cut),
                "{name} at {fraction}"
            );
        }
    }
}

/// A flipped byte in a middle chunk: the Python `mcap` package, skipping the chunks whose CRC
/// fails, reads what we read, and skips the same chunk.
#[test]
fn python_mcap_skips_the_same_damaged_chunk() {
    let python = python();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let config = RecordConfig {
        chunk_size_bytes: 8 << 10,
        ..RecordConfig::default()
    };
    write_full_log(&path, &config);
    let mut bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let index = summary.chunk_indexes[summary.chunk_indexes.len() / 2].clone();
    let end = (index.chunk_start_offset + index.chunk_length) as usize;
    bytes[end - index.compressed_size as usize / 2] ^= 0x10;
    let bad = dir.path().join("flipped.mcap");
    std::fs::write(&bad, &bytes).unwrap();

    let ours = record::read(&bad).unwrap();
    assert_eq!(ours.recovery.error, None);
    assert_eq!(ours.recovery.skipped_chunks.len(), 1);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/skip_damaged.py");
    let output = Process::new(&python)
        .arg(&script)
        .arg(&bad)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "skip_damaged.py: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let theirs: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(theirs["messages"], ours.recovery.messages, "{theirs}");
    assert_eq!(theirs["topics"], topic_counts(&ours));
    let skipped = theirs["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{theirs}");
    assert_eq!(
        skipped[0]["start_ns"],
        ours.recovery.skipped_chunks[0].message_start_time_ns
    );
    assert_eq!(
        skipped[0]["end_ns"],
        ours.recovery.skipped_chunks[0].message_end_time_ns
    );
}
