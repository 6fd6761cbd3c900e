//! Reading logs front to back, complete or cut short.
//!
//! The reader walks the records from the start with mcap's linear reader and takes each chunk
//! only once it is whole and its CRC checks out. A chunk that is damaged (bad CRC, does not
//! decompress, records that do not parse) is skipped and reading goes on with the next record,
//! as MCAP's own readers do; [`Recovery::skipped_chunks`] says where each one was. Reading stops
//! only where the records themselves can no longer be followed (a cut file, a damaged record
//! length). A killed run's file therefore yields every chunk that reached the disk, and
//! [`Recovery`] says where reading stopped and why. The summary section is read only to recover
//! the channel records a skipped chunk carried.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use foxglove::Decode;
use foxglove::messages::{CompressedImage, RawImage};
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::de::DeserializeOwned;

use crate::RecordError;
use crate::image_codec::{self, DecodedImage};

/// Largest record the reader accepts (compressed or not), bytes: far above any chunk the
/// recorder writes, low enough that a corrupt length cannot exhaust memory.
const RECORD_LENGTH_LIMIT: usize = 1 << 30;

/// A channel found in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The channel id in the file.
    pub id: u16,
    pub topic: String,
    /// e.g. `foxglove.RawImage`, `touchdown.PadObservation`; empty without a schema.
    pub schema_name: String,
    /// `protobuf` or `jsonschema`; empty without a schema.
    pub schema_encoding: String,
    /// The schema itself (a protobuf FileDescriptorSet, or JSON Schema text).
    pub schema: Vec<u8>,
    /// `protobuf` or `json`.
    pub message_encoding: String,
    /// Messages recovered on this channel.
    pub count: u64,
}

/// One message, as stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogMessage {
    /// Index into [`Log::channels`].
    pub channel: usize,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

/// How much of the file could be read.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Recovery {
    /// The file was read to its footer and magic and no chunk was skipped: nothing was lost.
    pub complete: bool,
    /// Messages recovered.
    pub messages: u64,
    /// Why reading stopped early (None when it reached the end of the file).
    pub error: Option<String>,
    /// Damaged chunks that were stepped over, in file order (their messages are lost; the
    /// rest of the file was still read).
    pub skipped_chunks: Vec<SkippedChunk>,
}

impl Recovery {
    /// Reading reached the footer (chunks may still have been skipped on the way).
    pub fn reached_end(&self) -> bool {
        self.error.is_none()
    }
}

/// A chunk the reader could not use and stepped over.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SkippedChunk {
    /// Where the chunk record starts in the file (its opcode byte), bytes.
    pub offset: u64,
    /// Length of the whole record (opcode, length and body), bytes.
    pub length: u64,
    /// Log time of its first message, from the chunk's header, ns (0: the header was unreadable).
    pub message_start_time_ns: u64,
    /// Log time of its last message, from the chunk's header, ns.
    pub message_end_time_ns: u64,
    /// Why it was skipped.
    pub reason: String,
}

impl std::fmt::Display for SkippedChunk {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bytes {}..{}, messages {:.3}–{:.3} s: {}",
            self.offset,
            self.offset + self.length,
            self.message_start_time_ns as f64 * 1e-9,
            self.message_end_time_ns as f64 * 1e-9,
            self.reason
        )
    }
}

/// What [`scan`] found besides the messages.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scan {
    /// Channels in the order they appear in the file.
    pub channels: Vec<ChannelInfo>,
    /// Metadata records by name (a later record of the same name replaces an earlier one).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub recovery: Recovery,
}

/// A whole log in memory.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Log {
    pub channels: Vec<ChannelInfo>,
    /// In file order (log time order for files the recorder wrote).
    pub messages: Vec<LogMessage>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub recovery: Recovery,
}

/// Reads a whole log into memory. Complete and truncated files alike: see [`Log::recovery`].
/// Errors only when the file cannot be opened or read, or is not MCAP at all.
pub fn read(path: &Path) -> Result<Log, RecordError> {
    let mut messages = Vec::new();
    let scan = scan_records(path, |_, channel, header, data| {
        messages.push(LogMessage {
            channel,
            log_time_ns: header.log_time,
            publish_time_ns: header.publish_time,
            sequence: header.sequence,
            data: data.to_vec(),
        });
    })?;
    Ok(Log {
        channels: scan.channels,
        messages,
        metadata: scan.metadata,
        recovery: scan.recovery,
    })
}

/// Streams a log: `on_message(channel, log_time_ns, data)` for each message in file order,
/// without keeping them (`channel.count` counts the messages so far). Same recovery rules as
/// [`read`].
pub fn scan(
    path: &Path,
    mut on_message: impl FnMut(&ChannelInfo, u64, &[u8]),
) -> Result<Scan, RecordError> {
    scan_records(path, |info, _, header, data| {
        on_message(info, header.log_time, data)
    })
}

