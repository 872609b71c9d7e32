//! mm-analyze's work on the default scenario's recording: reading + metrics, and the figures.
//! Also the whole regression suite, recorded and compared.

use std::hint::black_box;
use std::io::Cursor;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use mm::analysis::{self, Recording};
use mm::scenario::LoadedScenario;

fn analyze(c: &mut Criterion) {
    let loaded = LoadedScenario::default_scenario().unwrap();
    let mut out = Cursor::new(Vec::new());
    mm::record::record_to(&loaded, &mut out, None).ok().unwrap();
    let bytes = out.into_inner();
    let path = Path::new("chapter.mcap");
    let dir = std::env::temp_dir().join(format!("mm-bench-plots-{}", std::process::id()));
    let mut group = c.benchmark_group("analyze_default_recording");
    group.sample_size(10);
    group.bench_function("read_and_metrics", |b| {
        b.iter(|| {
            let r = Recording::from_bytes(&bytes, path).unwrap();
            black_box(analysis::metrics(&r))
        })
    });
    let r = Recording::from_bytes(&bytes, path).unwrap();
    let m = analysis::metrics(&r);
    group.bench_function("figures_12_to_21_and_heat_maps", |b| {
        b.iter(|| black_box(analysis::plots::draw_all(&r, &m, &dir).unwrap()))
    });
    // What mm-analyze --plots --csv does: the metrics' passes and the samples' pass, streamed.
    let outputs = analysis::stream::Outputs {
        plots: Some(&dir),
        csv: Some(&dir),
    };
    group.bench_function("streamed_metrics_figures_and_csv", |b| {
        b.iter(|| black_box(analysis::stream::analyze_bytes(&bytes, path, &outputs).unwrap()))
    });
    group.finish();

    let suite = mm::regress::Suite::discover(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenarios"),
        None,
    )
    .unwrap();
    let mut group = c.benchmark_group("regress");
    group.sample_size(10);
    group.bench_function("shipped_suite", |b| {
        b.iter(|| black_box(mm::regress::run(&suite, &Default::default())))
    });
    group.finish();
}

criterion_group!(benches, analyze);
criterion_main!(benches);
