//! Recording an evolution run: one `mm.v1.EvolutionGeneration` per generation, with the
//! config, the seed, the scenario and the base rule base as metadata, and the evolved rule
//! base as an attachment. log_time is the epoch plus one second per generation, so Foxglove's
//! plots show the run with generations along the time axis.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use prost::Message;

use super::Generation;
use crate::error::{Error, Result};
pub(crate) use crate::format::header::EvolutionHeader;
pub use crate::format::names::{ATTACH_CONFIG, ATTACH_RESULT, GENERATION, META_EVOLUTION};
use crate::format::{pinned_write_options, EVOLUTION_DESCRIPTOR_SET};
use crate::fsutil::Output;
use crate::record::RecordError;
use crate::wire;

/// Spacing of generations on the time axis.
const GENERATION_NANOS: u64 = 1_000_000_000;

/// A generation as the file and the live view carry it, with its log_time.
pub(crate) fn generation_message(
    algorithm: &str,
    epoch_nanos: u64,
    g: &Generation,
) -> (u64, wire::EvolutionGeneration) {
    let message = wire::EvolutionGeneration {
        generation: g.generation,
        algorithm: algorithm.into(),
        evaluations: g.evaluations,
        best_fitness: g.best,
        mean_fitness: g.mean,
        worst_fitness: g.worst,
        diversity: g.diversity,
        best_consequents: g.best_consequents.clone(),
        best_sigmas_deg: g.best_sigmas.clone(),
    };
    (epoch_nanos + u64::from(g.generation) * GENERATION_NANOS, message)
}

/// The live view's one channel: the file's, under the id it has there.
pub(crate) fn live_channel() -> crate::record::live::ChannelInfo {
    crate::record::live::ChannelInfo {
        id: LIVE_CHANNEL_ID,
        topic: GENERATION.into(),
        schema_name: "mm.v1.EvolutionGeneration".into(),
        schema_encoding: "protobuf".into(),
        schema_data: std::borrow::Cow::Borrowed(EVOLUTION_DESCRIPTOR_SET),
    }
}

/// The id [`live_channel`] has (any id works for one channel).
pub(crate) const LIVE_CHANNEL_ID: u16 = 1;

/// Writes an evolution run's MCAP file, one generation at a time.
pub(crate) struct EvolutionRecorder<W: Write + Seek> {
    path: PathBuf,
    writer: mcap::Writer<W>,
    channel: u16,
    algorithm: &'static str,
    epoch_nanos: u64,
    sequence: u32,
    last_time_nanos: u64,
    /// A file output, renamed into place by [`EvolutionRecorder::finish`].
    output: Option<Output>,
}

impl EvolutionRecorder<BufWriter<File>> {
    /// Creates the file (refused if it exists, unless `force`) and writes the header records.
    pub fn create(path: &Path, force: bool, header: &EvolutionHeader) -> Result<Self> {
        let output = Output::new(path, force, "--record")?.keep_partial();
        let mut recorder = Self::new(path, BufWriter::new(output.create()?), header)?;
        recorder.output = Some(output);
        Ok(recorder)
    }
}

impl<W: Write + Seek> EvolutionRecorder<W> {
    /// Writes the header records into any seekable writer; `path` names it in errors.
    pub fn new(path: &Path, out: W, header: &EvolutionHeader) -> Result<Self> {
        let fail = |e: RecordError| e.at(path);
        let mut writer = pinned_write_options(1).create(out).map_err(|e| fail(e.into()))?;
        let open = |writer: &mut mcap::Writer<W>| -> std::result::Result<u16, RecordError> {
            crate::format::header::Header::of_evolution(header).write(writer, header.epoch_nanos)?;
            // The schema and channel last: they open the first chunk, which the first
            // generation then fills (a chunk without messages would start the viewer's time
            // range at 0).
            let schema =
                writer.add_schema("mm.v1.EvolutionGeneration", "protobuf", EVOLUTION_DESCRIPTOR_SET)?;
            let channel = writer.add_channel(schema, GENERATION, "protobuf", &BTreeMap::new())?;
            Ok(channel)
        };
        let channel = open(&mut writer).map_err(fail)?;
        Ok(EvolutionRecorder {
            path: path.to_path_buf(),
            writer,
            channel,
            algorithm: header.algorithm,
            epoch_nanos: header.epoch_nanos,
            sequence: 0,
            last_time_nanos: header.epoch_nanos,
            output: None,
        })
    }

    /// Writes one generation.
    pub fn write(&mut self, g: &Generation) -> Result<()> {
        let (t, message) = generation_message(self.algorithm, self.epoch_nanos, g);
        self.last_time_nanos = t;
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.sequence += 1;
        self.writer
            .write_to_known_channel(&header, &message.encode_to_vec())
            .map_err(|e| RecordError::from(e).at(&self.path))
    }

    /// Attaches the evolved rule base and writes the summary.
    pub fn finish(mut self, evolved_fcl: &str) -> Result<()> {
        let path = self.path.clone();
        let output = self.output.take();
        let t = self.last_time_nanos;
        self.writer
            .attach(&mcap::Attachment {
                log_time: t,
                create_time: t,
                name: ATTACH_RESULT.into(),
                media_type: "text/plain".into(),
                data: std::borrow::Cow::Borrowed(evolved_fcl.as_bytes()),
            })
            .and_then(|()| self.writer.finish().map(|_| ()))
            .map_err(|e| RecordError::from(e).at(&path))?;
        let mut out = self.writer.into_inner();
        out.flush().map_err(|e| Error::io(&path, e))?;
        drop(out);
        match output {
            Some(o) => o.commit().map(drop),
            None => Ok(()),
        }
    }
}
