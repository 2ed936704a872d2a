//! Recordings of uvs runs as [MCAP](https://mcap.dev) files, the container rosbag2 and Foxglove
//! use: what a robot saw and did, kept to be looked at, replayed or estimated again.
//!
//! One MCAP channel per topic, named after it (`uvs/features`, …). Its schema is named after the
//! sample's iceoryx2 type name (`uvs::Features`) and carries the version of the sample's layout
//! ([`uvs_msg::layout`]); each message is one sample in that layout (bincode 2.0.1, fixed-width
//! little-endian), a frame its [`FrameHeader`](uvs_msg::FrameHeader) followed by its pixels (none
//! where the recorder kept only the header). A message's log time is when the recorder took the
//! sample (CLOCK_MONOTONIC ns), its publish time the sample's newest hop's publish, its sequence
//! the publisher's number (its low 32 bits).
//!
//! What the recorder missed is in the file too: a message on [`GAPS_TOPIC`] (JSON) for each run
//! of publisher numbers it never saw, and per topic the counts in the `uvs.recording` metadata
//! record ([`RecordingSummary`]), so a reader can tell a quiet topic from a lost one.
//!
//! A file outlives a change of a sample's layout: a reader of another layout version refuses
//! that channel by name and both versions ([`RecordError::NewerLayout`],
//! [`RecordError::OlderLayout`]) rather than decode it wrongly.

mod csv;
pub mod direct;
mod error;
mod read;
pub mod view;
mod write;

pub use csv::export_csv;
pub use direct::DirectFile;
pub use error::RecordError;
pub use read::{ChannelInfo, FrameMessage, Logged, MAX_CHUNK_BYTES, RawMessage, Recording};
pub use write::{Compression, FileRecordWriter, RecordWriter, Recordable, WriteOptions};

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The MCAP profile of uvs recordings.
pub const PROFILE: &str = "uvs";
/// The encoding of every sample channel's schema: a JSON description of the layout (see
/// [`SchemaDoc`]).
pub const SCHEMA_ENCODING: &str = "uvs-layout";
/// The encoding of every sample channel's messages.
pub const MESSAGE_ENCODING: &str = "uvs-bincode";
/// The channel metadata key holding the layout version.
pub const LAYOUT_KEY: &str = "uvs.layout";
/// The channel of the recorder's gaps ([`Gap`], JSON).
pub const GAPS_TOPIC: &str = "uvs/recorder/gaps";
/// The [`RecordingSummary::notes`] key of the run's config (self-contained TOML, as
/// `uvs_config::Scenario::load_with_text` gives it), when the recorder was given it.
pub const CONFIG_NOTE: &str = "config";
/// The name of the metadata record holding the [`RecordingSummary`].
pub const SUMMARY_METADATA: &str = "uvs.recording";

/// What a sample channel's schema says of its layout.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SchemaDoc {
    /// The iceoryx2 type name.
    #[serde(rename = "type")]
    pub type_name: String,
    /// The layout version.
    pub version: u32,
    /// How the bytes are laid out.
    pub encoding: String,
}

impl SchemaDoc {
    /// The description of `sample`'s layout in this build.
    pub fn of(sample: uvs_msg::SampleType) -> Self {
        let tail = if sample == uvs_msg::SampleType::Frame {
            ", then the frame's pixels (stride x height bytes, or none if not kept)"
        } else {
            ""
        };
        Self {
            type_name: sample.type_name().to_owned(),
            version: sample.version(),
            encoding: format!(
                "bincode 2.0.1, standard configuration, little-endian, fixed-width integers{tail}"
            ),
        }
    }
}

/// Publisher numbers the recorder never saw on a topic (a message on [`GAPS_TOPIC`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Gap {
    /// The topic.
    pub topic: String,
    /// The first number missed.
    pub first_missed: u64,
    /// Numbers missed.
    pub missed: u64,
}

/// One topic's counts in a [`RecordingSummary`].
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicCounts {
    /// Samples recorded.
    pub messages: u64,
    /// Samples the recorder missed (publisher numbers skipped).
    pub gaps: u64,
    /// Times the publisher's numbering started again (a restarted service).
    pub restarts: u64,
    /// Frames whose pixels were kept (frame topics only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixels_kept: Option<u64>,
}

/// What the writer of a file counted, per topic (the `uvs.recording` metadata record).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordingSummary {
    /// Per topic.
    pub topics: BTreeMap<String, TopicCounts>,
    /// Free-form facts of the recording (the run prefix, the command line, …).
    pub notes: BTreeMap<String, String>,
}
