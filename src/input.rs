//! Input files, read whole: regular files only (a device or FIFO would be read for ever),
//! capped in size, decoded as UTF-8, TOML or JSON, with every error naming the file and, where
//! there is one, the place in it (ARCHITECTURE.md, "Errors and reports").

use crate::error::{check_length, line_column, Error, Result};

/// Opens an input that must be a regular file: a device or FIFO (`/dev/zero`) would be read
/// for ever, a directory not at all.
pub fn open_regular(path: &std::path::Path) -> Result<std::fs::File> {
    let not_regular = || {
        Error::invalid(
            path,
            "file",
            "is not a regular file (a directory, device or FIFO); give a file",
        )
    };
    // Looked at before opening: opening a FIFO blocks until someone writes to it.
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(not_regular());
    }
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    match file.metadata() {
        Ok(m) if m.is_file() => Ok(file),
        Ok(_) => Err(not_regular()),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// The bytes of a regular file of at most `limit` bytes; a larger one is refused as `field`:
/// "is larger than N bytes, the limit for `kind`".
pub(crate) fn read_capped(path: &std::path::Path, limit: u64, field: &str, kind: &str) -> Result<Vec<u8>> {
    use std::io::Read;
    let file = open_regular(path)?;
    let mut bytes = Vec::new();
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > limit {
        return Err(Error::invalid(
            path,
            field,
            format!("is larger than {limit} bytes, the limit for {kind}"),
        ));
    }
    Ok(bytes)
}

/// Largest text input (rule base, scenario, config, points file, report): a thousand times
/// any real one, and far below the memory budget.
pub(crate) const MAX_TEXT_BYTES: u64 = 16 << 20;

/// Reads a whole text file: a regular file (a device or FIFO such as `/dev/zero` would be
/// read forever) of at most [`MAX_TEXT_BYTES`], in UTF-8; each refusal names the file, and
/// invalid UTF-8 its line and column.
pub(crate) fn read_text(path: &std::path::Path) -> Result<String> {
    let bytes = read_capped(path, MAX_TEXT_BYTES, "file", "a text input")?;
    String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let text = String::from_utf8_lossy(&e.as_bytes()[..valid]);
        let (line, column) = line_column(&text, valid);
        Error::Parse {
            path: path.to_path_buf(),
            line,
            column,
            message: "not valid UTF-8".into(),
        }
    })
}

/// [`read_text`] of a file that `field` of `referrer` names (a scenario's rule base, an
/// evolve config's scenario): a file that cannot be read is the referrer's error at that
/// field, so the message leads to the line that pointed there
/// (`s.toml:23:9: precompensator.rules: rule base /dev/zero is not a regular file …`). What is wrong
/// inside a file that was read (its UTF-8) is that file's, with its own line.
pub(crate) fn read_referenced(
    path: &std::path::Path,
    referrer: &std::path::Path,
    field: &str,
    what: &str,
) -> Result<String> {
    read_text(path).map_err(|e| match e {
        Error::Io { source, .. } => Error::invalid(
            referrer,
            field,
            format!("cannot read {what} {}: {source}", path.display()),
        ),
        Error::Invalid { path: p, message, .. } if p == path => {
            Error::invalid(referrer, field, format!("{what} {} {message}", p.display()))
        }
        e => e,
    })
}

/// Largest TOML document parsed (scenarios, evolve configs, sweeps), from a file or a
/// recording's metadata. The TOML parser builds a document tree first, at up to ~90 bytes per
/// byte of input (11 MB of one-key tables took 1 GB), so the text cap is what keeps a parse
/// under the 100 MB budget; the default scenario is 2 KB.
pub(crate) const MAX_TOML_BYTES: usize = 256 << 10;

/// Reads a JSON file (a regression report, a sweep summary) into `T`; errors name the file,
/// line and column.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| Error::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })
}

/// Parses TOML into `T`; syntax errors and unknown keys name the line and column.
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, path: &std::path::Path) -> Result<T> {
    check_length(text, MAX_TOML_BYTES, path, "a TOML input")?;
    toml::from_str::<T>(text).map_err(|e| {
        let (line, column) = e.span().map_or((1, 1), |s| line_column(text, s.start));
        Error::Parse {
            path: path.to_path_buf(),
            line,
            column,
            // One line: toml's messages can run on ("duplicate key" adds where the first was).
            message: e
                .message()
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect::<Vec<_>>()
                .join("; "),
        }
    })
}
