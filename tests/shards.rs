//! Work past one machine (issue 22): the shard a scheduler's variables name, the provenance a
//! shard's report carries and `merge` holds it to, and `mm-sweep --resume`. The Slurm cluster
//! test is `tests/slurm.rs`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mm::shard::Shard;

fn scratch(test: &str) -> PathBuf {
    common::fresh_scratch("shards", test)
}

/// Two headings × two payloads × two frictions: 8 runs of 1.5 s.
fn small_sweep(dir: &Path) -> PathBuf {
    let path = dir.join("small.toml");
    std::fs::write(
        &path,
        "[set]\n\"timing.duration_s\" = 1.5\n\"metrics.settle_s\" = 0.5\n\
         [axes]\n\"initial.heading_rad\" = [0.0, 2.0]\n\"arm.payload_kg\" = [0.0, 1.0]\n\
         \"arm.plant_viscous_friction_factor\" = [1.0, 3.0]\n",
    )
    .unwrap();
    path
}

/// mm-sweep with `args`, in `dir`, with only the scheduler variables in `env` set.
fn sweep(dir: &Path, args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_mm-sweep"));
    command.args(args).current_dir(dir);
    for name in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_STEP",
        "JOB_COMPLETION_INDEX",
        "MM_SHARD_COUNT",
    ] {
        command.env_remove(name);
    }
    command.envs(env.iter().copied()).output().unwrap()
}

use common::refused;

fn resolve(flag: Option<&str>, shards: Option<usize>, env: &[(&str, &str)]) -> Result<Option<Shard>, String> {
    let env: BTreeMap<String, String> = env.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let flag = flag.map(|f| Shard::parse(f).unwrap());
    Shard::resolve(flag, shards, &|name| env.get(name).cloned()).map_err(|e| e.to_string())
}

fn shard(index: usize, count: usize) -> Option<Shard> {
    Some(Shard { index, count })
}

/// Slurm's array variables and Kubernetes' completion index name the shard; arrays that do not
/// start at 0 or step by more than 1 map onto 0 … N−1; the flag wins only when it agrees.
#[test]
fn the_scheduler_names_the_shard_and_bad_variables_are_refused() {
    let slurm = |id: &'static str, count: &'static str| {
        vec![("SLURM_ARRAY_TASK_ID", id), ("SLURM_ARRAY_TASK_COUNT", count)]
    };
    assert_eq!(resolve(None, None, &[]), Ok(None));
    assert_eq!(resolve(None, None, &slurm("2", "4")), Ok(shard(2, 4)));
    // --array=1-4 and --array=0-6:2 (4 tasks each).
    let mut from_one = slurm("3", "4");
    from_one.push(("SLURM_ARRAY_TASK_MIN", "1"));
    assert_eq!(resolve(None, None, &from_one), Ok(shard(2, 4)));
    let mut stepped = slurm("6", "4");
    stepped.extend([("SLURM_ARRAY_TASK_MIN", "0"), ("SLURM_ARRAY_TASK_STEP", "2")]);
    assert_eq!(resolve(None, None, &stepped), Ok(shard(3, 4)));
    // Index 2 resubmitted alone (`--array=2`, its own array of one) with the count given.
    let alone = [
        ("SLURM_ARRAY_TASK_ID", "2"),
        ("SLURM_ARRAY_TASK_COUNT", "1"),
        ("SLURM_ARRAY_TASK_MIN", "2"),
    ];
    assert_eq!(resolve(None, Some(4), &alone), Ok(shard(2, 4)));
    let mut alone_env = alone.to_vec();
    alone_env.push(("MM_SHARD_COUNT", "4"));
    assert_eq!(resolve(None, None, &alone_env), Ok(shard(2, 4)));
    // Without the count it is an array of one task, the whole work: the count is what says
    // it is one index of four (`tools/slurm/sweep.sbatch` always passes it).
    assert_eq!(resolve(None, None, &alone), Ok(shard(0, 1)));
    let k8s = [("JOB_COMPLETION_INDEX", "3")];
    assert_eq!(resolve(None, Some(5), &k8s), Ok(shard(3, 5)));
    assert_eq!(
        resolve(
            None,
            None,
            &[("JOB_COMPLETION_INDEX", "3"), ("MM_SHARD_COUNT", "4")]
        ),
        Ok(shard(3, 4))
    );
    assert_eq!(resolve(Some("2/4"), None, &slurm("2", "4")), Ok(shard(2, 4)));
    assert_eq!(resolve(Some("1/3"), None, &[]), Ok(shard(1, 3)));

    let err = |flag, shards, env: &[(&str, &str)]| resolve(flag, shards, env).unwrap_err();
    let e = err(None, None, &slurm("two", "4"));
    assert!(
        e.contains("SLURM_ARRAY_TASK_ID") && e.contains("`two` is not a number"),
        "{e}"
    );
    let e = err(None, None, &slurm("4", "4"));
    assert!(
        e.contains("SLURM_ARRAY_TASK_ID=4") && e.contains("below the count"),
        "{e}"
    );
    let e = err(None, None, &[("SLURM_ARRAY_TASK_ID", "1")]);
    assert!(e.contains("SLURM_ARRAY_TASK_COUNT"), "{e}");
    let mut off_step = slurm("3", "4");
    off_step.push(("SLURM_ARRAY_TASK_STEP", "2"));
    assert!(err(None, None, &off_step).contains("not a task of the array"));
    let e = err(None, Some(4), &[("JOB_COMPLETION_INDEX", "4")]);
    assert!(e.contains("JOB_COMPLETION_INDEX=4 of 4"), "{e}");
    let e = err(None, None, &[("JOB_COMPLETION_INDEX", "1")]);
    assert!(e.contains("--shards N") && e.contains("MM_SHARD_COUNT"), "{e}");
    let e = err(
        None,
        None,
        &[("JOB_COMPLETION_INDEX", "1"), ("MM_SHARD_COUNT", "x")],
    );
    assert!(e.contains("MM_SHARD_COUNT") && e.contains("`x`"), "{e}");
    let e = err(Some("1/4"), None, &slurm("2", "4"));
    assert!(
        e.contains("--shard") && e.contains("1/4 disagrees") && e.contains("2/4"),
        "{e}"
    );
    assert!(err(None, Some(4), &[]).contains("--shards"));
}

