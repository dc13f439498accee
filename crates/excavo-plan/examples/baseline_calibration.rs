//! The calibration behind the rock world's pile size and jam threshold: Table II's three
//! baselines (Follow, Closed-loop, Open-loop; no model needed) on fresh evaluation piles, for
//! each rock count and jam force asked for, beside the paper's jam rates. Also where each
//! path's drag lies above the bin's floor on those piles (a path below the floor cannot be
//! followed by any controller).
//!
//! `cargo run --release -p excavo-plan --example baseline_calibration -- OUT COUNTS FORCES [PILES]`
//! with COUNTS and FORCES comma-separated (e.g. `/tmp/cal 120,180 30,35 6`).

use excavo_plan::mpc_evaluation::{EvaluationConfig, MethodConfig, evaluate};
use excavo_plan::path::{Depth, Phase, dig_path};
use excavo_sim::rocks::{RocksConfig, RocksWorld};
use excavo_sim::stage::Shard;

/// The paper's jam rates (Table II) of Follow, Closed-loop, Open-loop on the shallow, medium
/// and deep paths.
const PAPER: [[f64; 3]; 3] = [[0.5, 0.6, 1.0], [0.1, 0.2, 0.6], [0.1, 0.1, 0.3]];

#[allow(clippy::print_stdout)]
fn print_lines(lines: &[String]) {
    for l in lines {
        println!("{l}");
    }
}

fn list<T: std::str::FromStr>(arg: Option<String>, what: &str) -> Result<Vec<T>, String> {
    let arg =
        arg.ok_or(format!("usage: baseline_calibration OUT COUNTS FORCES [PILES] ({what})"))?;
    arg.split(',').map(|v| v.trim().parse().map_err(|_| format!("bad {what}: {v}"))).collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().ok_or("usage: OUT COUNTS FORCES [PILES]")?);
    let counts: Vec<usize> = list(args.next(), "COUNTS")?;
    let forces: Vec<f64> = list(args.next(), "FORCES")?;
    let piles: usize = args.next().map_or(Ok(6), |a| a.parse())?;
    let config = EvaluationConfig {
        trials: piles,
        images: false,
        methods: vec![MethodConfig::Follow, MethodConfig::ClosedLoop, MethodConfig::OpenLoop],
        ..EvaluationConfig::default()
    };
    for &count in &counts {
        let mut world = RocksConfig::default();
        world.rocks.count = count;
        let mut lines = Vec::new();
        for depth in Depth::ALL {
            let mut lowest = Vec::new();
            for trial in 0..piles {
                let w = RocksWorld::new(world, config.pile_seed(depth, trial))?;
                let path = dig_path(&config.path, depth, 0.0, &w.path_surface(0.0))?;
                let drag = path.waypoints().iter().filter(|p| p.phase != Phase::Dig);
                lowest.push(100.0 * drag.map(|p| p.z).fold(f64::INFINITY, f64::min));
            }
            let mean = lowest.iter().sum::<f64>() / lowest.len() as f64;
            let below = lowest.iter().filter(|z| **z < 0.0).count();
            lines.push(format!(
                "{count} rocks, {depth:?}: drag {mean:+.1} cm above the floor ({below}/{piles} below)"
            ));
        }
        print_lines(&lines);
        for &force in &forces {
            world.bucket.jam_force = force;
            let dir = out.join(format!("rocks-{count}-jam-{force}"));
            let summary = evaluate(&config, &world, None, Shard::WHOLE, &dir, &mut |_| {})?;
            let mut distance = 0.0;
            let mut lines = Vec::new();
            for (m, method) in config.methods.iter().enumerate() {
                let mut cells = Vec::new();
                for (d, depth) in Depth::ALL.iter().enumerate() {
                    let name = method.name();
                    let trials: Vec<_> = summary
                        .trials
                        .iter()
                        .filter(|t| t.method == name && t.depth == *depth)
                        .collect();
                    let jams = trials.iter().filter(|t| t.jammed).count();
                    let grams = trials.iter().map(|t| t.grams_per_action).sum::<f64>()
                        / trials.len().max(1) as f64;
                    distance += (jams as f64 - PAPER[m][d] * piles as f64).abs();
                    cells.push(format!("{depth:?} {jams}/{} {grams:.2} g/a", trials.len()));
                }
                lines.push(format!(
                    "{count} rocks {force} N {}: {}",
                    method.name(),
                    cells.join(", ")
                ));
            }
            lines.push(format!(
                "{count} rocks {force} N: summed |jams - paper's| over the 9 cells {distance:.1}"
            ));
            print_lines(&lines);
        }
    }
    Ok(())
}