/// Walks the records; `on_message(channel, channel index, header, data)` for each message.
fn scan_records(
    path: &Path,
    mut on_message: impl FnMut(&ChannelInfo, usize, &mcap::records::MessageHeader, &[u8]),
) -> Result<Scan, RecordError> {
    let io_error = |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = BufReader::with_capacity(1 << 20, File::open(path).map_err(io_error)?);
    check_magic(path, &mut file)?;

    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            // The magic was consumed by check_magic.
            .with_skip_start_magic(true)
            // Chunks come whole and are opened here, so that a damaged one can be skipped:
            // mcap's reader cannot go on after a chunk error.
            .with_emit_chunks(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let mut state = State {
        path,
        scan: Scan::default(),
        schemas: HashMap::new(),
        channel_index: HashMap::new(),
        summary: None,
    };
    let mut saw_footer = false;
    // File offset of the next record: the magic, then each record's opcode, length and body.
    let mut offset = mcap::MAGIC.len() as u64;
    let mut chunk_records = Vec::new();
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = file.read(reader.insert(need)).map_err(io_error)?;
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(e) => {
                state.scan.recovery.error = Some(e.to_string());
                break;
            }
        };
        let record_offset = offset;
        let record_length = RECORD_PREFIX + data.len() as u64;
        offset += record_length;
        if opcode == op::CHUNK {
            match open_chunk(data, &mut chunk_records) {
                Ok(()) => {
                    for record in chunk_records.drain(..) {
                        if let Err(e) = state.record(record, &mut on_message) {
                            state.scan.recovery.error = Some(e);
                            break;
                        }
                    }
                }
                Err(reason) => {
                    chunk_records.clear();
                    // The header's first fields, read raw: they may survive damage further on.
                    let time = |at: usize| {
                        data.get(at..at + 8)
                            .and_then(|b| b.try_into().ok())
                            .map_or(0, u64::from_le_bytes)
                    };
                    state.scan.recovery.skipped_chunks.push(SkippedChunk {
                        offset: record_offset,
                        length: record_length,
                        message_start_time_ns: time(0),
                        message_end_time_ns: time(8),
                        reason,
                    });
                }
            }
            if state.scan.recovery.error.is_some() {
                break;
            }
            continue;
        }
        // Indexes, statistics and attachments are not needed: a damaged one must not stop
        // the walk.
        if !matches!(
            opcode,
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA | op::FOOTER
        ) {
            continue;
        }
        let record = match mcap::parse_record(opcode, data) {
            Ok(record) => record,
            Err(e) => {
                state.scan.recovery.error = Some(format!("record 0x{opcode:02x}: {e}"));
                break;
            }
        };
        if matches!(record, Record::Footer(_)) {
            saw_footer = true;
        }
        if let Err(e) = state.record(record, &mut on_message) {
            state.scan.recovery.error = Some(e);
            break;
        }
    }
    let mut scan = state.scan;
    // The reader ends without error only after the end magic, which follows the footer.
    if !saw_footer && scan.recovery.error.is_none() {
        scan.recovery.error = Some("the file ends before its footer".into());
    }
    scan.recovery.complete =
        scan.recovery.error.is_none() && scan.recovery.skipped_chunks.is_empty();
    Ok(scan)
}

/// Opcode and length before every record, bytes.
const RECORD_PREFIX: u64 = 9;

/// Decompresses one chunk record's body and parses its records into `out`, all or nothing:
/// the CRC is checked before any record is taken. On failure: why.
fn open_chunk(body: &[u8], out: &mut Vec<Record<'static>>) -> Result<(), String> {
    // A reader of its own for this one chunk: an error here stays here.
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            // A chunk is used only whole and intact: a damaged chunk yields nothing rather
            // than the records before the damage.
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let prefix = {
        let mut p = [0u8; RECORD_PREFIX as usize];
        p[0] = op::CHUNK;
        p[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
        p
    };
    let mut input = (&prefix[..]).chain(body);
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                // Reading from memory cannot fail.
                let read = input.read(reader.insert(need)).unwrap_or(0);
                reader.notify_read(read);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => out.push(record.into_owned()),
                    Err(e) => return Err(format!("record 0x{opcode:02x} in the chunk: {e}")),
                }
            }
            Err(e) => return Err(e.to_string()),
        }
    }
    Ok(())
}

/// What the walk knows so far.
struct State<'p> {
    path: &'p Path,
    scan: Scan,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channel_index: HashMap<u16, usize>,
    /// The summary section's channels, read once a message's channel record was lost with a
    /// skipped chunk (None: not read yet).
    summary: Option<HashMap<u16, ChannelInfo>>,
}

