//! A streaming walk over an MCAP file's data section: one record at a time from any reader,
//! chunks unpacked one at a time, every length checked against what is actually there and
//! every chunk CRC verified. It stops at the first damage and says what and where
//! ([`Damage`]); what came before has already been handed over.
//!
//! The `mcap` crate's `MessageStream` is not used here because a corrupt length inside a chunk
//! makes it reserve an impossible buffer and panic.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};

/// Largest sane expansion of a chunk. Ours expand about 1.5×; a header claiming more than this
/// is corrupt, and decompressing it would ask for an absurd allocation.
pub const MAX_CHUNK_EXPANSION: u64 = 4096;
/// Largest record or uncompressed chunk accepted. mm's writer closes a chunk at 16 MiB (one
/// simulated second is about 0.6 MiB); a larger claim is damage or a bomb, and refusing it
/// keeps every reader's memory bounded.
pub(crate) const MAX_CHUNK_BYTES: u64 = 64 << 20;

/// Where and why a file stops being readable before its data section ends properly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Damage {
    /// The file ends between records, without a data-end record.
    NoDataEnd {
        /// Byte offset of the end.
        offset: u64,
    },
    /// The file ends inside a record's 9-byte opcode and length.
    CutInRecordHeader {
        /// Byte offset of the record.
        offset: u64,
    },
    /// The file ends inside a record's body.
    CutInRecord {
        /// Byte offset of the record.
        offset: u64,
    },
    /// A record claims more bytes than `MAX_CHUNK_BYTES`.
    RecordTooLong {
        /// Byte offset of the record.
        offset: u64,
        /// The length it claims.
        length: u64,
    },
    /// A record outside chunks that does not parse.
    CorruptRecord {
        /// Byte offset of the record.
        offset: u64,
        /// What the parser said.
        reason: String,
    },
    /// A chunk that cannot be unpacked.
    CorruptChunk {
        /// Byte offset of the chunk record.
        offset: u64,
        /// What is wrong with it.
        reason: ChunkDamage,
    },
}

/// What is wrong with a chunk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChunkDamage {
    /// Its header claims an implausible uncompressed size.
    ClaimsTooMuch {
        /// The size it claims.
        claimed: u64,
    },
    /// zstd failed to decompress it.
    Zstd(String),
    /// LZ4 failed to decompress it.
    Lz4(String),
    /// A compression this reader does not know.
    UnsupportedCompression(String),
    /// It decompressed to another size than it claims.
    SizeMismatch {
        /// The size it has.
        actual: u64,
        /// The size it claims.
        claimed: u64,
    },
    /// Its uncompressed CRC does not match.
    BadCrc {
        /// The CRC its header holds.
        saved: u32,
        /// The CRC of its bytes.
        calculated: u32,
    },
    /// A record header inside it runs past its end.
    HeaderPastEnd,
    /// A record inside it runs past its end.
    RecordPastEnd,
    /// A record inside it does not parse.
    Record(String),
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Damage::NoDataEnd { offset } => {
                write!(f, "the file ends at byte {offset} without a data-end record")
            }
            Damage::CutInRecordHeader { offset } => {
                write!(f, "the file ends in a record header at byte {offset}")
            }
            Damage::CutInRecord { offset } => {
                write!(f, "the file ends in the middle of the record at byte {offset}")
            }
            Damage::RecordTooLong { offset, length } => {
                write!(f, "the record at byte {offset} claims {length} bytes")
            }
            Damage::CorruptRecord { offset, reason } => {
                write!(f, "the record at byte {offset} is corrupt: {reason}")
            }
            Damage::CorruptChunk { offset, reason } => {
                write!(f, "the chunk at byte {offset} is corrupt: {reason}")
            }
        }
    }
}

impl std::fmt::Display for ChunkDamage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ChunkDamage::ClaimsTooMuch { claimed } => write!(f, "it claims {claimed} bytes uncompressed"),
            ChunkDamage::Zstd(e) => write!(f, "zstd: {e}"),
            ChunkDamage::Lz4(e) => write!(f, "lz4: {e}"),
            ChunkDamage::UnsupportedCompression(c) => write!(f, "unsupported compression `{c}`"),
            ChunkDamage::SizeMismatch { actual, claimed } => {
                write!(f, "{actual} bytes uncompressed where it claims {claimed}")
            }
            ChunkDamage::BadCrc { .. } => f.write_str("CRC mismatch"),
            ChunkDamage::HeaderPastEnd => f.write_str("a record header runs past the chunk"),
            ChunkDamage::RecordPastEnd => f.write_str("a record runs past the chunk"),
            ChunkDamage::Record(e) => f.write_str(e),
        }
    }
}

