//! The header records every mm file starts with: metadata records, then attachments, written
//! before any chunk (ARCHITECTURE.md, "The file"). Runs (`Header::of_run`) and evolutions
//! (`Header::of_evolution`) build theirs here and write them with the one `Header::write`;
//! the run's are read back by `read_run`, beside them, with the same keys.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;

use super::names;
use super::{program_version, FORMAT_VERSION};
use crate::error::{Error, Result};
use crate::scenario::LoadedScenario;

/// The keys inside the metadata records.
pub mod keys {
    /// `mm.scenario`: the scenario's TOML with every default written out.
    pub const TOML: &str = "toml";
    /// `mm.scenario`: the file the scenario was loaded from.
    pub(crate) const ORIGIN: &str = "origin";
    /// `mm.scenario`: a `samples` task's CSV text.
    pub(crate) const SAMPLES: &str = "samples";
    /// `mm.scenario`: where the samples' CSV was read from.
    pub(crate) const SAMPLES_ORIGIN: &str = "samples_origin";
    /// `mm.rules`: the precompensator's FCL.
    pub(crate) const PRECOMPENSATOR: &str = "precompensator";
    /// `mm.rules`: where the precompensator's FCL was read from.
    pub(crate) const PRECOMPENSATOR_ORIGIN: &str = "precompensator_origin";
    /// `mm.rules`: the platform controller's FCL.
    pub const PLATFORM: &str = "platform";
    /// `mm.rules`: where the platform controller's FCL was read from.
    pub(crate) const PLATFORM_ORIGIN: &str = "platform_origin";
    /// `mm.build`: `mm <version>`.
    pub(crate) const PROGRAM: &str = "program";
    /// `mm.build` of a run: [`super::FORMAT_VERSION`] when it was written.
    pub const FORMAT_VERSION: &str = "format_version";
    /// `mm.comparison`: run A's file.
    pub(crate) const RUN_A: &str = "a";
    /// `mm.comparison`: run B's file.
    pub(crate) const RUN_B: &str = "b";
    /// `mm.evolution`: `ga` or `ep`.
    pub(crate) const ALGORITHM: &str = "algorithm";
    /// `mm.evolution`: the seed.
    pub(crate) const SEED: &str = "seed";
    /// `mm.evolution`: the evolution config's TOML.
    pub(crate) const CONFIG: &str = "config";
    /// `mm.evolution`: the scenario's TOML.
    pub(crate) const SCENARIO: &str = "scenario";
    /// `mm.evolution`: the FCL the evolution starts from.
    pub(crate) const BASE_RULES: &str = "base_rules";
}

/// What the file says about the run, besides its generations. The thread count is not in it:
/// it does not change the result, and the file must not change with it either.
#[derive(Debug, Clone)]
pub struct EvolutionHeader<'a> {
    /// "ga" or "ep".
    pub algorithm: &'static str,
    /// The run's seed.
    pub seed: u64,
    /// The config with every default, as TOML.
    pub config_toml: &'a str,
    /// The scenario with every default, as TOML.
    pub scenario_toml: &'a str,
    /// The rule base the run started from, as FCL.
    pub base_rules_fcl: &'a str,
    /// log_time of generation 0.
    pub epoch_nanos: u64,
}

/// The metadata records a run's header holds: a reader has all of them once it has seen
/// this many (format 2 wrote them after a first chunk, so a reader cannot stop at a chunk).
pub(crate) const RUN_METADATA_RECORDS: usize = 3;

/// One attachment of a header.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct HeaderAttachment {
    /// Its name in the file (one of [`names`]' `ATTACH_*`).
    pub name: &'static str,
    /// `application/toml`, `text/plain` or `text/csv`.
    pub media_type: &'static str,
    /// Its text.
    pub text: String,
}

/// A file's header: its metadata records and attachments, in the order they are written.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Header {
    /// Metadata records (name, key → value).
    pub metadata: Vec<(&'static str, BTreeMap<String, String>)>,
    /// Attachments, stamped with the run's epoch.
    pub attachments: Vec<HeaderAttachment>,
}

fn record(pairs: Vec<(&str, String)>) -> BTreeMap<String, String> {
    pairs.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
}

