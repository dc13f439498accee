//! Random shooting: `samples` sequences drawn uniformly, evaluated in one batch, the best kept.

use excavo_sim::rocks::{N_PRIMITIVES, Primitive};
use excavo_sim::{ChaCha8Rng, rng_from_seed};
use rand::RngExt;

use crate::Result;
use crate::model::DynamicsModel;
use crate::planner::{Plan, PlanContext, PlanStats, Planner, argmax, check_horizon, score};

/// Random shooting at horizon `k` with a budget of `samples` sequences (the paper: 20,000).
#[derive(Debug)]
pub struct RandomShooting {
    /// The horizon.
    pub k: usize,
    /// Sequences per decision.
    pub samples: usize,
    rng: ChaCha8Rng,
}

impl RandomShooting {
    /// A planner drawing from `seed`.
    pub fn new(k: usize, samples: usize, seed: u64) -> Self {
        Self { k, samples, rng: rng_from_seed(seed) }
    }
}

impl Planner for RandomShooting {
    fn name(&self) -> String {
        format!("random-shooting k={} n={}", self.k, self.samples)
    }

    fn horizon(&self) -> usize {
        self.k
    }

    fn plan(&mut self, model: &mut dyn DynamicsModel, ctx: &PlanContext<'_>) -> Result<Plan> {
        check_horizon(self.k)?;
        let (k, n) = (self.k, self.samples.max(1));
        let sequences: Vec<Primitive> =
            (0..n * k).map(|_| Primitive::ALL[self.rng.random_range(0..N_PRIMITIVES)]).collect();
        let states = model.predict(ctx.history, &sequences, k)?;
        let values = score(&states, k, ctx);
        let best = argmax(&values);
        Ok(Plan {
            actions: sequences[best * k..(best + 1) * k].to_vec(),
            objective: values[best],
            predicted: states[best * k..(best + 1) * k].to_vec(),
            stats: PlanStats { sequences: n, model_steps: n * k, model_calls: 1 },
        })
    }
}
