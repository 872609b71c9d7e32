//! Bit for bit across CPU architectures (ARCHITECTURE.md, "Determinism"): the aarch64 build,
//! run under `qemu-aarch64`, records, replays, evaluates and evolves to the same bytes as this
//! x86-64 build.
//!
//! `tools/cross-build` makes the aarch64 binaries (Debian's `rustc-web` and the arm64 standard
//! library, statically linked: a dynamically linked aarch64 binary hangs at its first thread
//! spawn under Debian 12's qemu 7.2) into `target/aarch64`; `tools/test` runs it and sets
//! `MM_REQUIRE_CROSS=1`, which makes a missing toolchain or emulator a failure, not a skip.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use mm::record::names;
use prost::Message;

const X86_RECORD: &str = env!("CARGO_BIN_EXE_mm-record");
const X86_REPLAY: &str = env!("CARGO_BIN_EXE_mm-replay");
const X86_FUZZY: &str = env!("CARGO_BIN_EXE_mm-fuzzy");
const X86_EVOLVE: &str = env!("CARGO_BIN_EXE_mm-evolve");

/// Longest any one emulated process may run (the slowest, a GA, takes well under a minute).
const EMULATED_TIMEOUT_S: u32 = 600;

/// `e_machine` of an aarch64 ELF file.
const EM_AARCH64: u16 = 183;

/// The aarch64 binaries and the emulator that runs them.
struct Cross {
    bin_dir: PathBuf,
    qemu: PathBuf,
}

impl Cross {
    /// `MM_CROSS_BIN_DIR` (default `target/aarch64/aarch64-unknown-linux-gnu/cross`) and
    /// `qemu-aarch64` on the PATH (or `MM_QEMU_AARCH64`); `None` to skip, a panic when
    /// `MM_REQUIRE_CROSS=1`.
    fn find() -> Option<&'static Cross> {
        static CROSS: OnceLock<Option<Cross>> = OnceLock::new();
        CROSS
            .get_or_init(|| {
                let required = std::env::var("MM_REQUIRE_CROSS").as_deref() == Ok("1");
                let bin_dir = std::env::var_os("MM_CROSS_BIN_DIR").map_or_else(
                    || {
                        Path::new(env!("CARGO_MANIFEST_DIR"))
                            .join("target/aarch64/aarch64-unknown-linux-gnu/cross")
                    },
                    PathBuf::from,
                );
                let qemu = std::env::var_os("MM_QEMU_AARCH64")
                    .map_or_else(|| PathBuf::from("qemu-aarch64"), PathBuf::from);
                let qemu_runs = Command::new(&qemu)
                    .arg("--version")
                    .output()
                    .is_ok_and(|o| o.status.success());
                let missing = if !qemu_runs {
                    Some(format!("{} does not run (Debian's qemu-user)", qemu.display()))
                } else if !bin_dir.join("mm-record").is_file() {
                    Some(format!(
                        "no aarch64 build in {} (tools/cross-build)",
                        bin_dir.display()
                    ))
                } else {
                    None
                };
                match missing {
                    Some(why) if required => panic!("MM_REQUIRE_CROSS=1 but {why}"),
                    Some(why) => {
                        eprintln!("cross-architecture tests skipped: {why}");
                        None
                    }
                    None => Some(Cross { bin_dir, qemu }),
                }
            })
            .as_ref()
    }

    fn binary(&self, name: &str) -> PathBuf {
        self.bin_dir.join(name)
    }

    /// `name` under the emulator, killed after [`EMULATED_TIMEOUT_S`]: an emulated process that
    /// hangs (a dynamically linked build at its first thread spawn) fails the test instead of
    /// holding CI to its limit.
    fn command(&self, name: &str) -> Command {
        let mut command = Command::new("timeout");
        command
            .arg(EMULATED_TIMEOUT_S.to_string())
            .arg(&self.qemu)
            .arg(self.binary(name));
        command
    }
}

fn fixtures() -> PathBuf {
    common::fixtures()
}

