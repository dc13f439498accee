//! TRPO on Pendulum-v1 with sb3-contrib's default settings and a seed; prints evaluations.
//!
//! `cargo run --release -p excavo-rl --example trpo_pendulum -- 0 200000`
#![allow(clippy::print_stdout)]

use excavo_rl::envs::pendulum_v1;
use excavo_rl::trpo::{Trpo, TrpoConfig};

fn main() -> excavo_rl::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let steps: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200_000);
    let config = TrpoConfig { total_steps: steps, seed, ..TrpoConfig::sb3_default() };
    let start = std::time::Instant::now();
    let mut trpo = Trpo::new(config, pendulum_v1(), pendulum_v1())?;
    trpo.train(u64::MAX, &mut |_, _| {}, &mut |_| {})?;
    let secs = start.elapsed().as_secs_f64();
    for (step, ret) in trpo.log().series("eval_return") {
        println!("step {step:>7}  eval return {ret:>8.1}");
    }
    println!(
        "final training return (last 10 episodes) {:.1}",
        trpo.log().recent_return(10).unwrap_or(f64::NAN)
    );
    println!("{steps} steps in {secs:.2} s ({:.0} steps/s)", steps as f64 / secs);
    Ok(())
}
