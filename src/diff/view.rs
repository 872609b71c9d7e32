//! `mm-diff --view OUT.mcap`: the two runs in one file a viewer opens as a comparison
//! (ARCHITECTURE.md, "Diff"). Run A's channels go under `/a/…` and B's under `/b/…`, on A's
//! clock (times from each run's start); `/diff/tool`, `/diff/torque` and `/diff/error` give
//! B against A at every plant sample both have. Each run's frames are renamed `a/…` and
//! `b/…` below the shared `world`, and its scene is drawn in its own colour, so the 3D panel
//! shows both robots at once. Both files are read at once, a thread each; the messages are
//! written in log-time order through a short reorder buffer (the `/diff` rows of a block are
//! known only when the block arrives), so memory stays flat in the runs' length and a viewer's
//! streamed and indexed reads agree.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, VecDeque};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use foxglove::messages as fg;
use prost::Message;

use super::Side;
use crate::analysis::series::{Extent, Joiner, Sample};
use crate::error::{Error, Result};
use crate::format::names;
use crate::read::{Integrity, Walk};
use crate::wire;

/// The two runs' colours in the 3D panel: A blue, B orange (the layout's paths match).
const COLOURS: [[f64; 3]; 2] = [[0.20, 0.45, 0.95], [0.95, 0.45, 0.10]];

/// The sides' names: topic prefixes and frame prefixes.
const SIDES: [&str; 2] = ["a", "b"];

/// What a view holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ViewReport {
    /// The file written.
    pub path: PathBuf,
    /// Messages copied from the two runs.
    pub messages_copied: u64,
    /// Plant samples compared on the `/diff/…` channels.
    pub samples_compared: u64,
    /// Why the view stops early (a run damaged or cut short), if it does; the file then also
    /// holds a metadata record `mm.comparison.partial` saying so.
    pub partial: Option<String>,
}

/// A reader's news for the writer.
enum Event {
    /// A channel of the run, its topic already renamed.
    Channel {
        id: u16,
        topic: String,
        schema_name: String,
        schema_encoding: String,
        schema_data: Vec<u8>,
        message_encoding: String,
    },
    /// A message, timed from the run's start, already rewritten for its side.
    Message {
        id: u16,
        t_nanos: u64,
        data: Vec<u8>,
    },
    /// Plant samples, with their desired positions.
    Samples(Vec<Sample>),
    End(Integrity),
}

/// Renames a run's frame for its side; `world` is shared.
fn frame(side: usize, id: &str) -> String {
    if id == "world" || id.is_empty() {
        id.to_string()
    } else {
        format!("{}/{id}", SIDES[side])
    }
}

fn recolour(side: usize, c: &mut Option<fg::Color>) {
    if let Some(c) = c {
        [c.r, c.g, c.b] = COLOURS[side];
    }
}

/// A Foxglove message rewritten for its side: frames renamed, the scene recoloured.
fn rewrite(
    side: usize,
    schema: &str,
    data: &[u8],
) -> std::result::Result<Option<Vec<u8>>, prost::DecodeError> {
    Ok(match schema {
        "foxglove.FrameTransforms" => {
            let mut m = fg::FrameTransforms::decode(data)?;
            for t in &mut m.transforms {
                t.parent_frame_id = frame(side, &t.parent_frame_id);
                t.child_frame_id = frame(side, &t.child_frame_id);
            }
            Some(m.encode_to_vec())
        }
        "foxglove.SceneUpdate" => {
            let mut m = fg::SceneUpdate::decode(data)?;
            for e in &mut m.entities {
                e.frame_id = frame(side, &e.frame_id);
                e.id = format!("{}/{}", SIDES[side], e.id);
                e.cubes.iter_mut().for_each(|p| recolour(side, &mut p.color));
                e.cylinders.iter_mut().for_each(|p| recolour(side, &mut p.color));
                e.spheres.iter_mut().for_each(|p| recolour(side, &mut p.color));
                e.lines.iter_mut().for_each(|p| recolour(side, &mut p.color));
            }
            for d in &mut m.deletions {
                d.id = format!("{}/{}", SIDES[side], d.id);
            }
            Some(m.encode_to_vec())
        }
        "foxglove.PosesInFrame" => {
            let mut m = fg::PosesInFrame::decode(data)?;
            m.frame_id = frame(side, &m.frame_id);
            Some(m.encode_to_vec())
        }
        _ => None,
    })
}

