//! Fuzzes the URDF reader of the arm: never a panic; an arm that loads has finite kinematics at
//! the middle of its joint ranges.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(arm) = excavo_sim::rocks::franka::Arm::from_urdf_str(text, "bucket", "fuzz") {
        let q: Vec<f64> = arm.joints.iter().map(|j| 0.5 * (j.lower + j.upper)).collect();
        let pose = arm.fk(&q).unwrap();
        assert!(pose.translation.vector.iter().all(|v| v.is_finite()));
    }
});
