//! Writing a recording: [`RecordWriter`].

use crate::direct::DirectFile;
use crate::view::{self, ViewMessage, ViewSchema};
use crate::{
    GAPS_TOPIC, Gap, LAYOUT_KEY, MESSAGE_ENCODING, PROFILE, RecordError, RecordingSummary,
    SCHEMA_ENCODING, SUMMARY_METADATA, SchemaDoc, TopicCounts,
};
use mcap::records::{MessageHeader, Metadata};
use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};
use uvs_msg::layout::{Layout, encode_into};
use uvs_msg::{
    ClockOffset, CommandMsg, EstimateMsg, EstimatorInput, Features, FrameHeader, Header, Odometry,
    RobotTwist, SampleType, SequenceTracker, Truth,
};

/// How chunks are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Not at all.
    None,
    /// Zstandard (MCAP's usual choice).
    #[default]
    Zstd,
}

/// How a recording is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Bytes of messages a chunk collects before it is compressed and written.
    pub chunk_size: u64,
    /// The zstd level (1: fastest; rendered frames, mostly background, still shrink ~3×).
    pub level: u32,
    /// The recorder was attached before the run's first samples: publisher numbers count from
    /// 0, so what it missed before the first number it saw is a gap too
    /// ([`SequenceTracker::from_start`]).
    pub from_start: bool,
    /// Chunks and the data section carry CRC32s (MCAP's 0 where not: not computed). Without,
    /// as rosbag2's `fastwrite` preset, an uncompressed 46 MB/s camera costs ~1.5 % of a core
    /// less (docs/performance.md).
    pub checksums: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            chunk_size: 4 << 20,
            level: 1,
            from_start: false,
            checksums: true,
        }
    }
}

/// A sample type a recording holds: a [`Layout`] and, if it has one, its [`Header`] (whose
/// publisher number counts what the recorder missed).
pub trait Recordable: Layout {
    /// The sample's header.
    fn header(&self) -> Option<&Header>;
    /// The run it belongs to, if it says.
    fn run(&self) -> Option<u64>;
}

macro_rules! recordable {
    ($($t:ty),*) => {$(
        impl Recordable for $t {
            fn header(&self) -> Option<&Header> {
                Some(&self.header)
            }
            fn run(&self) -> Option<u64> {
                Some(self.run)
            }
        }
    )*};
}

recordable!(
    Truth,
    Odometry,
    Features,
    EstimateMsg,
    CommandMsg,
    RobotTwist,
    EstimatorInput
);

impl Recordable for ClockOffset {
    fn header(&self) -> Option<&Header> {
        None
    }
    fn run(&self) -> Option<u64> {
        None
    }
}

impl Recordable for FrameHeader {
    fn header(&self) -> Option<&Header> {
        Some(&self.header)
    }
    fn run(&self) -> Option<u64> {
        Some(self.run)
    }
}

/// A channel being written.
struct Channel {
    id: u16,
    sample: SampleType,
    seq: SequenceTracker,
    messages: u64,
    pixels_kept: u64,
}

/// A view channel being written.
struct ViewChannel {
    id: u16,
    schema: ViewSchema,
    messages: u64,
}

/// The JSON schema of a [`Gap`] message.
const GAP_SCHEMA: &str = r#"{"title":"uvs.Gap","description":"Publisher numbers the recorder never saw on a topic","type":"object","properties":{"topic":{"type":"string"},"first_missed":{"type":"integer","minimum":0},"missed":{"type":"integer","minimum":1}},"required":["topic","first_missed","missed"]}"#;

/// Writes samples into an MCAP file, one channel per topic (see the [crate](crate) docs).
/// [`finish`](Self::finish) writes the counts and the summary. A writer dropped without it still
/// closes the file, without the counts; a process killed while writing leaves a file a reader
/// refuses as truncated.
pub struct RecordWriter<W: Write + Seek> {
    path: PathBuf,
    mcap: mcap::Writer<W>,
    channels: HashMap<String, Channel>,
    gaps: Option<u16>,
    views: HashMap<String, ViewChannel>,
    buf: Vec<u8>,
    notes: BTreeMap<String, String>,
    from_start: bool,
}

/// A [`RecordWriter`] into a file.
pub type FileRecordWriter = RecordWriter<DirectFile>;

