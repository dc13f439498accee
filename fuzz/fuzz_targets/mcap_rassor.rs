//! Fuzzes both RASSOR log readers (2D and 3D) on the same input: never a panic or an abort.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = excavo_sim::regolith::read_log_2d(data);
    let _ = excavo_sim::regolith::read_log_3d(data);
    let _ = excavo_sim::mcap_log::scan(data);
});
