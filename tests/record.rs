//! Recordings: pinned bytes, self-containment, what every channel holds, crash safety.

mod common;

use std::io::{Cursor, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::Command;

use mm::record::names;
use mm::scenario::{LoadedScenario, RuleOverrides, Scenario};
use prost::Message;
use sha2::{Digest, Sha256};

fn loaded(s: Scenario) -> LoadedScenario {
    LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap()
}

fn record(s: Scenario) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded(s), &mut out, None).ok().unwrap();
    out.into_inner()
}

fn short() -> Scenario {
    let mut s = Scenario::default();
    s.timing.duration_s = 3.0;
    s
}

fn messages(bytes: &[u8]) -> Vec<mcap::Message<'_>> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect()
}

fn on<'a>(all: &'a [mcap::Message<'a>], topic: &str) -> Vec<&'a mcap::Message<'a>> {
    all.iter().filter(|m| m.channel.topic == topic).collect()
}

#[test]
fn same_scenario_same_bytes() {
    let a = record(Scenario::default());
    let b = record(Scenario::default());
    assert_eq!(Sha256::digest(&a), Sha256::digest(&b));
    assert!(a.len() < 20_000_000, "default recording is {} bytes", a.len());
    // A different rule base gives a different file.
    let mut other = Scenario::default();
    other.precompensator.enabled = false;
    assert_ne!(Sha256::digest(&a), Sha256::digest(record(other)));
}

/// The sweep's way of recording (the writer on the simulation's thread) writes the same bytes as
/// `mm-record`'s (the writer on its own thread); without compression, other bytes with the same
/// messages, so the same metrics to the last bit.
#[test]
fn the_writer_inline_writes_the_same_file_and_uncompressed_the_same_messages() {
    let l = loaded(short());
    let threaded = record(short());
    let mut inline = Cursor::new(Vec::new());
    let (summary, count) = mm::record::record_inline_to(&l, &mut inline, true, None)
        .ok()
        .unwrap();
    assert_eq!(Sha256::digest(inline.get_ref()), Sha256::digest(&threaded));
    assert_eq!(count as usize, messages(&threaded).len());
    assert_eq!(summary.arm_steps, 3000);
    let mut plain = Cursor::new(Vec::new());
    mm::record::record_inline_to(&l, &mut plain, false, None)
        .ok()
        .unwrap();
    let plain = plain.into_inner();
    assert_ne!(plain, threaded);
    let (a, b) = (messages(&plain), messages(&threaded));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            (x.log_time, &x.channel.topic, &x.data),
            (y.log_time, &y.channel.topic, &y.data)
        );
    }
    let path = Path::new("x.mcap");
    let mut m_plain = mm::analysis::stream::metrics_of_bytes(&plain, path).unwrap();
    let m_threaded = mm::analysis::stream::metrics_of_bytes(&threaded, path).unwrap();
    m_plain.file = m_threaded.file.clone();
    assert_eq!(m_plain, m_threaded);
}

#[test]
fn summary_statistics_and_indexes_describe_the_file() {
    let bytes = record(short());
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    let all = messages(&bytes);
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, all.len() as u64);
    for (id, count) in &stats.channel_message_counts {
        let topic = &summary.channels[id].topic;
        assert_eq!(*count, on(&all, topic).len() as u64, "{topic}");
    }
    assert_eq!(stats.attachment_count, 3);
    assert_eq!(stats.metadata_count, 3);
    // log_time = epoch + simulation time, never 0, in write order.
    let epoch = Scenario::default().timing.epoch_nanos;
    assert_eq!(stats.message_start_time, epoch);
    assert_eq!(stats.message_end_time, epoch + 3_000_000_000);
    assert!(
        all.windows(2).all(|w| w[0].log_time <= w[1].log_time),
        "write order is log_time order"
    );
    // Chunks hold at most one second of simulated time, zstd-compressed.
    assert!(summary.chunk_indexes.len() >= 3);
    for c in &summary.chunk_indexes {
        assert_eq!(c.compression, "zstd");
        assert!(
            c.message_end_time - c.message_start_time <= 1_000_000_000,
            "{c:?}"
        );
    }
    // Every schema is protobuf with a FileDescriptorSet, named by its full name.
    let mut names: Vec<&str> = summary.schemas.values().map(|s| s.name.as_str()).collect();
    names.sort();
    assert!(
        names.contains(&"mm.v1.PlantState") && names.contains(&"foxglove.FrameTransforms"),
        "{names:?}"
    );
    for s in summary.schemas.values() {
        assert_eq!(s.encoding, "protobuf");
        let fds = prost_types::FileDescriptorSet::decode(&s.data[..]).unwrap();
        let package = s.name.rsplit_once('.').unwrap().0;
        assert!(
            fds.file.iter().any(|f| f.package() == package),
            "{} not described",
            s.name
        );
    }
}

