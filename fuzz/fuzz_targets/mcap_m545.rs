//! Fuzzes the M545 log reader: never a panic or an abort, and whatever is salvaged is what a
//! strict read returns when it reports no damage.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(salvaged) = excavo_sim::hydraulic::read_log_salvage(data) {
        let whole = salvaged.damage.is_none();
        let strict = excavo_sim::hydraulic::read_log(data);
        assert_eq!(whole, strict.is_ok());
        if let Ok(log) = strict {
            assert_eq!(log.samples, salvaged.value.samples);
        }
    }
});