fn succeeded(what: &str, output: Output) -> Output {
    assert!(
        output.status.success(),
        "{what}: {}\n{}{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn sha256(bytes: &[u8]) -> String {
    mm::shard::sha256_hex(bytes)
}

/// Where two files that should be equal first differ, as `mm-regress` names it: channel,
/// message, step, joint and field, or the bytes outside messages.
fn first_difference(reference: &Path, reference_bytes: &[u8], other: &[u8]) -> String {
    format!("{:?}", mm::regress::compare(reference, reference_bytes, other))
}

/// One scenario recorded on both architectures.
struct Pair {
    name: String,
    x86: PathBuf,
    aarch64: PathBuf,
}

/// Every golden scenario and the default run, recorded by both builds from `fixtures/`, once
/// per test process.
fn recordings(cross: &Cross) -> &'static [Pair] {
    static PAIRS: OnceLock<Vec<Pair>> = OnceLock::new();
    PAIRS.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cross-arch");
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        let mut scenarios: Vec<Option<String>> = common::fixture_files("scenarios", "toml")
            .iter()
            .map(|p| Some(p.file_stem().unwrap().to_string_lossy().into_owned()))
            .collect();
        scenarios.push(None);
        // Two at a time: the machine's cores, each one emulated process.
        mm::parallel::map(&scenarios, 2, |scenario| {
            let name = scenario.clone().unwrap_or_else(|| "default".into());
            let record = |mut command: Command, file: &Path| {
                command
                    .current_dir(fixtures())
                    .arg("--out")
                    .arg(file)
                    .arg("--force");
                if let Some(s) = scenario {
                    command.arg("--scenario").arg(format!("scenarios/{s}.toml"));
                }
                succeeded(&format!("mm-record {name}"), command.output().unwrap());
            };
            let x86 = out.join(format!("{name}.x86_64.mcap"));
            let aarch64 = out.join(format!("{name}.aarch64.mcap"));
            record(Command::new(X86_RECORD), &x86);
            record(cross.command("mm-record"), &aarch64);
            Pair { name, x86, aarch64 }
        })
    })
}

#[test]
fn the_aarch64_build_is_a_static_aarch64_executable() {
    let Some(cross) = Cross::find() else { return };
    for name in ["mm-record", "mm-replay", "mm-fuzzy", "mm-evolve", "mm-regress"] {
        let bytes = std::fs::read(cross.binary(name)).unwrap();
        assert_eq!(&bytes[..4], b"\x7fELF", "{name}");
        let machine = u16::from_le_bytes([bytes[18], bytes[19]]);
        assert_eq!(machine, EM_AARCH64, "{name} is not an aarch64 executable");
        // A static executable has no program interpreter (PT_INTERP = 3) among its headers.
        let phoff = u64::from_le_bytes(bytes[32..40].try_into().unwrap()) as usize;
        let phentsize = u16::from_le_bytes([bytes[54], bytes[55]]) as usize;
        let phnum = u16::from_le_bytes([bytes[56], bytes[57]]) as usize;
        let interpreters = (0..phnum)
            .filter(|i| {
                let at = phoff + i * phentsize;
                u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) == 3
            })
            .count();
        assert_eq!(interpreters, 0, "{name} is dynamically linked");
    }
    // The emulator really runs it: the version it prints is this build's.
    let version = succeeded(
        "mm-record --version",
        cross.command("mm-record").arg("--version").output().unwrap(),
    );
    let native = succeeded(
        "mm-record --version",
        Command::new(X86_RECORD).arg("--version").output().unwrap(),
    );
    assert_eq!(version.stdout, native.stdout);
}

#[test]
fn every_golden_scenario_records_to_the_same_bytes_on_aarch64() {
    let Some(cross) = Cross::find() else { return };
    let mut differences = Vec::new();
    for pair in recordings(cross) {
        let x86 = std::fs::read(&pair.x86).unwrap();
        let aarch64 = std::fs::read(&pair.aarch64).unwrap();
        eprintln!(
            "{:<24} x86_64 {}  aarch64 {}  {} bytes",
            pair.name,
            sha256(&x86),
            sha256(&aarch64),
            aarch64.len()
        );
        if x86 != aarch64 {
            differences.push(format!(
                "{}: aarch64 differs from x86_64: {}",
                pair.name,
                first_difference(&pair.x86, &x86, &aarch64)
            ));
        }
    }
    assert!(differences.is_empty(), "{}", differences.join("\n"));
    assert_eq!(
        recordings(cross).len(),
        14,
        "13 golden scenarios and the default run"
    );
}

