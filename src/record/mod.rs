//! Recording a run into one self-contained MCAP file (DESIGN.md §5).
//!
//! The [`Recorder`] is a simulation [`Observer`]: it turns each controller step into the
//! `mm.v1` wire messages of `schemas/`, plus Foxglove's types for viewing, and writes them with
//! pinned writer settings so that the same scenario and rule bases give the same bytes. Write
//! order is log_time order, so a linear reader sees the run as it happened.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use foxglove::messages as fg;
use foxglove::Encode;
use prost::Message;

use crate::control::{NetworkInput, NetworkOutput, PlatformControlInput, PlatformControlOutput};
use crate::error::{Error, Result};
use crate::math::sin_cos;
use crate::scenario::{LoadedScenario, Scenario};
use crate::sim::{JointStep, Observer, PlantSample, RunSummary, Snapshot};
use crate::wire;

pub mod evolution;

/// Revision of the mm.v1 schemas this program writes ([`wire::RunHeader::format_version`]).
/// 2: `/reference` blocks follow the plant samples (entry k is sample `first_step + k`, from
/// sample 1), written with `/plant/state`; in 1 they rode with the joint blocks, one sample
/// late, and the last sample's was lost.
pub const FORMAT_VERSION: u32 = 2;

/// Every file's FileDescriptorSet for `schemas/` (imports included), as MCAP schema data.
pub const DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/mm_v1_descriptor_set.bin"));

/// The program identity stored in every file.
pub fn program_version() -> String {
    format!("mm {}", env!("CARGO_PKG_VERSION"))
}

/// Names of everything the file contains, shared with the readers.
pub mod names {
    pub const RUN: &str = "/run";
    pub const PRECOMPENSATOR_INPUT: &str = "/arm/precompensator/input";
    pub const PRECOMPENSATOR_OUTPUT: &str = "/arm/precompensator/output";
    pub const PID_INPUT: &str = "/arm/pid/input";
    pub const PID_OUTPUT: &str = "/arm/pid/output";
    pub const PLATFORM_INPUT: &str = "/platform/flc/input";
    pub const PLATFORM_OUTPUT: &str = "/platform/flc/output";
    pub const NETWORK_INPUT: &str = "/coordinator/nln/input";
    pub const NETWORK_OUTPUT: &str = "/coordinator/nln/output";
    pub const PLANT: &str = "/plant/state";
    pub const REFERENCE: &str = "/reference";
    pub const SNAPSHOT: &str = "/snapshot";
    pub const TF: &str = "/tf";
    pub const SCENE: &str = "/scene";
    pub const TOOL_PATH: &str = "/paths/tool";
    pub const PLATFORM_PATH: &str = "/paths/platform";
    pub const LOG: &str = "/log";
    pub const VIZ_TOOL: &str = "/viz/tool";
    pub const VIZ_JOINTS: &str = "/viz/joints";
    /// Metadata record names and attachment names.
    pub const META_SCENARIO: &str = "mm.scenario";
    pub const META_RULES: &str = "mm.rules";
    pub const META_BUILD: &str = "mm.build";
    pub const ATTACH_SCENARIO: &str = "scenario.toml";
    pub const ATTACH_PRECOMPENSATOR: &str = "precompensator.fcl";
    pub const ATTACH_PLATFORM: &str = "platform.fcl";
}

/// The writer settings, pinned: library string, chunking, compression level, and
/// single-threaded compression (multi-threaded zstd output depends on the thread count).
pub fn write_options(scenario: &Scenario) -> mcap::WriteOptions {
    pinned_write_options(scenario.recording.zstd_level)
}

/// [`write_options`] for any recording of this program.
pub fn pinned_write_options(zstd_level: i32) -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .library(program_version())
        .profile("")
        .compression(Some(mcap::Compression::Zstd))
        // zstd levels are signed (negative ones are its fast levels); `mcap` takes a u32 and
        // hands it to zstd `as i32`, so the two's-complement cast round-trips exactly.
        .compression_level(zstd_level as u32)
        .compression_threads(0)
        // Chunks are closed by simulated time (`recording.chunk_period_nanos`); this byte
        // bound only caps memory if a period holds unusually much.
        .chunk_size(Some(16 * 1024 * 1024))
        .use_chunks(true)
        .emit_statistics(true)
        .emit_summary_offsets(true)
        .emit_message_indexes(true)
        .emit_chunk_indexes(true)
        .emit_attachment_indexes(true)
        .emit_metadata_indexes(true)
        .repeat_channels(true)
        .repeat_schemas(true)
        .calculate_chunk_crcs(true)
        .calculate_data_section_crc(true)
        .calculate_summary_section_crc(true)
        .calculate_attachment_crcs(true)
}

/// What was written, for the user.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordReport {
    pub path: PathBuf,
    pub summary: RunSummary,
    pub messages: u64,
    pub bytes: u64,
}

/// Options for [`record_file`].
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// Overwrite an existing file.
    pub force: bool,
    /// Set (by a Ctrl-C handler) to end the run early; the file is still finished cleanly.
    pub stop: Option<Arc<AtomicBool>>,
}

/// Runs the scenario and records it to `path`. An existing file is refused unless `force`.
/// On a write failure the error names the file; what was written before it (every closed
/// chunk) stays readable.
pub fn record_file(loaded: &LoadedScenario, path: &Path, options: &RecordOptions) -> Result<RecordReport> {
    let file = create_output(path, options.force, "--out")?;
    let (summary, messages) = record_to(
        loaded,
        BufWriter::with_capacity(1 << 20, file),
        options.stop.clone(),
    )
    .map_err(|e| e.at(path))?;
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(RecordReport {
        path: path.to_path_buf(),
        summary,
        messages,
        bytes,
    })
}

