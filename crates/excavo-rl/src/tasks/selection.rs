//! Which of a 3D DQN run's networks to deploy: the network at each checkpoint runs greedy
//! validation episodes (seeds disjoint from training's and from the evaluation trials') and is
//! scored by what the evaluation measures — how many episodes fill both drum pairs, then their
//! efficiency. This is the practice of stable-baselines3's `EvalCallback` (keep the best
//! network on separate evaluation episodes, not the last), scored by the task's metric rather
//! than its return: Table 1's reward counts captures, not energy. The paper deploys its
//! "converged" learner, so a run with a selection departs from it (docs/papers.md).

use std::path::Path;

use excavo_nn::layers::Mlp;
use serde::{Deserialize, Serialize};

use super::trench3d::{Outcome3d, Trench3d, Trench3dConfig};
use crate::checkpoint::{Floats, load_json, restore_mlp, save_json};
use crate::{Error, Result, params};

/// Validation episodes start here: never a training episode's seed (the trainer draws its own),
/// an evaluation trial's (from 0) or the stage's greedy check's (from 1,000,000).
pub const VALIDATION_FIRST_SEED: u64 = 2_000_000;

/// How networks are chosen.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection3d {
    /// Greedy validation episodes per candidate, from [`VALIDATION_FIRST_SEED`].
    pub episodes: u64,
    /// Networks of earlier steps are not candidates (exploration is still high there).
    pub from_step: u64,
}

impl Selection3d {
    /// Checks the episode count.
    pub fn validate(&self) -> Result<()> {
        if !(1..=crate::MAX_EVAL_EPISODES).contains(&self.episodes) {
            return Err(Error::InvalidConfig {
                field: "selection.episodes".into(),
                reason: "1 to 100,000".into(),
            });
        }
        Ok(())
    }
}

/// One candidate's validation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// The training step of the network.
    pub step: u64,
    /// Validation episodes run.
    pub episodes: u64,
    /// Those that ended with both drum pairs full.
    pub filled: u64,
    /// Mean efficiency over the filled ones (cm^3/J; 0 when none filled).
    pub filled_efficiency: f64,
}

impl Candidate {
    /// More episodes filled, or as many at a higher efficiency.
    pub fn better_than(&self, other: &Candidate) -> bool {
        (self.filled, self.filled_efficiency) > (other.filled, other.filled_efficiency)
    }
}

/// Runs `q` greedily on `episodes` validation episodes of `task` and scores it as of `step`.
pub fn validate_network(
    q: &Mlp,
    task: &Trench3dConfig,
    step: u64,
    episodes: u64,
) -> Result<Candidate> {
    let mut env = Trench3d::new(task.clone())?;
    crate::agent::run_episodes(&mut env, episodes, VALIDATION_FIRST_SEED, |obs| {
        crate::dqn::greedy_action(q, obs)
    })?;
    let filled: Vec<f64> = env
        .finished_episodes()
        .iter()
        .filter(|s| s.outcome == Outcome3d::Full)
        .map(|s| s.efficiency_cm3_per_j)
        .collect();
    let filled_efficiency =
        if filled.is_empty() { 0.0 } else { filled.iter().sum::<f64>() / filled.len() as f64 };
    Ok(Candidate { step, episodes, filled: filled.len() as u64, filled_efficiency })
}

/// The candidates scored so far and the best one's parameters: the state a resumed stage reads
/// back, written atomically after each checkpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SelectionState {
    /// Every candidate, in step order.
    pub candidates: Vec<Candidate>,
    /// The best candidate's step and parameters (the first best where several tie).
    best: Option<(u64, Floats)>,
}

impl SelectionState {
    /// The state in `path`, or a fresh one where there is none.
    pub fn load_or_new(path: &Path) -> Result<Self> {
        if path.exists() { load_json(path) } else { Ok(Self::default()) }
    }

    /// Writes the state to `path` (atomically).
    pub fn save(&self, path: &Path) -> Result<()> {
        save_json(path, self)
    }