impl std::error::Error for Damage {}

/// What a record callback tells the walk.
pub type Walk = std::ops::ControlFlow<()>;

/// Receives (topic, log_time, data) of each message; `Break` stops the walk.
pub type OnMessage<'a> = dyn FnMut(&str, u64, &[u8]) -> Result<Walk> + 'a;

/// What a walk saw of the file's structure, to hold against the file's own summary
/// (`super::summary`): a walk that reached the data-end record has seen every chunk.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Tally {
    /// Messages per channel id.
    pub messages: BTreeMap<u16, u64>,
    /// Topics by channel id, as the channel records name them.
    pub topics: BTreeMap<u16, String>,
    /// Start offsets of the chunk records, in file order.
    pub chunk_offsets: Vec<u64>,
    /// The data-end record, when the walk reached it.
    pub data_end: Option<DataEnd>,
}

/// The data-end record and the CRC it vouches for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataEnd {
    /// The offset just past it, where the summary section starts.
    pub end_offset: u64,
    /// The data section CRC it stores (0: not computed by the writer).
    pub stored_crc: u32,
    /// The CRC of every byte before it, magic included (the MCAP spec's data section CRC).
    pub computed_crc: u32,
}

/// Calls `on_message(topic, log_time, data)` for every message in file order, until it
/// breaks. Returns where and why the file stops being readable, if it does.
pub fn scan(source: &mut impl Read, path: &Path, on_message: &mut OnMessage<'_>) -> Result<Option<Damage>> {
    scan_tallied(source, path, on_message, &mut Tally::default())
}

/// [`scan`], noting the file's structure in `tally` as it goes.
pub fn scan_tallied(
    source: &mut impl Read,
    path: &Path,
    on_message: &mut OnMessage<'_>,
    tally: &mut Tally,
) -> Result<Option<Damage>> {
    let mut by_topic = ByTopic::default();
    let damage = records_tallied(
        source,
        path,
        &mut |record| by_topic.record(record, on_message),
        true,
        tally,
    )?;
    tally.topics = by_topic.topics;
    Ok(damage)
}

/// Hands a walk's messages on by topic, named by the channel records seen so far.
#[derive(Debug, Default)]
pub(crate) struct ByTopic {
    /// Topics by channel id.
    pub(crate) topics: BTreeMap<u16, String>,
}

impl ByTopic {
    /// Notes a channel, or calls `on_message(topic, log_time, data)` for a message of a known
    /// channel.
    pub(crate) fn record(
        &mut self,
        record: mcap::records::Record<'_>,
        on_message: &mut OnMessage<'_>,
    ) -> Result<Walk> {
        match record {
            mcap::records::Record::Channel(c) => {
                self.topics.insert(c.id, c.topic);
            }
            mcap::records::Record::Message { header, data } => {
                if let Some(topic) = self.topics.get(&header.channel_id) {
                    return on_message(topic, header.log_time, &data);
                }
            }
            _ => {}
        }
        Ok(Walk::Continue(()))
    }
}

/// Walks the data section's records one at a time, unpacking chunks when `unpack_chunks`,
/// and hands each to `each` until it breaks or the data section ends. Returns the damage
/// that ended the walk early, if any. Only one chunk is ever in memory. IO errors are
/// [`Error::Io`]; a file that does not start with the MCAP magic is [`Error::Invalid`].
pub fn records(
    source: &mut impl Read,
    path: &Path,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<Walk>,
    unpack_chunks: bool,
) -> Result<Option<Damage>> {
    records_tallied(source, path, each, unpack_chunks, &mut Tally::default())
}

