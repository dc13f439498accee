//! egli-m545's policy stage (Sec. III-D): TRPO + GAE in the learned simulator with the reward
//! curriculum, per seed (one thread each up to the cores), checkpointed and resumable; then the
//! mean-action policy's reaching in the learned simulator without noise.
//!
//! Files per seed `s`: `trpo-seed-<s>.ckpt.json` while it runs, `trpo-seed-<s>.json` (its
//! [`PolicyRun`]) and `policy-seed-<s>.safetensors` (the mean network; [`load_policy`]).

use std::collections::BTreeMap;
use std::path::Path;

use excavo_nn::layers::{Mlp, MlpConfig};
use serde::{Deserialize, Serialize};

use super::m545_reach::{M545Reach, MovingGoals, NoiseConfig, OBS_DIM, ObsScaling, ReachConfig};
use super::m545_sim::ActuatorModel;
use super::training::{
    finished, learn_with_checkpoints, per_seed, remove_if_exists, same_config, seed_file,
};
use crate::agent::Agent;
use crate::checkpoint::save_json;
use crate::trpo::{Trpo, TrpoConfig};
use crate::{Env, Error, Progress, Result};

/// What the policy file's `task` metadata says.
pub const TASK: &str = "M545Reach";

/// The stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyTraining {
    /// The task (its defaults where a key is left out; the rpm and temperature ranges are
    /// replaced by the dataset's).
    #[serde(default)]
    pub reach: ReachConfig,
    /// TRPO's settings (its seed is replaced by each of `seeds`).
    pub trpo: TrpoConfig,
    /// The seeds.
    pub seeds: Vec<u64>,
    /// Env steps between checkpoints.
    pub checkpoint_every: u64,
    /// Noise-free reaching episodes per seed after training.
    pub eval_episodes: u64,
}

impl PolicyTraining {
    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.reach.validate()?;
        self.trpo.validate()?;
        if self.seeds.is_empty()
            || self.seeds.len() > 1000
            || self.checkpoint_every == 0
            || !(1..=crate::MAX_EVAL_EPISODES).contains(&self.eval_episodes)
        {
            return Err(Error::InvalidConfig {
                field: "seeds/checkpoint_every/eval_episodes".into(),
                reason: "need 1 to 1,000 seeds, checkpoint_every > 0 and 1 to 100,000 \
                         eval_episodes"
                    .into(),
            });
        }
        Ok(())
    }
}

/// One TRPO iteration of the learning curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Env steps at its end.
    pub step: u64,
    /// Mean return of the training episodes that ended in it (`None` when none did).
    pub mean_return: Option<f64>,
    /// Their mean length (agent steps).
    pub mean_length: Option<f64>,
    /// Mean return of the periodic mean-action evaluation, where one ran.
    pub eval_return: Option<f64>,
    /// The curriculum factors `k_c1`, `k_c2` the iteration trained with.
    pub factors: (f64, f64),
    /// The policy's standard deviation (first action component) after the update.
    pub policy_std: Option<f64>,
}

/// The mean-action policy reaching in the learned simulator (no noise, final curriculum).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReachEvaluation {
    /// Episodes.
    pub episodes: u64,
    /// Mean distance to the goal at the episode's end (m).
    pub mean_final_distance_m: f64,
    /// Episodes ending within 0.1 m of the goal.
    pub within_10cm: u64,
    /// Episodes ended by a limit or collision.
    pub terminated: u64,
    /// Mean return.
    pub mean_return: f64,
    /// Mean over episodes of the closest the contact came to the goal (m): below the final
    /// distance, the policy got there and did not stay. `None` in summaries written before it
    /// was measured, as are the two below.
    #[serde(default)]
    pub mean_closest_m: Option<f64>,
    /// Mean over episodes of the largest valve setpoint |u| over the last 2 s, averaged over
    /// those steps: near 1 at a goal, the policy drives the valves bang-bang instead of closing
    /// them.
    #[serde(default)]
    pub final_setpoint: Option<f64>,
    /// Mean distance from the contact to the goal at the episode's start (m): where holding
    /// still ends.
    #[serde(default)]
    pub mean_start_distance_m: Option<f64>,
}

