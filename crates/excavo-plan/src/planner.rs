//! What every planner shares: the decision context, the returned plan with its statistics, and
//! scoring of predicted trajectories.

use excavo_sim::rocks::{BucketState, Primitive};

use crate::Result;
use crate::cost::CostConfig;
use crate::model::{DynamicsModel, History};
use crate::path::ReferencePath;

/// One decision's inputs.
#[derive(Clone, Copy, Debug)]
pub struct PlanContext<'a> {
    /// The observation history.
    pub history: &'a History,
    /// The path to track.
    pub path: &'a ReferencePath,
    /// The objective.
    pub cost: &'a CostConfig,
}

/// What a planner used.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanStats {
    /// Complete action sequences whose objective was evaluated.
    pub sequences: usize,
    /// Model steps taken (a prefix tree shares its prefixes: 9 + 81 + ... + 9^k for brute force).
    pub model_steps: usize,
    /// Calls to the model.
    pub model_calls: usize,
}

/// A planner's answer: the best sequence found, its objective and predicted states.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The sequence (the MPC loop executes its first action).
    pub actions: Vec<Primitive>,
    /// Its objective `J`.
    pub objective: f64,
    /// Its predicted states.
    pub predicted: Vec<BucketState>,
    /// What the search used.
    pub stats: PlanStats,
}

/// A discrete search over action sequences of a fixed horizon.
pub trait Planner {
    /// A short name for reports.
    fn name(&self) -> String;

    /// The horizon `k`.
    fn horizon(&self) -> usize;

    /// Searches for the sequence maximising `J` under `model`.
    fn plan(&mut self, model: &mut dyn DynamicsModel, ctx: &PlanContext<'_>) -> Result<Plan>;
}

impl<T: Planner + ?Sized> Planner for Box<T> {
    fn name(&self) -> String {
        (**self).name()
    }

    fn horizon(&self) -> usize {
        (**self).horizon()
    }

    fn plan(&mut self, model: &mut dyn DynamicsModel, ctx: &PlanContext<'_>) -> Result<Plan> {
        (**self).plan(model, ctx)
    }
}

/// Objectives of `n` predicted trajectories of length `k` (`states[s * k + j]`).
pub(crate) fn score(states: &[BucketState], k: usize, ctx: &PlanContext<'_>) -> Vec<f64> {
    states
        .chunks(k)
        .map(|traj| traj.iter().map(|s| ctx.cost.state_objective(ctx.path, s, k)).sum())
        .collect()
}

/// The index of the largest value (the first of equals).
pub(crate) fn argmax(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v > values[best] {
            best = i;
        }
    }
    best
}

pub(crate) fn check_horizon(k: usize) -> Result<()> {
    if k == 0 {
        return Err(crate::Error::InvalidConfig {
            field: "horizon".into(),
            reason: "must be >= 1".into(),
        });
    }
    Ok(())
}

/// A planner as a config file names it (TOML: `kind = "mcts"`, then its fields).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PlannerConfig {
    /// [`crate::BruteForce`]: all `9^horizon` sequences (the paper: k = 3, 5).
    BruteForce {
        /// The horizon k.
        horizon: usize,
    },
    /// [`crate::RandomShooting`] (the paper: k = 5, 7 with a budget of 20,000).
    RandomShooting {
        /// The horizon k.
        horizon: usize,
        /// Sequences per decision.
        budget: usize,
    },
    /// [`crate::Mcts`] (the paper: k = 5, 7, budget 20,000 = expansions x rollouts).
    Mcts {
        /// The horizon k.
        horizon: usize,
        /// Tree expansions per decision.
        expansions: usize,
        /// Random completions per expansion.
        rollouts: usize,
        /// How the answer is picked (absent: the paper's average value).
        #[serde(default)]
        selection: crate::mcts::Selection,
    },
}

impl PlannerConfig {
    /// Largest number of sequences one decision may evaluate (a typo in a budget must not run for
    /// hours): 10^7, 500 times the paper's budget.
    pub const MAX_SEQUENCES: usize = 10_000_000;

    /// Largest horizon (brute force at 7 is 4.8 million sequences).
    pub const MAX_HORIZON: usize = 12;

    /// Checks the sizes: horizon 1..=12, budgets > 0, at most [`Self::MAX_SEQUENCES`] sequences.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(crate::Error::InvalidConfig { field: format!("planner.{field}"), reason })
        };
        let horizon = self.horizon();
        if horizon == 0 || horizon > Self::MAX_HORIZON {
            return bad("horizon", format!("must be in 1..={}, got {horizon}", Self::MAX_HORIZON));
        }
        let sequences = match *self {
            Self::BruteForce { horizon } => {
                excavo_sim::rocks::N_PRIMITIVES.checked_pow(horizon as u32).unwrap_or(usize::MAX)
            }
            Self::RandomShooting { budget, .. } => budget,
            Self::Mcts { expansions, rollouts, .. } => {
                if expansions == 0 || rollouts == 0 {
                    return bad("expansions/rollouts", "must be > 0".into());
                }
                expansions.saturating_mul(rollouts)
            }
        };
        if sequences == 0 || sequences > Self::MAX_SEQUENCES {
            return bad(
                "budget",
                format!("{sequences} sequences per decision; need 1..={}", Self::MAX_SEQUENCES),
            );
        }
        Ok(())
    }

    /// The horizon k.
    pub fn horizon(&self) -> usize {
        match *self {
            Self::BruteForce { horizon }
            | Self::RandomShooting { horizon, .. }
            | Self::Mcts { horizon, .. } => horizon,
        }
    }

    /// The planner, drawing from `seed` where it samples.
    pub fn build(&self, seed: u64) -> Result<Box<dyn Planner + Send>> {
        self.validate()?;
        Ok(match *self {
            Self::BruteForce { horizon } => Box::new(crate::BruteForce { k: horizon }),
            Self::RandomShooting { horizon, budget } => {
                Box::new(crate::RandomShooting::new(horizon, budget, seed))
            }
            Self::Mcts { horizon, expansions, rollouts, selection } => Box::new(
                crate::Mcts::new(horizon, expansions, rollouts, seed).with_selection(selection),
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planners_are_read_from_toml_and_checked() {
        let c: PlannerConfig =
            toml::from_str("kind = \"mcts\"\nhorizon = 5\nexpansions = 1000\nrollouts = 20\n")
                .unwrap();
        let selection = crate::Selection::AverageValue;
        assert_eq!(
            c,
            PlannerConfig::Mcts { horizon: 5, expansions: 1000, rollouts: 20, selection }
        );
        assert_eq!(c.build(1).unwrap().name(), crate::Mcts::new(5, 1000, 20, 1).name());
        let c: PlannerConfig = toml::from_str("kind = \"brute_force\"\nhorizon = 3\n").unwrap();
        assert_eq!(c.build(0).unwrap().horizon(), 3);
        for bad in [
            "kind = \"brute_force\"\nhorizon = 3\nbudget = 5\n",
            "kind = \"annealing\"\nhorizon = 3\n",
            "kind = \"random_shooting\"\nhorizon = 5\n",
        ] {
            assert!(toml::from_str::<PlannerConfig>(bad).is_err(), "{bad}");
        }
        for bad in [
            PlannerConfig::BruteForce { horizon: 0 },
            PlannerConfig::BruteForce { horizon: 9 },
            PlannerConfig::RandomShooting { horizon: 5, budget: 0 },
            PlannerConfig::RandomShooting { horizon: 5, budget: usize::MAX },
            PlannerConfig::Mcts { horizon: 5, expansions: usize::MAX, rollouts: 2, selection },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
