//! Issue 13's classes, each reproduced through the binaries as a hostile user met them:
//! concurrent writers, names that escape the directory, a closed stdout, one output named
//! twice, a rule base of the wrong shape, values that pass as numbers but not as physics.

mod common;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use common::bin;

fn fixtures() -> PathBuf {
    common::fixtures()
}

fn scratch(test: &str) -> PathBuf {
    common::fresh_scratch("hardening", test)
}

/// Exit 2, one line on stderr, no panic; returns the line.
fn bad_input(o: &Output) -> String {
    common::refused(o).trim_end().to_string()
}

/// The §7 line squeezed into `duration_s`: a workload, faster than the platform can follow, so
/// the tracking limit is lifted (these tests are about the files, not the tracking).
fn scenario_of(dir: &Path, name: &str, duration_s: f64) -> PathBuf {
    let path = dir.join("short.toml");
    std::fs::write(
        &path,
        format!("name = {name:?}\n[timing]\nduration_s = {duration_s:?}\n[task]\nmove_duration_s = {duration_s:?}\n[metrics]\nmax_error_after_settle_m = 1000.0\n"),
    )
    .unwrap();
    path
}

fn short_scenario(dir: &Path, name: &str) -> PathBuf {
    scenario_of(dir, name, 0.5)
}

