//! A whole-log MCAP reader built for speed: chunks are decompressed on all cores, JSON messages
//! are kept, everything else (camera frames, protobuf) is only located, to be fetched on demand.
//!
//! It reads exactly what [`record::read`] reads, with the same recovery rules: records front to
//! back from the start, a chunk used only whole and with a good CRC, a damaged chunk skipped
//! (and listed in [`Recovery::skipped_chunks`]) and reading gone on after it, reading stopped
//! only where the records can no longer be followed. What differs is the work: the
//! top-level records are walked first (chunk bodies skipped with a seek), then the chunks are
//! decompressed by worker threads while the calling thread takes their records in file order.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, mpsc};

use mcap::records::{Record, op};
use record::{Recovery, SkippedChunk};

/// Largest record the reader accepts, bytes (the same limit as `record::read`).
const RECORD_LENGTH_LIMIT: u64 = 1 << 30;
/// MCAP's magic, at both ends of a file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Opcode and length before every record.
const RECORD_PREFIX: usize = 9;
/// The fixed part of a chunk record before its compression string and data.
const CHUNK_HEADER_FIXED: usize = 8 + 8 + 8 + 4 + 4;
/// Channel id, sequence, log time, publish time before a message's data.
const MESSAGE_HEADER: usize = 2 + 4 + 8 + 8;

/// Why a log could not be read at all (a truncated or damaged one still reads: see
/// [`FastLog::recovery`]).
#[derive(Debug)]
pub enum ReadError {
    /// The file cannot be opened or read.
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is not MCAP.
    NotMcap { path: PathBuf, reason: String },
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            ReadError::NotMcap { path, reason } => {
                write!(f, "{} is not an MCAP file: {reason}", path.display())
            }
        }
    }
}

impl std::error::Error for ReadError {}

/// A channel of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channel {
    pub id: u16,
    pub topic: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    /// Messages recovered on it.
    pub count: u64,
}

/// Where a message's bytes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Inside the decompressed chunk with this index into [`FastLog::chunks`].
    Chunk(u32),
    /// In the file itself (a message outside any chunk).
    File,
}

/// A message that was located but not kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageRef {
    pub log_time_ns: u64,
    pub source: Source,
    /// Offset of the message's data in the decompressed chunk (or the file).
    pub offset: u64,
    pub len: u64,
}

/// A chunk record of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkInfo {
    /// File offset of the chunk record (its opcode byte).
    pub record_offset: u64,
    /// Length of the whole record, bytes.
    pub record_length: u64,
    /// Log times of its first and last message (from its header), ns.
    pub message_start_time_ns: u64,
    pub message_end_time_ns: u64,
    /// File offset of the compressed records.
    pub data_offset: u64,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
    /// CRC32 of the uncompressed records (0: none written).
    pub crc: u32,
    /// `""`, `zstd` or `lz4`.
    pub compression: String,
}

/// The messages of one kept channel, back to back.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Kept {
    pub log_time_ns: Vec<u64>,
    /// All messages' bytes, concatenated.
    pub data: Vec<u8>,
    /// End of each message in `data`.
    pub ends: Vec<usize>,
}

impl Kept {
    /// The messages' bytes, in file order.
    pub fn messages(&self) -> impl Iterator<Item = &[u8]> + '_ {
        let mut start = 0;
        self.ends.iter().map(move |&end| {
            let m = &self.data[start..end];
            start = end;
            m
        })
    }

    pub fn len(&self) -> usize {
        self.ends.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }
}

/// A log as [`read`] found it.
#[derive(Debug)]
pub struct FastLog {
    pub path: PathBuf,
    /// Kept open so that frames can be fetched later even if the file is moved.
    pub file: File,
    /// In the order they appear in the file.
    pub channels: Vec<Channel>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub recovery: Recovery,
    /// Per channel: its messages, if the channel is one that is kept (JSON).
    pub kept: Vec<Option<Kept>>,
    /// Per channel: where its messages are, for channels that are not kept.
    pub refs: Vec<Vec<MessageRef>>,
    pub chunks: Vec<ChunkInfo>,
}

impl FastLog {
    /// Index of the channel on `topic`.
    pub fn channel_index(&self, topic: &str) -> Option<usize> {
        self.channels.iter().position(|c| c.topic == topic)
    }
}

/// A top-level record, in file order.
enum Item {
    /// A record to interpret (schema, channel, message, metadata, footer...).
    Record {
        opcode: u8,
        body: Vec<u8>,
        offset: u64,
    },
    /// The chunk with this index.
    Chunk(usize),
    /// A chunk whose header could not be used: stepped over.
    Skipped(SkippedChunk),
}