/// Walks the chunks of a finished file that `wanted` picks, seeking to each through the
/// summary's chunk index, so that a window's cost follows its length rather than the file's
/// (issue 23). The summary's schema and channel records come first, as `each` would have seen
/// them from the start of the file. Each chunk is checked as [`records`] checks it (CRC,
/// sizes, record layouts); its damage ends the walk.
pub fn records_in_chunks<R: Read + std::io::Seek>(
    source: &mut R,
    path: &Path,
    summary: &super::summary::FileSummary,
    wanted: &dyn Fn(&super::summary::ChunkEntry) -> bool,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<Walk>,
) -> Result<Option<Damage>> {
    use std::borrow::Cow;
    for (&id, s) in &summary.schemas {
        let header = mcap::records::SchemaHeader {
            id,
            name: s.name.clone(),
            encoding: s.encoding.clone(),
        };
        if each(mcap::records::Record::Schema {
            header,
            data: Cow::Borrowed(&s.data),
        })?
        .is_break()
        {
            return Ok(None);
        }
    }
    for (&id, c) in &summary.channels {
        let channel = mcap::records::Channel {
            id,
            schema_id: c.schema_id,
            topic: c.topic.clone(),
            message_encoding: c.message_encoding.clone(),
            metadata: BTreeMap::new(),
        };
        if each(mcap::records::Record::Channel(channel))?.is_break() {
            return Ok(None);
        }
    }
    let mut body = Vec::new();
    for chunk in summary.chunks.iter().filter(|c| wanted(c)) {
        match chunk_records(source, path, chunk, &mut body, each)? {
            Ok(flow) if flow.is_break() => return Ok(None),
            Ok(_) => {}
            Err(damage) => return Ok(Some(damage)),
        }
    }
    Ok(None)
}

/// The records of one chunk the summary's index points at (read into `body`), checked as
/// [`records`] checks them; the chunk's damage is the inner error.
pub(crate) fn chunk_records<R: Read + std::io::Seek>(
    source: &mut R,
    path: &Path,
    chunk: &super::summary::ChunkEntry,
    body: &mut Vec<u8>,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<Walk>,
) -> Result<Result<Walk, Damage>> {
    source
        .seek(std::io::SeekFrom::Start(chunk.offset))
        .map_err(|e| Error::io(path, e))?;
    let op = match read_record(source, body, chunk.offset).map_err(|e| Error::io(path, e))? {
        Ok(op) => op,
        Err(damage) => return Ok(Err(damage)),
    };
    let at = chunk.offset;
    let not_a_chunk = || Damage::CorruptRecord {
        offset: at,
        reason: "the chunk index points at a record that is not a chunk".into(),
    };
    if op != mcap::records::op::CHUNK {
        return Ok(Err(not_a_chunk()));
    }
    let Ok(mcap::records::Record::Chunk { header, data }) = parse_checked(op, body) else {
        return Ok(Err(not_a_chunk()));
    };
    Ok(unpack_chunk(&header, &data, each)?.map_err(|reason| Damage::CorruptChunk { offset: at, reason }))
}

/// A reader that hashes what passes through it (the data section CRC).
struct Hashing<'r, R> {
    inner: &'r mut R,
    hasher: crc32fast::Hasher,
}

impl<R: Read> Read for Hashing<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
}

/// [`records`], noting chunks, messages and the data-end record in `tally`.
pub(crate) fn records_tallied(
    source: &mut impl Read,
    path: &Path,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<Walk>,
    unpack_chunks: bool,
    tally: &mut Tally,
) -> Result<Option<Damage>> {
    let mut source = Hashing {
        inner: source,
        hasher: crc32fast::Hasher::new(),
    };
    let source = &mut source;
    let mut magic = [0u8; 8];
    if source.read_exact(&mut magic).is_err() || magic != *mcap::MAGIC {
        return Err(Error::invalid(
            path,
            "file",
            "not an MCAP file (no MCAP magic at the start)",
        ));
    }
    let mut offset = 8u64;
    let mut body = Vec::new();
    loop {
        let at = offset;
        let before = source.hasher.clone();
        let op = match read_record(source, &mut body, at).map_err(|e| Error::io(path, e))? {
            Ok(op) => op,
            Err(damage) => return Ok(Some(damage)),
        };
        offset += 9 + body.len() as u64;
        if op == mcap::records::op::DATA_END {
            tally.data_end = Some(DataEnd {
                end_offset: offset,
                stored_crc: body
                    .get(..4)
                    .map_or(0, |b| u32::from_le_bytes(b.try_into().expect("4 bytes"))),
                computed_crc: before.finalize(),
            });
            return Ok(None);
        }
        if op == mcap::records::op::FOOTER {
            // A footer where the data section should go on: the summary check says so.
            return Ok(None);
        }
        if op == mcap::records::op::CHUNK {
            tally.chunk_offsets.push(at);
        }
        let record = match parse_checked(op, &body) {
            Ok(r) => r,
            Err(reason) => return Ok(Some(Damage::CorruptRecord { offset: at, reason })),
        };
        let flow = match record {
            mcap::records::Record::Chunk { header, data } if unpack_chunks => {
                let mut counted = |r: mcap::records::Record<'_>| {
                    if let mcap::records::Record::Message { header, .. } = &r {
                        *tally.messages.entry(header.channel_id).or_default() += 1;
                    }
                    each(r)
                };
                match unpack_chunk(&header, &data, &mut counted)? {
                    Ok(flow) => flow,
                    Err(reason) => return Ok(Some(Damage::CorruptChunk { offset: at, reason })),
                }
            }
            other => {
                if let mcap::records::Record::Message { header, .. } = &other {
                    *tally.messages.entry(header.channel_id).or_default() += 1;
                }
                each(other)?
            }
        };
        if flow.is_break() {
            return Ok(None);
        }
    }
}

