//! mm-fuzzy: probe a rule base.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use mm::fuzzy::fld;
use mm::scenario::RuleBase;

#[derive(Parser)]
#[command(version, about = "Probe an FCL rule base")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate the rule base on points: a header line of input names, then one row per
    /// point (FLD style). Prints the rows with the outputs appended.
    Eval {
        rules: PathBuf,
        /// Points file; standard input when omitted.
        #[arg(long)]
        points: Option<PathBuf>,
    },
    /// Draw a two-input rule base's control surface (its first output) as PNG.
    Surface {
        rules: PathBuf,
        #[arg(long)]
        png: PathBuf,
        /// Grid points per input.
        #[arg(long, default_value_t = 41)]
        resolution: usize,
    },
    /// Write the rule base for C++ fuzzylite 6: its FCL dialect or its FLL.
    Export {
        rules: PathBuf,
        /// `fuzzylite-fcl` or `fll`.
        #[arg(long, value_parser = ["fuzzylite-fcl", "fll"])]
        to: String,
        /// Where to write it; standard output when omitted.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing --out.
        #[arg(long)]
        force: bool,
        /// Centroid samples across a COG output's range (FLL only; fuzzylite's FCL importer
        /// always takes 100).
        #[arg(long, default_value_t = mm::fuzzy::export::DEFAULT_CENTROID_RESOLUTION)]
        resolution: u32,
    },
}

fn run(args: Args) -> mm::Result<()> {
    match args.command {
        Command::Eval { rules, points } => {
            let rule_base = RuleBase::read(&rules)?;
            // Rows are read, evaluated and printed one at a time: any length of stdin runs
            // in the memory of one line.
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            let (b, e) = (&rule_base.block, &rule_base.engine);
            match &points {
                Some(p) => {
                    let file = mm::input::open_regular(p)?;
                    let mut source = std::io::BufReader::new(file);
                    fld::eval_stream(&mut source, p, b, e, &mut out, &mm::cli::stdout_error)
                }
                None => {
                    let mut source = std::io::stdin().lock();
                    let origin = PathBuf::from("<stdin>");
                    fld::eval_stream(&mut source, &origin, b, e, &mut out, &mm::cli::stdout_error)
                }
            }
        }
        Command::Surface {
            rules,
            png,
            resolution,
        } => {
            let rule_base = RuleBase::read(&rules)?;
            let written = mm::analysis::surface::control_surface(&rule_base, &png, resolution)?;
            mm::outln!("wrote {}", written.display())?;
            Ok(())
        }
        Command::Export {
            rules,
            to,
            out,
            force,
            resolution,
        } => {
            use mm::fuzzy::export::{export, Dialect};
            let rule_base = RuleBase::read(&rules)?;
            let dialect = Dialect::parse(&to).expect("clap allows only the dialects' names");
            let text = export(&rule_base.block, dialect, resolution, &rules)?;
            match out {
                Some(path) => {
                    mm::fsutil::write_output(&path, force, "--out", text.as_bytes())?;
                }
                None => mm::out!("{text}")?,
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    mm::cli::main("mm-fuzzy", |args| run(args).map(|()| ExitCode::SUCCESS))
}