impl State<'_> {
    /// One record from the file or from inside a chunk; an error stops the walk.
    fn record(
        &mut self,
        record: Record<'_>,
        on_message: &mut impl FnMut(&ChannelInfo, usize, &mcap::records::MessageHeader, &[u8]),
    ) -> Result<(), String> {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .entry(header.id)
                    .or_insert_with(|| (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(channel) => {
                // The summary section repeats channels: keep the first.
                if self.channel_index.contains_key(&channel.id) {
                    return Ok(());
                }
                let (schema_name, schema_encoding, schema) = self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default();
                self.add_channel(ChannelInfo {
                    id: channel.id,
                    topic: channel.topic,
                    schema_name,
                    schema_encoding,
                    schema,
                    message_encoding: channel.message_encoding,
                    count: 0,
                });
            }
            Record::Message { header, data } => {
                let index = match self.channel_index.get(&header.channel_id) {
                    Some(&index) => index,
                    None => self.lost_channel(header.channel_id).ok_or_else(|| {
                        format!(
                            "message at {} ns on channel {} before that channel's record",
                            header.log_time, header.channel_id
                        )
                    })?,
                };
                self.scan.channels[index].count += 1;
                self.scan.recovery.messages += 1;
                on_message(&self.scan.channels[index], index, &header, &data);
            }
            Record::Metadata(metadata) => {
                self.scan.metadata.insert(metadata.name, metadata.metadata);
            }
            _ => {}
        }
        Ok(())
    }

    fn add_channel(&mut self, info: ChannelInfo) -> usize {
        let index = self.scan.channels.len();
        self.channel_index.insert(info.id, index);
        self.scan.channels.push(info);
        index
    }

    /// A channel whose record was in a skipped chunk, from the summary section (None: no
    /// chunk was skipped, or the summary does not have it either).
    fn lost_channel(&mut self, id: u16) -> Option<usize> {
        if self.scan.recovery.skipped_chunks.is_empty() {
            return None;
        }
        let path = self.path;
        let summary = self
            .summary
            .get_or_insert_with(|| summary_channels(path).unwrap_or_default());
        let info = summary.remove(&id)?;
        Some(self.add_channel(info))
    }
}

