//! A fresh recording read by an independent reader: the official Python `mcap` package with
//! `mcap-protobuf-support`, decoding every message from the schemas embedded in the file.
//! `tools/test` provides the environment (see tests/fuzzylite.rs for the MM_PYTHON contract).

mod common;

use std::path::Path;
use std::process::Command;

#[test]
fn python_mcap_decodes_every_message_and_agrees_with_the_statistics() {
    let Some(python) = common::python("Python reader check") else {
        return;
    };
    let dir = common::scratch("python", "reader");
    let file = dir.join("chapter.mcap");
    let status = Command::new(env!("CARGO_BIN_EXE_mm-record"))
        .arg("--out")
        .arg(&file)
        .arg("--force")
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/read_mcap.py");
    let out = Command::new(&python).arg(&script).arg(&file).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "reader failed: {}\n{text}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The Rust side's view of the same file.
    let bytes = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.unwrap();
    let value = |key: &str| -> String {
        text.lines()
            .find_map(|l| l.strip_prefix(key).map(|v| v.trim().to_string()))
            .unwrap_or_else(|| panic!("no `{key}` in:\n{text}"))
    };
    assert_eq!(value("total ").parse::<u64>().unwrap(), stats.message_count);
    for (id, count) in &stats.channel_message_counts {
        let ch = &summary.channels[id];
        let line = format!("{} {} {}", ch.topic, ch.schema.as_ref().unwrap().name, count);
        assert!(text.lines().any(|l| l == line), "missing `{line}` in:\n{text}");
    }
    assert_eq!(value("plant_steps ").parse::<u64>().unwrap(), 20_001);
    assert_eq!(value("arm_steps ").parse::<u64>().unwrap(), 20_000);
    // Python's repr of the last tool position equals Rust's f64 bits.
    let tool: Vec<f64> = value("last_tool ")
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    let loaded = mm::scenario::LoadedScenario::default_scenario().unwrap();
    let summary = mm::sim::run(&loaded, &mut mm::sim::NoObserver);
    for (python, rust) in tool.iter().zip(summary.final_tool_world_m) {
        assert_eq!(python.to_bits(), rust.to_bits());
    }
    assert!(text.lines().count() >= 19, "every channel listed:\n{text}");
}

#[test]
fn python_mcap_decodes_an_evolution_recording() {
    let Some(python) = common::python("Python reader check (evolution)") else {
        return;
    };
    let dir = common::scratch("python", "evolve");
    let file = common::record_small_ga(env!("CARGO_BIN_EXE_mm-evolve"), &dir);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/read_mcap.py");
    let out = Command::new(&python).arg(&script).arg(&file).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{}\n{text}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.lines()
            .any(|l| l == "/evolution/generation mm.v1.EvolutionGeneration 4"),
        "{text}"
    );
    let best: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("last_best "))
        .unwrap()
        .parse()
        .unwrap();
    // The same number the FCL header states and Rust decodes.
    let bytes = std::fs::read(&file).unwrap();
    let last = mcap::MessageStream::new(&bytes).unwrap().last().unwrap().unwrap();
    let rust = <mm::wire::EvolutionGeneration as prost::Message>::decode(&last.data[..]).unwrap();
    assert_eq!(best.to_bits(), rust.best_fitness.to_bits());
}
