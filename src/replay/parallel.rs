//! Verification on several threads (issue 23; ARCHITECTURE.md, "Parallel verification").
//!
//! A finished file is cut into jobs at state snapshots. Each worker verifies a job from its
//! own snapshot with a [`Verifier`] of its own, reading, checking and unpacking the job's
//! chunks itself through the chunk index, so reading is spread over the threads too. The
//! calling thread checks the file's structure meanwhile (every record, the data section's
//! CRC, the chunk index against the chunks), and the workers count the messages of the
//! chunks each first reads; the summary is held against that as a one-thread walk holds it.
//!
//! The jobs' findings are merged in file order ([`Verifier::absorb`]), and a job after the
//! first one that stopped (a mismatch without `--keep-going`, a gap, an error) is dropped
//! unseen, as a one-thread walk would never have reached it. One thread does the same at
//! each snapshot ([`Verifier`]'s segment end), so the report is the same for every thread
//! count. A file the structural check or a worker finds damaged is verified again on one
//! thread: damage is where the two walks would part, and it is rare.

use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use super::report::ReplayReport;
use super::verifier::Verifier;
use super::ReplayOptions;
use crate::error::Result;
use crate::format::names;
use crate::read::summary::FileSummary;
use crate::read::{Tally, Walk};
use crate::scenario::LoadedScenario;

/// One job: the steps from one snapshot to another, and the chunks that hold them.
struct Job {
    start_step: u64,
    /// The snapshot step it ends at (`u64::MAX`: the file's end).
    end_step: u64,
    /// Indexes into the summary's chunks, in file order, each with whether this job is the
    /// first to read it (and so counts its messages).
    chunks: Vec<(usize, bool)>,
    /// Chunks that end at the job's first time: they hold its start snapshot only when the
    /// chunks above do not (a writer that closed the chunk after it), and are read then.
    lead: Vec<usize>,
}

/// What a worker brings back from a job.
struct Done<'a> {
    verifier: Result<Verifier<'a>>,
    /// Messages per channel id in the chunks this job counts.
    counts: BTreeMap<u16, u64>,
    /// The CRCs of the chunk records this job counts, by their place in the index.
    crcs: Vec<(usize, crc32fast::Hasher)>,
    /// A chunk was damaged, or a message named a channel the summary does not list: the
    /// file is verified again on one thread.
    again: bool,
}

/// A worker's view of the file, opened at its first job.
struct Reader<R> {
    source: Option<R>,
    body: Vec<u8>,
}

/// What the walk of the whole job needs from the file.
struct Shared<'a, R> {
    open: &'a (dyn Fn() -> Result<R> + Sync),
    loaded: &'a LoadedScenario,
    path: &'a Path,
    options: &'a ReplayOptions,
    summary: &'a FileSummary,
    topics: BTreeMap<u16, &'a str>,
    /// The run header message (log time, bytes), which every job's verifier starts with.
    header: (u64, Vec<u8>),
}

