//! JSON-over-MCAP logs: what every simulator records, in a form Foxglove opens.
//!
//! Messages are JSON with a JSON Schema per channel (the encoding Foxglove's well-known schemas
//! use), zstd-compressed in chunks. Writing is atomic: messages go to a temporary file with a
//! random name beside `<path>` ([`crate::stage::create_atomic`]), and [`JsonMcapWriter::finish`]
//! fsyncs and renames it over `<path>` only once the summary is written, so a crash never leaves a
//! half-written file under the final name (and never destroys an older one), and concurrent
//! writers never mix.
//!
//! Reading ([`scan`]) never trusts what it has not checked: every record's length is bounded by
//! the file before anything is allocated; a chunk is decompressed into at most the size it
//! declares (itself bounded by the file size), its CRC checked, and its records parsed, before
//! any of its messages is handed out; metadata records carry their own checksum; the data
//! section's CRC, the summary's CRC and the summary's message counts are checked against what was
//! read. The first damage ends reading: a reader gets every message before it (salvage, a
//! [`Salvaged`] with the damage and its byte offset) or an error (strict).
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

    /// Writes `value` as JSON under the key `json` of metadata record `name`, with its CRC-32
    /// under `crc32` (how every excavo log stores the config it was recorded with; the MCAP
    /// format has no checksum of its own for metadata outside chunks); [`Scan::json_metadata`]
    /// reads it back and checks it.
    pub fn write_json_metadata<T: Serialize>(&mut self, name: &str, value: &T) -> Result<()> {
        let json = serde_json::to_string(value).map_err(|source| Error::BadMessage {
            topic: name.into(),
            index: 0,
            source,
        })?;
        let crc = format!("{:08x}", crc32fast::hash(json.as_bytes()));
        self.write_metadata(
            name,
            BTreeMap::from([("json".to_string(), json), ("crc32".to_string(), crc)]),
        )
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

/// A value read from a log, and the damage that ended reading early, if any.
///
/// `value` holds exactly what came before `damage` (salvage); [`Salvaged::whole`] is the strict
/// reading.
#[derive(Debug)]
pub struct Salvaged<T> {
    /// Everything read before the damage (all of it when `damage` is `None`).
    pub value: T,
    /// What was wrong, and where ([`Error::DamagedLog`] with its byte offset).
    pub damage: Option<Error>,
}

impl<T> Salvaged<T> {
    /// The same salvage with its value transformed.
    pub fn map<U>(self, f: impl FnOnce(T) -> U) -> Salvaged<U> {
        Salvaged { value: f(self.value), damage: self.damage }
    }

    /// The value if the log was whole, else the damage.
    pub fn whole(self) -> Result<T> {
        match self.damage {
            None => Ok(self.value),
            Some(damage) => Err(damage),
        }
    }
}

/// One message read from a validated chunk (or a plain data-section record).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawMessage {
    /// Its channel.
    pub channel: u16,
    /// Log time (ns).
    pub log_time: u64,
    /// Byte offset of the record holding it (its chunk, for chunked messages).
    pub offset: u64,
    /// Where its payload lies: `None` in the file, `Some(i)` in the `i`-th decompressed chunk.
    chunk: Option<usize>,
    /// The payload's byte range there.
    range: (usize, usize),
}

/// One metadata record.
#[derive(Clone, Debug, PartialEq)]
pub struct MetadataRecord {
    /// Its name.
    pub name: String,
    /// Its entries.
    pub entries: BTreeMap<String, String>,
    /// Byte offset of the record.
    pub offset: u64,
}