#[test]
fn concurrent_forced_recordings_of_one_file_each_leave_it_whole() {
    let dir = scratch("concurrent");
    // Long enough (3 MB, tens of milliseconds) that the writers overlap.
    let scenario = scenario_of(&dir, "short", 5.0);
    let out = dir.join("same.mcap");
    let children: Vec<_> = (0..3)
        .map(|_| {
            bin("mm-record")
                .arg("--scenario")
                .arg(&scenario)
                .arg("--out")
                .arg(&out)
                .arg("--force")
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = bin("mm-replay").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stdout));
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("partial"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
}

#[test]
fn a_scenario_name_with_a_path_in_it_is_refused_without_out() {
    let dir = scratch("names");
    for name in ["../../escaped", "/tmp/absolute", "..", "a/b"] {
        let scenario = short_scenario(&dir, name);
        let o = bin("mm-record")
            .arg("--scenario")
            .arg(&scenario)
            .current_dir(&dir)
            .output()
            .unwrap();
        let err = bad_input(&o);
        assert!(err.contains(": name: ") && err.contains("pass --out"), "{err}");
    }
    assert!(!dir.join("../../escaped.mcap").exists());
    // With --out the name is only a name.
    let scenario = short_scenario(&dir, "../../escaped");
    let o = bin("mm-record")
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(dir.join("ok.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_closed_stdout_ends_every_tool_quietly() {
    let dir = scratch("pipe");
    let points = dir.join("points.txt");
    let mut text = String::from("rho theta\n");
    for k in 0..200_000 {
        text.push_str(&format!(
            "{} {}\n",
            (k % 100) as f64 * 0.01,
            (k % 180) as f64 - 90.0
        ));
    }
    std::fs::write(&points, text).unwrap();
    let mut child = bin("mm-fuzzy")
        .arg("eval")
        .arg(fixtures().join("rulebases/platform.fcl"))
        .arg("--points")
        .arg(&points)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Read one line, then close the pipe as `head -1` does.
    let mut stdout = child.stdout.take().unwrap();
    let mut first = [0u8; 16];
    stdout.read_exact(&mut first).unwrap();
    drop(stdout);
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(err.is_empty(), "nothing said: {err}");
}

#[test]
fn out_and_record_must_differ() {
    let dir = scratch("same-output");
    let out = dir.join("x.fcl");
    let o = bin("mm-evolve")
        .arg("ep")
        .arg("--out")
        .arg(&out)
        .arg("--record")
        .arg(dir.join(".").join("x.fcl"))
        .output()
        .unwrap();
    let err = bad_input(&o);
    assert!(err.contains("--record: is the same file as --out"), "{err}");
    assert!(!out.exists());
}

#[test]
fn replay_refuses_a_rule_base_of_the_wrong_shape_as_record_does() {
    let dir = scratch("shape");
    let scenario = short_scenario(&dir, "short");
    let run = dir.join("run.mcap");
    let o = bin("mm-record")
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    assert!(o.status.success());
    // The platform rule base (inputs rho, theta) given as the precompensator's.
    let wrong = fixtures().join("rulebases/platform.fcl");
    let replay = bad_input(
        &bin("mm-replay")
            .arg(&run)
            .arg("--rules-arm")
            .arg(&wrong)
            .output()
            .unwrap(),
    );
    let record = bad_input(
        &bin("mm-record")
            .arg("--scenario")
            .arg(&scenario)
            .arg("--out")
            .arg(dir.join("other.mcap"))
            .arg("--rules-arm")
            .arg(&wrong)
            .output()
            .unwrap(),
    );
    let tail = |s: &str| s.split_once(": ").unwrap().1.to_string();
    assert_eq!(tail(&replay), tail(&record));
}

/// Issue 21, item 3: a replay of part of a file (`--from-step`) never reads as a
/// verification of all of it: verdict `window_verified`, exit 4, and the steps it covered
/// named, also past the end (it starts at the last snapshot), over a tampered output before
/// the window and over a malformed step-0 snapshot (which the whole replay refuses).
#[test]
fn a_replay_from_a_step_is_a_window_verified_never_a_whole_verification() {
    use prost::Message;
    let dir = scratch("from-step");
    let scenario = dir.join("s.toml");
    std::fs::write(
        &scenario,
        "[timing]\nduration_s = 1.2\n[task]\nmove_duration_s = 1.2\n[metrics]\nmax_error_after_settle_m = 1000.0\n",
    )
    .unwrap();
    let run = dir.join("run.mcap");
    assert!(bin("mm-record")
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap()
        .status
        .success());
    let replay = |file: &Path, from: Option<&str>| {
        let mut c = bin("mm-replay");
        c.arg(file);
        if let Some(step) = from {
            c.arg("--from-step").arg(step);
        }
        let o = c.output().unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(!text.contains("panicked"), "{text}");
        (o.status.code(), text)
    };
    let window = "window verified: steps 1000 to 1200 of 1200 recomputed bit for bit; the 1000 steps before it were not checked";
    let (code, text) = replay(&run, Some("5000"));
    assert_eq!(code, Some(4), "{text}");
    assert!(
        text.contains("started from the state snapshot at step 1000"),
        "{text}"
    );
    assert!(text.contains(window), "{text}");
    assert!(!text.contains("all recomputed outputs equal"), "{text}");
    let (code, json) = {
        let o = bin("mm-replay")
            .arg(&run)
            .args(["--from-step", "1000", "--json"])
            .output()
            .unwrap();
        (o.status.code(), String::from_utf8_lossy(&o.stdout).into_owned())
    };
    assert_eq!(code, Some(4), "{json}");
    assert!(json.contains("\"verdict\": \"window_verified\""), "{json}");
    // The whole file still verifies with 0.
    assert_eq!(replay(&run, None).0, Some(0));

    let bytes = std::fs::read(&run).unwrap();
    type Change<'c> = &'c dyn Fn(&str, &[u8]) -> Option<Vec<u8>>;
    let edit = |name: &str, change: Change<'_>| {
        let out = common::rewrite_messages(&bytes, mcap::WriteOptions::new(), &mut |messages| {
            for m in messages.iter_mut() {
                if let Some(data) = change(&m.channel.topic, &m.data) {
                    m.data = data.into();
                }
            }
        });
        let path = dir.join(name);
        std::fs::write(&path, out).unwrap();
        path
    };
    // A PID torque changed at step 600, before the window.
    let tampered = edit("tampered.mcap", &|topic, data| {
        (topic == mm::format::names::PID_OUTPUT).then(|| {
            let mut m = mm::wire::PidOutput::decode(data).unwrap();
            if m.first_step <= 600 && 600 < m.first_step + u64::from(m.steps) {
                let k = (600 - m.first_step) as usize;
                m.torque_nm[3 * k] += 1e-3;
            }
            m.encode_to_vec()
        })
    });
    let (code, text) = replay(&tampered, None);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("step 600"), "{text}");
    let (code, text) = replay(&tampered, Some("5000"));
    assert_eq!(code, Some(4), "{text}");
    assert!(text.contains(window), "{text}");
    // The step-0 snapshot's arrays cut short.
    let malformed = edit("malformed.mcap", &|topic, data| {
        (topic == mm::format::names::SNAPSHOT).then(|| {
            let mut m = mm::wire::Snapshot::decode(data).unwrap();
            if m.step == 0 {
                m.arm_q_rad.truncate(1);
            }
            m.encode_to_vec()
        })
    });
    let (code, text) = replay(&malformed, None);
    assert_eq!(code, Some(2), "{text}");
    let (code, text) = replay(&malformed, Some("5000"));
    assert_eq!(code, Some(4), "{text}");
    assert!(text.contains(window), "{text}");
}

#[test]
fn numbers_that_parse_but_are_not_physics_are_refused_by_name() {
    let dir = scratch("ranges");
    for (section, key, value) in [
        ("arm", "gravity_mps2", "1e308"),
        ("pid", "beta_rad_per_s", "5e-324"),
        ("platform", "half_track_m", "1e308"),
        ("platform", "wheel_radius_m", "5e-324"),
        ("arm", "link_masses_kg", "[1e308, 1.0, 1.0]"),
        // Issue 21, item 4: B on the axle (the steering divides by d) or next to it.
        ("platform", "control_point_offset_m", "0.0"),
        ("platform", "control_point_offset_m", "-0.0"),
        ("platform", "control_point_offset_m", "5e-324"),
    ] {
        let scenario = dir.join("s.toml");
        std::fs::write(&scenario, format!("[{section}]\n{key} = {value}\n")).unwrap();
        let o = bin("mm-record")
            .arg("--scenario")
            .arg(&scenario)
            .arg("--out")
            .arg(dir.join("x.mcap"))
            .output()
            .unwrap();
        let err = bad_input(&o);
        assert!(
            err.contains(&format!("{section}.{key}")) && err.contains("must be between"),
            "{err}"
        );
        assert!(!dir.join("x.mcap").exists());
    }
    let scenario = dir.join("s.toml");
    std::fs::write(&scenario, "[task]\ngoal_m = [1e308, 0.0, 0.5]\n").unwrap();
    let err = bad_input(
        &bin("mm-record")
            .arg("--scenario")
            .arg(&scenario)
            .arg("--out")
            .arg(dir.join("x.mcap"))
            .output()
            .unwrap(),
    );
    assert!(err.contains("task.goal_m[0]"), "{err}");
}

#[test]
fn a_killed_recording_leaves_its_temporary_file_and_replay_verifies_it_as_cut_short() {
    let dir = scratch("kill");
    let scenario = scenario_of(&dir, "long", 3000.0);
    let out = dir.join("long.mcap");
    let mut child = bin("mm-record")
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until a few chunks are on disk.
    let partial = loop {
        std::thread::sleep(std::time::Duration::from_millis(100));
        let found = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.to_string_lossy().contains(".partial-"));
        if let Some(p) = found.filter(|p| std::fs::metadata(p).map_or(0, |m| m.len()) > 4 << 20) {
            break p;
        }
    };
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!out.exists(), "the target appears only when the file is whole");
    assert!(
        partial.extension().is_some_and(|e| e == "mcap"),
        "{}",
        partial.display()
    );
    let o = bin("mm-replay").arg(&partial).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(text.contains("verified up to step"), "{text}");
}