/// A piece of the data section for its CRC: bytes the skim hashed, or a chunk record (by
/// its place in the summary's chunk index) that a worker hashes as it reads it.
#[derive(Debug, Clone)]
pub(crate) enum Piece {
    /// Bytes hashed here.
    Hashed(crc32fast::Hasher),
    /// The k-th chunk of the index.
    Chunk(usize),
}

/// The CRC a chunk record contributes to the data section's: its opcode, length and body.
pub(crate) fn chunk_record_crc(body: &[u8]) -> crc32fast::Hasher {
    let mut h = crc32fast::Hasher::new();
    h.update(&[mcap::records::op::CHUNK]);
    h.update(&(body.len() as u64).to_le_bytes());
    h.update(body);
    h
}

/// [`records_tallied`] without unpacking or even reading the chunks: their bodies are
/// skipped by seeking, so the walk costs what the file's other records cost. What a full walk
/// notes in `tally` it notes too, but messages only outside chunks, and the data section's CRC
/// as `pieces`, for [`Piece`]s of chunks hashed by whoever reads them; the data-end record's
/// computed CRC is left for the caller to fill in from them.
pub(crate) fn skim<R: Read + std::io::Seek>(
    source: &mut R,
    path: &Path,
    tally: &mut Tally,
    pieces: &mut Vec<Piece>,
) -> Result<Option<Damage>> {
    let io = |e| Error::io(path, e);
    let file_bytes = source.seek(std::io::SeekFrom::End(0)).map_err(io)?;
    source.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
    let mut hasher = crc32fast::Hasher::new();
    let mut magic = [0u8; 8];
    if source.read_exact(&mut magic).is_err() || magic != *mcap::MAGIC {
        return Err(Error::invalid(
            path,
            "file",
            "not an MCAP file (no MCAP magic at the start)",
        ));
    }
    hasher.update(&magic);
    let mut offset = 8u64;
    let mut body = Vec::new();
    loop {
        let at = offset;
        let (op, length) = match read_head(source, at).map_err(io)? {
            Ok(head) => head,
            Err(damage) => return Ok(Some(damage)),
        };
        if op == mcap::records::op::CHUNK {
            if at + 9 + length > file_bytes {
                return Ok(Some(Damage::CutInRecord { offset: at }));
            }
            tally.chunk_offsets.push(at);
            pieces.push(Piece::Hashed(std::mem::take(&mut hasher)));
            pieces.push(Piece::Chunk(tally.chunk_offsets.len() - 1));
            offset += 9 + length;
            source.seek(std::io::SeekFrom::Start(offset)).map_err(io)?;
            continue;
        }
        body.clear();
        let got = source.take(length).read_to_end(&mut body).map_err(io)?;
        if got as u64 != length {
            return Ok(Some(Damage::CutInRecord { offset: at }));
        }
        offset += 9 + length;
        if op == mcap::records::op::DATA_END {
            pieces.push(Piece::Hashed(hasher));
            tally.data_end = Some(DataEnd {
                end_offset: offset,
                stored_crc: body
                    .get(..4)
                    .map_or(0, |b| u32::from_le_bytes(b.try_into().expect("4 bytes"))),
                computed_crc: 0,
            });
            return Ok(None);
        }
        hasher.update(&[op]);
        hasher.update(&length.to_le_bytes());
        hasher.update(&body);
        if op == mcap::records::op::FOOTER {
            return Ok(None);
        }
        match parse_checked(op, &body) {
            Ok(mcap::records::Record::Message { header, .. }) => {
                *tally.messages.entry(header.channel_id).or_default() += 1;
            }
            Ok(_) => {}
            Err(reason) => return Ok(Some(Damage::CorruptRecord { offset: at, reason })),
        }
    }
}