/// Verifies a finished file on `threads` workers. `None`: the file is not one to verify in
/// parallel (no summary, damage, a channel the summary does not list); the caller verifies
/// it on one thread.
pub(super) fn verify<R: Read + Seek + Send>(
    open: &(dyn Fn() -> Result<R> + Sync),
    loaded: &LoadedScenario,
    path: &Path,
    options: &ReplayOptions,
    threads: usize,
) -> Result<Option<ReplayReport>> {
    let (start_step, until_step) = super::verifier::window_steps(&loaded.scenario, options);
    let mut source = open()?;
    let Some(summary) = crate::read::window::summary_of(&mut source, path)? else {
        return Ok(None);
    };
    let whole = start_step == 0 && until_step == u64::MAX;
    let Some(jobs) = plan(loaded, &summary, (start_step, until_step), whole) else {
        return Ok(None);
    };
    let Some(header) = run_header(&mut source, path, &summary)? else {
        return Ok(None);
    };
    let shared = Shared {
        open,
        loaded,
        path,
        options,
        summary: &summary,
        topics: summary
            .channels
            .iter()
            .map(|(&id, c)| (id, c.topic.as_str()))
            .collect(),
        header,
    };
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (merge, tally, pieces) = std::thread::scope(|scope| -> Result<_> {
        let (done, results) = mpsc::channel::<(usize, Done<'_>)>();
        for _ in 0..threads.min(jobs.len()) {
            let done = done.clone();
            let (shared, jobs, next, stop) = (&shared, &jobs, &next, &stop);
            scope.spawn(move || {
                // One reader and one record buffer per worker, kept from job to job: a fresh
                // buffer per chunk costs its pages again each time.
                let mut reader = Reader {
                    source: None,
                    body: Vec::new(),
                };
                while !stop.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    if done.send((i, run_job(shared, job, &mut reader))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(done);
        // The file's structure, checked here while the workers verify: what a one-thread
        // walk's tally holds, less the message counts (the workers'). Skipped for a window,
        // whose verdict never holds the summary against the file.
        let mut tally = Tally::default();
        let mut pieces = Vec::new();
        if whole {
            let mut source = open()?;
            let damage = crate::read::walker::skim(&mut source, path, &mut tally, &mut pieces)?;
            if damage.is_some() || tally.chunk_offsets != summary.chunk_offsets {
                stop.store(true, Ordering::Relaxed);
                return Ok((None, tally, pieces));
            }
        }
        let mut merge = Merge::default();
        for (i, done) in results {
            if !merge.add(i, done) {
                stop.store(true, Ordering::Relaxed);
            }
            if options.progress {
                eprint!("\rverifying: job {} of {}", merge.next, jobs.len());
            }
        }
        Ok((Some(merge), tally, pieces))
    })?;
    if options.progress {
        eprint!("\r\x1b[2K");
    }
    let Some(merge) = merge.filter(|m| !m.again) else {
        return Ok(None);
    };
    finish(merge, tally, &pieces, &summary, whole)
}

/// The jobs for the steps `start_step..until_step`: cut at snapshots, each at least a
/// chunk's time long (a chunk is unpacked once per job that reads it). `None` when the whole
/// file is verified and a chunk would be read by no job (its messages uncounted).
fn plan(
    loaded: &LoadedScenario,
    summary: &FileSummary,
    (start_step, until_step): (u64, u64),
    whole: bool,
) -> Option<Vec<Job>> {
    let s = &loaded.scenario;
    let period = s.timing.arm_period_nanos;
    let snapshot_every = super::verifier::snapshot_every(s);
    let chunk_every = (s.recording.chunk_period_nanos / period).max(1);
    let job_every = snapshot_every * chunk_every.div_ceil(snapshot_every);
    let stop = crate::sim::total_ticks(&s.timing).min(until_step);
    let time = |step: u64| match step {
        u64::MAX => u64::MAX,
        _ => s.timing.epoch_nanos.saturating_add(step.saturating_mul(period)),
    };
    let mut owned = vec![false; summary.chunks.len()];
    let mut jobs = Vec::new();
    let mut start = start_step;
    loop {
        let next = start.saturating_add(job_every);
        let last = next >= stop;
        let end_step = if last { until_step } else { next };
        let (from, to) = (time(start), time(end_step));
        // Messages of the job's steps are logged before `to` (its end snapshot, at `to`, is
        // the next job's first message, checked in the merge), the start snapshot at `from`.
        let chunks = summary
            .chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                let starts = c.end_time > from || (start == 0 && c.end_time == from);
                // An `--end` window's last job checks the snapshot it ends at, too.
                let ends = c.start_time < to || (last && c.start_time == to);
                starts && ends
            })
            .map(|(k, _)| (k, !std::mem::replace(&mut owned[k], true)))
            .collect();
        let lead = summary
            .chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| start > 0 && c.end_time == from && c.start_time < from)
            .map(|(k, _)| k)
            .collect();
        jobs.push(Job {
            start_step: start,
            end_step,
            chunks,
            lead,
        });
        if last {
            break;
        }
        start = next;
    }
    (!whole || owned.iter().all(|&o| o)).then_some(jobs)
}

/// The run header, the first message of the first chunk; `None` when it is not there (the
/// one-thread walk names what is wrong).
fn run_header<R: Read + Seek>(
    source: &mut R,
    path: &Path,
    summary: &FileSummary,
) -> Result<Option<(u64, Vec<u8>)>> {
    let Some(chunk) = summary.chunks.first() else {
        return Ok(None);
    };
    let mut header = None;
    let mut body = Vec::new();
    crate::read::walker::chunk_records(source, path, chunk, &mut body, &mut |record| {
        if let mcap::records::Record::Message { header: h, data } = record {
            let run = summary
                .channels
                .get(&h.channel_id)
                .is_some_and(|c| c.topic == names::RUN);
            header = run.then(|| (h.log_time, data.to_vec()));
            return Ok(Walk::Break(()));
        }
        Ok(Walk::Continue(()))
    })?
    .ok();
    Ok(header)
}

/// One job on a worker: its chunks read and unpacked in order, their messages counted where
/// the job counts them, and fed to the job's verifier from the run header to the snapshot
/// the job ends at.
fn run_job<'a, R: Read + Seek>(shared: &Shared<'a, R>, job: &Job, reader: &mut Reader<R>) -> Done<'a> {
    let first = job.chunks.iter().copied();
    let mut done = walk_job(shared, job, first, reader);
    // The start snapshot was in a chunk that ends where the job begins: again from there,
    // counting nothing twice.
    if !job.lead.is_empty() && done.verifier.as_ref().is_ok_and(|v| !v.started()) {
        let lead = job.lead.iter().map(|&k| (k, false));
        let (counts, crcs) = (std::mem::take(&mut done.counts), std::mem::take(&mut done.crcs));
        done = walk_job(shared, job, lead.chain(job.chunks.iter().copied()), reader);
        (done.counts, done.crcs) = (counts, crcs);
    }
    done
}

