//! mm-evolve: find a rule base by the chapter's GA (precompensator) or (μ+λ)-EP (platform).

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use mm::evolve::job::{self, Algorithm, JobOptions};

#[derive(Clone, Copy, ValueEnum)]
enum Which {
    /// Genetic algorithm for the arm precompensator's 7×7 consequents.
    Ga,
    /// (μ+λ) evolutionary programming for the platform controller's consequents.
    Ep,
}

#[derive(Parser)]
#[command(
    version,
    about = "Evolve a rule base: GA for the precompensator, (μ+λ)-EP for the platform"
)]
struct Args {
    algorithm: Which,
    /// Evolution config (TOML); every default when omitted.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where to write the best rule base (FCL).
    #[arg(long)]
    out: PathBuf,
    /// Also record the run, one message per generation, as MCAP.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Threads for fitness evaluation (the result does not depend on it); all cores by default.
    #[arg(long)]
    threads: Option<usize>,
    /// Seed, instead of the config's.
    #[arg(long)]
    seed: Option<u64>,
    /// A sweep file whose runs join the test set (the config's `fitness.sweep`, with its
    /// metric, aggregate and weight or their defaults: worst after-settle max error, 1 per mm).
    #[arg(long, value_name = "SWEEP.toml")]
    sweep: Option<PathBuf>,
    /// Overwrite existing output files.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
    /// Serve the generations live over the Foxglove WebSocket protocol at HOST:PORT, :PORT or
    /// PORT (host 127.0.0.1 unless named; port 0 picks a free one).
    #[arg(long, value_name = "ADDR", value_parser = mm::record::live::parse_address)]
    live: Option<std::net::SocketAddr>,
    /// With --live: start evolving when the first client subscribes.
    #[arg(long, requires = "live")]
    wait: bool,
}

fn run(args: Args) -> anyhow::Result<()> {
    // The server first: an address that cannot be served is refused before anything is
    // written.
    let live = match args.live {
        Some(address) => {
            let server = mm::record::live::LiveServer::start(address, "--live")?;
            mm::outln!(
                "live: {} (in Foxglove: Open connection → Foxglove WebSocket)",
                server.url()
            )?;
            std::io::stdout().flush()?;
            Some(std::sync::Arc::new(server))
        }
        None => None,
    };
    let options = JobOptions {
        algorithm: match args.algorithm {
            Which::Ga => Algorithm::Ga,
            Which::Ep => Algorithm::Ep,
        },
        config: args.config,
        out: args.out,
        record: args.record,
        threads: args.threads.unwrap_or_else(mm::evolve::parallel::default_threads),
        seed: args.seed,
        sweep: args.sweep,
        force: args.force,
        live,
        wait_for_subscriber: args.wait,
        // Ctrl-C or SIGTERM: the generation under way is the last; the outputs are whole.
        stop: Some(mm::cli::stop_on_signal()),
    };
    let show = !args.quiet && std::io::stderr().is_terminal();
    let started = Instant::now();
    let report = job::run(&options, &mut |p| {
        if show {
            eprint!("\r\x1b[2K{}", p.line(started.elapsed().as_secs_f64()));
            let _ = std::io::stderr().flush();
        }
    })?;
    if show {
        eprintln!();
    }
    let seconds = started.elapsed().as_secs_f64();
    mm::outln!(
        "{}: {} generations, {} evaluations in {seconds:.1} s ({:.0}/s), seed {}",
        report.algorithm.name(),
        report.generations,
        report.evaluations,
        report.evaluations as f64 / mm::math::max(seconds, 1e-9),
        report.seed
    )?;
    mm::outln!(
        "fitness (cost, lower is better): evolved {:.6}, base {} {:.6}",
        report.best_fitness,
        report.base_origin.display(),
        report.base_fitness
    )?;
    if report.generations < report.planned_generations {
        mm::outln!(
            "interrupted after generation {} of {}: the rule base is that generation's best and the files are whole",
            report.generations,
            report.planned_generations
        )?;
    }
    mm::outln!("wrote {}", options.out.display())?;
    if let Some(r) = &options.record {
        mm::outln!("wrote {}", r.display())?;
    }
    Ok(())
}

fn main() -> ExitCode {
    mm::cli::main("mm-evolve", |args| run(args).map(|()| ExitCode::SUCCESS))
}