/// Reads one record's opcode and body into `body`. The outer error is IO; the inner one the
/// file's damage at `at`.
fn read_record(source: &mut impl Read, body: &mut Vec<u8>, at: u64) -> std::io::Result<Result<u8, Damage>> {
    let (op, length) = match read_head(source, at)? {
        Ok(head) => head,
        Err(damage) => return Ok(Err(damage)),
    };
    // Grown as the bytes arrive, so a length the file does not back costs what the file
    // holds, not what it claims.
    body.clear();
    let got = source.take(length).read_to_end(body)?;
    if got as u64 != length {
        return Ok(Err(Damage::CutInRecord { offset: at }));
    }
    Ok(Ok(op))
}

/// Reads one record's opcode and length, checked against the largest record accepted. The
/// outer error is IO; the inner one the file's damage at `at`.
fn read_head(source: &mut impl Read, at: u64) -> std::io::Result<Result<(u8, u64), Damage>> {
    let mut head = [0u8; 9];
    match read_fully(source, &mut head)? {
        0 => return Ok(Err(Damage::NoDataEnd { offset: at })),
        9 => {}
        _ => return Ok(Err(Damage::CutInRecordHeader { offset: at })),
    }
    let length = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
    if length > MAX_CHUNK_BYTES {
        return Ok(Err(Damage::RecordTooLong { offset: at, length }));
    }
    Ok(Ok((head[0], length)))
}

/// Decompresses one chunk, checks it, and hands its records to `each`.
fn unpack_chunk(
    header: &mcap::records::ChunkHeader,
    data: &[u8],
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<Walk>,
) -> Result<Result<Walk, ChunkDamage>> {
    let claimed = header.uncompressed_size;
    if claimed > MAX_CHUNK_BYTES || claimed > (data.len() as u64).saturating_mul(MAX_CHUNK_EXPANSION) {
        return Ok(Err(ChunkDamage::ClaimsTooMuch { claimed }));
    }
    let owned;
    let inner: &[u8] = match header.compression.as_str() {
        "" => data,
        "zstd" => match zstd::bulk::decompress(data, claimed as usize) {
            Ok(d) => {
                owned = d;
                &owned
            }
            Err(e) => return Ok(Err(ChunkDamage::Zstd(e.to_string()))),
        },
        // LZ4's frame format, as `mcap compress` and other writers use it: read up to one
        // byte past the claimed size, so a frame that inflates further is caught by the size
        // check below rather than decompressed whole.
        "lz4" => {
            let mut frame = lz4_flex::frame::FrameDecoder::new(data).take(claimed + 1);
            let mut d = Vec::with_capacity(claimed as usize);
            match frame.read_to_end(&mut d) {
                Ok(_) => {
                    owned = d;
                    &owned
                }
                Err(e) => return Ok(Err(ChunkDamage::Lz4(e.to_string()))),
            }
        }
        other => return Ok(Err(ChunkDamage::UnsupportedCompression(other.to_string()))),
    };
    if inner.len() as u64 != claimed {
        return Ok(Err(ChunkDamage::SizeMismatch {
            actual: inner.len() as u64,
            claimed,
        }));
    }
    if header.uncompressed_crc != 0 {
        let calculated = crc32fast::hash(inner);
        if calculated != header.uncompressed_crc {
            return Ok(Err(ChunkDamage::BadCrc {
                saved: header.uncompressed_crc,
                calculated,
            }));
        }
    }
    let mut i = 0usize;
    while i < inner.len() {
        let Some(h) = inner.get(i..i + 9) else {
            return Ok(Err(ChunkDamage::HeaderPastEnd));
        };
        let len = u64::from_le_bytes(h[1..9].try_into().expect("8 bytes"));
        let start = i + 9;
        let Some(b) = usize::try_from(len)
            .ok()
            .and_then(|l| inner.get(start..start.checked_add(l)?))
        else {
            return Ok(Err(ChunkDamage::RecordPastEnd));
        };
        i = start + b.len();
        match parse_checked(h[0], b) {
            Ok(r) => {
                if each(r)?.is_break() {
                    return Ok(Ok(Walk::Break(())));
                }
            }
            Err(e) => return Ok(Err(ChunkDamage::Record(e))),
        }
    }
    Ok(Ok(Walk::Continue(())))
}