#[test]
fn rule_bases_whose_evaluation_could_overflow_are_refused_and_eval_never_prints_nan() {
    let dir = scratch("fcl-range");
    let text = std::fs::read_to_string(fixtures().join("rulebases/platform.fcl")).unwrap();
    // The case: a RANGE of ±1e308.
    let start = text.find("RANGE := (").unwrap();
    let line_end = start + text[start..].find(';').unwrap();
    let huge = format!(
        "{}RANGE := (-1e308 .. 1e308){}",
        &text[..start],
        &text[line_end..]
    );
    let rules = dir.join("huge.fcl");
    std::fs::write(&rules, huge).unwrap();
    let points = dir.join("p.txt");
    std::fs::write(&points, "rho theta\n1 70\n").unwrap();
    let o = bin("mm-fuzzy")
        .arg("eval")
        .arg(&rules)
        .arg("--points")
        .arg(&points)
        .output()
        .unwrap();
    let err = bad_input(&o);
    assert!(err.contains("must be finite and at most 1e9"), "{err}");
    assert!(
        err.starts_with(&format!("mm-fuzzy: {}:", rules.display())),
        "{err}"
    );
    // Every shipped rule base on a grid over (and past) its inputs: finite outputs only.
    for name in [
        "platform.fcl",
        "platform-evolved.fcl",
        "precompensator.fcl",
        "precompensator-evolved.fcl",
    ] {
        let rules = fixtures().join("rulebases").join(name);
        let header = if name.starts_with("platform") {
            "rho theta"
        } else {
            "e de"
        };
        let mut grid = format!("{header}\n");
        for a in -20..=20 {
            for b in -20..=20 {
                grid.push_str(&format!("{} {}\n", a as f64 * 0.37, b as f64 * 11.0));
            }
        }
        std::fs::write(&points, grid).unwrap();
        let o = bin("mm-fuzzy")
            .arg("eval")
            .arg(&rules)
            .arg("--points")
            .arg(&points)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let out = String::from_utf8_lossy(&o.stdout);
        assert_eq!(out.lines().count(), 1 + 41 * 41);
        for line in out.lines().skip(1) {
            for v in line.split_whitespace() {
                assert!(v.parse::<f64>().unwrap().is_finite(), "{name}: {line}");
            }
        }
    }
}

