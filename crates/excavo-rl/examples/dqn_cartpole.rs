//! DQN on CartPole-v1 with a preset (`zoo` or `cloud-rassor`) and a seed; prints evaluations.
//!
//! `cargo run --release -p excavo-rl --example dqn_cartpole -- zoo 0 100000`
#![allow(clippy::print_stdout)]

use excavo_rl::dqn::{Dqn, DqnConfig};
use excavo_rl::envs::cartpole_v1;

fn main() -> excavo_rl::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map_or("zoo", String::as_str);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let steps: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let mut config = match preset {
        "cloud-rassor" => DqnConfig::cloud_rassor(),
        _ => DqnConfig::cartpole_zoo(),
    };
    if let Some(fraction) = args.get(4).and_then(|s| s.parse().ok()) {
        config.exploration_fraction = fraction;
    }
    config.total_steps = steps;
    config.seed = seed;
    let start = std::time::Instant::now();
    let mut dqn = Dqn::new(config, cartpole_v1(), cartpole_v1())?;
    dqn.train(u64::MAX, &mut |_| {})?;
    let secs = start.elapsed().as_secs_f64();
    for (step, ret) in dqn.log().series("eval_return") {
        println!("step {step:>7}  eval return {ret:>6.1}");
    }
    println!("{steps} steps in {secs:.2} s ({:.0} steps/s)", steps as f64 / secs);
    Ok(())
}
