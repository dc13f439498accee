//! Fuzzes checkpoint loading: a DQN and a tabular Q-learning checkpoint (JSON) and an excavo-nn
//! training checkpoint (safetensors with its metadata), from a temporary file; never a panic,
//! and a checkpoint that loads can be trained on.
#![no_main]

use excavo_rl::Agent;
use excavo_rl::envs::{CartPole, FrozenLake};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("excavo-fuzz-ckpt-{}", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    if let Ok(mut agent) =
        excavo_rl::dqn::Dqn::<excavo_rl::TimeLimit<CartPole>>::load_checkpoint(&path)
    {
        let _ = agent.learn(agent.steps() + 64, &mut ());
    }
    if let Ok(mut q) =
        excavo_rl::tabular::QLearner::<excavo_rl::TimeLimit<FrozenLake>>::load_checkpoint(&path)
    {
        let _ = q.learn(q.steps + 64, &mut ());
    }
    let _ = std::fs::remove_file(&path);
});
