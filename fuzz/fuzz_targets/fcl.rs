//! The FCL parser and engine: any text parses to a rule base or an error, never a panic, and a
//! rule base that loads gives finite outputs for finite inputs (ARCHITECTURE.md, "Finite
//! numbers").
#![no_main]

use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let path = Path::new("fuzz.fcl");
    let Ok(block) = mm::fuzzy::fcl::parse(text, path) else { return };
    let Ok(engine) = mm::fuzzy::Engine::new(&block, path) else { return };
    let mut inputs = vec![0.0; block.inputs.len()];
    let mut outputs = vec![0.0; block.outputs.len()];
    for probe in [-1e6, -3.0, -0.5, 0.0, 0.25, 1.0, 7.5, 1e6] {
        for (k, x) in inputs.iter_mut().enumerate() {
            *x = probe * (k as f64 + 1.0);
        }
        engine.eval(&inputs, &mut outputs);
        for y in &outputs {
            assert!(y.is_finite() || y.is_nan() && block.outputs.iter().any(|o| o.default.is_none()),
                "non-finite output {y} for finite inputs {inputs:?}");
        }
    }
    // Written back, it parses again.
    let again = mm::fuzzy::fcl::write(&block);
    mm::fuzzy::fcl::parse(&again, path).expect("what fcl::write writes, fcl::parse reads");
});
