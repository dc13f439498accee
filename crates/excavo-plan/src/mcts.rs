//! Monte-Carlo tree search over action prefixes (UCT): each expansion adds one child to the tree
//! and completes its prefix with `rollouts` random sequences, evaluated in one model call; the
//! mean objective is backed up the path. The budget is `rollouts x expansions` sequences (the
//! paper: 20,000). UCT values are normalised by the range of objectives seen so far, so that the
//! exploration constant is independent of the objective's scale.

use excavo_sim::rocks::{BucketState, N_PRIMITIVES, Primitive};
use excavo_sim::{ChaCha8Rng, rng_from_seed};
use rand::RngExt;

use crate::model::DynamicsModel;
use crate::planner::{Plan, PlanContext, PlanStats, Planner, check_horizon, score};
use crate::{Error, Result};

/// MCTS at horizon `k`.
#[derive(Debug)]
pub struct Mcts {
    /// The horizon.
    pub k: usize,
    /// Tree expansions per decision.
    pub expansions: usize,
    /// Random completions per expansion.
    pub rollouts: usize,
    /// UCT exploration constant (on objectives normalised to [0, 1]).
    pub exploration: f64,
    rng: ChaCha8Rng,
}

struct Node {
    depth: usize,
    action: Option<Primitive>,
    parent: Option<usize>,
    children: [Option<usize>; N_PRIMITIVES],
    untried: Vec<Primitive>,
    visits: f64,
    value_sum: f64,
}

impl Mcts {
    /// A planner with a budget of `rollouts * expansions` sequences, drawing from `seed`;
    /// exploration sqrt(2).
    pub fn new(k: usize, expansions: usize, rollouts: usize, seed: u64) -> Self {
        Self {
            k,
            expansions,
            rollouts,
            exploration: std::f64::consts::SQRT_2,
            rng: rng_from_seed(seed),
        }
    }

    fn new_node(&mut self, depth: usize, action: Option<Primitive>, parent: Option<usize>) -> Node {
        let mut untried = Primitive::ALL.to_vec();
        // Expansion order is random, so equal budgets do not favour the first primitives.
        for i in (1..untried.len()).rev() {
            untried.swap(i, self.rng.random_range(0..=i));
        }
        Node {
            depth,
            action,
            parent,
            children: [None; N_PRIMITIVES],
            untried,
            visits: 0.0,
            value_sum: 0.0,
        }
    }
}

fn prefix_of(nodes: &[Node], mut id: usize) -> Vec<Primitive> {
    let mut out = Vec::new();
    while let Some(a) = nodes[id].action {
        out.push(a);
        id = nodes[id].parent.unwrap_or(0);
    }
    out.reverse();
    out
}

impl Planner for Mcts {
    fn name(&self) -> String {
        format!("mcts k={} {}x{}", self.k, self.expansions, self.rollouts)
    }

    fn horizon(&self) -> usize {
        self.k
    }

    fn plan(&mut self, model: &mut dyn DynamicsModel, ctx: &PlanContext<'_>) -> Result<Plan> {
        check_horizon(self.k)?;
        if self.expansions == 0 || self.rollouts == 0 {
            return Err(Error::InvalidConfig {
                field: "mcts".into(),
                reason: "expansions and rollouts must be >= 1".into(),
            });
        }
        let k = self.k;
        let root = self.new_node(0, None, None);
        let mut nodes = vec![root];
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut best: Option<(f64, Vec<Primitive>, Vec<BucketState>)> = None;
        let mut stats = PlanStats::default();
        for _ in 0..self.expansions {
            // Selection: descend through fully expanded nodes by UCT.
            let mut id = 0;
            while nodes[id].untried.is_empty() && nodes[id].depth < k {
                let parent_visits = nodes[id].visits.max(1.0);
                let span = if hi > lo { hi - lo } else { 1.0 };
                let mut choice = None;
                let mut choice_value = f64::NEG_INFINITY;
                for child in nodes[id].children.iter().flatten() {
                    let c = &nodes[*child];
                    let mean = (c.value_sum / c.visits.max(1.0) - lo) / span;
                    let u =
                        mean + self.exploration * (parent_visits.ln() / c.visits.max(1.0)).sqrt();
                    if u > choice_value {
                        choice_value = u;
                        choice = Some(*child);
                    }
                }
                match choice {
                    Some(c) => id = c,
                    None => break,
                }
            }
            // Expansion: one untried child (a full-depth node is re-evaluated instead).
            if nodes[id].depth < k
                && let Some(action) = nodes[id].untried.pop()
            {
                let child = self.new_node(nodes[id].depth + 1, Some(action), Some(id));
                nodes.push(child);
                let cid = nodes.len() - 1;
                nodes[id].children[action.index()] = Some(cid);
                id = cid;
            }
            // Rollouts: random completions of the prefix, one batch.
            let prefix = prefix_of(&nodes, id);
            let r = self.rollouts;
            let mut sequences = Vec::with_capacity(r * k);
            for _ in 0..r {
                sequences.extend_from_slice(&prefix);
                sequences.extend(
                    (prefix.len()..k)
                        .map(|_| Primitive::ALL[self.rng.random_range(0..N_PRIMITIVES)]),
                );
            }
            let states = model.predict(ctx.history, &sequences, k)?;
            let values = score(&states, k, ctx);
            stats.sequences += r;
            stats.model_steps += r * k;
            stats.model_calls += 1;
            for (i, v) in values.iter().enumerate() {
                lo = lo.min(*v);
                hi = hi.max(*v);
                if best.as_ref().is_none_or(|b| *v > b.0) {
                    best = Some((
                        *v,
                        sequences[i * k..(i + 1) * k].to_vec(),
                        states[i * k..(i + 1) * k].to_vec(),
                    ));
                }
            }
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            // Backup.
            let mut cur = Some(id);
            while let Some(n) = cur {
                nodes[n].visits += 1.0;
                nodes[n].value_sum += mean;
                cur = nodes[n].parent;
            }
        }
        let (objective, actions, predicted) = best.ok_or_else(|| Error::InvalidConfig {
            field: "mcts".into(),
            reason: "nothing evaluated".into(),
        })?;
        Ok(Plan { actions, objective, predicted, stats })
    }
}
