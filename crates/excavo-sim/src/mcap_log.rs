//! JSON-over-MCAP logs: what every simulator records, in a form Foxglove opens.
//!
//! Messages are JSON with a JSON Schema per channel (the encoding Foxglove's well-known schemas
//! use), zstd-compressed in chunks. Writing is atomic: messages go to a temporary file with a
//! random name beside `<path>` ([`crate::stage::create_atomic`]), and [`JsonMcapWriter::finish`]
//! fsyncs and renames it over `<path>` only once the summary is written, so a crash never leaves a
//! half-written file under the final name (and never destroys an older one), and concurrent
//! writers never mix. The
//! reader returns every message before any damage together with the damage itself.
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic, clippy::indexing_slicing)]

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use atomic_write_file::AtomicWriteFile;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::{Error, Result};

/// A channel of a [`JsonMcapWriter`], returned by [`JsonMcapWriter::add_topic`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopicId(u16);

/// Writes JSON messages to an MCAP file atomically (see the module docs).
pub struct JsonMcapWriter {
    writer: mcap::Writer<BufWriter<AtomicWriteFile>>,
    final_path: PathBuf,
    sequence: u32,
    buffer: Vec<u8>,
}

impl JsonMcapWriter {
    /// Starts a log that will appear at `path` when [`finish`](Self::finish) succeeds.
    pub fn create(path: &Path) -> Result<Self> {
        let final_path = path.to_path_buf();
        let file = crate::stage::create_atomic(path)?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(256 * 1024))
            .profile("")
            .library(concat!("excavo-sim ", env!("CARGO_PKG_VERSION")));
        let writer = options
            .create(BufWriter::new(file))
            .map_err(|source| Error::Mcap { context: "starting the log".into(), source })?;
        Ok(Self { writer, final_path, sequence: 0, buffer: Vec::with_capacity(512) })
    }

    /// Adds a channel `topic` whose messages follow `json_schema` (a JSON Schema document).
    pub fn add_topic(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<TopicId> {
        let context = || format!("adding topic `{topic}`");
        let schema = self
            .writer
            .add_schema(schema_name, "jsonschema", json_schema.as_bytes())
            .map_err(|source| Error::Mcap { context: context(), source })?;
        let channel = self
            .writer
            .add_channel(schema, topic, "json", &BTreeMap::new())
            .map_err(|source| Error::Mcap { context: context(), source })?;
        Ok(TopicId(channel))
    }

    /// Writes one message stamped `log_time_ns` (simulation time, nanoseconds).
    pub fn write<T: Serialize>(
        &mut self,
        topic: TopicId,
        log_time_ns: u64,
        message: &T,
    ) -> Result<()> {
        self.buffer.clear();
        serde_json::to_writer(&mut self.buffer, message).map_err(|source| Error::BadMessage {
            topic: format!("channel {}", topic.0),
            index: self.sequence as usize,
            source,
        })?;
        let header = mcap::records::MessageHeader {
            channel_id: topic.0,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, &self.buffer)
            .map_err(|source| Error::Mcap { context: "writing a message".into(), source })
    }

    /// Writes a metadata record (string key-value pairs), e.g. the resolved config.
    pub fn write_metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        let metadata = mcap::records::Metadata { name: name.to_string(), metadata: entries };
        self.writer
            .write_metadata(&metadata)
            .map_err(|source| Error::Mcap { context: format!("writing metadata `{name}`"), source })
    }

    /// Writes `value` as JSON under the key `json` of metadata record `name` (how every excavo
    /// log stores the config it was recorded with); [`read_json_metadata`] reads it back.
    pub fn write_json_metadata<T: Serialize>(&mut self, name: &str, value: &T) -> Result<()> {
        let json = serde_json::to_string(value).map_err(|source| Error::BadMessage {
            topic: name.into(),
            index: 0,
            source,
        })?;
        self.write_metadata(name, BTreeMap::from([("json".to_string(), json)]))
    }

    /// Writes the summary, flushes, and renames the finished file into place.
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .map_err(|source| Error::Mcap { context: "finishing the log".into(), source })?;
        let path = &self.final_path;
        let mut file = self.writer.into_inner();
        file.flush().map_err(|source| Error::Io { path: path.clone(), source })?;
        let file = file
            .into_inner()
            .map_err(|err| Error::Io { path: path.clone(), source: err.into_error() })?;
        file.commit().map_err(|source| Error::Io { path: path.clone(), source })
    }
}

/// The messages of one topic read from a log, and the damage that stopped reading, if any.
#[derive(Debug)]
pub struct TopicMessages<T> {
    /// `(log_time_ns, message)` in file order, everything before any damage.
    pub messages: Vec<(u64, T)>,
    /// Why reading stopped early ([`Error::DamagedLog`]), or `None` when the file was whole.
    pub damage: Option<Error>,
}

/// Reads every message on `topic`, decoding each as `T`; see [`TopicMessages`].
///
/// A file that is not MCAP at all is an error; damage after the start keeps what came before it.
/// A message that is not valid JSON for `T` is an error ([`Error::BadMessage`]).
pub fn read_topic<T: DeserializeOwned>(bytes: &[u8], topic: &str) -> Result<TopicMessages<T>> {
    // Chunk CRCs are checked so that a corrupt chunk is damage, not silently wrong messages.
    let options = mcap::read::Options::ValidateChunkCrcs.into();
    let stream = mcap::MessageStream::new_with_options(bytes, options)
        .map_err(|source| Error::DamagedLog { messages_read: 0, source })?;
    let mut messages = Vec::new();
    let mut damage = None;
    let mut messages_read = 0;
    let mut topic_seen = false;
    for item in stream {
        match item {
            Ok(message) => {
                messages_read += 1;
                if message.channel.topic != topic {
                    continue;
                }
                topic_seen = true;
                let value: T = serde_json::from_slice(&message.data).map_err(|source| {
                    Error::BadMessage { topic: topic.to_string(), index: messages.len(), source }
                })?;
                messages.push((message.log_time, value));
            }
            Err(source) => {
                damage = Some(Error::DamagedLog { messages_read, source });
                break;
            }
        }
    }
    if !topic_seen && damage.is_none() {
        return Err(Error::MissingTopic { topic: topic.to_string() });
    }
    Ok(TopicMessages { messages, damage })
}

/// Reads the metadata record `name` from a whole (undamaged) log.
pub fn read_metadata(bytes: &[u8], name: &str) -> Result<Option<BTreeMap<String, String>>> {
    let summary = mcap::Summary::read(bytes)
        .map_err(|source| Error::DamagedLog { messages_read: 0, source })?;
    let Some(summary) = summary else { return Ok(None) };
    for index in &summary.metadata_indexes {
        if index.name == name {
            let metadata = mcap::read::metadata(bytes, index)
                .map_err(|source| Error::DamagedLog { messages_read: 0, source })?;
            return Ok(Some(metadata.metadata));
        }
    }
    Ok(None)
}

/// Reads the JSON written by [`JsonMcapWriter::write_json_metadata`] under `name`; `None` if the
/// record (or its `json` key) is missing.
pub fn read_json_metadata<T: DeserializeOwned>(bytes: &[u8], name: &str) -> Result<Option<T>> {
    let Some(entries) = read_metadata(bytes, name)? else { return Ok(None) };
    let Some(json) = entries.get("json") else { return Ok(None) };
    serde_json::from_str(json).map(Some).map_err(|source| Error::BadMessage {
        topic: name.into(),
        index: 0,
        source,
    })
}

/// Reads a whole file into memory, mapping the I/O error to [`Error::Io`] with the path.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}
