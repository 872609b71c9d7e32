//! mm-regress: every scenario of the suite recorded afresh and compared with its golden file.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use mm::regress::{self, RunOptions, Shard, Suite};

#[derive(Parser)]
#[command(
    version,
    about = "Run the scenario suite against its golden recordings",
    args_conflicts_with_subcommands = true
)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// Suite directory of scenario files (*.toml); golden files are in DIR/../golden.
    #[arg(default_value = "fixtures/scenarios")]
    dir: PathBuf,
    /// Golden-file directory, instead of DIR/../golden.
    #[arg(long)]
    golden: Option<PathBuf>,
    /// Rewrite the golden files that differ or are missing, after showing what changes.
    #[arg(long)]
    bless: bool,
    /// Run slice I of N (0-based): the scenarios whose sorted position is I modulo N. Without
    /// it, a Slurm array task or a Kubernetes Indexed Job pod runs its own slice (as mm-sweep).
    #[arg(long, value_parser = Shard::parse)]
    shard: Option<Shard>,
    /// The shard count under a Kubernetes Indexed Job (its `completions`).
    #[arg(long, value_name = "N")]
    shards: Option<usize>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Also write the JSON report to this file (for `mm-regress merge`).
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Combine shard reports into one; exit status as for the whole suite.
    Merge {
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

fn run(args: Args) -> anyhow::Result<u8> {
    let report = match args.command {
        Some(Command::Merge { reports, json }) => {
            let merged = regress::merge(&mm::shard::read_parts(&reports)?)?;
            mm::cli::print_report(&merged, json)?;
            return Ok(merged.exit_code());
        }
        None => {
            let suite = Suite::discover(&args.dir, args.golden.as_deref())?;
            regress::run(
                &suite,
                &RunOptions {
                    shard: Shard::resolve(args.shard, args.shards, &mm::cli::environment)?,
                    bless: args.bless,
                },
            )
        }
    };
    if let Some(path) = &args.report {
        let text = serde_json::to_string_pretty(&report)?;
        mm::fsutil::write_output(path, true, "--report", (text + "\n").as_bytes())?;
    }
    mm::cli::print_report(&report, args.json)?;
    Ok(report.exit_code())
}

fn main() -> ExitCode {
    mm::cli::main("mm-regress", run)
}
