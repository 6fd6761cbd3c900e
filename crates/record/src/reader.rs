//! Reading logs front to back, complete or cut short: the public face of [`crate::walk`].
//!
//! Each chunk is taken only once it is whole and its CRC checks out. A chunk that is damaged
//! (bad CRC, does not decompress, records that do not parse) is skipped and reading goes on
//! with the next record, as MCAP's own readers do; [`Recovery::skipped_chunks`] says where each
//! one was. Reading stops only where the records themselves can no longer be followed (a cut
//! file, a damaged record length). A killed run's file therefore yields every chunk that
//! reached the disk, and [`Recovery`] says where reading stopped and why. The summary section
//! is read only to recover the channel records a skipped chunk carried.
//!
//! - [`read`]: every message in memory, in file order.
//! - [`scan`]: every message to a callback, nothing kept.
//! - [`read_selected`]: the messages of the channels asked for in memory, the others only
//!   located (fetched later with [`SelectedLog::load_chunk`] and [`SelectedLog::message_data`]);
//!   a chunk that holds only channels not asked for (camera frames, for a reader of the
//!   numbers) is not even decompressed.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use foxglove::Decode;
use foxglove::messages::{CompressedImage, RawImage};
use mcap::records::op;
use serde::de::DeserializeOwned;

use crate::RecordError;
use crate::found::{ChannelInfo, MessageRef, Recovery};
use crate::image_codec::{self, DecodedImage};
use crate::walk::{
    self, ChunkDecoder, ChunkInfo, Event, MESSAGE_HEADER, RECORD_LENGTH_LIMIT, RECORD_PREFIX,
};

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
    /// In file order (per channel, the order they were logged in; the recorder writes camera
    /// frames in chunks of their own, so across channels file order is not time order).
    pub messages: Vec<LogMessage>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub recovery: Recovery,
}

/// Threads that decompress chunks: one per core.
fn all_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Reads a whole log into memory. Complete and truncated files alike: see [`Log::recovery`].
/// Errors only when the file cannot be opened or read, or is not MCAP at all.
pub fn read(path: &Path) -> Result<Log, RecordError> {
    let mut messages = Vec::new();
    let found = walk::read_file(path, all_cores(), None, &mut |_, event| {
        if let Event::Message {
            channel,
            header,
            data,
            ..
        } = event
        {
            messages.push(LogMessage {
                channel,
                log_time_ns: header.log_time_ns,
                publish_time_ns: header.publish_time_ns,
                sequence: header.sequence,
                data: data.to_vec(),
            });
        }
    })?
    .ok_or_else(|| internal(path))?;
    Ok(Log {
        channels: found.channels,
        messages,
        metadata: found.metadata,
        recovery: found.recovery,
    })
}

/// Every chunk is opened without an `unwanted` filter, so the walk never asks to read again.
fn internal(path: &Path) -> RecordError {
    RecordError::Damaged {
        path: path.to_path_buf(),
        reason: "internal: the reader asked to read again with every chunk".into(),
    }
}

/// Streams a log: `on_message(channel, log_time_ns, data)` for each message in file order,
/// without keeping them (`channel.count` counts the messages so far). Same recovery rules as
/// [`read`].
pub fn scan(
    path: &Path,
    mut on_message: impl FnMut(&ChannelInfo, u64, &[u8]),
) -> Result<Scan, RecordError> {
    let found = walk::read_file(path, all_cores(), None, &mut |channels, event| {
        if let Event::Message {
            channel,
            header,
            data,
            ..
        } = event
        {
            on_message(&channels[channel], header.log_time_ns, data);
        }
    })?
    .ok_or_else(|| internal(path))?;
    Ok(Scan {
        channels: found.channels,
        metadata: found.metadata,
        recovery: found.recovery,
    })
}

/// The messages of one loaded channel, back to back.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Messages {
    pub log_time_ns: Vec<u64>,
    /// All messages' bytes, concatenated.
    data: Vec<u8>,
    /// End of each message in `data`.
    ends: Vec<usize>,
}

