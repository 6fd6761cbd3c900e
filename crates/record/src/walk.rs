//! The one MCAP reader behind [`crate::read`], [`crate::scan`] and [`crate::read_selected`].
//!
//! The top-level records are walked first, front to back from the magic, chunk bodies stepped
//! over with a seek; the message index records after each chunk say which channels it holds.
//! Then the chunks are decompressed by worker threads while the calling thread takes their
//! records in file order. A chunk is used only whole and with a good CRC; a damaged one is
//! skipped (and listed in [`Recovery::skipped_chunks`]) and reading goes on after it; reading
//! stops only where the records can no longer be followed (a cut file, a damaged record length).
//!
//! A chunk whose message index names only channels the caller does not want loaded (camera
//! frames, for a reader of the numbers) is not decompressed at all: its messages are located
//! from the index and checked when they are fetched.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::os::unix::fs::FileExt;
use std::path::Path;
use std::sync::{Mutex, mpsc};

use mcap::records::{Record, op};

use crate::RecordError;
use crate::found::{ChannelInfo, MessageRef, Recovery, SkippedChunk};

/// Largest record the reader accepts (compressed or not), bytes: far above any chunk the
/// recorder writes, low enough that a corrupt length cannot exhaust memory.
pub(crate) const RECORD_LENGTH_LIMIT: u64 = 1 << 30;
/// Opcode and length before every record, bytes.
pub(crate) const RECORD_PREFIX: usize = 9;
/// The fixed part of a chunk record before its compression name and data, bytes.
const CHUNK_HEADER_FIXED: usize = 8 + 8 + 8 + 4 + 4;
/// Channel id, sequence, log time, publish time before a message's data, bytes.
pub(crate) const MESSAGE_HEADER: usize = 2 + 4 + 8 + 8;
/// The smallest message record (prefix and header), bytes.
const MESSAGE_RECORD_MIN: u64 = (RECORD_PREFIX + MESSAGE_HEADER) as u64;
/// Read-ahead of the top-level walk, bytes: a chunk's header and the index records after it,
/// not its body (which is stepped over).
const WALK_BUFFER_BYTES: usize = 16 << 10;

/// One channel's entries of a chunk's message index: (channel id, [(log time ns, offset of
/// the message record in the decompressed records)]).
pub(crate) type ChannelIndex = (u16, Vec<(u64, u64)>);

/// A chunk record of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ChunkInfo {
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
    /// Its messages by channel, from the message index records that follow it. None when
    /// there are none, they do not parse or do not fit the chunk, or the file ends among them
    /// (then they may be incomplete).
    pub index: Option<Vec<ChannelIndex>>,
}

impl ChunkInfo {
    pub fn skipped(&self, reason: String) -> SkippedChunk {
        SkippedChunk {
            offset: self.record_offset,
            length: self.record_length,
            message_start_time_ns: self.message_start_time_ns,
            message_end_time_ns: self.message_end_time_ns,
            reason,
        }
    }

    /// "chunk at bytes a..b (messages s–e s)", for errors.
    pub fn describe(&self) -> String {
        format!(
            "the chunk at bytes {}..{} (messages {:.3}–{:.3} s)",
            self.record_offset,
            self.record_offset + self.record_length,
            self.message_start_time_ns as f64 * 1e-9,
            self.message_end_time_ns as f64 * 1e-9
        )
    }
}

/// A message's header fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Header {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
}

impl Header {
    /// The header at the start of a message record's body (at least [`MESSAGE_HEADER`] long).
    fn parse(body: &[u8]) -> Option<Header> {
        Some(Header {
            channel_id: u16::from_le_bytes(body.get(0..2)?.try_into().ok()?),
            sequence: u32::from_le_bytes(body.get(2..6)?.try_into().ok()?),
            log_time_ns: u64::from_le_bytes(body.get(6..14)?.try_into().ok()?),
            publish_time_ns: u64::from_le_bytes(body.get(14..22)?.try_into().ok()?),
        })
    }
}

/// What the walk hands the caller for each message, in file order.
pub(crate) enum Event<'a> {
    /// A message whose bytes are at hand (`at` says where it is, to fetch it again).
    Message {
        channel: usize,
        header: Header,
        data: &'a [u8],
        at: MessageRef,
    },
    /// A message of a chunk that was not opened: where it is, by the chunk's index.
    Located { channel: usize, at: MessageRef },
}

