//! How the planners' objective weighs progress against tracking on our paths: brute force
//! k = 5 over the kinematic model (no learned model needed) on piles of seed 303 (tuning
//! piles: neither the evaluation's, seed 202, nor a profile's collection's), for
//! each progress weight `w1` asked for (the paper's is 0.8), with the tracking and force
//! weights the paper's. Per path: jams, height above the path, weight per action, position
//! error and primitives executed.
//!
//! `cargo run --release -p excavo-plan --example objective_ablation -- OUT W1S [PILES]`
//! with W1S comma-separated (e.g. `/tmp/abl 0.8,0.2 5`).

use excavo_plan::PlannerConfig;
use excavo_plan::cost::CostConfig;
use excavo_plan::mpc_evaluation::{EvaluationConfig, MethodConfig, PlanningModel, evaluate};
use excavo_plan::path::Depth;
use excavo_sim::rocks::RocksConfig;
use excavo_sim::stage::Shard;

#[allow(clippy::print_stdout)]
fn print_lines(lines: &[String]) {
    for l in lines {
        println!("{l}");
    }
}

/// The piles' seed: not Table II's.
const TUNING_SEED: u64 = 303;

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: objective_ablation OUT W1S [PILES]";
    let out = std::path::PathBuf::from(args.next().ok_or(usage)?);
    let weights: Vec<f64> =
        args.next().ok_or(usage)?.split(',').map(|w| w.trim().parse()).collect::<Result<_, _>>()?;
    let piles: usize = args.next().map_or(Ok(5), |a| a.parse())?;
    let world = RocksConfig::default();
    for w1 in weights {
        let mut cost = CostConfig::default();
        cost.weights[0] = w1;
        let config = EvaluationConfig {
            trials: piles,
            images: false,
            methods: vec![MethodConfig::Mpc {
                planner: PlannerConfig::BruteForce { horizon: 5 },
                model: PlanningModel::Kinematics,
            }],
            cost,
            seed: TUNING_SEED,
            ..EvaluationConfig::default()
        };
        let dir = out.join(format!("w1-{w1}"));
        let summary = evaluate(&config, &world, None, Shard::WHOLE, &dir, &mut |_| {})?;
        let mut lines = Vec::new();
        for depth in Depth::ALL {
            let t: Vec<_> = summary.trials.iter().filter(|t| t.depth == depth).collect();
            let ran = || t.iter().filter(|t| !t.jammed);
            lines.push(format!(
                "w1 {w1} {depth:?}: jams {}/{}, height above path {:+.1} cm, {:.2} g/a, position error {:.1} cm, {:.0} primitives",
                t.iter().filter(|t| t.jammed).count(),
                t.len(),
                mean(t.iter().filter_map(|t| t.height_above_path_cm)),
                mean(t.iter().map(|t| t.grams_per_action)),
                mean(ran().filter_map(|t| t.position_error_cm)),
                mean(t.iter().map(|t| t.actions as f64)),
            ));
        }
        print_lines(&lines);
    }
    Ok(())
}