#[test]
fn the_aarch64_build_passes_the_golden_regression_suite() {
    // The golden files were made on x86-64; mm-regress on aarch64 re-records every scenario and
    // compares it with them as a user's CI on an arm machine would (the recordings above name
    // their rule bases by the path given on the command line, `scenarios/../rulebases/...`,
    // which mm-regress normalises, so the bytes are compared there and the goldens here).
    let Some(cross) = Cross::find() else { return };
    let output = cross
        .command("mm-regress")
        .current_dir(fixtures().parent().unwrap())
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "mm-regress on aarch64:\n{text}");
    assert!(
        text.contains("13 scenarios: 13 passed, 0 regressed, 0 errors"),
        "{text}"
    );
}

/// `mm-replay`'s last line and exit code for a recording.
fn replay(mut command: Command, file: &Path, resim: bool) -> (Option<i32>, String) {
    command.arg(file);
    if resim {
        command.arg("--resim");
    }
    let output = command.output().unwrap();
    let text =
        String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr);
    (output.status.code(), text)
}

#[test]
fn recordings_verify_across_architectures_including_resimulation() {
    let Some(cross) = Cross::find() else { return };
    let pairs = recordings(cross);
    let failures: Vec<String> = mm::parallel::map(pairs, 2, |pair| {
        let mut failures = Vec::new();
        let runs = [
            (
                "x86_64 mm-replay --resim of the aarch64 file",
                Command::new(X86_REPLAY),
                &pair.aarch64,
            ),
            (
                "aarch64 mm-replay --resim of the x86_64 file",
                cross.command("mm-replay"),
                &pair.x86,
            ),
        ];
        for (what, command, file) in runs {
            let (code, text) = replay(command, file, true);
            // Exit 0 only when every controller output and every plant state matched.
            if code != Some(0) || !text.contains("verified") {
                failures.push(format!("{}: {what}: exit {code:?}\n{text}", pair.name));
            }
        }
        failures
    })
    .into_iter()
    .flatten()
    .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn a_changed_recording_does_not_verify_under_the_emulator() {
    // The cross-replay above is only worth something if the aarch64 verifier can say no: one
    // precompensator output one ULP up, and it names that step and field.
    let Some(cross) = Cross::find() else { return };
    let pair = recordings(cross)
        .iter()
        .find(|p| p.name == "chapter-short")
        .unwrap();
    let bytes = std::fs::read(&pair.x86).unwrap();
    let mut seen = 0;
    let changed = common::rewrite_messages(&bytes, mm::format::pinned_write_options(3), &mut |messages| {
        for m in messages
            .iter_mut()
            .filter(|m| m.channel.topic == names::PRECOMPENSATOR_OUTPUT)
        {
            seen += 1;
            if seen == 300 {
                let mut output = mm::wire::PrecompensatorOutput::decode(&m.data[..]).unwrap();
                output.corrected_rad[1] = f64::from_bits(output.corrected_rad[1].to_bits() + 1);
                m.data = output.encode_to_vec().into();
            }
        }
    });
    let file = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cross-arch-changed.mcap");
    std::fs::write(&file, changed).unwrap();
    let (code, text) = replay(cross.command("mm-replay"), &file, false);
    assert_eq!(code, Some(1), "a changed output verified:\n{text}");
    assert!(
        text.contains("divergence: precompensator on /arm/precompensator/output"),
        "{text}"
    );
    // corrected_rad[1] is the second joint; reports count joints from 1.
    assert!(text.contains("corrected_rad[joint 2]"), "{text}");
}

#[path = "common/mod.rs"]
mod common;

/// A grid over each input's universe and 10 % beyond it on both sides (saturation), in the
/// points format `mm-fuzzy eval` reads.
fn dense_grid(rules: &Path, per_axis: usize) -> String {
    let block = mm::fuzzy::fcl::read(rules).unwrap();
    let names: Vec<&str> = block.inputs.iter().map(|i| i.name.as_str()).collect();
    let axes: Vec<Vec<f64>> = block
        .inputs
        .iter()
        .map(|input| {
            let (lo, hi) = input.universe();
            let margin = 0.1 * (hi - lo);
            (0..per_axis)
                .map(|k| lo - margin + (hi - lo + 2.0 * margin) * k as f64 / (per_axis - 1) as f64)
                .collect()
        })
        .collect();
    let mut text = names.join(" ") + "\n";
    let mut index = vec![0usize; axes.len()];
    'points: loop {
        let row: Vec<String> = index
            .iter()
            .zip(&axes)
            .map(|(&k, axis)| format!("{:?}", axis[k]))
            .collect();
        text += &(row.join(" ") + "\n");
        for d in (0..axes.len()).rev() {
            index[d] += 1;
            if index[d] < axes[d].len() {
                continue 'points;
            }
            index[d] = 0;
        }
        break;
    }
    text
}

