//! Brute force over all `9^k` sequences, evaluated through the model's prefix tree: every
//! node's objective share is computed once and summed along each leaf's path.

use excavo_sim::rocks::N_PRIMITIVES;

use crate::Result;
use crate::model::{DynamicsModel, leaf_sequence};
use crate::planner::{Plan, PlanContext, PlanStats, Planner, argmax, check_horizon};

/// Exhaustive search at horizon `k` (the paper uses 3 and 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BruteForce {
    /// The horizon.
    pub k: usize,
}

impl Planner for BruteForce {
    fn name(&self) -> String {
        format!("brute-force k={}", self.k)
    }

    fn horizon(&self) -> usize {
        self.k
    }

    fn plan(&mut self, model: &mut dyn DynamicsModel, ctx: &PlanContext<'_>) -> Result<Plan> {
        check_horizon(self.k)?;
        let k = self.k;
        let tree = model.predict_tree(ctx.history, k)?;
        // Prefix sums of the objective shares, level by level.
        let mut prefix: Vec<f64> = Vec::new();
        let mut model_steps = 0;
        for level in &tree.levels {
            model_steps += level.len();
            let next: Vec<f64> = level
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let parent = if prefix.is_empty() { 0.0 } else { prefix[i / N_PRIMITIVES] };
                    parent + ctx.cost.state_objective(ctx.path, s, k)
                })
                .collect();
            prefix = next;
        }
        let best = argmax(&prefix);
        Ok(Plan {
            actions: leaf_sequence(best, k),
            objective: prefix[best],
            predicted: (0..k).map(|j| *tree.state(best, j)).collect(),
            stats: PlanStats { sequences: prefix.len(), model_steps, model_calls: 1 },
        })
    }
}