/// Creates an output file, refusing an existing one unless `force`; `flag` is the option that
/// named it, for the error.
pub fn create_output(path: &Path, force: bool, flag: &str) -> Result<std::fs::File> {
    let mut open = std::fs::OpenOptions::new();
    open.write(true);
    if force {
        open.create(true).truncate(true);
    } else {
        open.create_new(true);
    }
    open.open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            Error::invalid(path, flag, "exists; pass --force to overwrite it")
        } else {
            Error::io(path, e)
        }
    })
}

/// Why writing stopped; mapped to [`Error`] with the path by the caller.
#[derive(Debug)]
pub enum RecordError {
    Io(std::io::Error),
    Mcap(mcap::McapError),
}

impl RecordError {
    /// The library error, naming the file being written.
    pub fn at(self, path: &Path) -> Error {
        match self {
            RecordError::Io(source) => Error::io(path, source),
            RecordError::Mcap(m) => Error::invalid(path, "mcap", m.to_string()),
        }
    }
}

impl From<mcap::McapError> for RecordError {
    fn from(e: mcap::McapError) -> Self {
        match e {
            mcap::McapError::Io(io) => RecordError::Io(io),
            other => RecordError::Mcap(other),
        }
    }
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
    let (mut writer, channels) = open_writer(loaded, out)?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Batch>(64);
    let failed = Arc::new(AtomicBool::new(false));
    std::thread::scope(|scope| {
        let writer_failed = failed.clone();
        let writing = std::thread::Builder::new()
            .name("mm-writer".into())
            .spawn_scoped(scope, move || {
                let mut result: std::result::Result<(), RecordError> = Ok(());
                for batch in rx {
                    if result.is_err() {
                        continue; // drain, so the producer never blocks on a dead writer
                    }
                    for item in batch.items {
                        let step = match item {
                            Outgoing::Message { header, bytes } => {
                                writer.write_to_known_channel(&header, &batch.bytes[bytes])
                            }
                            Outgoing::CloseChunk => writer.flush(),
                        };
                        if let Err(e) = step {
                            result = Err(e.into());
                            writer_failed.store(true, Ordering::Relaxed);
                            break;
                        }
                    }
                }
                // After a failure, only what was already flushed is kept: writing a summary
                // onto a failing device would fail too.
                result.and_then(|()| writer.finish().map(|_| ()).map_err(RecordError::from))
            })
            .map_err(RecordError::Io)?;
        let mut recorder = Recorder::new(loaded, channels, tx, failed.clone(), stop);
        let summary = crate::sim::run(loaded, &mut recorder);
        let messages = recorder.finish(&summary);
        let written = writing.join().expect("the writer thread does not panic");
        written.map(|()| (summary, messages))
    })
}

/// One unit of work for the writer thread: a message already encoded into its batch's
/// bytes, or the end of a chunk.
enum Outgoing {
    Message {
        header: mcap::records::MessageHeader,
        bytes: std::ops::Range<usize>,
    },
    CloseChunk,
}

/// What the simulation thread hands over at once: messages encoded back to back into one
/// buffer (one allocation per batch, not per message).
struct Batch {
    items: Vec<Outgoing>,
    bytes: Vec<u8>,
}

/// Messages are handed to the writer thread in batches of this many.
const BATCH: usize = 1024;

struct Channels {
    run: u16,
    precomp_in: u16,
    precomp_out: u16,
    pid_in: u16,
    pid_out: u16,
    platform_in: u16,
    platform_out: u16,
    network_in: u16,
    network_out: u16,
    plant: u16,
    reference: u16,
    snapshot: u16,
    tf: u16,
    scene: u16,
    tool_path: u16,
    platform_path: u16,
    log: u16,
    viz_tool: u16,
    viz_joints: u16,
}

/// The arm-rate blocks being filled (see schemas/mm/v1/recording.proto).
#[derive(Default)]
struct Blocks {
    precomp_in: wire::PrecompensatorInput,
    precomp_out: wire::PrecompensatorOutput,
    pid_in: wire::PidInput,
    pid_out: wire::PidOutput,
    reference: wire::Reference,
    plant: wire::PlantState,
}

/// What the visuals need of the scenario, copied out so drawing borrows nothing.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    link_lengths_m: [f64; 3],
    platform: (f64, f64, f64),
    line: [[f64; 3]; 2],
}

/// A simulation observer that writes everything it sees.
pub struct Recorder {
    geometry: Geometry,
    platform_params: crate::model::PlatformParams,
    ch: Channels,
    /// Per channel id, the last sequence number written.
    sequence: Vec<u32>,
    batch: Batch,
    tx: Option<std::sync::mpsc::SyncSender<Batch>>,
    failed: Arc<AtomicBool>,
    blocks: Blocks,
    scenario: Scenario,
    epoch_nanos: u64,
    arm_period_nanos: u64,
    steps_per_message: u32,
    next_chunk_nanos: u64,
    tool_path: std::collections::VecDeque<fg::Pose>,
    platform_path: std::collections::VecDeque<fg::Pose>,
    saturated: [bool; 3],
    messages: u64,
    stop: Option<Arc<AtomicBool>>,
}

/// A channel of one of Foxglove's types, with the schema the `foxglove` crate publishes.
fn foxglove_channel<T: Encode>(
    writer: &mut mcap::Writer<impl Write + Seek>,
    topic: &str,
) -> std::result::Result<u16, RecordError> {
    let schema = T::get_schema().expect("foxglove types carry their schema");
    let id = writer.add_schema(&schema.name, &schema.encoding, &schema.data)?;
    Ok(writer.add_channel(id, topic, "protobuf", &BTreeMap::new())?)
}

