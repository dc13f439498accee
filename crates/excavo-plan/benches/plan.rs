//! Criterion benches of one planner decision: brute force over the prefix tree (analytic and
//! learned model), random shooting and MCTS with the paper's 20,000-sequence budget at k = 7
//! (learned model, hidden 128, one thread). `cargo xtask bench plan` compares with PyTorch.

use criterion::{Criterion, criterion_group, criterion_main};
use excavo_nn::models::Seq2SeqConfig;
use excavo_plan::analytic::{AnalyticConfig, AnalyticModel};
use excavo_plan::cost::CostConfig;
use excavo_plan::learned::{Seq2SeqModel, StateScaling};
use excavo_plan::path::{Depth, PathShape, dig_path};
use excavo_plan::{BruteForce, DynamicsModel, History, Mcts, PlanContext, Planner, RandomShooting};
use excavo_sim::rocks::{BucketPose, BucketState};

fn learned(k: usize) -> Seq2SeqModel {
    let net = Seq2SeqConfig::zhu_rocks(k, false).init(&mut excavo_nn::rng_from_seed(1)).unwrap();
    Seq2SeqModel::new(net, StateScaling::identity()).unwrap()
}

fn decide(c: &mut Criterion, name: &str, planner: &mut dyn Planner, model: &mut dyn DynamicsModel) {
    let path = dig_path(&PathShape::default(), Depth::Medium, 0.0, &|_| 0.10).unwrap();
    let cost = CostConfig::default();
    let start =
        BucketState { pose: BucketPose { x: 0.61, y: 0.0, z: 0.11, pitch: 0.0 }, force: [0.0; 3] };
    let history = History::padded(&[start], None, model.history_len()).unwrap();
    let ctx = PlanContext { history: &history, path: &path, cost: &cost };
    c.bench_function(name, |b| b.iter(|| planner.plan(model, &ctx).unwrap()));
}

fn planners(c: &mut Criterion) {
    let mut analytic = AnalyticModel::new(AnalyticConfig::flat(0.10)).unwrap();
    decide(c, "brute_force_k5_analytic", &mut BruteForce { k: 5 }, &mut analytic);
    let mut group_model = learned(5);
    decide(c, "brute_force_k5_seq2seq", &mut BruteForce { k: 5 }, &mut group_model);
    let mut model7 = learned(7);
    decide(
        c,
        "random_shooting_k7_20000_seq2seq",
        &mut RandomShooting::new(7, 20_000, 1),
        &mut model7,
    );
    decide(c, "mcts_k7_1000x20_seq2seq", &mut Mcts::new(7, 1_000, 20, 1), &mut model7);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = planners
}
criterion_main!(benches);