impl FileRecordWriter {
    /// Creates (or truncates) the file at `path`, written around the page cache where its file
    /// system allows ([`DirectFile`]).
    pub fn create(path: &Path, options: &WriteOptions) -> Result<Self, RecordError> {
        let file = DirectFile::create(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::new(file, path, options)
    }
}

impl<W: Write + Seek> RecordWriter<W> {
    /// A writer into `out`; `path` names it in errors.
    pub fn new(out: W, path: &Path, options: &WriteOptions) -> Result<Self, RecordError> {
        let compression = match options.compression {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
        };
        let mcap = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("uvs-record ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_level(options.level)
            // In the writing thread: zstd's worker threads would take the pipeline's cores.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size))
            .calculate_chunk_crcs(options.checksums)
            .calculate_data_section_crc(options.checksums)
            .create(out)
            .map_err(|source| RecordError::Write {
                path: path.to_owned(),
                source,
            })?;
        Ok(Self {
            path: path.to_owned(),
            mcap,
            channels: HashMap::new(),
            gaps: None,
            views: HashMap::new(),
            buf: Vec::new(),
            notes: BTreeMap::new(),
            from_start: options.from_start,
        })
    }

    /// Notes a fact of the recording (kept in its summary).
    pub fn note(&mut self, key: &str, value: &str) {
        self.notes.insert(key.to_owned(), value.to_owned());
    }

    fn err(&self) -> impl Fn(mcap::McapError) -> RecordError + '_ {
        |source| RecordError::Write {
            path: self.path.clone(),
            source,
        }
    }

    /// The channel of `topic`, added with its schema on first use.
    fn channel(&mut self, topic: &str, sample: SampleType) -> Result<&mut Channel, RecordError> {
        if !self.channels.contains_key(topic) {
            let seq = match self.from_start {
                true => SequenceTracker::from_start(),
                false => SequenceTracker::default(),
            };
            let doc = serde_json::to_vec(&SchemaDoc::of(sample)).expect("a schema doc serialises");
            let schema = self
                .mcap
                .add_schema(sample.type_name(), SCHEMA_ENCODING, &doc)
                .map_err(self.err())?;
            let metadata = BTreeMap::from([(LAYOUT_KEY.to_owned(), sample.version().to_string())]);
            let id = self
                .mcap
                .add_channel(schema, topic, MESSAGE_ENCODING, &metadata)
                .map_err(self.err())?;
            self.channels.insert(
                topic.to_owned(),
                Channel {
                    id,
                    sample,
                    seq,
                    messages: 0,
                    pixels_kept: 0,
                },
            );
        }
        let ch = self.channels.get_mut(topic).expect("added above");
        if ch.sample != sample {
            return Err(RecordError::WrongType {
                topic: topic.to_owned(),
                found: ch.sample.type_name().to_owned(),
                wanted: sample.type_name().to_owned(),
            });
        }
        Ok(ch)
    }

    /// Counts the sample's number on its channel and writes a [`Gap`] for what was missed
    /// before it; returns the channel id and the message header's sequence.
    fn account(
        &mut self,
        topic: &str,
        sample: SampleType,
        header: Option<&Header>,
        log_ns: u64,
    ) -> Result<(u16, u32), RecordError> {
        let ch = self.channel(topic, sample)?;
        ch.messages += 1;
        let id = ch.id;
        let Some(h) = header else {
            return Ok((id, (ch.messages - 1) as u32));
        };
        let missed = ch.seq.record(h.seq, log_ns);
        if missed > 0 {
            let gap = Gap {
                topic: topic.to_owned(),
                first_missed: h.seq - missed,
                missed,
            };
            self.write_gap(&gap, log_ns)?;
        }
        Ok((id, h.seq as u32))
    }