/// Creates the writer with the pinned options and writes everything that precedes the run:
/// schemas, channels, the scenario and rule bases as metadata and attachments.
fn open_writer<W: Write + Seek>(
    loaded: &LoadedScenario,
    out: W,
) -> std::result::Result<(mcap::Writer<W>, Channels), RecordError> {
    let s = &loaded.scenario;
    let mut writer = write_options(s).create(out)?;
    let no_meta = BTreeMap::new();
    let mm_channel =
        |w: &mut mcap::Writer<W>, message: &str, topic: &str| -> std::result::Result<u16, RecordError> {
            let schema = w.add_schema(&format!("mm.v1.{message}"), "protobuf", DESCRIPTOR_SET)?;
            Ok(w.add_channel(schema, topic, "protobuf", &no_meta)?)
        };
    use names::*;
    let ch = Channels {
        run: mm_channel(&mut writer, "RunHeader", RUN)?,
        precomp_in: mm_channel(&mut writer, "PrecompensatorInput", PRECOMPENSATOR_INPUT)?,
        precomp_out: mm_channel(&mut writer, "PrecompensatorOutput", PRECOMPENSATOR_OUTPUT)?,
        pid_in: mm_channel(&mut writer, "PidInput", PID_INPUT)?,
        pid_out: mm_channel(&mut writer, "PidOutput", PID_OUTPUT)?,
        platform_in: mm_channel(&mut writer, "PlatformControlInput", PLATFORM_INPUT)?,
        platform_out: mm_channel(&mut writer, "PlatformControlOutput", PLATFORM_OUTPUT)?,
        network_in: mm_channel(&mut writer, "NetworkInput", NETWORK_INPUT)?,
        network_out: mm_channel(&mut writer, "NetworkOutput", NETWORK_OUTPUT)?,
        plant: mm_channel(&mut writer, "PlantState", PLANT)?,
        reference: mm_channel(&mut writer, "Reference", REFERENCE)?,
        snapshot: mm_channel(&mut writer, "Snapshot", SNAPSHOT)?,
        viz_tool: mm_channel(&mut writer, "ToolTracking", VIZ_TOOL)?,
        viz_joints: mm_channel(&mut writer, "JointAngles", VIZ_JOINTS)?,
        tf: foxglove_channel::<fg::FrameTransforms>(&mut writer, TF)?,
        scene: foxglove_channel::<fg::SceneUpdate>(&mut writer, SCENE)?,
        tool_path: foxglove_channel::<fg::PosesInFrame>(&mut writer, TOOL_PATH)?,
        platform_path: foxglove_channel::<fg::PosesInFrame>(&mut writer, PLATFORM_PATH)?,
        log: foxglove_channel::<fg::Log>(&mut writer, LOG)?,
    };
    let epoch = s.timing.epoch_nanos;
    // Self-contained: the scenario with every default written out, both rule bases, and
    // the program, as metadata (for tools) and attachments (for people, in Foxglove).
    let scenario_toml = crate::scenario::to_toml(s);
    let meta = |pairs: &[(&str, &str)]| {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    };
    writer.write_metadata(&mcap::records::Metadata {
        name: META_SCENARIO.into(),
        metadata: meta(&[
            ("toml", &scenario_toml),
            ("origin", &loaded.origin.display().to_string()),
        ]),
    })?;
    writer.write_metadata(&mcap::records::Metadata {
        name: META_RULES.into(),
        metadata: meta(&[
            ("precompensator", &loaded.precompensator_rules.text),
            (
                "precompensator_origin",
                &loaded.precompensator_rules.origin.display().to_string(),
            ),
            ("platform", &loaded.platform_rules.text),
            (
                "platform_origin",
                &loaded.platform_rules.origin.display().to_string(),
            ),
        ]),
    })?;
    writer.write_metadata(&mcap::records::Metadata {
        name: META_BUILD.into(),
        metadata: meta(&[
            ("program", &program_version()),
            ("format_version", &FORMAT_VERSION.to_string()),
        ]),
    })?;
    for (name, media_type, data) in [
        (ATTACH_SCENARIO, "application/toml", scenario_toml.as_bytes()),
        (
            ATTACH_PRECOMPENSATOR,
            "text/plain",
            loaded.precompensator_rules.text.as_bytes(),
        ),
        (
            ATTACH_PLATFORM,
            "text/plain",
            loaded.platform_rules.text.as_bytes(),
        ),
    ] {
        writer.attach(&mcap::Attachment {
            log_time: epoch,
            create_time: epoch,
            name: name.into(),
            media_type: media_type.into(),
            data: std::borrow::Cow::Borrowed(data),
        })?;
    }

    Ok((writer, ch))
}

