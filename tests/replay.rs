//! mm-replay: verification passes on a fresh recording and fails exactly where a recording
//! was tampered with; damaged files end in a message, never a panic.

mod common;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;

use mm::record::names;
use mm::replay::{verify_bytes, ReplayOptions, Verdict};
use mm::scenario::{LoadedScenario, RuleOverrides, Scenario};
use prost::Message;

fn record(s: Scenario) -> Vec<u8> {
    let loaded = LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    out.into_inner()
}

/// Two seconds in blocks of 20 steps per message: the tampering below addresses steps inside
/// blocks, which keeps block files' replay covered; the default, one message per step, is
/// verified by `a_fresh_recording_verifies_bit_for_bit`.
fn short() -> Scenario {
    let mut s = Scenario::default();
    s.timing.duration_s = 2.0;
    s.recording.arm_steps_per_message = 20;
    s
}

/// Rewrites a recording message by message with the schemas, channels and metadata of the
/// original; `edit` may change or drop (None) a message's bytes, given its topic and its
/// position on that topic.
fn rewrite(bytes: &[u8], mut edit: impl FnMut(&str, usize, &[u8]) -> Option<Vec<u8>>) -> Vec<u8> {
    let options = mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd));
    common::rewrite_messages(bytes, options, &mut |messages| {
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        messages.retain_mut(|m| {
            let k = counts.entry(m.channel.topic.clone()).or_default();
            let data = edit(&m.channel.topic, *k, &m.data);
            *k += 1;
            match data {
                Some(d) => {
                    m.data = std::borrow::Cow::Owned(d);
                    true
                }
                None => false,
            }
        });
    })
}

fn verify(bytes: &[u8]) -> mm::Result<mm::replay::ReplayReport> {
    verify_bytes(bytes, Path::new("test.mcap"), &ReplayOptions::default())
}

#[test]
fn a_fresh_recording_verifies_bit_for_bit() {
    let report = verify(&record(Scenario::default())).unwrap();
    assert!(!report.diverged(), "{}", report.text());
    let steps = |c: &str| report.verified_steps[c];
    assert_eq!((steps("precompensator"), steps("pid")), (20_000, 20_000));
    assert_eq!((steps("network"), steps("platform")), (1000, 1000));
    assert!(report.truncated.is_none());
    // A rewrite without changes is still verified: the check reads content, not bytes.
    let same = rewrite(&record(short()), |_, _, d| Some(d.to_vec()));
    assert!(!verify(&same).unwrap().diverged());
}