/// Reads the log at `path`. `keep(channel)` says whose messages to keep in memory; the others
/// are located only. Decompresses on `workers` threads.
pub fn read(
    path: &Path,
    workers: usize,
    keep: impl Fn(&Channel) -> bool,
) -> Result<FastLog, ReadError> {
    let io_error = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io_error)?;
    let file_len = file.metadata().map_err(io_error)?.len();
    let (items, chunks, walk_error) = walk(path, &file, file_len)?;

    let mut acc = Acc::default();
    let mut state = State {
        path,
        schemas: HashMap::new(),
        channel_index: HashMap::new(),
        saw_footer: false,
        keep: &keep,
        summary: None,
    };

    let next_chunk = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let pool: Mutex<Vec<Vec<u8>>> = Mutex::new(Vec::new());
    let (tx, rx) = mpsc::channel::<(usize, Result<Vec<u8>, String>)>();
    let chunk_count = chunks.len();
    let mut error: Option<String> = None;
    std::thread::scope(|scope| {
        for _ in 0..workers.clamp(1, chunk_count.max(1)) {
            let tx = tx.clone();
            let (file, chunks, next_chunk, stop, pool) =
                (&file, &chunks, &next_chunk, &stop, &pool);
            scope.spawn(move || {
                let mut decoder = Decoder::default();
                loop {
                    // Take a buffer before claiming a chunk, so the chunk the consumer waits
                    // for is never the one that waits for a buffer.
                    let mut out = pool
                        .lock()
                        .ok()
                        .and_then(|mut p| p.pop())
                        .unwrap_or_default();
                    let i = next_chunk.fetch_add(1, Ordering::Relaxed);
                    if i >= chunks.len() || stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let result = decoder.load(file, &chunks[i], &mut out).map(|()| out);
                    if tx.send((i, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);

        // The consumer: every top-level record in file order, chunks as they arrive.
        let mut waiting: HashMap<usize, Result<Vec<u8>, String>> = HashMap::new();
        for item in &items {
            let outcome = match item {
                Item::Record {
                    opcode,
                    body,
                    offset,
                } => state.top_level(&mut acc, *opcode, body, *offset),
                Item::Chunk(i) => {
                    let result = loop {
                        if let Some(r) = waiting.remove(i) {
                            break r;
                        }
                        match rx.recv() {
                            Ok((j, r)) => {
                                waiting.insert(j, r);
                            }
                            Err(_) => break Err("a decompression thread stopped".to_string()),
                        }
                    };
                    // A damaged chunk is skipped whole; the next one is read as usual.
                    let checked = result.and_then(|buf| match check_chunk(&buf) {
                        Ok(()) => Ok(buf),
                        Err(e) => {
                            if let Ok(mut p) = pool.lock() {
                                p.push(buf);
                            }
                            Err(e)
                        }
                    });
                    match checked {
                        Ok(buf) => {
                            let outcome = state.chunk(&mut acc, *i as u32, &buf);
                            if let Ok(mut p) = pool.lock() {
                                p.push(buf);
                            }
                            outcome
                        }
                        Err(reason) => {
                            let c = &chunks[*i];
                            acc.recovery.skipped_chunks.push(SkippedChunk {
                                offset: c.record_offset,
                                length: c.record_length,
                                message_start_time_ns: c.message_start_time_ns,
                                message_end_time_ns: c.message_end_time_ns,
                                reason,
                            });
                            Ok(())
                        }
                    }
                }
                Item::Skipped(skipped) => {
                    acc.recovery.skipped_chunks.push(skipped.clone());
                    Ok(())
                }
            };
            if let Err(e) = outcome {
                error = Some(e);
                break;
            }
        }
        stop.store(true, Ordering::Relaxed);
        drop(rx);
    });

    let error = error.or(walk_error);
    acc.recovery.error = match error {
        Some(e) => Some(e),
        None if !state.saw_footer => Some("the file ends before its footer".into()),
        None => None,
    };
    acc.recovery.complete = acc.recovery.error.is_none() && acc.recovery.skipped_chunks.is_empty();
    Ok(FastLog {
        path: path.to_path_buf(),
        file,
        channels: acc.channels,
        metadata: acc.metadata,
        recovery: acc.recovery,
        kept: acc.kept,
        refs: acc.refs,
        chunks,
    })
}

/// What the consumer has read so far.
#[derive(Default)]
struct Acc {
    channels: Vec<Channel>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    recovery: Recovery,
    kept: Vec<Option<Kept>>,
    refs: Vec<Vec<MessageRef>>,
}

/// What the consumer knows so far.
struct State<'k, K> {
    path: &'k Path,
    schemas: HashMap<u16, (String, String)>,
    channel_index: HashMap<u16, usize>,
    saw_footer: bool,
    keep: &'k K,
    /// The summary section's channels, read once a message's channel record was lost with a
    /// skipped chunk (None: not read yet).
    summary: Option<HashMap<u16, record::ChannelInfo>>,
}

impl<K: Fn(&Channel) -> bool> State<'_, K> {
    fn top_level(
        &mut self,
        log: &mut Acc,
        opcode: u8,
        body: &[u8],
        offset: u64,
    ) -> Result<(), String> {
        if opcode == op::MESSAGE {
            return self.message(log, body, Source::File, offset);
        }
        let record =
            mcap::parse_record(opcode, body).map_err(|e| format!("record 0x{opcode:02x}: {e}"))?;
        match record {
            Record::Metadata(m) => {
                log.metadata.insert(m.name, m.metadata);
            }
            Record::Footer(_) => self.saw_footer = true,
            other => self.definition(log, other),
        }
        Ok(())
    }

    /// A schema or channel record (anything else is ignored).
    fn definition(&mut self, log: &mut Acc, record: Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas
                    .entry(header.id)
                    .or_insert((header.name, header.encoding));
            }
            Record::Channel(channel) => {
                // The summary section repeats channels: keep the first.
                if self.channel_index.contains_key(&channel.id) {
                    return;
                }
                let (schema_name, schema_encoding) = self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default();
                self.add_channel(
                    log,
                    Channel {
                        id: channel.id,
                        topic: channel.topic,
                        schema_name,
                        schema_encoding,
                        message_encoding: channel.message_encoding,
                        count: 0,
                    },
                );
            }
            _ => {}
        }
    }

    fn add_channel(&mut self, log: &mut Acc, info: Channel) -> usize {
        let index = log.channels.len();
        let kept = (self.keep)(&info).then(Kept::default);
        self.channel_index.insert(info.id, index);
        log.channels.push(info);
        log.kept.push(kept);
        log.refs.push(Vec::new());
        index
    }

    /// A channel whose record was in a skipped chunk, from the summary section (None: no
    /// chunk was skipped, or the summary does not have it either).
    fn lost_channel(&mut self, log: &mut Acc, id: u16) -> Option<usize> {
        if log.recovery.skipped_chunks.is_empty() {
            return None;
        }
        let path = self.path;
        let summary = self
            .summary
            .get_or_insert_with(|| record::summary_channels(path).unwrap_or_default());
        let c = summary.remove(&id)?;
        Some(self.add_channel(
            log,
            Channel {
                id: c.id,
                topic: c.topic,
                schema_name: c.schema_name,
                schema_encoding: c.schema_encoding,
                message_encoding: c.message_encoding,
                count: 0,
            },
        ))
    }

    /// A message record's body found at `offset` of `source`.
    fn message(
        &mut self,
        log: &mut Acc,
        body: &[u8],
        source: Source,
        offset: u64,
    ) -> Result<(), String> {
        if body.len() < MESSAGE_HEADER {
            return Err(format!(
                "record 0x05: a message of {} bytes is shorter than its header",
                body.len()
            ));
        }
        let channel_id = u16::from_le_bytes([body[0], body[1]]);
        let log_time_ns = u64::from_le_bytes(le8(&body[6..14]));
        let index = match self.channel_index.get(&channel_id) {
            Some(&index) => index,
            None => self.lost_channel(log, channel_id).ok_or_else(|| {
                format!(
                    "message at {log_time_ns} ns on channel {channel_id} before that channel's record"
                )
            })?,
        };
        let data = &body[MESSAGE_HEADER..];
        log.channels[index].count += 1;
        log.recovery.messages += 1;
        match &mut log.kept[index] {
            Some(kept) => {
                kept.log_time_ns.push(log_time_ns);
                kept.data.extend_from_slice(data);
                kept.ends.push(kept.data.len());
            }
            None => log.refs[index].push(MessageRef {
                log_time_ns,
                source,
                offset: offset + MESSAGE_HEADER as u64,
                len: data.len() as u64,
            }),
        }
        Ok(())
    }

    /// The records of decompressed chunk `index`.
    fn chunk(&mut self, log: &mut Acc, index: u32, records: &[u8]) -> Result<(), String> {
        let mut at = 0usize;
        while at < records.len() {
            let Some(prefix) = records.get(at..at + RECORD_PREFIX) else {
                return Err(format!("chunk {index}: a record header is cut off"));
            };
            let opcode = prefix[0];
            let len = u64::from_le_bytes(le8(&prefix[1..9]));
            let start = at + RECORD_PREFIX;
            let Some(end) = usize::try_from(len)
                .ok()
                .and_then(|l| start.checked_add(l))
                .filter(|&e| e <= records.len())
            else {
                return Err(format!(
                    "chunk {index}: a record of {len} bytes runs past the chunk's end"
                ));
            };
            let body = &records[start..end];
            if opcode == op::MESSAGE {
                self.message(log, body, Source::Chunk(index), start as u64)?;
            } else {
                let record = mcap::parse_record(opcode, body)
                    .map_err(|e| format!("record 0x{opcode:02x}: {e}"))?;
                self.definition(log, record);
            }
            at = end;
        }
        Ok(())
    }
}

