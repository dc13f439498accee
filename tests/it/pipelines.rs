//! Every paper's stages run through the library functions alone, as a crate user calls them
//! (nothing here depends on xtask): the egli-m545 and zhu-rocks collections and the cloud-rassor
//! simulator check, at smoke scale, each writing its log and a summary that matches the log.

use excavo_plan::baselines::PoseBounds;
use excavo_plan::collection::{self, CollectionConfig, PolicyMix};
use excavo_sim::hydraulic::{self, DatasetConfig, ExcitationConfig};
use excavo_sim::regolith::{self, Config2d, Config3d, CycleScript};
use excavo_sim::stage::{Progress, Shard};

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("excavo-it-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn egli_m545_collection_through_the_library() {
    let dir = temp("egli");
    let config = DatasetConfig {
        seed: 1,
        machine: Default::default(),
        conditions: Default::default(),
        excitation: ExcitationConfig { duration_s: 10.0, ..Default::default() },
    };
    let mut last = None;
    let summary =
        hydraulic::collect_dataset(&config, &dir.join("m545.mcap"), &mut |p: Progress| {
            last = Some(p)
        })
        .unwrap();
    let log = hydraulic::read_log(&std::fs::read(dir.join("m545.mcap")).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(summary.samples, 1000);
    assert_eq!(log.samples.len(), 1000);
    assert_eq!(last.map(|p| (p.done, p.total, p.unit)), Some((1000, 1000, "samples")));
}

#[test]
fn zhu_rocks_collection_through_the_library() {
    let dir = temp("zhu");
    let config = CollectionConfig {
        seed: 1,
        trajectories: 2,
        threads: 2,
        max_actions: 3,
        images: true,
        mix: PolicyMix {
            random: 1.0,
            follow: 1.0,
            closed_loop: 0.0,
            open_loop: 0.0,
            stochastic_follow: 0.0,
        },
        p_follow: 0.7,
        bounds: PoseBounds { min: [0.40, -0.03, 0.03, -0.3], max: [0.64, 0.03, 0.16, 0.8] },
        path: Default::default(),
        world: Default::default(),
    };
    let summary =
        collection::collect(&config, Shard::WHOLE, &dir.join("rocks.mcap"), &mut |_| {}).unwrap();
    let log = excavo_sim::rocks::read_log_file(&dir.join("rocks.mcap")).unwrap().whole().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(summary.trajectories.len(), 2);
    assert_eq!(log.trajectories.len(), 2);
    assert!(log.trajectories.iter().all(|t| t.steps.iter().all(|s| s.image.is_some())));
    let states: usize = log.trajectories.iter().map(|t| t.steps.len()).sum();
    assert_eq!(summary.states(), states);
}

#[test]
fn cloud_rassor_simulator_check_through_the_library() {
    let dir = temp("cloud");
    let script = CycleScript {
        seed: 1,
        duration_s: 2.0,
        dig_depth_m: 0.03,
        depth_tolerance_m: 0.01,
        wheel_speed: 0.5,
        drum_speed: 5.0,
        arm_gain: 4.0,
        terrain_every_s: 1.0,
    };
    let two =
        regolith::run_cycle_2d(&Config2d::default(), &script, &dir.join("c2.mcap"), &mut |_| {})
            .unwrap();
    let three =
        regolith::run_cycle_3d(&Config3d::default(), &script, &dir.join("c3.mcap"), &mut |_| {})
            .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(two.samples_read_back as u64, two.steps);
    assert_eq!(three.samples_read_back as u64, three.steps);
    assert!(three.used_ah > 0.0);
}
