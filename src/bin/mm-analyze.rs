//! mm-analyze: a recording's metrics and the chapter's figures, from the file alone.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mm::analysis::{self, Recording};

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
}

fn run(args: Args) -> anyhow::Result<()> {
    let mut written = Vec::new();
    // Metrics alone stream the file (memory flat in its length); figures and CSV still need
    // the whole recording in memory.
    let metrics = if args.plots.is_none() && args.csv.is_none() {
        analysis::stream::metrics_of_file(&args.file)?
    } else {
        let recording = Recording::read(&args.file)?;
        let metrics = analysis::metrics(&recording);
        if let Some(dir) = &args.plots {
            written.extend(analysis::plots::draw_all(&recording, &metrics, dir)?);
        }
        if let Some(dir) = &args.csv {
            written.extend(analysis::csv::write(&recording, &metrics, dir)?);
        }
        metrics
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&metrics)?);
    } else {
        print!("{}", analysis::metrics_text(&metrics));
        for path in &written {
            println!("wrote {}", path.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mm-analyze: {e}");
            ExitCode::from(2)
        }
    }
}