#[test]
fn one_changed_output_is_named_exactly() {
    let original = record(short());
    // Block 37 of the precompensator output, step 37·20 + 5, joint 2: corrected_rad one ULP up.
    let tampered = rewrite(&original, |topic, k, data| {
        if topic == names::PRECOMPENSATOR_OUTPUT && k == 37 {
            let mut m = mm::wire::PrecompensatorOutput::decode(data).unwrap();
            let n = 5 * 3 + 1;
            m.corrected_rad[n] = f64::from_bits(m.corrected_rad[n].to_bits() + 1);
            Some(m.encode_to_vec())
        } else {
            Some(data.to_vec())
        }
    });
    let report = verify(&tampered).unwrap();
    assert!(report.diverged());
    let m = report.first_mismatch.as_ref().unwrap();
    assert_eq!(m.controller, "precompensator");
    assert_eq!(m.channel, names::PRECOMPENSATOR_OUTPUT);
    assert_eq!(m.step, 37 * 20 + 5);
    assert_eq!(m.field, "corrected_rad[joint 2]");
    assert_eq!(m.ulps, 1);
    assert!((m.time_s - 0.745).abs() < 1e-12);
    assert_eq!(report.mismatch_count, 1);

    // Through the binary: exit 1 and the same words.
    let dir = std::env::temp_dir().join(format!("mm-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("tampered.mcap");
    std::fs::write(&file, &tampered).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("divergence: precompensator on /arm/precompensator/output, step 745 (t = 0.745 s), corrected_rad[joint 2]"),
        "{text}"
    );
    let json = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(&file)
        .arg("--json")
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(v["first_mismatch"]["step"], 745);
    assert_eq!(v["first_mismatch"]["ulps"], 1);
}

#[test]
fn keep_going_summarises_every_mismatch() {
    let original = record(short());
    // Every PID torque of joint 3 in blocks 10..20 shifted: 200 steps.
    let tampered = rewrite(&original, |topic, k, data| {
        if topic == names::PID_OUTPUT && (10..20).contains(&k) {
            let mut m = mm::wire::PidOutput::decode(data).unwrap();
            for s in 0..m.steps as usize {
                m.torque_nm[s * 3 + 2] += 1e-9;
            }
            Some(m.encode_to_vec())
        } else {
            Some(data.to_vec())
        }
    });
    let report = verify_bytes(
        &tampered,
        Path::new("t.mcap"),
        &ReplayOptions {
            keep_going: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(report.mismatch_count, 200);
    let f = &report.mismatches_by_field["/arm/pid/output torque_nm"];
    assert_eq!((f.count, f.first_step, f.last_step), (200, 200, 399));
    assert!((f.max_abs_difference - 1e-9).abs() < 1e-12);
    assert_eq!(report.verified_steps["pid"], 2000, "keeps verifying to the end");
}

#[test]
fn missing_channels_and_newer_schemas_are_errors() {
    let original = record(short());
    let without_pid = rewrite(&original, |topic, _, data| {
        (topic != names::PID_INPUT).then(|| data.to_vec())
    });
    let e = verify(&without_pid).unwrap_err().to_string();
    assert_eq!(e, "test.mcap: /arm/pid/input: required channel is missing");

    let newer = rewrite(&original, |topic, _, data| {
        if topic == names::RUN {
            let mut h = mm::wire::RunHeader::decode(data).unwrap();
            h.format_version = 99;
            Some(h.encode_to_vec())
        } else {
            Some(data.to_vec())
        }
    });
    let e = verify(&newer).unwrap_err().to_string();
    let expected = format!(
        "schema version 99 is newer than this program's {}",
        mm::record::FORMAT_VERSION
    );
    assert!(e.contains(&expected), "{e}");
    assert!(verify(b"definitely not mcap")
        .unwrap_err()
        .to_string()
        .contains("not an MCAP file"));
}

#[test]
fn cut_and_corrupted_files_never_panic() {
    let bytes = record(short());
    let mut outcomes = BTreeMap::new();
    for k in 1..60 {
        let cut = bytes.len() * k / 60;
        let outcome = match verify(&bytes[..cut]) {
            Ok(r) if r.diverged() => "diverged",
            Ok(r) => {
                assert!(
                    r.truncated.is_some() || cut == bytes.len(),
                    "cut at {cut} not reported"
                );
                "verified"
            }
            Err(_) => "error",
        };
        *outcomes.entry(outcome).or_insert(0) += 1;
    }
    assert!(
        outcomes.get("verified").copied().unwrap_or(0) > 30,
        "{outcomes:?}"
    );
    // Byte flips: any outcome but a panic (the test would fail on one).
    let mut state = 0x9e3779b97f4a7c15u64;
    for _ in 0..400 {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
        let at = (state >> 20) as usize % bytes.len();
        let mut damaged = bytes.clone();
        damaged[at] ^= 1 << ((state >> 8) % 8);
        let _ = verify(&damaged);
    }
}

#[test]
fn the_binary_answers_damaged_files_with_one_line_and_exit_2() {
    let dir = std::env::temp_dir().join(format!("mm-replay-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases: Vec<(PathBuf, Vec<u8>)> = vec![
        (dir.join("empty.mcap"), Vec::new()),
        (dir.join("text.mcap"), b"hello".to_vec()),
        (dir.join("header-only.mcap"), record(short())[..200].to_vec()),
    ];
    for (path, data) in cases {
        std::fs::write(&path, data).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
            .arg(&path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {err}", path.display());
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.starts_with(&format!("mm-replay: {}", path.display())),
            "{err}"
        );
    }
    let out = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
        .arg(dir.join("absent.mcap"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn replay_from_a_snapshot_gives_the_outputs_of_a_replay_from_the_start() {
    let mut s = short();
    s.timing.duration_s = 3.0;
    let original = record(s);
    let from = |bytes: &[u8], step: u64| {
        verify_bytes(
            bytes,
            Path::new("t.mcap"),
            &ReplayOptions {
                from_step: step,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let whole = from(&original, 0);
    let later = from(&original, 1500);
    assert_eq!(later.started_at_step, 1000, "the snapshot at or before step 1500");
    assert!(!later.diverged());
    assert_eq!(whole.verdict, Verdict::Verified);
    assert_eq!(
        later.verdict,
        Verdict::WindowVerified,
        "a window, never the whole file"
    );
    assert_eq!(later.verified_to_step, 3000);
    assert_eq!(whole.verified_steps["precompensator"], 3000);
    assert_eq!(later.verified_steps["precompensator"], 2000);
    assert_eq!(later.verified_steps["network"], 100);
    // A tampered output after the snapshot is found identically by both; one before it is
    // outside the seeked replay.
    let tamper = |block: usize| {
        rewrite(&original, |topic, k, data| {
            if topic == names::PID_OUTPUT && k == block {
                let mut m = mm::wire::PidOutput::decode(data).unwrap();
                m.torque_nm[4] += 1e-6;
                Some(m.encode_to_vec())
            } else {
                Some(data.to_vec())
            }
        })
    };
    let late = tamper(120);
    let (a, b) = (from(&late, 0), from(&late, 1500));
    assert_eq!(a.first_mismatch, b.first_mismatch);
    assert_eq!(a.first_mismatch.unwrap().step, 120 * 20 + 1);
    let early = tamper(20);
    assert!(from(&early, 0).diverged());
    assert!(!from(&early, 1500).diverged());
}

#[test]
fn a_window_is_read_through_the_chunk_index_so_damage_before_it_is_never_read() {
    let mut s = Scenario::default();
    s.timing.duration_s = 4.0;
    let mut bytes = record(s);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary.chunk_indexes.len() >= 4, "one chunk per simulated second");
    // A flipped byte inside the second chunk's compressed data.
    let chunk = &summary.chunk_indexes[1];
    bytes[(chunk.chunk_start_offset + chunk.chunk_length / 2) as usize] ^= 0x10;
    let options = |from_step| ReplayOptions {
        from_step,
        ..Default::default()
    };
    let whole = verify_bytes(&bytes, Path::new("t.mcap"), &options(0)).unwrap();
    assert_eq!(whole.verdict, Verdict::Damaged, "{}", whole.text());
    let window = verify_bytes(&bytes, Path::new("t.mcap"), &options(3000)).unwrap();
    assert_eq!(window.verdict, Verdict::WindowVerified, "{}", window.text());
    assert_eq!(window.started_at_step, 3000);
    assert_eq!(window.verified_steps["precompensator"], 1000);

    // The binary's --start is the same window, in seconds; one outside the run is refused.
    let dir = common::scratch("replay", "start");
    let file = dir.join("damaged-early.mcap");
    std::fs::write(&file, &bytes).unwrap();
    let o = common::bin("mm-replay")
        .arg(&file)
        .args(["--start", "3", "--json"])
        .output()
        .unwrap();
    // Exit 4: a window verified, never mistaken for the whole file (README, "Exit codes").
    assert_eq!(o.status.code(), Some(4), "{}", String::from_utf8_lossy(&o.stdout));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["started_at_step"], 3000);
    assert_eq!(r["verdict"], "window_verified");
    let err = common::refused(
        &common::bin("mm-replay")
            .arg(&file)
            .args(["--start", "30"])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("--start: 30 s is past the run's end at 4 s"),
        "{err}"
    );
}

#[test]
fn resimulation_reproduces_every_plant_state_and_finds_a_changed_one() {
    let original = record(short());
    let opts = ReplayOptions {
        resim: true,
        ..Default::default()
    };
    let report = verify_bytes(&original, Path::new("t.mcap"), &opts).unwrap();
    assert!(!report.diverged(), "{}", report.text());
    assert_eq!(
        report.verified_steps["resimulation"], 2001,
        "the initial state and 2000 steps"
    );
    // Plant block 50 holds samples 981..1000 (block 0 is the initial state alone).
    let tampered = rewrite(&original, |topic, k, data| {
        if topic == names::PLANT && k == 50 {
            let mut m = mm::wire::PlantState::decode(data).unwrap();
            m.heading_rad[3] = f64::from_bits(m.heading_rad[3].to_bits() ^ 1);
            Some(m.encode_to_vec())
        } else {
            Some(data.to_vec())
        }
    });
    let report = verify_bytes(&tampered, Path::new("t.mcap"), &opts).unwrap();
    let m = report.first_mismatch.unwrap();
    assert_eq!(
        (m.controller.as_str(), m.field.as_str(), m.step),
        ("resimulation", "heading_rad", 984)
    );
    assert_eq!(m.ulps, 1);
    // Without --resim the plant states are not checked.
    assert!(!verify(&tampered).unwrap().diverged());
}

#[test]
fn another_rule_base_is_compared_open_loop() {
    let original = record(short());
    let text = mm::scenario::DEFAULT_PRECOMPENSATOR_FCL.replace(
        "RULE 25 : IF e IS ZE AND de IS ZE THEN m IS ZE;",
        "RULE 25 : IF e IS ZE AND de IS ZE THEN m IS PS;",
    );
    assert_ne!(text, mm::scenario::DEFAULT_PRECOMPENSATOR_FCL);
    let other = mm::scenario::RuleBase::parse(text, "other.fcl".into()).unwrap();
    let same = mm::scenario::RuleBase::parse(
        mm::scenario::DEFAULT_PRECOMPENSATOR_FCL.to_string(),
        "same.fcl".into(),
    )
    .unwrap();
    let run = |rules| {
        verify_bytes(
            &original,
            Path::new("t.mcap"),
            &ReplayOptions {
                compare_precompensator: Some(rules),
                ..Default::default()
            },
        )
        .unwrap()
    };
    let diff = run(other);
    assert!(!diff.diverged(), "the recording itself still verifies");
    let c = &diff.comparisons["precompensator"];
    assert_eq!(c.steps, 6000);
    assert!(c.fields["correction_rad"].rms > 0.0 && c.fields["correction_rad"].max_abs > 0.0);
    assert!(c.differs());
    // The changed rule is the one that matters most: it fires whenever the error is small.
    assert_eq!(c.top_rules[0].0, "RULE 25");
    assert_eq!(c.steps_with_different_fired_rules, 0, "same antecedents fire");
    // With --resim the two closed-loop runs are reported side by side; they differ.
    let other = mm::scenario::RuleBase::parse(
        mm::scenario::DEFAULT_PRECOMPENSATOR_FCL.replace(
            "RULE 25 : IF e IS ZE AND de IS ZE THEN m IS ZE;",
            "RULE 25 : IF e IS ZE AND de IS ZE THEN m IS PS;",
        ),
        "other.fcl".into(),
    )
    .unwrap();
    let both = verify_bytes(
        &original,
        Path::new("t.mcap"),
        &ReplayOptions {
            resim: true,
            compare_precompensator: Some(other),
            ..Default::default()
        },
    )
    .unwrap();
    let r = both.resimulated.expect("side-by-side metrics");
    assert!(r.recorded.ee_error_rms_m > 0.0 && r.new.ee_error_rms_m > 0.0);
    assert_ne!(r.recorded.ee_error_rms_m, r.new.ee_error_rms_m);
    let none = run(same);
    let c = &none.comparisons["precompensator"];
    assert!(!c.differs());
    assert!(c.fields.values().all(|f| f.max_abs == 0.0));
}

/// Issue 23: the report is the same, byte for byte, on one, two and three threads: for a
/// clean file, for one whose chunks do not line up with its snapshots (a rewrite), with a
/// divergence that stops the walk, with every divergence summarised, and for a window.
#[test]
fn reports_are_the_same_on_any_number_of_threads() {
    let mut s = short();
    s.timing.duration_s = 4.0;
    let original = record(s);
    // A PID input of joint 1 at steps 600..620 changed: the integrator drifts from there, so
    // outputs differ up to the snapshot at step 1000, which the recomputed state then fails;
    // from the snapshot on the recorded state is taken again. And one torque at step 2404.
    let tampered = rewrite(&original, |topic, k, data| match topic {
        names::PID_INPUT if k == 30 => {
            let mut m = mm::wire::PidInput::decode(data).unwrap();
            m.error_rad[0] += 1e-6;
            Some(m.encode_to_vec())
        }
        names::PID_OUTPUT if k == 120 => {
            let mut m = mm::wire::PidOutput::decode(data).unwrap();
            m.torque_nm[4 * 3 + 1] += 1e-9;
            Some(m.encode_to_vec())
        }
        _ => Some(data.to_vec()),
    });
    let report = |bytes: &[u8], options: &ReplayOptions| {
        let r = verify_bytes(bytes, Path::new("t.mcap"), options).unwrap();
        (serde_json::to_string_pretty(&r).unwrap(), r.text(), r)
    };
    let keep_going = ReplayOptions {
        keep_going: true,
        ..Default::default()
    };
    let window = ReplayOptions {
        start_s: Some(1.5),
        end_s: Some(2.2),
        ..Default::default()
    };
    for (name, bytes, options) in [
        ("clean", &original, ReplayOptions::default()),
        (
            "rewritten",
            &rewrite(&original, |_, _, d| Some(d.to_vec())),
            ReplayOptions::default(),
        ),
        ("first divergence", &tampered, ReplayOptions::default()),
        ("every divergence", &tampered, keep_going),
        ("window", &original, window),
    ] {
        let one = report(
            bytes,
            &ReplayOptions {
                threads: 1,
                ..options.clone()
            },
        );
        for threads in [2, 3] {
            let many = report(
                bytes,
                &ReplayOptions {
                    threads,
                    ..options.clone()
                },
            );
            assert_eq!(one.0, many.0, "{name}: JSON on {threads} threads");
            assert_eq!(one.1, many.1, "{name}: text on {threads} threads");
        }
        let r = one.2;
        match name {
            "clean" | "rewritten" => {
                assert_eq!(r.verdict, mm::replay::Verdict::Verified, "{name}: {}", r.text());
                assert_eq!(r.snapshots_checked, 3, "{name}");
            }
            "first divergence" => {
                let m = r.first_mismatch.as_ref().unwrap();
                assert_eq!(
                    (m.channel.as_str(), m.step),
                    (names::PID_OUTPUT, 600),
                    "{}",
                    r.text()
                );
            }
            "every divergence" => {
                let by = &r.mismatches_by_field;
                let snapshot = &by["/snapshot pid_integral_rad_s"];
                assert_eq!((snapshot.count, snapshot.first_step), (1, 1000), "{}", r.text());
                let torque = &by["/arm/pid/output torque_nm"];
                assert_eq!((torque.first_step, torque.last_step), (600, 2404), "{}", r.text());
                // Between the two, the state taken from the snapshot verifies again.
                assert_eq!(r.verified_steps["pid"], 4000);
            }
            _ => {
                assert_eq!(r.verdict, mm::replay::Verdict::WindowVerified);
                assert_eq!(
                    (r.started_at_step, r.verified_to_step),
                    (1000, 3000),
                    "{}",
                    r.text()
                );
            }
        }
    }
}
