//! mm-record: run a scenario and record every controller step into one MCAP file.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::Parser;
use mm::record::{record_file, RecordOptions};
use mm::scenario::{LoadedScenario, RuleOverrides};

#[derive(Parser)]
#[command(version, about = "Run a scenario (plant + controllers) and record it as MCAP")]
struct Args {
    /// Scenario TOML; the chapter's P1 → P2 run when omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output file; `<scenario name>.mcap` when omitted.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    force: bool,
    /// Precompensator rule base (FCL), instead of the scenario's.
    #[arg(long)]
    rules_arm: Option<PathBuf>,
    /// Platform rule base (FCL), instead of the scenario's.
    #[arg(long)]
    rules_platform: Option<PathBuf>,
}

fn run(args: Args) -> mm::Result<()> {
    let overrides = RuleOverrides {
        precompensator: args.rules_arm,
        platform: args.rules_platform,
    };
    let loaded = match &args.scenario {
        Some(path) => LoadedScenario::load(path, &overrides)?,
        None => {
            LoadedScenario::from_scenario(Default::default(), PathBuf::from("<default>"), None, &overrides)?
        }
    };
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from(format!("{}.mcap", loaded.scenario.name)));
    // Ctrl-C ends the run at the next step and the file is finished with its summary.
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    let report = record_file(
        &loaded,
        &out,
        &RecordOptions {
            force: args.force,
            stop: Some(stop),
        },
    )?;
    print!(
        "{}",
        mm::report::summary_text(&loaded.scenario.name, &report.summary)
    );
    if report.summary.stopped_early {
        println!("interrupted: the run stopped early and the recording was finished cleanly");
    }
    println!(
        "wrote {} ({} messages, {:.2} MB)",
        report.path.display(),
        report.messages,
        report.bytes as f64 / 1e6
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mm-record: {e}");
            ExitCode::from(2)
        }
    }
}
