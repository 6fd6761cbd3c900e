//! A damaged chunk hides only itself: one flipped byte inside a chunk's compressed records
//! loses that chunk's messages, every other chunk still reads, and the skip is reported with
//! where it was.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use record::RecordConfig;

/// (topic, log time, data) of every message, in file order.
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

/// A log of many small chunks, its bytes and its chunk index.
fn small_chunk_log(dir: &std::path::Path) -> (std::path::PathBuf, Vec<u8>, mcap::Summary) {
    let path = dir.join("full.mcap");
    let config = RecordConfig {
        chunk_size_bytes: 8 << 10,
        ..RecordConfig::default()
    };
    write_full_log(&path, &config);
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 5,
        "{} chunks",
        summary.chunk_indexes.len()
    );
    (path, bytes, summary)
}

/// Flips one byte in the middle of chunk `k`'s compressed records; returns the damaged file
/// and the messages of that chunk as the undamaged file has them.
fn damage_chunk(
    dir: &std::path::Path,
    bytes: &[u8],
    summary: &mcap::Summary,
    k: usize,
) -> (std::path::PathBuf, Vec<(u64, Vec<u8>)>) {
    let index = &summary.chunk_indexes[k];
    let lost: Vec<(u64, Vec<u8>)> = summary
        .stream_chunk(bytes, index)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.log_time, m.data.into_owned())
        })
        .collect();
    // The compressed records are the last compressed_size bytes of the chunk record.
    let end = (index.chunk_start_offset + index.chunk_length) as usize;
    let at = end - index.compressed_size as usize / 2;
    let mut damaged = bytes.to_vec();
    damaged[at] ^= 0x10;
    let path = dir.join(format!("chunk{k}-flipped.mcap"));
    std::fs::write(&path, &damaged).unwrap();
    (path, lost)
}

#[test]
fn a_flipped_byte_loses_only_its_chunk_and_the_skip_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let (path, bytes, summary) = small_chunk_log(dir.path());
    let full = record::read(&path).unwrap();
    assert!(full.recovery.complete && full.recovery.skipped_chunks.is_empty());
    let all = messages(&full);

    let k = summary.chunk_indexes.len() / 2;
    let (bad, lost) = damage_chunk(dir.path(), &bytes, &summary, k);
    assert!(!lost.is_empty());
    let log = record::read(&bad).unwrap();

    // Read to the end: every message but the damaged chunk's, in order.
    assert_eq!(log.recovery.error, None, "{:?}", log.recovery);
    assert!(!log.recovery.complete);
    let expected: Vec<_> = all
        .iter()
        .filter(|(_, t, d)| !lost.iter().any(|(lt, ld)| lt == t && ld == d))
        .cloned()
        .collect();
    assert_eq!(expected.len(), all.len() - lost.len());
    assert_eq!(log.recovery.messages, expected.len() as u64);
    assert_eq!(messages(&log), expected);
    // Channel counts agree, the metadata and summary after the damage are there.
    let counted: u64 = log.channels.iter().map(|c| c.count).sum();
    assert_eq!(counted, log.recovery.messages);
    assert_eq!(log.metadata, full.metadata);

    // The skip, where MCAP's own index says the chunk is.
    let index = &summary.chunk_indexes[k];
    assert_eq!(log.recovery.skipped_chunks.len(), 1);
    let skipped = &log.recovery.skipped_chunks[0];
    assert_eq!(
        (skipped.offset, skipped.length),
        (index.chunk_start_offset, index.chunk_length)
    );
    assert_eq!(
        (skipped.message_start_time_ns, skipped.message_end_time_ns),
        (index.message_start_time, index.message_end_time)
    );
    assert!(
        skipped.reason.to_lowercase().contains("crc") || skipped.reason.contains("zstd"),
        "{}",
        skipped.reason
    );

    // Streaming reads the same.
    let scanned = record::scan(&bad, |_, _, _| {}).unwrap();
    assert_eq!(scanned.recovery, log.recovery);
    eprintln!(
        "chunk {k} of {}: {} of {} messages read ({} lost), skipped {}",
        summary.chunk_indexes.len(),
        log.recovery.messages,
        all.len(),
        lost.len(),
        skipped
    );
}

#[test]
fn a_damaged_first_chunk_keeps_the_channels_it_defined() {
    // The first chunk carries the schema and channel records of the first messages: the
    // messages on those channels in later chunks still read, with the summary's channels.
    let dir = tempfile::tempdir().unwrap();
    let (path, bytes, summary) = small_chunk_log(dir.path());
    let full = record::read(&path).unwrap();
    let (bad, lost) = damage_chunk(dir.path(), &bytes, &summary, 0);
    assert!(!lost.is_empty());
    let log = record::read(&bad).unwrap();
    assert_eq!(log.recovery.error, None, "{:?}", log.recovery);
    assert_eq!(log.recovery.skipped_chunks.len(), 1);
    assert_eq!(
        log.recovery.messages,
        full.recovery.messages - lost.len() as u64
    );
    let topics = |l: &record::Log| {
        let mut t: Vec<(String, String)> = l
            .channels
            .iter()
            .filter(|c| c.count > 0)
            .map(|c| (c.topic.clone(), c.schema_name.clone()))
            .collect();
        t.sort();
        t
    };
    // Every channel with messages outside the first chunk is still there, schema and all.
    let after: std::collections::BTreeSet<String> = full
        .messages
        .iter()
        .filter(|m| m.log_time_ns > summary.chunk_indexes[0].message_end_time)
        .map(|m| full.channels[m.channel].topic.clone())
        .collect();
    for (topic, schema) in topics(&log) {
        let f = full.channel(&topic).unwrap();
        assert_eq!(schema, f.schema_name, "{topic}");
    }
    for topic in after {
        assert!(log.channel(&topic).is_some(), "{topic} lost");
    }
}

#[test]
fn every_chunk_damaged_in_turn_loses_only_itself() {
    let dir = tempfile::tempdir().unwrap();
    let (path, bytes, summary) = small_chunk_log(dir.path());
    let full = record::read(&path).unwrap();
    for k in 0..summary.chunk_indexes.len() {
        // `lost` may be empty: a frame channel's records get a chunk of their own when its
        // first frame comes after the other channels' records were written.
        let (bad, lost) = damage_chunk(dir.path(), &bytes, &summary, k);
        let log = record::read(&bad).unwrap();
        assert_eq!(log.recovery.error, None, "chunk {k}: {:?}", log.recovery);
        assert_eq!(log.recovery.skipped_chunks.len(), 1, "chunk {k}");
        assert_eq!(
            log.recovery.messages,
            full.recovery.messages - lost.len() as u64,
            "chunk {k}"
        );
        std::fs::remove_file(&bad).unwrap();
    }
}
