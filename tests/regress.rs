//! mm-regress: the shipped suite against its golden files, what a regression report says when
//! a rule-base consequent changes, blessing, missing golden files, and sharding + merging.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mm::regress::{self, Outcome, RunOptions, Shard, Suite};

fn fixtures() -> PathBuf {
    common::fixtures()
}

fn regress_bin(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mm-regress"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// A copy of the suite with its rule bases and golden files, to break on purpose.
fn copy_suite(test: &str) -> PathBuf {
    let root = std::env::temp_dir().join(format!("mm-regress-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    for dir in ["scenarios", "rulebases", "golden", "paths"] {
        std::fs::create_dir_all(root.join(dir)).unwrap();
        for entry in std::fs::read_dir(fixtures().join(dir)).unwrap() {
            let path = entry.unwrap().path();
            std::fs::copy(&path, root.join(dir).join(path.file_name().unwrap())).unwrap();
        }
    }
    root
}

#[test]
fn the_shipped_suite_matches_its_golden_files() {
    let suite = Suite::discover(&fixtures().join("scenarios"), None).unwrap();
    let report = regress::run(&suite, &RunOptions::default());
    assert_eq!(report.cases.len(), 13);
    for c in &report.cases {
        assert_eq!(c.outcome, Outcome::Pass, "{}", report);
    }
    // The suite covers what it must.
    let names: Vec<&str> = report.suite.iter().map(String::as_str).collect();
    for needed in [
        "chapter-short",
        "precompensator-evolved",
        "platform-evolved",
        "steepest-descent",
        "platform-only",
        "arm-only-step",
        "circle",
        "square",
        "figure-eight",
        "spiral",
    ] {
        assert!(names.contains(&needed), "{needed} missing from {names:?}");
    }
    let total: u64 = std::fs::read_dir(fixtures().join("golden"))
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    // One message per controller step (format 3) made them 6.5 MB, from 4.7 MB; the four
    // trajectory kinds (issue 20) 12.9 MB.
    assert!(total < 14_000_000, "golden files take {total} bytes");
}

#[test]
fn a_changed_consequent_is_a_regression_named_down_to_the_field() {
    let root = copy_suite("consequent");
    let fcl = root.join("rulebases/precompensator-evolved.fcl");
    let text = std::fs::read_to_string(&fcl).unwrap();
    let rule = "RULE 25 : IF e IS ZE AND de IS ZE THEN m IS ZE;";
    assert!(text.contains(rule), "the evolved table's centre rule is ZE");
    std::fs::write(
        &fcl,
        text.replace(rule, "RULE 25 : IF e IS ZE AND de IS ZE THEN m IS PS;"),
    )
    .unwrap();

    let out = regress_bin(&["scenarios"], &root);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("REGRESSION precompensator-evolved"), "{stdout}");
    assert_eq!(
        stdout.matches("REGRESSION").count(),
        1,
        "only the scenario using it: {stdout}"
    );
    // The first message to differ is step 0's correction itself: the changed centre rule
    // fires at the start, where e = Δe = 0 (one message per step, so step 0's output comes
    // before step 1's input).
    assert!(
        stdout.contains("/arm/precompensator/output message 0"),
        "{stdout}"
    );
    assert!(stdout.contains("step 0, joint 0"), "{stdout}");
    assert!(
        stdout.contains("field correction_rad[0]: golden 0.0, fresh "),
        "{stdout}"
    );
    assert!(
        stdout.contains("mm-replay") && stdout.contains("golden/precompensator-evolved.mcap"),
        "{stdout}"
    );

    // The JSON report says the same with stable keys.
    let out = regress_bin(&["scenarios", "--json"], &root);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let case = json["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["scenario"] == "precompensator-evolved")
        .unwrap();
    assert_eq!(case["status"], "regression");
    assert_eq!(case["difference"]["channel"], "/arm/precompensator/output");
    assert_eq!(case["difference"]["step"], 0);
    assert_eq!(case["difference"]["field"], "correction_rad[0]");

    // Blessing shows the change, rewrites the golden file, and then the suite passes.
    let out = regress_bin(&["scenarios", "--bless"], &root);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("blessed    precompensator-evolved (updated"),
        "{stdout}"
    );
    assert!(
        stdout.contains("correction_rad[0]"),
        "bless shows what changes: {stdout}"
    );
    assert_eq!(
        stdout.matches("blessed").count(),
        2,
        "one scenario and the summary: {stdout}"
    );
    let out = regress_bin(&["scenarios"], &root);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
}

#[test]
fn a_missing_golden_file_is_an_error_naming_it() {
    let root = copy_suite("missing");
    std::fs::remove_file(root.join("golden/steepest-descent.mcap")).unwrap();
    let out = regress_bin(&["scenarios"], &root);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(2), "{stdout}");
    assert!(
        stdout.contains("ERROR      steepest-descent: golden/steepest-descent.mcap: golden: missing"),
        "{stdout}"
    );
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    // The others still ran.
    assert_eq!(stdout.matches("ok ").count(), 12, "{stdout}");
}