impl Header {
    /// A run's: the scenario with every default written out, both rule bases and a sampled
    /// path with their origins, and the program, as metadata (for tools) and attachments (for
    /// people, in Foxglove). Self-contained: a reader needs no other file.
    pub(crate) fn of_run(loaded: &LoadedScenario) -> Header {
        let scenario_toml = crate::scenario::to_toml(&loaded.scenario);
        let mut scenario = vec![
            (keys::TOML, scenario_toml.clone()),
            (keys::ORIGIN, loaded.origin.display().to_string()),
        ];
        if let Some(samples) = &loaded.samples {
            scenario.push((keys::SAMPLES, samples.text.clone()));
            scenario.push((keys::SAMPLES_ORIGIN, samples.origin.display().to_string()));
        }
        let (pre, plat) = (&loaded.precompensator_rules, &loaded.platform_rules);
        let rules = vec![
            (keys::PRECOMPENSATOR, pre.text.clone()),
            (keys::PRECOMPENSATOR_ORIGIN, pre.origin.display().to_string()),
            (keys::PLATFORM, plat.text.clone()),
            (keys::PLATFORM_ORIGIN, plat.origin.display().to_string()),
        ];
        let build = vec![
            (keys::PROGRAM, program_version()),
            (keys::FORMAT_VERSION, FORMAT_VERSION.to_string()),
        ];
        let attach = |name, media_type, text: &str| HeaderAttachment {
            name,
            media_type,
            text: text.to_string(),
        };
        let mut attachments = vec![
            attach(names::ATTACH_SCENARIO, "application/toml", &scenario_toml),
            attach(names::ATTACH_PRECOMPENSATOR, "text/plain", &pre.text),
            attach(names::ATTACH_PLATFORM, "text/plain", &plat.text),
        ];
        if let Some(samples) = &loaded.samples {
            attachments.push(attach(names::ATTACH_SAMPLES, "text/csv", &samples.text));
        }
        Header {
            metadata: vec![
                (names::META_SCENARIO, record(scenario)),
                (names::META_RULES, record(rules)),
                (names::META_BUILD, record(build)),
            ],
            attachments,
        }
    }

    /// An evolution's: algorithm, seed, config, scenario and base rule base, the program, and
    /// the config as an attachment.
    pub fn of_evolution(e: &EvolutionHeader) -> Header {
        let evolution = vec![
            (keys::ALGORITHM, e.algorithm.to_string()),
            (keys::SEED, e.seed.to_string()),
            (keys::CONFIG, e.config_toml.to_string()),
            (keys::SCENARIO, e.scenario_toml.to_string()),
            (keys::BASE_RULES, e.base_rules_fcl.to_string()),
        ];
        Header {
            metadata: vec![
                (names::META_EVOLUTION, record(evolution)),
                (
                    names::META_BUILD,
                    record(vec![(keys::PROGRAM, program_version())]),
                ),
            ],
            attachments: vec![HeaderAttachment {
                name: names::ATTACH_CONFIG,
                media_type: "application/toml",
                text: e.config_toml.to_string(),
            }],
        }
    }

    /// A comparison view's (`mm-diff --view`): the two runs' files and the program, as the
    /// metadata record `mm.comparison`.
    pub(crate) fn of_comparison(a: &std::path::Path, b: &std::path::Path) -> Header {
        Header {
            metadata: vec![(
                names::META_COMPARISON,
                record(vec![
                    (keys::RUN_A, a.display().to_string()),
                    (keys::RUN_B, b.display().to_string()),
                    (keys::PROGRAM, program_version()),
                ]),
            )],
            attachments: Vec::new(),
        }
    }

    /// Writes the records into a new file's writer, before its schemas and channels: those
    /// open the first chunk with the first messages (metadata and attachments close an open
    /// chunk, and a chunk of schemas alone would start a viewer's time range at 0).
    pub fn write<W: Write + Seek>(
        &self,
        writer: &mut mcap::Writer<W>,
        epoch_nanos: u64,
    ) -> mcap::McapResult<()> {
        for (name, metadata) in &self.metadata {
            writer.write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: metadata.clone(),
            })?;
        }
        for a in &self.attachments {
            writer.attach(&mcap::Attachment {
                log_time: epoch_nanos,
                create_time: epoch_nanos,
                name: a.name.into(),
                media_type: a.media_type.into(),
                data: std::borrow::Cow::Borrowed(a.text.as_bytes()),
            })?;
        }
        Ok(())
    }
}

