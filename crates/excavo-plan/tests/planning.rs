//! Planners, baselines and the MPC loop on the analytic model (whose optimum is known), the
//! learned model's tree evaluation against separate evaluation, and determinism.

use excavo_nn::layers::ImageEncoderConfig;
use excavo_nn::models::{FrameEncoderConfig, Seq2SeqConfig};
use excavo_plan::analytic::{AnalyticConfig, AnalyticModel, AnalyticPlant};
use excavo_plan::baselines::{ClosedLoop, Follow, OpenLoop};
use excavo_plan::cost::CostConfig;
use excavo_plan::learned::{Seq2SeqModel, StateScaling};
use excavo_plan::model::leaf_sequence;
use excavo_plan::mpc::{EpisodeConfig, MpcController, run_episode};
use excavo_plan::path::{Depth, PathShape, Phase, ReferencePath, Waypoint, dig_path};
use excavo_plan::{
    BruteForce, DynamicsModel, History, Mcts, PlanContext, Planner, RandomShooting, Selection,
};
use excavo_sim::rocks::{BucketPose, BucketState, Primitive, PrimitiveParams};

fn start() -> BucketState {
    BucketState { pose: BucketPose { x: 0.61, y: 0.0, z: 0.11, pitch: 0.0 }, force: [0.0; 3] }
}

/// A straight path in -x at the start height, far above a pile at z = -1.
fn straight() -> ReferencePath {
    let w = |x, phase| Waypoint { x, z: 0.11, pitch: 0.0, phase };
    ReferencePath::new(0.0, vec![w(0.61, Phase::Dig), w(0.40, Phase::Drag)]).unwrap()
}

fn free_space() -> AnalyticModel {
    AnalyticModel::new(AnalyticConfig::flat(-1.0)).unwrap()
}

fn history(s: BucketState) -> History {
    History::padded(&[s], None, 1).unwrap()
}

#[test]
fn brute_force_finds_the_known_optimum() {
    let (path, cost) = (straight(), CostConfig::default());
    let h = history(start());
    let ctx = PlanContext { history: &h, path: &path, cost: &cost };
    let mut model = free_space();
    let plan = BruteForce { k: 3 }.plan(&mut model, &ctx).unwrap();
    assert_eq!(plan.actions, [Primitive::XMinus; 3]);
    assert_eq!(plan.stats.model_steps, 9 + 81 + 729);
    // Exhaustively, sequence by sequence.
    let mut best = f64::NEG_INFINITY;
    for leaf in 0..729 {
        let seq = leaf_sequence(leaf, 3);
        let states = model.predict(&h, &seq, 3).unwrap();
        best = best.max(cost.evaluate(&path, &states).objective);
    }
    assert!((plan.objective - best).abs() < 1e-12);
}