/// Reads one run and sends its channels, messages and samples; stops early if the writer has
/// gone.
fn read_side(
    s: &Side<'_>,
    loaded: &crate::scenario::LoadedScenario,
    side: usize,
    tx: mpsc::SyncSender<(usize, Event)>,
) -> Result<()> {
    let (path, epoch, span) = (s.path, s.epoch, s.plan.span);
    let capacity = if span.whole { 1 << 20 } else { 1 << 16 };
    let mut source = crate::read::open_buffered(path, capacity)?;
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let first_sample = span.start_nanos.div_ceil(loaded.scenario.timing.arm_period_nanos);
    let mut joiner = Joiner::new(
        loaded,
        Extent {
            first_sample,
            samples: u64::MAX / 2,
            desired_entries: u64::MAX / 2,
        },
    );
    let mut stopped: Option<String> = None;
    let mut samples = Vec::new();
    let summary = s.plan.summary.as_ref();
    let walk = crate::read::window::records_in_span(
        &mut source,
        path,
        summary,
        s.plan.log_times,
        span.whole,
        &mut |record| {
            let event = match record {
                mcap::records::Record::Schema { header, data } => {
                    schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                    return Ok(Walk::Continue(()));
                }
                mcap::records::Record::Channel(c) => {
                    let wanted = s.topics.is_none_or(|t| t.contains(&c.topic));
                    let (schema_name, schema_encoding, schema_data) =
                        schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    channels.insert(c.id, (c.topic.clone(), schema_name.clone()));
                    if !wanted {
                        return Ok(Walk::Continue(()));
                    }
                    Event::Channel {
                        id: c.id,
                        topic: format!("/{}{}", SIDES[side], c.topic),
                        schema_name,
                        schema_encoding,
                        schema_data,
                        message_encoding: c.message_encoding,
                    }
                }
                mcap::records::Record::Message { header, data } => {
                    let Some((topic, schema)) = channels.get(&header.channel_id) else {
                        return Ok(Walk::Continue(()));
                    };
                    let t_nanos = header.log_time.saturating_sub(epoch);
                    if topic == names::PLANT || topic == names::REFERENCE {
                        joiner.message(path, topic, &data, &mut |sample| {
                            samples.push(*sample);
                            Ok(())
                        })?;
                        if !samples.is_empty()
                            && tx
                                .send((side, Event::Samples(std::mem::take(&mut samples))))
                                .is_err()
                        {
                            return Ok(Walk::Break(()));
                        }
                    }
                    if s.topics.is_some_and(|t| !t.contains(topic)) {
                        return Ok(Walk::Continue(()));
                    }
                    let data = match rewrite(side, schema, &data) {
                        Ok(Some(rewritten)) => rewritten,
                        Ok(None) => data.into_owned(),
                        Err(e) => {
                            stopped = Some(format!("{topic}: undecodable message at {t_nanos} ns: {e}"));
                            return Ok(Walk::Break(()));
                        }
                    };
                    Event::Message {
                        id: header.channel_id,
                        t_nanos,
                        data,
                    }
                }
                _ => return Ok(Walk::Continue(())),
            };
            Ok(if tx.send((side, event)).is_ok() {
                Walk::Continue(())
            } else {
                Walk::Break(())
            })
        },
    )?;
    joiner.finish(&mut |sample| {
        samples.push(*sample);
        Ok(())
    })?;
    let _ = tx.send((side, Event::Samples(samples)));
    let integrity = match stopped {
        Some(why) => Integrity::Damaged(vec![why]),
        None => walk.integrity,
    };
    let _ = tx.send((side, Event::End(integrity)));
    Ok(())
}

/// A message waiting in the reorder buffer: written in (time, arrival) order.
type Pending = Reverse<(u64, u64, u16, Vec<u8>)>;

/// The view's writer: channels created as the runs declare them, messages held until no
/// earlier one can still come, and chunks closed by time as a recording's are.
struct ViewWriter<W: std::io::Write + std::io::Seek> {
    writer: mcap::Writer<W>,
    path: PathBuf,
    epoch: u64,
    period: u64,
    chunk_nanos: u64,
    next_chunk_end: u64,
    channels: BTreeMap<(usize, u16), u16>,
    diff_channels: [u16; 3],
    sequences: BTreeMap<u16, u32>,
    pending: BinaryHeap<Pending>,
    arrivals: u64,
}

impl<W: std::io::Write + std::io::Seek> ViewWriter<W> {
    fn mcap(&self, e: mcap::McapError) -> Error {
        crate::record::writer::RecordError::from(e).at(&self.path)
    }

