//! excavo's MCAP logs read with the official `mcap` Python package (what Foxglove's tooling
//! uses): runs when a Python with `mcap` is available — `EXCAVO_PYTHON`, else `python3` — and
//! says so when it is not. Set-up: `scripts/mcap_check.py`'s docstring.

use std::process::Command;

use excavo_sim::hydraulic::{self, M545, M545Config, MachineRecord, OperatingConditions};
use excavo_tests::workspace_root;

fn python_with_mcap() -> Option<String> {
    let python = std::env::var("EXCAVO_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let ok = Command::new(&python)
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|out| out.status.success());
    ok.then_some(python)
}

#[test]
fn m545_log_is_readable_by_the_official_mcap_package() {
    let Some(python) = python_with_mcap() else {
        eprintln!("skipped: no Python with the `mcap` package (set EXCAVO_PYTHON)");
        return;
    };
    let config = M545Config::default();
    let conditions = OperatingConditions::default();
    let mut machine = M545::new(config.clone(), conditions.clone()).unwrap();
    let excitation = hydraulic::ExcitationConfig { duration_s: 5.0, ..Default::default() };
    let mut samples = Vec::new();
    hydraulic::collect(&mut machine, &excitation, &mut excavo_sim::rng_from_seed(2), |s| {
        samples.push(*s);
        Ok(())
    })
    .unwrap();
    let dir = std::env::temp_dir().join(format!("excavo-mcap-interop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m545.mcap");
    hydraulic::write_log(&path, &MachineRecord { config, conditions }, &samples).unwrap();
    let out = Command::new(python)
        .arg(workspace_root().join("scripts/mcap_check.py"))
        .arg(&path)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["topics"][hydraulic::STATE_TOPIC], 500);
    assert_eq!(report["message_count"], 500);
    assert_eq!(report["metadata"][0], hydraulic::MACHINE_METADATA);
    let first = &report["first"][hydraulic::STATE_TOPIC];
    assert_eq!(first["valve_cmd"][0].as_f64().unwrap(), samples[0].valve_cmd[0]);
}
