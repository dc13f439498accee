//! The Q-values a trained 3D trenching policy acts on, step by step along one greedy episode:
//! the observation, the seven action values, the gap between the best and the second best, the
//! action taken, the reward and the chassis position. It shows how close the actions' values
//! are where a policy goes wrong (leaving the dig site, digging in place), and a network whose
//! values have diverged (the return is at most about 1 / (1 - gamma) = 100).
//!
//! `cargo run --release -p excavo-rl --example q_values -- POLICY [ARM_STEP] [START_X] [SCALE] [STEPS] [SEED]`
//! with POLICY a `dqn3d-seed-N.safetensors` of `04-train-3d` (hidden 64 x 64, the paper's),
//! ARM_STEP (rad, 0.04), START_X (m, 2.125), SCALE the observation scale as four
//! comma-separated factors (1,1,1,1), STEPS (1000) and SEED (0) as the run trained them.

use std::path::PathBuf;

use excavo_nn::Tensor;
use excavo_rl::Env;
use excavo_rl::tasks::training::load_q_network;
use excavo_rl::tasks::trench3d::{Action3d, Trench3d, Trench3dConfig};

#[allow(clippy::print_stdout)]
fn print_lines(lines: &[String]) {
    for l in lines {
        println!("{l}");
    }
}

fn arg<T: std::str::FromStr>(
    args: &[String],
    i: usize,
    what: &str,
    default: T,
) -> Result<T, String> {
    args.get(i).map_or(Ok(default), |a| a.parse().map_err(|_| format!("{what}: cannot read {a:?}")))
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(policy) = args.first().map(PathBuf::from) else {
        return Err("usage: q_values POLICY [ARM_STEP] [START_X] [SCALE] [STEPS] [SEED]".into());
    };
    let mut config =
        Trench3dConfig { arm_step: arg(&args, 1, "ARM_STEP", 0.04)?, ..Trench3dConfig::default() };
    config.sim.start[0] = arg(&args, 2, "START_X", config.sim.start[0])?;
    if let Some(scale) = args.get(3) {
        let factors: Vec<f64> = scale
            .split(',')
            .map(|v| v.parse().map_err(|_| format!("SCALE: cannot read {v:?}")))
            .collect::<Result<_, _>>()?;
        config.observation_scale =
            factors.try_into().map_err(|_| "SCALE: four factors".to_string())?;
    }
    let steps: u64 = arg(&args, 4, "STEPS", 1000)?;
    let seed: u64 = arg(&args, 5, "SEED", 0)?;
    let q = load_q_network(&policy, &[64, 64]).map_err(|e| e.to_string())?;
    let mut env = Trench3d::new(config).map_err(|e| e.to_string())?;
    let (mut obs, _) = env.reset(Some(seed)).map_err(|e| e.to_string())?;
    let mut lines = vec!["step | observation | Q (idle, fwd, back, raise F, lower F, raise R, lower R) | best - second | action | reward | x (m)".to_string()];
    for t in 0..steps {
        let x = Tensor::from_vec(&[1, obs.len()], obs.clone()).map_err(|e| e.to_string())?;
        let values = q.forward(&x).map_err(|e| e.to_string())?.data().to_vec();
        let action = excavo_rl::dqn::greedy_action(&q, &obs).map_err(|e| e.to_string())?;
        let mut sorted = values.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        let step = env.step(&action).map_err(|e| e.to_string())?;
        let x_m = step.info.get("x_m").copied().unwrap_or(f64::NAN);
        let shown: Vec<String> = values.iter().map(|v| format!("{v:.2}")).collect();
        let obs_shown: Vec<String> = obs.iter().map(|v| format!("{v:.2}")).collect();
        lines.push(format!(
            "{t} | {} | {} | {:.3} | {:?} | {:.2} | {x_m:.3}",
            obs_shown.join(", "),
            shown.join(", "),
            sorted[0] - sorted[1],
            Action3d::ALL[action],
            step.reward,
        ));
        obs = step.obs;
        if step.terminated || step.truncated {
            lines.push(format!("ended after {} steps: {:?}", t + 1, env.outcome()));
            break;
        }
    }
    print_lines(&lines);
    Ok(())
}
