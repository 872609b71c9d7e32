//! Output files: created once, refused when they exist unless the user forces it.

use std::path::Path;

use crate::error::{Error, Result};

/// Creates an output file, refusing an existing one unless `force`; `flag` is the option that
/// named it, for the error.
pub fn create_output(path: &Path, force: bool, flag: &str) -> Result<std::fs::File> {
    let mut open = std::fs::OpenOptions::new();
    open.write(true);
    if force {
        open.create(true).truncate(true);
    } else {
        open.create_new(true);
    }
    open.open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            Error::invalid(path, flag, "exists; pass --force to overwrite it")
        } else {
            Error::io(path, e)
        }
    })
}
