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
        progress: std::io::stderr().is_terminal(),
        resim: args.resim,
        compare_precompensator: args.rules_arm.as_deref().map(RuleBase::read).transpose()?,
        compare_platform: args.rules_platform.as_deref().map(RuleBase::read).transpose()?,
    };
    verify_file(&args.file, &options)
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(report) => {
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).expect("the report serialises")
                );
            } else {
                print!("{}", report.text());
            }
            let differs = args.fail_on_diff && report.comparisons.values().any(|c| c.differs());
            if report.diverged() || differs {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            eprintln!("mm-replay: {e}");
            ExitCode::from(2)
        }
    }
}
