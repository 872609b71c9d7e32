//! mm-record: run a scenario. Until recording lands it prints the run's summary.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::scenario::{LoadedScenario, RuleOverrides};

#[derive(Parser)]
#[command(version, about = "Run a scenario (plant + controllers) and report the run")]
struct Args {
    /// Scenario TOML; the chapter's P1 → P2 run when omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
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
    let summary = mm::sim::run(&loaded, &mut mm::sim::NoObserver);
    print!("{}", mm::report::summary_text(&loaded.scenario.name, &summary));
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
