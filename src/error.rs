//! The library's one error type. Every variant names the file (and, where there is one, the
//! place in it), because a user staring at "invalid value" with no location learns nothing.

use std::path::PathBuf;

/// The library's result, [`Error`] by default.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
/// Every way the library fails; each names the file it concerns.
pub enum Error {
    #[error("{}: {source}", path.display())]
    /// Reading or writing a file failed.
    Io {
        /// The file.
        path: PathBuf,
        #[source]
        /// What the operating system said.
        source: std::io::Error,
    },

    /// A syntax error in a text file (FCL, TOML, FLD points), with a 1-based line and column.
    #[error("{}:{line}:{column}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column, in characters.
        column: usize,
        /// What is wrong there.
        message: String,
    },

    /// A value that parses but is out of range or inconsistent; `field` is a dotted path.
    #[error("{}: {field}: {message}", path.display())]
    Invalid {
        /// The file (or `file:attachment` inside a recording).
        path: PathBuf,
        /// The dotted field, section or channel concerned.
        field: String,
        /// What is wrong with it.
        message: String,
    },

    /// Standard output was closed by its reader: the tool stops quietly
    /// ([`crate::cli::failure`]).
    #[error("standard output was closed")]
    StdoutClosed,

    /// An interrupt or termination signal ended a job before it had a result to write; what
    /// it says is what was kept (exit `crate::cli::EXIT_INTERRUPTED`).
    #[error("interrupted: {kept}")]
    Interrupted {
        /// What was finished and kept, and what was not written.
        kept: String,
    },
}

impl Error {
    /// An IO failure on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A value in `path` at `field` that parses but is out of range or inconsistent.
    pub(crate) fn invalid(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Invalid {
            path: path.into(),
            field: field.into(),
            message: message.into(),
        }
    }
}

/// 1-based line and column of a byte offset, as editors count them (columns in characters).
pub(crate) fn line_column(text: &str, byte_offset: usize) -> (usize, usize) {
    let offset = byte_offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

/// Refuses `text` longer than `limit`, naming `path` and what kind of input it is.
pub(crate) fn check_length(text: &str, limit: usize, path: &std::path::Path, kind: &str) -> Result<()> {
    if text.len() > limit {
        return Err(Error::invalid(
            path,
            "file",
            format!("is {} bytes; {kind} may be at most {limit}", text.len()),
        ));
    }
    Ok(())
}