/// What a read found besides the messages.
#[derive(Debug)]
pub(crate) struct Found {
    pub file: File,
    pub channels: Vec<ChannelInfo>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub recovery: Recovery,
    pub chunks: Vec<ChunkInfo>,
}

/// Reads `path`, calling `on_event(channels, event)` for each message in file order.
/// `unwanted(channel)`: the caller needs only the location of this channel's messages, so a
/// chunk holding nothing else need not be opened (None: open every chunk). Decompresses on
/// `workers` threads (1: on the calling thread).
///
/// Ok(None): a message's channel record may be in a chunk that was not opened (a writer that
/// puts channel records beside frames, not this crate's): read again with `unwanted` None.
pub(crate) fn read_file(
    path: &Path,
    workers: usize,
    unwanted: Option<&dyn Fn(&ChannelInfo) -> bool>,
    on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
) -> Result<Option<Found>, RecordError> {
    let io_error = |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io_error)?;
    let file_len = file.metadata().map_err(io_error)?.len();
    let walk = walk(path, &file, file_len)?;
    let mut state = State {
        path,
        channels: Vec::new(),
        metadata: BTreeMap::new(),
        recovery: Recovery::default(),
        schemas: HashMap::new(),
        channel_index: HashMap::new(),
        saw_footer: false,
        summary: None,
        unwanted,
        deferred: 0,
    };
    let outcome = if workers <= 1 || walk.chunks.len() < 2 {
        consume(&mut state, &walk, &file, None, on_event)
    } else {
        parallel(&mut state, &walk, &file, workers, on_event)
    };
    let error = match outcome {
        Ok(()) => walk.error,
        Err(Stop::Error(e)) => Some(e),
        Err(Stop::NeedsEveryChunk) => return Ok(None),
    };
    let mut recovery = state.recovery;
    // The walk ends without error only after the end magic, which follows the footer.
    recovery.error = match error {
        Some(e) => Some(e),
        None if !state.saw_footer => Some("the file ends before its footer".into()),
        None => None,
    };
    recovery.complete = recovery.error.is_none() && recovery.skipped_chunks.is_empty();
    recovery.unopened_chunks = state.deferred;
    Ok(Some(Found {
        file,
        channels: state.channels,
        metadata: state.metadata,
        recovery,
        chunks: walk.chunks,
    }))
}

/// Why the consumer stopped before the last record.
enum Stop {
    /// The records can no longer be followed (reported in [`Recovery::error`]).
    Error(String),
    /// A message's channel record may be in a chunk that was not opened.
    NeedsEveryChunk,
}

/// What becomes of a chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Plan {
    /// Not decided yet: its index names a channel whose record has not been read yet.
    Undecided,
    /// Given to a worker.
    Sent,
    /// Decompressed by the consumer itself, when it gets there.
    Here,
    /// Not opened: its messages are located from its index.
    Deferred,
}

