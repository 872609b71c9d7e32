//! Verification throughput against a bare read of the same file: `mcap::MessageStream` plus a
//! protobuf decode of every mm.v1 message (the floor any verifier pays).

use std::hint::black_box;
use std::io::Cursor;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

mod common;
use common::bare_read;
use mm::scenario::LoadedScenario;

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
    for threads in [1, 2] {
        group.bench_function(format!("verify_{threads}_threads"), |b| {
            b.iter(|| black_box(verify(&bytes, threads)))
        });
    }
    group.finish();
    // Issue 23: two threads against one on a 200 s recording.
    let mut long = loaded.clone();
    long.scenario.timing.duration_s = 200.0;
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&long, &mut out, None).ok().unwrap();
    let bytes = out.into_inner();
    let mut group = c.benchmark_group("replay_200s_recording");
    group.sample_size(10);
    for threads in [1, 2] {
        group.bench_function(format!("verify_{threads}_threads"), |b| {
            b.iter(|| black_box(verify(&bytes, threads)))
        });
    }
    group.finish();
}

/// A verification of the recording in memory on `threads` threads.
fn verify(bytes: &[u8], threads: usize) -> mm::replay::ReplayReport {
    let options = mm::replay::ReplayOptions {
        threads,
        ..Default::default()
    };
    let r = mm::replay::verify_bytes(bytes, Path::new("bench.mcap"), &options).unwrap();
    assert!(!r.diverged());
    r
}

criterion_group!(benches, replay);
criterion_main!(benches);
