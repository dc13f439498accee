//! Fuzzes the config loaders: TOML text parsed as every stage's config and validated; never a
//! panic, and a config that validates builds its machine without one.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(c) = toml::from_str::<excavo_sim::hydraulic::DatasetConfig>(text) {
        let _ = c.validate();
    }
    if let Ok(c) = toml::from_str::<excavo_plan::collection::CollectionConfig>(text) {
        let _ = c.validate();
    }
    if let Ok(c) = toml::from_str::<excavo_sim::regolith::Config2d>(text) {
        if c.validate().is_ok() {
            let _ = excavo_sim::regolith::Rassor2d::new(c, 0);
        }
    }
    if let Ok(c) = toml::from_str::<excavo_sim::regolith::CycleScript>(text) {
        let _ = c.validate();
    }
    if let Ok(c) = toml::from_str::<excavo_plan::PlannerConfig>(text) {
        let _ = c.validate();
    }
    if let Ok(c) = toml::from_str::<excavo_rl::dqn::DqnConfig>(text) {
        let _ = c.validate();
    }
    if let Ok(c) = toml::from_str::<excavo_rl::trpo::TrpoConfig>(text) {
        let _ = c.validate();
    }
    let _ = excavo_sim::rocks::RocksConfig::from_toml(text);
});