#[test]
fn fuzzy_evaluation_prints_the_same_bytes_on_a_dense_grid() {
    let Some(cross) = Cross::find() else { return };
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cross-arch-fuzzy");
    std::fs::create_dir_all(&dir).unwrap();
    let rule_bases = common::fixture_files("rulebases", "fcl");
    assert!(rule_bases.len() >= 5, "the shipped rule bases");
    for rules in &rule_bases {
        let name = rules.file_stem().unwrap().to_string_lossy().into_owned();
        let points = dir.join(format!("{name}.points"));
        let grid = dense_grid(rules, 121);
        std::fs::File::create(&points)
            .unwrap()
            .write_all(grid.as_bytes())
            .unwrap();
        let eval = |mut command: Command| {
            command.arg("eval").arg(rules).arg("--points").arg(&points);
            succeeded(&format!("mm-fuzzy eval {name}"), command.output().unwrap()).stdout
        };
        let x86 = eval(Command::new(X86_FUZZY));
        let aarch64 = eval(cross.command("mm-fuzzy"));
        assert_eq!(
            x86.iter().filter(|&&b| b == b'\n').count(),
            grid.lines().count(),
            "{name}: one row per point"
        );
        if x86 != aarch64 {
            let (x, a) = (String::from_utf8_lossy(&x86), String::from_utf8_lossy(&aarch64));
            let (line, (x_line, a_line)) = x
                .lines()
                .zip(a.lines())
                .enumerate()
                .find(|(_, (x, a))| x != a)
                .unwrap_or((0, ("", "")));
            panic!("{name}: row {line} differs:\n  x86_64  {x_line}\n  aarch64 {a_line}");
        }
    }
}

#[test]
fn a_short_ga_writes_the_same_rule_base_and_recording() {
    let Some(cross) = Cross::find() else { return };
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cross-arch-ga");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("short.toml"),
        "[ga]\npopulation = 6\ngenerations = 3\n[[ga.fitness.trajectories]]\nkind = \"move\"\n\
         offset_rad = [0.1, -0.2, 0.15]\nmove_s = 0.3\nhold_s = 0.1\n",
    )
    .unwrap();
    // Each architecture in its own directory under the same names: the run records its
    // config and output paths.
    let evolve = |mut command: Command, arch: &str| {
        let at = dir.join(arch);
        std::fs::create_dir_all(&at).unwrap();
        std::fs::copy(dir.join("short.toml"), at.join("short.toml")).unwrap();
        command
            .current_dir(&at)
            .args([
                "ga",
                "--config",
                "short.toml",
                "--threads",
                "2",
                "--quiet",
                "--force",
            ])
            .args(["--out", "ga.fcl", "--record", "ga.mcap"]);
        succeeded(&format!("{arch} mm-evolve ga"), command.output().unwrap());
        (
            std::fs::read(at.join("ga.fcl")).unwrap(),
            std::fs::read(at.join("ga.mcap")).unwrap(),
        )
    };
    let (x86_fcl, x86_mcap) = evolve(Command::new(X86_EVOLVE), "x86_64");
    let (arm_fcl, arm_mcap) = evolve(cross.command("mm-evolve"), "aarch64");
    eprintln!(
        "ga.fcl  x86_64 {}  aarch64 {}",
        sha256(&x86_fcl),
        sha256(&arm_fcl)
    );
    eprintln!(
        "ga.mcap x86_64 {}  aarch64 {}",
        sha256(&x86_mcap),
        sha256(&arm_mcap)
    );
    let x86_fcl = String::from_utf8(x86_fcl).unwrap();
    let arm_fcl = String::from_utf8(arm_fcl).unwrap();
    assert_eq!(x86_fcl, arm_fcl, "the evolved rule bases differ");
    if x86_mcap != arm_mcap {
        panic!(
            "the GA recordings differ: {}",
            first_difference(&dir.join("x86_64/ga.mcap"), &x86_mcap, &arm_mcap)
        );
    }
}
