//! What a reader may say of a file it walked: whole, cut short at its tail, or damaged before
//! its end (ARCHITECTURE.md "Verdicts"). `mm-replay` adds its own checks (controller coverage,
//! step order) on top; `mm-analyze` uses this as its verdict.

use std::io::{Read, Seek};
use std::path::Path;

use super::walker::{scan_tallied, Damage, OnMessage, Tally};
use crate::error::{Error, Result};

/// How much of a file a walk could trust.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Integrity {
    /// The walk read the whole data section, and the file's own summary (statistics, channel
    /// message counts, chunk indexes, data section CRC) agrees with what it saw.
    Whole,
    /// The file ends early but cleanly, as a crash leaves it: what is there was read; the text
    /// says where it stops.
    CutShort(String),
    /// Something before the end is wrong: each text names the place.
    Damaged(Vec<String>),
}

impl Integrity {
    /// The documented exit code for a reader's verdict: 0 whole, 1 damaged, 3 cut short
    /// (README "Exit codes"; the codes `mm-replay` uses for the same cases).
    pub fn exit_code(&self) -> u8 {
        match self {
            Integrity::Whole => 0,
            Integrity::Damaged(_) => 1,
            Integrity::CutShort(_) => 3,
        }
    }
}

/// Whether the walk's end is the crash case: a file without its end magic whose walk ends where
/// the bytes do (or in the placeholder header of the chunk a crash left open). Anything else
/// that stops a walk is damage before the end.
pub(crate) fn tail_cut(damage: Option<&Damage>, ends_with_magic: bool) -> bool {
    !ends_with_magic
        && matches!(
            damage,
            None | Some(
                Damage::NoDataEnd { .. }
                    | Damage::CutInRecordHeader { .. }
                    | Damage::CutInRecord { .. }
                    | Damage::RecordTooLong { .. }
            )
        )
}

/// The verdict on a walk that saw all it could: `damage` is where it stopped, if early;
/// `summary` the disagreements with the file's summary (`None` when there is none to read,
/// `Err` when it cannot be read).
pub(crate) fn assess(
    damage: Option<&Damage>,
    ends_with_magic: bool,
    summary: Option<std::result::Result<Vec<String>, String>>,
) -> Integrity {
    if tail_cut(damage, ends_with_magic) {
        return Integrity::CutShort(match damage {
            Some(d) => d.to_string(),
            None => "the file ends inside its summary section (no footer); every message was read".into(),
        });
    }
    if let Some(d) = damage {
        return Integrity::Damaged(vec![format!("the file is damaged before its end: {d}")]);
    }
    match summary {
        Some(Ok(problems)) if problems.is_empty() => Integrity::Whole,
        Some(Ok(problems)) => Integrity::Damaged(problems),
        Some(Err(why)) => Integrity::Damaged(vec![format!("the file's summary cannot be read: {why}")]),
        // Only a file without its end magic has no summary, and that is a tail cut above.
        None => Integrity::Whole,
    }
}

/// Walks every message as [`super::scan`] does, then reads the summary that follows the data
/// section and holds the walk against it.
pub fn scan_assessed<R: Read + Seek>(
    source: &mut R,
    path: &Path,
    ends_with_magic: bool,
    on_message: &mut OnMessage<'_>,
) -> Result<Integrity> {
    let mut tally = Tally::default();
    let damage = scan_tallied(source, path, on_message, &mut tally)?;
    let summary = if ends_with_magic && damage.is_none() {
        let read = super::summary::read(source).map_err(|e| Error::io(path, e))?;
        Some(read.map(|s| super::summary::disagreements(&tally, &s)))
    } else {
        None
    };
    Ok(assess(damage.as_ref(), ends_with_magic, summary))
}

/// Hands every record of the file to `each` as [`super::records`] does with chunks unpacked,
/// then holds the walk against the summary as [`scan_assessed`] does. Returns the verdict and
/// the chunks the walk saw.
pub fn records_assessed<R: Read + Seek>(
    source: &mut R,
    path: &Path,
    ends_with_magic: bool,
    each: &mut dyn FnMut(mcap::records::Record<'_>) -> Result<super::Walk>,
) -> Result<(Integrity, usize)> {
    let mut tally = Tally::default();
    let damage = super::walker::records_tallied(source, path, each, true, &mut tally)?;
    let summary = if ends_with_magic && damage.is_none() {
        let read = super::summary::read(source).map_err(|e| Error::io(path, e))?;
        Some(read.map(|s| super::summary::disagreements(&tally, &s)))
    } else {
        None
    };
    let chunks = tally.chunk_offsets.len();
    Ok((assess(damage.as_ref(), ends_with_magic, summary), chunks))
}
