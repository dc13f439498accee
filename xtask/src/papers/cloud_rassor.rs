//! cloud-rassor's pipeline: a scripted cycle in each simulator (the simulator check), tabular
//! Q-learning in the 2D trenching task, DQN in the 3D one, and the evaluation trials of the
//! learned policy, the auto-dig routine and the teleoperator model, reported as the paper's
//! efficiency, balance and charge table with Figs. 6-7 and 11-16 (`report`).

mod report;

use excavo_rl::tasks::training::{
    self, DqnTraining3d, QTraining2d, SeedRun3d, Training, greedy_policy, load_q_network,
};
use excavo_rl::tasks::trials::{self, EvaluationConfig, Policy};
use excavo_sim::regolith::{self, Config2d, Config3d, CycleScript};
use serde::{Deserialize, Serialize};

use crate::pipeline::{Paper, RunView, Sharding, Stage, StageEnv, StageOutput};
use crate::profile::Profile;
use crate::report::Section;

/// The pipeline.
pub(crate) struct CloudRassor;

/// Its config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Config {
    /// The 2D cycle.
    pub(crate) cycle_2d: CycleScript,
    /// The 3D cycle.
    pub(crate) cycle_3d: CycleScript,
    /// The 2D simulator of the cycle (excavo's default unless given).
    #[serde(default)]
    pub(crate) sim2d: Config2d,
    /// The 3D simulator of the cycle (excavo's default unless given).
    #[serde(default)]
    pub(crate) sim3d: Config3d,
    /// Q-learning in the 2D task.
    pub(crate) train_2d: QTraining2d,
    /// DQN in the 3D task.
    pub(crate) train_3d: DqnTraining3d,
    /// The trials, in the 3D task DQN learnt.
    pub(crate) evaluate: EvaluationConfig,
}

impl Paper for CloudRassor {
    type Config = Config;
    const NAME: &'static str = "cloud-rassor";
    const TITLE: &'static str =
        "cloud-rassor — Towards Autonomous Lunar Resource Excavation via Deep RL";

    fn profile(profile: Profile) -> &'static str {
        crate::profiles!("cloud-rassor", profile)
    }

    fn validate(config: &Config) -> anyhow::Result<()> {
        config.cycle_2d.validate()?;
        config.cycle_3d.validate()?;
        config.sim2d.validate()?;
        config.sim3d.validate()?;
        config.train_2d.validate()?;
        config.train_3d.validate()?;
        config.evaluate.validate()?;
        Ok(())
    }

    fn stages() -> Vec<Stage<Config>> {
        vec![
            Stage {
                name: "cycle-2d",
                inputs: &[],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::json!({ "script": c.cycle_2d, "sim": c.sim2d })),
                run: cycle_2d,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "cycle-3d",
                inputs: &[],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::json!({ "script": c.cycle_3d, "sim": c.sim3d })),
                run: cycle_3d,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "train-2d",
                inputs: &[],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::to_value(&c.train_2d)?),
                run: train_2d,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "train-3d",
                inputs: &[],
                sharding: Sharding::None,
                config: |c| Ok(serde_json::to_value(&c.train_3d)?),
                run: train_3d,
                merge: None,
                resume_ignores: &[],
            },
            Stage {
                name: "evaluate",
                inputs: &["train-3d"],
                sharding: Sharding::None,
                config: |c| {
                    Ok(serde_json::json!({ "task": c.train_3d.task, "evaluate": c.evaluate }))
                },
                run: evaluate,
                merge: None,
                resume_ignores: &[],
            },
        ]
    }

    fn report(view: &RunView<'_, Config>) -> anyhow::Result<Section> {
        report::section(view)
    }
}

fn cycle_2d(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let log = env.file("cycle2d.mcap");
    let s = regolith::run_cycle_2d(&config.sim2d, &config.cycle_2d, &log, env.sink())?;
    StageOutput::new(&s, &[("steps", s.steps as f64)])
}

fn cycle_3d(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let log = env.file("cycle3d.mcap");
    let s = regolith::run_cycle_3d(&config.sim3d, &config.cycle_3d, &log, env.sink())?;
    StageOutput::new(&s, &[("steps", s.steps as f64)])
}

fn train_2d(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let dir = env.dir.clone();
    let t = training::train_q_2d(&config.train_2d, &dir, env.sink())?;
    let steps = config.train_2d.steps * config.train_2d.seeds.len() as u64;
    StageOutput::new(&t, &[("env_steps", steps as f64)])
}

fn train_3d(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let dir = env.dir.clone();
    let t = training::train_dqn_3d(&config.train_3d, &dir, env.sink())?;
    let steps = config.train_3d.dqn.total_steps * config.train_3d.seeds.len() as u64;
    StageOutput::new(&t, &[("env_steps", steps as f64)])
}

fn evaluate(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let trained = env.inputs.get("train-3d").cloned().ok_or_else(|| anyhow::anyhow!("train-3d"))?;
    let runs: Training<SeedRun3d> = serde_json::from_slice(
        &std::fs::read(trained.join("summary.json"))
            .map_err(|e| anyhow::anyhow!("{}: {e}", trained.display()))?,
    )?;
    let hidden = &config.train_3d.dqn.hidden;
    let mut policies = runs
        .runs
        .iter()
        .map(|r| Ok(greedy_policy(load_q_network(&trained.join(&r.weights), hidden)?)))
        .collect::<anyhow::Result<Vec<Policy<'static>>>>()?;
    let dir = env.dir.clone();
    let e =
        trials::evaluate(&config.train_3d.task, &config.evaluate, &mut policies, &dir, env.sink())?;
    let n = e.learner.trials.len() + e.auto_dig.trials.len() + e.teleoperation.trials.len();
    StageOutput::new(&e, &[("trials", n as f64)])
}