/// Checks that a decompressed chunk's records can all be taken (every record whole, every
/// message at least its header, every other record parsing), so that a damaged chunk is
/// skipped whole rather than half read.
fn check_chunk(records: &[u8]) -> Result<(), String> {
    let mut at = 0usize;
    while at < records.len() {
        let Some(prefix) = records.get(at..at + RECORD_PREFIX) else {
            return Err("a record header is cut off".into());
        };
        let opcode = prefix[0];
        let len = u64::from_le_bytes(le8(&prefix[1..9]));
        let start = at + RECORD_PREFIX;
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| start.checked_add(l))
            .filter(|&e| e <= records.len())
        else {
            return Err(format!("a record of {len} bytes runs past the chunk's end"));
        };
        let body = &records[start..end];
        if opcode == op::MESSAGE {
            if body.len() < MESSAGE_HEADER {
                return Err(format!(
                    "a message of {} bytes is shorter than its header",
                    body.len()
                ));
            }
        } else {
            mcap::parse_record(opcode, body)
                .map_err(|e| format!("record 0x{opcode:02x} in the chunk: {e}"))?;
        }
        at = end;
    }
    Ok(())
}

fn le8(b: &[u8]) -> [u8; 8] {
    let mut out = [0u8; 8];
    out.copy_from_slice(&b[..8]);
    out
}