    fn channel(
        &mut self,
        key: (usize, u16),
        topic: &str,
        schema: (&str, &str, &[u8]),
        encoding: &str,
    ) -> Result<()> {
        let (name, schema_encoding, data) = schema;
        let schema_id = self
            .writer
            .add_schema(name, schema_encoding, data)
            .map_err(|e| self.mcap(e))?;
        let id = self
            .writer
            .add_channel(schema_id, topic, encoding, &BTreeMap::new())
            .map_err(|e| self.mcap(e))?;
        self.channels.insert(key, id);
        Ok(())
    }

    fn hold(&mut self, channel: u16, t_nanos: u64, data: Vec<u8>) {
        self.arrivals += 1;
        self.pending
            .push(Reverse((t_nanos, self.arrivals, channel, data)));
    }

    /// Writes every held message timed at or before `until`.
    fn release(&mut self, until: u64) -> Result<()> {
        while self.pending.peek().is_some_and(|Reverse((t, ..))| *t <= until) {
            let Reverse((t, _, channel, data)) = self.pending.pop().expect("peeked");
            while t >= self.next_chunk_end {
                self.writer.flush().map_err(|e| self.mcap(e))?;
                self.next_chunk_end += self.chunk_nanos;
            }
            let sequence = self.sequences.entry(channel).or_insert(0);
            *sequence += 1;
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: *sequence,
                log_time: self.epoch + t,
                publish_time: self.epoch + t,
            };
            self.writer
                .write_to_known_channel(&header, &data)
                .map_err(|e| self.mcap(e))?;
        }
        Ok(())
    }

    /// The `/diff` messages of plant sample `n` of both runs.
    fn compare(&mut self, a: &Sample, b: &Sample) {
        let t = a.n * self.period;
        let d: [f64; 3] = std::array::from_fn(|i| b.tool_m[i] - a.tool_m[i]);
        let norm = |v: [f64; 3]| crate::math::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        let tool = wire::ToolDifference {
            step: a.n,
            dx_m: d[0],
            dy_m: d[1],
            dz_m: d[2],
            distance_m: norm(d),
        };
        let tau: [f64; 3] = std::array::from_fn(|j| b.applied_torque_nm[j] - a.applied_torque_nm[j]);
        let torque = wire::TorqueDifference {
            step: a.n,
            joint1_nm: tau[0],
            joint2_nm: tau[1],
            joint3_nm: tau[2],
        };
        let [c_tool, c_torque, c_error] = self.diff_channels;
        self.hold(c_tool, t, tool.encode_to_vec());
        self.hold(c_torque, t, torque.encode_to_vec());
        let error = |s: &Sample| {
            s.desired_tool_m
                .map(|d| norm(std::array::from_fn(|i| s.tool_m[i] - d[i])))
        };
        if let (Some(ea), Some(eb)) = (error(a), error(b)) {
            let errors = wire::TrackingErrors {
                step: a.n,
                a_m: ea,
                b_m: eb,
                b_minus_a_m: eb - ea,
            };
            self.hold(c_error, t, errors.encode_to_vec());
        }
    }
}

