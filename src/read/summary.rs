//! A file's own account of itself — the statistics and chunk indexes of its summary section —
//! read from the end of the file with every length checked, and held against what a walk
//! over the data section saw ([`Tally`]). A verdict of "verified" needs both to agree
//! (ARCHITECTURE.md, "Verdicts").

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};

use super::walker::Tally;

/// Footer record (opcode, length, summary start, summary offset start, CRC) and end magic.
const FOOTER_BYTES: u64 = 1 + 8 + 8 + 8 + 4;
/// Largest summary section accepted: ours are a few kilobytes per simulated minute.
pub(crate) const MAX_SUMMARY_BYTES: u64 = 64 << 20;

/// What the summary section says the data section holds.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FileSummary {
    /// Where the summary section starts (just past the data-end record).
    pub summary_start: u64,
    /// Statistics: all messages.
    pub message_count: u64,
    /// Statistics: messages per channel id.
    pub channel_message_counts: BTreeMap<u16, u64>,
    /// Statistics: chunks.
    pub chunk_count: u32,
    /// The chunk indexes' chunk offsets, in file order.
    pub chunk_offsets: Vec<u64>,
    /// Statistics: the first and last message log times.
    pub message_time_range: (u64, u64),
    /// The chunk indexes, in file order: where each chunk lies and the log times it spans,
    /// which is what a reader of a time window seeks by.
    pub chunks: Vec<ChunkEntry>,
    /// The schemas the summary repeats (`repeat_schemas`), by id: a reader that seeks into
    /// the middle of the file has not passed the chunk that first declared them.
    pub schemas: BTreeMap<u16, SchemaEntry>,
    /// The channels the summary repeats, by id.
    pub channels: BTreeMap<u16, ChannelEntry>,
}

/// One chunk index record.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChunkEntry {
    /// Offset of the chunk record from the start of the file.
    pub offset: u64,
    /// Length of the chunk record, its opcode and length field included.
    pub length: u64,
    /// Earliest message log time in the chunk.
    pub start_time: u64,
    /// Latest message log time in the chunk.
    pub end_time: u64,
}

/// A schema record of the summary section.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SchemaEntry {
    /// The schema's name (`mm.v1.PidOutput`, `foxglove.FrameTransforms`).
    pub name: String,
    /// Its encoding (`protobuf`: `data` is a FileDescriptorSet).
    pub encoding: String,
    /// The schema itself.
    pub data: Vec<u8>,
}

/// A channel record of the summary section.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ChannelEntry {
    /// Its topic.
    pub topic: String,
    /// The schema id its messages follow.
    pub schema_id: u16,
    /// Its message encoding.
    pub message_encoding: String,
}

/// Reads the summary section of a finished file. `Ok(Err(why))` is a file whose end does not
/// hold a readable summary; the outer error is IO.
pub fn read<R: Read + Seek>(source: &mut R) -> std::io::Result<Result<FileSummary, String>> {
    let len = source.seek(SeekFrom::End(0))?;
    let magic = mcap::MAGIC.len() as u64;
    if len < 2 * magic + FOOTER_BYTES {
        return Ok(Err(format!("{len} bytes is too short for a footer")));
    }
    let footer_at = len - magic - FOOTER_BYTES;
    source.seek(SeekFrom::Start(footer_at))?;
    let mut footer = [0u8; (FOOTER_BYTES + 8) as usize];
    source.read_exact(&mut footer)?;
    let u64_at = |b: &[u8], i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
    if footer[0] != mcap::records::op::FOOTER || u64_at(&footer, 1) != 20 || footer[29..] != *mcap::MAGIC {
        return Ok(Err(format!("no footer record at byte {footer_at}")));
    }
    let summary_start = u64_at(&footer, 9);
    let stored_crc = u32::from_le_bytes(footer[25..29].try_into().expect("4 bytes"));
    if summary_start == 0 {
        return Ok(Err("the footer records no summary section".into()));
    }
    if summary_start < magic || summary_start > footer_at || footer_at - summary_start > MAX_SUMMARY_BYTES {
        return Ok(Err(format!(
            "the footer puts the summary section at byte {summary_start}, outside the file's {len} bytes"
        )));
    }
    source.seek(SeekFrom::Start(summary_start))?;
    let mut bytes = vec![0u8; (footer_at - summary_start) as usize];
    source.read_exact(&mut bytes)?;
    if stored_crc != 0 {
        let mut hasher = crc32fast::Hasher::new();
        hasher.update(&bytes);
        hasher.update(&footer[..25]);
        let computed = hasher.finalize();
        if computed != stored_crc {
            return Ok(Err(format!(
                "the summary section's CRC is {computed:#010x}, the footer says {stored_crc:#010x}"
            )));
        }
    }
    Ok(parse(&bytes, summary_start))
}

