//! Reading a recording: [`Recording`].

use crate::{
    GAPS_TOPIC, Gap, LAYOUT_KEY, RecordError, RecordingSummary, SCHEMA_ENCODING, SUMMARY_METADATA,
    SchemaDoc,
};
use std::path::{Path, PathBuf};
use uvs_msg::layout::{Layout, decode, decode_prefix};
use uvs_msg::{FrameHeader, SampleType};

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Its MCAP id.
    pub id: u16,
    /// The topic.
    pub topic: String,
    /// The sample type, for a uvs sample channel.
    pub sample: Option<SampleType>,
    /// The schema's name (`""`: none).
    pub schema: String,
    /// The messages' encoding.
    pub message_encoding: String,
    /// The layout version of a uvs sample channel.
    pub version: Option<u32>,
    /// Messages in the file.
    pub messages: u64,
}

/// A message as it is in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawMessage<'a> {
    /// Its log time, ns.
    pub log_ns: u64,
    /// Its publish time, ns.
    pub publish_ns: u64,
    /// Its sequence number.
    pub sequence: u32,
    /// Its bytes.
    pub data: &'a [u8],
}

/// A sample as recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Logged<T> {
    /// When the recorder took it (CLOCK_MONOTONIC ns).
    pub log_ns: u64,
    /// When it was published (its newest hop's publish), ns.
    pub publish_ns: u64,
    /// The sample.
    pub sample: T,
}

/// A frame as recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMessage<'a> {
    /// When the recorder took it, ns.
    pub log_ns: u64,
    /// When it was published (its newest hop's publish), ns.
    pub publish_ns: u64,
    /// The frame's header.
    pub header: FrameHeader,
    /// Its pixels, if the recorder kept them.
    pub pixels: Option<&'a [u8]>,
}

/// The largest chunk, uncompressed, a recording may have: the writer's chunks hold 4 MiB of
/// messages (a frame larger than that gets a chunk of its own: a 4K rgb8 frame is 25 MB).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// An MCAP file, read whole and checked: its summary is there, and every uvs channel holds a
/// sample type and layout version this build reads (see [`RecordError`] for what is refused).
pub struct Recording {
    path: PathBuf,
    bytes: Vec<u8>,
    summary: mcap::Summary,
    channels: Vec<ChannelInfo>,
    written: Option<RecordingSummary>,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("path", &self.path)
            .field("bytes", &self.bytes.len())
            .field("channels", &self.channels)
            .finish()
    }
}

/// The error of a parse failure: a file that ends early is truncated, anything else corrupt.
fn parse_error(path: &Path, e: mcap::McapError) -> RecordError {
    use mcap::McapError as E;
    match e {
        E::UnexpectedEof | E::BadFooter | E::BadMagic => RecordError::Truncated {
            path: path.to_owned(),
            detail: e.to_string(),
        },
        E::Io(ref io) if io.kind() == std::io::ErrorKind::UnexpectedEof => RecordError::Truncated {
            path: path.to_owned(),
            detail: e.to_string(),
        },
        _ => RecordError::Corrupt {
            path: path.to_owned(),
            detail: e.to_string(),
        },
    }
}