#[test]
fn shards_partition_the_suite_and_merge_back_into_the_whole() {
    let suite = Suite::discover(&fixtures().join("scenarios"), None).unwrap();
    let whole = regress::run(&suite, &RunOptions::default());
    let n = 3;
    let mut reports = Vec::new();
    let mut seen = Vec::new();
    for i in 0..n {
        let shard = Shard::parse(&format!("{i}/{n}")).unwrap();
        let r = regress::run(
            &suite,
            &RunOptions {
                shard: Some(shard),
                bless: false,
            },
        );
        seen.extend(r.cases.iter().map(|c| c.scenario.clone()));
        reports.push((PathBuf::from(format!("shard-{i}.json")), r));
    }
    seen.sort();
    assert_eq!(seen, whole.suite, "every scenario in exactly one shard");
    let merged = regress::merge(&reports).unwrap();
    assert_eq!(merged.cases, whole.cases);
    assert_eq!(merged.exit_code(), 0);
    // A missing shard or one given twice is refused.
    let err = regress::merge(&reports[..2]).unwrap_err().to_string();
    assert!(
        err.contains("the reports hold")
            && err.contains("of 13 scenarios: scenario")
            && err.contains("; of 3 shards, shard 2 is missing"),
        "{err}"
    );
    let twice = [
        reports[0].clone(),
        reports[0].clone(),
        reports[1].clone(),
        reports[2].clone(),
    ];
    assert!(regress::merge(&twice)
        .unwrap_err()
        .to_string()
        .contains("two reports"));
    for bad in ["3/3", "1", "a/2", "0/0"] {
        assert!(Shard::parse(bad).is_err(), "{bad}");
    }
}

#[test]
fn shard_reports_written_by_the_command_merge_with_its_exit_status() {
    let root = copy_suite("merge");
    let fcl = root.join("rulebases/platform-evolved.fcl");
    let text = std::fs::read_to_string(&fcl).unwrap();
    // Rule 13 (ρ VS, θ PZ) steers on the P1 → P2 line: move its consequent by 1°.
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("TERM R13 := "))
        .unwrap();
    let value: f64 = line
        .trim()
        .trim_start_matches("TERM R13 := ")
        .trim_end_matches(';')
        .parse()
        .unwrap();
    std::fs::write(
        &fcl,
        text.replace(line, &format!("    TERM R13 := {:?};", value + 1.0)),
    )
    .unwrap();
    let mut reports = Vec::new();
    for i in 0..2 {
        let report = format!("shard-{i}.json");
        let out = regress_bin(
            &["scenarios", "--shard", &format!("{i}/2"), "--report", &report],
            &root,
        );
        assert!(out.status.code().is_some());
        reports.push(report);
    }
    let out = regress_bin(&["merge", &reports[0], &reports[1]], &root);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("REGRESSION platform-evolved"), "{stdout}");
    assert!(
        stdout.contains("first difference: /platform/flc/output"),
        "{stdout}"
    );
    assert!(stdout.contains("(shards 0/2, 1/2 of a suite of 13)"), "{stdout}");
    let out = regress_bin(&["merge", &reports[0]], &root);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("shard-0.json")
            && err.contains("of 13 scenarios: scenarios ")
            && err.contains("of 2 shards, shard 1 is missing"),
        "{err}"
    );
    // Each report carries the SHA-256 of every golden file of the suite: a golden file
    // changed between the shards' runs makes reports that merge refuses, naming it.
    let golden = root.join("golden/chapter-short.mcap");
    let before = mm::shard::sha256_hex(&std::fs::read(&golden).unwrap());
    let mut bytes = std::fs::read(&golden).unwrap();
    bytes.push(0);
    std::fs::write(&golden, &bytes).unwrap();
    let out = regress_bin(
        &["scenarios", "--shard", "1/2", "--report", "shard-1b.json"],
        &root,
    );
    assert!(out.status.code().is_some());
    let out = regress_bin(&["merge", &reports[0], "shard-1b.json"], &root);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("shard-1b.json")
            && err.contains("provenance.inputs[golden golden/chapter-short.mcap]")
            && err.contains(&before)
            && err.contains(&mm::shard::sha256_hex(&bytes)),
        "{err}"
    );
}

mod common;
