//! What every binary shares: printing to standard output, where a reader that has gone away
//! (`mm-fuzzy eval … | head -1`) ends the tool quietly with exit 0 as ripgrep does, and the
//! one place a failure becomes its message and exit code 2.

use std::io::Write;
use std::process::ExitCode;

use crate::error::{Error, Result};

/// Writes to standard output. A closed pipe is [`Error::StdoutClosed`]; any other failure
/// names `<stdout>`.
pub fn print(args: std::fmt::Arguments<'_>) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(args)
        .and_then(|()| out.flush())
        .map_err(stdout_error)
}

/// A failed write to standard output: [`Error::StdoutClosed`] for a closed pipe.
pub fn stdout_error(e: std::io::Error) -> Error {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        Error::StdoutClosed
    } else {
        Error::io("<stdout>", e)
    }
}

/// `print!` to standard output through [`print`]; evaluates to its `Result`.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::print(format_args!($($arg)*))
    };
}

/// `println!` to standard output through [`print`]; evaluates to its `Result`.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::cli::print(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::cli::print(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// Parses the command line. A usage error is one line — clap's first, then where to look —
/// and exit 2; `--help` and `--version` print in full and exit 0.
pub fn parse_args<A: clap::Parser>(tool: &str) -> std::result::Result<A, ExitCode> {
    A::try_parse().map_err(|e| {
        use clap::error::ErrorKind;
        match e.kind() {
            ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
                let _ = e.print();
                ExitCode::SUCCESS
            }
            ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                let _ = e.print();
                ExitCode::from(2)
            }
            _ => {
                // The message is the lines before clap's "Usage:" (a list of missing
                // arguments follows its first line), without tips, joined into one.
                let text = e.render().to_string();
                let message: Vec<&str> = text
                    .lines()
                    .map(str::trim)
                    .take_while(|l| !l.starts_with("Usage:"))
                    .filter(|l| !l.is_empty() && !l.starts_with("tip:"))
                    .collect();
                let message = message.join(" ");
                let message = message.strip_prefix("error: ").unwrap_or(&message);
                let _ = writeln!(std::io::stderr(), "{tool}: {message} (see {tool} --help)");
                ExitCode::from(2)
            }
        }
    })
}

/// The exit code of a failed run: 0 (and nothing said) when standard output was closed by
/// its reader, otherwise the error on one line of standard error as `tool: error` and 2.
pub fn failure(tool: &str, error: &(dyn std::error::Error + 'static)) -> ExitCode {
    if matches!(error.downcast_ref::<Error>(), Some(Error::StdoutClosed)) {
        return ExitCode::SUCCESS;
    }
    let _ = writeln!(std::io::stderr(), "{tool}: {error}");
    ExitCode::from(2)
}
