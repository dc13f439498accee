//! The excavo side of `cargo xtask bench rl`: one training run, timed in-process, reported as
//! one JSON line (the same fields as `benches/sb3_bench.py` prints).
//!
//! The periodic evaluations run between training chunks and are timed apart (`eval_s`), so that
//! `wall_s` is training alone, as on the stable-baselines3 side; they use their own env and the
//! greedy / mean action, so the training run is the same as with the trainers' built-in
//! evaluation.
//!
//! `rl_bench dqn-cartpole --preset zoo|cloud-rassor --seed S --steps N`
//! `rl_bench trpo-pendulum --seed S --steps N`
#![allow(clippy::print_stdout)]

use std::time::Instant;

use excavo_rl::dqn::{Dqn, DqnConfig};
use excavo_rl::envs::{cartpole_v1, pendulum_v1};
use excavo_rl::log::TrainingLog;
use excavo_rl::trpo::{Trpo, TrpoConfig};
use excavo_rl::{Agent, dqn::EVAL_SEED_OFFSET};

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> excavo_rl::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scenario = args.first().cloned().unwrap_or_else(|| "dqn-cartpole".into());
    let seed: u64 = arg(&args, "--seed", 0);
    let preset: String = arg(&args, "--preset", "zoo".to_string());
    let mut eval_s = 0.0;
    let mut evals: Vec<(u64, f64)> = Vec::new();
    let mut train_s = 0.0;
    let (log, steps): (TrainingLog, u64) = match scenario.as_str() {
        "dqn-cartpole" => {
            let base = match preset.as_str() {
                "cloud-rassor" => DqnConfig::cloud_rassor(),
                _ => DqnConfig::cartpole_zoo(),
            };
            let steps = arg(&args, "--steps", base.total_steps);
            // Keep the preset's epsilon decay in steps whatever the budget.
            let decay_steps = base.exploration_fraction * base.total_steps as f64;
            let every = base.eval_every;
            let config = DqnConfig {
                total_steps: steps,
                exploration_fraction: (decay_steps / steps as f64).min(1.0),
                seed,
                eval_every: 0,
                ..base
            };
            let episodes = config.eval_episodes;
            let mut agent = Dqn::new(config, cartpole_v1(), cartpole_v1())?;
            while agent.steps() < steps {
                let t = Instant::now();
                agent.learn((agent.steps() / every + 1) * every, &mut ())?;
                train_s += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let eval = agent.evaluate(episodes, seed.wrapping_add(EVAL_SEED_OFFSET))?;
                evals.push((agent.steps(), eval.mean_return()));
                eval_s += t.elapsed().as_secs_f64();
            }
            (agent.log().clone(), steps)
        }
        "trpo-pendulum" => {
            let steps = arg(&args, "--steps", 200_000);
            let base = TrpoConfig::pendulum();
            let every = base.eval_every;
            let episodes = base.eval_episodes;
            let config = TrpoConfig { total_steps: steps, seed, eval_every: 0, ..base };
            let mut agent = Trpo::new(config, pendulum_v1(), pendulum_v1())?;
            while agent.steps() < steps {
                let t = Instant::now();
                agent.learn((agent.steps() / every + 1) * every, &mut ())?;
                train_s += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let eval = agent.evaluate(episodes, seed.wrapping_add(EVAL_SEED_OFFSET))?;
                evals.push((agent.steps(), eval.mean_return()));
                eval_s += t.elapsed().as_secs_f64();
            }
            (agent.log().clone(), agent.steps())
        }
        other => {
            return Err(excavo_rl::Error::InvalidConfig {
                field: "scenario".into(),
                reason: format!("unknown scenario {other}"),
            });
        }
    };
    let wall = train_s;
    let best_eval = evals.iter().map(|e| e.1).reduce(f64::max);
    let line = serde_json::json!({
        "impl": "excavo",
        "scenario": scenario,
        "preset": preset,
        "seed": seed,
        "steps": steps,
        "wall_s": wall,
        "eval_s": eval_s,
        "steps_per_s": steps as f64 / wall,
        "final_return": log.recent_return(100),
        "best_eval": best_eval,
        "final_eval": evals.last().map(|e| e.1),
    });
    println!("{line}");
    Ok(())
}