/// One seed's run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyRun {
    /// The seed.
    pub seed: u64,
    /// The learning curve, one point per iteration.
    pub curve: Vec<CurvePoint>,
    /// Reaching after training.
    pub reach: ReachEvaluation,
    /// The policy's file name in the stage folder.
    pub weights: String,
}

/// The stage's result, per seed in the config's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyReport {
    /// The task as trained (the config's, with the data's rpm and temperature ranges): what
    /// deployment builds the policies' observations and the learned simulator from.
    pub reach: ReachConfig,
    /// The runs.
    pub runs: Vec<PolicyRun>,
}

/// The curriculum hook: the env takes the iteration's factors.
fn curriculum(iteration: u64, env: &mut M545Reach) {
    env.set_iteration(iteration);
}

/// The stage: TRPO per seed over the actuator model at `actuator` (hidden widths
/// `actuator_hidden`), episodes drawing rpm and oil temperature from the given ranges (the
/// data's).
pub fn train_policy(
    config: &PolicyTraining,
    actuator: &Path,
    actuator_hidden: &[usize],
    rpm_range: [f64; 2],
    oil_temp_range_c: [f64; 2],
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<PolicyReport> {
    config.validate()?;
    let model = ActuatorModel::load(actuator, actuator_hidden)?;
    let reach = ReachConfig { rpm_range, oil_temp_range_c, ..config.reach.clone() };
    reach.validate()?;
    let steps = config.trpo.total_steps;
    let total = steps * config.seeds.len() as u64;
    let work = |i: usize, report: &mut dyn FnMut(u64)| -> Result<PolicyRun> {
        let seed = config.seeds[i];
        if let Some(run) = finished(&seed_file(dir, "trpo", seed, "json"))? {
            report(steps);
            return Ok(run);
        }
        let ckpt = seed_file(dir, "trpo", seed, "ckpt.json");
        let c = TrpoConfig { seed, ..config.trpo.clone() };
        let mut trpo = if ckpt.exists() {
            let t = Trpo::<M545Reach>::load_checkpoint(&ckpt)?;
            same_config(&ckpt, t.config() == &c && t.env().config() == &reach)?;
            t
        } else {
            let env = M545Reach::new(reach.clone(), model.clone(), seed)?;
            let eval = M545Reach::new(reach.clone(), model.clone(), seed)?;
            Trpo::new(c, env, eval)?
        };
        learn_with_checkpoints(
            &mut trpo,
            steps,
            config.checkpoint_every,
            &ckpt,
            report,
            &mut curriculum,
            &mut |_| Ok(()),
        )?;
        finish_run(&mut trpo, &|i| reach.curriculum.factors(i), config, &model, seed, dir)
    };
    let runs = per_seed(config.seeds.len(), total, progress, &work)?;
    Ok(PolicyReport { reach, runs })
}

/// A finished seed: its learning curve, its mean action's reaching in the learned simulator of
/// `model`, the policy file and the run's record (`trpo-seed-<s>.json`) written to `dir`, and
/// the checkpoint removed.
fn finish_run(
    trpo: &mut Trpo<M545Reach>,
    factors: &dyn Fn(u64) -> (f64, f64),
    config: &PolicyTraining,
    model: &ActuatorModel,
    seed: u64,
    dir: &Path,
) -> Result<PolicyRun> {
    let policy = trpo.policy().mean.clone();
    let reach = trpo.env().config();
    let curve = learning_curve(trpo.log(), factors);
    let scaling = trpo.env().scaling();
    let reach_eval = evaluate_reaching(&policy, scaling, reach, model, config.eval_episodes)?;
    let weights = format!("policy-seed-{seed}.safetensors");
    let mut meta = BTreeMap::new();
    meta.insert("task".to_string(), TASK.to_string());
    meta.insert("hidden".to_string(), format!("{:?}", config.trpo.hidden));
    let scaling = serde_json::to_string(scaling)
        .map_err(|e| Error::InvalidConfig { field: "obs_scaling".into(), reason: e.to_string() })?;
    meta.insert("obs_scaling".to_string(), scaling);
    excavo_nn::io::save(&policy, &dir.join(&weights), &meta)?;
    let run = PolicyRun { seed, curve, reach: reach_eval, weights };
    save_json(&seed_file(dir, "trpo", seed, "json"), &run)?;
    remove_if_exists(&seed_file(dir, "trpo", seed, "ckpt.json"))?;
    Ok(run)
}

/// Fine-tunes the policies of `start` (files in `start_dir`) in the learned simulator over the
/// actuator model at `actuator`, `steps` env steps per seed at the curriculum's final factors:
/// each seed's TRPO starts from its policy's mean network, with every log standard deviation
/// at its run's last recorded one (`config.trpo.log_std_init` where none was) and a fresh
/// value function. The observation scaling must be the one the policies were trained with
/// (an actuator model retrained on more data keeps its recording's statistics). Files,
/// checkpoints and resumption as [`train_policy`]'s, in `dir`.
#[allow(clippy::too_many_arguments)]
pub fn fine_tune_policy(
    config: &PolicyTraining,
    start: &PolicyReport,
    start_dir: &Path,
    actuator: &Path,
    actuator_hidden: &[usize],
    steps: u64,
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<PolicyReport> {
    config.validate()?;
    let model = ActuatorModel::load(actuator, actuator_hidden)?;
    let reach = start.reach.clone();
    let total = steps * start.runs.len() as u64;
    let work = |i: usize, report: &mut dyn FnMut(u64)| -> Result<PolicyRun> {
        let run = &start.runs[i];
        let seed = run.seed;
        if let Some(done) = finished(&seed_file(dir, "trpo", seed, "json"))? {
            report(steps);
            return Ok(done);
        }
        let ckpt = seed_file(dir, "trpo", seed, "ckpt.json");
        let log_std = run
            .curve
            .last()
            .and_then(|p| p.policy_std)
            .map_or(config.trpo.log_std_init, |s| (s as f32).ln());
        let c =
            TrpoConfig { seed, total_steps: steps, log_std_init: log_std, ..config.trpo.clone() };
        let mut trpo = if ckpt.exists() {
            let t = Trpo::<M545Reach>::load_checkpoint(&ckpt)?;
            same_config(&ckpt, t.config() == &c && t.env().config() == &reach)?;
            t
        } else {
            let (mean, scaling) = load_policy(&start_dir.join(&run.weights), &config.trpo.hidden)?;
            let env = M545Reach::new(reach.clone(), model.clone(), seed)?;
            if env.scaling() != &scaling {
                return Err(Error::InvalidConfig {
                    field: "fine_tune.actuator".into(),
                    reason: "the actuator model's input statistics give another observation \
                             scaling than the policy was trained with"
                        .into(),
                });
            }
            let eval = M545Reach::new(reach.clone(), model.clone(), seed)?;
            let mut t = Trpo::new(c, env, eval)?;
            t.policy().mean = mean;
            t
        };
        let mut at_final_factors = |_: u64, env: &mut M545Reach| env.set_iteration(u64::MAX);
        learn_with_checkpoints(
            &mut trpo,
            steps,
            config.checkpoint_every,
            &ckpt,
            report,
            &mut at_final_factors,
            &mut |_| Ok(()),
        )?;
        let last = reach.curriculum.factors(u64::MAX);
        finish_run(&mut trpo, &|_| last, config, &model, seed, dir)
    };
    let runs = per_seed(start.runs.len(), total, progress, &work)?;
    Ok(PolicyReport { reach, runs })
}

/// One point per update: the episodes that ended since the previous one; `factors(i)` is what
/// update `i` trained with.
fn learning_curve(
    log: &crate::log::TrainingLog,
    factors: &dyn Fn(u64) -> (f64, f64),
) -> Vec<CurvePoint> {
    let mut out = Vec::with_capacity(log.updates.len());
    let mut e = 0;
    for (i, u) in log.updates.iter().enumerate() {
        let (mut sum, mut len, mut n) = (0.0, 0.0, 0u32);
        while e < log.episodes.len() && log.episodes[e].step <= u.step {
            sum += log.episodes[e].ret;
            len += log.episodes[e].length as f64;
            n += 1;
            e += 1;
        }
        let mean = |x: f64| (n > 0).then(|| x / f64::from(n));
        out.push(CurvePoint {
            step: u.step,
            mean_return: mean(sum),
            mean_length: mean(len),
            eval_return: u.values.iter().find(|(k, _)| k == "eval_return").map(|(_, v)| *v),
            factors: factors(i as u64),
            policy_std: u.values.iter().find(|(k, _)| k == "std").map(|(_, v)| *v),
        });
    }
    out
}

/// `episodes` noise-free episodes of the mean action at the final curriculum factors, from seed
/// 1,000,000 on, the observations scaled as in training.
pub fn evaluate_reaching(
    policy: &Mlp,
    scaling: &ObsScaling,
    reach: &ReachConfig,
    model: &ActuatorModel,
    episodes: u64,
) -> Result<ReachEvaluation> {
    // Fixed goals, whatever the training drew: this measures reaching.
    let quiet = ReachConfig {
        noise: NoiseConfig::none(),
        moving_goals: MovingGoals { share: 0.0, ..reach.moving_goals.clone() },
        ..reach.clone()
    };
    let mut env = M545Reach::new(quiet, model.clone(), 0)?.with_scaling(scaling.clone())?;
    env.set_iteration(u64::MAX);
    let (mut dist, mut within, mut terminated, mut ret) = (0.0, 0, 0, 0.0);
    let (mut closest_sum, mut setpoint_sum, mut start_sum) = (0.0, 0.0, 0.0);
    // The last 2 s of agent steps.
    const LAST: usize = 20;
    for k in 0..episodes {
        let (mut obs, _) = env.reset(Some(super::training::EVAL_FIRST_SEED + k))?;
        let (goal, start) = (env.goal(), env.contact());
        start_sum += (goal[0] - start[0]).hypot(goal[1] - start[1]);
        let mut closest = f64::INFINITY;
        let mut largest = std::collections::VecDeque::with_capacity(LAST);
        loop {
            let mut action = policy_action(policy, &obs)?;
            env.action_space().clip(&mut action);
            if largest.len() == LAST {
                largest.pop_front();
            }
            largest.push_back(action.iter().fold(0.0f32, |m, a| m.max(a.abs())));
            let step = env.step(&action)?;
            ret += step.reward;
            let d = step.info.get("distance_m").copied().unwrap_or(f64::NAN);
            closest = closest.min(d);
            if step.done() {
                dist += d;
                within += u64::from(d < 0.1);
                terminated += u64::from(step.terminated);
                closest_sum += closest;
                setpoint_sum += largest.iter().map(|a| f64::from(*a)).sum::<f64>()
                    / largest.len().max(1) as f64;
                break;
            }
            obs = step.obs;
        }
    }
    let n = episodes as f64;
    Ok(ReachEvaluation {
        episodes,
        mean_final_distance_m: dist / n,
        within_10cm: within,
        terminated,
        mean_return: ret / n,
        mean_closest_m: Some(closest_sum / n),
        final_setpoint: Some(setpoint_sum / n),
        mean_start_distance_m: Some(start_sum / n),
    })
}

/// The policy's mean action for one scaled observation.
pub fn policy_action(policy: &Mlp, obs: &[f32]) -> Result<Vec<f32>> {
    let x = excavo_nn::Tensor::from_vec(&[1, obs.len()], obs.to_vec())?;
    let a = policy.forward(&x)?.into_vec();
    if a.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFinite { what: "policy output", step: 0 });
    }
    Ok(a)
}

/// Loads a policy written by [`train_policy`] (`hidden` as trained) with the observation
/// scaling it was trained through; a file of another task or architecture is an error.
pub fn load_policy(path: &Path, hidden: &[usize]) -> Result<(Mlp, ObsScaling)> {
    let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
    let mut mlp = MlpConfig::relu(OBS_DIM, hidden, 4).init(&mut crate::rng_from_seed(0))?;
    let meta = excavo_nn::io::load(&mut mlp, path)?;
    if meta.get("task").map(String::as_str) != Some(TASK) {
        return Err(bad(format!("not an {TASK} policy (task {:?})", meta.get("task"))));
    }
    let text = meta.get("obs_scaling").ok_or_else(|| bad("no `obs_scaling` metadata".into()))?;
    let scaling: ObsScaling =
        serde_json::from_str(text).map_err(|e| bad(format!("`obs_scaling` metadata: {e}")))?;
    if scaling.mean.len() != OBS_DIM || scaling.std.len() != OBS_DIM {
        return Err(bad("observation scaling of another layout".into()));
    }
    Ok((mlp, scaling))
}
