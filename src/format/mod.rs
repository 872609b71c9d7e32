//! The file contract: what every mm MCAP file contains and how, shared by the writers
//! ([`crate::record`], [`crate::evolve::record`]) and the readers ([`crate::read`] and the
//! tools above it). Nothing here does IO.
//!
//! * [`names`]: topics, metadata records and attachments.
//! * [`FORMAT_VERSION`] and the schemas' FileDescriptorSets.
//! * [`pinned_write_options`]: the writer settings that make a file's bytes a function of its
//!   scenario and rule bases alone (ARCHITECTURE.md, "Determinism").
//! * `convert`: model ↔ wire conversions, each beside its inverse.
//! * `block`: the step-major layout of the arm-rate blocks.
//! * `header`: the metadata records and attachments a file starts with, their keys, and
//!   their reading back.

pub(crate) mod block;
pub(crate) mod convert;
pub(crate) mod header;

/// Revision of the mm.v1 schemas this program writes ([`crate::wire::RunHeader::format_version`]).
/// 2: `/reference` blocks follow the plant samples (entry k is sample `first_step + k`, from
/// sample 1), written with `/plant/state`; in 1 they rode with the joint blocks, one sample
/// late, and the last sample's was lost. 3: the metadata and attachments come before the first
/// chunk, so every chunk holds messages (in 2 the first chunk held only schemas and channels,
/// and viewers started the time range at 0), and one message per controller step by default.
/// 4: `NetworkInput.previous_posture` (the posture preference's starting point), and scenario
/// keys whose absence means the behaviour before them
/// (`crate::scenario::parse_recorded_scenario`). 5: the scenario's `network.form` (absent:
/// the chapter's form, as every file before it). Readers take 2 to 5 alike.
pub const FORMAT_VERSION: u32 = 5;

/// Every run file's FileDescriptorSet for `schemas/` (imports included), as MCAP schema data.
pub const DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/mm_v1_descriptor_set.bin"));

/// The FileDescriptorSet of `schemas/mm/v1/evolution.proto`, for evolution recordings.
pub(crate) const EVOLUTION_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/mm_v1_evolution_descriptor_set.bin"));

/// The FileDescriptorSet of `schemas/mm/v1/comparison.proto`, for the `/diff/…` channels of
/// `mm-diff --view`.
pub(crate) const COMPARISON_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/mm_v1_comparison_descriptor_set.bin"));

/// The program identity stored in every file.
pub fn program_version() -> String {
    format!("mm {}", env!("CARGO_PKG_VERSION"))
}

/// Names of everything the files contain, shared by writers and readers.
pub mod names {
    /// The run header, one message at time 0.
    pub const RUN: &str = "/run";
    /// Precompensator inputs (θd, θ), arm-rate blocks.
    pub const PRECOMPENSATOR_INPUT: &str = "/arm/precompensator/input";
    /// Precompensator outputs (e, Δe, m, θc), arm-rate blocks.
    pub const PRECOMPENSATOR_OUTPUT: &str = "/arm/precompensator/output";
    /// PID inputs (e′, ė), arm-rate blocks.
    pub const PID_INPUT: &str = "/arm/pid/input";
    /// PID outputs (torques, saturation), arm-rate blocks.
    pub const PID_OUTPUT: &str = "/arm/pid/output";
    /// Platform fuzzy controller inputs, one per coordinator step.
    pub const PLATFORM_INPUT: &str = "/platform/flc/input";
    /// Platform fuzzy controller outputs, one per coordinator step.
    pub const PLATFORM_OUTPUT: &str = "/platform/flc/output";
    /// Neural-like network inputs, one per coordinator step.
    pub const NETWORK_INPUT: &str = "/coordinator/nln/input";
    /// Neural-like network outputs, one per coordinator step.
    pub const NETWORK_OUTPUT: &str = "/coordinator/nln/output";
    /// Plant state samples, arm-rate blocks.
    pub const PLANT: &str = "/plant/state";
    /// Desired tool positions, blocks that follow the plant's.
    pub const REFERENCE: &str = "/reference";
    /// Full controller and plant state, every `recording.snapshot_period_nanos`.
    pub const SNAPSHOT: &str = "/snapshot";
    /// Foxglove frame transforms.
    pub const TF: &str = "/tf";
    /// Foxglove scene (platform body, links, line, target).
    pub(crate) const SCENE: &str = "/scene";
    /// Foxglove poses: the tool's recent path.
    pub(crate) const TOOL_PATH: &str = "/paths/tool";
    /// Foxglove poses: the platform's recent path.
    pub(crate) const PLATFORM_PATH: &str = "/paths/platform";
    /// Foxglove log lines (start, saturation, end).
    pub(crate) const LOG: &str = "/log";
    /// Desired and measured tool position, for plots.
    pub(crate) const VIZ_TOOL: &str = "/viz/tool";
    /// Joint angles, for plots.
    pub(crate) const VIZ_JOINTS: &str = "/viz/joints";
    /// Metadata record: the scenario's TOML with every default, and its origin.
    pub const META_SCENARIO: &str = "mm.scenario";
    /// Metadata record: both rule bases' FCL text and origins.
    pub const META_RULES: &str = "mm.rules";
    /// Metadata record: program and format version.
    pub const META_BUILD: &str = "mm.build";
    /// Attachment: the scenario's TOML.
    pub const ATTACH_SCENARIO: &str = "scenario.toml";
    /// Attachment: the precompensator's FCL.
    pub const ATTACH_PRECOMPENSATOR: &str = "precompensator.fcl";
    /// Attachment: the platform controller's FCL.
    pub const ATTACH_PLATFORM: &str = "platform.fcl";
    /// A `samples` task's path (the CSV), in metadata `mm.scenario` under `samples` and as
    /// this attachment; absent for the other kinds, whose files keep their bytes.
    pub(crate) const ATTACH_SAMPLES: &str = "samples.csv";
    /// Evolution recordings: one `mm.v1.EvolutionGeneration` per generation.
    pub const GENERATION: &str = "/evolution/generation";
    /// Comparison views: metadata record of the two runs' files and the program.
    pub const META_COMPARISON: &str = "mm.comparison";
    /// Comparison views: run B's tool less run A's.
    pub const DIFF_TOOL: &str = "/diff/tool";
    /// Comparison views: run B's joint torques less run A's.
    pub const DIFF_TORQUE: &str = "/diff/torque";
    /// Comparison views: each run's tool error against the task.
    pub const DIFF_ERROR: &str = "/diff/error";
    /// Evolution recordings: metadata record of algorithm, seed, config, scenario, base rules.
    pub const META_EVOLUTION: &str = "mm.evolution";
    /// Evolution recordings: attachment of the config's TOML.
    pub const ATTACH_CONFIG: &str = "evolve.toml";
    /// Evolution recordings: attachment of the evolved rule base's FCL.
    pub const ATTACH_RESULT: &str = "evolved.fcl";
}

/// The writer settings for a run of `scenario` (its zstd level, everything else pinned).
pub fn write_options(scenario: &crate::scenario::Scenario) -> mcap::WriteOptions {
    pinned_write_options(scenario.recording.zstd_level)
}

/// The writer settings, pinned: library string, chunking, compression level, and
/// single-threaded compression (multi-threaded zstd output depends on the thread count).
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
