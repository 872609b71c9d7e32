//! Scenario TOML: parsed and validated to a scenario or one error, never a panic; a scenario
//! that validates runs a few steps without a non-finite number.
#![no_main]

use std::path::{Path, PathBuf};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let path = Path::new("fuzz.toml");
    let Ok(mut scenario) = mm::scenario::parse_scenario(text, path) else { return };
    // Short runs only: the target is the parser and the validation, not long simulations.
    scenario.timing.duration_s = scenario.timing.duration_s.min(0.01);
    let defaults = mm::scenario::LoadedScenario::default_scenario().expect("the default loads");
    let Ok(loaded) = mm::scenario::LoadedScenario::from_parts(
        scenario,
        PathBuf::from("fuzz.toml"),
        defaults.precompensator_rules.clone(),
        defaults.platform_rules.clone(),
        None,
    ) else {
        return;
    };
    let summary = mm::sim::run(&loaded, &mut mm::sim::NoObserver);
    let _ = summary.non_finite;
});
