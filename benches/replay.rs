//! Verification throughput against a bare read of the same file: `mcap::MessageStream` plus a
//! protobuf decode of every mm.v1 message (the floor any verifier pays).

use std::hint::black_box;
use std::io::Cursor;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mm::record::names;
use mm::scenario::LoadedScenario;
use prost::Message;

fn bare_read(bytes: &[u8]) -> usize {
    let mut decoded = 0;
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        let d = &m.data[..];
        let ok = match m.channel.topic.as_str() {
            names::PRECOMPENSATOR_INPUT => mm::wire::PrecompensatorInput::decode(d).is_ok(),
            names::PRECOMPENSATOR_OUTPUT => mm::wire::PrecompensatorOutput::decode(d).is_ok(),
            names::PID_INPUT => mm::wire::PidInput::decode(d).is_ok(),
            names::PID_OUTPUT => mm::wire::PidOutput::decode(d).is_ok(),
            names::NETWORK_INPUT => mm::wire::NetworkInput::decode(d).is_ok(),
            names::NETWORK_OUTPUT => mm::wire::NetworkOutput::decode(d).is_ok(),
            names::PLATFORM_INPUT => mm::wire::PlatformControlInput::decode(d).is_ok(),
            names::PLATFORM_OUTPUT => mm::wire::PlatformControlOutput::decode(d).is_ok(),
            names::PLANT => mm::wire::PlantState::decode(d).is_ok(),
            names::SNAPSHOT => mm::wire::Snapshot::decode(d).is_ok(),
            _ => true,
        };
        decoded += ok as usize;
    }
    decoded
}

fn replay(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    let bytes = out.into_inner();
    let messages = mcap::Summary::read(&bytes)
        .unwrap()
        .unwrap()
        .stats
        .unwrap()
        .message_count;
    let mut group = c.benchmark_group("replay_default_recording");
    group.sample_size(20);
    group.throughput(Throughput::Elements(messages));
    group.bench_function("bare_message_stream_and_decode", |b| {
        b.iter(|| black_box(bare_read(&bytes)))
    });
    group.bench_function("verify", |b| {
        b.iter(|| {
            let r = mm::replay::verify_bytes(&bytes, Path::new("bench.mcap"), &Default::default()).unwrap();
            assert!(!r.diverged());
            black_box(r)
        })
    });
    group.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