#[test]
fn a_run_stops_at_its_first_non_finite_number_and_says_where() {
    use mm::scenario::{LoadedScenario, RuleOverrides, Scenario};
    let mut s = Scenario::default();
    s.timing.duration_s = 1.0;
    let mut loaded =
        LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    // Past validation (a programmatic caller can do this): one link of infinite mass.
    loaded.scenario.arm.link_masses_kg[2] = f64::INFINITY;
    let mut out = std::io::Cursor::new(Vec::new());
    let (summary, _) = mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    let n = summary.non_finite.clone().expect("the run notices");
    assert_eq!(n.step, summary.arm_steps, "it stops at the step it names");
    assert!(n.step < 1000);
    assert!(!n.value.is_finite());
    let e = summary.non_finite_error(Path::new("s.toml")).unwrap().to_string();
    assert!(e.starts_with(&format!("s.toml: {}: became", n.quantity)), "{e}");
    // The recording is finished up to there: it reads back whole.
    let bytes = out.into_inner();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some());
}

#[test]
fn usage_errors_and_toml_errors_are_one_line() {
    for (tool, args) in [
        ("mm-record", vec!["--bogus"]),
        ("mm-replay", vec![]),
        ("mm-record", vec!["--speed", "3"]),
        ("mm-fuzzy", vec!["eval"]),
    ] {
        let o = bin(tool).args(&args).output().unwrap();
        let err = bad_input(&o);
        assert!(
            err.starts_with(&format!("{tool}: ")) && err.ends_with("--help)"),
            "{err}"
        );
    }
    let dir = scratch("toml-dup");
    let scenario = dir.join("dup.toml");
    std::fs::write(&scenario, "[arm]\ngravity_mps2 = 1.0\n[arm]\n").unwrap();
    let err = bad_input(
        &bin("mm-record")
            .arg("--scenario")
            .arg(&scenario)
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("dup.toml:3:1: ") && err.contains("duplicate key"),
        "{err}"
    );
    // Invalid UTF-8 is named by line and column.
    std::fs::write(&scenario, b"name = \"ok\"\n[timing]\nduration_s = 1.0 # \xff\n").unwrap();
    let err = bad_input(
        &bin("mm-record")
            .arg("--scenario")
            .arg(&scenario)
            .output()
            .unwrap(),
    );
    assert!(err.contains("dup.toml:3:20: not valid UTF-8"), "{err}");
    // A device where a text input belongs is refused by name, not read for ever.
    let err = bad_input(&bin("mm-fuzzy").arg("eval").arg("/dev/zero").output().unwrap());
    assert!(err.contains("/dev/zero: file: is not a regular file"), "{err}");
}

