//! cloud-rassor's training stages: tabular Q-learning in the 2D task and DQN in the 3D task,
//! each over several seeds (run concurrently, one thread per seed up to the machine's cores,
//! each seed deterministic on its own), checkpointed in the stage folder so that an interrupted
//! stage resumes where it stopped and ends as an uninterrupted one would.
//!
//! Files per seed `s` in the folder: `<task>-seed-<s>.ckpt.json` (the trainer's checkpoint,
//! while it runs), `<task>-seed-<s>.json` (its finished [`SeedRun2d`] / [`SeedRun3d`]), and for
//! DQN `dqn3d-seed-<s>.safetensors` (the Q-network; [`load_q_network`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use excavo_nn::layers::{Mlp, MlpConfig};
use rand::RngExt;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::selection::{Selection3d, SelectionLog, SelectionState};
use super::trench2d::{Trench2d, Trench2dConfig};
use super::trench3d::{EpisodeStats, Outcome3d, Trench3d, Trench3dConfig};
use crate::agent::{Agent, run_episodes};
use crate::checkpoint::{load_json, save_json};
use crate::dqn::{Dqn, DqnConfig};
use crate::log::EpisodeRecord;
use crate::tabular::{QLearner, QLearningConfig};
use crate::{Env, Error, Evaluation, Progress, Result, SerdeRng};

/// The 2D Q-learning stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QTraining2d {
    /// The task (its defaults where a key is left out).
    #[serde(default)]
    pub task: Trench2dConfig,
    /// Q-learning's settings (its seed is replaced by each of `seeds`).
    pub q_learning: QLearningConfig,
    /// Env steps per seed.
    pub steps: u64,
    /// The seeds.
    pub seeds: Vec<u64>,
    /// Greedy and random evaluation episodes per seed after training (from seed 1,000,000).
    pub eval_episodes: u64,
    /// Env steps between checkpoints.
    pub checkpoint_every: u64,
}

/// The 3D DQN stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DqnTraining3d {
    /// The task (its defaults where a key is left out).
    #[serde(default)]
    pub task: Trench3dConfig,
    /// DQN's settings (Table 2; its seed is replaced by each of `seeds`).
    pub dqn: DqnConfig,
    /// The seeds.
    pub seeds: Vec<u64>,
    /// Greedy and random evaluation episodes per seed after training (from seed 1,000,000).
    pub eval_episodes: u64,
    /// Env steps between checkpoints.
    pub checkpoint_every: u64,
    /// Deploy the checkpoint's network that scores best on validation episodes rather than
    /// the last one (beyond the paper, [`super::selection`]); none: the last, as the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<Selection3d>,
}

fn check_common(seeds: &[u64], checkpoint_every: u64, eval_episodes: u64) -> Result<()> {
    let invalid = |field: &str, reason: &str| Error::InvalidConfig {
        field: field.into(),
        reason: reason.into(),
    };
    if seeds.is_empty() || seeds.len() > 1000 {
        return Err(invalid("seeds", "between 1 and 1,000 seeds"));
    }
    let mut sorted = seeds.to_vec();
    sorted.sort_unstable();
    if sorted.windows(2).any(|w| w[0] == w[1]) {
        return Err(invalid("seeds", "must be distinct"));
    }
    if checkpoint_every == 0 {
        return Err(invalid("checkpoint_every", "must be > 0"));
    }
    if !(1..=crate::MAX_EVAL_EPISODES).contains(&eval_episodes) {
        return Err(invalid("eval_episodes", "1 to 100,000"));
    }
    Ok(())
}

impl QTraining2d {
    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.task.validate()?;
        self.q_learning.validate()?;
        if self.steps == 0 || self.steps > 1 << 40 {
            return Err(Error::InvalidConfig {
                field: "steps".into(),
                reason: "must be in 1..=2^40".into(),
            });
        }
        check_common(&self.seeds, self.checkpoint_every, self.eval_episodes)
    }
}

impl DqnTraining3d {
    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.task.validate()?;
        self.dqn.validate()?;
        if let Some(s) = &self.selection {
            s.validate()?;
            if s.from_step > self.dqn.total_steps {
                return Err(Error::InvalidConfig {
                    field: "selection.from_step".into(),
                    reason: format!(
                        "{} is past the {} training steps: no network would be a candidate",
                        s.from_step, self.dqn.total_steps
                    ),
                });
            }
        }
        check_common(&self.seeds, self.checkpoint_every, self.eval_episodes)
    }
}

/// The seeds' evaluation episodes start here (never a training episode's seed).
pub const EVAL_FIRST_SEED: u64 = 1_000_000;

