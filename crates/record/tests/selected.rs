//! Camera frames in chunks of their own, and `read_selected`: the numbers of a log read without
//! decompressing its frames, the frames fetched later, damage found where it is, old logs
//! (frames and numbers in the same chunks) read as before.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use common::*;
use record::{ChannelInfo, ChunkDecoder, RecordConfig, RecordError, SelectedLog};

/// A log written by the recorder before frames had chunks of their own: `write_full_log`
/// with `chunk_size_bytes = 16 KiB`, at commit 85f164d. Its messages are the ones
/// `write_full_log` writes today; if that function changes, this test says so and the fixture
/// must stay as it is (it stands for the logs already on disk).
const OLD_LAYOUT: &str = "tests/fixtures/old-layout.mcap";

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(OLD_LAYOUT)
}

fn json(c: &ChannelInfo) -> bool {
    c.message_encoding == "json"
}

fn is_frames(topic: &str) -> bool {
    topic.starts_with("/camera/") && topic != "/camera/annotations"
}

fn small_chunk_log(dir: &Path) -> PathBuf {
    let path = dir.join("run.mcap");
    let config = RecordConfig {
        chunk_size_bytes: 8 << 10,
        ..RecordConfig::default()
    };
    write_full_log(&path, &config);
    path
}

/// Per chunk (in file order): the topics its message index names.
fn chunk_topics(path: &Path) -> Vec<(mcap::records::ChunkIndex, BTreeSet<String>)> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut chunks: Vec<_> = summary
        .chunk_indexes
        .iter()
        .map(|c| {
            let topics = c
                .message_index_offsets
                .keys()
                .map(|id| summary.channels[id].topic.clone())
                .collect();
            (c.clone(), topics)
        })
        .collect();
    chunks.sort_by_key(|(c, _)| c.chunk_start_offset);
    chunks
}

/// Per topic: (schema, encoding, [(log time, data)]).
type ByTopic = BTreeMap<String, (String, String, Vec<(u64, Vec<u8>)>)>;

fn by_topic(log: &record::Log) -> ByTopic {
    let mut out = ByTopic::new();
    for m in &log.messages {
        let c = &log.channels[m.channel];
        out.entry(c.topic.clone())
            .or_insert_with(|| {
                (
                    c.schema_name.clone(),
                    c.message_encoding.clone(),
                    Vec::new(),
                )
            })
            .2
            .push((m.log_time_ns, m.data.clone()));
    }
    out
}

/// Everything `read_selected` found, loaded or fetched back, by topic.
fn selected_by_topic(log: &SelectedLog) -> ByTopic {
    let mut out = ByTopic::new();
    let mut decoder = ChunkDecoder::default();
    let mut records = Vec::new();
    for (i, c) in log.channels.iter().enumerate() {
        let mut messages = Vec::new();
        if let Some(loaded) = &log.loaded[i] {
            assert!(log.located[i].is_empty());
            for (data, t) in loaded.messages().zip(&loaded.log_time_ns) {
                messages.push((*t, data.to_vec()));
            }
        }
        for r in &log.located[i] {
            let chunk = match r.chunk {
                Some(k) => {
                    log.load_chunk(k, &mut decoder, &mut records).unwrap();
                    Some(records.as_slice())
                }
                None => None,
            };
            messages.push((
                r.log_time_ns,
                log.message_data(r, chunk).unwrap().into_owned(),
            ));
            assert_eq!(log.fetch(r).unwrap(), messages.last().unwrap().1);
        }
        if !messages.is_empty() {
            out.insert(
                c.topic.clone(),
                (c.schema_name.clone(), c.message_encoding.clone(), messages),
            );
        }
        assert_eq!(
            c.count as usize,
            log.located[i].len() + log.loaded[i].as_ref().map_or(0, |m| m.len())
        );
    }
    out
}

#[test]
fn frames_have_chunks_of_their_own() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_chunk_log(dir.path());
    let chunks = chunk_topics(&path);
    let (mut frames, mut other) = (0, 0);
    for (c, topics) in &chunks {
        let framed = topics.iter().filter(|t| is_frames(t)).count();
        assert!(
            framed == 0 || framed == topics.len(),
            "chunk at {}: {topics:?}",
            c.chunk_start_offset
        );
        if framed > 0 {
            frames += 1;
        } else if !topics.is_empty() {
            other += 1;
        }
    }
    assert!(
        frames >= 3 && other >= 2,
        "{frames} frame chunks, {other} others"
    );
    // The old layout mixed them.
    assert!(
        chunk_topics(&fixture())
            .iter()
            .any(|(_, t)| t.iter().any(|t| is_frames(t)) && t.contains("/pipeline/track"))
    );
}

