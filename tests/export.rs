//! `mm-export` (issue 23): tables that pandas, pyarrow and the csv module read back with
//! every bit of the recording, windows that read only their chunks, damaged and cut-short
//! recordings exported up to where they stop, and LZ4 files from another writer.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::bin;

/// The default run, recorded once for the whole suite.
fn recording() -> &'static Path {
    static FILE: OnceLock<PathBuf> = OnceLock::new();
    FILE.get_or_init(|| {
        let dir = common::scratch("export", "recording");
        let file = dir.join("default.mcap");
        let o = bin("mm-record")
            .arg("--out")
            .arg(&file)
            .arg("--force")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        file
    })
}

fn export(file: &Path, out: &Path, args: &[&str]) -> Output {
    bin("mm-export")
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .unwrap()
}

fn exported(file: &Path, out: &Path, args: &[&str]) -> serde_json::Value {
    let o = export(file, out, &[&["--json", "--force"], args].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tools").join(name)
}

#[test]
fn parquet_and_csv_hold_every_cell_of_the_recording_as_an_independent_reader_decodes_it() {
    let Some(python) = common::python("export check") else {
        return;
    };
    let dir = common::fresh_scratch("export", "independent");
    let (parquet, csv) = (dir.join("parquet"), dir.join("csv"));
    let report = exported(recording(), &parquet, &["--to", "parquet"]);
    exported(recording(), &csv, &["--to", "csv"]);
    let o = std::process::Command::new(&python)
        .arg(script("check_export.py"))
        .arg(recording())
        .arg(&parquet)
        .arg(&csv)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}{text}", String::from_utf8_lossy(&o.stderr));
    // 16 tables (every channel but the three drawings), and millions of cells.
    let tables = report["tables"].as_array().unwrap();
    assert_eq!(tables.len(), 16, "{report:#}");
    let cells: u64 = text.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(cells > 3_000_000, "{text}");
    // One row per controller step: 20 000 arm steps, 20 001 plant samples, 1 000 coordinator steps.
    let rows = |topic: &str| {
        tables.iter().find(|t| t["topic"] == topic).unwrap()["rows"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(rows("/arm/pid/output"), 20_000);
    assert_eq!(rows("/plant/state"), 20_001);
    assert_eq!(rows("/coordinator/nln/output"), 1_000);

    // The checker can fail: the tables of another run are not this recording's.
    let other = dir.join("other.mcap");
    let o = bin("mm-record")
        .arg("--scenario")
        .arg(common::fixtures().join("scenarios/chapter-short.toml"))
        .arg("--out")
        .arg(&other)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = std::process::Command::new(&python)
        .arg(script("check_export.py"))
        .arg(&other)
        .arg(&parquet)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stdout));
}

#[test]
fn an_export_is_the_same_bytes_every_time() {
    let dir = common::fresh_scratch("export", "deterministic");
    for to in ["parquet", "csv"] {
        let (a, b) = (dir.join(format!("{to}-a")), dir.join(format!("{to}-b")));
        exported(recording(), &a, &["--to", to]);
        exported(recording(), &b, &["--to", to]);
        for entry in std::fs::read_dir(&a).unwrap() {
            let name = entry.unwrap().file_name();
            if name == "export.json" {
                continue; // names its own directory
            }
            assert_eq!(
                std::fs::read(a.join(&name)).unwrap(),
                std::fs::read(b.join(&name)).unwrap(),
                "{name:?}"
            );
        }
    }
}

#[test]
fn a_window_reads_only_its_chunks_and_holds_exactly_the_whole_exports_rows_in_it() {
    let dir = common::fresh_scratch("export", "window");
    let topics = "/arm/pid/output,/plant/state,/coordinator/nln/output,/viz/tool,/snapshot";
    exported(
        recording(),
        &dir.join("whole"),
        &["--to", "csv", "--topics", topics],
    );
    let report = exported(
        recording(),
        &dir.join("window"),
        &["--to", "csv", "--topics", topics, "--start", "5", "--end", "6.5"],
    );
    assert_eq!(report["indexed"], true, "{report:#}");
    let (read, all) = (
        report["chunks_read"].as_u64().unwrap(),
        report["chunks_in_file"].as_u64().unwrap(),
    );
    assert!(read <= 3 && all >= 20, "{read} of {all} chunks");
    for file in [
        "arm.pid.output.csv",
        "plant.state.csv",
        "coordinator.nln.output.csv",
        "viz.tool.csv",
        "snapshot.csv",
    ] {
        let whole = lines(&dir.join("whole").join(file));
        let window = lines(&dir.join("window").join(file));
        let t_s = |l: &String| l.split(',').nth(2).unwrap().parse::<f64>().unwrap();
        let expected: Vec<String> = std::iter::once(whole[0].clone())
            .chain(
                whole[1..]
                    .iter()
                    .filter(|l| (5.0..=6.5).contains(&t_s(l)))
                    .cloned(),
            )
            .collect();
        assert_eq!(window, expected, "{file}");
    }
    let pid = lines(&dir.join("window/arm.pid.output.csv"));
    assert_eq!(pid.len() - 1, 1501, "steps 5000..=6500");
}

