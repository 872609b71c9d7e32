//! Verifying a recording: every controller is rebuilt from the scenario and rule bases stored
//! in the file, started from the file's state snapshot, fed the recorded inputs in log_time
//! order, and each recomputed output is compared with the recorded one bit for bit
//! (`verifier`). Options add a closed-loop re-run (`resim`) and other rule bases stepped
//! beside the recorded ones (`alternative`). The report is [`report::ReplayReport`].

mod alternative;
mod parallel;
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

/// The read buffer of a reader that seeks from chunk to chunk (`parallel`): chunks are read
/// past it whole, and each seek refills no more than this.
const SEEKING_BUFFER_BYTES: usize = 16 << 10;

/// What to do beyond the bit-for-bit check.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Go on after the first mismatch and summarise all of them per field.
    pub keep_going: bool,
    /// Start verifying at the latest state snapshot at or before this arm step.
    pub from_step: u64,
    /// `--start S`: the same, at the step S seconds into the run (the later of the two).
    pub start_s: Option<f64>,
    /// `--end S`: stop at the first state snapshot at or after S seconds into the run.
    pub end_s: Option<f64>,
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
    /// Threads verifying segments between snapshots at once; 0 for every core. The report is
    /// the same for every count. `resim` and the `compare_*` rule bases run on one thread
    /// (the re-run is one closed loop from the start, and the comparisons sum in step order).
    pub threads: usize,
}

impl ReplayOptions {
    /// The worker threads this verification runs on (1: all on the calling thread).
    fn worker_threads(&self) -> usize {
        let one = self.resim || self.compare_precompensator.is_some() || self.compare_platform.is_some();
        match self.threads {
            _ if one => 1,
            0 => crate::parallel::default_threads(),
            n => n,
        }
    }
}

/// Verifies a recording file, streaming it chunk by chunk (memory does not grow with the
/// file). Bad files are errors (exit 2); divergences are in the report.
pub fn verify_file(path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    // Refused by name before anything opens it (opening a FIFO would block).
    drop(crate::read::open(path)?);
    verify(
        &|capacity| crate::read::open_buffered(path, capacity),
        path,
        options,
        crate::read::ends_with_magic(path),
    )
}

/// [`verify_file`] for a recording in memory.
pub fn verify_bytes(bytes: &[u8], path: &Path, options: &ReplayOptions) -> Result<ReplayReport> {
    verify(
        &|_| Ok(std::io::Cursor::new(bytes)),
        path,
        options,
        crate::read::bytes_end_with_magic(bytes),
    )
}

/// Reads the file twice: once for its scenario and rule bases, once to verify; then holds
/// what the walk saw against the file's summary (ARCHITECTURE.md, "Verdicts").
fn verify<R: Read + Seek + Send>(
    open_buffered: &(dyn Fn(usize) -> Result<R> + Sync),
    path: &Path,
    options: &ReplayOptions,
    ends_with_magic: bool,
) -> Result<ReplayReport> {
    let open = || open_buffered(1 << 20);
    // Another rule base is refused as `mm-record` refuses it, before anything is read.
    if let Some(r) = &options.compare_precompensator {
        r.expect_precompensator()?;
    }
    if let Some(r) = &options.compare_platform {
        r.expect_platform()?;
    }
    let loaded = load_embedded(open()?, path)?;
    let options = &with_start(options, &loaded, path)?;
    let threads = options.worker_threads();
    if threads > 1 && ends_with_magic {
        if let Some(report) = parallel::verify(
            &|| open_buffered(SEEKING_BUFFER_BYTES),
            &loaded,
            path,
            options,
            threads,
        )? {
            return Ok(report);
        }
    }
    let (start_step, until_step) = verifier::window_steps(&loaded.scenario, options);
    let mut source = open()?;
    if start_step > 0 && ends_with_magic && !options.resim {
        if let Some(summary) = crate::read::window::summary_of(&mut source, path)? {
            let (verifier, damage) = verify_walk(&loaded, path, options, &mut |on_message| {
                from_snapshot(
                    &mut source,
                    path,
                    &loaded,
                    &summary,
                    (start_step, until_step),
                    on_message,
                )
            })?;
            return verifier.finish(damage, true, None);
        }
        source.rewind().map_err(|e| crate::Error::io(path, e))?;
    }
    let mut tally = crate::read::Tally::default();
    let (verifier, damage) = verify_walk(&loaded, path, options, &mut |on_message| {
        crate::read::scan_tallied(&mut source, path, on_message, &mut tally)
    })?;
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

/// Runs `walk` with its messages verified by one verifier on this thread.
fn verify_walk<'a>(
    loaded: &'a LoadedScenario,
    path: &'a Path,
    options: &'a ReplayOptions,
    walk: &mut dyn FnMut(&mut crate::read::OnMessage<'_>) -> Result<Option<crate::read::Damage>>,
) -> Result<(verifier::Verifier<'a>, Option<crate::read::Damage>)> {
    let mut verifier = verifier::Verifier::new(loaded, path, options);
    let damage = walk(&mut |topic, log_time, data| verifier.message(topic, log_time, data))?;
    Ok((verifier, damage))
}

/// The options with `--start S` turned into its step (`--from-step`'s, if later).
fn with_start(options: &ReplayOptions, loaded: &LoadedScenario, path: &Path) -> Result<ReplayOptions> {
    let mut options = options.clone();
    if options.start_s.is_some() || options.end_s.is_some() {
        let t = &loaded.scenario.timing;
        let run_end_nanos = crate::sim::total_ticks(t) * t.arm_period_nanos;
        let window = crate::read::window::Window {
            start_s: options.start_s,
            end_s: options.end_s,
        };
        let span = window.resolve(run_end_nanos, path)?;
        options.from_step = options.from_step.max(span.start_nanos / t.arm_period_nanos);
    }
    Ok(options)
}

/// A window from a state snapshot on, through the chunk index (issue 23): the first chunk
/// (it holds the run header the verifier starts from), then only the chunks of the window
/// (from the start snapshot's time to the end snapshot's). The chunks outside are not read,
/// so the verdict covers the window alone (`Verdict::WindowVerified`), and the summary is not
/// held against a walk that skipped most of the file.
fn from_snapshot<R: Read + Seek>(
    source: &mut R,
    path: &Path,
    loaded: &LoadedScenario,
    summary: &crate::read::summary::FileSummary,
    (start_step, until_step): (u64, u64),
    on_message: &mut crate::read::OnMessage<'_>,
) -> Result<Option<crate::read::Damage>> {
    let t = &loaded.scenario.timing;
    let from_nanos = t.epoch_nanos + start_step * t.arm_period_nanos;
    let until_nanos = t
        .epoch_nanos
        .saturating_add(until_step.saturating_mul(t.arm_period_nanos));
    let first = summary.chunks.first().map(|c| c.offset);
    let wanted = |c: &crate::read::summary::ChunkEntry| {
        Some(c.offset) == first || (c.end_time >= from_nanos && c.start_time <= until_nanos)
    };
    let mut by_topic = crate::read::walker::ByTopic::default();
    crate::read::records_in_chunks(source, path, summary, &wanted, &mut |record| {
        by_topic.record(record, on_message)
    })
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