#[test]
fn the_file_carries_its_scenario_rule_bases_and_program() {
    let bytes = record(short());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let attachment = |name: &str| {
        let index = summary
            .attachment_indexes
            .iter()
            .find(|a| a.name == name)
            .unwrap();
        mcap::read::attachment(&bytes, index).unwrap().data.into_owned()
    };
    let scenario = String::from_utf8(attachment(names::ATTACH_SCENARIO)).unwrap();
    assert_eq!(
        mm::scenario::parse_scenario(&scenario, Path::new("x")).unwrap(),
        short()
    );
    assert_eq!(
        String::from_utf8(attachment(names::ATTACH_PRECOMPENSATOR)).unwrap(),
        mm::scenario::DEFAULT_PRECOMPENSATOR_FCL
    );
    assert_eq!(
        String::from_utf8(attachment(names::ATTACH_PLATFORM)).unwrap(),
        mm::scenario::DEFAULT_PLATFORM_FCL
    );
    let metadata = |name: &str| {
        let index = summary.metadata_indexes.iter().find(|m| m.name == name).unwrap();
        mcap::read::metadata(&bytes, index).unwrap().metadata
    };
    assert_eq!(metadata(names::META_SCENARIO)["toml"], scenario);
    assert_eq!(
        metadata(names::META_RULES)["platform"],
        mm::scenario::DEFAULT_PLATFORM_FCL
    );
    assert_eq!(
        metadata(names::META_BUILD)["program"],
        mm::record::program_version()
    );
    let header = mm::wire::RunHeader::decode(&on(&messages(&bytes), names::RUN)[0].data[..]).unwrap();
    assert_eq!(header.format_version, mm::record::FORMAT_VERSION);
    assert_eq!(header.arm_steps, 3000);
}

/// The recorded inputs are enough to recompute the recorded outputs, bit for bit: the
/// precompensators and PIDs rebuilt from the stored rule base replay every arm step.
#[test]
fn recorded_joint_inputs_reproduce_recorded_outputs() {
    let bytes = record(short());
    let all = messages(&bytes);
    let l = loaded(short());
    let dynamics = mm::model::ArmDynamics::new(l.scenario.arm.clone());
    let inertia = dynamics.constant_inertia_kgm2();
    let mut pre: Vec<_> = (0..3)
        .map(|j| {
            mm::control::Precompensator::new(
                l.precompensator_rules.engine.clone(),
                &l.scenario.precompensator,
                j,
            )
        })
        .collect();
    let holding = dynamics.gravity_nm(&mm::sim::initial_state(&l).0.q_rad);
    let mut pid: Vec<_> = (0..3)
        .map(|j| {
            let g = mm::control::PidGains::pole_placement(inertia[j], 20.0, 3.0);
            let mut p =
                mm::control::Pid::new(g, l.scenario.pid.torque_limit_nm[j], l.scenario.pid.anti_windup);
            p.state.integral_rad_s = holding[j] / g.ki_nm_per_rad_s;
            p
        })
        .collect();
    let (pi, po) = (
        on(&all, names::PRECOMPENSATOR_INPUT),
        on(&all, names::PRECOMPENSATOR_OUTPUT),
    );
    let (qi, qo) = (on(&all, names::PID_INPUT), on(&all, names::PID_OUTPUT));
    let mut steps = 0;
    for k in 0..pi.len() {
        let i = mm::wire::PrecompensatorInput::decode(&pi[k].data[..]).unwrap();
        let o = mm::wire::PrecompensatorOutput::decode(&po[k].data[..]).unwrap();
        let a = mm::wire::PidInput::decode(&qi[k].data[..]).unwrap();
        let b = mm::wire::PidOutput::decode(&qo[k].data[..]).unwrap();
        assert_eq!(i.first_step, steps);
        for n in 0..(i.steps as usize * 3) {
            let out = pre[n % 3].step(&mm::control::PrecompensatorInput {
                desired_rad: i.desired_rad[n],
                measured_rad: i.measured_rad[n],
            });
            assert_eq!(out.corrected_rad.to_bits(), o.corrected_rad[n].to_bits());
            assert_eq!(out.delta_error_rad.to_bits(), o.delta_error_rad[n].to_bits());
            let t = pid[n % 3].step(&mm::control::PidInput {
                error_rad: a.error_rad[n],
                error_rate_rad_per_s: a.error_rate_rad_per_s[n],
                dt_s: a.dt_s,
            });
            assert_eq!(t.torque_nm.to_bits(), b.torque_nm[n].to_bits());
        }
        steps += i.steps as u64;
    }
    assert_eq!(steps, 3000);
    // The plant: the initial state, then one sample after every step.
    let plant: u32 = on(&all, names::PLANT)
        .iter()
        .map(|m| mm::wire::PlantState::decode(&m.data[..]).unwrap().steps)
        .sum();
    assert_eq!(plant, 3001);
    assert_eq!(on(&all, names::NETWORK_OUTPUT).len(), 150);
    assert_eq!(on(&all, names::SNAPSHOT).len(), 3);
    assert_eq!(on(&all, names::TF).len(), 151);
}