/// The channels (with their schemas) of the file's summary section, by id. None when the file
/// has no readable footer or summary (a cut file, a damaged end).
pub fn summary_channels(path: &Path) -> Option<HashMap<u16, ChannelInfo>> {
    use std::io::{Seek, SeekFrom};
    // Footer record (opcode, length, summary start, summary offset start, CRC), then magic.
    const FOOTER_LEN: u64 = RECORD_PREFIX + 8 + 8 + 4;
    let mut file = File::open(path).ok()?;
    let len = file.metadata().ok()?.len();
    let tail_at = len.checked_sub(FOOTER_LEN + mcap::MAGIC.len() as u64)?;
    file.seek(SeekFrom::Start(tail_at)).ok()?;
    let mut tail = [0u8; (FOOTER_LEN as usize) + 8];
    file.read_exact(&mut tail).ok()?;
    if tail[0] != op::FOOTER || tail[FOOTER_LEN as usize..] != mcap::MAGIC[..] {
        return None;
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().ok()?);
    if summary_start == 0 || summary_start >= tail_at {
        return None;
    }
    let size = usize::try_from(tail_at - summary_start)
        .ok()
        .filter(|&n| n <= RECORD_LENGTH_LIMIT)?;
    file.seek(SeekFrom::Start(summary_start)).ok()?;
    let mut summary = vec![0u8; size];
    file.read_exact(&mut summary).ok()?;
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channels = HashMap::new();
    let mut at = 0usize;
    while at + RECORD_PREFIX as usize <= summary.len() {
        let opcode = summary[at];
        let body_len =
            usize::try_from(u64::from_le_bytes(summary[at + 1..at + 9].try_into().ok()?)).ok()?;
        let start = at + RECORD_PREFIX as usize;
        let end = start
            .checked_add(body_len)
            .filter(|&e| e <= summary.len())?;
        match mcap::parse_record(opcode, &summary[start..end]) {
            Ok(Record::Schema { header, data }) => {
                schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Ok(Record::Channel(c)) => {
                let (schema_name, schema_encoding, schema) =
                    schemas.get(&c.schema_id).cloned().unwrap_or_default();
                channels.insert(
                    c.id,
                    ChannelInfo {
                        id: c.id,
                        topic: c.topic,
                        schema_name,
                        schema_encoding,
                        schema,
                        message_encoding: c.message_encoding,
                        count: 0,
                    },
                );
            }
            _ => {}
        }
        at = end;
    }
    Some(channels)
}

fn check_magic(path: &Path, file: &mut impl Read) -> Result<(), RecordError> {
    let mut magic = [0u8; 8];
    let mut got = 0;
    while got < magic.len() {
        match file.read(&mut magic[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(source) => {
                return Err(RecordError::Io {
                    path: path.to_path_buf(),
                    source,
                });
            }
        }
    }
    if got < magic.len() {
        return Err(RecordError::NotMcap {
            path: path.to_path_buf(),
            reason: format!("{got} bytes, shorter than the magic"),
        });
    }
    if magic != mcap::MAGIC {
        return Err(RecordError::NotMcap {
            path: path.to_path_buf(),
            reason: format!("starts with {magic:02x?}"),
        });
    }
    Ok(())
}

impl Log {
    /// The channel on `topic`, if the file has one.
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels.iter().find(|c| c.topic == topic)
    }

    /// Messages on `topic`, in file order.
    pub fn messages_on<'a>(&'a self, topic: &str) -> impl Iterator<Item = &'a LogMessage> + 'a {
        let index = self.channels.iter().position(|c| c.topic == topic);
        self.messages
            .iter()
            .filter(move |m| Some(m.channel) == index)
    }

    /// The JSON messages on `topic` as `T`, with their log times. A topic the file does not
    /// have gives an empty list (a run may have had no phase change); use
    /// [`Log::channel`] to tell.
    pub fn json<T: DeserializeOwned>(&self, topic: &str) -> Result<Vec<(u64, T)>, RecordError> {
        let Some(channel) = self.channel(topic) else {
            return Ok(Vec::new());
        };
        if channel.message_encoding != "json" {
            return Err(RecordError::Decode {
                topic: topic.to_string(),
                log_time_ns: 0,
                reason: format!("channel is {} encoded, not json", channel.message_encoding),
            });
        }
        self.messages_on(topic)
            .map(|m| {
                serde_json::from_slice(&m.data)
                    .map(|value| (m.log_time_ns, value))
                    .map_err(|e| RecordError::Decode {
                        topic: topic.to_string(),
                        log_time_ns: m.log_time_ns,
                        reason: e.to_string(),
                    })
            })
            .collect()
    }

    /// The camera frames on `topic`, decoded (RawImage as stored, CompressedImage PNG/JPEG
    /// decompressed), one `Result` per message.
    pub fn images<'a>(
        &'a self,
        topic: &str,
    ) -> impl Iterator<Item = Result<DecodedImage, RecordError>> + 'a {
        let index = self.channels.iter().position(|c| c.topic == topic);
        let schema = index
            .map(|i| self.channels[i].schema_name.clone())
            .unwrap_or_default();
        let topic = topic.to_string();
        self.messages
            .iter()
            .filter(move |m| Some(m.channel) == index)
            .map(move |m| decode_image(&topic, &schema, m.log_time_ns, &m.data))
    }
}

/// Decodes one image message of schema `schema_name`.
pub(crate) fn decode_image(
    topic: &str,
    schema_name: &str,
    log_time_ns: u64,
    data: &[u8],
) -> Result<DecodedImage, RecordError> {
    let error = |reason: String| RecordError::Decode {
        topic: topic.to_string(),
        log_time_ns,
        reason,
    };
    match schema_name {
        "foxglove.RawImage" => {
            let image = RawImage::decode(data).map_err(|e| error(format!("RawImage: {e}")))?;
            let format = image_codec::format_of_raw_encoding(&image.encoding)
                .ok_or_else(|| error(format!("unsupported raw encoding {:?}", image.encoding)))?;
            let data =
                image_codec::tight_copy(image.width, image.height, image.step, format, &image.data)
                    .map_err(error)?;
            Ok(DecodedImage {
                log_time_ns,
                frame_id: image.frame_id,
                width_px: image.width,
                height_px: image.height,
                format,
                encoding: image.encoding,
                data,
            })
        }
        "foxglove.CompressedImage" => {
            let image = CompressedImage::decode(data)
                .map_err(|e| error(format!("CompressedImage: {e}")))?;
            let (width_px, height_px, format, pixels) = match image.format.as_str() {
                "png" => image_codec::decode_png(&image.data),
                "jpeg" | "jpg" => image_codec::decode_jpeg(&image.data),
                other => Err(format!("unsupported compressed format {other:?}")),
            }
            .map_err(error)?;
            Ok(DecodedImage {
                log_time_ns,
                frame_id: image.frame_id,
                width_px,
                height_px,
                format,
                encoding: image.format,
                data: pixels,
            })
        }
        other => Err(error(format!("not an image channel (schema {other:?})"))),
    }
}
