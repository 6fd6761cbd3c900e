//! What reading a log finds besides the messages: its channels, how much of it could be read,
//! and where each message is. Shared by the walker ([`crate::walk`]) and the public readers
//! ([`crate::read`], [`crate::scan`], [`crate::read_selected`]).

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

/// How much of the file could be read.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Recovery {
    /// The file was read to its footer and magic and no chunk was skipped: nothing was lost
    /// (of the chunks that were opened: see [`Recovery::unopened_chunks`]).
    pub complete: bool,
    /// Messages recovered.
    pub messages: u64,
    /// Why reading stopped early (None when it reached the end of the file).
    pub error: Option<String>,
    /// Damaged chunks that were stepped over, in file order (their messages are lost; the
    /// rest of the file was still read).
    pub skipped_chunks: Vec<SkippedChunk>,
    /// Chunks [`read_selected`](crate::read_selected) did not open, as they hold only channels
    /// it was not asked to load: their messages were located by the chunk's message index and
    /// counted, and their CRC is checked only when they are loaded
    /// ([`SelectedLog::load_chunk`](crate::SelectedLog::load_chunk)), so
    /// [`Recovery::complete`] does not vouch for them. Always 0 for [`read`](crate::read) and
    /// [`scan`](crate::scan).
    pub unopened_chunks: u64,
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

/// Where a message is, to fetch it later
/// ([`SelectedLog::message_data`](crate::SelectedLog::message_data)).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageRef {
    pub log_time_ns: u64,
    /// The chunk it is in (an index for
    /// [`SelectedLog::load_chunk`](crate::SelectedLog::load_chunk)); None: in the file itself,
    /// outside any chunk.
    pub chunk: Option<u32>,
    /// Its channel's id in the file, to check that what is found there is this message.
    pub(crate) channel_id: u16,
    /// Where its record starts, in the chunk's decompressed records (or the file), bytes.
    pub(crate) offset: u64,
}