    /// Scores `q` as of `step` unless that step is before `config.from_step` or scored already
    /// (a resumed stage meets its last checkpoint's step again).
    pub fn consider(
        &mut self,
        config: &Selection3d,
        task: &Trench3dConfig,
        step: u64,
        q: &Mlp,
    ) -> Result<()> {
        if step < config.from_step || self.candidates.iter().any(|c| c.step == step) {
            return Ok(());
        }
        let candidate = validate_network(q, task, step, config.episodes)?;
        if self.best_candidate().is_none_or(|best| candidate.better_than(best)) {
            self.best = Some((step, Floats(params::values(q))));
        }
        self.candidates.push(candidate);
        Ok(())
    }

    /// The best candidate so far.
    pub fn best_candidate(&self) -> Option<&Candidate> {
        let (step, _) = self.best.as_ref()?;
        self.candidates.iter().find(|c| c.step == *step)
    }

    /// The network to deploy: the best candidate's parameters in `q`'s architecture, or `q`
    /// itself where nothing was scored. `path` names the state in an error.
    pub fn chosen(&self, q: &Mlp, path: &Path) -> Result<(Mlp, Option<u64>)> {
        let Some((step, values)) = &self.best else {
            return Ok((q.clone(), None));
        };
        let mut chosen = q.clone();
        restore_mlp(&mut chosen, values, path, "the selected network")?;
        Ok((chosen, Some(*step)))
    }
}

/// What a run's selection did: every candidate and the step deployed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectionLog {
    /// Every candidate, in step order.
    pub candidates: Vec<Candidate>,
    /// The step of the deployed network.
    pub chosen_step: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use excavo_nn::layers::MlpConfig;

    fn candidate(step: u64, filled: u64, efficiency: f64) -> Candidate {
        Candidate { step, episodes: 5, filled, filled_efficiency: efficiency }
    }

    #[test]
    fn filling_more_episodes_beats_a_higher_efficiency() {
        assert!(candidate(1, 5, 2.0).better_than(&candidate(2, 4, 9.0)));
        assert!(candidate(1, 5, 3.1).better_than(&candidate(2, 5, 3.0)));
        assert!(!candidate(1, 5, 3.0).better_than(&candidate(2, 5, 3.0)), "a tie is not better");
        assert!(!candidate(1, 0, 0.0).better_than(&candidate(2, 0, 0.0)));
    }

    #[test]
    fn the_state_keeps_the_best_network_and_skips_steps_already_scored() {
        let task = Trench3dConfig { max_steps: 5, ..Trench3dConfig::default() };
        let config = Selection3d { episodes: 2, from_step: 10 };
        let mut rng = crate::rng_from_seed(1);
        let a = MlpConfig::relu(4, &[8], 7).init(&mut rng).unwrap();
        let b = MlpConfig::relu(4, &[8], 7).init(&mut rng).unwrap();
        let mut state = SelectionState::default();
        state.consider(&config, &task, 5, &a).unwrap();
        assert!(state.candidates.is_empty(), "before from_step");
        state.consider(&config, &task, 10, &a).unwrap();
        state.consider(&config, &task, 10, &b).unwrap();
        assert_eq!(state.candidates.len(), 1, "a step is scored once");
        // Five steps cannot fill: every candidate ties at zero, so the first stays the best.
        state.consider(&config, &task, 20, &b).unwrap();
        assert_eq!(state.candidates.len(), 2);
        assert_eq!(state.best_candidate().unwrap().step, 10);
        let path =
            std::env::temp_dir().join(format!("excavo-selection-{}.json", std::process::id()));
        state.save(&path).unwrap();
        let back = SelectionState::load_or_new(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back, state);
        let (chosen, step) = back.chosen(&b, &path).unwrap();
        assert_eq!((chosen, step), (a, Some(10)), "the first best network, read back exactly");
        let (fallback, none) = SelectionState::default().chosen(&b, &path).unwrap();
        assert_eq!((fallback, none), (b, None), "nothing scored: the network given");
    }

    #[test]
    fn a_validation_counts_fills_and_their_efficiency() {
        let task = Trench3dConfig { max_steps: 5, ..Trench3dConfig::default() };
        let q = MlpConfig::relu(4, &[8], 7).init(&mut crate::rng_from_seed(3)).unwrap();
        let c = validate_network(&q, &task, 7, 3).unwrap();
        assert_eq!((c.step, c.episodes, c.filled, c.filled_efficiency), (7, 3, 0, 0.0));
        assert_eq!(validate_network(&q, &task, 7, 3).unwrap(), c, "deterministic");
    }
}
