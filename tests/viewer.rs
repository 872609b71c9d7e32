//! What a Foxglove-family viewer computes from mm's files: the time range from the chunk
//! indexes (in Rust, on every kind of file mm writes), and, through `tools/viewer-check` (Node,
//! with @mcap/core, @mcap/support and protobufjs, the libraries Foxglove and Lichtblick read
//! MCAP with), indexed and streamed reads that agree, messages that decode from their embedded
//! schemas, and layout message paths that resolve to numbers on every message.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(test: &str) -> PathBuf {
    common::scratch("viewer", test)
}

fn record(dir: &Path, extra: &[&str]) -> PathBuf {
    let path = dir.join("run.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_mm-record"))
        .args(extra)
        .arg("--out")
        .arg(&path)
        .arg("--force")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    path
}

/// (earliest chunk message_start_time, latest message_end_time), as a viewer takes the range;
/// (first, last) message log_time; and how many chunks hold no message.
fn ranges(bytes: &[u8]) -> ((u64, u64), (u64, u64), usize) {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let chunks = &summary.chunk_indexes;
    assert!(!chunks.is_empty());
    let viewer = (
        chunks.iter().map(|c| c.message_start_time).min().unwrap(),
        chunks.iter().map(|c| c.message_end_time).max().unwrap(),
    );
    let empty = chunks
        .iter()
        .filter(|c| c.message_index_offsets.is_empty())
        .count();
    let mut times = mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| m.unwrap().log_time);
    let first = times.next().expect("a message");
    let last = times.fold(first, u64::max);
    (viewer, (first, last), empty)
}

fn assert_viewer_range_is_the_messages(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    let (viewer, messages, empty) = ranges(&bytes);
    assert_eq!(empty, 0, "{}: chunks without messages", path.display());
    assert_eq!(viewer, messages, "{}", path.display());
}

/// `mm-diff --view` of `run` and the same run with the evolved precompensator, in `dir`.
fn comparison_view(dir: &Path, run: &Path) -> PathBuf {
    let evolved = dir.join("evolved.mcap");
    let rules = common::fixtures().join("rulebases/precompensator-evolved.fcl");
    let o = Command::new(env!("CARGO_BIN_EXE_mm-record"))
        .arg("--out")
        .arg(&evolved)
        .arg("--force")
        .arg("--rules-arm")
        .arg(&rules)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let view = dir.join("view.mcap");
    let o = Command::new(env!("CARGO_BIN_EXE_mm-diff"))
        .arg(run)
        .arg(&evolved)
        .arg("--view")
        .arg(&view)
        .arg("--force")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    view
}

#[test]
fn the_time_range_a_viewer_computes_is_the_runs_on_every_file_mm_writes() {
    let dir = scratch("range");
    let run = record(&dir, &[]);
    assert_viewer_range_is_the_messages(&run);
    // The run starts at the epoch (2024-01-01) and lasts 20 s.
    let (viewer, _, _) = ranges(&std::fs::read(&run).unwrap());
    assert_eq!(viewer, (1_704_067_200_000_000_000, 1_704_067_220_000_000_000));
    // mm-diff's comparison view of this run and one with the evolved precompensator.
    let view = comparison_view(&dir, &run);
    assert_viewer_range_is_the_messages(&view);
    assert_eq!(ranges(&std::fs::read(&view).unwrap()).0, viewer);

    let evolution = common::record_small_ga(env!("CARGO_BIN_EXE_mm-evolve"), &dir.join("ga"));
    assert_viewer_range_is_the_messages(&evolution);
    // A sweep's run file, written with the MCAP writer on the worker's thread.
    let sweep = dir.join("sweep.toml");
    std::fs::write(
        &sweep,
        format!(
            "base = {:?}\n[set]\n\"timing.duration_s\" = 2.0\n[axes]\n\"initial.heading_rad\" = [2.0]\n",
            root()
                .join("fixtures/defaults/scenario.toml")
                .display()
                .to_string()
        ),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
        .arg(&sweep)
        .arg("--out")
        .arg(dir.join("sweep-out"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run = dir.join("sweep-out/run-0000.mcap");
    assert_viewer_range_is_the_messages(&run);
    let (viewer, _, _) = ranges(&std::fs::read(&run).unwrap());
    assert_eq!(viewer, (1_704_067_200_000_000_000, 1_704_067_202_000_000_000));
    // The golden files are mm-regress's own re-recordings.
    let mut goldens = 0;
    for entry in std::fs::read_dir(root().join("fixtures/golden")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "mcap") {
            assert_viewer_range_is_the_messages(&path);
            goldens += 1;
        }
    }
    assert!(goldens >= 8, "{goldens} golden files");
}

fn run_viewer_check(tsx: &Path, file: &Path, layout: &str) -> String {
    let out = Command::new(tsx)
        .current_dir(root().join("tools/viewer-check"))
        .arg("check.ts")
        .arg(file)
        .arg(root().join("tools").join(layout))
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "{}: {stdout}\n{stderr}", file.display());
    stdout
}

fn field(summary: &str, key: &str) -> u64 {
    let v: serde_json::Value = serde_json::from_str(summary.trim()).unwrap();
    match &v[key] {
        serde_json::Value::Number(n) => n.as_u64().unwrap(),
        serde_json::Value::String(s) => s.parse().unwrap(),
        other => panic!("{key}: {other}"),
    }
}

#[test]
fn foxglove_s_readers_see_the_run_and_every_layout_path_plots() {
    let Some(tsx) = common::viewer_tsx() else { return };
    let dir = scratch("node");
    let run = record(&dir, &[]);
    let summary = run_viewer_check(&tsx, &run, "foxglove-layout.json");
    // The same range the Rust reader computes, and one message per controller step.
    assert_eq!(field(&summary, "range_start_ns"), 1_704_067_200_000_000_000);
    assert_eq!(field(&summary, "range_end_ns"), 1_704_067_220_000_000_000);
    let messages = mcap::MessageStream::new(&std::fs::read(&run).unwrap())
        .unwrap()
        .count() as u64;
    assert_eq!(field(&summary, "messages"), messages);
    assert!(field(&summary, "paths_checked") >= 20, "{summary}");
    // The 1 kHz plots (five panels, three joints each) resolve on each of the 20 000 steps.
    assert!(field(&summary, "values_checked") >= 15 * 20_000, "{summary}");

    // mm-diff's comparison view of this run and one with the evolved precompensator, with
    // the layout that overlays them: both runs' plots (A and B) and the /diff plots.
    let view = comparison_view(&dir, &run);
    let summary = run_viewer_check(&tsx, &view, "foxglove-diff-layout.json");
    assert_eq!(field(&summary, "range_start_ns"), 1_704_067_200_000_000_000);
    assert_eq!(field(&summary, "range_end_ns"), 1_704_067_220_000_000_000);
    assert!(field(&summary, "paths_checked") >= 60, "{summary}");
    // Both runs' 1 kHz plots and the /diff plots, on every step.
    assert!(field(&summary, "values_checked") >= 40 * 20_000, "{summary}");

    let evolution = common::record_small_ga(env!("CARGO_BIN_EXE_mm-evolve"), &dir.join("ga"));
    let summary = run_viewer_check(&tsx, &evolution, "foxglove-evolution-layout.json");
    assert!(field(&summary, "paths_checked") >= 3, "{summary}");
}