/// Everything a log holds up to its first damage.
#[derive(Debug)]
pub struct Scan<'a> {
    file: &'a [u8],
    /// The decompressed chunks the messages' payloads lie in.
    chunks: Vec<Vec<u8>>,
    /// Messages in file order.
    pub messages: Vec<RawMessage>,
    /// Metadata records in file order.
    pub metadata: Vec<MetadataRecord>,
    /// Channel topics by id.
    topics: BTreeMap<u16, String>,
    /// The first damage, if any.
    pub damage: Option<Error>,
}

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Largest decompressed chunk accepted, as a multiple of the file size (zstd's best ratio on our
/// JSON is far below it; a corrupt size field must not allocate gigabytes).
const MAX_INFLATION: u64 = 4096;

fn damage(offset: u64, reason: impl Into<String>) -> Error {
    Error::DamagedLog { offset, reason: reason.into() }
}

/// Bounds-checked little-endian reading of a record body.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0 }
    }

    fn take(&mut self, n: u64) -> Option<&'a [u8]> {
        let n = usize::try_from(n).ok()?;
        let end = self.pos.checked_add(n)?;
        let out = self.bytes.get(self.pos..end)?;
        self.pos = end;
        Some(out)
    }

    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.take(2)?.try_into().ok()?))
    }

    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }

    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }

    fn string(&mut self) -> Option<&'a str> {
        let n = self.u32()?;
        std::str::from_utf8(self.take(u64::from(n))?).ok()
    }

    fn bytes_u32(&mut self) -> Option<&'a [u8]> {
        let n = self.u32()?;
        self.take(u64::from(n))
    }

    fn bytes_u64(&mut self) -> Option<&'a [u8]> {
        let n = self.u64()?;
        self.take(n)
    }

    fn string_map(&mut self) -> Option<BTreeMap<String, String>> {
        let mut inner = Cursor::new(self.bytes_u32()?);
        let mut map = BTreeMap::new();
        while inner.pos < inner.bytes.len() {
            let k = inner.string()?.to_string();
            let v = inner.string()?.to_string();
            map.insert(k, v);
        }
        Some(map)
    }

    fn done(&self) -> bool {
        self.pos == self.bytes.len()
    }
}

/// The records of a byte range: `(offset within it, opcode, body)` (the body starts 9 bytes after
/// the offset), or the damage at the first record whose header or length does not fit.
fn records(
    bytes: &[u8],
    base: u64,
) -> impl Iterator<Item = std::result::Result<(u64, u8, &[u8]), Error>> {
    let mut pos = 0usize;
    std::iter::from_fn(move || {
        if pos >= bytes.len() {
            return None;
        }
        let at = base + pos as u64;
        let mut c = Cursor::new(bytes.get(pos..)?);
        let item = match (c.take(1).and_then(|op| op.first().copied()), c.u64()) {
            (Some(op), Some(len)) => match c.take(len) {
                Some(body) => {
                    pos += 9 + body.len();
                    Ok((at, op, body))
                }
                None => Err(damage(at, format!("record length {len} runs past the end"))),
            },
            _ => Err(damage(at, "truncated record header")),
        };
        if item.is_err() {
            pos = bytes.len();
        }
        Some(item)
    })
}

/// Reads a log up to its first damage; an error only when `bytes` is not MCAP at all.
pub fn scan(bytes: &[u8]) -> Result<Scan<'_>> {
    if bytes.get(..MAGIC.len()) != Some(MAGIC.as_slice()) {
        return Err(damage(0, "not an MCAP file (no magic)"));
    }
    let mut scan = Scan {
        file: bytes,
        chunks: Vec::new(),
        messages: Vec::new(),
        metadata: Vec::new(),
        topics: BTreeMap::new(),
        damage: None,
    };
    if let Err(e) = scan_records(bytes, &mut scan) {
        scan.damage = Some(e);
    }
    Ok(scan)
}