/// `mm-fuzzy export`'s bad input: a resolution out of bounds, an unknown dialect and an
/// existing `--out` without `--force` are each one line and exit 2, and the existing file keeps
/// its bytes.
#[test]
fn export_refuses_bad_arguments_in_one_line_and_keeps_an_existing_out() {
    let dir = scratch("export");
    let rules = fixtures().join("rulebases/precompensator.fcl");
    let err = bad_input(
        &bin("mm-fuzzy")
            .arg("export")
            .arg(&rules)
            .args(["--to", "fll", "--resolution", "1"])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("--resolution") && err.contains("between 2 and 1000000"),
        "{err}"
    );
    let err = bad_input(
        &bin("mm-fuzzy")
            .arg("export")
            .arg(&rules)
            .args(["--to", "jfuzzylogic"])
            .output()
            .unwrap(),
    );
    assert!(
        err.starts_with("mm-fuzzy: ") && err.contains("jfuzzylogic"),
        "{err}"
    );
    let out = dir.join("kept.fll");
    std::fs::write(&out, "mine").unwrap();
    let err = bad_input(
        &bin("mm-fuzzy")
            .arg("export")
            .arg(&rules)
            .args(["--to", "fll", "--out"])
            .arg(&out)
            .output()
            .unwrap(),
    );
    assert!(err.contains("kept.fll") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "mine");
}

/// Runs `command`, failing the test if it has not ended after `limit` (a hang guard, far above
/// the seconds the issue asks for; the measured times are in the closing note). Its output is
/// read as it comes, so a full pipe cannot stall it.
fn within(mut command: Command, limit: std::time::Duration) -> Output {
    let child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let id = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output().unwrap()));
    match rx.recv_timeout(limit) {
        Ok(output) => output,
        Err(_) => {
            let _ = Command::new("kill").arg("-KILL").arg(id.to_string()).status();
            panic!("still running after {limit:?}: {command:?}");
        }
    }
}

/// Issue 21, item 2: every number an FCL holds is bounded however it is written (a
/// singleton, a shape's parameter), and `surface`/`export` end on the largest rule base that is
/// accepted: 128 + 128 input terms, all 16 384 rules, singletons at ±1e9.
#[test]
fn every_number_of_a_rule_base_is_bounded_and_surface_and_export_end() {
    let dir = scratch("fcl-bounds");
    let text = std::fs::read_to_string(fixtures().join("rulebases/platform.fcl")).unwrap();
    let line_of = |t: &str, what: &str| t[..t.find(what).unwrap()].matches('\n').count() + 1;
    for (what, with) in [
        ("TERM NB := -90.0;", "TERM NB := -1e308;"),
        ("TERM PB := 90.0;", "TERM PB := 9e9;"),
        ("TERM NB := -90.0;", "TERM NB := Singleton -2e9;"),
        (
            "TERM NZ := (-30.0, 0.0) (-10.0, 1.0) (10.0, 0.0);",
            "TERM NZ := Triangle -1e300 0 10;",
        ),
    ] {
        let start = text.rfind(what).unwrap();
        let bad = format!("{}{with}{}", &text[..start], &text[start + what.len()..]);
        let line = line_of(&bad, with);
        let column = with.find(|c: char| c.is_ascii_digit() || c == '-').unwrap()
            + 1
            + bad.lines().nth(line - 1).unwrap().find("TERM").unwrap();
        let rules = dir.join("bad.fcl");
        std::fs::write(&rules, &bad).unwrap();
        let png = dir.join("s.png");
        let o = within(
            {
                let mut c = bin("mm-fuzzy");
                c.arg("surface").arg(&rules).arg("--png").arg(&png);
                c
            },
            std::time::Duration::from_secs(60),
        );
        let err = bad_input(&o);
        assert!(
            err.starts_with(&format!("mm-fuzzy: {}:{line}:{column}: ", rules.display())),
            "{with}: {err}"
        );
        assert!(err.contains("must be finite and at most 1e9"), "{with}: {err}");
        assert!(!png.exists());
    }

    // The largest accepted rule base.
    let terms = |name: &str| {
        (0..128)
            .map(|k| {
                let peak = -9e8 + 1.8e9 * k as f64 / 127.0;
                let w = 1.8e9 / 127.0;
                format!(
                    "    TERM {name}{k} := ({:e}, 0.0) ({peak:e}, 1.0) ({:e}, 0.0);\n",
                    peak - w,
                    peak + w
                )
            })
            .collect::<String>()
    };
    let mut fcl = format!(
        "FUNCTION_BLOCK big\nVAR_INPUT\n    a : REAL;\n    b : REAL;\nEND_VAR\nVAR_OUTPUT\n    y : REAL;\nEND_VAR\n\
         FUZZIFY a\n{}    RANGE := (-1e9 .. 1e9);\nEND_FUZZIFY\nFUZZIFY b\n{}    RANGE := (-1e9 .. 1e9);\nEND_FUZZIFY\n\
         DEFUZZIFY y\n    TERM LO := -1e9;\n    TERM HI := 1e9;\n    METHOD : COGS;\n    DEFAULT := 0.0;\nEND_DEFUZZIFY\n\
         RULEBLOCK all\n    AND : MIN;\n",
        terms("A"),
        terms("B")
    );
    for i in 0..128 {
        for j in 0..128 {
            let out = if (i + j) % 2 == 0 { "LO" } else { "HI" };
            fcl.push_str(&format!(
                "    RULE {} : IF a IS A{i} AND b IS B{j} THEN y IS {out};\n",
                i * 128 + j + 1
            ));
        }
    }
    fcl.push_str("END_RULEBLOCK\nEND_FUNCTION_BLOCK\n");
    let rules = dir.join("big.fcl");
    std::fs::write(&rules, &fcl).unwrap();
    let png = dir.join("big.png");
    let limit = std::time::Duration::from_secs(120);
    let mut surface = bin("mm-fuzzy");
    surface
        .arg("surface")
        .arg(&rules)
        .arg("--png")
        .arg(&png)
        .arg("--resolution")
        .arg(mm::analysis::surface::MAX_SURFACE_RESOLUTION.to_string());
    let o = within(surface, limit);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    for to in ["fll", "fuzzylite-fcl"] {
        let mut export = bin("mm-fuzzy");
        export.arg("export").arg(&rules).args(["--to", to]);
        if to == "fll" {
            export.args(["--resolution", "1000000"]);
        }
        let o = within(export, limit);
        assert!(o.status.success(), "{to}: {}", String::from_utf8_lossy(&o.stderr));
        assert!(
            String::from_utf8_lossy(&o.stdout).matches(" and ").count() >= 16_384,
            "{to}"
        );
    }
}

