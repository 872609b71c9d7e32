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

/// A report on standard output: pretty JSON with `--json`, else its text (its `Display`).
pub fn print_report<T: serde::Serialize + std::fmt::Display>(report: &T, json: bool) -> Result<()> {
    if json {
        // Reports are plain data with string keys: serde_json cannot fail on them.
        let text = serde_json::to_string_pretty(report).expect("a report serialises");
        print(format_args!("{text}\n"))
    } else {
        print(format_args!("{report}"))
    }
}

/// Parses the command line. A usage error is one line — clap's first, then where to look —
/// and exit 2; `--help` and `--version` print in full and exit 0.
pub(crate) fn parse_args<A: clap::Parser>(tool: &str) -> std::result::Result<A, ExitCode> {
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

/// A binary's whole `main`: parses the command line (`parse_args`), runs `run`, and maps
/// its outcome to the exit code in this one place ([`failure`] for an error). Every binary
/// is `fn main() -> ExitCode { mm::cli::main("mm-x", run) }`.
pub fn main<A, T, E>(tool: &str, run: impl FnOnce(A) -> std::result::Result<T, E>) -> ExitCode
where
    A: clap::Parser,
    T: Into<ExitCode>,
    E: AsError,
{
    let args = match parse_args::<A>(tool) {
        Ok(args) => args,
        Err(code) => return code,
    };
    match run(args) {
        Ok(code) => code.into(),
        Err(e) => failure(tool, e.as_error()),
    }
}

/// An error a binary's `run` returns: the library's own, or the binaries' `anyhow` one (which
/// dereferences to the error it carries, so [`failure`] still finds an [`Error`] in it).
pub trait AsError {
    /// The error to report.
    fn as_error(&self) -> &(dyn std::error::Error + 'static);
}

impl AsError for Error {
    fn as_error(&self) -> &(dyn std::error::Error + 'static) {
        self
    }
}

impl<T: std::ops::Deref<Target = dyn std::error::Error + Send + Sync + 'static>> AsError for T {
    fn as_error(&self) -> &(dyn std::error::Error + 'static) {
        &**self
    }
}

/// The exit code of a failed run: 0 (and nothing said) when standard output was closed by
/// its reader, otherwise the error on one line of standard error as `tool: error` and 2
/// (`EXIT_INTERRUPTED` for [`Error::Interrupted`]).
pub fn failure(tool: &str, error: &(dyn std::error::Error + 'static)) -> ExitCode {
    let code = match error.downcast_ref::<Error>() {
        Some(Error::StdoutClosed) => return ExitCode::SUCCESS,
        Some(Error::Interrupted { .. }) => EXIT_INTERRUPTED,
        _ => 2,
    };
    let _ = writeln!(std::io::stderr(), "{tool}: {error}");
    ExitCode::from(code)
}

/// The exit code of a run that an interrupt or termination signal ended before its end
/// without a result to show (an `mm-sweep` writes no summary then): 128 + SIGINT's 2, as a
/// shell reports a command its Ctrl-C ended.
pub(crate) const EXIT_INTERRUPTED: u8 = 130;

/// A flag that Ctrl-C, SIGTERM and SIGHUP set, so a long tool finishes what it writes and
/// stops (README, "Interrupting a run"). A second signal ends the process at once (exit
/// `EXIT_INTERRUPTED`): the way out when finishing takes too long. Installed once per
/// process; a failure to install leaves the default (the process ends at the signal).
pub fn stop_on_signal() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::Relaxed) {
            std::process::exit(i32::from(EXIT_INTERRUPTED));
        }
    });
    stop
}

/// A variable of the process environment, for the library's functions that read the
/// scheduler's (`shard::Shard::resolve`); one that is not Unicode reads as its lossy text, so
/// that it is reported rather than ignored.
pub fn environment(name: &str) -> Option<String> {
    std::env::var_os(name).map(|v| v.to_string_lossy().into_owned())
}