fn scan_records(bytes: &[u8], scan: &mut Scan<'_>) -> Result<()> {
    let file_len = bytes.len() as u64;
    let data = bytes.get(MAGIC.len()..).unwrap_or_default();
    let mut saw_footer = false;
    let mut summary_messages: Option<u64> = None;
    for item in records(data, MAGIC.len() as u64) {
        let (at, op, body) = item?;
        let bad = |what: &str| damage(at, format!("malformed {what} record"));
        match op {
            0x01 => {} // header
            0x03..=0x05 => scan_plain(op, body, at, scan)?,
            0x06 => scan_chunk(body, at, file_len, scan)?,
            0x07 | 0x08 | 0x0A | 0x0D | 0x0E | 0x09 => {} // indexes and attachments
            0x0B => {
                let mut c = Cursor::new(body);
                summary_messages = Some(c.u64().ok_or_else(|| bad("statistics"))?);
            }
            0x0C => {
                let mut c = Cursor::new(body);
                let name = c.string().ok_or_else(|| bad("metadata"))?.to_string();
                let entries = c.string_map().ok_or_else(|| bad("metadata"))?;
                if !c.done() {
                    return Err(bad("metadata"));
                }
                scan.metadata.push(MetadataRecord { name, entries, offset: at });
            }
            0x0F => {
                let crc = Cursor::new(body).u32().ok_or_else(|| bad("data end"))?;
                let covered = bytes.get(..at as usize).unwrap_or_default();
                if crc != 0 && crc32fast::hash(covered) != crc {
                    return Err(damage(at, "the data section's CRC does not match"));
                }
            }
            0x02 => {
                let mut c = Cursor::new(body);
                let (start, _, crc) = match (c.u64(), c.u64(), c.u32()) {
                    (Some(a), Some(b), Some(crc)) => (a, b, crc),
                    _ => return Err(bad("footer")),
                };
                let from = if start == 0 { at } else { start };
                let to = at + 9 + 16; // opcode, length, summary_start, summary_offset_start
                let covered = bytes.get(from as usize..to as usize).ok_or_else(|| {
                    damage(at, format!("summary start {start} is outside the file"))
                })?;
                if crc != 0 && crc32fast::hash(covered) != crc {
                    return Err(damage(from, "the summary section's CRC does not match"));
                }
                saw_footer = true;
                let end = at as usize + 9 + body.len();
                if bytes.get(end..) != Some(MAGIC.as_slice()) {
                    return Err(damage(at, "no closing magic after the footer"));
                }
                break;
            }
            other => return Err(damage(at, format!("unknown record opcode 0x{other:02x}"))),
        }
    }
    if !saw_footer {
        return Err(damage(file_len, "the file ends before its footer (truncated)"));
    }
    if let Some(n) = summary_messages
        && n != scan.messages.len() as u64
    {
        return Err(damage(
            file_len,
            format!("the summary counts {n} messages, the file holds {}", scan.messages.len()),
        ));
    }
    Ok(())
}

/// A schema, channel or message record outside a chunk (`at` is its offset in the file).
fn scan_plain(op: u8, body: &[u8], at: u64, scan: &mut Scan<'_>) -> Result<()> {
    let mut pending = Vec::new();
    parse_inner(op, body, at, at as usize + 9, &mut scan.topics, &mut pending)?;
    scan.messages.extend(pending.into_iter().map(|(channel, log_time, range)| RawMessage {
        channel,
        log_time,
        offset: at,
        chunk: None,
        range,
    }));
    Ok(())
}

/// Parses one schema/channel/message record whose body starts at `start` in its buffer; a
/// message becomes `(channel, log_time, payload range)`.
fn parse_inner(
    op: u8,
    body: &[u8],
    at: u64,
    start: usize,
    topics: &mut BTreeMap<u16, String>,
    out: &mut Vec<(u16, u64, (usize, usize))>,
) -> Result<()> {
    let mut c = Cursor::new(body);
    let bad = |what: &str| damage(at, format!("malformed {what} record"));
    match op {
        0x03 => {
            let ok = c.u16().is_some()
                && c.string().is_some()
                && c.string().is_some()
                && c.bytes_u32().is_some();
            if !ok || !c.done() {
                return Err(bad("schema"));
            }
        }
        0x04 => {
            let id = c.u16().ok_or_else(|| bad("channel"))?;
            c.u16().ok_or_else(|| bad("channel"))?;
            let topic = c.string().ok_or_else(|| bad("channel"))?.to_string();
            c.string().ok_or_else(|| bad("channel"))?;
            c.string_map().ok_or_else(|| bad("channel"))?;
            if !c.done() {
                return Err(bad("channel"));
            }
            topics.insert(id, topic);
        }
        0x05 => {
            let id = c.u16().ok_or_else(|| bad("message"))?;
            c.u32().ok_or_else(|| bad("message"))?;
            let log_time = c.u64().ok_or_else(|| bad("message"))?;
            c.u64().ok_or_else(|| bad("message"))?;
            if !topics.contains_key(&id) {
                return Err(damage(at, format!("message on unknown channel {id}")));
            }
            out.push((id, log_time, (start + c.pos, start + body.len())));
        }
        0x07 => {} // message indexes never sit inside chunks, but skipping one is harmless
        other => return Err(damage(at, format!("record opcode 0x{other:02x} inside a chunk"))),
    }
    Ok(())
}

