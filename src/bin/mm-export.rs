//! mm-export: a recording's channels as Parquet or CSV tables, one per channel, one row per
//! controller step.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::export::{ExportOptions, Format};

#[derive(Parser)]
#[command(
    version,
    about = "A recording's channels as tables for pandas, polars, DuckDB or R: one file per channel, one row per controller step"
)]
struct Args {
    file: PathBuf,
    /// The table format.
    #[arg(long = "to", value_enum, default_value = "parquet")]
    format: Format,
    /// The directory to create (one file per channel, and export.json).
    #[arg(long)]
    out: PathBuf,
    /// Only these topics, comma-separated (default: every channel but /scene and /paths/*).
    #[arg(long, value_delimiter = ',')]
    topics: Option<Vec<String>>,
    #[command(flatten)]
    window: mm::read::window::WindowArgs,
    /// Replace an existing output directory (one an earlier mm-export wrote).
    #[arg(long)]
    force: bool,
    /// Print the report as JSON (as export.json holds it).
    #[arg(long)]
    json: bool,
}

/// Exports; the exit code says whether the tables cover what was asked (1 damaged, 3 cut short).
fn run(args: Args) -> anyhow::Result<u8> {
    let options = ExportOptions {
        format: args.format,
        out_dir: args.out,
        topics: args.topics,
        window: args.window.window(),
        force: args.force,
    };
    let report = mm::export::export_file(&args.file, &options)?;
    mm::cli::print_report(&report, args.json)?;
    Ok(report.exit_code)
}

fn main() -> ExitCode {
    mm::cli::main("mm-export", run)
}