/// The binaries read the same variables: a Slurm array task runs its slice and its report
/// says which; bad variables and a disagreeing flag are one line, exit 2, before any run.
#[test]
fn mm_sweep_and_mm_regress_run_the_schedulers_slice() {
    let dir = scratch("env");
    small_sweep(&dir);
    let o = sweep(
        &dir,
        &[
            "small.toml",
            "--no-record",
            "--out",
            "s1",
            "--report",
            "s1.json",
            "--json",
        ],
        &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "3")],
    );
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("s1.json")).unwrap()).unwrap();
    assert_eq!(report["shard"], serde_json::json!({ "index": 1, "count": 3 }));
    let indices: Vec<u64> = report["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, [1, 4, 7]);
    let o = sweep(
        &dir,
        &["small.toml", "--no-record", "--out", "k", "--shards", "4"],
        &[("JOB_COMPLETION_INDEX", "3")],
    );
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("k/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["shard"], serde_json::json!({ "index": 3, "count": 4 }));

    let e = refused(&sweep(
        &dir,
        &["small.toml", "--no-record", "--out", "bad"],
        &[("SLURM_ARRAY_TASK_ID", "x1"), ("SLURM_ARRAY_TASK_COUNT", "3")],
    ));
    assert!(e.contains("SLURM_ARRAY_TASK_ID") && e.contains("x1"), "{e}");
    let e = refused(&sweep(
        &dir,
        &["small.toml", "--no-record", "--out", "bad"],
        &[("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_COUNT", "3")],
    ));
    assert!(e.contains("below the count"), "{e}");
    let e = refused(&sweep(
        &dir,
        &["small.toml", "--no-record", "--out", "bad", "--shard", "0/3"],
        &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "3")],
    ));
    assert!(e.contains("disagrees"), "{e}");
    assert!(!dir.join("bad").exists(), "nothing was run or written");

    let regress = Command::new(env!("CARGO_BIN_EXE_mm-regress"))
        .arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenarios"))
        .env("JOB_COMPLETION_INDEX", "0")
        .env_remove("MM_SHARD_COUNT")
        .env_remove("SLURM_ARRAY_TASK_ID")
        .output()
        .unwrap();
    let e = refused(&regress);
    assert!(
        e.contains("JOB_COMPLETION_INDEX") && e.contains("--shards N"),
        "{e}"
    );
}

