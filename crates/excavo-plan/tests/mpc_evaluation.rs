//! Table II's trial runner in the rock world: a trial's summary is its log, shards merge into the
//! unsharded run, the evaluation's piles are refused when a collection used them, and a model
//! that does not read the world is an error before any trial.

use excavo_nn::layers::ImageEncoderConfig;
use excavo_nn::models::{FrameEncoderConfig, Seq2SeqConfig};
use excavo_plan::DynamicsModel;
use excavo_plan::PlannerConfig;
use excavo_plan::learned::{Seq2SeqModel, StateScaling};
use excavo_plan::mpc::EpisodeConfig;
use excavo_plan::mpc_evaluation::{
    EvaluationConfig, EvaluationSummary, LearnedModel, MethodConfig, PlanningModel, TrialUnit,
    check_disjoint_seeds, evaluate, merge,
};
use excavo_plan::path::Depth;
use excavo_sim::rocks::{CameraInput, RocksConfig, read_log_file};
use excavo_sim::stage::Shard;

fn config() -> EvaluationConfig {
    EvaluationConfig {
        seed: 202,
        trials: 1,
        threads: 2,
        episode: EpisodeConfig { max_actions: 3, end_progress: 0.98 },
        images: false,
        path: Default::default(),
        methods: vec![
            MethodConfig::Follow,
            MethodConfig::Mpc {
                planner: PlannerConfig::BruteForce { horizon: 1 },
                model: PlanningModel::Kinematics,
            },
        ],
        cost: Default::default(),
    }
}

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("excavo-mpc-eval-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Decision times are wall clock: everything else must agree.
fn without_timing(mut s: EvaluationSummary) -> EvaluationSummary {
    for t in &mut s.trials {
        t.decision_s = 0.0;
        t.wall_s = 0.0;
    }
    s
}

#[test]
fn trials_are_numbered_methods_then_paths_then_trials() {
    let c = EvaluationConfig { trials: 4, ..config() };
    let mut expected = Vec::new();
    for method in 0..2 {
        for depth in Depth::ALL {
            for trial in 0..4 {
                expected.push(TrialUnit { method, depth, trial });
            }
        }
    }
    assert_eq!(c.unit_count(), expected.len());
    assert_eq!(c.units(), expected);
    for (i, u) in expected.iter().enumerate() {
        assert_eq!(c.unit(i), Some(*u));
    }
    assert_eq!(c.unit(expected.len()), None);
}

#[test]
fn each_trial_is_logged_as_summarised_and_shards_merge_into_the_unsharded_run() {
    let (c, world) = (config(), RocksConfig::default());
    let dir = temp("whole");
    let whole = evaluate(&c, &world, None, Shard::WHOLE, &dir, &mut |_| {}).unwrap();
    assert_eq!(whole.trials.len(), 2 * 3, "two methods on three paths");
    for t in &whole.trials {
        assert!(t.failure.is_none(), "{t:?}");
        let log = read_log_file(&dir.join(&t.log)).unwrap().whole().unwrap();
        assert_eq!(log.trajectories.len(), 1);
        let logged = &log.trajectories[0];
        assert_eq!(logged.steps.len(), t.actions + 1, "{}", t.log);
        assert_eq!((logged.jammed, logged.mass, logged.seed), (t.jammed, t.mass_kg, t.seed));
        assert_eq!(logged.policy, t.method);
        let g = if t.actions == 0 { 0.0 } else { 1000.0 * t.mass_kg / t.actions as f64 };
        assert_eq!(t.grams_per_action, g);
        // A planner's record pairs each chosen primitive's predicted force with the force the
        // log then holds; a baseline predicts nothing.
        if t.method == "follow" {
            assert!(t.forces.is_empty());
        } else {
            assert_eq!(t.forces.len(), t.actions, "{}", t.log);
            for (k, [_, measured]) in t.forces.iter().enumerate() {
                assert_eq!(*measured, logged.steps[k + 1].state.force_norm());
            }
        }
        // The record carries the path drawn on its pile: the start above the surface, the drag
        // the path's depth below it.
        let start = logged.steps[0].state.pose;
        let r = &t.reference;
        assert_eq!(r.len(), 4, "{}", t.log);
        assert!((r[0].x - start.x).abs() < 0.02 && (r[0].z - start.z).abs() < 0.02, "{r:?}");
        assert!((r[0].z - r[1].z - c.path.start_clearance - t.depth.meters()).abs() < 0.03);
    }
    // Run again over the same folder: every trial is read back (its wall-clock decision time
    // too), none rerun; a removed record reruns that trial to the same outcome.
    let again = evaluate(&c, &world, None, Shard::WHOLE, &dir, &mut |_| {}).unwrap();
    assert_eq!(again, whole);
    let record = dir.join(whole.trials[4].log.replace(".mcap", ".json"));
    std::fs::remove_file(&record).unwrap();
    let rerun = evaluate(&c, &world, None, Shard::WHOLE, &dir, &mut |_| {}).unwrap();
    assert!(record.exists());
    assert_eq!(without_timing(rerun), without_timing(whole.clone()));
    // The same pile for every method on a path and trial: a paired comparison.
    assert_eq!(whole.trials[0].seed, whole.trials[3].seed);
    assert_ne!(whole.trials[0].seed, whole.trials[1].seed);
    let sharded: Vec<EvaluationSummary> = (0..2)
        .map(|i| {
            let d = temp(&format!("shard{i}"));
            let s = evaluate(&c, &world, None, Shard::new(i, 2).unwrap(), &d, &mut |_| {}).unwrap();
            std::fs::remove_dir_all(&d).unwrap();
            s
        })
        .collect();
    assert_eq!(sharded[0].trials.len(), 3);
    let merged = merge(&c, &sharded).unwrap();
    assert_eq!(without_timing(merged), without_timing(whole));
    assert!(merge(&c, &sharded[..1]).is_err(), "a missing shard is an error");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_evaluation_refuses_piles_a_collection_used_and_bad_configs() {
    let c = config();
    let seeds = c.pile_seeds();
    assert_eq!(seeds.len(), 3);
    let collection: std::collections::BTreeSet<u64> = (0..300).map(|i| 1_000_003 + i).collect();
    check_disjoint_seeds(&c, &[("collection", collection)]).unwrap();
    let clash = [("collection", seeds.iter().take(1).copied().collect())];
    let err = check_disjoint_seeds(&c, &clash).unwrap_err().to_string();
    assert!(err.contains("collection"), "{err}");
    let world = RocksConfig::default();
    let twice =
        EvaluationConfig { methods: vec![MethodConfig::Follow, MethodConfig::Follow], ..config() };
    assert!(twice.validate(&world).is_err(), "a method listed twice");
    let none = EvaluationConfig { methods: vec![], ..config() };
    assert!(none.validate(&world).is_err());
    let huge = EvaluationConfig {
        methods: vec![MethodConfig::Mpc {
            planner: PlannerConfig::BruteForce { horizon: 9 },
            model: PlanningModel::Learned,
        }],
        ..config()
    };
    assert!(huge.validate(&world).is_err(), "9^9 sequences per decision");
    let text = r#"
        seed = 202
        trials = 5
        threads = 2
        images = true
        [episode]
        max_actions = 60
        end_progress = 0.98
        [[methods]]
        controller = "follow"
        [[methods]]
        controller = "mpc"
        planner = { kind = "mcts", horizon = 5, expansions = 1000, rollouts = 20 }
        [[methods]]
        controller = "mpc"
        model = "kinematics"
        planner = { kind = "brute_force", horizon = 5 }
    "#;
    let read: EvaluationConfig = toml::from_str(text).unwrap();
    let names: Vec<String> = read.methods.iter().map(MethodConfig::name).collect();
    assert_eq!(names, ["follow", "mcts k=5 1000x20", "brute-force k=5 / kinematics"]);
    assert!(toml::from_str::<EvaluationConfig>(&format!("{text}\nwobble = 1\n")).is_err());
    // The paper's objective is left out of a written config (older runs keep their hashes);
    // another one is written and checked.
    assert!(read.cost.is_paper() && !toml::to_string(&read).unwrap().contains("cost"));
    let mut other = read.clone();
    other.cost.weights[0] = 0.2;
    assert!(toml::to_string(&other).unwrap().contains("[cost]"));
    other.cost.weights[0] = f64::NAN;
    assert!(other.validate(&RocksConfig::default()).is_err());
}

/// The oracle's prediction is what the world then does, bit for bit, and a trial plans over it.
#[test]
fn the_oracle_predicts_exactly_what_the_world_then_does() {
    use excavo_plan::mpc::Plant;
    use excavo_plan::oracle::{OracleModel, OraclePlant, SnapshotSlot};
    use excavo_plan::rocks_plant::RocksPlant;
    use excavo_sim::rocks::{Primitive, RocksWorld, Stream};
    let world = RocksConfig::default();
    let mut w = RocksWorld::new(world, 5).unwrap();
    let path = excavo_plan::path::dig_path(
        &Default::default(),
        excavo_plan::path::Depth::Medium,
        0.0,
        &w.path_surface(0.0),
    )
    .unwrap();
    w.move_to(path.at(0.0), 0.05, Stream::Discard).unwrap();
    let slot = SnapshotSlot::default();
    let mut oracle = OracleModel::new(RocksWorld::new(world, 5).unwrap(), slot.clone());
    let mut plant = RocksPlant::new(w, None);
    let mut shared = OraclePlant { plant: &mut plant, slot };
    let (start, _) = shared.observe().unwrap();
    let h = excavo_plan::History::padded(&[start], None, 1).unwrap();
    let sequence = [Primitive::ZMinus, Primitive::XMinus, Primitive::Wiggle];
    let predicted = oracle.predict(&h, &sequence, 3).unwrap();
    // Predicting twice (the planner asks many times from one state) changes nothing.
    assert_eq!(oracle.predict(&h, &sequence, 3).unwrap(), predicted);
    for (action, expected) in sequence.iter().zip(&predicted) {
        let done = shared.execute(*action).unwrap();
        assert_eq!(done.state, *expected);
    }
    let c = EvaluationConfig {
        methods: vec![MethodConfig::Mpc {
            planner: PlannerConfig::RandomShooting { horizon: 1, budget: 9 },
            model: PlanningModel::Oracle,
        }],
        ..config()
    };
    let dir = temp("oracle");
    let s = evaluate(&c, &world, None, Shard::new(0, 3).unwrap(), &dir, &mut |_| {}).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(s.trials[0].failure.is_none() && s.trials[0].actions == 3, "{:?}", s.trials[0]);
    assert_eq!(s.trials[0].method, "rs k=1 n=9 / oracle");
    // Each chosen primitive's predicted force is the one then measured.
    let forces = &s.trials[0].forces;
    assert_eq!(forces.len(), 3);
    assert!(forces.iter().all(|[p, m]| p == m), "{forces:?}");
}

/// A small vision model with random weights over `channels` channels of `h x w` images.
fn vision_model(channels: usize, h: usize, w: usize) -> Seq2SeqModel {
    let config = Seq2SeqConfig {
        history: 1,
        horizon: 2,
        frame: FrameEncoderConfig {
            image: Some(ImageEncoderConfig::small(h, 16).for_images(channels, h, w)),
            pose_feature: Some(8),
            wrench_feature: Some(8),
            latent: 16,
        },
        hidden: 16,
        action_feature: 8,
        attn_dim: 8,
        head_hidden: 8,
        residual_pose: false,
        pose_prior: None,
    };
    let net = config.init(&mut excavo_nn::rng_from_seed(3)).unwrap();
    let scaling = StateScaling {
        mean: [0.5, 0.0, 0.1, 0.0, 0.0, 0.0, 5.0],
        std: [0.1, 0.05, 0.05, 0.3, 5.0, 5.0, 10.0],
    };
    Seq2SeqModel::new(net, scaling).unwrap()
}

#[test]
fn a_learned_model_that_does_not_read_the_world_is_an_error_before_any_trial() {
    let world = RocksConfig::default();
    let [w, h] = world.camera.resolution;
    let c = EvaluationConfig {
        methods: vec![MethodConfig::Mpc {
            planner: PlannerConfig::BruteForce { horizon: 1 },
            model: PlanningModel::Learned,
        }],
        ..config()
    };
    // Colour and height (4 channels) asked of a colour camera input: refused.
    let four = || -> excavo_plan::Result<Box<dyn DynamicsModel + Send>> {
        Ok(Box::new(vision_model(4, h, w)))
    };
    let learned = LearnedModel { build: &four, camera: Some(CameraInput::Rgb) };
    let dir = temp("bad-model");
    let err = evaluate(&c, &world, Some(learned), Shard::WHOLE, &dir, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("does not read"), "{err}");
    assert!(!dir.join("trials").exists(), "no trial ran");
    // The planner without a model at all.
    assert!(evaluate(&c, &world, None, Shard::WHOLE, &dir, &mut |_| {}).is_err());
    // The model that fits runs a trial with images.
    let three = || -> excavo_plan::Result<Box<dyn DynamicsModel + Send>> {
        Ok(Box::new(vision_model(3, h, w)))
    };
    let learned = LearnedModel { build: &three, camera: Some(CameraInput::Rgb) };
    let c = EvaluationConfig { trials: 1, ..c };
    let s =
        evaluate(&c, &world, Some(learned), Shard::new(0, 3).unwrap(), &dir, &mut |_| {}).unwrap();
    assert_eq!(s.trials.len(), 1);
    assert!(s.trials[0].failure.is_none() && s.trials[0].actions > 0, "{:?}", s.trials[0]);
    assert!(s.trials[0].decision_s > 0.0);
    std::fs::remove_dir_all(&dir).unwrap();
}