/// One seed's 2D run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedRun2d {
    /// The seed.
    pub seed: u64,
    /// Every training episode.
    pub episodes: Vec<EpisodeRecord>,
    /// The greedy policy's evaluation episodes.
    pub greedy: Evaluation,
    /// A uniformly random policy's, on the same seeds.
    pub random: Evaluation,
    /// States the greedy policy has a learned value for (of 256).
    pub states_visited: usize,
}

/// One seed's 3D run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedRun3d {
    /// The seed.
    pub seed: u64,
    /// Every training episode.
    pub episodes: Vec<EpisodeRecord>,
    /// Their volumes, energies and efficiencies.
    pub stats: Vec<EpisodeStats>,
    /// The greedy policy's evaluation episodes.
    pub greedy: Evaluation,
    /// A uniformly random policy's, on the same seeds.
    pub random: Evaluation,
    /// The Q-network's file name in the stage folder.
    pub weights: String,
    /// How far apart its action values lie along one greedy episode (absent in runs from
    /// before it was measured).
    #[serde(default)]
    pub action_gaps: Option<ActionGaps>,
    /// The validation of each checkpoint's network and the one deployed, where the stage
    /// selects ([`DqnTraining3d::selection`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SelectionLog>,
}

/// One step of a greedy episode, with the values the policy chose by.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GreedyStep {
    /// The observation acted on.
    pub obs: Vec<f32>,
    /// The seven action values (`Action3d::ALL`'s order).
    pub values: Vec<f32>,
    /// The action taken (the first largest value).
    pub action: usize,
    /// The step's reward.
    pub reward: f64,
    /// The chassis position after the step (m).
    pub x_m: f64,
}

impl GreedyStep {
    /// The best action value minus the second best (0 for one action); `None` without values.
    pub fn gap(&self) -> Option<f64> {
        let mut v: Vec<f64> = self.values.iter().map(|v| f64::from(*v)).collect();
        v.sort_by(|a, b| b.total_cmp(a));
        let best = *v.first()?;
        Some(best - v.get(1).copied().unwrap_or(best))
    }
}

/// A greedy episode of a 3D Q-network from `seed`, step by step, with how it ended.
pub fn greedy_episode(
    q: &Mlp,
    task: &Trench3dConfig,
    seed: u64,
) -> Result<(Vec<GreedyStep>, Outcome3d)> {
    let mut env = Trench3d::new(task.clone())?;
    let (mut obs, _) = env.reset(Some(seed))?;
    let mut steps = Vec::new();
    loop {
        let x = excavo_nn::Tensor::from_vec(&[1, obs.len()], obs.clone())?;
        let values = q.forward(&x)?.data().to_vec();
        // `dqn::greedy_action`'s choice, from the values already computed.
        let action = crate::dqn::argmax(&values);
        let step = env.step(&action)?;
        let x_m = step.info.get("x_m").copied().unwrap_or(f64::NAN);
        steps.push(GreedyStep { obs, values, action, reward: step.reward, x_m });
        obs = step.obs;
        if step.terminated || step.truncated {
            return Ok((steps, env.outcome()));
        }
    }
}

/// How far apart a policy's action values lie along a greedy episode: where the best and the
/// second best differ by a small part of their size, the choice between them rests on the
/// network's fitting error (measured: gaps of 0.01-0.2 at values near 100, the return of a
/// step reward of 1 at gamma 0.99).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionGaps {
    /// Steps of the episode.
    pub steps: u64,
    /// Median over its steps of the best action value minus the second best.
    pub median_gap: f64,
    /// The largest action value met (a diverged network shows here).
    pub max_value: f64,
}

impl ActionGaps {
    /// The gaps of a greedy episode; `None` for one without values.
    pub fn of(steps: &[GreedyStep]) -> Option<Self> {
        let mut gaps: Vec<f64> = steps.iter().filter_map(GreedyStep::gap).collect();
        if gaps.is_empty() {
            return None;
        }
        gaps.sort_by(f64::total_cmp);
        let n = gaps.len();
        let median = if n % 2 == 1 { gaps[n / 2] } else { 0.5 * (gaps[n / 2 - 1] + gaps[n / 2]) };
        let max_value = steps
            .iter()
            .flat_map(|s| s.values.iter().map(|v| f64::from(*v)))
            .fold(f64::NEG_INFINITY, f64::max);
        Some(Self { steps: n as u64, median_gap: median, max_value })
    }
}

/// A training stage's result: each seed's run, in the config's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Training<R> {
    /// The runs.
    pub runs: Vec<R>,
}

