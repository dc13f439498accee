//! excavo's MCAP logs read with the official `mcap` Python package (what Foxglove's tooling
//! uses): runs when a Python with `mcap` is available — `EXCAVO_PYTHON`, else `python3` — and
//! says so when it is not. Set-up: `scripts/mcap_check.py`'s docstring.

use std::process::Command;

use excavo_sim::hydraulic::{self, M545, M545Config, MachineRecord, OperatingConditions};
use excavo_sim::regolith::{self, Action2d, Config2d, Rassor2d, Rassor2dLogWriter, SimRecord2d};
use excavo_tests::workspace_root;

/// The Python to read logs with. `EXCAVO_PYTHON` set (as `.ci/run` sets it) means the reader
/// is required: a Python there without `mcap` fails the test instead of skipping it. Unset,
/// `python3` is tried and the test skips, saying so, when it lacks the package.
#[allow(clippy::print_stderr, reason = "a skipped test says why")]
fn python_with_mcap() -> Option<String> {
    let required = std::env::var("EXCAVO_PYTHON").ok();
    let python = required.clone().unwrap_or_else(|| "python3".to_string());
    let ok = Command::new(&python)
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|out| out.status.success());
    if !ok {
        assert!(
            required.is_none(),
            "EXCAVO_PYTHON={python} cannot import the `mcap` package (see scripts/mcap_check.py)"
        );
        eprintln!("skipped: no Python with the `mcap` package (set EXCAVO_PYTHON)");
    }
    ok.then_some(python)
}

/// What `scripts/mcap_check.py` reports of the log at `path`.
fn mcap_report(python: &str, path: &std::path::Path) -> serde_json::Value {
    let out = Command::new(python)
        .arg(workspace_root().join("scripts/mcap_check.py"))
        .arg(path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn m545_log_is_readable_by_the_official_mcap_package() {
    let Some(python) = python_with_mcap() else { return };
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
    let report = mcap_report(&python, &path);
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(report["topics"][hydraulic::STATE_TOPIC], 500);
    assert_eq!(report["message_count"], 500);
    assert_eq!(report["metadata"][0], hydraulic::MACHINE_METADATA);
    let first = &report["first"][hydraulic::STATE_TOPIC];
    assert_eq!(first["valve_cmd"][0].as_f64().unwrap(), samples[0].valve_cmd[0]);
}

#[test]
fn rassor2d_log_is_readable_by_the_official_mcap_package() {
    let Some(python) = python_with_mcap() else { return };
    let dir = std::env::temp_dir().join(format!("excavo-mcap-rassor-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("rassor2d.mcap");
    let config = Config2d::default();
    let mut sim = Rassor2d::new(config.clone(), 1).unwrap();
    let mut log = Rassor2dLogWriter::create(&path, &SimRecord2d { config, seed: 1 }).unwrap();
    let mut first_power = 0.0;
    for k in 0..50 {
        let readings = sim.step(Action2d::LowerFront);
        if k == 0 {
            first_power = readings.power;
        }
        let sample = regolith::Sample2d {
            time_s: 0.1 * (k + 1) as f64,
            action: Action2d::LowerFront,
            readings,
        };
        log.write_step(&sample).unwrap();
    }
    log.write_terrain(5.0, sim.terrain()).unwrap();
    log.finish().unwrap();
    let report = mcap_report(&python, &path);
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(report["topics"][regolith::STATE_TOPIC_2D], 50);
    assert_eq!(report["topics"][regolith::TERRAIN_TOPIC_2D], 1);
    assert_eq!(report["metadata"][0], regolith::CONFIG_METADATA_2D);
    let first = &report["first"][regolith::STATE_TOPIC_2D];
    assert_eq!(first["action"], "LowerFront");
    assert_eq!(first["readings"]["power"].as_f64().unwrap(), first_power);
}

#[test]
fn rocks_log_is_readable_by_the_official_mcap_package() {
    use excavo_sim::rocks::{
        self, Capture, Primitive, RocksConfig, RocksLogWriter, RocksWorld, Stream,
    };
    let Some(python) = python_with_mcap() else { return };
    let dir = std::env::temp_dir().join(format!("excavo-mcap-rocks-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("rocks.mcap");
    let config = RocksConfig::default();
    let mut world = RocksWorld::new(config, 1).unwrap();
    let mut steps = vec![world.record_step(None, Capture::WithImage)];
    let e = world.execute(Primitive::XMinus, Stream::Discard).unwrap();
    steps.push(world.record_step(Some(&e), Capture::WithImage));
    let first_x = steps[0].state.pose.x;
    let image = steps[0].image.clone().unwrap();
    let trajectory = rocks::Trajectory {
        id: 0,
        seed: 1,
        policy: "test".into(),
        steps,
        jammed: false,
        mass: 0.0,
    };
    let mut log = RocksLogWriter::create(&path, &config).unwrap();
    log.write_trajectory(&trajectory).unwrap();
    log.finish().unwrap();
    let report = mcap_report(&python, &path);
    std::fs::remove_dir_all(&dir).unwrap();
    for topic in [rocks::STEP_TOPIC, rocks::POSE_TOPIC, rocks::FORCE_TOPIC, rocks::IMAGE_TOPIC] {
        assert_eq!(report["topics"][topic], 2, "{topic}");
    }
    assert_eq!(report["topics"][rocks::OUTCOME_TOPIC], 1);
    assert_eq!(report["metadata"][0], rocks::CONFIG_METADATA);
    let schemas: Vec<&str> =
        report["schemas"].as_array().unwrap().iter().map(|s| s[0].as_str().unwrap()).collect();
    assert!(schemas.contains(&"foxglove.PoseInFrame") && schemas.contains(&"foxglove.RawImage"));
    let pose = &report["first"][rocks::POSE_TOPIC];
    assert_eq!(pose["pose"]["position"]["x"].as_f64().unwrap(), first_x);
    let raw = &report["first"][rocks::IMAGE_TOPIC];
    assert_eq!(raw["encoding"], "rgb8");
    assert_eq!(raw["width"].as_u64().unwrap() as usize, image.width);
    assert_eq!(raw["step"].as_u64().unwrap() as usize, 3 * image.width);
}