/// The top-level records in order, the chunks, and why the walk stopped early (None: at the
/// end magic).
type Walk = (Vec<Item>, Vec<ChunkInfo>, Option<String>);

/// Walks the top-level records: returns them in order (chunks by index), the chunks, and the
/// reason the walk stopped early (None: it reached the end magic).
fn walk(path: &Path, file: &File, file_len: u64) -> Result<Walk, ReadError> {
    let io_error = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut reader = BufReader::with_capacity(64 << 10, file);
    let mut magic = [0u8; 8];
    let got = read_up_to(&mut reader, &mut magic).map_err(io_error)?;
    if got < magic.len() {
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
            reason: format!("{got} bytes, shorter than the magic"),
        });
    }
    if &magic != MAGIC {
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
            reason: format!("starts with {magic:02x?}"),
        });
    }
    let mut items = Vec::new();
    let mut chunks = Vec::new();
    let mut pos: u64 = 8;
    loop {
        let mut prefix = [0u8; RECORD_PREFIX];
        let got = read_up_to(&mut reader, &mut prefix).map_err(io_error)?;
        if got < RECORD_PREFIX {
            return Ok((items, chunks, Some("unexpected end of file".into())));
        }
        let opcode = prefix[0];
        let len = u64::from_le_bytes(le8(&prefix[1..]));
        let body_at = pos + RECORD_PREFIX as u64;
        let remaining = file_len.saturating_sub(body_at);
        if opcode == op::CHUNK {
            // The header, then skip the compressed records.
            if len > remaining {
                return Ok((items, chunks, Some("unexpected end of file".into())));
            }
            let record_offset = pos;
            let record_length = RECORD_PREFIX as u64 + len;
            let (header, consumed) = chunk_header(&mut reader, len).map_err(io_error)?;
            match header {
                Ok(header) => {
                    chunks.push(ChunkInfo {
                        record_offset,
                        record_length,
                        data_offset: body_at + header.header_len,
                        ..header.info
                    });
                    items.push(Item::Chunk(chunks.len() - 1));
                }
                // The record's length still frames it: step over it to the next record.
                Err((times, reason)) => items.push(Item::Skipped(SkippedChunk {
                    offset: record_offset,
                    length: record_length,
                    message_start_time_ns: times[0],
                    message_end_time_ns: times[1],
                    reason,
                })),
            }
            pos = body_at + len;
            reader
                .seek_relative((len - consumed) as i64)
                .map_err(io_error)?;
            continue;
        }
        if len > RECORD_LENGTH_LIMIT {
            return Ok((
                items,
                chunks,
                Some(format!("record 0x{opcode:02x} of {len} bytes is too large")),
            ));
        }
        if len > remaining {
            return Ok((items, chunks, Some("unexpected end of file".into())));
        }
        pos = body_at + len;
        // Records that the reader does not use are skipped unread.
        let wanted = matches!(
            opcode,
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA | op::FOOTER
        );
        if !wanted {
            reader.seek_relative(len as i64).map_err(io_error)?;
            continue;
        }
        let mut body = vec![0u8; len as usize];
        reader.read_exact(&mut body).map_err(io_error)?;
        items.push(Item::Record {
            opcode,
            body,
            offset: body_at,
        });
        if opcode == op::FOOTER {
            let mut end = [0u8; 8];
            let got = read_up_to(&mut reader, &mut end).map_err(io_error)?;
            let error = if got < end.len() {
                Some("unexpected end of file".to_string())
            } else if &end != MAGIC {
                Some("bad magic after the footer".to_string())
            } else {
                None
            };
            return Ok((items, chunks, error));
        }
    }
}

/// A chunk header as [`chunk_header`] read it.
struct Header {
    /// The chunk, without its offsets in the file.
    info: ChunkInfo,
    /// Bytes from the record's body to its compressed records.
    header_len: u64,
}

/// Why a chunk header is unusable: the message time range if it was read, and the reason.
type BadHeader = ([u64; 2], String);

