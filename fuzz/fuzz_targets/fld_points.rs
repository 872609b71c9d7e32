//! FLD points through the streaming reader against the shipped platform rule base: rows or
//! one error, never a panic, never a NaN output.
#![no_main]

use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let rules = mm::scenario::LoadedScenario::default_scenario()
        .expect("the default loads")
        .platform_rules;
    let mut out = Vec::new();
    let mut source = data;
    let ok = mm::fuzzy::fld::eval_stream(
        &mut source,
        Path::new("fuzz.txt"),
        &rules.block,
        &rules.engine,
        &mut out,
        &|e| mm::Error::io("<out>", e),
    );
    if ok.is_ok() {
        let text = String::from_utf8(out).expect("numbers are ASCII");
        assert!(!text.contains("NaN"), "{text}");
    }
});
