//! Hostile inputs, seeded and bounded: every tool gets mutated copies of the fixtures it
//! reads (rule bases, points, scenarios, recordings) and must keep its contract — an exit code
//! it documents, one line naming the file on a refusal, never a panic, never NaN printed as a
//! result, and bounded memory (each run is capped at 512 MiB of address space; where GNU time
//! is installed, peak RSS is also held under 100 MB).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn fixtures() -> PathBuf {
    common::fixtures()
}

fn scratch(test: &str) -> PathBuf {
    common::fresh_scratch("hostile", test)
}

/// xorshift64*: the mutations are the same on every machine.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Values that parse as numbers but are hostile as physics.
const NASTY: [&str; 9] = ["1e308", "-1e308", "5e-324", "nan", "inf", "-0", "1e9", "0", "-1"];

/// One mutation of `original`: a byte flipped, a cut, a number replaced by a nasty one, a
/// line repeated, or random bytes inserted.
fn mutate(original: &[u8], rng: &mut Rng, text: bool) -> Vec<u8> {
    let mut b = original.to_vec();
    let at = rng.below(b.len());
    match rng.below(if text { 5 } else { 3 }) {
        0 => b[at] ^= 1 << rng.below(8),
        1 => b.truncate(at),
        2 => {
            let junk: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
            b.splice(at..at, junk);
        }
        3 => {
            // Replace the number nearest `at` by a nasty value.
            let s = String::from_utf8_lossy(&b).into_owned();
            let starts: Vec<usize> = s
                .char_indices()
                .filter(|(i, c)| {
                    c.is_ascii_digit() && (*i == 0 || !s.as_bytes()[i - 1].is_ascii_alphanumeric())
                })
                .map(|(i, _)| i)
                .collect();
            if let Some(&start) = starts.get(rng.below(starts.len())) {
                let end = s[start..]
                    .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-'))
                    .map_or(s.len(), |e| start + e);
                let v = NASTY[rng.below(NASTY.len())];
                b = format!("{}{v}{}", &s[..start], &s[end..]).into_bytes();
            }
        }
        _ => {
            let s = String::from_utf8_lossy(&b).into_owned();
            let lines: Vec<&str> = s.lines().collect();
            let k = rng.below(lines.len());
            let mut out: Vec<&str> = lines.clone();
            if let Some(l) = lines.get(k) {
                out.insert(k, l);
            }
            b = (out.join("\n") + "\n").into_bytes();
        }
    }
    b
}

/// Runs `tool args…` under a 512 MiB address-space cap (and GNU time when present).
fn run(tool: &str, args: &[&Path]) -> (Output, Option<u64>) {
    let exe = match tool {
        "mm-record" => env!("CARGO_BIN_EXE_mm-record"),
        "mm-replay" => env!("CARGO_BIN_EXE_mm-replay"),
        "mm-analyze" => env!("CARGO_BIN_EXE_mm-analyze"),
        "mm-fuzzy" => env!("CARGO_BIN_EXE_mm-fuzzy"),
        "mm-regress" => env!("CARGO_BIN_EXE_mm-regress"),
        "mm-evolve" => env!("CARGO_BIN_EXE_mm-evolve"),
        _ => unreachable!(),
    };
    let time = Path::new("/usr/bin/time");
    let mut script = String::from("ulimit -v 524288; exec ");
    if time.exists() {
        script.push_str("/usr/bin/time -f 'peak-rss-kb %M' ");
    }
    script.push_str("\"$@\"");
    let o = Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg("sh")
        .arg(exe)
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let peak = stderr
        .lines()
        .find_map(|l| l.strip_prefix("peak-rss-kb "))
        .and_then(|v| v.trim().parse().ok());
    let rest: String = stderr
        .lines()
        .filter(|l| !l.starts_with("peak-rss-kb ") && !l.starts_with("Command exited with non-zero status"))
        .map(|l| format!("{l}\n"))
        .collect();
    (
        Output {
            status: o.status,
            stdout: o.stdout,
            stderr: rest.into_bytes(),
        },
        peak,
    )
}

/// The contract: a documented exit code; on 2, one line that names `file`; no panic; no NaN
/// in what is printed as a result; peak RSS under 100 MB.
fn check(tool: &str, o: &Output, peak_kb: Option<u64>, file: &Path, codes: &[i32], case: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    let out = String::from_utf8_lossy(&o.stdout);
    let code = o.status.code();
    assert!(
        code.is_some_and(|c| codes.contains(&c)),
        "{tool} {case}: exit {:?}\n{err}",
        o.status
    );
    assert!(!err.contains("panicked"), "{tool} {case}: {err}");
    if code == Some(2) {
        assert_eq!(err.lines().count(), 1, "{tool} {case}: {err}");
        assert!(err.contains(&*file.to_string_lossy()), "{tool} {case}: {err}");
    }
    assert!(!out.contains("NaN"), "{tool} {case}: prints NaN:\n{out}");
    if let Some(kb) = peak_kb {
        assert!(kb < 100_000, "{tool} {case}: peak RSS {kb} kB");
    }
}