/// Writes the comparison view of the two runs to `out` (refused if it exists, unless
/// `force`); see the module's documentation.
pub(super) fn write(
    sides: &[Side<'_>; 2],
    loaded: [&crate::scenario::LoadedScenario; 2],
    out: &Path,
    force: bool,
) -> Result<ViewReport> {
    let output = crate::fsutil::Output::new(out, force, "--view")?;
    let file = output.create()?;
    let scenario = &loaded[0].scenario;
    let options = crate::format::write_options(scenario);
    let mut writer = options
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(|e| crate::record::writer::RecordError::from(e).at(out))?;
    crate::format::header::Header::of_comparison(sides[0].path, sides[1].path)
        .write(&mut writer, scenario.timing.epoch_nanos)
        .map_err(|e| crate::record::writer::RecordError::from(e).at(out))?;
    let chunk_nanos = scenario.recording.chunk_period_nanos.max(1);
    let mut w = ViewWriter {
        writer,
        path: out.to_path_buf(),
        epoch: scenario.timing.epoch_nanos,
        period: scenario.timing.arm_period_nanos,
        chunk_nanos,
        next_chunk_end: chunk_nanos,
        channels: BTreeMap::new(),
        diff_channels: [0; 3],
        sequences: BTreeMap::new(),
        pending: BinaryHeap::new(),
        arrivals: 0,
    };
    let set = crate::format::COMPARISON_DESCRIPTOR_SET;
    for (i, (topic, message)) in [
        (names::DIFF_TOOL, "ToolDifference"),
        (names::DIFF_TORQUE, "TorqueDifference"),
        (names::DIFF_ERROR, "TrackingErrors"),
    ]
    .into_iter()
    .enumerate()
    {
        let key = (2, i as u16);
        w.channel(
            key,
            topic,
            (&format!("mm.v1.{message}"), "protobuf", set),
            "protobuf",
        )?;
        w.diff_channels[i] = w.channels[&key];
    }
    // Held back this long behind the slower run: a block's samples come at its last step.
    let horizon = 4 * u64::from(scenario.recording.arm_steps_per_message.max(1)) * w.period;
    let mut copied = 0u64;
    let mut integrity: [Option<Integrity>; 2] = [None, None];
    let mut compared = 0u64;
    let result = std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = mpsc::sync_channel::<(usize, Event)>(256);
        let mut handles = Vec::new();
        for (side, s) in sides.iter().enumerate() {
            let tx = tx.clone();
            let loaded = loaded[side];
            handles.push(scope.spawn(move || read_side(s, loaded, side, tx)));
        }
        drop(tx);
        let mut latest = [0u64; 2];
        let integrity = &mut integrity;
        let mut done = [false; 2];
        let mut samples: [VecDeque<Sample>; 2] = Default::default();
        let mut outcome = Ok(());
        for (side, event) in rx {
            let step = (|| -> Result<()> {
                match event {
                    Event::Channel {
                        id,
                        topic,
                        schema_name,
                        schema_encoding,
                        schema_data,
                        message_encoding,
                    } => {
                        if !w.channels.contains_key(&(side, id)) {
                            let schema = (&schema_name[..], &schema_encoding[..], &schema_data[..]);
                            w.channel((side, id), &topic, schema, &message_encoding)?;
                        }
                    }
                    Event::Message { id, t_nanos, data } => {
                        if let Some(&channel) = w.channels.get(&(side, id)) {
                            copied += 1;
                            latest[side] = latest[side].max(t_nanos);
                            w.hold(channel, t_nanos, data);
                        }
                    }
                    Event::Samples(s) => samples[side].extend(s),
                    Event::End(i) => {
                        done[side] = true;
                        integrity[side] = Some(i);
                    }
                }
                // Pair the samples both runs have, by index.
                while let (Some(a), Some(b)) = (samples[0].front(), samples[1].front()) {
                    if a.n == b.n {
                        let (a, b) = (
                            samples[0].pop_front().expect("front"),
                            samples[1].pop_front().expect("front"),
                        );
                        w.compare(&a, &b);
                        compared += 1;
                    } else {
                        let behind = usize::from(b.n < a.n);
                        samples[behind].pop_front();
                    }
                }
                let until = (0..2)
                    .map(|s| if done[s] { u64::MAX } else { latest[s] })
                    .min()
                    .unwrap_or(0);
                w.release(until.saturating_sub(horizon))
            })();
            if let Err(e) = step {
                // Dropping the receiver stops the readers.
                outcome = Err(e);
                break;
            }
        }
        for h in handles {
            h.join().expect("a reader thread does not panic")?;
        }
        outcome?;
        w.release(u64::MAX)
    });
    result?;
    let partial = integrity.iter().enumerate().find_map(|(side, i)| {
        let path = sides[side].path.display();
        match i {
            Some(Integrity::CutShort(why)) => Some(format!("{path} is cut short: {why}")),
            Some(Integrity::Damaged(why)) => Some(format!("{path} is damaged: {}", why.join("; "))),
            _ => None,
        }
    });
    let ViewWriter { mut writer, .. } = w;
    if let Some(why) = &partial {
        let metadata = mcap::records::Metadata {
            name: format!("{}.partial", names::META_COMPARISON),
            metadata: [("why".to_string(), why.clone())].into(),
        };
        writer
            .write_metadata(&metadata)
            .map_err(|e| crate::record::writer::RecordError::from(e).at(out))?;
    }
    writer
        .finish()
        .map_err(|e| crate::record::writer::RecordError::from(e).at(out))?;
    drop(writer);
    let path = output.commit()?;
    Ok(ViewReport {
        path,
        messages_copied: copied,
        samples_compared: compared,
        partial,
    })
}
