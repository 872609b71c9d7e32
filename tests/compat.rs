//! Files of an earlier format version still replay and analyse: `fixtures/compat/` keeps a
//! version-2 recording (metadata after a first chunk of schemas, 20 steps per message) of
//! `fixtures/scenarios/chapter-kinematic.toml`, made by the program before format 3.

use std::path::{Path, PathBuf};
use std::process::Command;

use mm::analysis;
use mm::replay::{verify_file, ReplayOptions};
use mm::scenario::LoadedScenario;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The file's metadata record `name`.
fn metadata(bytes: &[u8], name: &str) -> std::collections::BTreeMap<String, String> {
    mcap::read::LinearReader::new(bytes)
        .unwrap()
        .find_map(|r| match r.unwrap() {
            mcap::records::Record::Metadata(m) if m.name == name => Some(m.metadata),
            _ => None,
        })
        .unwrap()
}

fn v2() -> PathBuf {
    root().join("fixtures/compat/format-2-chapter-kinematic.mcap")
}

#[test]
fn a_format_2_file_replays_bit_for_bit_and_analyses_as_today_s_recording_of_it() {
    let bytes = std::fs::read(v2()).unwrap();
    assert_eq!(metadata(&bytes, "mm.build")["format_version"], "2");

    let report = verify_file(&v2(), &ReplayOptions::default()).unwrap();
    assert!(!report.diverged(), "{report}");
    assert!(report.truncated.is_none());
    // Kinematic coordination: the network and the platform controller run, 50 Hz for 1 s.
    assert!(
        report.verified_steps.values().all(|&n| n >= 50),
        "{:?}",
        report.verified_steps
    );
    assert!(!report.verified_steps.is_empty());
    let out = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(v2())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // Today's recording of the same scenario: other bytes (format 3, one message per step),
    // the same run, so the same metrics to the last bit.
    let scenario = root().join("fixtures/scenarios/chapter-kinematic.toml");
    let loaded = LoadedScenario::load(&scenario, &Default::default()).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    let today = out.into_inner();
    assert_ne!(today, bytes);
    let path = Path::new("x.mcap");
    let mut old = analysis::stream::metrics_of_bytes(&bytes, path).unwrap();
    let new = analysis::stream::metrics_of_bytes(&today, path).unwrap();
    old.file = new.file.clone();
    assert_eq!(old, new);
    // Kinematic coordination has no joint controllers; the tool's tracking is there.
    assert!(old.ee_error_rms_m.is_some() && old.platform_path_length_m.is_some());
}

/// A version-4 recording (`fixtures/compat/format-4-chapter-short.mcap`, the chapter-short
/// golden file from before issue 28) has no `network.form`: it is read as the chapter's
/// multiplicative form, as it was recorded, and so replays bit for bit; re-simulated in
/// today's default (invariant) form it is another run.
#[test]
fn a_format_4_file_is_read_in_the_chapters_network_form_and_replays_bit_for_bit() {
    let v4 = root().join("fixtures/compat/format-4-chapter-short.mcap");
    let bytes = std::fs::read(&v4).unwrap();
    let loaded = mm::read::load_embedded(std::io::Cursor::new(&bytes), &v4).unwrap();
    assert_eq!(metadata(&bytes, "mm.build")["format_version"], "4");
    let scenario_text = &metadata(&bytes, "mm.scenario")["toml"];
    let table: toml::Table = scenario_text.parse().unwrap();
    assert!(table["network"].get("form").is_none(), "recorded before the key");
    assert_eq!(loaded.scenario.network.form, mm::control::NetworkForm::Chapter);
    let report = verify_file(&v4, &ReplayOptions::default()).unwrap();
    assert!(!report.diverged(), "{report}");
    assert!(report.truncated.is_none());
    assert!(
        report.verified_steps.values().all(|&n| n >= 60),
        "{:?}",
        report.verified_steps
    );

    let mut invariant = loaded.clone();
    invariant.scenario.network.form = mm::control::NetworkForm::Invariant;
    let chapter = mm::sim::run(&loaded, &mut mm::sim::NoObserver);
    let today = mm::sim::run(&invariant, &mut mm::sim::NoObserver);
    assert_ne!(chapter.network_iterations, 0);
    assert_ne!(
        (chapter.whole_run.max_m, chapter.control_effort_nm2s),
        (today.whole_run.max_m, today.control_effort_nm2s),
        "the two forms are different runs, so reading the right one is what replay checks"
    );
}