#[test]
fn the_numbers_read_without_opening_a_frame_chunk_and_the_frames_fetch_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_chunk_log(dir.path());
    let full = record::read(&path).unwrap();
    let frame_chunks = chunk_topics(&path)
        .iter()
        .filter(|(_, t)| t.iter().any(|t| is_frames(t)))
        .count() as u64;
    for workers in [0, 1, 2, 3] {
        let log = record::read_selected(&path, workers, json).unwrap();
        assert!(log.recovery.complete, "{:?}", log.recovery);
        assert_eq!(
            log.recovery.unopened_chunks, frame_chunks,
            "workers {workers}"
        );
        assert_eq!(log.recovery.messages, full.recovery.messages);
        assert_eq!(log.metadata, full.metadata);
        let topics = |cs: &[ChannelInfo]| -> Vec<(String, u64)> {
            cs.iter().map(|c| (c.topic.clone(), c.count)).collect()
        };
        assert_eq!(topics(&log.channels), topics(&full.channels));
        assert_eq!(
            selected_by_topic(&log),
            by_topic(&full),
            "workers {workers}"
        );
        // Only the JSON channels are in memory.
        for (i, c) in log.channels.iter().enumerate() {
            assert_eq!(log.loaded[i].is_some(), json(c), "{}", c.topic);
        }
    }
    // Loading everything opens everything.
    let all = record::read_selected(&path, 2, |_| true).unwrap();
    assert_eq!(all.recovery.unopened_chunks, 0);
    assert_eq!(selected_by_topic(&all), by_topic(&full));
}

/// Flips a byte in the middle of the compressed records of the chunk at `c`.
fn damage(dir: &Path, path: &Path, c: &mcap::records::ChunkIndex, name: &str) -> PathBuf {
    let mut bytes = std::fs::read(path).unwrap();
    let end = (c.chunk_start_offset + c.chunk_length) as usize;
    bytes[end - c.compressed_size as usize / 2] ^= 0x10;
    let bad = dir.join(name);
    std::fs::write(&bad, &bytes).unwrap();
    bad
}

#[test]
fn a_damaged_frame_chunk_shows_when_its_frames_are_loaded() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_chunk_log(dir.path());
    let chunks = chunk_topics(&path);
    let framed: Vec<_> = chunks
        .iter()
        .filter(|(_, t)| t.iter().any(|t| is_frames(t)))
        .collect();
    let (c, _) = framed[framed.len() / 2];
    let bad = damage(dir.path(), &path, c, "frames.mcap");

    // Reading everything finds it and skips it.
    let everything = record::read(&bad).unwrap();
    assert_eq!(everything.recovery.skipped_chunks.len(), 1);
    assert_eq!(
        everything.recovery.skipped_chunks[0].offset,
        c.chunk_start_offset
    );

    // The numbers do not touch it: all there, nothing reported.
    let full = record::read(&path).unwrap();
    let log = record::read_selected(&bad, 2, json).unwrap();
    assert!(log.recovery.complete && log.recovery.skipped_chunks.is_empty());
    let numbers = |t: &ByTopic| -> ByTopic {
        t.iter()
            .filter(|(_, (_, e, _))| e == "json")
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect()
    };
    let mut loaded = ByTopic::new();
    for (i, c) in log.channels.iter().enumerate() {
        if let Some(m) = &log.loaded[i] {
            let messages = m
                .messages()
                .zip(&m.log_time_ns)
                .map(|(d, t)| (*t, d.to_vec()))
                .collect();
            loaded.insert(
                c.topic.clone(),
                (c.schema_name.clone(), c.message_encoding.clone(), messages),
            );
        }
    }
    assert_eq!(loaded, numbers(&by_topic(&full)));

    // Its frames: an error naming the chunk; the other frames fetch back.
    let mut failed = 0;
    let mut fetched = 0;
    for (i, channel) in log.channels.iter().enumerate() {
        for r in &log.located[i] {
            match log.fetch(r) {
                Ok(_) => fetched += 1,
                Err(RecordError::Damaged { path, reason }) => {
                    assert_eq!(path, bad);
                    assert!(
                        reason.contains(&format!("bytes {}..", c.chunk_start_offset))
                            && reason.contains("damaged"),
                        "{reason}"
                    );
                    assert!(is_frames(&channel.topic), "{}", channel.topic);
                    failed += 1;
                }
                Err(e) => panic!("{e}"),
            }
        }
    }
    assert!(
        failed > 0 && fetched > failed,
        "{failed} failed, {fetched} fetched"
    );
}

#[test]
fn a_damaged_chunk_of_numbers_is_skipped_as_read_skips_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_chunk_log(dir.path());
    let chunks = chunk_topics(&path);
    let numbers: Vec<_> = chunks
        .iter()
        .filter(|(_, t)| t.contains("/pipeline/track"))
        .collect();
    let (c, _) = numbers[numbers.len() / 2];
    let bad = damage(dir.path(), &path, c, "numbers.mcap");
    let everything = record::read(&bad).unwrap();
    let log = record::read_selected(&bad, 2, json).unwrap();
    assert_eq!(
        log.recovery.skipped_chunks,
        everything.recovery.skipped_chunks
    );
    assert_eq!(log.recovery.skipped_chunks.len(), 1);
    assert_eq!(log.recovery.error, None);
    assert!(!log.recovery.complete);
    assert_eq!(log.recovery.messages, everything.recovery.messages);
    assert_eq!(selected_by_topic(&log), by_topic(&everything));
}

