//! mm-sweep through its binary: a short grid (8 runs of 3 s) whose summary and recordings are
//! the same bytes for any thread count and for shards merged; metrics that equal what
//! mm-analyze reads from the written files; limits that fail by run; bad sweep files refused
//! in one line.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn sweep_bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
}

fn scratch(test: &str) -> PathBuf {
    common::fresh_scratch("sweep", test)
}

/// Two headings × two payloads × a zipped friction group: 8 runs of 3 s.
fn short_sweep(dir: &Path, limits: &str) -> PathBuf {
    let path = dir.join("short.toml");
    std::fs::write(
        &path,
        format!(
            "[set]\n\"timing.duration_s\" = 3.0\n\
             [axes]\n\"initial.heading_rad\" = [0.7853981633974483, 0]\n\"arm.payload_kg\" = [0, 1.0]\n\
             friction = [{{ \"arm.plant_viscous_friction_factor\" = 1.0 }}, \
             {{ \"arm.plant_viscous_friction_factor\" = 3.0, \"arm.plant_coulomb_friction_nm\" = [0.3, 0.3, 0.3] }}]\n\
             [limits]\n{limits}"
        ),
    )
    .unwrap();
    path
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    sweep_bin().args(args).output().unwrap()
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

#[test]
fn one_thread_two_threads_and_merged_shards_give_the_same_bytes() {
    let dir = scratch("determinism");
    let sweep = short_sweep(&dir, "\"ee_error_whole_run.max_m\" = 1.0\n");
    let (one, two) = (dir.join("one"), dir.join("two"));
    for (out, threads) in [(&one, "1"), (&two, "2")] {
        let o = run(&[os(&sweep), os("--out"), os(out), os("--threads"), os(threads)]);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let read = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    // summary.json names the files it wrote; with the directories differing, compare the runs'
    // metrics and the recordings' bytes, and the CSV whole.
    let text = |p: PathBuf| String::from_utf8(read(p)).unwrap();
    assert_eq!(text(one.join("summary.csv")), text(two.join("summary.csv")));
    for k in 0..8 {
        let name = format!("run-{k:04}.mcap");
        assert!(read(one.join(&name)) == read(two.join(&name)), "{name} differs");
    }
    // The figures: one per numeric axis, the heat map over the first two; same pixels.
    for name in [
        "sweep_arm_payload_kg.png",
        "sweep_initial_heading_rad.png",
        "sweep_heat_arm_payload_kg_initial_heading_rad.png",
    ] {
        let png = read(one.join(name));
        assert!(png.starts_with(b"\x89PNG"), "{name}");
        assert!(
            png == read(two.join(name)),
            "{name} differs between thread counts"
        );
    }
    let summary = |p: &Path| -> serde_json::Value {
        let mut v: serde_json::Value = serde_json::from_slice(&read(p.join("summary.json"))).unwrap();
        for r in v["runs"].as_array_mut().unwrap() {
            r["file"] = serde_json::Value::Null;
        }
        v
    };
    assert_eq!(summary(&one), summary(&two));

    // Shards, each with --no-record and a --report, merged: the whole summary's bytes.
    let mut reports = Vec::new();
    for shard in ["0/3", "1/3", "2/3"] {
        let report = dir.join(format!("shard-{}.json", &shard[..1]));
        let o = run(&[
            os(&sweep),
            os("--no-record"),
            os("--out"),
            os(&dir.join(format!("s{}", &shard[..1]))),
            os("--shard"),
            os(shard),
            os("--report"),
            os(&report),
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
        reports.push(report);
    }
    let whole = dir.join("whole");
    let o = run(&[os(&sweep), os("--no-record"), os("--out"), os(&whole)]);
    assert_eq!(o.status.code(), Some(0));
    let merged = dir.join("merged");
    let mut args = vec![os("merge"), os("--out"), os(&merged)];
    args.extend(reports.iter().map(os));
    let o = run(&args);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    // Every f64 read back to its bits (serde_json's float_roundtrip), so the merge is exact.
    assert_eq!(
        text(whole.join("summary.json")),
        text(merged.join("summary.json"))
    );
    assert_eq!(text(whole.join("summary.csv")), text(merged.join("summary.csv")));
    let heat = "sweep_heat_arm_payload_kg_initial_heading_rad.png";
    assert!(
        read(whole.join(heat)) == read(merged.join(heat)),
        "merged figures differ"
    );
    // A shard missing is refused, naming what is missing.
    let o = run(&[os("merge"), os(&reports[0]), os(&reports[1])]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("runs 2, 5 are missing; of 3 shards, shard 2 is missing"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The summary's metrics are what mm-analyze reads from each written recording, so a sweep
/// measures exactly what a user analysing one of its files sees; and each run took its axes'
/// values (the payload is in the recorded scenario).
#[test]
fn the_summary_holds_what_mm_analyze_reads_from_each_file_and_limits_fail_by_run() {
    let dir = scratch("metrics");
    // Whole-run max ≤ 2 mm: the start at heading 0 and the 1 kg payload break it, the start
    // along the line without a payload does not.
    let sweep = short_sweep(&dir, "\"ee_error_whole_run.max_m\" = 0.002\n");
    let out = dir.join("out");
    let o = run(&[os(&sweep), os("--out"), os(&out), os("--threads"), os("2")]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let runs = summary["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 8);
    let violations = summary["violations"].as_array().unwrap();
    // Exactly the runs whose metric is over the bound, each named in the output.
    let over: Vec<u64> = runs
        .iter()
        .filter(|r| r["metrics"]["ee_error_whole_run.max_m"].as_f64().unwrap() > 0.002)
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    let named: Vec<u64> = violations.iter().map(|v| v["index"].as_u64().unwrap()).collect();
    assert!(!over.is_empty() && over.len() < 8, "{over:?}");
    assert_eq!(named, over);
    for k in &named {
        assert!(stdout.contains(&format!("in run {k} ")), "{stdout}");
    }
    for r in runs {
        let file = PathBuf::from(r["file"].as_str().unwrap());
        let analysed = Command::new(env!("CARGO_BIN_EXE_mm-analyze"))
            .arg(&file)
            .arg("--json")
            .output()
            .unwrap();
        assert_eq!(analysed.status.code(), Some(0));
        let m: serde_json::Value = serde_json::from_slice(&analysed.stdout).unwrap();
        for (key, path) in [
            ("ee_error_whole_run.max_m", ["ee_error_whole_run", "max_m"]),
            ("ee_error_after_settle.rms_m", ["ee_error_after_settle", "rms_m"]),
        ] {
            assert_eq!(r["metrics"][key], m[path[0]][path[1]], "{} {key}", file.display());
        }
        let payload = r["axes"]["arm.payload_kg"].as_f64().unwrap();
        let bytes = std::fs::read(&file).unwrap();
        let loaded = mm::read::load_embedded(std::io::Cursor::new(&bytes), &file).unwrap();
        assert_eq!(loaded.scenario.arm.payload_kg, payload);
        assert_eq!(loaded.scenario.timing.duration_s, 3.0);
    }
    // The aggregates: per payload value, the worst is the largest of its runs.
    let worst = summary["aggregates"]["arm.payload_kg"]["1.0"]["ee_error_whole_run.max_m"]["worst"]
        .as_f64()
        .unwrap();
    let largest = runs
        .iter()
        .filter(|r| r["axes"]["arm.payload_kg"] == serde_json::json!(1.0))
        .map(|r| r["metrics"]["ee_error_whole_run.max_m"].as_f64().unwrap())
        .fold(0.0, mm::math::max);
    assert_eq!(worst, largest);
}

use common::refused;

#[test]
fn bad_sweep_files_are_refused_in_one_line_naming_the_place() {
    let dir = scratch("bad");
    let file = dir.join("bad.toml");
    let sweep = |text: &str| {
        std::fs::write(&file, text).unwrap();
        refused(&run(&[
            os(&file),
            os("--no-record"),
            os("--out"),
            os(&dir.join("out")),
        ]))
    };
    let err = sweep("[axes]\n\"arm.payload_kg\" = [0.0]\n\"arm.no_such_key\" = [1.0]\n");
    assert!(
        err.contains("bad.toml:3:") && err.contains("arm.no_such_key"),
        "{err}"
    );
    let err = sweep("[axes]\n\"arm.payload_kg\" = []\n");
    assert!(err.contains("bad.toml:2:") && err.contains("no values"), "{err}");
    let err = sweep("[axes]\n\"arm.payload_kg\" = [0.0, -2.0]\n");
    assert!(
        err.contains("run 1") && err.contains("-2.0") && err.contains("arm.payload_kg"),
        "{err}"
    );
    let err = sweep("[axes]\n\"arm.payload_kg\" = [0.0]\n[limits]\n\"ee_error.nothing\" = 1.0\n");
    assert!(
        err.contains("bad.toml:4:") && err.contains("ee_error.nothing"),
        "{err}"
    );
    std::fs::write(
        &file,
        "[axes]\n\"arm.payload_kg\" = [0.0, 0.1, 0.2]\n\"initial.heading_rad\" = [0.0, 1.0]\n",
    )
    .unwrap();
    let err = refused(&run(&[os(&file), os("--max-runs"), os("5"), os("--no-record")]));
    assert!(err.contains("6 runs") && err.contains("--max-runs 5"), "{err}");
}

/// Issue 10's, 28's and 20's claims, held in CI: every run of the shipped robustness grid (192
/// runs, with the end of a fast move), of the held-out grid (128 runs, never tuned against), of
/// the invariance grid (36 runs on the world's axes and origin) and its held-out set (72 runs),
/// and of the trajectory grid (128 runs: circle, square, figure-eight, spiral)
/// meets its limits — after 2 s RMS ≤ 1 mm,
/// max ≤ 5 mm, no saturated step; whole run ≤ 50 mm — and the limits are the ones the
/// issue names.
#[test]
fn every_run_of_the_shipped_grids_is_within_its_limits() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for (file, runs) in [
        ("robustness.toml", 192),
        ("held-out.toml", 128),
        ("invariance.toml", 36),
        ("held-out-origin.toml", 72),
        ("trajectories.toml", 128),
    ] {
        let sweep = mm::sweep::Sweep::load(&root.join("fixtures/sweeps").join(file), 10_000).unwrap();
        assert_eq!(sweep.len(), runs, "{file}");
        let summary = sweep
            .run(&mm::sweep::SweepOptions {
                threads: 2,
                ..Default::default()
            })
            .unwrap();
        let bound = |key: &str| summary.limits[key].max.unwrap();
        assert_eq!(bound("ee_error_after_settle.rms_m"), 0.001, "{file}");
        assert_eq!(bound("ee_error_after_settle.max_m"), 0.005, "{file}");
        assert_eq!(bound("ee_error_whole_run.max_m"), 0.05, "{file}");
        for j in 0..3 {
            assert_eq!(
                bound(&format!("saturated_steps_after_settle[{j}]")),
                0.0,
                "{file}"
            );
        }
        assert!(summary.runs.iter().all(|r| r.error.is_none()), "{file}");
        assert!(summary.violations.is_empty(), "{file}: {:?}", summary.violations);
        assert_eq!(summary.exit_code(), 0);
    }
}

/// The held-out trajectories (issue 20, never tuned against) do not all meet issue 20's
/// after-settle bounds (the README gives the worst cases and why); what holds for every one of
/// its 80 runs is that it runs, keeps tracking (whole run within the 50 mm limit) and has
/// every stop's error back under 1 mm by the run's end.
#[test]
fn every_held_out_trajectory_keeps_tracking() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let sweep =
        mm::sweep::Sweep::load(&root.join("fixtures/sweeps/held-out-trajectories.toml"), 10_000).unwrap();
    assert_eq!(sweep.len(), 80);
    let summary = sweep
        .run(&mm::sweep::SweepOptions {
            threads: 2,
            ..Default::default()
        })
        .unwrap();
    for r in &summary.runs {
        assert!(r.error.is_none(), "run {}: {:?}", r.index, r.error);
        let whole = r.metrics["ee_error_whole_run.max_m"];
        assert!(whole <= 0.05, "run {} {:?}: {whole} m", r.index, r.axes);
        let last = r.metrics["ee_final_error_m"];
        assert!(last <= 0.001, "run {} {:?}: ends {last} m off", r.index, r.axes);
    }
}

#[test]
fn summary_csv_reads_back_with_a_standard_csv_reader() {
    // Python's csv module, an implementation of its own, reads every field back: string axis
    // values without quotes, list values whose commas are quoted, metrics to the bits of
    // summary.json, the error column whole.
    let dir = scratch("csv");
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/rulebases");
    let sweep = dir.join("csv.toml");
    std::fs::write(
        &sweep,
        format!(
            "[set]\n\"timing.duration_s\" = 1.0\n\
             [axes]\n\"arm.plant_coulomb_friction_nm\" = [[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]\n\
             [rulebases]\nhand = {{ arm = {:?} }}\nevolved = {{ arm = {:?} }}\n",
            rules.join("precompensator.fcl"),
            rules.join("precompensator-evolved.fcl")
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let o = run(&[os(&sweep), os("--no-record"), os("--out"), os(&out)]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let script = r#"
import csv, json, sys
with open(sys.argv[1], newline="") as f:
    rows = list(csv.reader(f))
print(json.dumps(rows))
"#;
    let parsed = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(out.join("summary.csv"))
        .output()
        .expect("python3 runs");
    assert!(
        parsed.status.success(),
        "{}",
        String::from_utf8_lossy(&parsed.stderr)
    );
    let rows: Vec<Vec<String>> = serde_json::from_slice(&parsed.stdout).unwrap();
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let header = &rows[0];
    assert_eq!(header[0], "run");
    assert_eq!(header.last().unwrap(), "error");
    let axes: Vec<String> = summary["axes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap().to_string())
        .collect();
    assert_eq!(header[1..=axes.len()], axes[..]);
    let runs = summary["runs"].as_array().unwrap();
    assert_eq!(rows.len(), 1 + runs.len());
    assert_eq!(runs.len(), 4);
    let mut sets = std::collections::BTreeSet::new();
    for (row, run) in rows[1..].iter().zip(runs) {
        assert_eq!(row.len(), header.len(), "{row:?}");
        assert_eq!(row[0], run["index"].to_string());
        for (k, axis) in axes.iter().enumerate() {
            let value = &run["axes"][axis];
            let expected = match value {
                serde_json::Value::String(s) => s.clone(),
                v => v.to_string(),
            };
            assert_eq!(row[1 + k], expected, "axis {axis}");
        }
        sets.insert(row[1 + axes.iter().position(|a| a == "rulebases").unwrap()].clone());
        for (k, metric) in header[1 + axes.len()..header.len() - 1].iter().enumerate() {
            let cell = &row[1 + axes.len() + k];
            match run["metrics"].get(metric).and_then(serde_json::Value::as_f64) {
                Some(v) => assert_eq!(cell.parse::<f64>().unwrap().to_bits(), v.to_bits(), "{metric}"),
                None => assert_eq!(cell, "", "{metric}"),
            }
        }
        assert_eq!(row.last().unwrap(), run["error"].as_str().unwrap_or(""));
    }
    // The set names as written in the sweep file, no quotes around them.
    assert_eq!(
        sets.into_iter().collect::<Vec<_>>(),
        ["evolved".to_string(), "hand".to_string()]
    );
    // A list value's commas are inside one field, quoted.
    let text = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    assert!(text.contains("\"[0.1,0.2,0.3]\""), "{text}");
}

mod common;