/// Every shard report carries the build and the SHA-256 of each input; reports that differ in
/// any of them are refused by `merge`, naming the field and both values; a missing shard is
/// named by its index.
#[test]
fn merge_refuses_reports_of_other_inputs_or_builds_and_names_missing_shards() {
    let dir = scratch("provenance");
    let file = small_sweep(&dir);
    let shard = |k: usize, report: &str| {
        let o = sweep(
            &dir,
            &[
                "small.toml",
                "--no-record",
                "--out",
                &format!("out{k}"),
                "--shard",
                &format!("{k}/3"),
                "--report",
                report,
            ],
            &[],
        );
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    };
    for k in 0..3 {
        shard(k, &format!("r{k}.json"));
    }
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("r0.json")).unwrap()).unwrap();
    let provenance = &report["provenance"];
    assert_eq!(provenance["program"], format!("mm {}", env!("CARGO_PKG_VERSION")));
    assert_eq!(provenance["format_version"], mm::format::FORMAT_VERSION);
    let inputs = provenance["inputs"].as_object().unwrap();
    // The sweep file's digest is the SHA-256 of its bytes (checked against a known vector
    // of the implementation below), and both built-in rule bases are there.
    assert_eq!(
        inputs["sweep small.toml"],
        mm::shard::sha256_hex(&std::fs::read(&file).unwrap())
    );
    assert_eq!(
        mm::shard::sha256_hex(b"abc"),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    assert_eq!(
        inputs.iter().filter(|(k, _)| k.starts_with("rules ")).count(),
        2,
        "{inputs:?}"
    );

    let merge = |reports: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
            .arg("merge")
            .args(reports)
            .current_dir(&dir)
            .output()
            .unwrap()
    };
    assert_eq!(merge(&["r0.json", "r1.json", "r2.json"]).status.code(), Some(0));
    let e = refused(&merge(&["r0.json", "r2.json"]));
    assert!(
        e.contains("runs 1, 4, 7 are missing; of 3 shards, shard 1 is missing"),
        "{e}"
    );

    // The sweep file edited between shards (a comment: the same grid, other bytes).
    let old = mm::shard::sha256_hex(&std::fs::read(&file).unwrap());
    std::fs::write(&file, std::fs::read_to_string(&file).unwrap() + "# edited\n").unwrap();
    shard(1, "r1-edited.json");
    let new = mm::shard::sha256_hex(&std::fs::read(&file).unwrap());
    let e = refused(&merge(&["r0.json", "r1-edited.json", "r2.json"]));
    assert!(
        e.contains("r1-edited.json")
            && e.contains("provenance.inputs[sweep small.toml]")
            && e.contains(&old)
            && e.contains(&new),
        "{e}"
    );
    // Another build.
    let mut other: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("r2.json")).unwrap()).unwrap();
    other["provenance"]["program"] = "mm 0.0.9".into();
    std::fs::write(dir.join("r2-other.json"), serde_json::to_string(&other).unwrap()).unwrap();
    let e = refused(&merge(&["r0.json", "r1.json", "r2-other.json"]));
    assert!(e.contains("provenance.program") && e.contains("mm 0.0.9"), "{e}");
}

/// `--resume DIR` keeps the runs whose entry and recording are whole and runs the rest: a
/// deleted recording, a truncated one, a deleted entry and a garbled entry are run again, and
/// the summary and every recording come out the same bytes as the uninterrupted sweep's.
/// A directory of another sweep is refused.
#[test]
fn resume_reruns_what_is_missing_and_gives_the_same_bytes() {
    let dir = scratch("resume");
    small_sweep(&dir);
    let o = sweep(&dir, &["small.toml", "--out", "out", "--threads", "2"], &[]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.join("out");
    let read = |name: &str| std::fs::read(out.join(name)).unwrap();
    let summary = read("summary.json");
    let recordings: Vec<Vec<u8>> = (0..8).map(|k| read(&format!("run-{k:04}.mcap"))).collect();
    let untouched = std::fs::metadata(out.join("run-0000.json"))
        .unwrap()
        .modified()
        .unwrap();

    std::fs::remove_file(out.join("summary.json")).unwrap();
    std::fs::remove_file(out.join("run-0002.mcap")).unwrap();
    let cut = &recordings[3][..recordings[3].len() / 2];
    std::fs::write(out.join("run-0003.mcap"), cut).unwrap();
    std::fs::remove_file(out.join("run-0005.json")).unwrap();
    std::fs::write(out.join("run-0006.json"), "{\"format\": ").unwrap();
    let o = sweep(&dir, &["small.toml", "--resume", "out", "--threads", "2"], &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("4 of 8 runs kept, 4 run"), "{stdout}");
    assert!(read("summary.json") == summary, "the resumed summary differs");
    for (k, bytes) in recordings.iter().enumerate() {
        assert!(read(&format!("run-{k:04}.mcap")) == *bytes, "run {k} differs");
    }
    assert_eq!(
        std::fs::metadata(out.join("run-0000.json"))
            .unwrap()
            .modified()
            .unwrap(),
        untouched,
        "a whole run was not run again"
    );
    // Resumed again, everything is kept.
    let o = sweep(&dir, &["small.toml", "--resume", "out"], &[]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("8 of 8 runs kept, 0 run"));

    // Another sweep's directory.
    std::fs::write(
        dir.join("other.toml"),
        "[set]\n\"timing.duration_s\" = 1.0\n[axes]\n\"arm.payload_kg\" = [0.0, 0.5]\n",
    )
    .unwrap();
    let e = refused(&sweep(&dir, &["other.toml", "--resume", "out"], &[]));
    assert!(
        e.contains("--resume") && e.contains("another sweep") && e.contains("run-0000.json"),
        "{e}"
    );
    assert!(
        read("summary.json") == summary,
        "the refused resume left the directory alone"
    );
}

mod common;