#[test]
fn a_file_cut_short_is_still_readable_up_to_its_last_chunk() {
    let bytes = record(short());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let complete = summary.chunk_indexes.len();
    for cut in [
        bytes.len() / 4,
        bytes.len() / 2,
        bytes.len() * 3 / 4,
        bytes.len() - 100,
    ] {
        let part = &bytes[..cut];
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let mut read = 0;
        for m in mcap::MessageStream::new_with_options(part, options).unwrap() {
            match m {
                Ok(_) => read += 1,
                Err(_) => break,
            }
        }
        let chunks_before = summary
            .chunk_indexes
            .iter()
            .filter(|c| c.chunk_start_offset + c.chunk_length <= cut as u64)
            .count();
        assert!(chunks_before < complete || cut > bytes.len() / 2);
        assert!(read > 0 || chunks_before == 0, "cut at {cut}: nothing readable");
    }
}

/// A writer that fails like a full disk after `limit` bytes.
struct FullDisk {
    inner: Cursor<Vec<u8>>,
    limit: usize,
}

impl Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let room = self.limit.saturating_sub(self.inner.get_ref().len());
        if room == 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "No space left on device",
            ));
        }
        self.inner.write(&buf[..buf.len().min(room)])
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for FullDisk {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn a_full_disk_is_an_error_and_keeps_what_was_written() {
    let full = record(short());
    let mut disk = FullDisk {
        inner: Cursor::new(Vec::new()),
        limit: full.len() / 2,
    };
    let result = mm::record::record_to(&loaded(short()), &mut disk, None);
    match result {
        Err(mm::record::RecordError::Io(e)) => assert_eq!(e.kind(), std::io::ErrorKind::StorageFull),
        other => panic!("expected a storage error, got {:?}", other.map(|r| r.1)),
    }
    let written = disk.inner.into_inner();
    assert_eq!(written.len(), full.len() / 2);
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let survived: Vec<_> = mcap::MessageStream::new_with_options(&written, options)
        .unwrap()
        .map_while(|m| m.ok())
        .collect();
    // Every chunk closed before the disk filled is there, message for message.
    let summary = mcap::Summary::read(&full).unwrap().unwrap();
    let closed_end = summary
        .chunk_indexes
        .iter()
        .filter(|c| c.chunk_start_offset + c.chunk_length <= written.len() as u64)
        .map(|c| c.message_end_time)
        .max()
        .unwrap();
    let expected: Vec<_> = messages(&full)
        .into_iter()
        .filter(|m| m.log_time < closed_end)
        .collect();
    assert!(expected.len() > 500);
    assert!(
        survived.len() >= expected.len(),
        "{} of {} survived",
        survived.len(),
        expected.len()
    );
    for (a, b) in survived.iter().zip(&expected) {
        assert_eq!((a.log_time, &a.data), (b.log_time, &b.data));
    }
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mm-record"))
}

fn scratch(test: &str) -> PathBuf {
    common::scratch("record", test)
}

#[test]
fn existing_output_is_refused_unless_forced() {
    let dir = scratch("exists");
    let out = dir.join("run.mcap");
    std::fs::write(&out, b"precious").unwrap();
    let o = bin().arg("--out").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        err.trim_end(),
        format!(
            "mm-record: {}: --out: exists; pass --force to overwrite it",
            out.display()
        )
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"precious");
    let o = bin().arg("--out").arg(&out).arg("--force").output().unwrap();
    assert!(o.status.success());
    assert!(mcap::Summary::read(&std::fs::read(&out).unwrap())
        .unwrap()
        .is_some());
}

#[test]
fn unwritable_output_and_full_device_are_one_line_errors() {
    let o = bin()
        .arg("--out")
        .arg("/nonexistent/dir/run.mcap")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("mm-record: /nonexistent/dir/run.mcap: "), "{err}");
    if Path::new("/dev/full").exists() {
        let o = bin()
            .arg("--out")
            .arg("/dev/full")
            .arg("--force")
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains("/dev/full") && err.contains("No space left"),
            "{err}"
        );
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn ctrl_c_finishes_the_file_cleanly() {
    let dir = scratch("sigint");
    let scenario = dir.join("long.toml");
    std::fs::write(
        &scenario,
        "[timing]\nduration_s = 3000.0\n[task]\nmove_duration_s = 3000.0\n",
    )
    .unwrap();
    let out = dir.join("long.mcap");
    let child = bin()
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = Command::new("kill")
        .arg("-INT")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(status.success());
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{:?}", o.status);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("interrupted"), "{text}");
    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("finished with a summary");
    let stats = summary.stats.unwrap();
    assert!(stats.message_count > 100);
    assert_eq!(stats.message_count, messages(&bytes).len() as u64);
}

