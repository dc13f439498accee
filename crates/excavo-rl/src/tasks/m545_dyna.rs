//! egli-m545 beyond the paper (its future work, Sec. V): Dyna-style refresh rounds of the learned
//! simulator. Each round
//! 1. deploys every policy on the machine variant it is evaluated on, for reaching episodes of
//!    its training task (new starts and goals, never Table IV's references), recorded as M545
//!    logs;
//! 2. retrains the actuator model on the excitation recording plus every deployment so far
//!    (the deployments as training rows only: the test blocks stay the recording's);
//! 3. fine-tunes each policy from its weights in the new learned simulator;
//! 4. runs the evaluation stage again ([`evaluate_tracking`]): Table IV on the machine and the
//!    same references in the learned simulator, the sim-to-real gap after the round.
//!
//! Files per round `r` in `round-<r>/`: `deployment-seed-<s>.mcap`, `actuator/` (the actuator
//! stage's files), `policy/` (the policy stage's), `traces.json`, and `round.json` when the round
//! is done. A round with its `round.json` is read back, not rerun; an unfinished one resumes from
//! the actuator's and the policies' checkpoints.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::m545_actuator::{ActuatorReport, ActuatorTraining, train_actuator_model};
use super::m545_policy::{PolicyReport, PolicyTraining, fine_tune_policy, load_policy};
use super::m545_reach::{MovingGoals, ReachConfig};
use super::m545_tracking::{
    Deployment, PolicyController, TrackingEvaluation, TrackingReport, deploy_reaching,
    evaluate_tracking,
};
use crate::checkpoint::save_json;
use crate::{Error, Progress, Result};

/// The stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynaConfig {
    /// Refresh rounds (0: none; the issue asks for at least 2).
    pub rounds: usize,
    /// Reaching episodes each policy runs on the machine per round.
    pub episodes: u64,
    /// Env steps each policy is fine-tuned per round.
    pub fine_tune_steps: u64,
    /// Seed of the deployments' starts and goals (round `r`, policy seed `s` draws from
    /// `seed + 1000 r + s`).
    pub seed: u64,
    /// The fine-tuning's moving goals (ours); none: the policy stage's. The deployments on the
    /// machine reach fixed goals either way.
    pub moving_goals: Option<MovingGoals>,
}

impl Default for DynaConfig {
    fn default() -> Self {
        Self { rounds: 2, episodes: 60, fine_tune_steps: 1_048_576, seed: 0, moving_goals: None }
    }
}

impl DynaConfig {
    /// Checks the counts.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| Error::InvalidConfig {
            field: format!("dyna.{field}"),
            reason,
        };
        if self.rounds > 20 {
            return Err(bad("rounds", format!("at most 20, got {}", self.rounds)));
        }
        if !(1..=100_000).contains(&self.episodes) {
            return Err(bad("episodes", format!("1 to 100,000, got {}", self.episodes)));
        }
        if !(1..=1_000_000_000).contains(&self.fine_tune_steps) {
            return Err(bad("fine_tune_steps", format!("1 to 1e9, got {}", self.fine_tune_steps)));
        }
        if let Some(m) = &self.moving_goals {
            m.validate().map_err(|e| e.prefixed("dyna.moving_goals."))?;
        }
        Ok(())
    }
}

/// What the stage starts from: the earlier stages' settings, results and files.
#[derive(Clone, Copy, Debug)]
pub struct DynaStart<'a> {
    /// The excitation recording (an M545 log).
    pub recording: &'a Path,
    /// The actuator stage's settings; each round retrains with them.
    pub actuator: &'a ActuatorTraining,
    /// The policy stage's settings (TRPO's, checkpoints, evaluation episodes).
    pub training: &'a PolicyTraining,
    /// The policy stage's result.
    pub policies: &'a PolicyReport,
    /// Its folder (the policy files).
    pub policy_dir: &'a Path,
    /// The evaluation stage's settings: its machine variant is the machine deployed on.
    pub evaluation: &'a TrackingEvaluation,
}

/// One policy's deployment in a round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedDeployment {
    /// The policy's seed.
    pub seed: u64,
    /// Its episodes on the machine.
    pub deployment: Deployment,
    /// The log's file name in the round's folder.
    pub log: String,
}

