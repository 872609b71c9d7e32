//! mm-fuzzy: probe a rule base.

use std::io::Read;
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
}

fn run(args: Args) -> mm::Result<()> {
    match args.command {
        Command::Eval { rules, points } => {
            let rule_base = RuleBase::read(&rules)?;
            let (text, origin) = match &points {
                Some(p) => (mm::error::read_text(p)?, p.clone()),
                None => {
                    let mut text = String::new();
                    std::io::stdin()
                        .read_to_string(&mut text)
                        .map_err(|e| mm::Error::io("<stdin>", e))?;
                    (text, PathBuf::from("<stdin>"))
                }
            };
            let table = fld::parse(&text, &origin, &rule_base.block)?;
            print!("{}", fld::evaluate(&table, &rule_base.block, &rule_base.engine));
            Ok(())
        }
        Command::Surface {
            rules,
            png,
            resolution,
        } => {
            let rule_base = RuleBase::read(&rules)?;
            let written = mm::analysis::plots::control_surface(&rule_base, &png, resolution)?;
            println!("wrote {}", written.display());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mm-fuzzy: {e}");
            ExitCode::from(2)
        }
    }
}
