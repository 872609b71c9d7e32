//! Verifying a recording: every controller is rebuilt from the scenario and rule bases stored
//! in the file, started from the file's state snapshot, fed the recorded inputs in log_time
//! order, and each recomputed output is compared with the recorded one bit for bit
//! (`verifier`). Options add a closed-loop re-run (`resim`) and other rule bases stepped
//! beside the recorded ones (`alternative`). The report is [`report::ReplayReport`].

mod alternative;
pub mod report;
mod verifier;

use std::io::{Read, Seek};
use std::path::Path;

pub use crate::math::ulps;
pub use crate::read::load_embedded;
pub use report::{
    Comparison, DifferenceStats, FieldSummary, Mismatch, ReplayReport, ResimComparison, TrackingMetrics,
    Verdict,
};

use crate::error::Result;
use crate::scenario::{LoadedScenario, RuleBase};

/// What to do beyond the bit-for-bit check.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Go on after the first mismatch and summarise all of them per field.
    pub keep_going: bool,
    /// Start verifying at the latest state snapshot at or before this arm step.
    pub from_step: u64,
    /// `--start S`: the same, at the step S seconds into the run (the later of the two).
    pub start_s: Option<f64>,
    /// Show progress on stderr (the binary sets this when stderr is a terminal).
    pub progress: bool,
    /// Also re-run plant and controllers closed loop from the initial state and check that
    /// every recorded plant state is reproduced bit for bit.
    pub resim: bool,
    /// Replay the recorded inputs through this precompensator rule base too (open loop) and
    /// report how its outputs differ from the recorded ones.
    pub compare_precompensator: Option<RuleBase>,
    /// The same for the platform controller's rule base.
    pub compare_platform: Option<RuleBase>,
}

/// Verifies a recording file, streaming it chunk by chunk (memory does not grow with the
/// file). Bad files are errors (exit 2); divergences are in the report.
pub fn verify_file(path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    // Refused by name before anything opens it (opening a FIFO would block).
    drop(crate::read::open(path)?);
    verify(
        &mut || crate::read::open(path),
        path,
        options,
        crate::read::ends_with_magic(path),
    )
}

/// [`verify_file`] for a recording in memory.
pub fn verify_bytes(bytes: &[u8], path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    verify(
        &mut || Ok(std::io::Cursor::new(bytes)),
        path,
        options,
        crate::read::bytes_end_with_magic(bytes),
    )
}

/// Reads the file twice: once for its scenario and rule bases, once to verify; then holds
/// what the walk saw against the file's summary (ARCHITECTURE.md, "Verdicts").
fn verify<R: Read + Seek>(
    open: &mut dyn FnMut() -> Result<R>,
    path: &Path,
    options: &ReplayOptions,
    ends_with_magic: bool,
) -> Result<ReplayReport> {
    // Another rule base is refused as `mm-record` refuses it, before anything is read.
    if let Some(r) = &options.compare_precompensator {
        r.expect_precompensator()?;
    }
    if let Some(r) = &options.compare_platform {
        r.expect_platform()?;
    }
    let loaded = load_embedded(open()?, path)?;
    let options = &with_start(options, &loaded, path)?;
    let mut verifier = verifier::Verifier::new(&loaded, path, options);
    let mut source = open()?;
    if verifier.start_step() > 0 && ends_with_magic && !options.resim {
        if let Some(summary) = crate::read::window::summary_of(&mut source, path)? {
            return verify_from_snapshot(&mut source, path, &loaded, &summary, verifier);
        }
        source.rewind().map_err(|e| crate::Error::io(path, e))?;
    }
    let mut tally = crate::read::Tally::default();
    let damage = crate::read::scan_tallied(
        &mut source,
        path,
        &mut |topic, log_time, data| verifier.message(topic, log_time, data),
        &mut tally,
    )?;
    // A walk the verifier stopped at a mismatch saw only part of the file: nothing to hold
    // against the summary. A file without its end magic has no summary to read.
    let stopped = verifier.stopped_early();
    let summary = if ends_with_magic && !stopped {
        let read = crate::read::summary::read(&mut source).map_err(|e| crate::Error::io(path, e))?;
        Some(read.map(|s| crate::read::summary::disagreements(&tally, &s)))
    } else {
        None
    };
    verifier.finish(damage, ends_with_magic, summary)
}

/// The options with `--start S` turned into its step (`--from-step`'s, if later).
fn with_start(options: &ReplayOptions, loaded: &LoadedScenario, path: &Path) -> Result<ReplayOptions> {
    let mut options = options.clone();
    if let Some(start_s) = options.start_s {
        let t = &loaded.scenario.timing;
        let run_end_nanos = crate::sim::total_ticks(t) * t.arm_period_nanos;
        let window = crate::read::window::Window {
            start_s: Some(start_s),
            end_s: None,
        };
        let span = window.resolve(run_end_nanos, path)?;
        options.from_step = options.from_step.max(span.start_nanos / t.arm_period_nanos);
    }
    Ok(options)
}

/// A window from a state snapshot on, through the chunk index (issue 23): the first chunk
/// (it holds the run header the verifier starts from), then only the chunks from the
/// snapshot's time on. The chunks before are not read, so the verdict covers the window alone
/// (`Verdict::WindowVerified`), and the summary is not held against a walk that skipped most
/// of the file.
fn verify_from_snapshot<R: Read + Seek>(
    source: &mut R,
    path: &Path,
    loaded: &LoadedScenario,
    summary: &crate::read::summary::FileSummary,
    mut verifier: verifier::Verifier<'_>,
) -> Result<ReplayReport> {
    let t = &loaded.scenario.timing;
    let from_nanos = t.epoch_nanos + verifier.start_step() * t.arm_period_nanos;
    let first = summary.chunks.first().map(|c| c.offset);
    let wanted = |c: &crate::read::summary::ChunkEntry| Some(c.offset) == first || c.end_time >= from_nanos;
    let mut topics = std::collections::BTreeMap::new();
    let damage = crate::read::records_in_chunks(source, path, summary, &wanted, &mut |record| {
        match record {
            mcap::records::Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            mcap::records::Record::Message { header, data } => {
                if let Some(topic) = topics.get(&header.channel_id) {
                    return verifier.message(topic, header.log_time, &data);
                }
            }
            _ => {}
        }
        Ok(crate::read::Walk::Continue(()))
    })?;
    verifier.finish(damage, true, None)
}

/// `--resim` with `--rules-*`: the recorded run and a run on the other rule bases, both closed
/// loop from the initial state. `None` without other rule bases.
fn resimulate(loaded: &LoadedScenario, options: &ReplayOptions) -> Option<ResimComparison> {
    if options.compare_precompensator.is_none() && options.compare_platform.is_none() {
        return None;
    }
    let recorded = crate::sim::run(loaded, &mut crate::sim::NoObserver);
    let mut other = loaded.clone();
    if let Some(r) = &options.compare_precompensator {
        other.precompensator_rules = r.clone();
    }
    if let Some(r) = &options.compare_platform {
        other.platform_rules = r.clone();
    }
    let new = crate::sim::run(&other, &mut crate::sim::NoObserver);
    Some(ResimComparison {
        settle_s: recorded.settle_s,
        recorded: (&recorded).into(),
        new: (&new).into(),
    })
}