impl Messages {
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

    fn push(&mut self, log_time_ns: u64, data: &[u8]) {
        self.log_time_ns.push(log_time_ns);
        self.data.extend_from_slice(data);
        self.ends.push(self.data.len());
    }
}

/// A log as [`read_selected`] found it: the messages of the channels it was asked to load, and
/// where the others' are.
#[derive(Debug)]
pub struct SelectedLog {
    pub path: PathBuf,
    /// In the order they appear in the file.
    pub channels: Vec<ChannelInfo>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub recovery: Recovery,
    /// Per channel (as [`SelectedLog::channels`]): its messages, for the channels loaded.
    pub loaded: Vec<Option<Messages>>,
    /// Per channel: where its messages are, for the channels not loaded.
    pub located: Vec<Vec<MessageRef>>,
    /// Kept open so that messages can be fetched later even if the file is moved.
    file: File,
    chunks: Vec<ChunkInfo>,
}

/// Reads the log at `path`, keeping in memory the messages of the channels `load` picks and
/// only locating the others'. A chunk whose message index names only channels not loaded is
/// not decompressed: with the recorder's layout (camera frames in chunks of their own) the
/// numbers of a run read without touching its frames. Decompresses on `workers` threads (0:
/// one per core). Same recovery rules as [`read`] for the chunks it opens; see
/// [`Recovery::unopened_chunks`] for the others.
pub fn read_selected(
    path: &Path,
    workers: usize,
    load: impl Fn(&ChannelInfo) -> bool,
) -> Result<SelectedLog, RecordError> {
    let workers = if workers == 0 { all_cores() } else { workers };
    let unwanted = |c: &ChannelInfo| !load(c);
    let mut unwanted: Option<&dyn Fn(&ChannelInfo) -> bool> = Some(&unwanted);
    loop {
        let mut loaded: Vec<Option<Messages>> = Vec::new();
        let mut located: Vec<Vec<MessageRef>> = Vec::new();
        let found = walk::read_file(path, workers, unwanted, &mut |channels, event| {
            // Channels only ever come in at the end.
            while loaded.len() < channels.len() {
                let c = &channels[loaded.len()];
                loaded.push(load(c).then(Messages::default));
                located.push(Vec::new());
            }
            match event {
                Event::Message {
                    channel,
                    header,
                    data,
                    at,
                } => match &mut loaded[channel] {
                    Some(m) => m.push(header.log_time_ns, data),
                    None => located[channel].push(at),
                },
                Event::Located { channel, at } => located[channel].push(at),
            }
        })?;
        let Some(found) = found else {
            // A channel record may be in a chunk that was left closed: open them all.
            unwanted = None;
            continue;
        };
        while loaded.len() < found.channels.len() {
            loaded.push(load(&found.channels[loaded.len()]).then(Messages::default));
            located.push(Vec::new());
        }
        return Ok(SelectedLog {
            path: path.to_path_buf(),
            channels: found.channels,
            metadata: found.metadata,
            recovery: found.recovery,
            loaded,
            located,
            file: found.file,
            chunks: found.chunks,
        });
    }
}

impl SelectedLog {
    /// Index of the channel on `topic`.
    pub fn channel_index(&self, topic: &str) -> Option<usize> {
        self.channels.iter().position(|c| c.topic == topic)
    }

    /// Chunks in the file (valid [`MessageRef::chunk`] values are below it).
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    /// Decompresses chunk `chunk` into `out`, checking its size and CRC: a damaged chunk (one
    /// [`read_selected`] did not open, see [`Recovery::unopened_chunks`]) is an error naming
    /// its place in the file.
    pub fn load_chunk(
        &self,
        chunk: u32,
        decoder: &mut ChunkDecoder,
        out: &mut Vec<u8>,
    ) -> Result<(), RecordError> {
        let info = self.chunks.get(chunk as usize).ok_or_else(|| {
            self.damaged(format!(
                "no chunk {chunk}: the file has {}",
                self.chunks.len()
            ))
        })?;
        decoder
            .load(&self.file, info, out)
            .map_err(|reason| self.damaged(format!("{} is damaged: {reason}", info.describe())))
    }