/// The consumer with worker threads that decompress the chunks ahead of it.
fn parallel(
    state: &mut State<'_>,
    walk: &Walk,
    file: &File,
    workers: usize,
    on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
) -> Result<(), Stop> {
    let (work_tx, work_rx) = mpsc::channel::<usize>();
    let work_rx = Mutex::new(work_rx);
    let (done_tx, done_rx) = mpsc::channel::<(usize, Result<Vec<u8>, String>)>();
    // Buffers the consumer is done with, for the workers to reuse.
    let pool: Mutex<Vec<Vec<u8>>> = Mutex::new(Vec::new());
    let chunks = &walk.chunks;
    std::thread::scope(|scope| {
        for _ in 0..workers.min(chunks.len()) {
            let done_tx = done_tx.clone();
            let (work_rx, pool) = (&work_rx, &pool);
            scope.spawn(move || {
                let mut decoder = ChunkDecoder::default();
                loop {
                    let next = work_rx.lock().ok().and_then(|rx| rx.recv().ok());
                    let Some(i) = next else { break };
                    let mut out = pool
                        .lock()
                        .ok()
                        .and_then(|mut p| p.pop())
                        .unwrap_or_default();
                    // A decoder that panics on hostile input must not leave the consumer
                    // waiting for this chunk forever.
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        decoder.load(file, &chunks[i], &mut out)
                    }))
                    .unwrap_or_else(|_| Err("decompressing it panicked".into()))
                    .map(|()| out);
                    if done_tx.send((i, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(done_tx);
        let dispatch = Dispatch {
            work_tx,
            done_rx,
            pool: &pool,
            // Decompressed chunks waiting for the consumer, at most: bounds the memory.
            limit: 2 * workers,
            in_flight: 0,
            ready: HashMap::new(),
            next: 0,
            plans: vec![Plan::Undecided; chunks.len()],
        };
        // Dropping the dispatcher (at the end of consume) closes the work queue: the workers
        // stop.
        consume(state, walk, file, Some(dispatch), on_event)
    })
}

/// The work queue as the consumer sees it.
struct Dispatch<'p> {
    work_tx: mpsc::Sender<usize>,
    done_rx: mpsc::Receiver<(usize, Result<Vec<u8>, String>)>,
    pool: &'p Mutex<Vec<Vec<u8>>>,
    limit: usize,
    /// Chunks sent and not yet taken by the consumer.
    in_flight: usize,
    ready: HashMap<usize, Result<Vec<u8>, String>>,
    /// The next chunk to plan.
    next: usize,
    plans: Vec<Plan>,
}

impl Dispatch<'_> {
    /// Plans chunks ahead of the consumer as far as what is known allows.
    fn advance(&mut self, state: &State<'_>, chunks: &[ChunkInfo]) {
        while self.next < chunks.len() && self.in_flight < self.limit {
            match state.decide(&chunks[self.next]) {
                Some(true) => {
                    if self.work_tx.send(self.next).is_err() {
                        return;
                    }
                    self.plans[self.next] = Plan::Sent;
                    self.in_flight += 1;
                }
                Some(false) => self.plans[self.next] = Plan::Deferred,
                None => return,
            }
            self.next += 1;
        }
    }

    /// Chunk `i`'s records once a worker has them.
    fn take(
        &mut self,
        i: usize,
        state: &State<'_>,
        chunks: &[ChunkInfo],
    ) -> Result<Vec<u8>, String> {
        let result = loop {
            if let Some(r) = self.ready.remove(&i) {
                break r;
            }
            match self.done_rx.recv() {
                Ok((j, r)) => {
                    self.ready.insert(j, r);
                }
                Err(_) => break Err("a decompression thread stopped".to_string()),
            }
        };
        self.in_flight -= 1;
        self.advance(state, chunks);
        result
    }

    fn give_back(&self, buf: Vec<u8>) {
        if let Ok(mut p) = self.pool.lock() {
            p.push(buf);
        }
    }
}

/// Takes every top-level record in file order, chunks from `dispatch` (or decompressed here).
fn consume(
    state: &mut State<'_>,
    walk: &Walk,
    file: &File,
    mut dispatch: Option<Dispatch<'_>>,
    on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
) -> Result<(), Stop> {
    let chunks = &walk.chunks;
    let mut decoder = ChunkDecoder::default();
    let mut buf = Vec::new();
    for item in &walk.items {
        match item {
            Item::Record {
                opcode,
                body,
                offset,
            } => state.top_level(*opcode, body, *offset, on_event)?,
            Item::Skipped(skipped) => state.recovery.skipped_chunks.push(skipped.clone()),
            Item::Chunk(i) => {
                let i = *i;
                let chunk = &chunks[i];
                let plan = match &mut dispatch {
                    Some(d) => {
                        d.advance(state, chunks);
                        if d.next == i {
                            // Planning stopped here, at a channel not known then. Every record
                            // before this chunk is read now: what is known is final.
                            d.plans[i] = if state.decide(chunk).unwrap_or(true) {
                                Plan::Here
                            } else {
                                Plan::Deferred
                            };
                            d.next = i + 1;
                        }
                        d.plans[i]
                    }
                    None if state.decide(chunk).unwrap_or(true) => Plan::Here,
                    None => Plan::Deferred,
                };
                let loaded = match (plan, &mut dispatch) {
                    (Plan::Deferred, _) => {
                        state.deferred_chunk(i, chunk, on_event)?;
                        continue;
                    }
                    (Plan::Sent, Some(d)) => d.take(i, state, chunks),
                    _ => {
                        let mut b = std::mem::take(&mut buf);
                        decoder.load(file, chunk, &mut b).map(|()| b)
                    }
                };
                // A damaged chunk is skipped whole; the next one is read as usual.
                let checked = loaded.and_then(|records| match check_chunk(&records) {
                    Ok(()) => Ok(records),
                    Err(e) => {
                        recycle(&mut dispatch, &mut buf, records);
                        Err(e)
                    }
                });
                match checked {
                    Ok(records) => {
                        let outcome = state.chunk(i as u32, &records, on_event);
                        recycle(&mut dispatch, &mut buf, records);
                        outcome?;
                    }
                    Err(reason) => state.recovery.skipped_chunks.push(chunk.skipped(reason)),
                }
            }
        }
    }
    Ok(())
}

/// Hands a chunk buffer back to the workers' pool (or keeps it for the next chunk here).
fn recycle(dispatch: &mut Option<Dispatch<'_>>, buf: &mut Vec<u8>, records: Vec<u8>) {
    match dispatch {
        Some(d) => d.give_back(records),
        None => *buf = records,
    }
}

/// What the consumer knows so far.
struct State<'p> {
    path: &'p Path,
    channels: Vec<ChannelInfo>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    recovery: Recovery,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channel_index: HashMap<u16, usize>,
    saw_footer: bool,
    /// The summary section's channels, read once a message's channel record was lost with a
    /// skipped chunk (None: not read yet).
    summary: Option<HashMap<u16, ChannelInfo>>,
    unwanted: Option<&'p dyn Fn(&ChannelInfo) -> bool>,
    /// Chunks not opened.
    deferred: u64,
}