/// Issue 21, item 5: a rule base or scenario that cannot be read is the error of the file and
/// key that pointed there, at its line: a directory and `/dev/zero`, from a scenario's two
/// rule bases and from an evolve config's scenario (the six cases), and a sweep's base.
#[test]
fn an_unreadable_referenced_file_is_named_with_the_key_and_line_that_pointed_there() {
    let dir = scratch("referenced");
    std::fs::create_dir_all(dir.join("a-directory")).unwrap();
    for target in ["a-directory", "/dev/zero"] {
        let shown = if target.starts_with('/') {
            target.to_string()
        } else {
            dir.join(target).display().to_string()
        };
        for key in ["precompensator.rules", "platform_controller.rules"] {
            let (section, leaf) = key.split_once('.').unwrap();
            let s = dir.join("s.toml");
            std::fs::write(&s, format!("name = \"r\"\n\n[{section}]\n{leaf} = {target:?}\n")).unwrap();
            let err = bad_input(&bin("mm-record").arg("--scenario").arg(&s).output().unwrap());
            assert_eq!(
                err,
                format!(
                    "mm-record: {}:4:1: {key}: rule base {shown} is not a regular file (a directory, device or FIFO); give a file",
                    s.display()
                )
            );
        }
        let config = dir.join("e.toml");
        std::fs::write(&config, format!("seed = 1\nscenario = {target:?}\n")).unwrap();
        let err = bad_input(
            &bin("mm-evolve")
                .args(["ga", "--out", "x.fcl", "--config"])
                .arg(&config)
                .current_dir(&dir)
                .output()
                .unwrap(),
        );
        assert_eq!(
            err,
            format!(
                "mm-evolve: {}:2:1: scenario: scenario {shown} is not a regular file (a directory, device or FIFO); give a file",
                config.display()
            )
        );
        assert!(!dir.join("x.fcl").exists());
        let sweep = dir.join("w.toml");
        std::fs::write(
            &sweep,
            format!("base = {target:?}\n[axes]\n\"arm.payload_kg\" = [0.0]\n"),
        )
        .unwrap();
        let err = bad_input(
            &Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
                .arg(&sweep)
                .arg("--no-record")
                .output()
                .unwrap(),
        );
        assert!(
            err.starts_with(&format!(
                "mm-sweep: {}:1:1: base: scenario {shown} is not a regular file",
                sweep.display()
            )),
            "{err}"
        );
    }
}