/// Parses the records mm reads (schemas, channels, messages, chunks, metadata) once their
/// length fields fit their body; every other record is handed over unparsed. `mcap`'s parser
/// allocates what a length field claims before it reads the bytes, so a 2^31-byte string
/// claimed inside a 1 KB record would be a 2 GB allocation (found by `fuzz/` mcap_read).
fn parse_checked(op: u8, body: &[u8]) -> std::result::Result<mcap::records::Record<'_>, String> {
    use mcap::records::op;
    // The layouts of the MCAP spec: `s` a u32-length string or byte array, `m` a u32-length
    // map of strings, `S` a u64-length byte array, digits fixed-width fields.
    let layout: &[Field] = match op {
        op::SCHEMA => &[Field::Fixed(2), Field::Bytes32, Field::Bytes32, Field::Bytes32],
        op::CHANNEL => &[Field::Fixed(4), Field::Bytes32, Field::Bytes32, Field::Map],
        op::MESSAGE => &[Field::Fixed(22)],
        op::CHUNK => &[Field::Fixed(28), Field::Bytes32, Field::Bytes64],
        op::METADATA => &[Field::Bytes32, Field::Map],
        _ => {
            return Ok(mcap::records::Record::Unknown {
                opcode: op,
                data: std::borrow::Cow::Borrowed(body),
            })
        }
    };
    let mut at = 0usize;
    for field in layout {
        at = field.skip(body, at).ok_or_else(|| {
            format!(
                "record {op:#04x}: a length field claims more than the record's {} bytes",
                body.len()
            )
        })?;
    }
    mcap::parse_record(op, body).map_err(|e| e.to_string())
}

/// One field of a record layout, for [`parse_checked`].
enum Field {
    Fixed(usize),
    Bytes32,
    Bytes64,
    Map,
}

impl Field {
    /// The offset after this field at `at`, or `None` when it claims more than is there.
    fn skip(&self, body: &[u8], at: usize) -> Option<usize> {
        let len_at = |width: usize| -> Option<usize> {
            let b = body.get(at..at.checked_add(width)?)?;
            let mut v = [0u8; 8];
            v[..width].copy_from_slice(b);
            usize::try_from(u64::from_le_bytes(v)).ok()
        };
        let end = |width: usize| -> Option<usize> {
            let n = len_at(width)?;
            let end = at.checked_add(width)?.checked_add(n)?;
            (end <= body.len()).then_some(end)
        };
        match self {
            Field::Fixed(n) => {
                let end = at.checked_add(*n)?;
                (end <= body.len()).then_some(end)
            }
            Field::Bytes32 => end(4),
            Field::Bytes64 => end(8),
            Field::Map => {
                let map_end = end(4)?;
                // Every key and value inside the map fits the map.
                let mut i = at + 4;
                while i < map_end {
                    for _ in 0..2 {
                        let n =
                            usize::try_from(u32::from_le_bytes(body.get(i..i + 4)?.try_into().ok()?)).ok()?;
                        i = i.checked_add(4)?.checked_add(n)?;
                        if i > map_end {
                            return None;
                        }
                    }
                }
                Some(map_end)
            }
        }
    }
}

