//! mm-replay: recompute every controller output of a recording from its recorded inputs.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::replay::{verify_file, ReplayOptions, ReplayReport};
use mm::scenario::RuleBase;

#[derive(Parser)]
#[command(
    version,
    about = "Verify a recording: recompute every controller output bit for bit"
)]
struct Args {
    /// The recording (.mcap) to verify.
    file: PathBuf,
    /// Go on after the first mismatch and summarise all of them per field.
    #[arg(long)]
    keep_going: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Also re-run the plant and controllers closed loop and check every recorded plant state.
    #[arg(long)]
    resim: bool,
    /// Start at the latest state snapshot at or before this arm step.
    #[arg(long, default_value_t = 0)]
    from_step: u64,
    /// Start at the latest state snapshot at or before this time, in seconds from the run's
    /// start: a finished file is read through its chunk index from there.
    #[arg(long)]
    start: Option<f64>,
    /// Stop at the first state snapshot at or after this time, in seconds from the run's
    /// start (the window's verdict says so).
    #[arg(long)]
    end: Option<f64>,
    /// Threads verifying the segments between snapshots at once (default: every core). The
    /// report is the same for every count; --resim and --rules-* run on one thread.
    #[arg(long, default_value_t = 0, hide_default_value = true)]
    threads: usize,
    /// Also replay the recorded inputs through this precompensator rule base (open loop).
    #[arg(long)]
    rules_arm: Option<PathBuf>,
    /// Also replay the recorded inputs through this platform rule base (open loop).
    #[arg(long)]
    rules_platform: Option<PathBuf>,
    /// With --rules-*: exit 1 when the other rule base's outputs differ.
    #[arg(long)]
    fail_on_diff: bool,
}

fn run(args: &Args) -> mm::Result<ReplayReport> {
    let options = ReplayOptions {
        keep_going: args.keep_going,
        from_step: args.from_step,
        start_s: args.start,
        end_s: args.end,
        threads: args.threads,
        progress: std::io::stderr().is_terminal(),
        resim: args.resim,
        compare_precompensator: args.rules_arm.as_deref().map(RuleBase::read).transpose()?,
        compare_platform: args.rules_platform.as_deref().map(RuleBase::read).transpose()?,
    };
    verify_file(&args.file, &options)
}

/// Prints the report; the exit code is its verdict's (README, "Exit codes").
fn print(args: &Args, report: &ReplayReport) -> mm::Result<ExitCode> {
    if args.json {
        mm::outln!(
            "{}",
            serde_json::to_string_pretty(report).expect("the report serialises")
        )?;
    } else {
        mm::out!("{}", report.text())?;
    }
    Ok(ExitCode::from(report.exit_code(args.fail_on_diff)))
}

fn main() -> ExitCode {
    mm::cli::main("mm-replay", |args: Args| {
        run(&args).and_then(|report| print(&args, &report))
    })
}