#[test]
fn mutated_rule_bases_and_points_keep_mm_fuzzy_s_contract() {
    let dir = scratch("fuzzy");
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let rules = std::fs::read(fixtures().join("rulebases/platform.fcl")).unwrap();
    let points = b"rho theta\n1 70\n0.02 -30\n5 0\n0 -180\n9.99 179\n".to_vec();
    let (rules_path, points_path) = (dir.join("r.fcl"), dir.join("p.txt"));
    for k in 0..60 {
        let (r, p) = if k % 2 == 0 {
            (mutate(&rules, &mut rng, true), points.clone())
        } else {
            (rules.clone(), mutate(&points, &mut rng, true))
        };
        std::fs::write(&rules_path, &r).unwrap();
        std::fs::write(&points_path, &p).unwrap();
        let (o, peak) = run(
            "mm-fuzzy",
            &[
                Path::new("eval"),
                &rules_path,
                Path::new("--points"),
                &points_path,
            ],
        );
        let named = if k % 2 == 0 { &rules_path } else { &points_path };
        check("mm-fuzzy", &o, peak, named, &[0, 2], &format!("case {k}"));
    }
}

#[test]
fn mutated_scenarios_keep_mm_record_s_contract() {
    let dir = scratch("record");
    let mut rng = Rng(0x0123_4567_89ab_cdef);
    let base = b"name = \"hostile\"\n[timing]\nduration_s = 0.3\n[task]\nstart_m = [2.0, 2.0, 0.5]\ngoal_m = [2.4, 2.3, 0.6]\nmove_duration_s = 0.3\n[arm]\nlink_lengths_m = [0.3, 0.4, 0.35]\nlink_masses_kg = [2.0, 1.5, 1.0]\ngravity_mps2 = 9.81\n[pid]\nbeta_rad_per_s = 30.0\npole_ratio = 3.0\n[platform]\nwheel_radius_m = 0.1\nhalf_track_m = 0.25\n".to_vec();
    let scenario = dir.join("s.toml");
    let out = dir.join("out.mcap");
    for k in 0..40 {
        std::fs::write(&scenario, mutate(&base, &mut rng, true)).unwrap();
        let (o, peak) = run(
            "mm-record",
            &[
                Path::new("--scenario"),
                &scenario,
                Path::new("--out"),
                &out,
                Path::new("--force"),
            ],
        );
        // 1: it ran and recorded, and did not track (a mutated task or gain can do that).
        check("mm-record", &o, peak, &scenario, &[0, 1, 2], &format!("case {k}"));
    }
}

#[test]
fn mutated_recordings_keep_mm_replay_s_and_mm_analyze_s_contract() {
    let dir = scratch("replay");
    let original = dir.join("original.mcap");
    let scenario = dir.join("s.toml");
    std::fs::write(
        &scenario,
        "[timing]\nduration_s = 2.0\n[task]\nmove_duration_s = 2.0\n",
    )
    .unwrap();
    let (o, _) = run(
        "mm-record",
        &[Path::new("--scenario"), &scenario, Path::new("--out"), &original],
    );
    // The §7 line in 2 s is faster than the platform can go: the run records and says it
    // did not track (exit 1).
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let bytes = std::fs::read(&original).unwrap();
    let mut rng = Rng(0xdead_beef_cafe_f00d);
    let file = dir.join("m.mcap");
    let mut verified = 0;
    for k in 0..40 {
        let m = mutate(&bytes, &mut rng, false);
        std::fs::write(&file, &m).unwrap();
        let (o, peak) = run("mm-replay", &[&file]);
        check("mm-replay", &o, peak, &file, &[0, 1, 2, 3], &format!("case {k}"));
        if o.status.code() == Some(0) {
            verified += 1;
        }
        let (o, peak) = run("mm-analyze", &[&file]);
        // Analysis judges the file as replay does: a changed file is never "whole" (0).
        check("mm-analyze", &o, peak, &file, &[1, 2, 3], &format!("case {k}"));
    }
    // Every mutation changes the bytes; none may pass as verified.
    assert_eq!(verified, 0, "a mutated recording verified");
}