#[test]
fn every_cut_reads_selected_as_read_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_chunk_log(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    let cut_path = dir.path().join("cut.mcap");
    let n = bytes.len();
    let mut cuts: Vec<usize> = (1..30).map(|k| n * k / 30).collect();
    cuts.extend([8, 9, 100, n - 1, n - 9, n - 100]);
    for cut in cuts {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let everything = record::read(&cut_path).unwrap();
        let log = record::read_selected(&cut_path, 2, json).unwrap();
        assert_eq!(
            log.recovery.messages, everything.recovery.messages,
            "cut at {cut}"
        );
        assert_eq!(
            log.recovery.error, everything.recovery.error,
            "cut at {cut}"
        );
        assert!(!log.recovery.complete);
        assert_eq!(
            selected_by_topic(&log),
            by_topic(&everything),
            "cut at {cut}"
        );
    }
}

#[test]
fn an_old_log_with_frames_and_numbers_mixed_reads_the_same() {
    let old = record::read(&fixture()).unwrap();
    assert!(old.recovery.complete, "{:?}", old.recovery);
    // The same messages written the new way.
    let dir = tempfile::tempdir().unwrap();
    let path = small_chunk_log(dir.path());
    let new = record::read(&path).unwrap();
    assert_eq!(
        by_topic(&old),
        by_topic(&new),
        "{OLD_LAYOUT} no longer matches write_full_log: see OLD_LAYOUT"
    );
    assert_eq!(old.metadata, new.metadata);
    // Every chunk holds numbers: read_selected opens them all and reads what read reads.
    let selected = record::read_selected(&fixture(), 2, json).unwrap();
    assert_eq!(selected.recovery.unopened_chunks, 0);
    assert!(selected.recovery.complete);
    assert_eq!(selected_by_topic(&selected), by_topic(&old));
    let scanned = record::scan(&fixture(), |_, _, _| {}).unwrap();
    assert_eq!(scanned.recovery, old.recovery);
}

/// Another writer's layout: a chunk that holds only frames also carries the channel record of
/// a JSON channel whose messages come later. The chunk is left closed at first; the JSON
/// message then has no known channel, and the reader reads again opening every chunk.
#[test]
fn a_channel_record_in_a_frame_chunk_is_still_found() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("foreign.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .create(file)
        .unwrap();
    let image_schema = w.add_schema("foxglove.RawImage", "protobuf", b"").unwrap();
    let image = w
        .add_channel(image_schema, "/camera/image", "protobuf", &BTreeMap::new())
        .unwrap();
    let frame = |w: &mut mcap::Writer<_>, t: u64| {
        let header = mcap::records::MessageHeader {
            channel_id: image,
            sequence: t as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, &[t as u8; 1000]).unwrap();
    };
    frame(&mut w, 1);
    w.flush().unwrap();
    frame(&mut w, 2);
    let json_schema = w.add_schema("touchdown.X", "jsonschema", b"{}").unwrap();
    let numbers = w
        .add_channel(json_schema, "/numbers", "json", &BTreeMap::new())
        .unwrap();
    w.flush().unwrap();
    let header = mcap::records::MessageHeader {
        channel_id: numbers,
        sequence: 0,
        log_time: 3,
        publish_time: 3,
    };
    w.write_to_known_channel(&header, b"{\"x\":1}").unwrap();
    w.finish().unwrap();
    drop(w);

    let full = record::read(&path).unwrap();
    let log = record::read_selected(&path, 2, json).unwrap();
    assert_eq!(log.recovery.unopened_chunks, 0);
    assert_eq!(selected_by_topic(&log), by_topic(&full));
    let i = log.channel_index("/numbers").unwrap();
    assert_eq!(log.loaded[i].as_ref().unwrap().len(), 1);
}

#[test]
fn not_mcap_is_an_error_and_a_missing_file_too() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.mcap");
    std::fs::write(&path, b"hello world, not mcap").unwrap();
    assert!(matches!(
        record::read_selected(&path, 2, json),
        Err(RecordError::NotMcap { .. })
    ));
    std::fs::write(&path, b"\x89MC").unwrap();
    assert!(matches!(
        record::read_selected(&path, 2, json),
        Err(RecordError::NotMcap { .. })
    ));
    assert!(matches!(
        record::read_selected(&dir.path().join("none.mcap"), 2, json),
        Err(RecordError::Io { .. })
    ));
}
