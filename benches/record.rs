//! Recording costs: the default scenario with and without recording (the ratio is the
//! target), and the recorder's message throughput with the project's own messages.

use std::hint::black_box;
use std::io::Cursor;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mm::scenario::LoadedScenario;
use prost::Message;

fn scenario_with_and_without_recording(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut group = c.benchmark_group("default_scenario");
    group.sample_size(20);
    group.bench_function("run_without_recording", |b| {
        b.iter(|| black_box(mm::sim::run(&loaded, &mut mm::sim::NoObserver)))
    });
    group.bench_function("run_with_recording_to_memory", |b| {
        b.iter(|| {
            let out = Cursor::new(Vec::with_capacity(16 << 20));
            black_box(mm::record::record_to(&loaded, out, None).ok().unwrap())
        })
    });
    group.finish();
}

fn recorder_throughput(c: &mut Criterion) {
    // The coordinator's output message (≈ 130 bytes encoded), written as the recorder writes
    // every message: protobuf encode, then the pinned MCAP writer with zstd, one thread.
    let scenario = mm::scenario::Scenario::default();
    let message = mm::wire::NetworkOutput {
        step: 12_340,
        weights: vec![1.000_000_1, 1.000_3, 0.999_6, 1.000_9, 1.000_8],
        arm_q_rad: vec![0.000_1, -0.52, 1.07],
        arm_heading_world_rad: 0.785,
        b_x_m: 2.5,
        b_y_m: 2.5,
        initial_error_m: 5.6e-3,
        final_error_m: 8.1e-8,
        iterations: 1,
        accepted: 1,
    };
    let n = 100_000u64;
    let mut group = c.benchmark_group("recorder");
    group.sample_size(10);
    group.throughput(Throughput::Elements(n));
    group.bench_function("network_output_messages", |b| {
        b.iter(|| {
            let mut w = mm::record::write_options(&scenario)
                .create(Cursor::new(Vec::with_capacity(32 << 20)))
                .unwrap();
            let schema = w
                .add_schema("mm.v1.NetworkOutput", "protobuf", mm::record::DESCRIPTOR_SET)
                .unwrap();
            let ch = w
                .add_channel(schema, "/coordinator/nln/output", "protobuf", &Default::default())
                .unwrap();
            let mut m = message.clone();
            for k in 0..n {
                m.step = k;
                m.b_x_m = 2.5 + k as f64 * 1e-5;
                let data = m.encode_to_vec();
                let t = 1_704_067_200_000_000_000 + k * 20_000_000;
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: k as u32,
                        log_time: t,
                        publish_time: t,
                    },
                    &data,
                )
                .unwrap();
            }
            w.finish().unwrap();
        })
    });
    group.finish();
}

/// The recorder against the bare `mcap::Writer` on the same messages: every message of the
/// default recording (one per controller step), written in order by one `mcap::Writer` with
/// the same options (zstd level, chunk size) and the chunk closed at the same simulated
/// seconds, on one thread. The recorder's cost is its run minus the bare run
/// (`default_scenario/*`); `README.md` sets the two side by side.
fn bare_writer_on_the_recorders_messages(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    let bytes = out.into_inner();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let messages: Vec<(mcap::records::MessageHeader, Vec<u8>)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let header = mcap::records::MessageHeader {
                channel_id: m.channel.id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            };
            (header, m.data.to_vec())
        })
        .collect();
    let scenario = &loaded.scenario;
    let epoch = scenario.timing.epoch_nanos;
    let chunk_period = scenario.recording.chunk_period_nanos;
    let mut group = c.benchmark_group("same_messages");
    group.sample_size(20);
    group.throughput(Throughput::Elements(messages.len() as u64));
    group.bench_function("bare_mcap_writer", |b| {
        b.iter(|| {
            let mut w = mm::record::write_options(scenario)
                .create(Cursor::new(Vec::with_capacity(16 << 20)))
                .unwrap();
            for channel in summary.channels.values() {
                let schema = channel.schema.as_ref().unwrap();
                let id = w
                    .add_schema(&schema.name, &schema.encoding, &schema.data)
                    .unwrap();
                w.add_channel(id, &channel.topic, &channel.message_encoding, &channel.metadata)
                    .unwrap();
            }
            let mut next_chunk = epoch + chunk_period;
            for (header, data) in &messages {
                if header.log_time > next_chunk {
                    w.flush().unwrap();
                    next_chunk += chunk_period;
                }
                w.write_to_known_channel(header, data).unwrap();
            }
            black_box(w.finish().unwrap());
        })
    });
    group.finish();
}

criterion_group!(
    benches,
    scenario_with_and_without_recording,
    recorder_throughput,
    bare_writer_on_the_recorders_messages
);
criterion_main!(benches);
