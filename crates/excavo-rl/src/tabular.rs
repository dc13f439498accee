//! Tabular Q-learning (Watkins): a dense table over a finite observation space, epsilon-greedy
//! with a decaying epsilon, `Q(s,a) += alpha (r + gamma max_a' Q(s',a') - Q(s,a))` with no
//! bootstrap past a terminal state (a truncated episode still bootstraps).

use std::path::Path;

use rand::RngExt;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Callback, Evaluation, progress, run_episodes};
use crate::checkpoint::{StepCounters, load_json, save_json};
use crate::log::TrainingLog;
use crate::schedule::Schedule;
use crate::{Env, Error, Result, SerdeRng, Space};

/// Q-learning's hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QLearningConfig {
    /// Learning rate alpha in (0, 1].
    pub alpha: f64,
    /// Discount gamma in [0, 1].
    pub gamma: f64,
    /// Exploration rate per episode.
    pub epsilon: Schedule,
    /// Seed of the exploration and of the env's episodes.
    pub seed: u64,
}

impl Default for QLearningConfig {
    /// Ours (stable-baselines3 has no tabular learner): alpha 0.1, gamma 0.99, epsilon from 1 to
    /// 0.05 over the first 1,000 episodes.
    fn default() -> Self {
        Self {
            alpha: 0.1,
            gamma: 0.99,
            epsilon: Schedule::Linear { start: 1.0, end: 0.05, duration: 1000.0 },
            seed: 0,
        }
    }
}

impl QLearningConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(invalid("alpha", "must be in (0, 1]"));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(invalid("gamma", "must be in [0, 1]"));
        }
        self.epsilon.validate("epsilon", 0.0, 1.0)
    }
}

fn invalid(field: &str, reason: &str) -> Error {
    Error::InvalidConfig { field: field.into(), reason: reason.into() }
}

/// A Q-table: `values[s * n_actions + a]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QTable {
    /// Number of observations.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
    /// The values, row-major by state.
    pub values: Vec<f64>,
}

impl QTable {
    /// A zero table.
    pub fn new(n_states: usize, n_actions: usize) -> Self {
        Self { n_states, n_actions, values: vec![0.0; n_states * n_actions] }
    }

    /// The action values of state `s`.
    pub fn row(&self, s: usize) -> &[f64] {
        &self.values[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// The greedy action (the first of equal maxima, as `numpy.argmax`).
    pub fn greedy(&self, s: usize) -> usize {
        let row = self.row(s);
        let mut best = 0;
        for (a, &v) in row.iter().enumerate() {
            if v > row[best] {
                best = a;
            }
        }
        best
    }

    /// `max_a Q(s, a)`.
    pub fn max(&self, s: usize) -> f64 {
        self.row(s).iter().copied().fold(f64::NEG_INFINITY, f64::max)
    }
}

/// A Q-learning run over env `E`: table, envs, generator, log and the episode in progress;
/// serialisable, so that a run resumes exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QLearner<E> {
    /// Hyper-parameters.
    pub config: QLearningConfig,
    /// The table.
    pub table: QTable,
    /// Episodes finished.
    pub episodes: u64,
    /// Env steps taken.
    pub steps: u64,
    /// The log.
    pub log: TrainingLog,
    env: E,
    eval_env: E,
    obs_space: Space,
    rng: SerdeRng,
    /// The observation of the episode in progress (`None` between episodes).
    obs: Option<Vec<f32>>,
    episode_return: f64,
    episode_length: u64,
}

impl<E: Env<Action = usize>> QLearner<E> {
    /// A learner in `env` (evaluating in `eval_env`), whose observation and action spaces must be
    /// finite.
    pub fn new(config: QLearningConfig, env: E, eval_env: E) -> Result<Self> {
        config.validate()?;
        let obs_space = env.observation_space();
        let n_states = obs_space.cardinality().ok_or_else(|| Error::UnsupportedSpace {
            algorithm: "tabular Q-learning",
            needs: "a finite observation space",
            found: obs_space.describe(),
        })?;
        let action_space = env.action_space();
        let Space::Discrete { n: n_actions } = action_space else {
            return Err(Error::UnsupportedSpace {
                algorithm: "tabular Q-learning",
                needs: "a discrete action space",
                found: action_space.describe(),
            });
        };
        let rng = SerdeRng::from_seed(config.seed);
        Ok(Self {
            config,
            table: QTable::new(n_states, n_actions),
            episodes: 0,
            steps: 0,
            log: TrainingLog::default(),
            env,
            eval_env,
            obs_space,
            rng,
            obs: None,
            episode_return: 0.0,
            episode_length: 0,
        })
    }

    fn state_index(&self, obs: &[f32]) -> Result<usize> {
        state_index(&self.obs_space, obs)
    }

