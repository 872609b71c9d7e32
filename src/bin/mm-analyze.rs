//! mm-analyze: a recording's metrics and the chapter's figures, from the file alone.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::analysis;

#[derive(Parser)]
#[command(version, about = "Metrics and the chapter's figures (12–21) from a recording")]
struct Args {
    file: PathBuf,
    /// Print the metrics as JSON (stable keys) instead of a table.
    #[arg(long)]
    json: bool,
    /// Draw Figures 12–21 and the rule-firing heat maps into this directory, as PNG.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Export the time series and rule firings into this directory, as CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    #[command(flatten)]
    window: mm::read::window::WindowArgs,
    /// Only these topics, comma-separated; the metrics that need others are listed as missing.
    #[arg(long, value_delimiter = ',')]
    topics: Option<Vec<String>>,
}

/// Prints the metrics; the exit code says whether they cover the whole file.
fn run(args: Args) -> anyhow::Result<u8> {
    let outputs = analysis::stream::Outputs {
        plots: args.plots.as_deref(),
        csv: args.csv.as_deref(),
    };
    let selection = analysis::stream::Selection {
        window: args.window.window(),
        topics: args.topics,
    };
    let (metrics, written) = analysis::stream::analyze_selected(&args.file, &outputs, &selection)?;
    if args.json {
        mm::outln!("{}", serde_json::to_string_pretty(&metrics)?)?;
    } else {
        mm::out!("{metrics}")?;
        for path in &written {
            mm::outln!("wrote {}", path.display())?;
        }
    }
    Ok(metrics.exit_code())
}

fn main() -> ExitCode {
    mm::cli::main("mm-analyze", run)
}
