//! Values a caller can pass that used to panic, hang or be silently accepted: each is now a typed
//! error naming what is wrong, and nothing changes.

use excavo_sim::Error;
use excavo_sim::hydraulic::{self, ExcitationConfig, M545, M545Config, OperatingConditions};
use excavo_sim::regolith::{HeightTerrain, TerrainConfig3d};
use excavo_sim::rocks::franka::Arm;
use excavo_sim::rocks::{RocksConfig, RocksWorld, Stream};

fn invalid(result: excavo_sim::Result<impl std::fmt::Debug>, field: &str) {
    match result {
        Err(Error::InvalidConfig { field: f, .. }) => assert!(f.contains(field), "{f} vs {field}"),
        other => panic!("expected an invalid `{field}`, got {other:?}"),
    }
}

#[test]
fn excitation_margins_wider_than_a_joint_and_endless_recordings_are_refused() {
    let mut machine = M545::new(M545Config::default(), OperatingConditions::default()).unwrap();
    let wide = ExcitationConfig { limit_margin: [2.0, 0.08, 0.08, 0.1], ..Default::default() };
    let mut rng = excavo_sim::rng_from_seed(0);
    invalid(hydraulic::collect(&mut machine, &wide, &mut rng, |_| Ok(())), "limit_margin[0]");
    let endless = ExcitationConfig { duration_s: 1e9, ..Default::default() };
    invalid(endless.validate(), "duration_s");
}

#[test]
fn rock_worlds_refuse_huge_piles_bad_spacings_and_endless_holds() {
    let huge = RocksConfig {
        rocks: excavo_sim::rocks::RockConfig { count: 1_000_000, ..RocksConfig::default().rocks },
        ..RocksConfig::default()
    };
    invalid(huge.validate(), "rocks.count");
    let mut world = RocksWorld::new(RocksConfig::default(), 1).unwrap();
    for spacing in [0.0, f64::NAN, -0.01, 10.0] {
        invalid(world.height_map(spacing), "spacing");
    }
    let time = world.time();
    for duration in [f64::INFINITY, f64::NAN, -1.0, 1e6] {
        invalid(world.hold(duration, Stream::Discard), "hold");
    }
    assert_eq!(world.time(), time, "a refused hold does not move the world");
}

#[test]
fn terrain_edits_outside_the_grid_are_errors() {
    let mut terrain = HeightTerrain::generate(&TerrainConfig3d::default(), 0).unwrap();
    let (nx, nz) = terrain.dims();
    let before = terrain.heights().to_vec();
    invalid(terrain.set(nx, 0, 0.1), "terrain vertex");
    invalid(terrain.set(0, nz, 0.1), "terrain vertex");
    invalid(terrain.set(0, 0, f64::NAN), "terrain vertex");
    assert_eq!(terrain.heights(), before.as_slice(), "nothing was written");
    terrain.set(nx - 1, nz - 1, 0.1).unwrap();
    assert_eq!(terrain.heights()[nx * nz - 1], 0.1);
}

#[test]
fn a_urdf_with_a_nan_rotation_is_refused() {
    let text = excavo_sim::rocks::franka::PANDA_BUCKET_URDF;
    let nan = text.replacen("rpy=\"", "rpy=\"NaN ", 1);
    let nan = nan.replacen("NaN 0", "NaN", 1);
    match Arm::from_urdf_str(&nan, "bucket", "test") {
        Err(Error::InvalidUrdf { reason, .. }) => {
            assert!(reason.contains("non-finite"), "{reason}")
        }
        Err(other) => panic!("wrong error {other}"),
        Ok(arm) => panic!("accepted a NaN rotation ({} joints)", arm.dof()),
    }
}
