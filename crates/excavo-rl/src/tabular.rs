//! Tabular Q-learning (Watkins): a dense table over a finite observation space, epsilon-greedy
//! with a decaying epsilon, `Q(s,a) += alpha (r + gamma max_a' Q(s',a') - Q(s,a))` with no
//! bootstrap past a terminal state (a truncated episode still bootstraps).

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::mean_return;
use crate::log::{EpisodeRecord, Progress, TrainingLog};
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

/// A Q-learning run: table, generator and log; serialisable, so that a run resumes exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QLearner {
    /// Hyper-parameters.
    pub config: QLearningConfig,
    /// The table.
    pub table: QTable,
    /// Episodes trained.
    pub episodes: u64,
    /// Env steps trained.
    pub steps: u64,
    /// The log.
    pub log: TrainingLog,
    obs_space: Space,
    rng: SerdeRng,
}

impl QLearner {
    /// A learner for `env`, whose observation and action spaces must be finite.
    pub fn new<E: Env<Action = usize>>(config: QLearningConfig, env: &E) -> Result<Self> {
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
            obs_space,
            rng,
        })
    }

    fn state_index(&self, obs: &[f32]) -> Result<usize> {
        self.obs_space.index_of(obs).ok_or_else(|| Error::InvalidConfig {
            field: "observation".into(),
            reason: format!("{obs:?} is not in {}", self.obs_space.describe()),
        })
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

    /// Trains `episodes` more episodes; episode `i` (counted over the whole run) starts from
    /// `env.reset(seed + i)`, so a resumed run sees the same episodes.
    pub fn train<E: Env<Action = usize>>(
        &mut self,
        env: &mut E,
        episodes: u64,
        progress: &mut dyn FnMut(Progress),
    ) -> Result<()> {
        let target = self.episodes + episodes;
        while self.episodes < target {
            let epsilon = self.config.epsilon.at(self.episodes as f64);
            let (obs, _) = env.reset(Some(self.config.seed.wrapping_add(self.episodes)))?;
            let mut s = self.state_index(&obs)?;
            let (mut ret, mut length) = (0.0, 0u64);
            loop {
                let a = self.act(s, epsilon);
                let step = env.step(&a)?;
                let s_next = self.state_index(&step.obs)?;
                let bootstrap =
                    if step.terminated { 0.0 } else { self.config.gamma * self.table.max(s_next) };
                let q = &mut self.table.values[s * self.table.n_actions + a];
                *q += self.config.alpha * (step.reward + bootstrap - *q);
                ret += step.reward;
                length += 1;
                self.steps += 1;
                s = s_next;
                if step.done() {
                    break;
                }
            }
            self.episodes += 1;
            self.log.episodes.push(EpisodeRecord { step: self.steps, ret, length });
            progress(Progress {
                step: self.episodes,
                total: target,
                episodes: self.log.episodes.len(),
                recent_return: self.log.recent_return(100),
            });
        }
        Ok(())
    }

    /// The greedy policy as a table of actions.
    pub fn policy(&self) -> Vec<usize> {
        (0..self.table.n_states).map(|s| self.table.greedy(s)).collect()
    }

    /// Mean return of `episodes` greedy episodes from seeds `seed, seed + 1, ...`.
    pub fn evaluate<E: Env<Action = usize>>(
        &self,
        env: &mut E,
        episodes: u64,
        seed: u64,
    ) -> Result<f64> {
        mean_return(env, episodes, seed, |obs| Ok(self.table.greedy(self.state_index(obs)?)))
    }
}
