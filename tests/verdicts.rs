//! mm-replay's verdicts cannot lie (ARCHITECTURE.md, "Verdicts"): exit 0 only for a whole
//! file that agrees with its own summary and had every controller output checked; damage
//! anywhere before the end, a missing controller, a gap or a reordering is exit 1; a file
//! cut at its tail (the crash case) is exit 3 with how far it verified.

mod common;

use std::io::Cursor;
use std::path::Path;
use std::process::Command;

use mm::record::names;
use mm::replay::{verify_bytes, ReplayOptions, ReplayReport, Verdict};
use mm::scenario::{LoadedScenario, RuleOverrides, Scenario};

/// Three seconds, three chunks, 20 steps per message.
fn recording() -> Vec<u8> {
    let mut s = Scenario::default();
    s.timing.duration_s = 3.0;
    s.recording.arm_steps_per_message = 20;
    let loaded = LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    out.into_inner()
}

fn verify(bytes: &[u8]) -> mm::Result<ReplayReport> {
    verify_bytes(bytes, Path::new("test.mcap"), &ReplayOptions::default())
}

fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    summary
        .chunk_indexes
        .iter()
        .map(|c| c.chunk_start_offset as usize)
        .collect()
}

/// `count` copies of `bytes`, each with one bit flipped at a seeded xorshift position, with
/// that position.
fn bit_flips(bytes: &[u8], seed: u64, count: usize) -> Vec<(usize, Vec<u8>)> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let at = (state >> 16) as usize % bytes.len();
            let mut damaged = bytes.to_vec();
            damaged[at] ^= 1 << (state % 8);
            (at, damaged)
        })
        .collect()
}

/// The file with its first two chunks (each with the message indexes after it) swapped.
fn first_chunks_swapped(bytes: &[u8]) -> Vec<u8> {
    let offsets = chunk_offsets(bytes);
    let (a, b, end) = (offsets[0], offsets[1], offsets[2]);
    let mut swapped = bytes[..a].to_vec();
    swapped.extend_from_slice(&bytes[b..end]);
    swapped.extend_from_slice(&bytes[a..b]);
    swapped.extend_from_slice(&bytes[end..]);
    swapped
}

#[test]
fn a_whole_file_is_verified_and_exits_0() {
    let r = verify(&recording()).unwrap();
    assert_eq!(r.verdict, Verdict::Verified, "{r}");
    assert!(r.problems.is_empty());
    assert_eq!((r.verified_to_step, r.total_steps), (3000, 3000));
    assert_eq!(r.exit_code(false), 0);
}