/// What a run's header says, as [`read_run`] finds it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunMetadata {
    /// The format version it was written in (at most [`FORMAT_VERSION`]).
    pub format_version: u32,
    /// The scenario's TOML.
    pub scenario_toml: String,
    /// The precompensator's FCL.
    pub precompensator_fcl: String,
    /// The platform controller's FCL.
    pub platform_fcl: String,
    /// A `samples` task's CSV.
    pub samples_csv: Option<String>,
}

/// Reads a run's metadata records (name → key → value) back; a missing record or key, or a
/// newer format, is an error naming `path` and the record.
pub(crate) fn read_run(
    metadata: &BTreeMap<String, BTreeMap<String, String>>,
    path: &Path,
) -> Result<RunMetadata> {
    let get = |record: &str, key: &str| -> Result<String> {
        metadata
            .get(record)
            .and_then(|m| m.get(key))
            .cloned()
            .ok_or_else(|| {
                Error::invalid(
                    path,
                    record,
                    format!("metadata record `{record}` with key `{key}` is missing"),
                )
            })
    };
    let format_version: u32 = get(names::META_BUILD, keys::FORMAT_VERSION)?
        .parse()
        .map_err(|_| Error::invalid(path, names::META_BUILD, "format_version is not a number"))?;
    if format_version > FORMAT_VERSION {
        return Err(Error::invalid(
            path,
            names::META_BUILD,
            format!("format version {format_version} is newer than this program's {FORMAT_VERSION}"),
        ));
    }
    Ok(RunMetadata {
        format_version,
        scenario_toml: get(names::META_SCENARIO, keys::TOML)?,
        precompensator_fcl: get(names::META_RULES, keys::PRECOMPENSATOR)?,
        platform_fcl: get(names::META_RULES, keys::PLATFORM)?,
        samples_csv: metadata
            .get(names::META_SCENARIO)
            .and_then(|m| m.get(keys::SAMPLES))
            .cloned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn as_map(header: &Header) -> BTreeMap<String, BTreeMap<String, String>> {
        header
            .metadata
            .iter()
            .map(|(name, m)| (name.to_string(), m.clone()))
            .collect()
    }

    #[test]
    fn a_run_header_reads_back_to_what_was_written() {
        let loaded = LoadedScenario::default_scenario().unwrap();
        let header = Header::of_run(&loaded);
        assert_eq!(header.metadata.len(), RUN_METADATA_RECORDS);
        let read = read_run(&as_map(&header), Path::new("x.mcap")).unwrap();
        assert_eq!(read.format_version, FORMAT_VERSION);
        assert_eq!(read.scenario_toml, crate::scenario::to_toml(&loaded.scenario));
        assert_eq!(read.precompensator_fcl, loaded.precompensator_rules.text);
        assert_eq!(read.platform_fcl, loaded.platform_rules.text);
        assert_eq!(read.samples_csv, None);
        // The attachments carry the same texts, for people.
        let texts: Vec<&str> = header.attachments.iter().map(|a| a.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                read.scenario_toml.as_str(),
                &read.precompensator_fcl,
                &read.platform_fcl
            ]
        );
    }

    #[test]
    fn a_newer_format_or_a_missing_key_is_named() {
        let loaded = LoadedScenario::default_scenario().unwrap();
        let mut map = as_map(&Header::of_run(&loaded));
        map.get_mut(names::META_RULES).unwrap().remove(keys::PLATFORM);
        let e = read_run(&map, Path::new("x.mcap")).unwrap_err().to_string();
        assert!(e.contains("`mm.rules` with key `platform` is missing"), "{e}");
        let mut map = as_map(&Header::of_run(&loaded));
        map.get_mut(names::META_BUILD)
            .unwrap()
            .insert(keys::FORMAT_VERSION.into(), (FORMAT_VERSION + 1).to_string());
        let e = read_run(&map, Path::new("x.mcap")).unwrap_err().to_string();
        assert!(e.contains("is newer than this program's"), "{e}");
    }
}
