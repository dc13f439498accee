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