impl Recorder {
    fn new(
        loaded: &LoadedScenario,
        ch: Channels,
        tx: std::sync::mpsc::SyncSender<Batch>,
        failed: Arc<AtomicBool>,
        stop: Option<Arc<AtomicBool>>,
    ) -> Self {
        let s = &loaded.scenario;
        let epoch = s.timing.epoch_nanos;
        let steps_per_message = s.recording.arm_steps_per_message;
        let mut recorder = Recorder {
            geometry: Geometry {
                link_lengths_m: s.arm.link_lengths_m,
                platform: (
                    s.platform.wheel_radius_m,
                    s.platform.half_track_m,
                    s.platform.control_point_offset_m,
                ),
                line: [s.task.start_m, s.task.goal_m],
            },
            platform_params: s.platform.clone(),
            ch,
            sequence: Vec::new(),
            batch: Batch {
                items: Vec::with_capacity(BATCH),
                bytes: Vec::with_capacity(1 << 20),
            },
            tx: Some(tx),
            failed,
            blocks: Blocks::default(),
            epoch_nanos: epoch,
            arm_period_nanos: s.timing.arm_period_nanos,
            steps_per_message,
            next_chunk_nanos: s.recording.chunk_period_nanos,
            tool_path: Default::default(),
            platform_path: Default::default(),
            saturated: [false; 3],
            messages: 0,
            stop,
            scenario: s.clone(),
        };
        let total_steps = crate::sim::total_ticks(&s.timing);
        let header = wire::RunHeader {
            format_version: FORMAT_VERSION,
            program_version: program_version(),
            scenario_name: s.name.clone(),
            arm_period_nanos: s.timing.arm_period_nanos,
            coordinator_period_nanos: s.timing.coordinator_period_nanos,
            epoch_nanos: epoch,
            arm_steps: total_steps,
            arm_steps_per_message: steps_per_message,
            coordination_mode: s.coordination.mode.name().into(),
            joints: 3,
        };
        let run = recorder.ch.run;
        recorder.write_mm(run, 0, header);
        recorder.log(
            0,
            fg::log::Level::Info,
            format!("{}: run of {} s starts", s.name, s.timing.duration_s),
        );
        recorder
    }

    fn sequence(&mut self, channel: u16) -> u32 {
        let i = usize::from(channel);
        if self.sequence.len() <= i {
            self.sequence.resize(i + 1, 0);
        }
        self.sequence[i] += 1;
        self.sequence[i]
    }

    fn send(&mut self, item: Outgoing) {
        self.batch.items.push(item);
        if self.batch.items.len() >= BATCH {
            self.send_batch();
        }
    }

    fn send_batch(&mut self) {
        let next = Batch {
            items: Vec::with_capacity(BATCH),
            bytes: Vec::with_capacity(self.batch.bytes.capacity()),
        };
        let batch = std::mem::replace(&mut self.batch, next);
        if let Some(tx) = &self.tx {
            // A closed channel means the writer failed; `should_stop` ends the run.
            let _ = tx.send(batch);
        }
    }

