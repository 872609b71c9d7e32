//! Reading mm files, shared by every tool that reads them (replay, analysis, regress): the
//! streaming chunk walker (`walker`) and the scenario and rule bases a recording carries
//! ([`load_embedded`]). Damage is a typed [`Damage`], turned into text only by reports.

pub(crate) mod integrity;
pub(crate) mod summary;
pub(crate) mod walker;
pub mod window;

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

pub use integrity::{scan_assessed, Integrity};
pub use walker::{
    records, records_in_chunks, scan, scan_tallied, ChunkDamage, Damage, DataEnd, OnMessage, Tally, Walk,
};

use crate::error::Result;
use crate::format::header::{RunMetadata, RUN_METADATA_RECORDS};
use crate::format::names;
use crate::scenario::{LoadedScenario, RuleBase};

/// Opens a recording for streaming with a large buffer. Only a regular file: the tools read
/// a recording more than once (its metadata, then its messages, then its summary), which a
/// FIFO or device cannot give, so those are refused by name rather than blocked on.
pub fn open(path: &Path) -> Result<std::io::BufReader<std::fs::File>> {
    open_buffered(path, 1 << 20)
}

/// [`open`] with a buffer of `capacity` bytes: a reader that seeks from chunk to chunk wants
/// a small one, as every seek drops the buffer and the next read fills it again.
pub(crate) fn open_buffered(path: &Path, capacity: usize) -> Result<std::io::BufReader<std::fs::File>> {
    let file = crate::input::open_regular(path)?;
    Ok(std::io::BufReader::with_capacity(capacity, file))
}

/// Whether the file ends with the MCAP magic (a finished file does; one cut short does not).
/// Unreadable files count as not finished.
pub(crate) fn ends_with_magic(path: &Path) -> bool {
    (|| -> std::io::Result<bool> {
        use std::io::{Seek, SeekFrom};
        let mut f = std::fs::File::open(path)?;
        if f.metadata()?.len() < 16 {
            return Ok(false);
        }
        f.seek(SeekFrom::End(-8))?;
        let mut tail = [0u8; 8];
        f.read_exact(&mut tail)?;
        Ok(tail == *mcap::MAGIC)
    })()
    .unwrap_or(false)
}

/// [`ends_with_magic`] for a file in memory.
pub(crate) fn bytes_end_with_magic(bytes: &[u8]) -> bool {
    bytes.len() >= 16 && bytes.ends_with(mcap::MAGIC)
}

/// Reads the scenario and rule bases a recording carries (its metadata records, written
/// before any message). The rule bases are the file's own, never the paths its scenario names.
pub fn load_embedded(source: impl Read, path: &Path) -> Result<LoadedScenario> {
    load_from_metadata(embedded_metadata(source, path)?, path)
}

/// The run header's metadata records as they were written: the scenario's TOML and the rule
/// bases' FCL, verbatim (what `mm-export` copies into each table's key-value metadata).
pub(crate) fn embedded_metadata(mut source: impl Read, path: &Path) -> Result<RunMetadata> {
    let mut metadata: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    records(
        &mut source,
        path,
        &mut |record| {
            Ok(match record {
                mcap::records::Record::Metadata(m) => {
                    metadata.insert(m.name, m.metadata);
                    Walk::Continue(())
                }
                // Format 3 writes its three metadata records before the first chunk, format 2
                // right after a first chunk of schemas and channels; the messages follow.
                mcap::records::Record::Chunk { .. } if metadata.len() >= RUN_METADATA_RECORDS => {
                    Walk::Break(())
                }
                _ => Walk::Continue(()),
            })
        },
        false,
    )?;
    crate::format::header::read_run(&metadata, path)
}

/// The scenario and rule bases of a run's metadata, parsed and validated.
pub(crate) fn load_from_metadata(run: RunMetadata, path: &Path) -> Result<LoadedScenario> {
    let within = |attachment: &str| PathBuf::from(format!("{}:{attachment}", path.display()));
    let scenario_origin = within(names::ATTACH_SCENARIO);
    let scenario = crate::scenario::parse_recorded_scenario(&run.scenario_toml, &scenario_origin)?;
    let precompensator = RuleBase::parse(run.precompensator_fcl, within(names::ATTACH_PRECOMPENSATOR))?;
    let platform = RuleBase::parse(run.platform_fcl, within(names::ATTACH_PLATFORM))?;
    // A sampled path travels with the file (issue 20), as the rule bases do.
    let samples = match run.samples_csv {
        Some(text) => Some(crate::scenario::SampledPath::parse(
            text,
            within(names::ATTACH_SAMPLES),
        )?),
        None => None,
    };
    LoadedScenario::from_parts(scenario, scenario_origin, precompensator, platform, samples)
}
