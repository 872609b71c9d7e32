//! The writer side of a recording: the MCAP writer with the pinned options, everything that
//! precedes the run (schemas, channels, metadata, attachments), and the thread that
//! compresses and writes the batches the recorder hands over, in order.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;

use foxglove::messages as fg;
use foxglove::Encode;

use crate::error::Error;
use crate::format::{names, program_version, write_options, DESCRIPTOR_SET, FORMAT_VERSION};
use crate::scenario::LoadedScenario;

/// Why writing stopped; mapped to [`Error`] with the path by the caller.
#[derive(Debug)]
pub enum RecordError {
    /// The output device failed.
    Io(std::io::Error),
    /// The MCAP writer refused (for example a record too large).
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

/// One unit of work for the writer thread: a message already encoded into its batch's
/// bytes, or the end of a chunk.
pub(super) enum Outgoing {
    Message {
        header: mcap::records::MessageHeader,
        bytes: std::ops::Range<usize>,
    },
    CloseChunk,
}

/// What the simulation thread hands over at once: messages encoded back to back into one
/// buffer (one allocation per batch, not per message).
pub(super) struct Batch {
    pub(super) items: Vec<Outgoing>,
    pub(super) bytes: Vec<u8>,
}

/// Messages are handed to the writer thread in batches of this many.
pub(super) const BATCH: usize = 1024;

/// Writes the batches in order until the sender is dropped, then the summary section. After
/// a failure it drains the channel (so the producer never blocks on a dead writer) and sets
/// `failed` (so the simulation stops). Never inlined: it is called once per file, and its own
/// frame lets the instruction budgets (`tests/budgets.rs`) count the writer thread.
#[inline(never)]
pub(super) fn write_batches<W: Write + Seek>(
    mut writer: mcap::Writer<W>,
    rx: Receiver<Batch>,
    failed: &AtomicBool,
) -> Result<(), RecordError> {
    let mut result: Result<(), RecordError> = Ok(());
    for batch in rx {
        if result.is_err() {
            continue;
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
                failed.store(true, Ordering::Relaxed);
                break;
            }
        }
    }
    // After a failure, only what was already flushed is kept: writing a summary onto a
    // failing device would fail too.
    result.and_then(|()| writer.finish().map(|_| ()).map_err(RecordError::from))
}

/// The channel ids of a run file, in the order they are created.
pub(super) struct Channels {
    pub(super) run: u16,
    pub(super) precomp_in: u16,
    pub(super) precomp_out: u16,
    pub(super) pid_in: u16,
    pub(super) pid_out: u16,
    pub(super) platform_in: u16,
    pub(super) platform_out: u16,
    pub(super) network_in: u16,
    pub(super) network_out: u16,
    pub(super) plant: u16,
    pub(super) reference: u16,
    pub(super) snapshot: u16,
    pub(super) tf: u16,
    pub(super) scene: u16,
    pub(super) tool_path: u16,
    pub(super) platform_path: u16,
    pub(super) log: u16,
    pub(super) viz_tool: u16,
    pub(super) viz_joints: u16,
}

/// A channel of one of Foxglove's types, with the schema the `foxglove` crate publishes.
fn foxglove_channel<T: Encode>(
    writer: &mut mcap::Writer<impl Write + Seek>,
    topic: &str,
) -> Result<u16, RecordError> {
    let schema = T::get_schema().expect("foxglove types carry their schema");
    let id = writer.add_schema(&schema.name, &schema.encoding, &schema.data)?;
    Ok(writer.add_channel(id, topic, "protobuf", &BTreeMap::new())?)
}

/// Creates the writer with the pinned options and writes everything that precedes the run:
/// schemas, channels, the scenario and rule bases as metadata and attachments.
pub(super) fn open_writer<W: Write + Seek>(
    loaded: &LoadedScenario,
    out: W,
) -> Result<(mcap::Writer<W>, Channels), RecordError> {
    let s = &loaded.scenario;
    let mut writer = write_options(s).create(out)?;
    let no_meta = BTreeMap::new();
    let mm_channel = |w: &mut mcap::Writer<W>, message: &str, topic: &str| -> Result<u16, RecordError> {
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