#[test]
fn tree_evaluation_equals_separate_sequences() {
    // Analytic: exact.
    let h = history(start());
    let mut model = AnalyticModel::new(AnalyticConfig::flat(0.12)).unwrap();
    let tree = model.predict_tree(&h, 3).unwrap();
    let all: Vec<Primitive> = (0..729).flat_map(|leaf| leaf_sequence(leaf, 3)).collect();
    let flat = model.predict(&h, &all, 3).unwrap();
    for leaf in 0..729 {
        for j in 0..3 {
            assert_eq!(*tree.state(leaf, j), flat[leaf * 3 + j]);
        }
    }
    // Learned (random weights, vision on): the prefix tree against the batch of sequences.
    let config = Seq2SeqConfig {
        history: 3,
        horizon: 3,
        frame: FrameEncoderConfig {
            image: Some(ImageEncoderConfig::small(16, 16)),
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
    let mut learned = Seq2SeqModel::new(net, scaling).unwrap();
    let states: Vec<BucketState> = (0..3)
        .map(|i| BucketState {
            pose: BucketPose { x: 0.6 - 0.015 * i as f64, ..start().pose },
            force: [0.0, 0.0, i as f64],
        })
        .collect();
    let images: Vec<Vec<f32>> = (0..3).map(|i| vec![0.1 * i as f32; 3 * 16 * 16]).collect();
    let h = History::padded(&states, Some(&images), 3).unwrap();
    let tree = learned.predict_tree(&h, 3).unwrap();
    let flat = learned.predict(&h, &all, 3).unwrap();
    for leaf in 0..729 {
        for j in 0..3 {
            let (a, b) = (tree.state(leaf, j), &flat[leaf * 3 + j]);
            for (x, y) in a
                .pose
                .to_array()
                .iter()
                .chain(&a.force)
                .zip(b.pose.to_array().iter().chain(&b.force))
            {
                assert!(
                    (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                    "leaf {leaf} step {j}: {x} vs {y}"
                );
            }
        }
    }
    // A vision model without images is a typed error.
    let blind = History::padded(&states, None, 3).unwrap();
    assert!(learned.predict_tree(&blind, 2).is_err());
}

/// Mean gap to the brute-force optimum over seeds, for a planner built from a budget.
fn mean_gap(make: &dyn Fn(usize, u64) -> Box<dyn Planner>, budget: usize) -> f64 {
    let path = dig_path(&PathShape::default(), Depth::Medium, 0.0, &|_| 0.10).unwrap();
    let cost = CostConfig::default();
    let h = history(BucketState {
        pose: BucketPose { x: 0.58, y: 0.0, z: 0.08, pitch: 0.0 },
        force: [0.0; 3],
    });
    let ctx = PlanContext { history: &h, path: &path, cost: &cost };
    let mut model = AnalyticModel::new(AnalyticConfig::flat(0.10)).unwrap();
    let optimum = BruteForce { k: 4 }.plan(&mut model, &ctx).unwrap().objective;
    let seeds = 8;
    (0..seeds)
        .map(|seed| {
            let plan = make(budget, seed).plan(&mut model, &ctx).unwrap();
            assert!(plan.objective <= optimum + 1e-12, "no planner beats brute force");
            assert_eq!(plan.stats.sequences, budget);
            optimum - plan.objective
        })
        .sum::<f64>()
        / seeds as f64
}

#[test]
fn random_shooting_and_mcts_converge_to_brute_force() {
    let rs = |budget: usize, seed: u64| -> Box<dyn Planner> {
        Box::new(RandomShooting::new(4, budget, seed))
    };
    // The best rollout converges to the optimum; the paper's average-value answer need not
    // (see `mcts_by_average_value_avoids_a_branch_whose_best_leaf_is_its_only_good_one`).
    let mcts = |budget: usize, seed: u64| -> Box<dyn Planner> {
        Box::new(Mcts::new(4, budget / 10, 10, seed).with_selection(Selection::BestRollout))
    };
    for (name, make) in
        [("random shooting", &rs as &dyn Fn(usize, u64) -> Box<dyn Planner>), ("mcts", &mcts)]
    {
        let gaps: Vec<f64> = [20, 200, 2_000, 20_000].iter().map(|&b| mean_gap(make, b)).collect();
        assert!(gaps.windows(2).all(|w| w[1] <= w[0] + 1e-12), "{name}: gaps {gaps:?}");
        assert!(gaps[0] > 0.0, "{name}: the smallest budget should miss: {gaps:?}");
        assert!(gaps[3] < 1e-9, "{name}: 20,000 sequences find the optimum of 6,561: {gaps:?}");
    }
}

/// A two-step world on `straight()` where J is 0.4 times the mean progress: going `XMinus`
/// twice reaches the path's end (J = 0.4), `XMinus` then anything else goes nowhere (J = 0),
/// any other first action reaches a quarter whatever follows (J = 0.2).
struct Trap;

impl DynamicsModel for Trap {
    fn name(&self) -> &'static str {
        "trap"
    }
    fn history_len(&self) -> usize {
        1
    }
    fn predict(
        &mut self,
        _: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> excavo_plan::Result<Vec<BucketState>> {
        let at = |progress: f64| {
            let pose = straight().at(progress);
            BucketState { pose, force: [0.0; 3] }
        };
        Ok(sequences
            .chunks(k)
            .flat_map(|s| {
                let second = match (s[0], s[1]) {
                    (Primitive::XMinus, Primitive::XMinus) => 1.0,
                    (Primitive::XMinus, _) => 0.0,
                    _ => 0.25,
                };
                let first = if s[0] == Primitive::XMinus { 0.0 } else { 0.25 };
                [at(first), at(second)]
            })
            .collect())
    }
}

#[test]
fn mcts_by_average_value_avoids_a_branch_whose_best_leaf_is_its_only_good_one() {
    let (path, cost) = (straight(), CostConfig::default());
    let h = history(start());
    let ctx = PlanContext { history: &h, path: &path, cost: &cost };
    let by_average = Mcts::new(2, 200, 9, 1).plan(&mut Trap, &ctx).unwrap();
    assert_ne!(by_average.actions[0], Primitive::XMinus, "{:?}", by_average.actions);
    assert!((by_average.objective - 0.8 * 0.25).abs() < 1e-12, "{}", by_average.objective);
    let best = Mcts::new(2, 200, 9, 1)
        .with_selection(Selection::BestRollout)
        .plan(&mut Trap, &ctx)
        .unwrap();
    assert_eq!(best.actions, [Primitive::XMinus; 2]);
    assert!((best.objective - 0.8 * 0.5 * (0.0 + 1.0)).abs() < 1e-12, "{}", best.objective);
    // The answer's states are the model's for its actions.
    assert_eq!(Trap.predict(&h, &by_average.actions, 2).unwrap(), by_average.predicted);
}

#[test]
fn planners_are_deterministic_for_a_seed() {
    let path = dig_path(&PathShape::default(), Depth::Deep, 0.0, &|_| 0.10).unwrap();
    let cost = CostConfig::default();
    let h = history(start());
    let ctx = PlanContext { history: &h, path: &path, cost: &cost };
    let mut model = AnalyticModel::new(AnalyticConfig::flat(0.10)).unwrap();
    let a = RandomShooting::new(5, 500, 9).plan(&mut model, &ctx).unwrap();
    let b = RandomShooting::new(5, 500, 9).plan(&mut model, &ctx).unwrap();
    assert_eq!(a, b);
    let a = Mcts::new(5, 50, 10, 4).plan(&mut model, &ctx).unwrap();
    let b = Mcts::new(5, 50, 10, 4).plan(&mut model, &ctx).unwrap();
    assert_eq!(a, b);
}

#[test]
fn follow_tracks_the_path_within_the_primitive_granularity() {
    let path = dig_path(&PathShape::default(), Depth::Medium, 0.0, &|_| 0.10).unwrap();
    let config = AnalyticConfig::flat(-1.0); // no pile: pure kinematics
    let mut plant = AnalyticPlant::new(config, start()).unwrap();
    let mut follow = Follow::new(PrimitiveParams::default(), CostConfig::default());
    let episode = run_episode(&mut plant, &mut follow, &path, &EpisodeConfig::default()).unwrap();
    assert!(episode.reached_end && !episode.jammed, "{episode:?}");
    let worst = episode.position_errors.iter().copied().fold(0.0, f64::max);
    assert!(worst <= 0.015 + 1e-9, "worst position error {worst} m");
    assert!(episode.actions.iter().all(|a| *a != Primitive::Wiggle));
}

#[test]
fn closed_loop_wiggles_every_two_actions_and_open_loop_replays_it() {
    let path = dig_path(&PathShape::default(), Depth::Shallow, 0.0, &|_| 0.10).unwrap();
    let (params, cost) = (PrimitiveParams::default(), CostConfig::default());
    let config = AnalyticConfig::flat(-1.0);
    let mut plant = AnalyticPlant::new(config.clone(), start()).unwrap();
    let mut closed = ClosedLoop::new(params, cost);
    let episode = run_episode(&mut plant, &mut closed, &path, &EpisodeConfig::default()).unwrap();
    assert!(episode.actions.len() >= 6);
    for (i, a) in episode.actions.iter().enumerate() {
        assert_eq!(*a == Primitive::Wiggle, i % 3 == 2, "action {i}: {a:?}");
    }
    // Open loop plans the same sequence assuming perfect execution (which this plant provides).
    let mut open = OpenLoop::plan(&start(), &path, params, cost, &EpisodeConfig::default());
    assert_eq!(open.plan, episode.actions);
    let mut plant = AnalyticPlant::new(config, start()).unwrap();
    let replay = run_episode(&mut plant, &mut open, &path, &EpisodeConfig::default()).unwrap();
    assert_eq!(replay.actions, episode.actions);
}

#[test]
fn mpc_digs_the_deep_path_without_the_jams_of_follow() {
    let surface = 0.10;
    let path = dig_path(&PathShape::default(), Depth::Deep, 0.0, &|_| surface).unwrap();
    let config = AnalyticConfig::flat(surface);
    let episode_config = EpisodeConfig::default();
    let mut plant = AnalyticPlant::new(config.clone(), start()).unwrap();
    let mut follow = Follow::new(PrimitiveParams::default(), CostConfig::default());
    let follow_run = run_episode(&mut plant, &mut follow, &path, &episode_config).unwrap();
    let mut plant = AnalyticPlant::new(config.clone(), start()).unwrap();
    let model = AnalyticModel::new(config).unwrap();
    let mut mpc = MpcController::new(BruteForce { k: 3 }, model, CostConfig::default()).unwrap();
    let mpc_run = run_episode(&mut plant, &mut mpc, &path, &episode_config).unwrap();
    assert!(follow_run.jammed, "dragging 9 cm deep without wiggles jams the analytic plant");
    assert!(!mpc_run.jammed && mpc_run.reached_end, "{:?}", mpc_run.actions);
    assert!(mpc_run.mass > 0.0);
    assert_eq!(mpc.total.model_calls, mpc_run.actions.len());
}

#[test]
fn bad_input_is_a_typed_error() {
    assert!(History::padded(&[], None, 3).is_err());
    let nan = BucketState { pose: BucketPose { x: f64::NAN, ..start().pose }, force: [0.0; 3] };
    assert!(History::padded(&[nan], None, 1).is_err());
    assert!(History::padded(&[start()], Some(&[]), 1).is_err());
    let h = history(start());
    let path = straight();
    let cost = CostConfig::default();
    let ctx = PlanContext { history: &h, path: &path, cost: &cost };
    assert!(BruteForce { k: 0 }.plan(&mut free_space(), &ctx).is_err());
    assert!(Mcts::new(3, 0, 10, 0).plan(&mut free_space(), &ctx).is_err());
    assert!(
        AnalyticModel::new(AnalyticConfig { surface: vec![], ..AnalyticConfig::flat(0.0) })
            .is_err()
    );
}

#[test]
fn feed_forward_model_predicts_what_the_network_does() {
    use excavo_nn::models::{DynamicsBatch, FeedForwardConfig, Frames};
    use excavo_plan::learned::FeedForwardModel;
    let config = FeedForwardConfig {
        history: 2,
        horizon: 3,
        frame: FrameEncoderConfig {
            image: None,
            pose_feature: Some(8),
            wrench_feature: Some(8),
            latent: 8,
        },
        action_feature: 4,
        width_unit: 8,
    };
    let net = config.init(&mut excavo_nn::rng_from_seed(5)).unwrap();
    let scaling = StateScaling::identity();
    let mut model = FeedForwardModel::new(net.clone(), scaling).unwrap();
    model.chunk = 7; // several chunks, one partial
    let states = [
        start(),
        BucketState { pose: BucketPose { x: 0.59, ..start().pose }, force: [1.0, 0.0, 2.0] },
    ];
    let h = History::padded(&states, None, 2).unwrap();
    let sequences: Vec<Primitive> = (0..20).flat_map(|leaf| leaf_sequence(leaf * 31, 3)).collect();
    let ours = model.predict(&h, &sequences, 3).unwrap();
    // Directly through the network, one window per sequence.
    let poses: Vec<f32> = states.iter().flat_map(|s| s.pose.to_array().map(|v| v as f32)).collect();
    let wrenches: Vec<f32> = states.iter().flat_map(|s| s.force.map(|v| v as f32)).collect();
    let frames = Frames {
        image_features: None,
        images: None,
        poses: excavo_nn::Tensor::from_vec(&[40, 4], poses.repeat(20)).unwrap(),
        wrenches: excavo_nn::Tensor::from_vec(&[40, 3], wrenches.repeat(20)).unwrap(),
    };
    let batch =
        DynamicsBatch { batch: 20, frames, actions: sequences.iter().map(|p| p.index()).collect() };
    let direct = net.forward(&batch).unwrap();
    for (i, s) in ours.iter().enumerate() {
        let row = direct.row(i);
        let got = [s.pose.x, s.pose.y, s.pose.z, s.pose.pitch, s.force[0], s.force[1], s.force[2]];
        for (g, d) in got.iter().zip(row) {
            assert!((g - f64::from(*d)).abs() < 1e-5, "row {i}: {g} vs {d}");
        }
    }
    assert!(model.predict(&h, &sequences[..10], 5).is_err(), "the FF model's horizon is fixed");
}