    fn write_gap(&mut self, gap: &Gap, log_ns: u64) -> Result<(), RecordError> {
        let id = match self.gaps {
            Some(id) => id,
            None => {
                let schema = self
                    .mcap
                    .add_schema("uvs.Gap", "jsonschema", GAP_SCHEMA.as_bytes())
                    .map_err(self.err())?;
                let id = self
                    .mcap
                    .add_channel(schema, GAPS_TOPIC, "json", &BTreeMap::new())
                    .map_err(self.err())?;
                self.gaps = Some(id);
                id
            }
        };
        let json = serde_json::to_vec(gap).expect("a gap serialises");
        let header = MessageHeader {
            channel_id: id,
            sequence: 0,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.mcap
            .write_to_known_channel(&header, &json)
            .map_err(self.err())
    }

    /// Writes one sample of `topic`, taken at `log_ns`.
    pub fn write<T: Recordable>(
        &mut self,
        topic: &str,
        log_ns: u64,
        sample: &T,
    ) -> Result<(), RecordError> {
        let (channel_id, sequence) = self.account(topic, T::SAMPLE, sample.header(), log_ns)?;
        self.buf.clear();
        encode_into(sample, &mut self.buf);
        self.emit(
            channel_id,
            sequence,
            log_ns,
            publish_ns(sample.header(), log_ns),
        )
    }

    /// Writes one frame of `topic`, taken at `log_ns`: its header and, if given, its pixels
    /// (`None`: the header alone, the frame's stamps kept without its image).
    pub fn write_frame(
        &mut self,
        topic: &str,
        log_ns: u64,
        frame: &FrameHeader,
        pixels: Option<&[u8]>,
    ) -> Result<(), RecordError> {
        let (channel_id, sequence) =
            self.account(topic, SampleType::Frame, Some(&frame.header), log_ns)?;
        if pixels.is_some() {
            self.channels
                .get_mut(topic)
                .expect("accounted above")
                .pixels_kept += 1;
        }
        self.buf.clear();
        encode_into(frame, &mut self.buf);
        self.buf.extend_from_slice(pixels.unwrap_or(&[]));
        self.emit(
            channel_id,
            sequence,
            log_ns,
            publish_ns(Some(&frame.header), log_ns),
        )
    }

    /// Writes one message of a view channel (see [`crate::view`]), JSON under its schema, with
    /// its log and publish times; the channel is added on first use.
    pub fn write_view<M: ViewMessage>(
        &mut self,
        topic: &str,
        log_ns: u64,
        publish_ns: u64,
        message: &M,
    ) -> Result<(), RecordError> {
        if !self.views.contains_key(topic) {
            let schema = self
                .mcap
                .add_schema(
                    M::SCHEMA.name(),
                    view::SCHEMA_ENCODING,
                    M::SCHEMA.json().trim_end().as_bytes(),
                )
                .map_err(self.err())?;
            let id = self
                .mcap
                .add_channel(schema, topic, view::MESSAGE_ENCODING, &BTreeMap::new())
                .map_err(self.err())?;
            self.views.insert(
                topic.to_owned(),
                ViewChannel {
                    id,
                    schema: M::SCHEMA,
                    messages: 0,
                },
            );
        }
        let ch = self.views.get_mut(topic).expect("added above");
        if ch.schema != M::SCHEMA {
            return Err(RecordError::WrongType {
                topic: topic.to_owned(),
                found: ch.schema.name().to_owned(),
                wanted: M::SCHEMA.name().to_owned(),
            });
        }
        let (id, sequence) = (ch.id, ch.messages as u32);
        ch.messages += 1;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, message).expect("a view message serialises");
        self.emit(id, sequence, log_ns, publish_ns)
    }

    /// Writes the message encoded in the writer's buffer.
    fn emit(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        let result = self.mcap.write_to_known_channel(&header, &self.buf);
        result.map_err(self.err())
    }

    /// What has been counted so far, per topic.
    pub fn summary(&self) -> RecordingSummary {
        RecordingSummary {
            topics: self
                .channels
                .iter()
                .map(|(topic, ch)| {
                    let counts = TopicCounts {
                        messages: ch.messages,
                        gaps: ch.seq.gaps(),
                        restarts: ch.seq.restarts(),
                        pixels_kept: (ch.sample == SampleType::Frame).then_some(ch.pixels_kept),
                    };
                    (topic.clone(), counts)
                })
                .chain(self.views.iter().map(|(topic, ch)| {
                    let counts = TopicCounts {
                        messages: ch.messages,
                        ..TopicCounts::default()
                    };
                    (topic.clone(), counts)
                }))
                .collect(),
            notes: self.notes.clone(),
        }
    }

    /// Writes the summary, the indexes and the footer, and flushes; returns the summary.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        let summary = self.summary();
        let metadata = Metadata {
            name: SUMMARY_METADATA.to_owned(),
            metadata: BTreeMap::from([(
                "summary".to_owned(),
                serde_json::to_string(&summary).expect("a summary serialises"),
            )]),
        };
        self.mcap.write_metadata(&metadata).map_err(self.err())?;
        self.mcap.finish().map_err(self.err())?;
        let path = self.path.clone();
        self.mcap
            .into_inner()
            .flush()
            .map_err(|source| RecordError::Io { path, source })?;
        Ok(summary)
    }
}

/// The publish time of a sample: its newest hop's publish, else when it was taken.
fn publish_ns(header: Option<&Header>, log_ns: u64) -> u64 {
    header
        .and_then(|h| h.hops().last())
        .map_or(log_ns, |hop| hop.publish_ns)
}
