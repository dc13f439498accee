//! Monte-Carlo tree search over action prefixes (UCT): each expansion adds one child to the tree
//! and completes its prefix with `rollouts` random sequences, evaluated in one model call; the
//! mean objective is backed up the path. The budget is `rollouts x expansions` sequences (the
//! paper: 20,000). UCT values are normalised by the range of objectives seen so far, so that the
//! exploration constant is independent of the objective's scale.
//!
//! The answer ([`Selection`]): by default the paper's reading — descend from the root through
//! the child of the highest *average* objective and return the best rollout through the node
//! reached ("the node with the lowest average cost might not be along the best trajectory",
//! Sec. VI-C) — or the best single rollout anywhere in the tree.

use excavo_sim::rocks::{BucketState, N_PRIMITIVES, Primitive};
use excavo_sim::{ChaCha8Rng, rng_from_seed};
use rand::RngExt;

use crate::model::DynamicsModel;
use crate::planner::{Plan, PlanContext, PlanStats, Planner, check_horizon, score};
use crate::{Error, Result};

/// How MCTS picks its answer from the searched tree.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Descend by the children's average objective; the best rollout through the node reached
    /// (the paper's, Sec. VI-C).
    #[default]
    AverageValue,
    /// The best single rollout evaluated (ours, a variant).
    BestRollout,
}

impl Selection {
    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::AverageValue => "average",
            Self::BestRollout => "best-rollout",
        }
    }
}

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
    /// How the answer is picked from the tree.
    pub selection: Selection,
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
    /// The best rollout through this node: index into the planner's rollout store.
    best: Option<usize>,
}

/// A rollout kept as some node's best: its objective, actions and predicted states.
struct Rollout {
    value: f64,
    actions: Vec<Primitive>,
    states: Vec<BucketState>,
}

impl Mcts {
    /// A planner with a budget of `rollouts * expansions` sequences, drawing from `seed`;
    /// exploration sqrt(2), the paper's average-value selection.
    pub fn new(k: usize, expansions: usize, rollouts: usize, seed: u64) -> Self {
        Self {
            k,
            expansions,
            rollouts,
            exploration: std::f64::consts::SQRT_2,
            selection: Selection::AverageValue,
            rng: rng_from_seed(seed),
        }
    }

    /// The same planner answering by `selection`.
    pub fn with_selection(mut self, selection: Selection) -> Self {
        self.selection = selection;
        self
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
            best: None,
        }
    }
}

/// The node reached from the root through the children of the highest average objective (the
/// more visited of equals).
fn by_average(nodes: &[Node]) -> usize {
    let mut id = 0;
    loop {
        let mut choice: Option<(f64, f64, usize)> = None;
        for &c in nodes[id].children.iter().flatten() {
            let n = &nodes[c];
            let key = (n.value_sum / n.visits.max(1.0), n.visits);
            if choice.is_none_or(|(m, v, _)| key.0 > m || (key.0 == m && key.1 > v)) {
                choice = Some((key.0, key.1, c));
            }
        }
        match choice {
            Some((_, _, c)) => id = c,
            None => return id,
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
        match self.selection {
            Selection::AverageValue => {
                format!("mcts k={} {}x{}", self.k, self.expansions, self.rollouts)
            }
            Selection::BestRollout => {
                format!("mcts k={} {}x{} best-rollout", self.k, self.expansions, self.rollouts)
            }
        }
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
        let mut store: Vec<Rollout> = Vec::new();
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
            for v in &values {
                lo = lo.min(*v);
                hi = hi.max(*v);
            }
            let i = crate::planner::argmax(&values);
            store.push(Rollout {
                value: values[i],
                actions: sequences[i * k..(i + 1) * k].to_vec(),
                states: states[i * k..(i + 1) * k].to_vec(),
            });
            let kept = store.len() - 1;
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            // Backup: the mean for UCT, the best rollout for the answer.
            let mut cur = Some(id);
            while let Some(n) = cur {
                nodes[n].visits += 1.0;
                nodes[n].value_sum += mean;
                if nodes[n].best.is_none_or(|b| store[kept].value > store[b].value) {
                    nodes[n].best = Some(kept);
                }
                cur = nodes[n].parent;
            }
        }
        let answer = match self.selection {
            Selection::AverageValue => nodes[by_average(&nodes)].best,
            Selection::BestRollout => nodes[0].best,
        };
        let Rollout { value, actions, states } =
            answer.map(|b| store.swap_remove(b)).ok_or_else(|| Error::InvalidConfig {
                field: "mcts".into(),
                reason: "nothing evaluated".into(),
            })?;
        Ok(Plan { actions, objective: value, predicted: states, stats })
    }
}
