//! Writes the seed corpus of every fuzz target into `fuzz/corpus/<target>/`: one small, valid
//! input each (a log of each kind, configs, weights, checkpoints, the arm's URDF), which the
//! fuzzer mutates. `cargo run --release --example make_corpus` from `fuzz/`.
#![allow(clippy::print_stdout)]

use std::path::Path;

use excavo_rl::Agent;

fn put(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
    println!("corpus/{target}/{name}: {} bytes", bytes.len());
}

fn main() {
    let tmp = std::env::temp_dir().join(format!("excavo-corpus-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    // M545: one second.
    let config = excavo_sim::hydraulic::DatasetConfig {
        seed: 1,
        machine: Default::default(),
        conditions: Default::default(),
        excitation: excavo_sim::hydraulic::ExcitationConfig {
            duration_s: 1.0,
            ..Default::default()
        },
    };
    let path = tmp.join("m545.mcap");
    excavo_sim::hydraulic::collect_dataset(&config, &path, &mut |_| {}).unwrap();
    put("mcap_m545", "m545-1s.mcap", &std::fs::read(&path).unwrap());
    put("configs", "dataset.toml", toml::to_string(&config).unwrap().as_bytes());
    // RASSOR: a short 2D and 3D cycle.
    let script = excavo_sim::regolith::CycleScript {
        seed: 1,
        duration_s: 1.0,
        dig_depth_m: 0.03,
        depth_tolerance_m: 0.01,
        wheel_speed: 0.5,
        drum_speed: 5.0,
        arm_gain: 4.0,
        terrain_every_s: 1.0,
    };
    let c2 = excavo_sim::regolith::Config2d::default();
    let path = tmp.join("r2d.mcap");
    excavo_sim::regolith::run_cycle_2d(&c2, &script, &path, &mut |_| {}).unwrap();
    put("mcap_rassor", "rassor2d.mcap", &std::fs::read(&path).unwrap());
    put("configs", "cycle.toml", toml::to_string(&script).unwrap().as_bytes());
    put("configs", "rassor2d.toml", toml::to_string(&c2).unwrap().as_bytes());
    // (The 3D reader is the 2D one over other types; a 3D log holds 100 kB terrain grids, too
    // large a seed.)
    // Rocks: one short trajectory without images.
    let collection = excavo_plan::collection::CollectionConfig {
        seed: 1,
        trajectories: 1,
        threads: 1,
        max_actions: 2,
        images: false,
        mix: excavo_plan::collection::PolicyMix {
            random: 1.0,
            follow: 0.0,
            closed_loop: 0.0,
            open_loop: 0.0,
            stochastic_follow: 0.0,
        },
        p_follow: 0.7,
        bounds: excavo_plan::baselines::PoseBounds {
            min: [0.40, -0.03, 0.03, -0.3],
            max: [0.64, 0.03, 0.16, 0.8],
        },
        path: Default::default(),
        family: None,
        world: Default::default(),
    };
    let path = tmp.join("rocks.mcap");
    let shard = excavo_sim::stage::Shard::WHOLE;
    excavo_plan::collection::collect(&collection, shard, &path, &mut |_| {}).unwrap();
    put("mcap_rocks", "rocks-1.mcap", &std::fs::read(&path).unwrap());
    put("configs", "collection.toml", toml::to_string(&collection).unwrap().as_bytes());
    put(
        "configs",
        "rocks.toml",
        toml::to_string(&excavo_sim::rocks::RocksConfig::default()).unwrap().as_bytes(),
    );
    put(
        "configs",
        "planner.toml",
        b"kind = \"mcts\"\nhorizon = 5\nexpansions = 1000\nrollouts = 20\n",
    );
    // Weights: an MLP and a GRU of the fuzzed shapes.
    let mut rng = excavo_nn::rng_from_seed(0);
    let mlp = excavo_nn::layers::MlpConfig::relu(6, &[8, 8], 3).init(&mut rng).unwrap();
    let bytes = excavo_nn::io::to_bytes(&mlp, "", &Default::default(), &[]).unwrap();
    put("weights", "mlp.safetensors", &bytes);
    let gru = excavo_nn::layers::GruConfig { input: 3, hidden: 4 }.init(&mut rng);
    let bytes = excavo_nn::io::to_bytes(&gru, "", &Default::default(), &[]).unwrap();
    put("weights", "gru.safetensors", &bytes);
    // Checkpoints: a small DQN and a Q-learner.
    let dqn_config = excavo_rl::dqn::DqnConfig {
        total_steps: 200,
        buffer_size: 64,
        learning_starts: 50,
        hidden: vec![8],
        ..Default::default()
    };
    let env = excavo_rl::envs::cartpole_v1;
    let mut dqn = excavo_rl::dqn::Dqn::new(dqn_config, env(), env()).unwrap();
    dqn.learn(120, &mut ()).unwrap();
    let path = tmp.join("dqn.json");
    dqn.save_checkpoint(&path).unwrap();
    put("checkpoints", "dqn.json", &std::fs::read(&path).unwrap());
    let lake = || excavo_rl::envs::frozen_lake_4x4(true);
    let mut q = excavo_rl::tabular::QLearner::new(Default::default(), lake(), lake()).unwrap();
    q.learn(300, &mut ()).unwrap();
    let path = tmp.join("q.json");
    q.save_checkpoint(&path).unwrap();
    put("checkpoints", "q.json", &std::fs::read(&path).unwrap());
    put("urdf", "panda_bucket.urdf", excavo_sim::rocks::franka::PANDA_BUCKET_URDF.as_bytes());
    std::fs::remove_dir_all(&tmp).unwrap();
}