/// A uniformly random policy's episodes on `env` from `first_seed` (the baseline a learner must
/// beat); its generator is seeded from `first_seed`.
pub fn random_episodes<E: Env<Action = usize>>(
    env: &mut E,
    episodes: u64,
    first_seed: u64,
) -> Result<Evaluation> {
    let crate::Space::Discrete { n } = env.action_space() else {
        return Err(Error::UnsupportedSpace {
            algorithm: "a random policy",
            needs: "a discrete action space",
            found: env.action_space().describe(),
        });
    };
    let mut rng = SerdeRng::from_seed(first_seed);
    run_episodes(env, episodes, first_seed, |_| Ok(rng.0.random_range(0..n)))
}

/// One seed's work: its index and a sink for its env steps done, to its result.
pub(crate) type SeedWork<'a, R> = dyn Fn(usize, &mut dyn FnMut(u64)) -> Result<R> + Sync + 'a;

/// Runs `work(i, report)` for every seed index on up to the machine's cores, forwarding each
/// seed's env steps to `progress` as one total; returns the results in index order.
pub(crate) fn per_seed<R: Send>(
    seeds: usize,
    total_steps: u64,
    progress: &mut dyn FnMut(Progress),
    work: &SeedWork<'_, R>,
) -> Result<Vec<R>> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(seeds).max(1);
    let (tx, rx) = mpsc::channel::<(usize, u64)>();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<R>>> = (0..seeds).map(|_| None).collect();
    std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for _ in 0..threads {
            let tx = tx.clone();
            let next = &next;
            handles.push(scope.spawn(move || {
                let mut out = Vec::new();
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if i >= seeds {
                        break;
                    }
                    let mut report = |steps: u64| {
                        let _ = tx.send((i, steps));
                    };
                    out.push((i, work(i, &mut report)));
                }
                out
            }));
        }
        drop(tx);
        let mut done = vec![0u64; seeds];
        for (i, steps) in rx {
            done[i] = steps;
            progress(Progress::new(done.iter().sum(), total_steps, "env steps"));
        }
        for h in handles {
            for (i, r) in h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)) {
                results[i] = Some(r);
            }
        }
    });
    results.into_iter().map(|r| r.expect("every seed ran")).collect()
}

/// A checkpoint left by a run of another config is an error, never a silent resume.
pub(crate) fn same_config(ckpt: &Path, same: bool) -> Result<()> {
    if same {
        Ok(())
    } else {
        Err(Error::BadCheckpoint {
            path: ckpt.to_path_buf(),
            reason: "made with another task or trainer config than this stage's; remove it to \
                     start the seed afresh"
                .into(),
        })
    }
}

pub(crate) fn seed_file(dir: &Path, task: &str, seed: u64, ext: &str) -> PathBuf {
    dir.join(format!("{task}-seed-{seed}.{ext}"))
}

/// Learns with `agent` until `steps`, checkpointing every `every` steps to `ckpt`, with
/// `before(iteration, env)` run before every iteration (a curriculum) and `after(agent)` at the
/// end of every stretch (once its checkpoint is written) and at the end.
pub(crate) fn learn_with_checkpoints<A>(
    agent: &mut A,
    steps: u64,
    every: u64,
    ckpt: &Path,
    report: &mut dyn FnMut(u64),
    before: &mut dyn FnMut(u64, &mut A::Env),
    after: &mut dyn FnMut(&mut A) -> Result<()>,
) -> Result<()>
where
    A: Agent,
    A::Env: Serialize,
{
    struct Hooks<'a, E> {
        report: &'a mut dyn FnMut(u64),
        before: &'a mut dyn FnMut(u64, &mut E),
    }
    impl<E> crate::Callback<E> for Hooks<'_, E> {
        fn on_progress(&mut self, p: &Progress) {
            (self.report)(p.done);
        }
        fn before_iteration(&mut self, iteration: u64, env: &mut E) {
            (self.before)(iteration, env);
        }
    }
    while agent.steps() < steps {
        let until = (agent.steps() / every + 1).saturating_mul(every).min(steps);
        agent.learn(until, &mut Hooks { report: &mut *report, before: &mut *before })?;
        if agent.steps() < until {
            // A trainer that stops early (DQN at its configured total) is done.
            after(agent)?;
            break;
        }
        if agent.steps() < steps {
            agent.save_checkpoint(ckpt)?;
        }
        after(agent)?;
        report(agent.steps());
    }
    Ok(())
}

/// A finished seed's result if its file exists (a resumed stage skips it).
pub(crate) fn finished<R: DeserializeOwned>(path: &Path) -> Result<Option<R>> {
    if path.exists() { load_json(path).map(Some) } else { Ok(None) }
}

