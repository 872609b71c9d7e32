//! Helpers shared by the integration tests that compare against Python reference
//! implementations.

use std::path::PathBuf;

/// The venv's Python that `tools/test` sets up (`MM_PYTHON`). Without it the caller skips,
/// unless `MM_REQUIRE_PYTHON=1` (set by `tools/test` and so by CI), where that is a failure.
pub fn python(what: &str) -> Option<PathBuf> {
    match std::env::var_os("MM_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            assert!(
                std::env::var("MM_REQUIRE_PYTHON").as_deref() != Ok("1"),
                "MM_REQUIRE_PYTHON=1 but MM_PYTHON is not set: run the tests through tools/test"
            );
            eprintln!("{what} skipped: MM_PYTHON not set (tools/test sets it)");
            None
        }
    }
}
