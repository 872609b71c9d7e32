//! Helpers shared by the integration tests: scratch directories, the fixtures, the Python
//! reference implementations, small recordings.

use std::path::PathBuf;

/// One of mm's binaries, as this test build made it.
#[allow(dead_code)]
pub fn bin(name: &str) -> std::process::Command {
    std::process::Command::new(match name {
        "mm-record" => env!("CARGO_BIN_EXE_mm-record"),
        "mm-replay" => env!("CARGO_BIN_EXE_mm-replay"),
        "mm-fuzzy" => env!("CARGO_BIN_EXE_mm-fuzzy"),
        "mm-evolve" => env!("CARGO_BIN_EXE_mm-evolve"),
        "mm-analyze" => env!("CARGO_BIN_EXE_mm-analyze"),
        "mm-regress" => env!("CARGO_BIN_EXE_mm-regress"),
        "mm-sweep" => env!("CARGO_BIN_EXE_mm-sweep"),
        "mm-export" => env!("CARGO_BIN_EXE_mm-export"),
        "mm-diff" => env!("CARGO_BIN_EXE_mm-diff"),
        other => panic!("no binary {other}"),
    })
}

/// A refusal as every tool must give it: exit 2, one line on stderr, no panic. Returns the
/// line.
#[allow(dead_code)]
pub fn refused(o: &std::process::Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.lines().count(), 1, "one line, got: {err}");
    err
}

/// The repository's `fixtures/`.
#[allow(dead_code)] // each test file that includes this module uses what it needs
pub fn fixtures() -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// The files of `fixtures/<dir>` with this extension, sorted: the shipped scenarios or rule
/// bases, in the same order on every machine.
#[allow(dead_code)]
pub fn fixture_files(dir: &str, extension: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(fixtures().join(dir))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == extension))
        .collect();
    files.sort();
    files
}

/// A scratch directory for one test, `<temp>/mm-<suite>-<pid>-<test>`, created. The first
/// call in a process empties whatever is there: a pid is reused (a CI machine's `pid_max` is
/// 32768, and a run starts thousands of processes), and a leftover from an earlier process of
/// the same pid made `mm-record` refuse to overwrite its output. Later calls in the same
/// process keep what the test wrote.
#[allow(dead_code)]
pub fn scratch(suite: &str, test: &str) -> PathBuf {
    static SEEN: std::sync::Mutex<std::collections::BTreeSet<PathBuf>> =
        std::sync::Mutex::new(std::collections::BTreeSet::new());
    let dir = std::env::temp_dir().join(format!("mm-{suite}-{}-{test}", std::process::id()));
    if SEEN.lock().unwrap().insert(dir.clone()) {
        let _ = std::fs::remove_dir_all(&dir);
    }
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// [`scratch`], emptied first, for tests that list or count what they wrote there.
#[allow(dead_code)]
pub fn fresh_scratch(suite: &str, test: &str) -> PathBuf {
    let dir = scratch(suite, test);
    std::fs::remove_dir_all(&dir).unwrap();
    scratch(suite, test)
}

/// `tools/viewer-check`'s TypeScript runner (the viewers' own npm libraries: @mcap/core,
/// protobufjs, @foxglove/ws-protocol), or None (skipped) when its packages are not installed,
/// which `MM_REQUIRE_NODE=1` (set by `tools/test`, which installs them) turns into a failure.
#[allow(dead_code)]
pub fn viewer_tsx() -> Option<PathBuf> {
    let tsx =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/viewer-check/node_modules/.bin/tsx");
    if tsx.exists() {
        return Some(tsx);
    }
    assert!(
        std::env::var("MM_REQUIRE_NODE").as_deref() != Ok("1"),
        "MM_REQUIRE_NODE=1 but tools/viewer-check has no node_modules: run `npm ci` there (tools/test does)"
    );
    eprintln!("skipped: tools/viewer-check/node_modules missing (tools/test installs it)");
    None
}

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

/// A recording rewritten message by message, with the original's metadata, schemas and
/// channels, after `edit` has changed, dropped or moved messages; written with `options`.
#[allow(dead_code)]
pub fn rewrite_messages(
    bytes: &[u8],
    options: mcap::WriteOptions,
    edit: &mut dyn FnMut(&mut Vec<mcap::Message<'_>>),
) -> Vec<u8> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let mut w = options.create(std::io::Cursor::new(Vec::new())).unwrap();
    for index in &summary.metadata_indexes {
        w.write_metadata(&mcap::read::metadata(bytes, index).unwrap())
            .unwrap();
    }
    let mut messages: Vec<mcap::Message<'_>> = mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    edit(&mut messages);
    let mut ids = std::collections::BTreeMap::new();
    for m in messages {
        let id = *ids.entry(m.channel.id).or_insert_with(|| {
            let s = m.channel.schema.as_ref().unwrap();
            let schema = w.add_schema(&s.name, &s.encoding, &s.data).unwrap();
            w.add_channel(
                schema,
                &m.channel.topic,
                &m.channel.message_encoding,
                &m.channel.metadata,
            )
            .unwrap()
        });
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            &m.data,
        )
        .unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}
