//! mm-sweep: one scenario over a grid of its keys and rule bases, every run held to limits.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use mm::regress::Shard;
use mm::sweep::{self, Summary, Sweep, SweepOptions};

#[derive(Parser)]
#[command(
    version,
    about = "Run a scenario over a grid of its keys and rule bases; hold every run to limits",
    args_conflicts_with_subcommands = true
)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// The sweep file (TOML: base, [axes], [rulebases], [limits]).
    sweep: Option<PathBuf>,
    /// Directory for run-NNNN.mcap, each run's entry run-NNNN.json, summary.json,
    /// summary.csv and the sweep_*.png figures.
    #[arg(long, default_value = "sweep-out")]
    out: PathBuf,
    /// Continue a sweep in DIR (its --out): the runs whose entry and recording are whole are
    /// kept, the rest run. DIR must hold this sweep's runs only.
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Write no recordings (the summary still is).
    #[arg(long)]
    no_record: bool,
    /// Worker threads (the results do not depend on it); all cores by default.
    #[arg(long)]
    threads: Option<usize>,
    /// Run slice I of N (0-based): the runs whose grid index is I modulo N. Without it, a
    /// Slurm array task (SLURM_ARRAY_TASK_ID, _COUNT) or a Kubernetes Indexed Job pod
    /// (JOB_COMPLETION_INDEX, with --shards or MM_SHARD_COUNT) runs its own slice.
    #[arg(long, value_parser = Shard::parse)]
    shard: Option<Shard>,
    /// The shard count under a Kubernetes Indexed Job (its `completions`).
    #[arg(long, value_name = "N")]
    shards: Option<usize>,
    /// Also write the summary JSON here (for `mm-sweep merge`).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Refuse a grid larger than this.
    #[arg(long, default_value_t = sweep::DEFAULT_MAX_RUNS)]
    max_runs: usize,
}

#[derive(Subcommand)]
enum Command {
    /// Join shard summaries into the whole sweep's; exit status as for the whole sweep.
    Merge {
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        /// Directory for the merged summary.json and summary.csv.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

/// summary.json and summary.csv into `dir`, each whole or not at all.
fn write_summary(summary: &Summary, dir: &Path, extra: Option<&Path>) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| mm::Error::io(dir, e))?;
    let json = serde_json::to_string_pretty(summary)? + "\n";
    mm::fsutil::write_output(&dir.join("summary.json"), true, "--out", json.as_bytes())?;
    mm::fsutil::write_output(
        &dir.join("summary.csv"),
        true,
        "--out",
        sweep::csv(summary).as_bytes(),
    )?;
    if let Some(path) = extra {
        mm::fsutil::write_output(path, true, "--report", json.as_bytes())?;
    }
    Ok(())
}

fn run(args: Args) -> anyhow::Result<u8> {
    if let Some(Command::Merge { reports, out, json }) = args.command {
        let merged = sweep::merge(&mm::shard::read_parts(&reports)?)?;
        if let Some(dir) = &out {
            write_summary(&merged, dir, None)?;
            sweep::figures::draw(&merged, dir)?;
        }
        mm::cli::print_report(&merged, json)?;
        return Ok(merged.exit_code());
    }
    let Some(path) = args.sweep else {
        anyhow::bail!("a sweep file is needed (mm-sweep SWEEP.toml; see --help)");
    };
    let shard = Shard::resolve(args.shard, args.shards, &mm::cli::environment)?;
    let sweep = Sweep::load(&path, args.max_runs)?;
    let threads = args.threads.unwrap_or_else(mm::parallel::default_threads);
    let out = args.resume.clone().unwrap_or(args.out);
    let summary = sweep.run(&SweepOptions {
        out_dir: (!args.no_record).then(|| out.clone()),
        entries_dir: Some(out.clone()),
        resume: args.resume.is_some(),
        threads,
        shard,
        progress: !args.json && std::io::IsTerminal::is_terminal(&std::io::stderr()),
        // Ctrl-C or SIGTERM: the runs under way are dropped and no summary is written.
        stop: Some(mm::cli::stop_on_signal()),
    })?;
    if args.resume.is_some() && !args.json {
        mm::outln!(
            "resumed {}: {} of {} runs kept, {} run",
            out.display(),
            summary.resumed,
            summary.runs.len(),
            summary.runs.len() - summary.resumed
        )?;
    }
    write_summary(&summary, &out, args.report.as_deref())?;
    let figures = sweep::figures::draw(&summary, &out)?;
    mm::cli::print_report(&summary, args.json)?;
    if !args.json {
        for f in &figures {
            mm::outln!("wrote {}", f.display())?;
        }
    }
    Ok(summary.exit_code())
}

fn main() -> ExitCode {
    mm::cli::main("mm-sweep", run)
}
