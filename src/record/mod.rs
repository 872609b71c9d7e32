//! Recording a run into one self-contained MCAP file (ARCHITECTURE.md, "The file").
//!
//! [`record_to`] runs the simulation with a [`recorder::Recorder`] as its observer on this
//! thread and the `writer` on a second one; [`record_inline_to`] runs both on this thread,
//! for callers that already keep every core busy (`mm-sweep`), with the same bytes. The file's contract (names, version, schemas,
//! pinned options, conversions) is [`crate::format`]'s; this module only writes it.

mod foxglove;
pub mod live;
mod recorder;
pub(crate) mod writer;

use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

pub use crate::format::{
    names, pinned_write_options, program_version, write_options, DESCRIPTOR_SET, FORMAT_VERSION,
};
pub use recorder::Recorder;
pub use writer::RecordError;

use crate::error::Result;
use crate::scenario::LoadedScenario;
use crate::sim::{RunSummary, Snapshot};
use crate::wire;

/// What was written, for the user.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordReport {
    /// The file written.
    pub path: PathBuf,
    /// The run's summary.
    pub summary: RunSummary,
    /// Messages written.
    pub messages: u64,
    /// The file's size.
    pub bytes: u64,
    /// With a paced live view: how close to its pace the run kept.
    pub pace: Option<live::PaceReport>,
}

/// Options for [`record_file`].
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// Overwrite an existing file.
    pub force: bool,
    /// Set (by a Ctrl-C handler) to end the run early; the file is still finished cleanly.
    pub stop: Option<Arc<AtomicBool>>,
    /// Serve the run live while recording it.
    pub live: Option<LiveOptions>,
}

/// A live view of a run: the server, and the pace (simulated seconds per wall second; 0 runs
/// as fast as it can).
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The running server.
    pub server: Arc<live::LiveServer>,
    /// Simulated seconds per wall second; 0 for no pacing.
    pub speed: f64,
    /// Start the run only once a client has subscribed (a Ctrl-C meanwhile runs nothing).
    pub wait_for_subscriber: bool,
}

/// Runs the scenario and records it to `path`. An existing file is refused unless `force`.
/// On a write failure the error names the file; what was written before it (every closed
/// chunk) stays readable.
pub fn record_file(loaded: &LoadedScenario, path: &Path, options: &RecordOptions) -> Result<RecordReport> {
    // Written under a temporary name and renamed when finished (ARCHITECTURE.md, "Output
    // files"); a failed or killed run keeps that file, and the error names it.
    let output = crate::fsutil::Output::new(path, options.force, "--out")?.keep_partial();
    let file = output.create()?;
    let (summary, messages, pace) = record_with(
        loaded,
        BufWriter::with_capacity(1 << 20, file),
        options.stop.clone(),
        options.live.as_ref(),
    )
    .map_err(|e| e.at(output.path()))?;
    let path = output.commit()?;
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    Ok(RecordReport {
        path,
        summary,
        messages,
        bytes,
        pace,
    })
}

/// Runs and records into any seekable writer. Returns the run summary and the message count.
///
/// The simulation and the encoding run on this thread; compression and writing on a second
/// one, fed in order through a bounded channel. The bytes do not depend on that split: one
/// writer consumes the messages in the order they were produced.
pub fn record_to<W: Write + Seek + Send>(
    loaded: &LoadedScenario,
    out: W,
    stop: Option<Arc<AtomicBool>>,
) -> std::result::Result<(RunSummary, u64), RecordError> {
    record_with(loaded, out, stop, None).map(|(summary, messages, _)| (summary, messages))
}

/// [`record_to`], optionally serving the run live (the writer thread hands every message it
/// writes to the server too) and pacing it.
fn record_with<W: Write + Seek + Send>(
    loaded: &LoadedScenario,
    out: W,
    stop: Option<Arc<AtomicBool>>,
    live: Option<&LiveOptions>,
) -> std::result::Result<(RunSummary, u64, Option<live::PaceReport>), RecordError> {
    let (writer, channels) = writer::open_writer(loaded, out, write_options(&loaded.scenario))?;
    if let Some(l) = live {
        l.server.advertise(&channels.infos).map_err(RecordError::Live)?;
        if l.wait_for_subscriber {
            // Ctrl-C while waiting: the run stops at its first step; the file is still whole.
            l.server.wait_for_subscriber(stop.as_deref());
        }
    }
    let (tx, rx) = std::sync::mpsc::sync_channel(64);
    let failed = Arc::new(AtomicBool::new(false));
    let server = live.map(|l| &*l.server);
    let side = live.map(|l| recorder::LiveSide {
        pacer: (l.speed > 0.0).then(|| live::Pacer::new(l.speed)),
        coordinator_period_nanos: loaded.scenario.timing.coordinator_period_nanos,
    });
    std::thread::scope(|scope| {
        let writer_failed = failed.clone();
        let writing = std::thread::Builder::new()
            .name("mm-writer".into())
            .spawn_scoped(scope, move || {
                writer::write_batches(writer, rx, &writer_failed, server)
            })
            .map_err(RecordError::Io)?;
        let mut recorder = Recorder::new(
            loaded,
            channels,
            recorder::Sink::Thread(tx),
            failed.clone(),
            stop,
            side,
        );
        let summary = crate::sim::run(loaded, &mut recorder);
        let (messages, pace) = recorder.finish(&summary);
        let written = writing.join().expect("the writer thread does not panic");
        written.map(|()| (summary, messages, pace))
    })
}

/// [`record_to`] on this thread alone, for callers that already keep every core busy with
/// runs of their own (`mm-sweep`): the writer thread would only compete with them. With
/// `compress` false the chunks are stored uncompressed, for bytes that are analysed in memory
/// and never written out (`mm-sweep --no-record`); the messages are the same.
pub fn record_inline_to<W: Write + Seek>(
    loaded: &LoadedScenario,
    out: W,
    compress: bool,
    stop: Option<Arc<AtomicBool>>,
) -> std::result::Result<(RunSummary, u64), RecordError> {
    let mut options = write_options(&loaded.scenario);
    if !compress {
        options = options.compression(None);
    }
    let (writer, channels) = writer::open_writer(loaded, out, options)?;
    let failed = Arc::new(AtomicBool::new(false));
    let mut batches = writer::BatchWriter::new(writer, None);
    let (summary, messages) = {
        let writer_failed = failed.clone();
        let sink = recorder::Sink::Inline(Box::new(|batch| batches.write(batch, &writer_failed)));
        let mut recorder = Recorder::new(loaded, channels, sink, failed, stop, None);
        let summary = crate::sim::run(loaded, &mut recorder);
        let (messages, _) = recorder.finish(&summary);
        (summary, messages)
    };
    batches.finish().map(|()| (summary, messages))
}

/// A snapshot on the wire (`/snapshot`); `crate::format::convert::snapshot_to_wire`.
pub fn wire_snapshot(s: &Snapshot) -> wire::Snapshot {
    crate::format::convert::snapshot_to_wire(s)
}

/// The inverse of [`wire_snapshot`]; `None` when an array has the wrong length.
pub fn model_snapshot(w: &wire::Snapshot) -> Option<Snapshot> {
    crate::format::convert::snapshot_from_wire(w).ok()
}
