//! What a zhu-rocks run's final dynamics model predicts for each primitive at the start of the
//! evaluation paths, beside what the rock world does: one step from the approach, on fresh
//! piles of the MPC evaluation's seeds (a planner is only as good as these one-step answers).
//!
//! `cargo run --release -p excavo-plan --example model_probe -- RUN_FOLDER [PILES]`
//! (a `reproduce-paper zhu-rocks` run folder with its `train-dynamics` stage done).

use excavo_plan::DynamicsModel;
use excavo_plan::History;
use excavo_plan::dataset::{DatasetReport, WindowShape};
use excavo_plan::dynamics_study::{StudyConfig, Variant, planning_model, units};
use excavo_plan::kinematic::KinematicModel;
use excavo_plan::mpc::Plant;
use excavo_plan::mpc_evaluation::EvaluationConfig;
use excavo_plan::path::{Depth, PathShape, dig_path};
use excavo_plan::rocks_plant::RocksPlant;
use excavo_sim::rocks::{BucketState, Primitive, RocksConfig, RocksWorld, Stream};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let run = std::path::PathBuf::from(args.next().ok_or("usage: model_probe RUN_FOLDER [PILES]")?);
    let piles: usize = args.next().map_or(Ok(2), |a| a.parse())?;
    let file: toml::Value = toml::from_str(&std::fs::read_to_string(run.join("config.toml"))?)?;
    let config = file.get("config").ok_or("config.toml has no [config]")?;
    let part = |path: &[&str]| -> Result<toml::Value, String> {
        let mut v = config;
        for p in path {
            v = v.get(*p).ok_or(format!("config.toml has no {}", path.join(".")))?;
        }
        Ok(v.clone())
    };
    let study: StudyConfig = part(&["dynamics"])?.try_into()?;
    let window: WindowShape = part(&["dataset", "window"])?.try_into()?;
    let world: RocksConfig = part(&["collect", "world"])?.try_into()?;
    let shape: PathShape = part(&["collect", "path"])?.try_into()?;
    let eval: EvaluationConfig =
        part(&["mpc"]).map_or(Ok(EvaluationConfig::default()), |v| v.try_into())?;
    let stage = |name: &str| {
        std::fs::read_dir(run.join("stages")).ok().and_then(|d| {
            d.flatten().map(|e| e.path()).find(|p| p.to_string_lossy().ends_with(name))
        })
    };
    let dataset = stage("-dataset").ok_or("no dataset stage")?;
    let report: DatasetReport =
        serde_json::from_slice(&std::fs::read(dataset.join("summary.json"))?)?;
    let unit = units(&study, window)
        .into_iter()
        .find(|u| u.variant == Variant::Final)
        .ok_or("no final unit")?;
    let model_file =
        stage("-train-dynamics").ok_or("no train-dynamics stage")?.join("models/final.safetensors");
    let (mut model, camera) =
        planning_model(&study, &world.primitives, &unit, &model_file, report.scaling)?;
    let mut kinematic = KinematicModel::new(world.primitives)?;
    let row = |s: &BucketState, from: &BucketState| {
        format!(
            "dx {:+5.1} dz {:+5.1} cm  dpitch {:+5.2}  |F| {:5.1} N",
            100.0 * (s.pose.x - from.pose.x),
            100.0 * (s.pose.z - from.pose.z),
            s.pose.pitch - from.pose.pitch,
            s.force_norm()
        )
    };
    let mut lines = Vec::new();
    for depth in Depth::ALL {
        for trial in 0..piles {
            let seed = eval.pile_seed(depth, trial);
            lines.push(format!("{depth:?} path, pile {seed}:"));
            for action in Primitive::ALL {
                let mut w = RocksWorld::new(world, seed)?;
                let path = dig_path(&shape, depth, 0.0, &w.path_surface(0.0))?;
                w.move_to(path.at(0.0), 0.05, Stream::Discard)?;
                let mut plant = RocksPlant::new(w, camera);
                let (start, image) = plant.observe()?;
                let images = image.map(|i| vec![i]);
                let h = History::padded(&[start], images.as_deref(), model.history_len())?;
                let predicted = model.predict(&h, &[action], 1)?[0];
                let dead = kinematic.predict(&h, &[action], 1)?[0];
                let truth = plant.execute(action)?;
                lines.push(format!(
                    "  {action:<10?} world  {}{}\n             model  {}\n             kinem  {}",
                    row(&truth.state, &start),
                    if truth.jammed { "  JAM" } else { "" },
                    row(&predicted, &start),
                    row(&dead, &start)
                ));
            }
        }
    }
    print_lines(&lines);
    Ok(())
}

/// The example's only output.
#[allow(clippy::print_stdout)]
fn print_lines(lines: &[String]) {
    for l in lines {
        println!("{l}");
    }
}
