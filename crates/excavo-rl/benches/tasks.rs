//! Training throughput of the cloud-rassor tasks on one core: tabular Q-learning in the 2D task
//! (target: at least 10^6 env steps per second; the paper reports about 10^5 for its simulator
//! alone) and DQN in the 3D task (env steps of 12 physics frames each, with a gradient step per
//! env step; the full profile's 189,000 steps per seed must fit the 30-minute budget).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use excavo_rl::Agent;
use excavo_rl::dqn::{Dqn, DqnConfig};
use excavo_rl::schedule::Schedule;
use excavo_rl::tabular::{QLearner, QLearningConfig};
use excavo_rl::tasks::trench2d::{Trench2d, Trench2dConfig};
use excavo_rl::tasks::trench3d::{Trench3d, Trench3dConfig};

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

criterion_group!(benches, q_learning_2d, dqn_3d);
criterion_main!(benches);
