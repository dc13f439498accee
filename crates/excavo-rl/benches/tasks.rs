//! Training throughput of the cloud-rassor tasks on one core: tabular Q-learning in the 2D task
//! (target: at least 10^6 env steps per second; the paper reports about 10^5 for its simulator
//! alone) and DQN in the 3D task (env steps of 12 physics frames each, with a gradient step per
//! env step; the full profile's 189,000 steps per seed must fit the 30-minute budget).
//!
//! egli-m545's learned simulator: agent steps (10 evaluations of the 186 -> 3 x 128 -> 4
//! actuator MLP each, about 1.1 MFLOP) of 64 arms batched through one model evaluation per
//! 10 ms (target: 5 * 10^4 agent steps per second on 2 cores), and of one arm alone (the TRPO
//! training env).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use excavo_rl::dqn::{Dqn, DqnConfig};
use excavo_rl::schedule::Schedule;
use excavo_rl::tabular::{QLearner, QLearningConfig};
use excavo_rl::tasks::m545_reach::{M545Reach, ReachBatch, ReachConfig};
use excavo_rl::tasks::m545_sim::ActuatorModel;
use excavo_rl::tasks::trench2d::{Trench2d, Trench2dConfig};
use excavo_rl::tasks::trench3d::{Trench3d, Trench3dConfig};
use excavo_rl::{Agent, Env};

fn q_learning_2d(c: &mut Criterion) {
    let mut group = c.benchmark_group("trench2d");
    let n = 500_000u64;
    group.throughput(Throughput::Elements(n));
    group.sample_size(10);
    let config = QLearningConfig {
        epsilon: Schedule::Linear { start: 1.0, end: 0.05, duration: 500.0 },
        ..QLearningConfig::default()
    };
    group.bench_function("q_learning_env_steps", |b| {
        b.iter(|| {
            let env = Trench2d::new(Trench2dConfig::default()).unwrap();
            let mut learner = QLearner::new(config.clone(), env.clone(), env).unwrap();
            learner.learn(n, &mut ()).unwrap();
            learner.steps
        })
    });
    group.finish();
}

fn dqn_3d(c: &mut Criterion) {
    let mut group = c.benchmark_group("trench3d");
    let n = 1_000u64;
    group.throughput(Throughput::Elements(n));
    group.sample_size(10);
    let task = Trench3dConfig { max_steps: 200, ..Trench3dConfig::default() };
    let config = DqnConfig { total_steps: n, learning_starts: 100, ..DqnConfig::cloud_rassor() };
    group.bench_function("dqn_env_steps", |b| {
        b.iter(|| {
            let envs = (Trench3d::new(task.clone()).unwrap(), Trench3d::new(task.clone()).unwrap());
            let mut dqn = Dqn::new(config.clone(), envs.0, envs.1).unwrap();
            dqn.learn(n, &mut ()).unwrap();
            dqn.steps()
        })
    });
    group.finish();
}

/// An actuator model of the paper's size whose outputs are small (so that arms rarely end their
/// episodes): the speed does not depend on the weights' values.
fn actuator_model() -> ActuatorModel {
    use excavo_nn::layers::MlpConfig;
    use excavo_sim::hydraulic::actuator_data::{FEATURES, Normalisation};
    let mlp = MlpConfig::relu(FEATURES, &[128, 128, 128], 4)
        .init(&mut excavo_rl::rng_from_seed(0))
        .unwrap();
    let stats = |n: usize, std: f32| Normalisation { mean: vec![0.0; n], std: vec![std; n] };
    ActuatorModel::new(mlp, vec![128, 128, 128], stats(FEATURES, 1.0), stats(4, 1e-5)).unwrap()
}

fn m545_reach(c: &mut Criterion) {
    let mut group = c.benchmark_group("m545_reach");
    group.sample_size(10);
    let config = ReachConfig::default();
    let (arms, steps) = (64usize, 20usize);
    group.throughput(Throughput::Elements((arms * steps) as u64));
    let mut batch = ReachBatch::new(config.clone(), actuator_model(), arms, 0).unwrap();
    let actions = vec![vec![0.1f32; 4]; arms];
    group.bench_function("batch_64_agent_steps", |b| {
        b.iter(|| {
            for _ in 0..steps {
                batch.step(&actions).unwrap();
            }
        })
    });
    let single_steps = 200u64;
    group.throughput(Throughput::Elements(single_steps));
    let mut env = M545Reach::new(config, actuator_model(), 0).unwrap();
    env.reset(Some(0)).unwrap();
    group.bench_function("single_arm_agent_steps", |b| {
        b.iter(|| {
            for _ in 0..single_steps {
                if env.step(&[0.1; 4]).unwrap().done() {
                    env.reset(None).unwrap();
                }
            }
        })
    });
    group.finish();
}

criterion_group!(benches, q_learning_2d, dqn_3d, m545_reach);
criterion_main!(benches);
