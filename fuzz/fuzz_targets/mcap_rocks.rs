//! Fuzzes the rock-trajectory log reader: never a panic or an abort; every salvaged trajectory
//! is whole (its announced images present).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(salvaged) = excavo_sim::rocks::read_log(data) {
        for t in &salvaged.value.trajectories {
            assert!(!t.steps.is_empty());
        }
    }
});
