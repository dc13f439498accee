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

use excavo_rl::tasks::training::{ActionGaps, greedy_episode, load_q_network};
use excavo_rl::tasks::trench3d::{Action3d, Trench3dConfig};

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
    config.max_steps = steps;
    let (trace, outcome) = greedy_episode(&q, &config, seed).map_err(|e| e.to_string())?;
    let mut lines = vec![
        "step | observation | Q (idle, fwd, back, raise F, lower F, raise R, lower R) | best - second | action | reward | x (m)"
            .to_string(),
    ];
    for (t, s) in trace.iter().enumerate() {
        let gap = s.gap().unwrap_or(f64::NAN);
        let shown = |v: &[f32]| v.iter().map(|v| format!("{v:.2}")).collect::<Vec<_>>().join(", ");
        lines.push(format!(
            "{t} | {} | {} | {gap:.3} | {:?} | {:.2} | {:.3}",
            shown(&s.obs),
            shown(&s.values),
            Action3d::ALL[s.action],
            s.reward,
            s.x_m,
        ));
    }
    if let Some(g) = ActionGaps::of(&trace) {
        lines.push(format!(
            "ended after {} steps: {outcome:?}; median gap {:.3}, largest value {:.1}",
            g.steps, g.median_gap, g.max_value
        ));
    }
    print_lines(&lines);
    Ok(())
}