fn walk_job<'a, R: Read + Seek>(
    shared: &Shared<'a, R>,
    job: &Job,
    chunks: impl Iterator<Item = (usize, bool)>,
    reader: &mut Reader<R>,
) -> Done<'a> {
    let mut done = Done {
        verifier: Ok(
            Verifier::segment(shared.loaded, shared.path, shared.options, job.start_step)
                .ending_at(job.end_step),
        ),
        counts: BTreeMap::new(),
        crcs: Vec::new(),
        again: false,
    };
    if let Err(e) = feed(shared, chunks, &mut done, reader) {
        done.verifier = Err(e);
    }
    done
}

fn feed<R: Read + Seek>(
    shared: &Shared<'_, R>,
    chunks: impl Iterator<Item = (usize, bool)>,
    done: &mut Done<'_>,
    reader: &mut Reader<R>,
) -> Result<()> {
    let Ok(verifier) = done.verifier.as_mut() else {
        return Ok(());
    };
    let (t, header) = &shared.header;
    let mut feeding = verifier.message(names::RUN, *t, header)?.is_continue();
    let source = match &mut reader.source {
        Some(source) => source,
        None => reader.source.insert((shared.open)()?),
    };
    let body = &mut reader.body;
    for (k, counts) in chunks {
        if !feeding && !counts {
            continue;
        }
        let mut first_message = true;
        let walked = crate::read::walker::chunk_records(
            source,
            shared.path,
            &shared.summary.chunks[k],
            body,
            &mut |record| {
                let mcap::records::Record::Message { header, data } = record else {
                    return Ok(Walk::Continue(()));
                };
                // The first chunk's run header went first already.
                let skip = std::mem::take(&mut first_message) && k == 0;
                let Some(topic) = shared.topics.get(&header.channel_id) else {
                    done.again = true;
                    return Ok(Walk::Break(()));
                };
                if counts {
                    *done.counts.entry(header.channel_id).or_default() += 1;
                }
                if feeding && !skip {
                    feeding = verifier.message(topic, header.log_time, &data)?.is_continue();
                }
                Ok(Walk::Continue(()))
            },
        )?;
        if walked.is_err() {
            done.again = true;
        } else if counts {
            done.crcs.push((k, crate::read::walker::chunk_record_crc(body)));
        }
        if done.again {
            return Ok(());
        }
    }
    Ok(())
}