impl Recording {
    /// Reads and checks the file at `path`.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(path, bytes)
    }

    /// Checks the bytes of a file; `path` names it in errors.
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<Self, RecordError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(RecordError::NotMcap {
                path: path.to_owned(),
            });
        }
        if bytes.len() < 2 * mcap::MAGIC.len() || !bytes.ends_with(mcap::MAGIC) {
            return Err(RecordError::Truncated {
                path: path.to_owned(),
                detail: format!("{} bytes, without MCAP's closing magic", bytes.len()),
            });
        }
        let summary = mcap::Summary::read(&bytes)
            .map_err(|e| parse_error(path, e))?
            .ok_or_else(|| RecordError::Truncated {
                path: path.to_owned(),
                detail: "no summary section".to_owned(),
            })?;
        let counts = summary
            .stats
            .as_ref()
            .map(|s| s.channel_message_counts.clone())
            .unwrap_or_default();
        let mut channels: Vec<ChannelInfo> = summary
            .channels
            .values()
            .map(|c| {
                let (schema, encoding) = c
                    .schema
                    .as_ref()
                    .map_or((String::new(), String::new()), |s| {
                        (s.name.clone(), s.encoding.clone())
                    });
                let version = (encoding == SCHEMA_ENCODING)
                    .then(|| {
                        c.metadata
                            .get(LAYOUT_KEY)
                            .and_then(|v| v.parse().ok())
                            .or_else(|| {
                                c.schema.as_ref().and_then(|s| {
                                    serde_json::from_slice::<SchemaDoc>(&s.data)
                                        .ok()
                                        .map(|d| d.version)
                                })
                            })
                    })
                    .flatten();
                ChannelInfo {
                    id: c.id,
                    topic: c.topic.clone(),
                    sample: (encoding == SCHEMA_ENCODING)
                        .then(|| SampleType::from_type_name(&schema))
                        .flatten(),
                    schema: if encoding == SCHEMA_ENCODING || encoding.is_empty() {
                        schema
                    } else {
                        format!("{schema} ({encoding})")
                    },
                    message_encoding: c.message_encoding.clone(),
                    version,
                    messages: counts.get(&c.id).copied().unwrap_or(0),
                }
            })
            .collect();
        channels.sort_by(|a, b| a.topic.cmp(&b.topic).then(a.id.cmp(&b.id)));
        for (c, raw) in channels
            .iter()
            .map(|c| (c, summary.channels.get(&c.id).expect("listed from it")))
        {
            let Some(schema) = raw.schema.as_ref() else {
                continue;
            };
            if schema.encoding != SCHEMA_ENCODING {
                continue;
            }
            let Some(sample) = c.sample else {
                return Err(RecordError::UnknownType {
                    topic: c.topic.clone(),
                    type_name: schema.name.clone(),
                });
            };
            let found = c.version.unwrap_or(0);
            let reads = sample.version();
            if found > reads {
                return Err(RecordError::NewerLayout {
                    topic: c.topic.clone(),
                    type_name: schema.name.clone(),
                    found,
                    reads,
                });
            }
            if found < reads {
                return Err(RecordError::OlderLayout {
                    topic: c.topic.clone(),
                    type_name: schema.name.clone(),
                    found,
                    reads,
                });
            }
        }
        let written = summary
            .metadata_indexes
            .iter()
            .find(|m| m.name == SUMMARY_METADATA)
            .map(|m| mcap::read::metadata(&bytes, m).map_err(|e| parse_error(path, e)))
            .transpose()?
            .and_then(|m| m.metadata.get("summary").cloned())
            .map(|json| {
                serde_json::from_str::<RecordingSummary>(&json).map_err(|e| RecordError::Corrupt {
                    path: path.to_owned(),
                    detail: format!("its {SUMMARY_METADATA} metadata: {e}"),
                })
            })
            .transpose()?;
        Ok(Self {
            path: path.to_owned(),
            bytes,
            summary,
            channels,
            written,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its size, bytes.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// True for a file without bytes (never: such a file is refused).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Its channels, by topic.
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// The channel of `topic`.
    pub fn channel(&self, topic: &str) -> Result<&ChannelInfo, RecordError> {
        self.channels
            .iter()
            .find(|c| c.topic == topic)
            .ok_or_else(|| RecordError::NoSuchTopic {
                topic: topic.to_owned(),
                have: self
                    .channels
                    .iter()
                    .map(|c| c.topic.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// The log times of its first and last message, ns (`None`: no message).
    pub fn span_ns(&self) -> Option<(u64, u64)> {
        self.summary
            .stats
            .as_ref()
            .filter(|s| s.message_count > 0)
            .map(|s| (s.message_start_time, s.message_end_time))
    }

    /// What its writer counted (`None` for a file that uvs did not write).
    pub fn written_summary(&self) -> Option<&RecordingSummary> {
        self.written.as_ref()
    }

    /// Calls `f` with every message of `topic`, in the order written, with its place on the
    /// channel.
    pub fn for_each_message(
        &self,
        topic: &str,
        mut f: impl FnMut(u64, &RawMessage<'_>) -> Result<(), RecordError>,
    ) -> Result<(), RecordError> {
        let id = self.channel(topic)?.id;
        let mut index = 0u64;
        let mut take = |m: &RawMessage<'_>| -> Result<(), RecordError> {
            f(index, m)?;
            index += 1;
            Ok(())
        };
        if self.summary.chunk_indexes.is_empty() {
            return self.scan(&self.bytes, false, id, &mut take);
        }
        let mut chunks: Vec<_> = self.summary.chunk_indexes.iter().collect();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        for chunk in chunks {
            if !chunk.message_index_offsets.is_empty()
                && !chunk.message_index_offsets.contains_key(&id)
            {
                continue;
            }
            let (start, end) = self.chunk_span(chunk)?;
            self.scan(&self.bytes[start..end], true, id, &mut take)?;
        }
        Ok(())
    }

    /// Reads the records of `bytes` (a whole file, or one chunk record without the file's
    /// magic) and calls `f` with each message of channel `id`. MCAP's own reader trusts the
    /// lengths it reads; this one never lets a record, a chunk or a read request be larger than
    /// [`MAX_CHUNK_BYTES`], so a damaged file is refused instead of exhausting memory.
    fn scan(
        &self,
        bytes: &[u8],
        chunk_only: bool,
        id: u16,
        f: &mut dyn FnMut(&RawMessage<'_>) -> Result<(), RecordError>,
    ) -> Result<(), RecordError> {
        use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(chunk_only)
            .with_skip_end_magic(chunk_only)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_CHUNK_BYTES as usize);
        if chunk_only {
            self.check_uncompressed_records(bytes)?;
        }
        let mut reader = LinearReader::new_with_options(options);
        let mut rest = bytes;
        while let Some(event) = reader.next_event() {
            match event.map_err(|e| parse_error(&self.path, e))? {
                LinearReadEvent::ReadRequest(need) => {
                    let n = need.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
                LinearReadEvent::Record { opcode, data } => {
                    if opcode != mcap::records::op::MESSAGE {
                        continue;
                    }
                    let record = mcap::read::parse_record(opcode, data)
                        .map_err(|e| parse_error(&self.path, e))?;
                    if let mcap::records::Record::Message { header, data } = record
                        && header.channel_id == id
                    {
                        f(&RawMessage {
                            log_ns: header.log_time,
                            publish_ns: header.publish_time,
                            sequence: header.sequence,
                            data: &data,
                        })?;
                    }
                }
            }
        }
        Ok(())
    }

    /// In a chunk that is not compressed, checks that each record inside ends inside the chunk
    /// (MCAP's reader takes that on trust; a compressed chunk's records are checked by the
    /// decompression and the chunk's CRC).
    fn check_uncompressed_records(&self, chunk: &[u8]) -> Result<(), RecordError> {
        let corrupt = |what: &str| RecordError::Corrupt {
            path: self.path.clone(),
            detail: format!("a chunk {what}"),
        };
        let u64_at = |at: usize| -> Option<u64> {
            Some(u64::from_le_bytes(chunk.get(at..at + 8)?.try_into().ok()?))
        };
        let u32_at = |at: usize| -> Option<u32> {
            Some(u32::from_le_bytes(chunk.get(at..at + 4)?.try_into().ok()?))
        };
        // opcode, length, start and end times, uncompressed size and CRC, then the compression.
        let name_len = u32_at(37).ok_or_else(|| corrupt("ends in its header"))? as usize;
        let name_end = 41usize
            .checked_add(name_len)
            .filter(|&e| e <= chunk.len())
            .ok_or_else(|| corrupt("names a compression past its end"))?;
        if name_end != 41 {
            return Ok(());
        }
        let records_len = u64_at(41).ok_or_else(|| corrupt("ends in its header"))?;
        let records = &chunk[49.min(chunk.len())..];
        if records_len > records.len() as u64 {
            return Err(corrupt("claims more records than it holds"));
        }
        let records = &records[..records_len as usize];
        let mut at = 0usize;
        while at < records.len() {
            let len = records
                .get(at + 1..at + 9)
                .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
                .ok_or_else(|| corrupt("ends inside a record's header"))?;
            at = (at as u64 + 9)
                .checked_add(len)
                .filter(|&e| e <= records.len() as u64)
                .ok_or_else(|| corrupt("holds a record that runs past its end"))?
                as usize;
        }
        Ok(())
    }

    /// The bytes of a chunk record (from its opcode) its index points at, checked to be inside
    /// the file.
    fn chunk_span(&self, index: &mcap::records::ChunkIndex) -> Result<(usize, usize), RecordError> {
        let start = index.chunk_start_offset;
        match start.checked_add(index.chunk_length) {
            Some(end) if end <= self.bytes.len() as u64 && index.chunk_length > 0 => {
                Ok((start as usize, end as usize))
            }
            _ => Err(RecordError::Corrupt {
                path: self.path.clone(),
                detail: format!(
                    "its index puts a chunk of {} bytes at offset {start}, outside the file's {} bytes",
                    index.chunk_length,
                    self.bytes.len()
                ),
            }),
        }
    }

    /// Checks that `topic` holds `sample`.
    fn expect(&self, topic: &str, sample: SampleType) -> Result<(), RecordError> {
        let c = self.channel(topic)?;
        if c.sample != Some(sample) {
            return Err(RecordError::WrongType {
                topic: topic.to_owned(),
                found: if c.schema.is_empty() {
                    "no schema".to_owned()
                } else {
                    c.schema.clone()
                },
                wanted: sample.type_name().to_owned(),
            });
        }
        Ok(())
    }

    /// Every sample of `topic`, in the order written.
    pub fn samples<T: Layout>(&self, topic: &str) -> Result<Vec<Logged<T>>, RecordError> {
        self.expect(topic, T::SAMPLE)?;
        let mut out = Vec::new();
        self.for_each_message(topic, |index, m| {
            let sample = decode::<T>(m.data).map_err(|source| RecordError::Sample {
                topic: topic.to_owned(),
                index,
                source,
            })?;
            out.push(Logged {
                log_ns: m.log_ns,
                publish_ns: m.publish_ns,
                sample,
            });
            Ok(())
        })?;
        Ok(out)
    }

    /// Calls `f` with every frame of `topic`, in the order written.
    pub fn frames(
        &self,
        topic: &str,
        mut f: impl FnMut(FrameMessage<'_>) -> Result<(), RecordError>,
    ) -> Result<(), RecordError> {
        self.expect(topic, SampleType::Frame)?;
        self.for_each_message(topic, |index, m| {
            let (header, pixels) =
                decode_prefix::<FrameHeader>(m.data).map_err(|source| RecordError::Sample {
                    topic: topic.to_owned(),
                    index,
                    source,
                })?;
            let expected = if header.valid == 0 {
                0
            } else {
                header.stride as usize * header.height as usize
            };
            if !pixels.is_empty() && pixels.len() != expected {
                return Err(RecordError::Pixels {
                    topic: topic.to_owned(),
                    index,
                    expected,
                    found: pixels.len(),
                });
            }
            f(FrameMessage {
                log_ns: m.log_ns,
                publish_ns: m.publish_ns,
                header,
                pixels: (!pixels.is_empty()).then_some(pixels),
            })
        })
    }

    /// The recorder's gaps, with their log times (none if it missed nothing).
    pub fn gaps(&self) -> Result<Vec<(u64, Gap)>, RecordError> {
        if self.channel(GAPS_TOPIC).is_err() {
            return Ok(Vec::new());
        }
        let mut out = Vec::new();
        self.for_each_message(GAPS_TOPIC, |_, m| {
            let gap = serde_json::from_slice::<Gap>(m.data).map_err(|e| RecordError::Corrupt {
                path: self.path.clone(),
                detail: format!("a message on {GAPS_TOPIC}: {e}"),
            })?;
            out.push((m.log_ns, gap));
            Ok(())
        })?;
        Ok(out)
    }
}