impl State<'_> {
    /// Whether `chunk` must be opened: Some(false) when its index names only known channels
    /// that are unwanted, None when it names a channel not known yet (a later record may
    /// still define it).
    fn decide(&self, chunk: &ChunkInfo) -> Option<bool> {
        let (Some(unwanted), Some(index)) = (self.unwanted, &chunk.index) else {
            return Some(true);
        };
        let mut open = false;
        for (id, _) in index {
            let &i = self.channel_index.get(id)?;
            open |= !unwanted(&self.channels[i]);
        }
        Some(open)
    }

    fn top_level(
        &mut self,
        opcode: u8,
        body: &[u8],
        offset: u64,
        on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
    ) -> Result<(), Stop> {
        if opcode == op::MESSAGE {
            return self.message(body, None, offset, on_event);
        }
        let record = mcap::parse_record(opcode, body)
            .map_err(|e| Stop::Error(format!("record 0x{opcode:02x}: {e}")))?;
        if matches!(record, Record::Footer(_)) {
            self.saw_footer = true;
        }
        self.definition(record);
        Ok(())
    }

    /// A schema, channel or metadata record (anything else is ignored).
    fn definition(&mut self, record: Record<'_>) {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .entry(header.id)
                    .or_insert_with(|| (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(channel) => {
                // The summary section repeats channels: keep the first.
                if self.channel_index.contains_key(&channel.id) {
                    return;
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
            Record::Metadata(metadata) => {
                // A later record of the same name replaces an earlier one.
                self.metadata.insert(metadata.name, metadata.metadata);
            }
            _ => {}
        }
    }

    fn add_channel(&mut self, info: ChannelInfo) -> usize {
        let index = self.channels.len();
        self.channel_index.insert(info.id, index);
        self.channels.push(info);
        index
    }

    /// The channel of a message with channel id `id`.
    fn channel_of(&mut self, id: u16, log_time_ns: u64) -> Result<usize, Stop> {
        if let Some(&index) = self.channel_index.get(&id) {
            return Ok(index);
        }
        // Its record may have been in a skipped chunk: the summary section has it.
        if !self.recovery.skipped_chunks.is_empty() {
            let path = self.path;
            let summary = self
                .summary
                .get_or_insert_with(|| summary_channels(path).unwrap_or_default());
            if let Some(info) = summary.remove(&id) {
                return Ok(self.add_channel(info));
            }
        }
        // Or in a chunk that was not opened (a writer that puts channel records beside
        // frames): only reading every chunk can tell.
        if self.deferred > 0 {
            return Err(Stop::NeedsEveryChunk);
        }
        Err(Stop::Error(format!(
            "message at {log_time_ns} ns on channel {id} before that channel's record"
        )))
    }

    /// A message record's body; `chunk`: the chunk it is in (None: the file itself), `offset`:
    /// where its record starts there.
    fn message(
        &mut self,
        body: &[u8],
        chunk: Option<u32>,
        offset: u64,
        on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
    ) -> Result<(), Stop> {
        let header = Header::parse(body).ok_or_else(|| {
            Stop::Error(format!(
                "record 0x05: a message of {} bytes is shorter than its header",
                body.len()
            ))
        })?;
        let channel = self.channel_of(header.channel_id, header.log_time_ns)?;
        self.channels[channel].count += 1;
        self.recovery.messages += 1;
        let at = MessageRef {
            log_time_ns: header.log_time_ns,
            chunk,
            channel_id: header.channel_id,
            offset,
        };
        on_event(
            &self.channels,
            Event::Message {
                channel,
                header,
                data: &body[MESSAGE_HEADER..],
                at,
            },
        );
        Ok(())
    }

    /// The records of decompressed chunk `index` (checked by [`check_chunk`]).
    fn chunk(
        &mut self,
        index: u32,
        records: &[u8],
        on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
    ) -> Result<(), Stop> {
        for (opcode, offset, body) in Records::new(records) {
            if opcode == op::MESSAGE {
                self.message(body, Some(index), offset as u64, on_event)?;
            } else {
                let record = mcap::parse_record(opcode, body)
                    .map_err(|e| Stop::Error(format!("record 0x{opcode:02x}: {e}")))?;
                self.definition(record);
            }
        }
        Ok(())
    }

    /// The messages of a chunk that is not opened, from its index, in file order.
    fn deferred_chunk(
        &mut self,
        index: usize,
        chunk: &ChunkInfo,
        on_event: &mut dyn FnMut(&[ChannelInfo], Event<'_>),
    ) -> Result<(), Stop> {
        self.deferred += 1;
        let mut entries: Vec<(u64, u64, u16)> = Vec::new();
        for (id, messages) in chunk.index.iter().flatten() {
            entries.extend(messages.iter().map(|&(t, at)| (at, t, *id)));
        }
        entries.sort_unstable();
        for (offset, log_time_ns, channel_id) in entries {
            let channel = self.channel_of(channel_id, log_time_ns)?;
            self.channels[channel].count += 1;
            self.recovery.messages += 1;
            let at = MessageRef {
                log_time_ns,
                chunk: Some(index as u32),
                channel_id,
                offset,
            };
            on_event(&self.channels, Event::Located { channel, at });
        }
        Ok(())
    }
}

/// The records of a decompressed chunk: (opcode, offset of the record, body). Stops at the
/// first record that does not fit (which [`check_chunk`] rejects beforehand).
struct Records<'a> {
    records: &'a [u8],
    at: usize,
}

impl<'a> Records<'a> {
    fn new(records: &'a [u8]) -> Self {
        Self { records, at: 0 }
    }
}

impl<'a> Iterator for Records<'a> {
    type Item = (u8, usize, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        let (opcode, body) = record_at(self.records, self.at).ok()?;
        let offset = self.at;
        self.at += RECORD_PREFIX + body.len();
        Some((opcode, offset, body))
    }
}

/// The record starting at `at` of `records`: its opcode and body, or why it does not fit.
pub(crate) fn record_at(records: &[u8], at: usize) -> Result<(u8, &[u8]), String> {
    let Some(prefix) = records.get(at..at.saturating_add(RECORD_PREFIX)) else {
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
    Ok((opcode, &records[start..end]))
}

/// Checks that a decompressed chunk's records can all be taken (every record whole, every
/// message at least its header, every other record parsing), so that a damaged chunk is
/// skipped whole rather than half read.
fn check_chunk(records: &[u8]) -> Result<(), String> {
    let mut at = 0usize;
    while at < records.len() {
        let (opcode, body) = record_at(records, at)?;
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
        at += RECORD_PREFIX + body.len();
    }
    Ok(())
}

fn le8(b: &[u8]) -> [u8; 8] {
    let mut out = [0u8; 8];
    out.copy_from_slice(&b[..8]);
    out
}

/// A top-level record, in file order.
enum Item {
    /// A record to interpret (schema, channel, message, metadata, footer).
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

/// The top-level records in order (chunks by index), the chunks, and why the walk stopped
/// early (None: at the end magic).
struct Walk {
    items: Vec<Item>,
    chunks: Vec<ChunkInfo>,
    error: Option<String>,
}

/// The message index records after one chunk, as they come.
struct IndexRun {
    chunk: usize,
    entries: Vec<ChannelIndex>,
    /// One of them did not parse or fit: the chunk must be opened to be read.
    bad: bool,
}

impl IndexRun {
    /// The run ended with a whole record after it: the chunk's index is complete.
    fn close(self, chunks: &mut [ChunkInfo]) {
        if !self.bad && !self.entries.is_empty() {
            chunks[self.chunk].index = Some(self.entries);
        }
    }

    /// One message index record's body.
    fn add(&mut self, body: &[u8], chunk: &ChunkInfo) {
        match parse_message_index(body, chunk.uncompressed_size) {
            Some(entry) => self.entries.push(entry),
            None => self.bad = true,
        }
    }
}

/// A message index record: channel id, then (log time, offset) pairs behind a byte length.
/// None when it does not parse or an offset does not fit the chunk's `uncompressed_size`.
fn parse_message_index(body: &[u8], uncompressed_size: u64) -> Option<ChannelIndex> {
    let channel_id = u16::from_le_bytes(body.get(0..2)?.try_into().ok()?);
    let len = u32::from_le_bytes(body.get(2..6)?.try_into().ok()?) as usize;
    let pairs = body.get(6..6usize.checked_add(len)?)?;
    if !len.is_multiple_of(16) || (len / 16) as u64 > uncompressed_size / MESSAGE_RECORD_MIN {
        return None;
    }
    let mut entries = Vec::with_capacity(len / 16);
    for pair in pairs.chunks_exact(16) {
        let log_time = u64::from_le_bytes(le8(&pair[..8]));
        let offset = u64::from_le_bytes(le8(&pair[8..]));
        if offset.checked_add(MESSAGE_RECORD_MIN)? > uncompressed_size {
            return None;
        }
        entries.push((log_time, offset));
    }
    Some((channel_id, entries))
}

fn walk(path: &Path, file: &File, file_len: u64) -> Result<Walk, RecordError> {
    let io_error = |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut reader = BufReader::with_capacity(WALK_BUFFER_BYTES, file);
    let mut magic = [0u8; 8];
    let got = read_up_to(&mut reader, &mut magic).map_err(io_error)?;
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
    let mut walk = Walk {
        items: Vec::new(),
        chunks: Vec::new(),
        error: None,
    };
    let mut index_run: Option<IndexRun> = None;
    let mut pos = mcap::MAGIC.len() as u64;
    let cut = |mut walk: Walk, reason: String| {
        walk.error = Some(reason);
        Ok(walk)
    };
    loop {
        let mut prefix = [0u8; RECORD_PREFIX];
        let got = read_up_to(&mut reader, &mut prefix).map_err(io_error)?;
        if got < RECORD_PREFIX {
            return cut(walk, "unexpected end of file".into());
        }
        let opcode = prefix[0];
        let len = u64::from_le_bytes(le8(&prefix[1..]));
        let body_at = pos + RECORD_PREFIX as u64;
        let remaining = file_len.saturating_sub(body_at);
        if len > remaining {
            return cut(walk, "unexpected end of file".into());
        }
        if opcode == op::MESSAGE_INDEX
            && let Some(run) = &mut index_run
        {
            if len > RECORD_LENGTH_LIMIT {
                run.bad = true;
                reader.seek_relative(len as i64).map_err(io_error)?;
            } else {
                let mut body = vec![0u8; len as usize];
                reader.read_exact(&mut body).map_err(io_error)?;
                run.add(&body, &walk.chunks[run.chunk]);
            }
            pos = body_at + len;
            continue;
        }
        // A whole record follows the chunk's index records: they are all there.
        if let Some(run) = index_run.take() {
            run.close(&mut walk.chunks);
        }
        if opcode == op::CHUNK {
            let record_offset = pos;
            let record_length = RECORD_PREFIX as u64 + len;
            let (header, consumed) = chunk_header(&mut reader, len).map_err(io_error)?;
            match header {
                Ok(header) => {
                    walk.chunks.push(ChunkInfo {
                        record_offset,
                        record_length,
                        data_offset: body_at + header.header_len,
                        ..header.info
                    });
                    let chunk = walk.chunks.len() - 1;
                    walk.items.push(Item::Chunk(chunk));
                    index_run = Some(IndexRun {
                        chunk,
                        entries: Vec::new(),
                        bad: false,
                    });
                }
                // The record's length still frames it: step over it to the next record.
                Err((times, reason)) => walk.items.push(Item::Skipped(SkippedChunk {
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
            return cut(
                walk,
                format!("record 0x{opcode:02x} of {len} bytes is too large"),
            );
        }
        pos = body_at + len;
        // Indexes, statistics and attachments are not needed: skipped unread, so that a
        // damaged one cannot stop the walk.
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
        walk.items.push(Item::Record {
            opcode,
            body,
            offset: body_at - RECORD_PREFIX as u64,
        });
        if opcode == op::FOOTER {
            let mut end = [0u8; 8];
            let got = read_up_to(&mut reader, &mut end).map_err(io_error)?;
            walk.error = if got < end.len() {
                Some("unexpected end of file".to_string())
            } else if end != mcap::MAGIC {
                Some("bad magic after the footer".to_string())
            } else {
                None
            };
            return Ok(walk);
        }
    }
}

/// A chunk header as [`chunk_header`] read it.
struct ChunkHeader {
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
) -> std::io::Result<(Result<ChunkHeader, BadHeader>, u64)> {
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
            Ok(compression) => Ok(ChunkHeader {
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
                    index: None,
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

/// Decompresses chunks, reusing its buffers and zstd context between them.
#[derive(Default)]
pub struct ChunkDecoder {
    compressed: Vec<u8>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

impl std::fmt::Debug for ChunkDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChunkDecoder").finish_non_exhaustive()
    }
}

impl ChunkDecoder {
    /// Reads chunk `info` from `file` and decompresses its records into `out`, checking their
    /// size and CRC. On failure: why.
    pub(crate) fn load(
        &mut self,
        file: &File,
        info: &ChunkInfo,
        out: &mut Vec<u8>,
    ) -> Result<(), String> {
        let size = usize::try_from(info.uncompressed_size)
            .map_err(|_| format!("chunk of {} bytes", info.uncompressed_size))?;
        let compressed_len = usize::try_from(info.compressed_size)
            .map_err(|_| format!("chunk of {} compressed bytes", info.compressed_size))?;
        out.clear();
        if info.compression.is_empty() {
            out.resize(compressed_len, 0);
            file.read_exact_at(out, info.data_offset)
                .map_err(|e| format!("reading the chunk: {e}"))?;
        } else {
            self.compressed.resize(compressed_len, 0);
            file.read_exact_at(&mut self.compressed, info.data_offset)
                .map_err(|e| format!("reading the chunk: {e}"))?;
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

/// The channels (with their schemas) of the file's summary section, by id. None when the file
/// has no readable footer or summary (a cut file, a damaged end).
pub fn summary_channels(path: &Path) -> Option<HashMap<u16, ChannelInfo>> {
    use std::io::{Seek, SeekFrom};
    // Footer record (opcode, length, summary start, summary offset start, CRC), then magic.
    const FOOTER_LEN: u64 = RECORD_PREFIX as u64 + 8 + 8 + 4;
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
        .filter(|&n| n as u64 <= RECORD_LENGTH_LIMIT)?;
    file.seek(SeekFrom::Start(summary_start)).ok()?;
    let mut summary = vec![0u8; size];
    file.read_exact(&mut summary).ok()?;
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channels = HashMap::new();
    let mut at = 0usize;
    while at + RECORD_PREFIX <= summary.len() {
        let opcode = summary[at];
        let body_len =
            usize::try_from(u64::from_le_bytes(summary[at + 1..at + 9].try_into().ok()?)).ok()?;
        let start = at + RECORD_PREFIX;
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
