//! `mm-evolve` config TOML: parsed and validated, or one error; never a panic.
#![no_main]

use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let path = Path::new("fuzz.toml");
    if let Ok(config) = mm::evolve::config::EvolveConfig::parse(text, path) {
        let _ = config.validate(path);
    }
});