/// Validates a chunk whole (sizes, decompression, CRC, every inner record) before any of its
/// messages is added.
fn scan_chunk(body: &[u8], at: u64, file_len: u64, scan: &mut Scan<'_>) -> Result<()> {
    let mut c = Cursor::new(body);
    let bad = |reason: String| damage(at, reason);
    let header = (c.u64(), c.u64(), c.u64(), c.u32(), c.string(), c.bytes_u64());
    let (Some(_), Some(_), Some(size), Some(crc), Some(compression), Some(compressed)) = header
    else {
        return Err(bad("malformed chunk record".into()));
    };
    if !c.done() {
        return Err(bad("trailing bytes after the chunk's records".into()));
    }
    let limit = file_len.saturating_mul(MAX_INFLATION);
    if size > limit {
        return Err(bad(format!("chunk declares {size} bytes uncompressed, more than {limit}")));
    }
    let inflated: Vec<u8> = match compression {
        "" => compressed.to_vec(),
        "zstd" => zstd::bulk::decompress(compressed, size as usize)
            .map_err(|e| bad(format!("zstd: {e}")))?,
        other => return Err(bad(format!("unsupported chunk compression `{other}`"))),
    };
    if inflated.len() as u64 != size {
        return Err(bad(format!("chunk holds {} bytes, declares {size}", inflated.len())));
    }
    if crc != 0 && crc32fast::hash(&inflated) != crc {
        return Err(bad("the chunk's CRC does not match".into()));
    }
    let mut topics = scan.topics.clone();
    let mut messages = Vec::new();
    for item in records(&inflated, 0) {
        let (pos, op, body) = item.map_err(|e| match e {
            Error::DamagedLog { reason, .. } => bad(format!("inside the chunk: {reason}")),
            other => other,
        })?;
        parse_inner(op, body, at, pos as usize + 9, &mut topics, &mut messages)?;
    }
    // Everything checked: only now do the chunk's channels and messages count.
    scan.topics = topics;
    let chunk = Some(scan.chunks.len());
    scan.chunks.push(inflated);
    scan.messages.extend(messages.into_iter().map(|(channel, log_time, range)| RawMessage {
        channel,
        log_time,
        offset: at,
        chunk,
        range,
    }));
    Ok(())
}

impl Scan<'_> {
    /// A message's payload.
    pub fn data(&self, m: &RawMessage) -> &[u8] {
        let buffer = match m.chunk {
            Some(i) => self.chunks.get(i).map(Vec::as_slice).unwrap_or_default(),
            None => self.file,
        };
        buffer.get(m.range.0..m.range.1).unwrap_or_default()
    }

    /// A message's topic.
    pub fn topic(&self, m: &RawMessage) -> &str {
        self.topics.get(&m.channel).map(String::as_str).unwrap_or_default()
    }

    /// Decodes every message on `topic` as `T`, in file order, as `(log_time_ns, position, value)`
    /// (`position`: the message's index among all the log's messages); a message that does not
    /// decode is damage at its record's offset, and reading stops there. Also returns the position
    /// reading stopped at (the number of messages when whole).
    pub fn decode<T: DeserializeOwned>(&self, topic: &str) -> (Salvaged<Messages<T>>, u64) {
        let mut out = Vec::new();
        let channels: Vec<u16> =
            self.topics.iter().filter(|(_, t)| t.as_str() == topic).map(|(id, _)| *id).collect();
        let on_topic =
            self.messages.iter().enumerate().filter(|(_, m)| channels.contains(&m.channel));
        for (index, (position, m)) in on_topic.enumerate() {
            match serde_json::from_slice(self.data(m)) {
                Ok(value) => out.push((m.log_time, position as u64, value)),
                Err(e) => {
                    let reason = format!("message {index} on `{topic}` does not decode: {e}");
                    let damage = Some(damage(m.offset, reason));
                    return (Salvaged { value: out, damage }, position as u64);
                }
            }
        }
        let damage = self.damage.as_ref().map(copy_damage);
        (Salvaged { value: out, damage }, self.messages.len() as u64)
    }

    /// Whether the log declares `topic` (before any damage).
    pub fn has_topic(&self, topic: &str) -> bool {
        self.topics.values().any(|t| t == topic)
    }

    /// The JSON value of metadata record `name` ([`JsonMcapWriter::write_json_metadata`]):
    /// `Ok(None)` when the log has no such record (before any damage); an error when the record
    /// is there but its checksum does not match or it does not decode.
    pub fn json_metadata<T: DeserializeOwned>(&self, name: &str) -> Result<Option<T>> {
        let Some(record) = self.metadata.iter().find(|m| m.name == name) else { return Ok(None) };
        let at = record.offset;
        let json = record
            .entries
            .get("json")
            .ok_or_else(|| damage(at, format!("metadata `{name}` has no `json` entry")))?;
        let crc = record
            .entries
            .get("crc32")
            .ok_or_else(|| damage(at, format!("metadata `{name}` has no checksum")))?;
        if *crc != format!("{:08x}", crc32fast::hash(json.as_bytes())) {
            return Err(damage(at, format!("metadata `{name}` does not match its checksum")));
        }
        serde_json::from_str(json).map(Some).map_err(|source| Error::BadMessage {
            topic: name.into(),
            index: 0,
            source,
        })
    }
}