/// The shipped Foxglove layout only names topics the recorder writes and fields their
/// schemas have, so it cannot silently rot when a schema changes.
/// Every topic and `topic.field` a Foxglove layout in `tools/` names exists in the recording,
/// checked against the schemas the file embeds. Returns how many references were checked.
fn check_layout(layout_file: &str, bytes: &[u8]) -> usize {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tools")
            .join(layout_file),
    )
    .unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let schema_of = |topic: &str| {
        summary
            .channels
            .values()
            .find(|c| c.topic == topic)
            .and_then(|c| c.schema.clone())
            .unwrap_or_else(|| panic!("{layout_file} names {topic}, which the recording lacks"))
    };
    let mut checked = 0;
    for (panel, config) in layout["configById"].as_object().unwrap() {
        if let Some(paths) = config["paths"].as_array() {
            for p in paths {
                let value = p["value"].as_str().unwrap();
                let (topic, path) = value.split_once('.').unwrap();
                // `torque_nm[0]`: the field is the name before the index.
                let field = path.split('[').next().unwrap();
                let schema = schema_of(topic);
                let fds = prost_types::FileDescriptorSet::decode(&schema.data[..]).unwrap();
                let message = schema.name.rsplit('.').next().unwrap();
                let fields: Vec<&str> = fds
                    .file
                    .iter()
                    .flat_map(|f| &f.message_type)
                    .filter(|m| m.name() == message)
                    .flat_map(|m| m.field.iter().map(|f| f.name()))
                    .collect();
                assert!(
                    fields.contains(&field),
                    "{panel}: {value}: no field `{field}` in {}",
                    schema.name
                );
                checked += 1;
            }
        }
        if let Some(topics) = config["topics"].as_object() {
            for topic in topics.keys() {
                schema_of(topic);
                checked += 1;
            }
        }
        if let Some(topic) = config["topicPath"].as_str() {
            schema_of(topic);
            checked += 1;
        }
    }
    checked
}

#[test]
fn the_foxglove_layouts_match_their_recordings() {
    let checked = check_layout("foxglove-layout.json", &record(short()));
    assert!(checked >= 15, "checked {checked} references");
    // The evolution layout against a small GA run's recording.
    let file = common::record_small_ga(env!("CARGO_BIN_EXE_mm-evolve"), &scratch("evolution-layout"));
    let checked = check_layout("foxglove-evolution-layout.json", &std::fs::read(&file).unwrap());
    assert!(checked >= 6, "checked {checked} references");
}

#[test]
fn snapshots_survive_the_wire() {
    let loaded = loaded(short());
    let mut sim = mm::sim::Simulation::new(&loaded);
    for _ in 0..1234 {
        sim.step(&mut mm::sim::NoObserver);
    }
    let snap = sim.snapshot();
    let wire = mm::record::wire_snapshot(&snap);
    assert_eq!(mm::record::model_snapshot(&wire), Some(snap));
    let back = mm::wire::Snapshot::decode(&wire.encode_to_vec()[..]).unwrap();
    assert_eq!(mm::record::model_snapshot(&back), Some(snap));
    let first = mm::sim::Simulation::new(&loaded).snapshot();
    assert_eq!(
        mm::record::model_snapshot(&mm::record::wire_snapshot(&first)),
        Some(first)
    );
}

#[test]
fn negative_zstd_levels_reach_zstd_and_decode_to_the_same_messages() {
    // `mcap` takes the level as u32 and gives it to zstd as i32: a fast level must survive
    // that round trip (a wrapped value that zstd read as a huge positive level would be
    // clamped to 22 and make the file smaller, not larger).
    let at = |level: i32| {
        let mut s = short();
        s.recording.zstd_level = level;
        record(s)
    };
    let (fast, one, strong) = (at(-5), at(1), at(9));
    assert!(
        fast.len() > one.len() && one.len() > strong.len(),
        "{} {} {}",
        fast.len(),
        one.len(),
        strong.len()
    );
    let data = |bytes: &[u8]| {
        messages(bytes)
            .iter()
            .map(|m| (m.channel.topic.clone(), m.data.to_vec()))
            .collect::<Vec<_>>()
    };
    assert!(data(&fast) == data(&one) && data(&one) == data(&strong));
    let mut s = short();
    s.recording.zstd_level = -8;
    let e = LoadedScenario::from_scenario(s, "<test>".into(), None, &RuleOverrides::default()).unwrap_err();
    assert!(
        e.to_string()
            .contains("recording.zstd_level: must be -7 to 19, got -8"),
        "{e}"
    );
}
