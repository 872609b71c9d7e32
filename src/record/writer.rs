//! The writer side of a recording: the MCAP writer with the pinned options, everything that
//! precedes the run (schemas, channels, metadata, attachments), and the thread that
//! compresses and writes the batches the recorder hands over, in order.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;

use foxglove::messages as fg;
use foxglove::Encode;

use super::live::{ChannelInfo, LiveServer};
use crate::error::Error;
use crate::format::{names, DESCRIPTOR_SET};
use crate::scenario::LoadedScenario;

/// Why writing stopped; mapped to [`Error`] with the path by the caller.
#[derive(Debug)]
pub enum RecordError {
    /// The output device failed.
    Io(std::io::Error),
    /// The MCAP writer refused (for example a record too large).
    Mcap(mcap::McapError),
    /// The live view could not serve the file's channels.
    Live(String),
}

impl RecordError {
    /// The library error, naming the file being written.
    pub fn at(self, path: &Path) -> Error {
        match self {
            RecordError::Io(source) => Error::io(path, source),
            RecordError::Mcap(m) => Error::invalid(path, "mcap", m.to_string()),
            RecordError::Live(m) => Error::invalid(path, "--live", m),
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
    writer: mcap::Writer<W>,
    rx: Receiver<Batch>,
    failed: &AtomicBool,
    live: Option<&LiveServer>,
) -> Result<(), RecordError> {
    let mut batches = BatchWriter::new(writer, live);
    for batch in rx {
        batches.write(batch, failed);
    }
    batches.finish()
}

/// The MCAP writer's side of a recording, batch by batch: on the writer thread
/// ([`write_batches`]) or, for a recording that has no second core to go to (a sweep's runs),
/// on the simulation's own.
pub(super) struct BatchWriter<'l, W: Write + Seek> {
    writer: mcap::Writer<W>,
    live: Option<&'l LiveServer>,
    result: Result<(), RecordError>,
}

impl<'l, W: Write + Seek> BatchWriter<'l, W> {
    pub(super) fn new(writer: mcap::Writer<W>, live: Option<&'l LiveServer>) -> Self {
        BatchWriter {
            writer,
            live,
            result: Ok(()),
        }
    }

    /// Writes one batch; after a failure, nothing more (and `failed` is set).
    pub(super) fn write(&mut self, batch: Batch, failed: &AtomicBool) {
        if self.result.is_err() {
            return;
        }
        for item in batch.items {
            let step = match item {
                Outgoing::Message { header, bytes } => {
                    let data = &batch.bytes[bytes];
                    if let Some(live) = self.live {
                        live.log(header.channel_id, header.log_time, data);
                    }
                    self.writer.write_to_known_channel(&header, data)
                }
                Outgoing::CloseChunk => self.writer.flush(),
            };
            if let Err(e) = step {
                self.result = Err(e.into());
                failed.store(true, Ordering::Relaxed);
                return;
            }
        }
    }

    /// The summary section, unless writing failed: after a failure, only what was already
    /// flushed is kept, since writing a summary onto a failing device would fail too.
    pub(super) fn finish(mut self) -> Result<(), RecordError> {
        self.result
            .and_then(|()| self.writer.finish().map(|_| ()).map_err(RecordError::from))
    }
}

/// The channel ids of a run file, in the order they are created, and what a live view
/// advertises of them.
pub(super) struct Channels {
    pub(super) infos: Vec<ChannelInfo>,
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

/// Adds the file's channels, each with its schema, and notes them for a live view.
struct Registry<'w, W: Write + Seek> {
    writer: &'w mut mcap::Writer<W>,
    infos: Vec<ChannelInfo>,
}

impl<W: Write + Seek> Registry<'_, W> {
    fn add(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_data: Cow<'static, [u8]>,
    ) -> Result<u16, RecordError> {
        let schema = self.writer.add_schema(schema_name, "protobuf", &schema_data)?;
        let id = self
            .writer
            .add_channel(schema, topic, "protobuf", &BTreeMap::new())?;
        self.infos.push(ChannelInfo {
            id,
            topic: topic.into(),
            schema_name: schema_name.into(),
            schema_encoding: "protobuf".into(),
            schema_data,
        });
        Ok(id)
    }

    /// A channel of one of mm's messages.
    fn mm(&mut self, message: &str, topic: &str) -> Result<u16, RecordError> {
        self.add(topic, &format!("mm.v1.{message}"), Cow::Borrowed(DESCRIPTOR_SET))
    }

    /// A channel of one of Foxglove's types, with the schema the `foxglove` crate publishes.
    fn foxglove<T: Encode>(&mut self, topic: &str) -> Result<u16, RecordError> {
        let schema = T::get_schema().expect("foxglove types carry their schema");
        self.add(topic, &schema.name, schema.data)
    }
}

/// Creates the writer with the pinned options and writes everything that precedes the run:
/// the scenario and rule bases as metadata and attachments, then the schemas and channels.
pub(super) fn open_writer<W: Write + Seek>(
    loaded: &LoadedScenario,
    out: W,
    options: mcap::WriteOptions,
) -> Result<(mcap::Writer<W>, Channels), RecordError> {
    let mut writer = options.create(out)?;
    // The header records first, while no chunk is open: metadata and attachments close the
    // open chunk, and a chunk of schemas and channels alone would give viewers a time range
    // from 0 (ARCHITECTURE.md, "The file"). The schemas and channels then open the first
    // chunk, with the first messages.
    crate::format::header::Header::of_run(loaded).write(&mut writer, loaded.scenario.timing.epoch_nanos)?;
    let channels = register_channels(&mut writer)?;
    Ok((writer, channels))
}

/// Every schema and channel a run writes, in the order readers have always seen them.
fn register_channels<W: Write + Seek>(writer: &mut mcap::Writer<W>) -> Result<Channels, RecordError> {
    use names::*;
    let mut r = Registry {
        writer,
        infos: Vec::new(),
    };
    let ch = Channels {
        run: r.mm("RunHeader", RUN)?,
        precomp_in: r.mm("PrecompensatorInput", PRECOMPENSATOR_INPUT)?,
        precomp_out: r.mm("PrecompensatorOutput", PRECOMPENSATOR_OUTPUT)?,
        pid_in: r.mm("PidInput", PID_INPUT)?,
        pid_out: r.mm("PidOutput", PID_OUTPUT)?,
        platform_in: r.mm("PlatformControlInput", PLATFORM_INPUT)?,
        platform_out: r.mm("PlatformControlOutput", PLATFORM_OUTPUT)?,
        network_in: r.mm("NetworkInput", NETWORK_INPUT)?,
        network_out: r.mm("NetworkOutput", NETWORK_OUTPUT)?,
        plant: r.mm("PlantState", PLANT)?,
        reference: r.mm("Reference", REFERENCE)?,
        snapshot: r.mm("Snapshot", SNAPSHOT)?,
        viz_tool: r.mm("ToolTracking", VIZ_TOOL)?,
        viz_joints: r.mm("JointAngles", VIZ_JOINTS)?,
        tf: r.foxglove::<fg::FrameTransforms>(TF)?,
        scene: r.foxglove::<fg::SceneUpdate>(SCENE)?,
        tool_path: r.foxglove::<fg::PosesInFrame>(TOOL_PATH)?,
        platform_path: r.foxglove::<fg::PosesInFrame>(PLATFORM_PATH)?,
        log: r.foxglove::<fg::Log>(LOG)?,
        infos: r.infos,
    };
    Ok(ch)
}