/// A recording's messages followed by 8 M empty ones on a channel of their own, in 32 MiB
/// chunks without message indexes: under 10 MB on disk, 250 MB of records unpacked. Every
/// reader must walk it in bounded memory (it once took `mm-regress` to 1 GB, which read both
/// files' messages whole), and `mm-regress` must walk the golden copy to its end because every
/// recorded message before the tiny ones is equal.
#[test]
fn millions_of_tiny_messages_keep_every_reader_under_100_mb() {
    use std::borrow::Cow;
    use std::collections::BTreeMap;
    use std::sync::Arc;
    let dir = scratch("tiny");
    let suite = dir.join("suite");
    let golden_dir = dir.join("golden");
    std::fs::create_dir_all(&suite).unwrap();
    std::fs::create_dir_all(&golden_dir).unwrap();
    let scenario = suite.join("tiny.toml");
    std::fs::write(
        &scenario,
        "name = \"tiny\"\n[timing]\nduration_s = 0.2\n[task]\nmove_duration_s = 0.2\n",
    )
    .unwrap();
    // The golden file mm-regress would write, blessed, then rebuilt with the flood appended.
    let o = Command::new(env!("CARGO_BIN_EXE_mm-regress"))
        .arg(&suite)
        .arg("--golden")
        .arg(&golden_dir)
        .arg("--bless")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    let golden = golden_dir.join("tiny.mcap");
    let bytes = std::fs::read(&golden).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let channels: BTreeMap<u16, Arc<mcap::Channel>> =
        summary.channels.iter().map(|(k, v)| (*k, v.clone())).collect();
    let mut out = std::io::Cursor::new(Vec::new());
    let mut writer = mcap::WriteOptions::new()
        .profile("mm")
        .chunk_size(Some(32 << 20))
        .emit_message_indexes(false)
        .compression(Some(mcap::Compression::Zstd))
        .create(&mut out)
        .unwrap();
    let mut last_time = 0;
    mm::read::records(
        &mut std::io::Cursor::new(&bytes),
        &golden,
        &mut |record| {
            match record {
                mcap::records::Record::Metadata(m) => writer.write_metadata(&m).unwrap(),
                mcap::records::Record::Message { header, data } => {
                    last_time = header.log_time;
                    writer
                        .write(&mcap::Message {
                            channel: channels[&header.channel_id].clone(),
                            sequence: header.sequence,
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: Cow::Borrowed(&data),
                        })
                        .unwrap()
                }
                _ => {}
            }
            Ok(mm::read::Walk::Continue(()))
        },
        true,
    )
    .unwrap();
    let flood = writer
        .add_channel(0, "/hostile/flood", "", &BTreeMap::new())
        .unwrap();
    // Counted sequence numbers keep zstd's ratio far below the walker's bomb limit
    // (`MAX_CHUNK_EXPANSION`): identical records would compress 10 000-fold and be refused
    // before they are walked.
    for sequence in 0..8_000_000 {
        let header = mcap::records::MessageHeader {
            channel_id: flood,
            sequence,
            log_time: last_time,
            publish_time: last_time,
        };
        writer.write_to_known_channel(&header, &[]).unwrap();
    }
    writer.finish().unwrap();
    drop(writer);
    let flooded = out.into_inner();
    assert!(flooded.len() < 10_000_000, "{} bytes", flooded.len());
    std::fs::write(&golden, &flooded).unwrap();

    for tool in ["mm-replay", "mm-analyze"] {
        let (o, peak) = run(tool, &[&golden]);
        check(tool, &o, peak, &golden, &[0, 1, 3], "8 M tiny messages");
        eprintln!("{tool}: exit {:?}, peak RSS {peak:?} kB", o.status.code());
    }
    let (o, peak) = run("mm-regress", &[&suite, Path::new("--golden"), &golden_dir]);
    check("mm-regress", &o, peak, &golden, &[1], "8 M tiny messages");
    let report = String::from_utf8_lossy(&o.stdout);
    let recorded = summary.stats.as_ref().unwrap().message_count;
    let expected = format!(
        "golden {} messages, fresh {recorded} messages",
        recorded + 8_000_000
    );
    assert!(report.contains(&expected), "{report}");
    eprintln!(
        "8 M tiny messages, {} bytes: peak RSS {peak:?} kB (mm-regress)",
        flooded.len()
    );
}