/// The jobs' findings merged in file order as they come back.
#[derive(Default)]
struct Merge<'a> {
    next: usize,
    waiting: BTreeMap<usize, Done<'a>>,
    merged: Option<Verifier<'a>>,
    error: Option<crate::Error>,
    counts: BTreeMap<u16, u64>,
    crcs: BTreeMap<usize, crc32fast::Hasher>,
    again: bool,
}

impl<'a> Merge<'a> {
    /// Whether the merged jobs ended the verification (as a one-thread walk would have
    /// stopped there): nothing after it counts.
    fn stopped(&self) -> bool {
        self.again || self.error.is_some() || self.merged.as_ref().is_some_and(Verifier::stopped_early)
    }

    /// Adds job `index`'s findings; false once nothing later can count.
    fn add(&mut self, index: usize, done: Done<'a>) -> bool {
        self.waiting.insert(index, done);
        while let Some(mut done) = self.waiting.remove(&self.next) {
            self.next += 1;
            if self.stopped() {
                continue;
            }
            // A later job that found no start snapshot: the one-thread walk goes on through
            // it, with no segment end there.
            let unstarted = unstarted(&done, self.next - 1);
            for (id, n) in std::mem::take(&mut done.counts) {
                *self.counts.entry(id).or_default() += n;
            }
            self.crcs.extend(std::mem::take(&mut done.crcs));
            self.again |= done.again || unstarted;
            match (done.verifier, &mut self.merged) {
                (Err(e), _) => self.error = Some(e),
                (Ok(v), None) => self.merged = Some(v),
                (Ok(v), Some(merged)) => {
                    if let Err(e) = merged.absorb(v) {
                        self.error = Some(e);
                    }
                }
            }
        }
        !self.stopped()
    }
}

/// Whether job `index` (not the first) never found the snapshot it starts from.
fn unstarted(done: &Done<'_>, index: usize) -> bool {
    index > 0 && done.verifier.as_ref().is_ok_and(|v| !v.started())
}

/// The report of the merged jobs, the summary held against the structure and the counts.
fn finish(
    merge: Merge<'_>,
    mut tally: Tally,
    pieces: &[crate::read::walker::Piece],
    summary: &FileSummary,
    whole: bool,
) -> Result<Option<ReplayReport>> {
    if let Some(e) = merge.error {
        return Err(e);
    }
    let merged = merge.merged.expect("every job came back, the first included");
    let checked = whole && !merged.stopped_early();
    for (id, n) in merge.counts {
        *tally.messages.entry(id).or_default() += n;
    }
    // The data section's CRC, from the skim's pieces and the workers' chunks.
    if let Some(end) = tally.data_end.as_mut() {
        let mut crc = crc32fast::Hasher::new();
        for piece in pieces {
            match piece {
                crate::read::walker::Piece::Hashed(h) => crc.combine(h),
                crate::read::walker::Piece::Chunk(k) => match merge.crcs.get(k) {
                    Some(h) => crc.combine(h),
                    // Every chunk is counted by a job (`plan`); if one was not, the one-thread
                    // walk judges the file.
                    None if checked => return Ok(None),
                    None => {}
                },
            }
        }
        end.computed_crc = crc.finalize();
    }
    let problems = checked.then(|| Ok(crate::read::summary::disagreements(&tally, summary)));
    merged.finish(None, true, problems).map(Some)
}