/// Reads the header of a chunk record whose body (`len` bytes, all in the file) starts at the
/// reader's position. Returns the header or why it is unusable, and the bytes consumed.
fn chunk_header(
    reader: &mut impl Read,
    len: u64,
) -> std::io::Result<(Result<Header, BadHeader>, u64)> {
    if len < (CHUNK_HEADER_FIXED + 8) as u64 {
        return Ok((
            Err(([0, 0], format!("chunk record of {len} bytes is too short"))),
            0,
        ));
    }
    let mut fixed = [0u8; CHUNK_HEADER_FIXED];
    reader.read_exact(&mut fixed)?;
    let times = [
        u64::from_le_bytes(le8(&fixed[0..8])),
        u64::from_le_bytes(le8(&fixed[8..16])),
    ];
    let uncompressed_size = u64::from_le_bytes(le8(&fixed[16..24]));
    let crc = u32::from_le_bytes([fixed[24], fixed[25], fixed[26], fixed[27]]);
    let compression_len = u32::from_le_bytes([fixed[28], fixed[29], fixed[30], fixed[31]]);
    let header_len = CHUNK_HEADER_FIXED as u64 + u64::from(compression_len) + 8;
    let bad = |reason: String| Err((times, reason));
    if header_len > len {
        return Ok((
            bad(format!(
                "chunk header of {header_len} bytes is longer than its record ({len})"
            )),
            CHUNK_HEADER_FIXED as u64,
        ));
    }
    let mut compression = vec![0u8; compression_len as usize];
    reader.read_exact(&mut compression)?;
    let mut size = [0u8; 8];
    reader.read_exact(&mut size)?;
    let compressed_size = u64::from_le_bytes(size);
    let header = if compressed_size > len - header_len {
        bad(format!(
            "chunk data of {compressed_size} bytes is longer than its record"
        ))
    } else if compressed_size > RECORD_LENGTH_LIMIT || uncompressed_size > RECORD_LENGTH_LIMIT {
        bad(format!("chunk too large ({uncompressed_size} bytes)"))
    } else {
        match String::from_utf8(compression) {
            Ok(compression) => Ok(Header {
                info: ChunkInfo {
                    record_offset: 0,
                    record_length: 0,
                    message_start_time_ns: times[0],
                    message_end_time_ns: times[1],
                    data_offset: 0,
                    compressed_size,
                    uncompressed_size,
                    crc,
                    compression,
                },
                header_len,
            }),
            Err(_) => bad("chunk compression name is not UTF-8".into()),
        }
    };
    Ok((header, header_len))
}

fn read_up_to(reader: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match reader.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// Decompresses chunks, reusing its buffers and contexts.
#[derive(Default)]
pub struct Decoder {
    compressed: Vec<u8>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

impl std::fmt::Debug for Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Decoder").finish_non_exhaustive()
    }
}

impl Decoder {
    /// Reads chunk `info` from `file` and decompresses it into `out`, checking its size and CRC.
    pub fn load(&mut self, file: &File, info: &ChunkInfo, out: &mut Vec<u8>) -> Result<(), String> {
        let size = usize::try_from(info.uncompressed_size)
            .map_err(|_| format!("chunk of {} bytes", info.uncompressed_size))?;
        out.clear();
        let compressed_len = info.compressed_size as usize;
        if info.compression.is_empty() {
            out.resize(compressed_len, 0);
            file.read_exact_at(out, info.data_offset)
                .map_err(|e| format!("reading a chunk: {e}"))?;
        } else {
            self.compressed.resize(compressed_len, 0);
            file.read_exact_at(&mut self.compressed, info.data_offset)
                .map_err(|e| format!("reading a chunk: {e}"))?;
            match info.compression.as_str() {
                "zstd" => {
                    let dctx = match &mut self.zstd {
                        Some(d) => d,
                        None => self.zstd.insert(
                            zstd::bulk::Decompressor::new()
                                .map_err(|e| format!("zstd decompressor: {e}"))?,
                        ),
                    };
                    out.reserve_exact(size);
                    dctx.decompress_to_buffer(&self.compressed[..], out)
                        .map_err(|e| format!("zstd: {e}"))?;
                }
                "lz4" => {
                    out.reserve_exact(size);
                    let mut d =
                        lz4::Decoder::new(&self.compressed[..]).map_err(|e| format!("lz4: {e}"))?;
                    d.read_to_end(out).map_err(|e| format!("lz4: {e}"))?;
                }
                other => return Err(format!("unsupported chunk compression {other:?}")),
            }
        }
        if out.len() != size {
            return Err(format!(
                "chunk decompressed to {} bytes, its header says {size}",
                out.len()
            ));
        }
        if info.crc != 0 {
            let calculated = crc32fast::hash(out);
            if calculated != info.crc {
                return Err(format!(
                    "bad chunk CRC: saved {:08x}, calculated {calculated:08x}",
                    info.crc
                ));
            }
        }
        Ok(())
    }
}

