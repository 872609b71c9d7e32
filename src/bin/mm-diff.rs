//! mm-diff: two recordings of the same task lined up by controller step.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::diff::{DiffOptions, FailOn};

#[derive(Parser)]
#[command(
    version,
    about = "Two runs of the same task side by side: what differs per channel and field, and their metrics"
)]
struct Args {
    /// Run A (the baseline).
    a: PathBuf,
    /// Run B.
    b: PathBuf,
    /// Print the report as JSON (stable keys).
    #[arg(long)]
    json: bool,
    /// KEY=X: exit 1 only if B's metric KEY (as mm-analyze --json names it, dotted:
    /// ee_error_after_settle.max_m) exceeds A's by more than X. Repeatable.
    #[arg(long = "fail-on")]
    fail_on: Vec<FailOn>,
    #[command(flatten)]
    window: mm::read::window::WindowArgs,
    /// Only these topics, comma-separated (default: every channel but the drawings and /log).
    #[arg(long, value_delimiter = ',')]
    topics: Option<Vec<String>>,
    /// Also write both runs into this MCAP file for Foxglove: A under /a/…, B under /b/…,
    /// their differences under /diff/… (open it with tools/foxglove-diff-layout.json).
    #[arg(long)]
    view: Option<PathBuf>,
    /// Replace an existing --view file.
    #[arg(long)]
    force: bool,
}

/// Compares; the exit code is 0 identical (or within every --fail-on), 1 different, 3 cut short.
fn run(args: Args) -> anyhow::Result<u8> {
    let options = DiffOptions {
        window: args.window.window(),
        topics: args.topics,
        fail_on: args.fail_on,
        view: args.view,
        force: args.force,
    };
    let report = mm::diff::diff_files(&args.a, &args.b, &options)?;
    mm::cli::print_report(&report, args.json)?;
    Ok(report.exit_code)
}

fn main() -> ExitCode {
    mm::cli::main("mm-diff", run)
}