    /// Queues the message whose encoding ends the batch's bytes, from `start` on.
    fn queue(&mut self, channel: u16, time_nanos: u64, start: usize) {
        let sequence = self.sequence(channel);
        let log_time = self.epoch_nanos + time_nanos;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time,
            publish_time: log_time,
        };
        self.messages += 1;
        let end = self.batch.bytes.len();
        self.send(Outgoing::Message {
            header,
            bytes: start..end,
        });
    }

    fn write_mm<M: Message>(&mut self, channel: u16, time_nanos: u64, message: M) {
        let start = self.batch.bytes.len();
        message
            .encode(&mut self.batch.bytes)
            .expect("a Vec grows as needed");
        self.queue(channel, time_nanos, start);
    }

    /// Foxglove's types implement both prost's `Message` and foxglove's `Encode`; this takes
    /// `Encode`, the one that matches the schema they publish.
    fn write_foxglove<T: Encode>(&mut self, channel: u16, time_nanos: u64, message: T) {
        let start = self.batch.bytes.len();
        let _ = Encode::encode(&message, &mut self.batch.bytes);
        self.queue(channel, time_nanos, start);
    }

    fn timestamp(&self, time_nanos: u64) -> Option<fg::Timestamp> {
        let t = self.epoch_nanos + time_nanos;
        Some(fg::Timestamp::new(
            (t / 1_000_000_000) as u32,
            (t % 1_000_000_000) as u32,
        ))
    }

    fn log(&mut self, time_nanos: u64, level: fg::log::Level, message: String) {
        let log = fg::Log {
            timestamp: self.timestamp(time_nanos),
            level: level as i32,
            message,
            name: "mm".into(),
            file: String::new(),
            line: 0,
        };
        let channel = self.ch.log;
        self.write_foxglove(channel, time_nanos, log);
    }

    fn time_of_step(&self, step: u64) -> u64 {
        step * self.arm_period_nanos
    }

    /// Hands a full block to the writer and starts an empty one.
    fn write_block<M: Message + Default>(
        &mut self,
        channel: u16,
        time_nanos: u64,
        pick: fn(&mut Blocks) -> &mut M,
    ) {
        let block = std::mem::take(pick(&mut self.blocks));
        self.write_mm(channel, time_nanos, block);
    }

    /// Writes the arm-rate blocks of joint steps (logged at the block's last step).
    fn flush_joint_blocks(&mut self) {
        let b = &self.blocks.precomp_in;
        if b.steps == 0 {
            return;
        }
        let t = self.time_of_step(b.first_step + b.steps as u64 - 1);
        self.write_block(self.ch.precomp_in, t, |b| &mut b.precomp_in);
        self.write_block(self.ch.precomp_out, t, |b| &mut b.precomp_out);
        self.write_block(self.ch.pid_in, t, |b| &mut b.pid_in);
        self.write_block(self.ch.pid_out, t, |b| &mut b.pid_out);
    }

    fn flush_plant_block(&mut self) {
        let p = &self.blocks.plant;
        if p.steps == 0 {
            return;
        }
        let t = self.time_of_step(p.first_step + p.steps as u64 - 1);
        self.write_block(self.ch.plant, t, |b| &mut b.plant);
        if self.blocks.reference.steps > 0 {
            self.write_block(self.ch.reference, t, |b| &mut b.reference);
        }
    }

    /// Closes the current chunk: everything up to here survives a crash.
    fn close_chunk(&mut self) {
        self.send(Outgoing::CloseChunk);
        self.send_batch();
    }

    fn visuals(&mut self, s: &PlantSample) {
        let t = s.time_nanos;
        let g = self.geometry;
        let [l1, l2, l3] = g.link_lengths_m;
        let q = s.arm.q_rad;
        let p = &s.platform;
        let tf =
            |parent: &str, child: &str, xyz: [f64; 3], rotation: fg::Quaternion, ts| fg::FrameTransform {
                timestamp: ts,
                parent_frame_id: parent.into(),
                child_frame_id: child.into(),
                translation: Some(fg::Vector3 {
                    x: xyz[0],
                    y: xyz[1],
                    z: xyz[2],
                }),
                rotation: Some(rotation),
            };
        let ts = self.timestamp(t);
        let transforms = fg::FrameTransforms {
            transforms: vec![
                tf(
                    "world",
                    "base_link",
                    [p.x_o_m, p.y_o_m, 0.0],
                    yaw(p.heading_rad),
                    ts,
                ),
                tf("base_link", "arm_base", [g.platform.2, 0.0, 0.0], identity(), ts),
                tf("arm_base", "link1", [0.0, 0.0, 0.0], yaw(q[0]), ts),
                tf("link1", "link2", [0.0, 0.0, l1], pitch(q[1]), ts),
                tf("link2", "link3", [l2, 0.0, 0.0], pitch(q[2]), ts),
                tf("link3", "tool", [l3, 0.0, 0.0], identity(), ts),
            ],
        };
        let ch = self.ch.tf;
        self.write_foxglove(ch, t, transforms);

        let d = s.desired_tool_world_m;
        let m = s.tool_world_m;
        let e = m - d;
        let tool = wire::ToolTracking {
            desired_x_m: d[0],
            desired_y_m: d[1],
            desired_z_m: d[2],
            x_m: m[0],
            y_m: m[1],
            z_m: m[2],
            error_x_m: e[0],
            error_y_m: e[1],
            error_z_m: e[2],
            error_m: e.norm(),
        };
        let ch = self.ch.viz_tool;
        self.write_mm(ch, t, tool);
        let joints = wire::JointAngles {
            theta1_rad: q[0],
            theta2_rad: q[1],
            theta3_rad: q[2],
            phi_rad: p.heading_rad,
        };
        let ch = self.ch.viz_joints;
        self.write_mm(ch, t, joints);

        let target = fg::SceneUpdate {
            deletions: vec![],
            entities: vec![fg::SceneEntity {
                timestamp: ts,
                frame_id: "world".into(),
                id: "target".into(),
                frame_locked: false,
                spheres: vec![fg::SpherePrimitive {
                    pose: Some(pose([d[0], d[1], d[2]], identity())),
                    size: Some(fg::Vector3 {
                        x: 0.04,
                        y: 0.04,
                        z: 0.04,
                    }),
                    color: Some(color(0.9, 0.2, 0.2, 0.9)),
                }],
                ..Default::default()
            }],
        };
        let ch = self.ch.scene;
        self.write_foxglove(ch, t, target);

        let r = self.scenario.recording;
        if t % r.path_sample_period_nanos == 0 {
            let (bx, by) = self.platform_params.control_point_m(p);
            for (path, pose) in [
                (&mut self.tool_path, pose([m[0], m[1], m[2]], identity())),
                (&mut self.platform_path, pose([bx, by, 0.0], yaw(p.heading_rad))),
            ] {
                if path.len() >= r.path_max_poses as usize {
                    path.pop_front();
                }
                path.push_back(pose);
            }
        }
    }

    /// The robot model (frame-locked to the TF frames, so it moves with /tf), the desired
    /// line, and the paths so far.
    fn scene(&mut self, t: u64) {
        let g = self.geometry;
        let [l1, l2, l3] = g.link_lengths_m;
        let ts = self.timestamp(t);
        let (r, track, d) = g.platform;
        let body_length = d + 0.25;
        let entity = |frame: &str, id: &str| fg::SceneEntity {
            timestamp: ts,
            frame_id: frame.into(),
            id: id.into(),
            frame_locked: true,
            ..Default::default()
        };
        let v3 = |x, y, z| Some(fg::Vector3 { x, y, z });
        let body = fg::SceneEntity {
            cubes: vec![fg::CubePrimitive {
                pose: Some(pose([0.5 * d, 0.0, r], identity())),
                size: v3(body_length, 2.0 * track - 0.06, 0.12),
                color: Some(color(0.3, 0.45, 0.7, 0.8)),
            }],
            cylinders: [-1.0, 1.0]
                .iter()
                .map(|side| fg::CylinderPrimitive {
                    // A cylinder's axis is its z; roll it onto the axle (y).
                    pose: Some(pose([0.0, side * track, r], roll(std::f64::consts::FRAC_PI_2))),
                    size: v3(2.0 * r, 2.0 * r, 0.04),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: Some(color(0.15, 0.15, 0.15, 1.0)),
                })
                .collect(),
            ..entity("base_link", "platform")
        };
        let link = |frame: &str, id: &str, from: [f64; 3], size: [f64; 3], c: fg::Color| fg::SceneEntity {
            cubes: vec![fg::CubePrimitive {
                pose: Some(pose(from, identity())),
                size: v3(size[0], size[1], size[2]),
                color: Some(c),
            }],
            ..entity(frame, id)
        };
        let line = fg::SceneEntity {
            frame_id: "world".into(),
            frame_locked: false,
            lines: vec![fg::LinePrimitive {
                r#type: fg::line_primitive::Type::LineStrip as i32,
                pose: Some(pose([0.0; 3], identity())),
                thickness: 0.01,
                scale_invariant: false,
                points: g
                    .line
                    .iter()
                    .map(|p| fg::Point3 {
                        x: p[0],
                        y: p[1],
                        z: p[2],
                    })
                    .collect(),
                color: Some(color(0.2, 0.8, 0.3, 0.8)),
                ..Default::default()
            }],
            ..entity("world", "desired_line")
        };
        let update = fg::SceneUpdate {
            deletions: vec![],
            entities: vec![
                body,
                link(
                    "link1",
                    "link1",
                    [0.0, 0.0, 0.5 * l1],
                    [0.08, 0.08, l1],
                    color(0.8, 0.6, 0.2, 1.0),
                ),
                link(
                    "link2",
                    "link2",
                    [0.5 * l2, 0.0, 0.0],
                    [l2, 0.05, 0.05],
                    color(0.85, 0.5, 0.1, 1.0),
                ),
                link(
                    "link3",
                    "link3",
                    [0.5 * l3, 0.0, 0.0],
                    [l3, 0.04, 0.04],
                    color(0.9, 0.4, 0.1, 1.0),
                ),
                line,
            ],
        };
        let ch = self.ch.scene;
        self.write_foxglove(ch, t, update);
        for (ch, poses) in [
            (self.ch.tool_path, self.tool_path.iter().cloned().collect()),
            (
                self.ch.platform_path,
                self.platform_path.iter().cloned().collect(),
            ),
        ] {
            let path = fg::PosesInFrame {
                timestamp: ts,
                frame_id: "world".into(),
                poses,
            };
            self.write_foxglove(ch, t, path);
        }
    }

    /// Writes what is still buffered, the run's last log line and the summary section.
    fn finish(mut self, summary: &RunSummary) -> u64 {
        self.flush_joint_blocks();
        self.flush_plant_block();
        let t = summary.arm_steps * self.arm_period_nanos;
        self.scene(t);
        let e = &summary.after_settle;
        let how = if summary.stopped_early {
            "stopped early"
        } else {
            "finished"
        };
        self.log(
            t,
            fg::log::Level::Info,
            format!(
                "run {how} after {:.3} s: tool error after {:.1} s RMS {:.4} mm, max {:.4} mm",
                summary.duration_s,
                summary.settle_s,
                e.rms_m() * 1e3,
                e.max_m * 1e3
            ),
        );
        self.send_batch();
        // Dropping the sender ends the writer thread's loop; it then writes the summary.
        self.tx = None;
        self.messages
    }
}