/// The inputs the fuzz targets once failed on (fixtures/fuzz/TARGET/, fuzz/README.md): each
/// keeps every tool's contract now. `oom-*` under mcap_read claimed inner lengths of
/// gigabytes and drove the walker to allocate them.
#[test]
fn inputs_the_fuzzers_found_keep_the_contract() {
    let dir = fixtures().join("fuzz/mcap_read");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    found.sort();
    assert!(!found.is_empty(), "{}", dir.display());
    for input in &found {
        for tool in ["mm-replay", "mm-analyze"] {
            let (o, peak) = run(tool, &[input]);
            check(tool, &o, peak, input, &[1, 2, 3], &input.display().to_string());
        }
    }
    // scenario_toml's slow unit: a 1 ns arm period that parsed, validated and turned 20 s into
    // 2·10¹⁰ steps. Refused by name now, before anything runs.
    let dir = fixtures().join("fuzz/scenario_toml");
    let out = scratch("fuzz-scenarios").join("out.mcap");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let input = entry.unwrap().path();
        let (o, peak) = run(
            "mm-record",
            &[Path::new("--scenario"), &input, Path::new("--out"), &out],
        );
        check("mm-record", &o, peak, &input, &[2], &input.display().to_string());
        assert!(String::from_utf8_lossy(&o.stderr).contains("timing.arm_period_nanos"));
    }
}

/// Ten-megabyte text inputs of the shapes that cost parsers most — a TOML document of 700 000
/// tables, an FCL rule base of 200 000 rules, a regression report of 80 000 cases — keep every
/// tool under 100 MB: TOML and FCL are refused by size before they are parsed (their parsers
/// build trees of ~90 and ~25 bytes per byte), a report of that size is parsed within budget.
#[test]
fn ten_megabyte_text_inputs_stay_under_100_mb() {
    let dir = scratch("ten-mb");
    let tables: String = (0..700_000).map(|i| format!("[t{i}]\nk = 1\n")).collect();
    let toml = dir.join("big.toml");
    std::fs::write(&toml, &tables).unwrap();
    let fcl_text = std::fs::read_to_string(fixtures().join("rulebases/precompensator.fcl")).unwrap();
    let at = fcl_text.find("RULE 1 :").unwrap();
    let rules: String = (0..200_000)
        .map(|k| format!("    RULE {k} : IF e IS NB AND de IS NB THEN m IS NB;\n"))
        .collect();
    let fcl = dir.join("big.fcl");
    std::fs::write(
        &fcl,
        format!("{}{rules}END_RULEBLOCK\nEND_FUNCTION_BLOCK\n", &fcl_text[..at]),
    )
    .unwrap();
    let out = dir.join("out");
    for (tool, args, named) in [
        (
            "mm-record",
            vec![Path::new("--scenario"), &toml, Path::new("--out"), &out],
            &toml,
        ),
        (
            "mm-evolve",
            vec![
                Path::new("ga"),
                Path::new("--config"),
                &toml,
                Path::new("--out"),
                &out,
            ],
            &toml,
        ),
        ("mm-fuzzy", vec![Path::new("eval"), &fcl], &fcl),
        (
            "mm-record",
            vec![Path::new("--rules-arm"), &fcl, Path::new("--out"), &out],
            &fcl,
        ),
    ] {
        let (o, peak) = run(tool, &args);
        check(tool, &o, peak, named, &[2], "a 10 MB text input");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("may be at most"), "{tool}: {err}");
        assert!(std::fs::metadata(named).unwrap().len() > 10_000_000);
    }

    // A report of 10 MB: a real one's cases, repeated.
    let suite = dir.join("suite");
    std::fs::create_dir_all(&suite).unwrap();
    std::fs::write(
        suite.join("tiny.toml"),
        "name = \"tiny\"\n[timing]\nduration_s = 0.1\n[task]\nmove_duration_s = 0.1\n",
    )
    .unwrap();
    let report = dir.join("report.json");
    let o = Command::new(env!("CARGO_BIN_EXE_mm-regress"))
        .arg(&suite)
        .arg("--golden")
        .arg(dir.join("golden"))
        .arg("--bless")
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut value: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let case = value["cases"][0].clone();
    let copies = 10_000_000 / serde_json::to_string(&case).unwrap().len() + 1;
    // Distinct scenario names: merge refuses a scenario reported twice.
    let cases = (0..copies)
        .map(|i| {
            let mut c = case.clone();
            c["scenario"] = serde_json::Value::String(format!("tiny-{i}"));
            c
        })
        .collect();
    value["cases"] = serde_json::Value::Array(cases);
    value["suite"] = (0..copies).map(|i| format!("tiny-{i}")).collect();
    let big = dir.join("big-report.json");
    std::fs::write(&big, serde_json::to_vec(&value).unwrap()).unwrap();
    assert!(std::fs::metadata(&big).unwrap().len() > 10_000_000);
    let (o, peak) = run("mm-regress", &[Path::new("merge"), &big]);
    check("mm-regress", &o, peak, &big, &[0], "a 10 MB report");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains(&format!(
            "{copies} scenarios: 0 passed, 0 regressed, 0 errors, {copies} blessed"
        )),
        "{text}"
    );
    eprintln!(
        "mm-regress merge, 10 MB report: exit {:?}, peak RSS {peak:?} kB",
        o.status.code()
    );
}

mod common;