fn parse(bytes: &[u8], summary_start: u64) -> Result<FileSummary, String> {
    let mut summary = FileSummary {
        summary_start,
        ..Default::default()
    };
    let mut statistics = false;
    let mut i = 0usize;
    while i < bytes.len() {
        let at = summary_start + i as u64;
        let head = bytes
            .get(i..i + 9)
            .ok_or_else(|| format!("the summary record at byte {at} is cut short"))?;
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let body = usize::try_from(len)
            .ok()
            .and_then(|l| bytes.get(i + 9..(i + 9).checked_add(l)?))
            .ok_or_else(|| format!("the summary record at byte {at} claims {len} bytes"))?;
        match mcap::parse_record(head[0], body) {
            Ok(mcap::records::Record::Statistics(s)) => {
                statistics = true;
                summary.message_count = s.message_count;
                summary.chunk_count = s.chunk_count;
                summary.channel_message_counts = s.channel_message_counts;
                summary.message_time_range = (s.message_start_time, s.message_end_time);
            }
            Ok(mcap::records::Record::ChunkIndex(c)) => {
                summary.chunk_offsets.push(c.chunk_start_offset);
                summary.chunks.push(ChunkEntry {
                    offset: c.chunk_start_offset,
                    length: c.chunk_length,
                    start_time: c.message_start_time,
                    end_time: c.message_end_time,
                });
            }
            Ok(mcap::records::Record::Schema { header, data }) => {
                summary.schemas.insert(
                    header.id,
                    SchemaEntry {
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    },
                );
            }
            Ok(mcap::records::Record::Channel(c)) => {
                summary.channels.insert(
                    c.id,
                    ChannelEntry {
                        topic: c.topic,
                        schema_id: c.schema_id,
                        message_encoding: c.message_encoding,
                    },
                );
            }
            Ok(_) => {}
            Err(e) => return Err(format!("the summary record at byte {at} is corrupt: {e}")),
        }
        i += 9 + body.len();
    }
    if !statistics {
        return Err("the summary section has no statistics record".into());
    }
    Ok(summary)
}

/// Where the data section a walk saw differs from the summary's account of it; empty when
/// they agree on the data-end record and its CRC, the chunks and every channel's count.
pub(crate) fn disagreements(tally: &Tally, summary: &FileSummary) -> Vec<String> {
    let mut out = Vec::new();
    match tally.data_end {
        None => out.push("the data section has no data-end record before the summary".into()),
        Some(end) => {
            if end.stored_crc != 0 && end.stored_crc != end.computed_crc {
                out.push(format!(
                    "the data section's CRC is {:#010x}, its data-end record says {:#010x}",
                    end.computed_crc, end.stored_crc
                ));
            }
            if end.end_offset != summary.summary_start {
                out.push(format!(
                    "the data section ends at byte {}, the summary section starts at byte {}",
                    end.end_offset, summary.summary_start
                ));
            }
        }
    }
    if tally.chunk_offsets != summary.chunk_offsets {
        let first = tally
            .chunk_offsets
            .iter()
            .zip(&summary.chunk_offsets)
            .position(|(a, b)| a != b);
        out.push(match first {
            Some(k) => format!(
                "chunk {} is at byte {}, the chunk index puts it at byte {}",
                k + 1,
                tally.chunk_offsets[k],
                summary.chunk_offsets[k]
            ),
            None => format!(
                "the data section holds {} chunks, the chunk index lists {}",
                tally.chunk_offsets.len(),
                summary.chunk_offsets.len()
            ),
        });
    } else if tally.chunk_offsets.len() as u64 != u64::from(summary.chunk_count) {
        out.push(format!(
            "the data section holds {} chunks, the statistics count {}",
            tally.chunk_offsets.len(),
            summary.chunk_count
        ));
    }
    let seen: u64 = tally.messages.values().sum();
    if seen != summary.message_count {
        out.push(format!(
            "the data section holds {seen} messages, the statistics count {}",
            summary.message_count
        ));
    }
    let channels: std::collections::BTreeSet<u16> = tally
        .messages
        .keys()
        .chain(summary.channel_message_counts.keys())
        .copied()
        .collect();
    for id in channels {
        let (a, b) = (
            tally.messages.get(&id).copied().unwrap_or(0),
            summary.channel_message_counts.get(&id).copied().unwrap_or(0),
        );
        if a != b {
            let topic = tally
                .topics
                .get(&id)
                .map_or_else(|| format!("channel {id}"), Clone::clone);
            out.push(format!(
                "{topic}: the data section holds {a} messages, the statistics count {b}"
            ));
        }
    }
    out
}