    /// Epsilon-greedy with random tie-breaking (so that a zero table explores evenly).
    fn act(&mut self, s: usize, epsilon: f64) -> usize {
        let n = self.table.n_actions;
        if self.rng.0.random::<f64>() < epsilon {
            return self.rng.0.random_range(0..n);
        }
        let best = self.table.max(s);
        let ties: Vec<usize> = (0..n).filter(|&a| self.table.row(s)[a] == best).collect();
        ties[self.rng.0.random_range(0..ties.len())]
    }

    /// The greedy policy as a table of actions.
    pub fn policy(&self) -> Vec<usize> {
        (0..self.table.n_states).map(|s| self.table.greedy(s)).collect()
    }
}

fn state_index(space: &Space, obs: &[f32]) -> Result<usize> {
    space.index_of(obs).ok_or_else(|| Error::InvalidConfig {
        field: "observation".into(),
        reason: format!("{obs:?} is not in {}", space.describe()),
    })
}

impl<E: Env<Action = usize>> Agent for QLearner<E> {
    type Env = E;

    /// Episode `i` (counted over the whole run) starts from `env.reset(seed + i)`, with epsilon
    /// at `i` of its schedule; learning may stop inside an episode and resume there.
    fn learn(&mut self, until_steps: u64, callback: &mut dyn Callback<E>) -> Result<()> {
        while self.steps < until_steps {
            let obs = match self.obs.take() {
                Some(obs) => obs,
                None => {
                    callback.before_iteration(self.episodes, &mut self.env);
                    let seed = self.config.seed.wrapping_add(self.episodes);
                    self.env.reset(Some(seed))?.0
                }
            };
            let epsilon = self.config.epsilon.at(self.episodes as f64);
            let s = self.state_index(&obs)?;
            let a = self.act(s, epsilon);
            let step = self.env.step(&a)?;
            if !step.reward.is_finite() {
                return Err(Error::NonFinite { what: "reward", step: self.steps });
            }
            let s_next = self.state_index(&step.obs)?;
            let bootstrap =
                if step.terminated { 0.0 } else { self.config.gamma * self.table.max(s_next) };
            let q = &mut self.table.values[s * self.table.n_actions + a];
            *q += self.config.alpha * (step.reward + bootstrap - *q);
            self.episode_return += step.reward;
            self.episode_length += 1;
            self.steps += 1;
            if step.done() {
                self.episodes += 1;
                self.log.end_episode(
                    self.steps,
                    &mut self.episode_return,
                    &mut self.episode_length,
                );
                callback.on_progress(&progress(self.steps, until_steps, &self.log));
            } else {
                self.obs = Some(step.obs);
            }
        }
        Ok(())
    }

    fn evaluate(&mut self, episodes: u64, first_seed: u64) -> Result<Evaluation> {
        let (table, space) = (&self.table, &self.obs_space);
        run_episodes(&mut self.eval_env, episodes, first_seed, |obs| {
            Ok(table.greedy(state_index(space, obs)?))
        })
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn log(&self) -> &TrainingLog {
        &self.log
    }

    fn env(&self) -> &E {
        &self.env
    }

    fn save_checkpoint(&self, path: &Path) -> Result<()>
    where
        E: Serialize,
    {
        save_json(path, self)
    }

    fn load_checkpoint(path: &Path) -> Result<Self>
    where
        E: DeserializeOwned,
    {
        let learner: Self = load_json(path)?;
        learner.config.validate()?;
        let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
        let t = &learner.table;
        if t.values.len() != t.n_states * t.n_actions {
            return Err(bad(format!(
                "the table holds {} values, not {} x {}",
                t.values.len(),
                t.n_states,
                t.n_actions
            )));
        }
        if learner.obs_space != learner.env.observation_space()
            || learner.obs_space.cardinality() != Some(t.n_states)
            || learner.env.action_space() != (Space::Discrete { n: t.n_actions })
        {
            return Err(bad("the table does not fit the env's spaces".into()));
        }
        for (what, env) in [("env", &learner.env), ("eval_env", &learner.eval_env)] {
            env.check_restored().map_err(|reason| bad(format!("{what}: {reason}")))?;
        }
        if learner.episodes != learner.log.episodes.len() as u64 {
            return Err(bad(format!(
                "{} episodes finished, {} logged",
                learner.episodes,
                learner.log.episodes.len()
            )));
        }
        // Between episodes there is no observation and nothing in progress.
        if learner.obs.is_some() != (learner.episode_length > 0) {
            return Err(bad(format!(
                "an episode in progress of {} steps {} an observation",
                learner.episode_length,
                if learner.obs.is_some() { "with" } else { "without" }
            )));
        }
        if let Some(obs) = &learner.obs {
            learner.state_index(obs).map_err(|e| bad(e.to_string()))?;
        }
        StepCounters {
            steps: learner.steps,
            in_progress: &[(learner.episode_length, learner.episode_return)],
            log: &learner.log,
            max_episode: learner.env.max_episode_steps(),
        }
        .check()
        .map_err(bad)?;
        if t.values.iter().any(|q| !q.is_finite()) {
            return Err(bad("the table holds non-finite values".into()));
        }
        Ok(learner)
    }
}