fn yaw(angle_rad: f64) -> fg::Quaternion {
    let (s, c) = sin_cos(0.5 * angle_rad);
    fg::Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

/// Rotation about +y: positive angles turn +x towards −z, i.e. lower the arm (θ2, θ3).
fn pitch(angle_rad: f64) -> fg::Quaternion {
    let (s, c) = sin_cos(0.5 * angle_rad);
    fg::Quaternion {
        x: 0.0,
        y: s,
        z: 0.0,
        w: c,
    }
}

fn roll(angle_rad: f64) -> fg::Quaternion {
    let (s, c) = sin_cos(0.5 * angle_rad);
    fg::Quaternion {
        x: s,
        y: 0.0,
        z: 0.0,
        w: c,
    }
}

fn identity() -> fg::Quaternion {
    fg::Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    }
}

fn pose(xyz: [f64; 3], orientation: fg::Quaternion) -> fg::Pose {
    fg::Pose {
        position: Some(fg::Vector3 {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
        }),
        orientation: Some(orientation),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> fg::Color {
    fg::Color { r, g, b, a }
}

impl Observer for Recorder {
    fn coordinator(&mut self, time_nanos: u64, input: &NetworkInput, output: &NetworkOutput) {
        let step = time_nanos / self.arm_period_nanos;
        let (i, o) = (self.ch.network_in, self.ch.network_out);
        self.write_mm(i, time_nanos, wire_network_input(step, input));
        self.write_mm(o, time_nanos, wire_network_output(step, output));
        if output.final_error_m > self.scenario.network.tolerance_m
            && output.iterations >= self.scenario.network.max_iterations
        {
            self.log(
                time_nanos,
                fg::log::Level::Warning,
                format!(
                    "network stopped at its budget of {} iterations {:.3e} m from the target",
                    output.iterations, output.final_error_m
                ),
            );
        }
    }

    fn platform_control(
        &mut self,
        time_nanos: u64,
        input: &PlatformControlInput,
        output: &PlatformControlOutput,
    ) {
        let step = time_nanos / self.arm_period_nanos;
        let (i, o) = (self.ch.platform_in, self.ch.platform_out);
        self.write_mm(
            i,
            time_nanos,
            wire::PlatformControlInput {
                step,
                goal_x_m: input.goal_x_m,
                goal_y_m: input.goal_y_m,
                b_x_m: input.b_x_m,
                b_y_m: input.b_y_m,
                heading_rad: input.heading_rad,
            },
        );
        self.write_mm(
            o,
            time_nanos,
            wire::PlatformControlOutput {
                step,
                rho_m: output.rho_m,
                bearing_deg: output.bearing_deg,
                steering_deg: output.steering_deg,
                speed_mps: output.speed_mps,
                yaw_rate_rad_per_s: output.yaw_rate_rad_per_s,
                wheel_right_rad_per_s: output.wheels.right_rad_per_s,
                wheel_left_rad_per_s: output.wheels.left_rad_per_s,
            },
        );
    }

    fn joint(&mut self, time_nanos: u64, s: &JointStep) {
        let step = time_nanos / self.arm_period_nanos;
        let b = &mut self.blocks;
        if s.joint == 0 {
            if b.precomp_in.steps == 0 {
                // One allocation per vector per block, not a chain of regrowths.
                let n = 3 * self.steps_per_message as usize;
                for v in [
                    &mut b.precomp_in.desired_rad,
                    &mut b.precomp_in.measured_rad,
                    &mut b.precomp_out.error_rad,
                    &mut b.precomp_out.delta_error_rad,
                    &mut b.precomp_out.correction_rad,
                    &mut b.precomp_out.corrected_rad,
                    &mut b.pid_in.error_rad,
                    &mut b.pid_in.error_rate_rad_per_s,
                    &mut b.pid_out.torque_nm,
                    &mut b.pid_out.unsaturated_torque_nm,
                ] {
                    v.reserve_exact(n);
                }
                b.pid_out.saturated.reserve_exact(n);
                b.precomp_in.first_step = step;
                b.precomp_out.first_step = step;
                b.pid_in.first_step = step;
                b.pid_out.first_step = step;
                b.pid_in.dt_s = s.pid_input.dt_s;
            }
            for m in [
                &mut b.precomp_in.steps,
                &mut b.precomp_out.steps,
                &mut b.pid_in.steps,
                &mut b.pid_out.steps,
            ] {
                *m += 1;
            }
        }
        b.precomp_in.desired_rad.push(s.precompensator_input.desired_rad);
        b.precomp_in
            .measured_rad
            .push(s.precompensator_input.measured_rad);
        let po = &s.precompensator_output;
        b.precomp_out.error_rad.push(po.error_rad);
        b.precomp_out.delta_error_rad.push(po.delta_error_rad);
        b.precomp_out.correction_rad.push(po.correction_rad);
        b.precomp_out.corrected_rad.push(po.corrected_rad);
        b.pid_in.error_rad.push(s.pid_input.error_rad);
        b.pid_in
            .error_rate_rad_per_s
            .push(s.pid_input.error_rate_rad_per_s);
        b.pid_out.torque_nm.push(s.pid_output.torque_nm);
        b.pid_out
            .unsaturated_torque_nm
            .push(s.pid_output.unsaturated_torque_nm);
        b.pid_out.saturated.push(s.pid_output.saturated);
        if s.pid_output.saturated != self.saturated[s.joint] {
            self.saturated[s.joint] = s.pid_output.saturated;
            let what = if s.pid_output.saturated {
                "saturates"
            } else {
                "leaves saturation"
            };
            self.log(
                time_nanos,
                fg::log::Level::Warning,
                format!("joint {} torque {what}", s.joint + 1),
            );
        }
        if s.joint == 2 && self.blocks.precomp_in.steps >= self.steps_per_message {
            self.flush_joint_blocks();
        }
    }

    fn plant(&mut self, s: &PlantSample) {
        let index = s.time_nanos / self.arm_period_nanos;
        let p = &mut self.blocks.plant;
        if p.steps == 0 {
            p.first_step = index;
            let n = self.steps_per_message as usize;
            for v in [
                &mut p.q_rad,
                &mut p.qd_rad_per_s,
                &mut p.qdd_rad_per_s2,
                &mut p.applied_torque_nm,
                &mut p.friction_torque_nm,
                &mut p.tool_m,
            ] {
                v.reserve_exact(3 * n);
            }
            for v in [
                &mut p.x_o_m,
                &mut p.y_o_m,
                &mut p.heading_rad,
                &mut p.wheel_right_rad,
                &mut p.wheel_left_rad,
                &mut p.wheel_right_rad_per_s,
                &mut p.wheel_left_rad_per_s,
            ] {
                v.reserve_exact(n);
            }
        }
        p.steps += 1;
        p.q_rad.extend_from_slice(s.arm.q_rad.as_slice());
        p.qd_rad_per_s.extend_from_slice(s.arm.qd_rad_per_s.as_slice());
        p.qdd_rad_per_s2.extend_from_slice(s.qdd_rad_per_s2.as_slice());
        p.applied_torque_nm
            .extend_from_slice(s.applied_torque_nm.as_slice());
        p.friction_torque_nm
            .extend_from_slice(s.friction_torque_nm.as_slice());
        p.x_o_m.push(s.platform.x_o_m);
        p.y_o_m.push(s.platform.y_o_m);
        p.heading_rad.push(s.platform.heading_rad);
        p.wheel_right_rad.push(s.platform.wheel_right_rad);
        p.wheel_left_rad.push(s.platform.wheel_left_rad);
        p.wheel_right_rad_per_s.push(s.wheels.right_rad_per_s);
        p.wheel_left_rad_per_s.push(s.wheels.left_rad_per_s);
        p.tool_m.extend_from_slice(s.tool_world_m.as_slice());
        // The desired tool position belongs to the samples after a step (from sample 1),
        // in blocks alongside the plant's.
        if index > 0 {
            let r = &mut self.blocks.reference;
            if r.steps == 0 {
                r.first_step = index;
                r.desired_tool_m
                    .reserve_exact(3 * self.steps_per_message as usize);
            }
            r.steps += 1;
            r.desired_tool_m
                .extend_from_slice(s.desired_tool_world_m.as_slice());
        }
        // The initial state alone, then blocks that end with each joint block.
        if index == 0 || p.steps >= self.steps_per_message {
            self.flush_plant_block();
        }
        let r = self.scenario.recording;
        if s.time_nanos % r.visual_period_nanos == 0 {
            self.visuals(s);
        }
        if s.time_nanos % r.scene_period_nanos == 0 {
            self.scene(s.time_nanos);
        }
        if s.time_nanos >= self.next_chunk_nanos {
            self.next_chunk_nanos += r.chunk_period_nanos;
            self.close_chunk();
        }
    }

    fn wants_snapshot(&self, tick: u64) -> bool {
        (tick * self.arm_period_nanos) % self.scenario.recording.snapshot_period_nanos == 0
    }

    fn snapshot(&mut self, s: &Snapshot) {
        let t = s.tick * self.arm_period_nanos;
        let ch = self.ch.snapshot;
        self.write_mm(ch, t, wire_snapshot(s));
    }

    fn should_stop(&self) -> bool {
        self.failed.load(Ordering::Relaxed) || self.stop.as_ref().is_some_and(|f| f.load(Ordering::Relaxed))
    }
}

fn wire_network_input(step: u64, i: &NetworkInput) -> wire::NetworkInput {
    wire::NetworkInput {
        step,
        q: i.q.to_vec(),
        heading_rad: i.heading_rad,
        target_m: i.target_m.to_vec(),
    }
}

fn wire_network_output(step: u64, o: &NetworkOutput) -> wire::NetworkOutput {
    wire::NetworkOutput {
        step,
        weights: o.weights.to_vec(),
        arm_q_rad: o.reference.arm_q_rad.to_vec(),
        arm_heading_world_rad: o.reference.arm_heading_world_rad,
        b_x_m: o.reference.b_x_m,
        b_y_m: o.reference.b_y_m,
        initial_error_m: o.initial_error_m,
        final_error_m: o.final_error_m,
        iterations: o.iterations,
        accepted: o.accepted,
    }
}

/// The inverse of [`wire_snapshot`]; `None` when an array has the wrong length.
pub fn model_snapshot(w: &wire::Snapshot) -> Option<Snapshot> {
    fn arr<const N: usize>(v: &[f64]) -> Option<[f64; N]> {
        v.try_into().ok()
    }
    let vec3 = |v: &[f64]| arr::<3>(v).map(nalgebra::Vector3::from);
    let previous = if w.precompensator_started {
        arr::<3>(&w.precompensator_previous_error_rad)?.map(Some)
    } else {
        [None; 3]
    };
    let last_reference = match (&w.last_reference, w.has_last_reference) {
        (Some(r), true) => Some(crate::control::network::CoordinatedReference {
            arm_q_rad: arr(&r.arm_q_rad)?,
            arm_heading_world_rad: r.arm_heading_world_rad,
            b_x_m: r.b_x_m,
            b_y_m: r.b_y_m,
        }),
        (_, true) => return None,
        _ => None,
    };
    Some(Snapshot {
        tick: w.step,
        arm: crate::model::ArmState {
            q_rad: vec3(&w.arm_q_rad)?,
            qd_rad_per_s: vec3(&w.arm_qd_rad_per_s)?,
        },
        platform: crate::model::PlatformState {
            x_o_m: w.x_o_m,
            y_o_m: w.y_o_m,
            heading_rad: w.heading_rad,
            wheel_right_rad: w.wheel_right_rad,
            wheel_left_rad: w.wheel_left_rad,
        },
        wheels: crate::model::WheelSpeeds {
            right_rad_per_s: w.wheel_right_rad_per_s,
            left_rad_per_s: w.wheel_left_rad_per_s,
        },
        pid_integral_rad_s: arr(&w.pid_integral_rad_s)?,
        precompensator_previous_error_rad: previous,
        network_learning_rate: w.network_learning_rate,
        arm_reference_from_rad: arr(&w.arm_reference_from_rad)?,
        arm_reference_rate_rad_per_s: arr(&w.arm_reference_rate_rad_per_s)?,
        b_reference_from_m: arr(&w.b_reference_from_m)?,
        b_reference_rate_mps: arr(&w.b_reference_rate_mps)?,
        last_reference,
        last_applied_torque_nm: vec3(&w.last_applied_torque_nm)?,
    })
}

/// A snapshot on the wire (`/snapshot`).
pub fn wire_snapshot(s: &Snapshot) -> wire::Snapshot {
    let started = s.precompensator_previous_error_rad.iter().all(Option::is_some);
    wire::Snapshot {
        step: s.tick,
        arm_q_rad: s.arm.q_rad.as_slice().to_vec(),
        arm_qd_rad_per_s: s.arm.qd_rad_per_s.as_slice().to_vec(),
        x_o_m: s.platform.x_o_m,
        y_o_m: s.platform.y_o_m,
        heading_rad: s.platform.heading_rad,
        wheel_right_rad: s.platform.wheel_right_rad,
        wheel_left_rad: s.platform.wheel_left_rad,
        wheel_right_rad_per_s: s.wheels.right_rad_per_s,
        wheel_left_rad_per_s: s.wheels.left_rad_per_s,
        pid_integral_rad_s: s.pid_integral_rad_s.to_vec(),
        precompensator_previous_error_rad: if started {
            s.precompensator_previous_error_rad
                .iter()
                .map(|e| e.unwrap_or(0.0))
                .collect()
        } else {
            Vec::new()
        },
        precompensator_started: started,
        network_learning_rate: s.network_learning_rate,
        arm_reference_from_rad: s.arm_reference_from_rad.to_vec(),
        arm_reference_rate_rad_per_s: s.arm_reference_rate_rad_per_s.to_vec(),
        b_reference_from_m: s.b_reference_from_m.to_vec(),
        b_reference_rate_mps: s.b_reference_rate_mps.to_vec(),
        has_last_reference: s.last_reference.is_some(),
        last_reference: s.last_reference.map(|r| wire::NetworkOutput {
            arm_q_rad: r.arm_q_rad.to_vec(),
            arm_heading_world_rad: r.arm_heading_world_rad,
            b_x_m: r.b_x_m,
            b_y_m: r.b_y_m,
            ..Default::default()
        }),
        last_applied_torque_nm: s.last_applied_torque_nm.as_slice().to_vec(),
    }
}
