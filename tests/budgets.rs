//! Instruction-count budgets: each workload of `src/bin/mm-budget-workload.rs` runs under
//! valgrind's callgrind, and the instructions it executes must stay within 5 % of the count
//! checked in at `benches/budgets.toml`. Unlike wall-clock time on a shared 2-core machine
//! (±25 %), an instruction count repeats to a few parts per million, so a 5 % regression is a
//! real one.
//!
//! The test and its binary need the `budgets` feature (`tools/test` turns it on). After an
//! intended change, `MM_BLESS_BUDGETS=1 cargo test --release --features budgets --test
//! budgets` rewrites the file with the new counts (review the diff). The budgets hold for release
//! builds; a debug build skips them. Without valgrind they are skipped, unless
//! `MM_REQUIRE_VALGRIND` is set (as `tools/test` does), when that is a failure.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

const TOLERANCE: f64 = 0.05;
const BUDGETS: &str = "benches/budgets.toml";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn valgrind_available() -> bool {
    Command::new("valgrind")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Instructions callgrind collects inside the workload (and the writer thread, for recording).
fn instructions(workload: &str) -> u64 {
    let out_file = std::env::temp_dir().join(format!("mm-budget-{workload}-{}.out", std::process::id()));
    let mut valgrind = Command::new("valgrind");
    valgrind
        .arg("--tool=callgrind")
        .arg(format!("--callgrind-out-file={}", out_file.display()))
        .arg("--toggle-collect=*budget_workload::measured*");
    // Recording's other half runs on the writer thread. Only there: the other workloads
    // record their input outside `measured`, and its writer must not count.
    if workload.starts_with("record") {
        valgrind.arg("--toggle-collect=*record*writer*write_batches*");
    }
    let output = valgrind
        .arg(env!("CARGO_BIN_EXE_mm-budget-workload"))
        .arg(workload)
        .output()
        .expect("valgrind runs");
    let _ = std::fs::remove_file(&out_file);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "{workload} failed under callgrind:\n{stderr}"
    );
    stderr
        .lines()
        .find_map(|l| l.split("Collected :").nth(1))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no `Collected` line from callgrind:\n{stderr}"))
}

fn read_budgets() -> BTreeMap<String, u64> {
    let text = std::fs::read_to_string(root().join(BUDGETS)).expect("benches/budgets.toml");
    let table: toml::Table = text.parse().expect("budgets.toml parses");
    table
        .iter()
        .map(|(k, v)| {
            let n = v
                .get("instructions")
                .and_then(|n| n.as_integer())
                .expect("instructions = N");
            (k.clone(), n as u64)
        })
        .collect()
}

/// Rewrites one workload's budget, keeping the others (tests run in parallel, so under a lock).
fn bless(workload: &str, measured: u64) {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap();
    let mut budgets = read_budgets();
    budgets.insert(workload.to_string(), measured);
    let mut text = String::from(
        "# Instruction counts of src/bin/mm-budget-workload.rs under callgrind (tests/budgets.rs),\n\
         # each held to ±5 %. Rewritten by MM_BLESS_BUDGETS=1 cargo test --release --features budgets --test budgets.\n",
    );
    for (k, n) in budgets {
        text.push_str(&format!("\n[{k}]\ninstructions = {n}\n"));
    }
    std::fs::write(root().join(BUDGETS), text).expect("writes budgets.toml");
}

fn check(workload: &str) {
    if cfg!(debug_assertions) {
        eprintln!("budgets hold for release builds; skipped in a debug build");
        return;
    }
    if !valgrind_available() {
        assert!(
            std::env::var_os("MM_REQUIRE_VALGRIND").is_none(),
            "valgrind is required (MM_REQUIRE_VALGRIND) but not installed"
        );
        eprintln!("valgrind is not installed: instruction budgets skipped");
        return;
    }
    let measured = instructions(workload);
    assert!(
        measured > 1000,
        "{workload}: callgrind collected only {measured} instructions"
    );
    if std::env::var_os("MM_BLESS_BUDGETS").is_some() {
        bless(workload, measured);
        return;
    }
    let budget = *read_budgets()
        .get(workload)
        .unwrap_or_else(|| panic!("{BUDGETS} has no [{workload}]"));
    let ratio = measured as f64 / budget as f64;
    eprintln!(
        "{workload}: {measured} instructions, budget {budget} ({:+.2} %)",
        (ratio - 1.0) * 100.0
    );
    assert!(
        ratio <= 1.0 + TOLERANCE,
        "{workload}: {measured} instructions, {:.1} % over its budget of {budget}",
        (ratio - 1.0) * 100.0
    );
    // Much faster is good news, but the budget should then be tightened to hold the gain.
    assert!(
        ratio >= 1.0 - TOLERANCE,
        "{workload}: {measured} instructions, {:.1} % under its budget of {budget}: bless the new count",
        (1.0 - ratio) * 100.0
    );
}

#[test]
fn fuzzy_7x7_eval() {
    check("fuzzy_7x7_eval");
}

#[test]
fn control_step() {
    check("control_step");
}

#[test]
fn run_20s() {
    check("run_20s");
}

#[test]
fn metrics_20s() {
    check("metrics_20s");
}

/// Issue 22: a run's metrics without its recording cost at most 1.15× the bare run, in
/// instructions counted in this process (exact, so the ratio holds on any machine).
#[test]
fn metrics_without_recording_cost_at_most_the_run_and_15_percent() {
    if cfg!(debug_assertions) || !valgrind_available() {
        assert!(std::env::var_os("MM_REQUIRE_VALGRIND").is_none() || cfg!(debug_assertions));
        return;
    }
    let (bare, metrics) = (instructions("run_20s"), instructions("metrics_20s"));
    let ratio = metrics as f64 / bare as f64;
    eprintln!("metrics_20s / run_20s = {metrics} / {bare} = {ratio:.3}");
    assert!(
        ratio <= 1.15,
        "metrics without recording cost {ratio:.3}× the bare run"
    );
}

#[test]
fn record_20s() {
    check("record_20s");
}

#[test]
fn verify_20s() {
    check("verify_20s");
}
