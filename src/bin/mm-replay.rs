//! mm-replay: recompute every controller output of a recording from its recorded inputs.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::replay::{verify_file, ReplayOptions};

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
}

fn main() -> ExitCode {
    let args = Args::parse();
    let options = ReplayOptions {
        keep_going: args.keep_going,
        from_step: args.from_step,
        progress: std::io::stderr().is_terminal(),
        resim: args.resim,
    };
    match verify_file(&args.file, &options) {
        Ok(report) => {
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).expect("the report serialises")
                );
            } else {
                print!("{}", report.text());
            }
            if report.diverged() {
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
