//! Errors of the recorder and the reader, each naming the file, topic or field at fault.

use std::path::PathBuf;

/// What went wrong while writing or reading a log.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A [`crate::RecordConfig`] field is out of range.
    #[error("record config: {field}: {reason}")]
    InvalidConfig {
        /// The field, as written in the config file.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// The log file could not be created, opened or written.
    // The source is the error's cause (thiserror): printed once by whoever walks the chain.
    #[error("{}", path.display())]
    Io {
        /// The log file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{}: writing MCAP", path.display())]
    Mcap {
        /// The log file.
        path: PathBuf,
        /// The underlying error.
        source: mcap::McapError,
    },
    /// A message could not be serialised to JSON.
    #[error("topic {topic}: serialising JSON")]
    Serialize {
        /// The topic the message was for.
        topic: String,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A topic was first logged with one message type and now with another.
    #[error("topic {topic}: carries {registered}, cannot log {given} on it")]
    TopicTypeMismatch {
        /// The topic.
        topic: String,
        /// The schema the topic was created with.
        registered: String,
        /// The schema of the rejected message.
        given: String,
    },
    /// The writer thread stopped after an earlier error; nothing more is written.
    #[error("{}: the writer stopped after an earlier error: {reason}", path.display())]
    WriterFailed {
        /// The log file.
        path: PathBuf,
        /// The first error the writer thread met.
        reason: String,
    },
    /// The writer thread panicked.
    #[error("{}: the writer thread panicked", path.display())]
    WriterPanicked {
        /// The log file.
        path: PathBuf,
    },
    /// The file does not start with the MCAP magic.
    #[error("{}: not an MCAP file ({reason})", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What was found instead.
        reason: String,
    },
    /// Part of a log that a reader located could not be read back: a chunk it had not opened
    /// turned out damaged, or a message is not where the chunk's index says.
    #[error("{}: {reason}", path.display())]
    Damaged {
        /// The log file.
        path: PathBuf,
        /// What was wrong, and where in the file.
        reason: String,
    },
    /// A logged message could not be decoded.
    #[error("topic {topic}, message at {log_time_ns} ns: {reason}")]
    Decode {
        /// The topic.
        topic: String,
        /// The message's log time.
        log_time_ns: u64,
        /// What was wrong.
        reason: String,
    },
    /// The live Foxglove server could not start.
    #[error("live server on 127.0.0.1:{port}: {reason}")]
    Live {
        /// The port asked for (0 = any).
        port: u16,
        /// What failed.
        reason: String,
    },
}
