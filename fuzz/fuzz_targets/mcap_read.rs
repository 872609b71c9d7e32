//! The MCAP read path — chunk walker, summary reader, embedded-scenario loader, verifier,
//! streamed analysis — on
//! any bytes: a report or an error, never a panic, and memory bounded by the walker's caps
//! (tools/fuzz sets libFuzzer's RSS limit).
#![no_main]

use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.mcap");
    let _ = mm::read::load_embedded(std::io::Cursor::new(data), path);
    let _ = mm::replay::verify_bytes(data, path, &mm::replay::ReplayOptions::default());
    let _ = mm::analysis::stream::metrics_of_bytes(data, path);
    let _ = mm::read::scan(&mut std::io::Cursor::new(data), path, &mut |_, _, _| {
        Ok(mm::read::Walk::Continue(()))
    });
});