#[test]
fn a_cut_short_recording_exports_every_row_before_the_cut_and_says_it_is_partial() {
    let dir = common::fresh_scratch("export", "cut");
    let bytes = std::fs::read(recording()).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let whole_dir = dir.join("whole");
    exported(
        recording(),
        &whole_dir,
        &["--to", "csv", "--topics", "/arm/pid/output"],
    );
    let o = export(
        &cut,
        &dir.join("cut"),
        &["--to", "csv", "--topics", "/arm/pid/output", "--json"],
    );
    assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        report["partial"].as_str().unwrap().contains("cut short"),
        "{report:#}"
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cut/export.json")).unwrap()).unwrap();
    assert_eq!(manifest["partial"], report["partial"]);
    let whole = lines(&whole_dir.join("arm.pid.output.csv"));
    let partial = lines(&dir.join("cut/arm.pid.output.csv"));
    assert!(
        partial.len() > 5_000 && partial.len() < whole.len(),
        "{} rows",
        partial.len()
    );
    assert_eq!(
        partial[..],
        whole[..partial.len()],
        "a prefix of the whole export"
    );

    // Without a summary a window walks from the start, and still holds just the window.
    let o = export(
        &cut,
        &dir.join("cut-window"),
        &[
            "--to",
            "csv",
            "--topics",
            "/arm/pid/output",
            "--start",
            "2",
            "--end",
            "3",
            "--json",
        ],
    );
    assert_eq!(o.status.code(), Some(3));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["indexed"], false);
    assert_eq!(lines(&dir.join("cut-window/arm.pid.output.csv")).len() - 1, 1001);
}