/// The 2D stage: Q-learning per seed, then greedy and random evaluation episodes.
pub fn train_q_2d(
    config: &QTraining2d,
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<Training<SeedRun2d>> {
    config.validate()?;
    let total = config.steps * config.seeds.len() as u64;
    let work = |i: usize, report: &mut dyn FnMut(u64)| -> Result<SeedRun2d> {
        let seed = config.seeds[i];
        let result = seed_file(dir, "q2d", seed, "json");
        if let Some(run) = finished(&result)? {
            report(config.steps);
            return Ok(run);
        }
        let ckpt = seed_file(dir, "q2d", seed, "ckpt.json");
        let q = QLearningConfig { seed, ..config.q_learning.clone() };
        let mut learner = if ckpt.exists() {
            let learner = QLearner::<Trench2d>::load_checkpoint(&ckpt)?;
            same_config(&ckpt, learner.config == q && learner.env().config() == &config.task)?;
            learner
        } else {
            let env = Trench2d::new(config.task.clone())?;
            QLearner::new(q, env.clone(), env)?
        };
        learn_with_checkpoints(
            &mut learner,
            config.steps,
            config.checkpoint_every,
            &ckpt,
            report,
            &mut |_, _| {},
            &mut |_| Ok(()),
        )?;
        let greedy = learner.evaluate(config.eval_episodes, EVAL_FIRST_SEED)?;
        let mut env = Trench2d::new(config.task.clone())?;
        let random = random_episodes(&mut env, config.eval_episodes, EVAL_FIRST_SEED)?;
        let states_visited = (0..learner.table.n_states)
            .filter(|&s| learner.table.row(s).iter().any(|v| *v != 0.0))
            .count();
        let run = SeedRun2d {
            seed,
            episodes: learner.log.episodes.clone(),
            greedy,
            random,
            states_visited,
        };
        save_json(&result, &run)?;
        remove_if_exists(&ckpt)?;
        Ok(run)
    };
    let runs = per_seed(config.seeds.len(), total, progress, &work)?;
    Ok(Training { runs })
}

pub(crate) fn remove_if_exists(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(Error::Io { path: path.to_path_buf(), source }),
    }
}

/// The 3D stage: DQN per seed, the Q-network saved as safetensors, then greedy and random
/// evaluation episodes.
pub fn train_dqn_3d(
    config: &DqnTraining3d,
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<Training<SeedRun3d>> {
    config.validate()?;
    let steps = config.dqn.total_steps;
    let total = steps * config.seeds.len() as u64;
    let work = |i: usize, report: &mut dyn FnMut(u64)| -> Result<SeedRun3d> {
        let seed = config.seeds[i];
        let result = seed_file(dir, "dqn3d", seed, "json");
        if let Some(run) = finished(&result)? {
            report(steps);
            return Ok(run);
        }
        let ckpt = seed_file(dir, "dqn3d", seed, "ckpt.json");
        let selected = seed_file(dir, "dqn3d", seed, "selection.json");
        let c = DqnConfig { seed, ..config.dqn.clone() };
        let (mut dqn, mut selection) = if ckpt.exists() {
            let dqn = Dqn::<Trench3d>::load_checkpoint(&ckpt)?;
            same_config(&ckpt, dqn.config() == &c && dqn.env().config() == &config.task)?;
            (dqn, SelectionState::load_or_new(&selected)?)
        } else {
            let dqn = Dqn::new(
                c,
                Trench3d::new(config.task.clone())?,
                Trench3d::new(config.task.clone())?,
            )?;
            (dqn, SelectionState::default())
        };
        // Each checkpoint's network is a candidate; its score is written after the checkpoint,
        // so a resumed stage finds every candidate before its step scored, and scores the one
        // at its step if the score was not written.
        let mut after = |dqn: &mut Dqn<Trench3d>| -> Result<()> {
            let Some(s) = &config.selection else { return Ok(()) };
            let step = dqn.steps();
            selection.consider(s, &config.task, step, dqn.q_network())?;
            if step < steps { selection.save(&selected) } else { Ok(()) }
        };
        if dqn.steps() > 0 {
            after(&mut dqn)?;
        }
        learn_with_checkpoints(
            &mut dqn,
            steps,
            config.checkpoint_every,
            &ckpt,
            report,
            &mut |_, _| {},
            &mut after,
        )?;
        let (q, chosen_step) = selection.chosen(dqn.q_network(), &selected)?;
        let mut env = Trench3d::new(config.task.clone())?;
        let greedy = run_episodes(&mut env, config.eval_episodes, EVAL_FIRST_SEED, |obs| {
            crate::dqn::greedy_action(&q, obs)
        })?;
        let mut env = Trench3d::new(config.task.clone())?;
        let random = random_episodes(&mut env, config.eval_episodes, EVAL_FIRST_SEED)?;
        let weights = format!("dqn3d-seed-{seed}.safetensors");
        let mut meta = BTreeMap::new();
        meta.insert("hidden".to_string(), format!("{:?}", config.dqn.hidden));
        meta.insert("task".to_string(), "RassorTrench3d".to_string());
        excavo_nn::io::save(&q, &dir.join(&weights), &meta)?;
        let (trace, _) = greedy_episode(&q, &config.task, EVAL_FIRST_SEED)?;
        let run = SeedRun3d {
            seed,
            episodes: dqn.log().episodes.clone(),
            stats: dqn.env().finished_episodes().to_vec(),
            greedy,
            random,
            weights,
            action_gaps: ActionGaps::of(&trace),
            selection: config.selection.as_ref().map(|_| SelectionLog {
                candidates: selection.candidates.clone(),
                chosen_step: chosen_step.unwrap_or(steps),
            }),
        };
        save_json(&result, &run)?;
        remove_if_exists(&ckpt)?;
        remove_if_exists(&selected)?;
        Ok(run)
    };
    let runs = per_seed(config.seeds.len(), total, progress, &work)?;
    Ok(Training { runs })
}

/// The greedy policy of a Q-network.
pub fn greedy_policy(q: Mlp) -> super::trials::Policy<'static> {
    Box::new(move |obs: &[f32]| crate::dqn::greedy_action(&q, obs))
}