/// Reads one kind of log: several topics and a metadata record, with one cutoff for all.
///
/// Each topic is decoded up to the scan's damage or its first undecodable message, and the
/// earliest of these positions becomes the cutoff every topic's messages are held to
/// ([`LogReader::finish`]), so the value never mixes messages from after the damage with ones
/// from before. A damaged metadata record is reported but cuts no messages.
pub struct LogReader<'a> {
    scan: Scan<'a>,
    cutoff: u64,
    damage: Option<Error>,
}

/// Messages of one topic: `(log_time_ns, position in the log, value)`.
pub type Messages<T> = Vec<(u64, u64, T)>;

impl<'a> LogReader<'a> {
    /// Scans `bytes` (an error only when it is not MCAP at all).
    pub fn new(bytes: &'a [u8]) -> Result<Self> {
        let scan = scan(bytes)?;
        let damage = scan.damage.as_ref().map(copy_damage);
        let cutoff = scan.messages.len() as u64;
        Ok(Self { scan, cutoff, damage })
    }

    /// The messages of `topic`; a topic a whole log does not declare is [`Error::MissingTopic`]
    /// (declared but empty is an empty list).
    pub fn topic<T: DeserializeOwned>(&mut self, topic: &str) -> Result<Messages<T>> {
        if self.damage.is_none() && !self.scan.has_topic(topic) {
            return Err(Error::MissingTopic { topic: topic.to_string() });
        }
        let (read, stop) = self.scan.decode::<T>(topic);
        self.cutoff = self.cutoff.min(stop);
        self.damage = first_damage(self.damage.take(), read.damage);
        Ok(read.value)
    }

    /// The byte offset of the record holding the message at `position` (for damage reports).
    pub fn offset_of(&self, position: u64) -> u64 {
        usize::try_from(position)
            .ok()
            .and_then(|p| self.scan.messages.get(p))
            .map_or(0, |m| m.offset)
    }

    /// The JSON metadata record `name` (None when absent, or damaged: then reported).
    pub fn metadata<M: DeserializeOwned>(&mut self, name: &str) -> Option<M> {
        match self.scan.json_metadata::<M>(name) {
            Ok(m) => m,
            Err(e) => {
                self.damage = first_damage(self.damage.take(), Some(e));
                None
            }
        }
    }

    /// Builds the value from the messages before the cutoff (`keep(position)` tells which).
    pub fn finish<V>(self, build: impl FnOnce(&dyn Fn(u64) -> bool) -> V) -> Salvaged<V> {
        let cutoff = self.cutoff;
        Salvaged { value: build(&|position| position < cutoff), damage: self.damage }
    }
}

/// The values of `messages` before the cutoff.
pub fn before<T>(messages: Messages<T>, keep: &dyn Fn(u64) -> bool) -> Vec<T> {
    messages.into_iter().filter(|(_, position, _)| keep(*position)).map(|(_, _, v)| v).collect()
}

/// A copy of a damage error (errors are not `Clone`; damage is only offset and reason).
pub(crate) fn copy_damage(e: &Error) -> Error {
    match e {
        Error::DamagedLog { offset, reason } => damage(*offset, reason.clone()),
        other => damage(0, other.to_string()),
    }
}

/// The earliest of two damages.
pub(crate) fn first_damage(a: Option<Error>, b: Option<Error>) -> Option<Error> {
    let offset = |e: &Error| match e {
        Error::DamagedLog { offset, .. } => *offset,
        _ => 0,
    };
    match (a, b) {
        (Some(a), Some(b)) => Some(if offset(&b) < offset(&a) { b } else { a }),
        (a, b) => a.or(b),
    }
}

/// Reads a whole file into memory, mapping the I/O error to [`Error::Io`] with the path.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}