#[test]
fn a_chunk_opcode_turned_into_data_end_footer_or_unknown_is_damage() {
    let bytes = recording();
    let second = chunk_offsets(&bytes)[1];
    for op in [mcap::records::op::DATA_END, mcap::records::op::FOOTER, 0x42] {
        let mut damaged = bytes.clone();
        damaged[second] = op;
        match verify(&damaged) {
            Ok(r) => {
                assert_eq!(r.verdict, Verdict::Damaged, "opcode {op:#x}: {r}");
                assert_eq!(r.exit_code(false), 1);
                assert!(!r.problems.is_empty());
                assert!(
                    r.verified_to_step < 3000,
                    "opcode {op:#x}: claims {} steps",
                    r.verified_to_step
                );
            }
            // A walk may also refuse outright (exit 2); it must never verify.
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }
}

#[test]
fn no_single_bit_flip_anywhere_verifies() {
    let bytes = recording();
    let mut outcomes = std::collections::BTreeMap::new();
    for (at, damaged) in bit_flips(&bytes, 0x2545_f491_4f6c_dd1d, 150) {
        let outcome = match verify(&damaged) {
            Ok(r) => {
                assert_ne!(
                    r.verdict,
                    Verdict::Verified,
                    "a flip at byte {at} of {} verified:\n{r}",
                    bytes.len()
                );
                format!("{:?}", r.verdict)
            }
            Err(_) => "refused".to_string(),
        };
        *outcomes.entry(outcome).or_insert(0) += 1;
    }
    assert!(outcomes.get("Damaged").copied().unwrap_or(0) > 50, "{outcomes:?}");
}

#[test]
fn swapped_chunks_are_damage_not_a_partial_pass() {
    let bytes = recording();
    let offsets = chunk_offsets(&bytes);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let (a, b, end) = (offsets[0], offsets[1], offsets[2]);
    // Each chunk with the message indexes after it, swapped in place.
    let mut swapped = bytes[..a].to_vec();
    swapped.extend_from_slice(&bytes[b..end]);
    swapped.extend_from_slice(&bytes[a..b]);
    swapped.extend_from_slice(&bytes[end..]);
    assert_eq!(swapped.len(), bytes.len());
    let r = verify(&swapped).unwrap();
    assert_eq!(r.verdict, Verdict::Damaged, "{r}");
    assert!(
        r.problems.iter().any(|p| p.contains("gap or a reordering")),
        "{:?}",
        r.problems
    );
    assert!(summary.chunk_indexes.len() >= 3);
}

/// The file rewritten by the recorder's own writer with its messages edited (some left out,
/// some moved), so that the file's summary agrees with its data and only the verifier's own
/// checks can tell.
fn rewritten(bytes: &[u8], edit: &dyn Fn(&mut Vec<mcap::Message<'_>>)) -> Vec<u8> {
    common::rewrite_messages(bytes, mm::format::pinned_write_options(-5), &mut |m| edit(m))
}

/// The run header moved behind the first messages: named as a reordering (exit 2, as any
/// file whose start cannot be read), not as "the run header channel is missing".
#[test]
fn a_reordered_run_header_is_named_as_such() {
    let bytes = recording();
    let moved = rewritten(&bytes, &|messages| {
        let run = messages.remove(0);
        assert_eq!(run.channel.topic, names::RUN);
        messages.insert(3, run);
    });
    let err = verify(&moved).unwrap_err().to_string();
    assert!(
        err.contains("comes before the run header `/run`") && err.contains("reordered"),
        "{err}"
    );
    assert!(!err.contains("missing"), "{err}");
}

#[test]
fn a_controller_channel_missing_or_a_block_lost_is_damage() {
    let bytes = recording();
    let without = |drop: &dyn Fn(&str, u64) -> bool| {
        rewritten(&bytes, &|messages| {
            messages.retain(|m| !drop(&m.channel.topic, m.log_time))
        })
    };
    let same = without(&|_, _| false);
    assert_eq!(verify(&same).unwrap().verdict, Verdict::Verified);

    let no_pid_output = without(&|topic, _| topic == names::PID_OUTPUT);
    let r = verify(&no_pid_output).unwrap();
    assert_eq!(r.verdict, Verdict::Damaged, "{r}");
    assert!(
        r.problems
            .iter()
            .any(|p| p.starts_with("pid: 0 of its 3000 steps")),
        "{:?}",
        r.problems
    );

    // One precompensator block (input and output) lost in the middle.
    let epoch = Scenario::default().timing.epoch_nanos;
    let t = epoch + 1_499_000_000;
    let lost_block = without(&|topic, log_time| {
        (topic == names::PRECOMPENSATOR_INPUT || topic == names::PRECOMPENSATOR_OUTPUT) && log_time == t
    });
    let r = verify(&lost_block).unwrap();
    assert_eq!(r.verdict, Verdict::Damaged, "{r}");
    assert!(
        r.problems.iter().any(|p| p.contains("gap or a reordering")),
        "{:?}",
        r.problems
    );
    assert!(r.first_mismatch.is_none(), "a gap is not blamed on a controller");
}

#[test]
fn a_tail_cut_verifies_what_is_there_and_exits_3() {
    let bytes = recording();
    let offsets = chunk_offsets(&bytes);
    // Inside the third chunk (a crash while writing it), and inside the summary section.
    let summary_start = mcap::Summary::read(&bytes)
        .unwrap()
        .unwrap()
        .chunk_indexes
        .last()
        .map(|c| (c.chunk_start_offset + c.chunk_length) as usize)
        .unwrap();
    for (cut, verified_to) in [(offsets[2] + 100, 2000), (bytes.len() - 20, 3000)] {
        let r = verify(&bytes[..cut]).unwrap();
        assert_eq!(r.verdict, Verdict::CutShort, "cut at {cut}: {r}");
        assert_eq!(r.exit_code(false), 3);
        assert_eq!(
            (r.verified_to_step, r.total_steps),
            (verified_to, 3000),
            "cut at {cut}"
        );
        assert!(
            r.text()
                .contains(&format!("verified up to step {verified_to} of 3000")),
            "{r}"
        );
    }
    assert!(summary_start < bytes.len());
    // A crash leaves the open chunk's placeholder header (length !0): still a tail cut.
    let mut crashed = bytes[..offsets[2] + 100].to_vec();
    crashed[offsets[2] + 1..offsets[2] + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    assert_eq!(verify(&crashed).unwrap().verdict, Verdict::CutShort);
}

#[test]
fn the_binary_exits_0_1_and_3_by_verdict() {
    let dir = common::scratch("verdicts", "damaged");
    let bytes = recording();
    let second = chunk_offsets(&bytes)[1];
    let mut damaged = bytes.clone();
    damaged[second + 200] ^= 0x10;
    let cut = bytes[..second + 100].to_vec();
    for (name, data, code) in [
        ("whole", bytes.clone(), 0),
        ("damaged", damaged, 1),
        ("cut", cut, 3),
    ] {
        let path = dir.join(format!("{name}.mcap"));
        std::fs::write(&path, data).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
            .arg(&path)
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(code),
            "{name}: {}",
            String::from_utf8_lossy(&o.stdout)
        );
        assert!(o.stderr.is_empty(), "{}", String::from_utf8_lossy(&o.stderr));
        let json = Command::new(env!("CARGO_BIN_EXE_mm-replay"))
            .arg(&path)
            .arg("--json")
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
        let expected =
            ["verified", "damaged", "cut_short"][[0, 1, 3].iter().position(|&c| c == code).unwrap()];
        assert_eq!(v["verdict"], expected);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// mm-analyze reads the same file-level evidence (the walk, the summary, the data section
/// CRC): what replay calls damaged or cut short at the file level, analysis does too, and its
/// exit code says so (0 whole, 1 damaged, 3 cut short). It cannot see a controller mismatch,
/// so that case is replay's alone.
#[test]
fn mm_analyze_judges_the_file_as_replay_does() {
    use mm::analysis::stream::metrics_of_bytes;
    let path = Path::new("test.mcap");
    let bytes = recording();
    let analyse = |b: &[u8]| metrics_of_bytes(b, path).map(|m| (m.exit_code(), m));
    let (code, m) = analyse(&bytes).unwrap();
    assert_eq!(code, 0, "{:?} {:?}", m.truncated, m.damaged);
    let offsets = chunk_offsets(&bytes);
    // A chunk opcode turned into DATA_END, FOOTER or an unknown one.
    for op in [mcap::records::op::DATA_END, mcap::records::op::FOOTER, 0x42] {
        let mut damaged = bytes.clone();
        damaged[offsets[1]] = op;
        if let Ok((code, m)) = analyse(&damaged) {
            assert_eq!(code, 1, "opcode {op:#x}: {:?} {:?}", m.truncated, m.damaged);
            assert!(m.arm_steps < 3000, "opcode {op:#x}: {} steps", m.arm_steps);
        }
    }
    // Swapped chunks: the chunk index disagrees with the walk.
    let (code, m) = analyse(&first_chunks_swapped(&bytes)).unwrap();
    assert_eq!(code, 1, "{:?}", m.damaged);
    assert!(m.damaged.iter().any(|d| d.contains("chunk")), "{:?}", m.damaged);
    // Tail cuts: inside the third chunk, inside the summary.
    for cut in [offsets[2] + 100, bytes.len() - 20] {
        let (code, m) = analyse(&bytes[..cut]).unwrap();
        assert_eq!(code, 3, "cut at {cut}: {:?}", m.damaged);
        assert!(m.damaged.is_empty() && m.truncated.is_some());
    }
    // Single bit flips anywhere: never judged whole, and judged as replay judges the file
    // wherever replay's verdict is about the file rather than a controller output.
    let mut agreed = 0;
    for (at, damaged) in bit_flips(&bytes, 0x9e37_79b9_7f4a_7c15, 150) {
        let Ok((code, m)) = analyse(&damaged) else {
            continue;
        };
        assert_ne!(code, 0, "a flip at byte {at} passed as whole: {m:?}");
        if let Ok(r) = verify(&damaged) {
            if r.verdict == Verdict::CutShort {
                assert_eq!(code, 3, "flip at {at}");
            }
            agreed += u32::from(r.exit_code(false) == code);
        }
    }
    assert!(agreed > 50, "{agreed}");
}

#[test]
fn the_analyze_binary_exits_0_1_and_3_and_says_why() {
    let dir = common::scratch("verdicts", "analyze");
    let bytes = recording();
    let swapped = first_chunks_swapped(&bytes);
    let cut = bytes[..chunk_offsets(&bytes)[1] + 100].to_vec();
    for (name, data, code, note) in [
        ("whole", bytes.clone(), 0, None),
        ("swapped", swapped, 1, Some("damaged: ")),
        ("cut", cut, 3, Some("file cut short: ")),
    ] {
        let path = dir.join(format!("{name}.mcap"));
        std::fs::write(&path, data).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_mm-analyze"))
            .arg(&path)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert_eq!(o.status.code(), Some(code), "{name}: {stdout}");
        assert!(o.stderr.is_empty(), "{}", String::from_utf8_lossy(&o.stderr));
        match note {
            Some(n) => assert!(stdout.contains(n), "{name}: {stdout}"),
            None => assert!(
                !stdout.contains("damaged") && !stdout.contains("cut short"),
                "{stdout}"
            ),
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A zstd chunk relabelled `lz4` (mm reads both, issue 23), one relabelled with a compression
/// no reader knows, and a first chunk claiming 1 GiB are each named for what they are, not
/// reported as a missing run header.
#[test]
fn a_mislabelled_chunk_an_unknown_compression_and_a_gigabyte_record_are_named_for_what_they_are() {
    let bytes = recording();
    let first = chunk_offsets(&bytes)[0];
    // The chunk's compression string sits after opcode, length, two times, size and CRC.
    let at = first + 1 + 8 + 8 + 8 + 8 + 4;
    assert_eq!(&bytes[at..at + 8], b"\x04\0\0\0zstd");
    let length = u64::from_le_bytes(bytes[first + 1..first + 9].try_into().unwrap());
    let relabelled = |name: &[u8; 3]| {
        let mut out = bytes[..first + 1].to_vec();
        out.extend_from_slice(&(length - 1).to_le_bytes());
        out.extend_from_slice(&bytes[first + 9..at]);
        out.extend_from_slice(b"\x03\0\0\0");
        out.extend_from_slice(name);
        out.extend_from_slice(&bytes[at + 8..]);
        out
    };
    let lz4 = relabelled(b"lz4");
    let err = verify(&lz4).unwrap_err().to_string();
    assert!(
        err.contains(&format!("the chunk at byte {first} is corrupt: lz4: ")),
        "{err}"
    );
    let bz2 = relabelled(b"bz2");
    let err = verify(&bz2).unwrap_err().to_string();
    assert!(
        err.contains(&format!(
            "the chunk at byte {first} is corrupt: unsupported compression `bz2`"
        )),
        "{err}"
    );

    let mut huge = bytes.clone();
    huge[first + 1..first + 9].copy_from_slice(&(1u64 << 30).to_le_bytes());
    let err = verify(&huge).unwrap_err().to_string();
    assert!(
        err.contains(&format!("the record at byte {first} claims 1073741824 bytes")),
        "{err}"
    );
    for e in [&lz4, &bz2, &huge] {
        let err = verify(e).unwrap_err().to_string();
        assert!(!err.contains("missing"), "{err}");
    }
}
