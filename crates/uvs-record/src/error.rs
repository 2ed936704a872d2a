//! Why a recording could not be written or read.

use std::path::PathBuf;

/// Why a recording could not be written or read. Every variant names the file or topic, so its
/// one-line message is enough to act on.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
    /// The file does not start with MCAP's magic.
    #[error("{}: not an MCAP file (it does not start with MCAP's magic bytes)", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file ends before its footer or in the middle of a record.
    #[error(
        "{}: truncated MCAP file ({detail}; was its recorder killed before it finished?)",
        path.display()
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// What is missing.
        detail: String,
    },
    /// The file's records do not parse.
    #[error("{}: corrupt MCAP file: {detail}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The parser's reason.
        detail: String,
    },
    /// A channel holds a layout newer than this build reads.
    #[error(
        "topic {topic}: {type_name} in layout version {found}, written by a newer uvs; this build reads version {reads}"
    )]
    NewerLayout {
        /// The topic.
        topic: String,
        /// The sample type.
        type_name: String,
        /// The file's version.
        found: u32,
        /// This build's.
        reads: u32,
    },
    /// A channel holds a layout older than this build reads.
    #[error(
        "topic {topic}: {type_name} in layout version {found}, written by an older uvs; this build reads version {reads} and converts none older"
    )]
    OlderLayout {
        /// The topic.
        topic: String,
        /// The sample type.
        type_name: String,
        /// The file's version.
        found: u32,
        /// This build's.
        reads: u32,
    },
    /// A uvs channel of a sample type this build does not know.
    #[error("topic {topic}: sample type {type_name:?} is unknown to this build")]
    UnknownType {
        /// The topic.
        topic: String,
        /// The schema's type name.
        type_name: String,
    },
    /// The topic is not in the file.
    #[error("topic {topic} is not in the recording (it has: {have})")]
    NoSuchTopic {
        /// The topic asked for.
        topic: String,
        /// The topics it has, comma-separated.
        have: String,
    },
    /// A topic holds another sample type than asked for.
    #[error("topic {topic} holds {found}, not {wanted}")]
    WrongType {
        /// The topic.
        topic: String,
        /// Its type.
        found: String,
        /// The type asked for.
        wanted: String,
    },
    /// A message does not decode as its channel's sample type.
    #[error("topic {topic}, message {index}: {source}")]
    Sample {
        /// The topic.
        topic: String,
        /// The message's place on its channel, from 0.
        index: u64,
        /// The decoder's reason.
        source: uvs_msg::layout::DecodeError,
    },
    /// A frame's pixels do not match its header.
    #[error(
        "topic {topic}, message {index}: {found} bytes of pixels where its header implies {expected} (or none)"
    )]
    Pixels {
        /// The topic.
        topic: String,
        /// The message's place on its channel, from 0.
        index: u64,
        /// Bytes its header implies.
        expected: usize,
        /// Bytes the message has.
        found: usize,
    },
    /// The MCAP writer failed.
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The writer's reason.
        source: mcap::McapError,
    },
}

impl RecordError {
    /// True if the fault is in the input (the file or the topic asked for: absent, not a
    /// recording, damaged, of another layout), not in the machine: the command line reports
    /// these with exit status 2.
    pub fn is_bad_input(&self) -> bool {
        use std::io::ErrorKind::{IsADirectory, NotFound, PermissionDenied};
        match self {
            RecordError::Io { source, .. } => {
                matches!(source.kind(), NotFound | PermissionDenied | IsADirectory)
            }
            RecordError::Write { .. } => false,
            _ => true,
        }
    }
}