/// Loads a 3D task's Q-network (`hidden` as trained) from `path`; a file of another task,
/// observation size or architecture is an error.
pub fn load_q_network(path: &Path, hidden: &[usize]) -> Result<Mlp> {
    let env = Trench3d::new(Trench3dConfig::default())?;
    let (obs, actions) = (env.observation_space().dim(), 7);
    let mut q = MlpConfig::relu(obs, hidden, actions).init(&mut crate::rng_from_seed(0))?;
    let meta = excavo_nn::io::load(&mut q, path)?;
    if meta.get("task").map(String::as_str) != Some("RassorTrench3d") {
        return Err(Error::BadCheckpoint {
            path: path.to_path_buf(),
            reason: format!("not a RassorTrench3d Q-network (task {:?})", meta.get("task")),
        });
    }
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(values: &[f32]) -> GreedyStep {
        GreedyStep { obs: vec![0.0; 4], values: values.to_vec(), action: 0, reward: 0.0, x_m: 0.0 }
    }

    #[test]
    fn action_gaps_are_the_median_best_minus_second_and_the_largest_value() {
        let steps = [
            step(&[1.0, 3.0, 2.5, 0.0]),    // gap 0.5
            step(&[10.0, 9.0, 9.9, 0.0]),   // gap 0.1
            step(&[5.0, 5.0, 1.0, 0.0]),    // a tie: gap 0
            step(&[-1.0, -4.0, -2.0, 0.0]), // gap 1 (0 is the best)
        ];
        let g = ActionGaps::of(&steps).unwrap();
        assert_eq!(g.steps, 4);
        assert!((g.median_gap - 0.3).abs() < 1e-6, "median of 0, 0.1, 0.5, 1: {g:?}");
        assert_eq!(g.max_value, 10.0);
        assert!((ActionGaps::of(&steps[..3]).unwrap().median_gap - 0.1).abs() < 1e-6);
        assert_eq!(ActionGaps::of(&[]), None);
        assert_eq!(ActionGaps::of(&[step(&[])]), None, "a step without values is skipped");
    }

    #[test]
    fn a_greedy_episode_follows_the_network_to_its_end() {
        let task = Trench3dConfig { max_steps: 5, ..Trench3dConfig::default() };
        let q = MlpConfig::relu(4, &[8], 7).init(&mut crate::rng_from_seed(3)).unwrap();
        let (trace, outcome) = greedy_episode(&q, &task, 0).unwrap();
        assert!(!trace.is_empty() && trace.len() <= 5, "{} steps", trace.len());
        for s in &trace {
            assert_eq!(s.values.len(), 7);
            assert_eq!(s.action, crate::dqn::greedy_action(&q, &s.obs).unwrap());
        }
        assert_ne!(outcome, Outcome3d::Running);
        let again = greedy_episode(&q, &task, 0).unwrap();
        assert_eq!(again.0, trace, "deterministic for a seed");
    }
}