/// `read_exact` that reports how much it got instead of failing at end of file.
fn read_fully(source: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match source.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    //! The walker on files built here record by record (the MCAP spec's layouts), so each
    //! kind of damage can be placed exactly.
    use super::*;

    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![op];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn string(s: &str) -> Vec<u8> {
        let mut b = (s.len() as u32).to_le_bytes().to_vec();
        b.extend_from_slice(s.as_bytes());
        b
    }

    fn header() -> Vec<u8> {
        record(mcap::records::op::HEADER, &[string(""), string("test")].concat())
    }

    fn channel(id: u16, topic: &str) -> Vec<u8> {
        let body = [
            id.to_le_bytes().to_vec(),
            0u16.to_le_bytes().to_vec(),
            string(topic),
            string("protobuf"),
            0u32.to_le_bytes().to_vec(),
        ]
        .concat();
        record(mcap::records::op::CHANNEL, &body)
    }

    fn message(channel: u16, log_time: u64, data: &[u8]) -> Vec<u8> {
        let body = [
            channel.to_le_bytes().to_vec(),
            0u32.to_le_bytes().to_vec(),
            log_time.to_le_bytes().to_vec(),
            log_time.to_le_bytes().to_vec(),
            data.to_vec(),
        ]
        .concat();
        record(mcap::records::op::MESSAGE, &body)
    }

    /// An uncompressed chunk of `inner` records; `crc` as stored (0 = not checked).
    fn chunk(inner: &[u8], crc: u32, claimed_size: u64) -> Vec<u8> {
        let body = [
            1u64.to_le_bytes().to_vec(),
            2u64.to_le_bytes().to_vec(),
            claimed_size.to_le_bytes().to_vec(),
            crc.to_le_bytes().to_vec(),
            string(""),
            (inner.len() as u64).to_le_bytes().to_vec(),
            inner.to_vec(),
        ]
        .concat();
        record(mcap::records::op::CHUNK, &body)
    }

    fn data_end() -> Vec<u8> {
        record(mcap::records::op::DATA_END, &0u32.to_le_bytes())
    }

    fn inner_records() -> Vec<u8> {
        [channel(1, "/a"), message(1, 10, b"one"), message(1, 20, b"two")].concat()
    }

    fn good_chunk() -> Vec<u8> {
        let inner = inner_records();
        chunk(&inner, crc32fast::hash(&inner), inner.len() as u64)
    }

    fn file(parts: &[Vec<u8>]) -> Vec<u8> {
        let mut f = mcap::MAGIC.to_vec();
        for p in parts {
            f.extend_from_slice(p);
        }
        f
    }

    /// A message as the walk handed it over: (topic, log_time, data).
    type Seen = (String, u64, Vec<u8>);

    /// The messages seen and the damage found.
    fn walk(bytes: &[u8]) -> (Vec<Seen>, Option<Damage>) {
        let mut seen = Vec::new();
        let damage = scan(
            &mut std::io::Cursor::new(bytes),
            Path::new("t.mcap"),
            &mut |t, time, d| {
                seen.push((t.to_string(), time, d.to_vec()));
                Ok(Walk::Continue(()))
            },
        )
        .expect("no IO error on a cursor");
        (seen, damage)
    }

    #[test]
    fn a_good_file_yields_every_message_in_order() {
        let bytes = file(&[header(), good_chunk(), good_chunk(), data_end()]);
        let (seen, damage) = walk(&bytes);
        assert_eq!(damage, None);
        let times: Vec<u64> = seen.iter().map(|m| m.1).collect();
        assert_eq!(times, [10, 20, 10, 20]);
        assert_eq!(seen[1], ("/a".to_string(), 20, b"two".to_vec()));
    }

    #[test]
    fn a_break_stops_the_walk_without_damage() {
        let bytes = file(&[header(), good_chunk(), good_chunk(), data_end()]);
        let mut n = 0;
        let damage = scan(
            &mut std::io::Cursor::new(&bytes),
            Path::new("t"),
            &mut |_, _, _| {
                n += 1;
                Ok(if n == 3 {
                    Walk::Break(())
                } else {
                    Walk::Continue(())
                })
            },
        )
        .unwrap();
        assert_eq!((n, damage), (3, None));
    }

    #[test]
    fn a_short_file_keeps_what_came_before_and_says_where_it_ends() {
        let first = file(&[header(), good_chunk()]);
        let whole = file(&[header(), good_chunk(), good_chunk(), data_end()]);
        let offset = first.len() as u64;
        let cuts = [
            // Between records: no data-end.
            (first.len(), Damage::NoDataEnd { offset }),
            // Inside the second chunk's 9-byte header, and inside its body.
            (first.len() + 4, Damage::CutInRecordHeader { offset }),
            (first.len() + 20, Damage::CutInRecord { offset }),
        ];
        for (cut, expected) in cuts {
            let (seen, damage) = walk(&whole[..cut]);
            assert_eq!(seen.len(), 2, "the first chunk's messages survive a cut at {cut}");
            assert_eq!(damage, Some(expected));
        }
    }

    #[test]
    fn a_bad_crc_is_named_with_both_values() {
        let inner = inner_records();
        let good = crc32fast::hash(&inner);
        let bytes = file(&[header(), chunk(&inner, good ^ 1, inner.len() as u64), data_end()]);
        let at = header().len() as u64 + 8;
        let (seen, damage) = walk(&bytes);
        assert!(
            seen.is_empty(),
            "nothing of a chunk with a bad CRC is handed over"
        );
        assert_eq!(
            damage,
            Some(Damage::CorruptChunk {
                offset: at,
                reason: ChunkDamage::BadCrc {
                    saved: good ^ 1,
                    calculated: good
                }
            })
        );
        assert_eq!(
            damage.unwrap().to_string(),
            format!("the chunk at byte {at} is corrupt: CRC mismatch")
        );
    }

    #[test]
    fn lying_lengths_are_damage_not_allocations_or_panics() {
        let at = header().len() as u64 + 8;
        // A record that claims 2^40 bytes.
        let mut huge = good_chunk();
        huge[1..9].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let (_, damage) = walk(&file(&[header(), huge]));
        assert_eq!(
            damage,
            Some(Damage::RecordTooLong {
                offset: at,
                length: 1 << 40
            })
        );
        // A chunk that claims far more uncompressed bytes than it could expand to.
        let inner = inner_records();
        let claims = (inner.len() as u64) * MAX_CHUNK_EXPANSION * 2;
        let (_, damage) = walk(&file(&[header(), chunk(&inner, 0, claims), data_end()]));
        assert_eq!(
            damage,
            Some(Damage::CorruptChunk {
                offset: at,
                reason: ChunkDamage::ClaimsTooMuch { claimed: claims }
            })
        );
        // An inner record whose length runs past the chunk (CRC off, so only lengths guard).
        let mut inner = inner_records();
        let last = inner.len() - message(1, 20, b"two").len();
        inner[last + 1..last + 9].copy_from_slice(&1000u64.to_le_bytes());
        let (seen, damage) = walk(&file(&[
            header(),
            chunk(&inner, 0, inner.len() as u64),
            data_end(),
        ]));
        assert_eq!(seen.len(), 1, "the records before the lie are handed over");
        assert_eq!(
            damage,
            Some(Damage::CorruptChunk {
                offset: at,
                reason: ChunkDamage::RecordPastEnd
            })
        );
        // A chunk whose stated size disagrees with its records.
        let inner = inner_records();
        let (_, damage) = walk(&file(&[
            header(),
            chunk(&inner, 0, inner.len() as u64 - 1),
            data_end(),
        ]));
        assert_eq!(
            damage,
            Some(Damage::CorruptChunk {
                offset: at,
                reason: ChunkDamage::SizeMismatch {
                    actual: inner.len() as u64,
                    claimed: inner.len() as u64 - 1
                }
            })
        );
    }

    #[test]
    fn a_length_field_past_its_record_is_damage_not_an_allocation() {
        // A metadata record whose name claims 2^31 bytes (the fuzz finding's shape), and a
        // channel whose metadata map holds a key that claims more than the map.
        let mut name = (1u32 << 31).to_le_bytes().to_vec();
        name.extend_from_slice(b"mm");
        let bytes = file(&[header(), record(mcap::records::op::METADATA, &name), data_end()]);
        let (_, damage) = walk(&bytes);
        assert!(
            matches!(&damage, Some(Damage::CorruptRecord { reason, .. }) if reason.contains("claims more")),
            "{damage:?}"
        );
        let mut map = 8u32.to_le_bytes().to_vec();
        map.extend_from_slice(&1000u32.to_le_bytes());
        map.extend_from_slice(b"abcd");
        let body = [
            1u16.to_le_bytes().to_vec(),
            0u16.to_le_bytes().to_vec(),
            string("/a"),
            string("protobuf"),
            map,
        ]
        .concat();
        let inner = record(mcap::records::op::CHANNEL, &body);
        let bytes = file(&[
            header(),
            chunk(&inner, crc32fast::hash(&inner), inner.len() as u64),
            data_end(),
        ]);
        let (_, damage) = walk(&bytes);
        assert!(
            matches!(&damage, Some(Damage::CorruptChunk { reason: ChunkDamage::Record(r), .. }) if r.contains("claims more")),
            "{damage:?}"
        );
        // The good file still walks.
        assert_eq!(walk(&file(&[header(), good_chunk(), data_end()])).1, None);
    }

    #[test]
    fn not_mcap_is_an_error() {
        let err = scan(
            &mut std::io::Cursor::new(b"hello world, not mcap"),
            Path::new("x.txt"),
            &mut |_, _, _| Ok(Walk::Continue(())),
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "x.txt: file: not an MCAP file (no MCAP magic at the start)"
        );
    }
}
