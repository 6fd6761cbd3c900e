//! Reading logs front to back, complete or cut short.
//!
//! The reader never looks at the summary section: it walks the records from the start with
//! mcap's linear reader, takes each chunk only once it is whole and its CRC checks out, and
//! stops at the first record it cannot read. A killed run's file therefore yields every chunk
//! that reached the disk, and [`Recovery`] says where reading stopped and why.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use foxglove::Decode;
use foxglove::messages::{CompressedImage, RawImage};
use mcap::records::Record;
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
    /// The file ended with its footer and magic: nothing was lost.
    pub complete: bool,
    /// Messages recovered.
    pub messages: u64,
    /// Why reading stopped early (None when complete).
    pub error: Option<String>,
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
            .with_emit_chunks(false)
            // A chunk is used only whole and intact: a truncated last chunk yields nothing
            // rather than half its messages.
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let mut scan = Scan::default();
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channel_index: HashMap<u16, usize> = HashMap::new();
    let mut saw_footer = false;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = file.read(reader.insert(need)).map_err(io_error)?;
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(e) => {
                scan.recovery.error = Some(e.to_string());
                break;
            }
        };
        let record = match mcap::parse_record(opcode, data) {
            Ok(record) => record,
            Err(e) => {
                scan.recovery.error = Some(format!("record 0x{opcode:02x}: {e}"));
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                schemas
                    .entry(header.id)
                    .or_insert_with(|| (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(channel) => {
                // The summary section repeats channels: keep the first.
                if channel_index.contains_key(&channel.id) {
                    continue;
                }
                let (schema_name, schema_encoding, schema) =
                    schemas.get(&channel.schema_id).cloned().unwrap_or_default();
                let info = ChannelInfo {
                    id: channel.id,
                    topic: channel.topic,
                    schema_name,
                    schema_encoding,
                    schema,
                    message_encoding: channel.message_encoding,
                    count: 0,
                };
                channel_index.insert(channel.id, scan.channels.len());
                scan.channels.push(info);
            }
            Record::Message { header, data } => {
                let Some(&index) = channel_index.get(&header.channel_id) else {
                    scan.recovery.error = Some(format!(
                        "message at {} ns on channel {} before that channel's record",
                        header.log_time, header.channel_id
                    ));
                    break;
                };
                scan.channels[index].count += 1;
                scan.recovery.messages += 1;
                on_message(&scan.channels[index], index, &header, &data);
            }
            Record::Metadata(metadata) => {
                scan.metadata.insert(metadata.name, metadata.metadata);
            }
            Record::Footer(_) => saw_footer = true,
            _ => {}
        }
    }
    // The reader ends without error only after the end magic, which follows the footer.
    scan.recovery.complete = saw_footer && scan.recovery.error.is_none();
    if !scan.recovery.complete && scan.recovery.error.is_none() {
        scan.recovery.error = Some("the file ends before its footer".into());
    }
    Ok(scan)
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