#[test]
fn a_damaged_chunk_ends_the_export_there_with_exit_1_and_names_the_place() {
    let dir = common::fresh_scratch("export", "damaged");
    let mut bytes = std::fs::read(recording()).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[10];
    // A byte inside the compressed data of chunk 11: its CRC or zstd fails.
    let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    bytes[at] ^= 0x40;
    let damaged = dir.join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let o = export(&damaged, &dir.join("out"), &["--to", "csv", "--json"]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let why = report["partial"].as_str().unwrap();
    assert!(
        why.contains(&format!("byte {}", chunk.chunk_start_offset)),
        "{why}"
    );
    let rows = lines(&dir.join("out/arm.pid.output.csv")).len() - 1;
    assert!((5_000..15_000).contains(&rows), "{rows} rows before chunk 11");
    // A window before the damage reads only sound chunks: a complete export.
    let o = export(&damaged, &dir.join("early"), &["--to", "csv", "--end", "2"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_windows_topics_and_outputs_are_one_line_and_exit_2() {
    let dir = common::fresh_scratch("export", "refusals");
    let file = recording();
    let out = dir.join("out");
    let cases: [(&[&str], &str); 5] = [
        (&["--start", "25"], "--start: 25 s is past the run's end at 20 s"),
        (
            &["--start", "5", "--end", "5"],
            "--end: 5 s is not after --start 5 s",
        ),
        (&["--start=-1"], "--start: -1 s is not a time in the run"),
        (&["--end", "NaN"], "--end: NaN s is not a time in the run"),
        (&["--topics", "/arm/pid/output,/nope"], "has no topic `/nope`"),
    ];
    for (args, says) in cases {
        let err = common::refused(&export(file, &out, args));
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote nothing");
    }
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("mine.txt"), "not an export").unwrap();
    let err = common::refused(&export(file, &out, &[]));
    assert!(err.contains("exists; pass --force"), "{err}");
    let err = common::refused(&export(file, &out, &["--force"]));
    assert!(err.contains("not an mm-export directory"), "{err}");
    assert!(out.join("mine.txt").exists(), "the user's directory is kept");
    let text = dir.join("notes.mcap");
    std::fs::write(&text, "hello").unwrap();
    let err = common::refused(&export(&text, &dir.join("x"), &[]));
    assert!(
        err.contains("notes.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
}

#[test]
fn lz4_chunks_from_another_writer_read_as_the_original() {
    let Some(python) = common::python("lz4 check") else {
        return;
    };
    let dir = common::fresh_scratch("export", "lz4");
    let lz4 = dir.join("lz4.mcap");
    let o = std::process::Command::new(&python)
        .arg(script("recompress_lz4.py"))
        .arg(recording())
        .arg(&lz4)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = mcap::Summary::read(&std::fs::read(&lz4).unwrap())
        .unwrap()
        .unwrap();
    assert!(summary.chunk_indexes.iter().all(|c| c.compression == "lz4"));
    // The same verdict, metrics and tables as the zstd original.
    let o = bin("mm-replay").arg(&lz4).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stdout));
    let metrics = |f: &Path| {
        let o = bin("mm-analyze").arg(f).arg("--json").output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v.as_object_mut().unwrap().remove("file");
        v
    };
    assert_eq!(metrics(&lz4), metrics(recording()));
    exported(recording(), &dir.join("zstd-tables"), &["--to", "csv"]);
    let report = exported(
        &lz4,
        &dir.join("lz4-tables"),
        &["--to", "csv", "--start", "3", "--end", "4"],
    );
    assert_eq!(report["indexed"], true);
    let whole = lines(&dir.join("zstd-tables/plant.state.csv"));
    let window = lines(&dir.join("lz4-tables/plant.state.csv"));
    assert_eq!(window[1..], whole[3001..=4001]);
}

#[test]
fn the_readme_recipe_plots_joint_1s_torque() {
    let Some(python) = common::python("README pandas recipe") else {
        return;
    };
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let recipe = readme
        .split("<!-- pandas recipe (tests/export.rs) -->")
        .nth(1)
        .and_then(|s| s.split("```python\n").nth(1))
        .and_then(|s| s.split("```").next())
        .expect("the README's pandas recipe");
    assert!(recipe.lines().count() <= 5, "{recipe}");
    let dir = common::fresh_scratch("export", "recipe");
    exported(recording(), &dir.join("tables"), &[]);
    let o = std::process::Command::new(&python)
        .arg("-c")
        .arg(recipe)
        .current_dir(&dir)
        .env("MPLBACKEND", "Agg")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let png = std::fs::read(dir.join("torque.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

/// `tools/check_ros2.py` on a bag: rosbags' reading of it against the recording.
fn check_ros2(python: &Path, recording: &Path, bag: &Path, window: &[&str]) -> Output {
    std::process::Command::new(python)
        .arg(script("check_ros2.py"))
        .arg(recording)
        .arg(bag)
        .args(window)
        .output()
        .unwrap()
}

#[test]
fn a_ros2_bag_holds_every_sample_as_rosbags_decodes_it() {
    let Some(python) = common::python("ROS 2 export check") else {
        return;
    };
    let dir = common::fresh_scratch("export", "ros2");
    let bag = dir.join("run");
    let report = exported(recording(), &bag, &["--to", "ros2"]);
    let o = check_ros2(&python, recording(), &bag, &[]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}{text}", String::from_utf8_lossy(&o.stderr));
    // Five topics, one message per plant sample on each of the pose and joint topics.
    let topics: Vec<(&str, u64)> = report["tables"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| (t["topic"].as_str().unwrap(), t["rows"].as_u64().unwrap()))
        .collect();
    assert_eq!(
        topics,
        [
            ("/joint_states", 20_001),
            ("/platform/pose", 20_001),
            ("/tf", 1_001),
            ("/tool/desired_pose", 20_000),
            ("/tool/pose", 20_001),
        ]
    );
    assert!(bag.join("run_0.mcap").is_file() && bag.join("metadata.yaml").is_file());
    let values: u64 = text.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(values > 700_000, "{text}");

    // A window: only its samples, read through the chunk index, and the checker agrees.
    let windowed = dir.join("window");
    let report = exported(
        recording(),
        &windowed,
        &["--to", "ros2", "--start", "5", "--end", "6"],
    );
    assert!(report["chunks_read"].as_u64().unwrap() < 21, "{report:#}");
    let o = check_ros2(&python, recording(), &windowed, &["5", "6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    // The checker can fail: the whole bag is not the window's.
    let o = check_ros2(&python, recording(), &bag, &["5", "6"]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stdout));

    // --topics names the bag's topics; another is refused in one line.
    let one = dir.join("one");
    let report = exported(recording(), &one, &["--to", "ros2", "--topics", "/tf"]);
    assert_eq!(report["tables"].as_array().unwrap().len(), 1);
    let o = export(
        recording(),
        &dir.join("bad"),
        &["--to", "ros2", "--topics", "/plant/state"],
    );
    let line = common::refused(&o);
    assert!(
        line.contains("--topics") && line.contains("/joint_states"),
        "{line}"
    );
    // An existing directory without --force.
    let line = common::refused(&export(recording(), &bag, &["--to", "ros2"]));
    assert!(line.contains("--force"), "{line}");
}

#[test]
fn a_cut_short_recording_gives_a_bag_up_to_the_cut_marked_partial() {
    let dir = common::fresh_scratch("export", "ros2-cut");
    let bytes = std::fs::read(recording()).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = export(&cut, &dir.join("bag"), &["--to", "ros2", "--json"]);
    assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        report["partial"].as_str().unwrap().contains("cut short"),
        "{report:#}"
    );
    let rows = report["tables"][0]["rows"].as_u64().unwrap();
    assert!(rows > 1_000 && rows < 20_001, "{report:#}");
    let yaml = std::fs::read_to_string(dir.join("bag/metadata.yaml")).unwrap();
    assert!(
        yaml.contains("\"mm.partial\": \"the recording is cut short"),
        "{yaml}"
    );
    assert!(yaml.contains(&format!("message_count: {rows}")), "{yaml}");
}