/// One round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DynaRound {
    /// The round (from 1).
    pub round: usize,
    /// The deployments of the policies the round started from.
    pub deployments: Vec<SeedDeployment>,
    /// The actuator model retrained on the recording and every deployment so far.
    pub actuator: ActuatorReport,
    /// The policies fine-tuned in it.
    pub policies: PolicyReport,
    /// Their evaluation on the machine and in the new learned simulator.
    pub tracking: TrackingReport,
}

/// The stage's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DynaReport {
    /// The rounds in order.
    pub rounds: Vec<DynaRound>,
}

/// The stage: `config.rounds` rounds from `start` in `dir` (module docs). `progress` gets each
/// phase's own progress in turn (the actuator's epochs, the fine-tuning's env steps, the
/// evaluation's controllers) and the rounds done between phases.
pub fn refresh_rounds(
    config: &DynaConfig,
    start: &DynaStart<'_>,
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<DynaReport> {
    config.validate()?;
    if let Some(moving) = &config.moving_goals {
        // Against the episodes it will run in (its hold inside them).
        let reach = ReachConfig { moving_goals: moving.clone(), ..start.policies.reach.clone() };
        reach.validate().map_err(|e| e.prefixed("dyna."))?;
    }
    let machine = start.evaluation.variant()?;
    let hidden = &start.training.trpo.hidden;
    let mut policies = start.policies.clone();
    let mut policy_dir = start.policy_dir.to_path_buf();
    let mut logs: Vec<PathBuf> = Vec::new();
    let mut rounds = Vec::new();
    // Four phases a round: deploy, retrain, fine-tune, evaluate.
    let total = 4 * config.rounds as u64;
    for r in 1..=config.rounds {
        let round_dir = dir.join(format!("round-{r}"));
        let done = round_dir.join("round.json");
        let phase = |k: u64| Progress::new(4 * (r as u64 - 1) + k, total, "round phases");
        if let Some(round) = super::training::finished::<DynaRound>(&done)? {
            logs.extend(round.deployments.iter().map(|d| round_dir.join(&d.log)));
            policies = round.policies.clone();
            policy_dir = round_dir.join("policy");
            rounds.push(round);
            progress(phase(4));
            continue;
        }
        create_dir(&round_dir)?;
        let mut deployments = Vec::new();
        for run in &policies.runs {
            let (policy, scaling) = load_policy(&policy_dir.join(&run.weights), hidden)?;
            let mut controller = PolicyController::new(policy, scaling, &policies.reach)?;
            let log = format!("deployment-seed-{}.mcap", run.seed);
            let seed = config.seed.wrapping_add(1000 * r as u64).wrapping_add(run.seed);
            let deployment = deploy_reaching(
                &machine,
                &policies.reach,
                &mut controller,
                config.episodes,
                seed,
                &round_dir.join(&log),
            )?;
            logs.push(round_dir.join(&log));
            deployments.push(SeedDeployment { seed: run.seed, deployment, log });
        }
        progress(phase(1));
        let actuator_dir = round_dir.join("actuator");
        create_dir(&actuator_dir)?;
        let actuator = train_actuator_model(
            start.actuator,
            start.recording,
            &logs,
            &actuator_dir,
            &mut |_| {},
        )?;
        progress(phase(2));
        let weights = actuator_dir.join(&actuator.weights);
        let tuned_dir = round_dir.join("policy");
        create_dir(&tuned_dir)?;
        let mut from = policies.clone();
        if let Some(moving) = &config.moving_goals {
            from.reach.moving_goals = moving.clone();
        }
        let tuned = fine_tune_policy(
            start.training,
            &from,
            &policy_dir,
            &weights,
            &start.actuator.hidden,
            config.fine_tune_steps,
            &tuned_dir,
            progress,
        )?;
        progress(phase(3));
        let files: Vec<(u64, PathBuf)> =
            tuned.runs.iter().map(|run| (run.seed, tuned_dir.join(&run.weights))).collect();
        let tracking = evaluate_tracking(
            start.evaluation,
            &tuned.reach,
            &weights,
            &start.actuator.hidden,
            &files,
            hidden,
            &round_dir,
            progress,
        )?;
        progress(phase(4));
        let round = DynaRound { round: r, deployments, actuator, policies: tuned, tracking };
        save_json(&done, &round)?;
        policies = round.policies.clone();
        policy_dir = tuned_dir;
        rounds.push(round);
    }
    Ok(DynaReport { rounds })
}

fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}
