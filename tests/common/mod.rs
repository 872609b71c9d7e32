//! Helpers shared by the integration tests that compare against Python reference
//! implementations.

use std::path::PathBuf;

/// The venv's Python that `tools/test` sets up (`MM_PYTHON`). Without it the caller skips,
/// unless `MM_REQUIRE_PYTHON=1` (set by `tools/test` and so by CI), where that is a failure.
#[allow(dead_code)] // each test file that includes this module uses what it needs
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

/// Records a small GA run (6 chromosomes, 3 generations, one short move) into `dir/ga.mcap`
/// with `mm-evolve` and returns that path. `evolve_bin` is the test's `CARGO_BIN_EXE_mm-evolve`.
#[allow(dead_code)]
pub fn record_small_ga(evolve_bin: &str, dir: &std::path::Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(
        dir.join("small.toml"),
        "[ga]\npopulation = 6\ngenerations = 3\n[[ga.fitness.trajectories]]\nkind = \"move\"\n\
         offset_rad = [0.1, 0.1, 0.1]\nmove_s = 0.2\nhold_s = 0.1\n",
    )
    .unwrap();
    let out = std::process::Command::new(evolve_bin)
        .args([
            "ga",
            "--config",
            "small.toml",
            "--out",
            "ga.fcl",
            "--record",
            "ga.mcap",
            "--force",
        ])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    dir.join("ga.mcap")
}
