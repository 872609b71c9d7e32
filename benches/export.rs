//! `mm-export` of the default recording against a bare read of it (`mcap::MessageStream`
//! plus a protobuf decode of every mm.v1 message): issue 23 asks for Parquet in at most
//! twice the bare read's time. Also a one-second window, read through the chunk index.
//! And `mm-diff` of the default recording against the same run with the evolved
//! precompensator, against verifying one of them (issue 23 asks for at most twice that).

use std::hint::black_box;
use std::io::Cursor;

use criterion::{criterion_group, criterion_main, Criterion};
use mm::export::{ExportOptions, Format};
use mm::read::window::Window;
use mm::scenario::LoadedScenario;

mod common;

fn export(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    let bytes = out.into_inner();
    let dir = std::env::temp_dir().join(format!("mm-bench-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("default.mcap");
    std::fs::write(&file, &bytes).unwrap();
    let options = |format, window| ExportOptions {
        format,
        out_dir: dir.join("tables"),
        topics: None,
        window,
        force: true,
    };
    let mut group = c.benchmark_group("export_default_recording");
    group.sample_size(20);
    group.bench_function("bare_message_stream_and_decode", |b| {
        b.iter(|| black_box(common::bare_read(&bytes)))
    });
    for (name, format, window) in [
        ("parquet", Format::Parquet, Window::WHOLE),
        ("csv", Format::Csv, Window::WHOLE),
        ("ros2", Format::Ros2, Window::WHOLE),
        (
            "parquet_window_1s",
            Format::Parquet,
            Window {
                start_s: Some(10.0),
                end_s: Some(11.0),
            },
        ),
    ] {
        let o = options(format, window);
        group.bench_function(name, |b| {
            b.iter(|| black_box(mm::export::export_file(&file, &o).unwrap()))
        });
    }
    group.finish();

    let rules = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/rulebases/precompensator-evolved.fcl");
    let evolved = LoadedScenario::from_scenario(
        loaded.scenario.clone(),
        "<default>".into(),
        None,
        &mm::scenario::RuleOverrides {
            precompensator: Some(rules),
            platform: None,
        },
    )
    .unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&evolved, &mut out, None).ok().unwrap();
    let b = dir.join("evolved.mcap");
    std::fs::write(&b, out.into_inner()).unwrap();
    let mut group = c.benchmark_group("diff_default_recordings");
    group.sample_size(20);
    for threads in [1, 0] {
        let options = mm::replay::ReplayOptions {
            threads,
            ..Default::default()
        };
        let name = if threads == 1 {
            "verify_one_1_thread"
        } else {
            "verify_one_all_threads"
        };
        group.bench_function(name, |bench| {
            bench.iter(|| black_box(mm::replay::verify_file(&file, &options).unwrap()))
        });
    }
    let options = mm::diff::DiffOptions::default();
    group.bench_function("diff_two", |bench| {
        bench.iter(|| black_box(mm::diff::diff_files(&file, &b, &options).unwrap()))
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, export);
criterion_main!(benches);
