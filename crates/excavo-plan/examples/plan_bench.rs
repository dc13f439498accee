//! The excavo side of `cargo xtask bench plan`: one planner decision with the learned
//! `Seq2SeqDynamics` (hidden 128, l = 7, no vision), timed in-process, as one JSON line
//! `{"impl", "scenario", "threads", "seconds", "median_s"}` (the fields `pytorch_bench.py` prints).
//!
//! Scenarios: `brute-force-k5` (all 59,049 sequences through the prefix tree), `random-shooting-k7`
//! (20,000 sequences), `mcts-k7` (1,000 expansions x 20 rollouts). A decision includes encoding
//! the history and scoring every sequence with the paper's cost.
//!
//! Usage: `plan_bench <scenario> [--threads N] [--reps R]`
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::time::Instant;

use excavo_nn::models::Seq2SeqConfig;
use excavo_plan::cost::CostConfig;
use excavo_plan::learned::{Seq2SeqModel, StateScaling};
use excavo_plan::path::{Depth, PathShape, dig_path};
use excavo_plan::{BruteForce, History, Mcts, PlanContext, Planner, RandomShooting};
use excavo_sim::rocks::{BucketPose, BucketState};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scenario = args.get(1).cloned().unwrap_or_else(|| "brute-force-k5".into());
    let opt = |name: &str, default: usize| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let threads = opt("--threads", 1);
    excavo_nn::set_num_threads(threads);
    let (k, mut planner): (usize, Box<dyn Planner>) = match scenario.as_str() {
        "brute-force-k5" => (5, Box::new(BruteForce { k: 5 })),
        "random-shooting-k7" => (7, Box::new(RandomShooting::new(7, 20_000, 1))),
        "mcts-k7" => (7, Box::new(Mcts::new(7, 1_000, 20, 1))),
        other => {
            eprintln!("unknown scenario {other}");
            std::process::exit(2);
        }
    };
    let net = Seq2SeqConfig::zhu_rocks(k, false).init(&mut excavo_nn::rng_from_seed(1)).unwrap();
    let scaling = StateScaling {
        mean: [0.5, 0.0, 0.08, 0.1, 0.0, 0.0, 5.0],
        std: [0.05, 0.02, 0.03, 0.2, 5.0, 5.0, 10.0],
    };
    let mut model = Seq2SeqModel::new(net, scaling).unwrap();
    let path = dig_path(&PathShape::default(), Depth::Medium, 0.0, &|_| 0.10).unwrap();
    let cost = CostConfig::default();
    let states: Vec<BucketState> = (0..7)
        .map(|i| BucketState {
            pose: BucketPose {
                x: 0.61 - 0.015 * i as f64,
                y: 0.0,
                z: 0.11 - 0.01 * i as f64,
                pitch: 0.0,
            },
            force: [0.5 * i as f64, 0.0, 2.0 * i as f64],
        })
        .collect();
    let reps = opt("--reps", 5);
    let seconds: Vec<f64> = (0..reps)
        .map(|rep| {
            // A new history every decision, as in the MPC loop (no cached encoding).
            let mut s = states.clone();
            s[6].force[2] += rep as f64;
            let history = History::padded(&s, None, 7).unwrap();
            let ctx = PlanContext { history: &history, path: &path, cost: &cost };
            let t = Instant::now();
            let plan = planner.plan(&mut model, &ctx).unwrap();
            std::hint::black_box(&plan);
            t.elapsed().as_secs_f64()
        })
        .collect();
    let mut sorted = seconds.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    println!(
        "{{\"impl\":\"excavo\",\"scenario\":\"{scenario}\",\"threads\":{threads},\"seconds\":{seconds:?},\"median_s\":{median}}}"
    );
}
