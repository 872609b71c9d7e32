//! mm-record: run a scenario and record every controller step into one MCAP file.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::Parser;
use mm::record::{live, record_file, LiveOptions, RecordOptions};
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
    /// Serve the run live over the Foxglove WebSocket protocol at HOST:PORT, :PORT or PORT
    /// (host 127.0.0.1 unless named; port 0 picks a free one) while recording it.
    #[arg(long, value_name = "ADDR", value_parser = live::parse_address)]
    live: Option<std::net::SocketAddr>,
    /// With --live: simulated seconds per wall second (1 real time, 0 as fast as it can).
    #[arg(long, requires = "live", default_value_t = 1.0, value_parser = speed)]
    speed: f64,
    /// With --live: start the run when the first client subscribes (Ctrl-C gives up).
    #[arg(long, requires = "live")]
    wait: bool,
}

fn speed(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "`{text}` is not a speed: give a number ≥ 0 (1 is real time, 0 unpaced)"
        )),
    }
}

/// Exit 1 for a run that did not track (its recording is whole and verifies), 0 otherwise.
fn run(args: Args) -> mm::Result<ExitCode> {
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
    let out = match args.out {
        Some(out) => out,
        None => loaded.default_output()?,
    };
    // The server first: an address that cannot be served is refused before anything is
    // written.
    let live = match args.live {
        Some(address) => {
            let server = Arc::new(live::LiveServer::start(address, "--live")?);
            mm::outln!(
                "live: {} (in Foxglove: Open connection → Foxglove WebSocket)",
                server.url()
            )?;
            let _ = std::io::stdout().flush();
            Some(LiveOptions {
                server,
                speed: args.speed,
                wait_for_subscriber: args.wait,
            })
        }
        None => None,
    };
    // Ctrl-C or SIGTERM ends the run at the next step and the file is finished with its
    // summary.
    let stop = mm::cli::stop_on_signal();
    let report = record_file(
        &loaded,
        &out,
        &RecordOptions {
            force: args.force,
            stop: Some(stop),
            live: live.clone(),
        },
    )?;
    mm::out!(
        "{}",
        mm::report::SummaryText {
            name: &loaded.scenario.name,
            summary: &report.summary
        }
    )?;
    // The file is whole up to the step where the numbers stopped; the run is an error.
    if let Some(e) = report.summary.non_finite_error(&loaded.origin) {
        mm::outln!("wrote {} (up to the non-finite step)", report.path.display())?;
        return Err(e);
    }
    if report.summary.stopped_early {
        mm::outln!("interrupted: the run stopped early and the recording was finished cleanly")?;
    }
    mm::outln!(
        "wrote {} ({} messages, {:.2} MB)",
        report.path.display(),
        report.messages,
        report.bytes as f64 / 1e6
    )?;
    if let Some(p) = &report.pace {
        mm::outln!(
            "live at {}x: {} coordinator ticks, lateness mean {:.3} ms, max {:.3} ms",
            p.speed,
            p.ticks,
            p.mean_lateness_s * 1e3,
            p.max_lateness_s * 1e3
        )?;
    }
    // Dropping the server closes the clients' connections.
    drop(live);
    Ok(match report.summary.lost_track {
        Some(_) => ExitCode::from(1),
        None => ExitCode::SUCCESS,
    })
}

fn main() -> ExitCode {
    mm::cli::main("mm-record", run)
}