    /// The bytes of the message at `r`; `chunk`: its chunk's records, from
    /// [`SelectedLog::load_chunk`] (unused for a message outside chunks).
    pub fn message_data<'a>(
        &self,
        r: &MessageRef,
        chunk: Option<&'a [u8]>,
    ) -> Result<Cow<'a, [u8]>, RecordError> {
        let wrong = |what: &str| {
            let place = match r.chunk.and_then(|c| self.chunks.get(c as usize)) {
                Some(info) => format!("offset {} of {}", r.offset, info.describe()),
                None => format!("byte {} of the file", r.offset),
            };
            self.damaged(format!(
                "the message of channel {} at {} ns is not at {place}: {what}",
                r.channel_id, r.log_time_ns
            ))
        };
        let check = |opcode: u8, body: &[u8]| -> Result<(), RecordError> {
            if opcode != op::MESSAGE || body.len() < MESSAGE_HEADER {
                return Err(wrong(&format!(
                    "a record 0x{opcode:02x} of {} bytes",
                    body.len()
                )));
            }
            let channel_id = u16::from_le_bytes([body[0], body[1]]);
            let mut t = [0u8; 8];
            t.copy_from_slice(&body[6..14]);
            let log_time_ns = u64::from_le_bytes(t);
            if (channel_id, log_time_ns) != (r.channel_id, r.log_time_ns) {
                return Err(wrong(&format!(
                    "a message of channel {channel_id} at {log_time_ns} ns (the chunk's message \
                     index does not match it)"
                )));
            }
            Ok(())
        };
        match (r.chunk, chunk) {
            (Some(_), Some(records)) => {
                let at = usize::try_from(r.offset).map_err(|_| wrong("past the end"))?;
                let (opcode, body) = walk::record_at(records, at).map_err(|e| wrong(&e))?;
                check(opcode, body)?;
                Ok(Cow::Borrowed(&body[MESSAGE_HEADER..]))
            }
            (Some(c), None) => Err(self.damaged(format!("internal: chunk {c} is not loaded"))),
            (None, _) => {
                let io = |source| RecordError::Io {
                    path: self.path.clone(),
                    source,
                };
                let mut prefix = [0u8; RECORD_PREFIX];
                self.file.read_exact_at(&mut prefix, r.offset).map_err(io)?;
                let mut len = [0u8; 8];
                len.copy_from_slice(&prefix[1..]);
                let len = u64::from_le_bytes(len);
                if len > RECORD_LENGTH_LIMIT {
                    return Err(wrong(&format!("a record of {len} bytes")));
                }
                let mut body = vec![0u8; len as usize];
                self.file
                    .read_exact_at(&mut body, r.offset + RECORD_PREFIX as u64)
                    .map_err(io)?;
                check(prefix[0], &body)?;
                body.drain(..MESSAGE_HEADER);
                Ok(Cow::Owned(body))
            }
        }
    }

    /// The bytes of the message at `r`, loading its chunk (for one message; to fetch many, load
    /// each chunk once with [`SelectedLog::load_chunk`]).
    pub fn fetch(&self, r: &MessageRef) -> Result<Vec<u8>, RecordError> {
        let mut records = Vec::new();
        if let Some(c) = r.chunk {
            self.load_chunk(c, &mut ChunkDecoder::default(), &mut records)?;
        }
        let chunk = r.chunk.map(|_| records.as_slice());
        Ok(self.message_data(r, chunk)?.into_owned())
    }

    fn damaged(&self, reason: String) -> RecordError {
        RecordError::Damaged {
            path: self.path.clone(),
            reason,
        }
    }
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