/// The bytes of a located message: `chunk` is its decompressed chunk when it has one.
pub fn message_bytes<'a>(
    file: &File,
    r: &MessageRef,
    chunk: Option<&'a [u8]>,
) -> Result<std::borrow::Cow<'a, [u8]>, String> {
    match (r.source, chunk) {
        (Source::Chunk(_), Some(buf)) => {
            let start = r.offset as usize;
            buf.get(start..start + r.len as usize)
                .map(std::borrow::Cow::Borrowed)
                .ok_or_else(|| "message outside its chunk".to_string())
        }
        (Source::Chunk(i), None) => Err(format!("chunk {i} is not loaded")),
        (Source::File, _) => {
            let mut v = vec![0u8; r.len as usize];
            file.read_exact_at(&mut v, r.offset)
                .map_err(|e| format!("reading a message: {e}"))?;
            Ok(std::borrow::Cow::Owned(v))
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use msgs::{LandedState, PixelFormat, Telemetry};
    use record::{ImageEncoding, RecordConfig, Recorder};

    /// Writes a log like a run's: frames (gray, or `format`) and two JSON topics, in chunks
    /// small enough that there are many.
    fn write_log(path: &Path, frames: u64, format: PixelFormat, encoding: ImageEncoding) {
        let config = RecordConfig {
            chunk_size_bytes: 16 << 10,
            queue_capacity: 1000,
            image_encoding: encoding,
            ..RecordConfig::default()
        };
        let mut metadata = BTreeMap::new();
        metadata.insert("config".to_string(), "[pad]\nside_m = 0.9\n".to_string());
        metadata.insert("seed".to_string(), "7".to_string());
        let rec = Recorder::create(path, &config, &metadata).unwrap();
        let (w, h) = (64u32, 48u32);
        let bpp = format.bytes_per_pixel();
        for k in 0..frames {
            let t_ns = k * 100_000_000;
            let pixels: Vec<u8> = (0..(w * h) as usize * bpp)
                .map(|i| ((i as u64 * 31 + k * 7) % 251) as u8)
                .collect();
            assert!(rec.image(
                "/camera/image",
                t_ns,
                "camera",
                w,
                h,
                w * bpp as u32,
                format,
                &pixels
            ));
            let telemetry = Telemetry {
                t_ns,
                link_ok: true,
                armed: k % 2 == 0,
                offboard: false,
                landed: LandedState::InAir,
                height_m: (k % 3 != 0).then_some(k as f64 * 0.5),
                roll_rad: 0.01 * k as f64,
                pitch_rad: 0.0,
                yaw_rad: -0.5,
                velocity_body_mps: Some([1.0, 2.0, k as f64]),
                position_ned_m: None,
                fcu_landing: false,
            };
            rec.json("/telemetry", t_ns, &telemetry).unwrap();
            if k % 4 == 0 {
                rec.json("/sparse", t_ns, &telemetry).unwrap();
            }
        }
        rec.attach_summary(&serde_json::json!({"frames": frames}))
            .unwrap();
        rec.finish().unwrap();
    }

    fn json(c: &Channel) -> bool {
        c.message_encoding == "json"
    }

    /// Everything `record::read` found, as `read` found it.
    fn assert_same(path: &Path) {
        let expected = record::read(path).unwrap();
        let got = read(path, 2, json).unwrap();
        assert_eq!(
            got.recovery.complete, expected.recovery.complete,
            "{path:?}"
        );
        assert_eq!(
            got.recovery.messages, expected.recovery.messages,
            "{path:?}"
        );
        assert_eq!(
            got.recovery.error.is_some(),
            expected.recovery.error.is_some()
        );
        // The same chunks skipped (the reasons are worded by different decoders).
        let places = |r: &Recovery| -> Vec<(u64, u64, u64, u64)> {
            r.skipped_chunks
                .iter()
                .map(|c| {
                    (
                        c.offset,
                        c.length,
                        c.message_start_time_ns,
                        c.message_end_time_ns,
                    )
                })
                .collect()
        };
        assert_eq!(
            places(&got.recovery),
            places(&expected.recovery),
            "{path:?}"
        );
        assert_eq!(got.metadata, expected.metadata);
        assert_eq!(got.channels.len(), expected.channels.len());
        let mut decoder = Decoder::default();
        let mut chunk = Vec::new();
        for (i, (g, e)) in got.channels.iter().zip(&expected.channels).enumerate() {
            assert_eq!(
                (&g.topic, &g.schema_name, &g.message_encoding, g.count),
                (&e.topic, &e.schema_name, &e.message_encoding, e.count)
            );
            let messages: Vec<&record::LogMessage> = expected
                .messages
                .iter()
                .filter(|m| m.channel == i)
                .collect();
            match &got.kept[i] {
                Some(kept) => {
                    assert_eq!(kept.len(), messages.len());
                    for ((bytes, t), m) in kept.messages().zip(&kept.log_time_ns).zip(&messages) {
                        assert_eq!((bytes, *t), (m.data.as_slice(), m.log_time_ns));
                    }
                }
                None => {
                    assert_eq!(got.refs[i].len(), messages.len());
                    for (r, m) in got.refs[i].iter().zip(&messages) {
                        let loaded = match r.source {
                            Source::Chunk(c) => {
                                decoder
                                    .load(&got.file, &got.chunks[c as usize], &mut chunk)
                                    .unwrap();
                                Some(chunk.as_slice())
                            }
                            Source::File => None,
                        };
                        let bytes = message_bytes(&got.file, r, loaded).unwrap();
                        assert_eq!((&*bytes, r.log_time_ns), (m.data.as_slice(), m.log_time_ns));
                    }
                }
            }
        }
    }

    #[test]
    fn a_complete_log_reads_like_record_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        write_log(&path, 40, PixelFormat::Gray8, ImageEncoding::Raw);
        let log = read(&path, 2, json).unwrap();
        assert!(log.recovery.complete && log.recovery.error.is_none());
        assert!(log.chunks.len() > 5, "{} chunks", log.chunks.len());
        let telemetry = log.channel_index("/telemetry").unwrap();
        assert_eq!(log.kept[telemetry].as_ref().unwrap().len(), 40);
        assert_eq!(
            log.refs[log.channel_index("/camera/image").unwrap()].len(),
            40
        );
        assert_same(&path);
        // One thread reads the same.
        let one = read(&path, 1, json).unwrap();
        assert_eq!(one.recovery, log.recovery);
        assert_eq!(one.kept, log.kept);
    }

    #[test]
    fn truncated_logs_recover_what_record_read_recovers() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        write_log(&path, 30, PixelFormat::Gray8, ImageEncoding::Raw);
        let bytes = std::fs::read(&path).unwrap();
        let cut_path = dir.path().join("cut.mcap");
        let mut recovered = Vec::new();
        let n = bytes.len();
        let mut cuts: Vec<usize> = (1..24).map(|i| i * n / 24).collect();
        cuts.extend([9, 100, n - 1, n - 8, n - 9, n - 30]);
        for cut in cuts {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            assert_same(&cut_path);
            let log = read(&cut_path, 2, json).unwrap();
            assert!(
                !log.recovery.complete && log.recovery.error.is_some(),
                "cut at {cut}"
            );
            recovered.push(log.recovery.messages);
        }
        // Cutting later never recovers less, and most cuts recover something.
        assert!(
            recovered[..23].windows(2).all(|w| w[0] <= w[1]),
            "{recovered:?}"
        );
        assert!(recovered[5] > 0, "{recovered:?}");
    }

    /// Messages in chunk `c` of `log`, counted in its decompressed records.
    fn messages_in_chunk(log: &FastLog, c: usize) -> u64 {
        let mut buf = Vec::new();
        Decoder::default()
            .load(&log.file, &log.chunks[c], &mut buf)
            .unwrap();
        let (mut at, mut n) = (0, 0);
        while at < buf.len() {
            let len = u64::from_le_bytes(le8(&buf[at + 1..at + 9])) as usize;
            n += u64::from(buf[at] == op::MESSAGE);
            at += RECORD_PREFIX + len;
        }
        n
    }

    #[test]
    fn a_damaged_chunk_is_skipped_and_the_rest_still_reads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        write_log(&path, 30, PixelFormat::Gray8, ImageEncoding::Raw);
        let log = read(&path, 2, json).unwrap();
        let lost = messages_in_chunk(&log, 4);
        assert!(lost > 0);
        let mut bytes = std::fs::read(&path).unwrap();
        // Flip bytes in the middle of the fifth chunk's compressed data.
        let c = &log.chunks[4];
        let at = (c.data_offset + c.compressed_size / 2) as usize;
        for b in &mut bytes[at..at + 16] {
            *b ^= 0x5a;
        }
        let bad = dir.path().join("bad.mcap");
        std::fs::write(&bad, &bytes).unwrap();
        assert_same(&bad);
        let damaged = read(&bad, 2, json).unwrap();
        // Read to the end, every other chunk's messages there, the skip reported.
        assert!(!damaged.recovery.complete);
        assert_eq!(damaged.recovery.error, None);
        assert_eq!(damaged.recovery.messages, log.recovery.messages - lost);
        assert_eq!(damaged.recovery.skipped_chunks.len(), 1);
        let skipped = &damaged.recovery.skipped_chunks[0];
        assert_eq!(
            (skipped.offset, skipped.length),
            (c.record_offset, c.record_length)
        );
        assert_eq!(
            (skipped.message_start_time_ns, skipped.message_end_time_ns),
            (c.message_start_time_ns, c.message_end_time_ns)
        );
        assert!(skipped.reason.contains("CRC") || skipped.reason.contains("zstd"));
        let t = log.channel_index("/telemetry").unwrap();
        let last = |l: &FastLog| *l.kept[t].as_ref().unwrap().log_time_ns.last().unwrap();
        assert_eq!(last(&damaged), last(&log));
        assert_eq!(damaged.metadata, log.metadata);
    }

    #[test]
    fn a_chunk_with_a_damaged_header_is_stepped_over() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        write_log(&path, 30, PixelFormat::Gray8, ImageEncoding::Raw);
        let log = read(&path, 2, json).unwrap();
        let lost = messages_in_chunk(&log, 3);
        let mut bytes = std::fs::read(&path).unwrap();
        // The compression name's length: the header no longer fits its record.
        let c = &log.chunks[3];
        bytes[c.record_offset as usize + 9 + 28 + 3] ^= 0x40;
        let bad = dir.path().join("bad.mcap");
        std::fs::write(&bad, &bytes).unwrap();
        assert_same(&bad);
        let damaged = read(&bad, 2, json).unwrap();
        assert_eq!(damaged.recovery.error, None);
        assert_eq!(damaged.recovery.messages, log.recovery.messages - lost);
        assert_eq!(damaged.recovery.skipped_chunks.len(), 1);
        assert_eq!(damaged.recovery.skipped_chunks[0].offset, c.record_offset);
    }

    #[test]
    fn not_mcap_is_an_error_and_a_missing_file_too() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"hello world, not mcap").unwrap();
        assert!(matches!(
            read(&path, 2, json),
            Err(ReadError::NotMcap { .. })
        ));
        std::fs::write(&path, b"\x89MC").unwrap();
        assert!(matches!(
            read(&path, 2, json),
            Err(ReadError::NotMcap { .. })
        ));
        assert!(matches!(
            read(&dir.path().join("none.mcap"), 2, json),
            Err(ReadError::Io { .. })
        ));
    }

    /// Frames decode to what was written, raw (gray, RGB, BGR → RGB) and PNG alike, and the
    /// in-place RawImage path agrees with the record crate's decoder.
    #[test]
    fn frames_decode_to_the_pixels_written() {
        let dir = tempfile::tempdir().unwrap();
        for (format, encoding) in [
            (PixelFormat::Gray8, ImageEncoding::Raw),
            (PixelFormat::Rgb8, ImageEncoding::Raw),
            (PixelFormat::Bgr8, ImageEncoding::Raw),
            (PixelFormat::Gray8, ImageEncoding::Png),
            (PixelFormat::Bgr8, ImageEncoding::Png),
        ] {
            let path = dir.path().join(format!("{format:?}-{encoding:?}.mcap"));
            write_log(&path, 6, format, encoding);
            let log = read(&path, 2, json).unwrap();
            let ch = log.channel_index("/camera/image").unwrap();
            let schema = &log.channels[ch].schema_name;
            let expected = record::read(&path).unwrap();
            let decoded: Vec<record::DecodedImage> = expected
                .images("/camera/image")
                .map(|r| r.unwrap())
                .collect();
            let mut decoder = Decoder::default();
            let mut chunk = Vec::new();
            for (k, (r, want)) in log.refs[ch].iter().zip(&decoded).enumerate() {
                let Source::Chunk(c) = r.source else { panic!() };
                decoder
                    .load(&log.file, &log.chunks[c as usize], &mut chunk)
                    .unwrap();
                let bytes = message_bytes(&log.file, r, Some(&chunk)).unwrap();
                let (shape, pixels) =
                    crate::images::decode(schema, "/camera/image", r.log_time_ns, &bytes).unwrap();
                assert_eq!((shape.width_px, shape.height_px), (64, 48));
                let mut rgb = want.data.clone();
                if want.format == PixelFormat::Bgr8 {
                    for px in rgb.chunks_exact_mut(3) {
                        px.swap(0, 2);
                    }
                }
                assert_eq!(pixels, rgb, "{format:?} {encoding:?} frame {k}");
                // What was written, RGB for colour.
                let bpp = format.bytes_per_pixel();
                let mut written: Vec<u8> = (0..64 * 48 * bpp)
                    .map(|i| ((i as u64 * 31 + k as u64 * 7) % 251) as u8)
                    .collect();
                if format == PixelFormat::Bgr8 {
                    for px in written.chunks_exact_mut(3) {
                        px.swap(0, 2);
                    }
                }
                assert_eq!(pixels, written);
                let mut out = vec![0u8; shape.bytes()];
                crate::images::decode_into(schema, "/camera/image", 0, &bytes, shape, &mut out)
                    .unwrap();
                assert_eq!(out, pixels);
                let other = crate::images::Shape {
                    width_px: 32,
                    ..shape
                };
                let mut small = vec![0u8; other.bytes()];
                assert!(
                    crate::images::decode_into(
                        schema,
                        "/camera/image",
                        0,
                        &bytes,
                        other,
                        &mut small
                    )
                    .is_err()
                );
            }
        }
    }

    #[test]
    fn garbage_image_messages_are_errors_not_panics() {
        for bytes in [
            &b""[..],
            &b"\xff\xff\xff"[..],
            &b"\x32\xff\x01"[..],
            &[0x15, 1, 2][..],
        ] {
            assert!(crate::images::decode("foxglove.RawImage", "/x", 0, bytes).is_err());
            assert!(crate::images::decode("foxglove.CompressedImage", "/x", 0, bytes).is_err());
        }
    }
}
