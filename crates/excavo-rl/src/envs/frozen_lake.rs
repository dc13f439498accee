//! FrozenLake-v1: walk from S to G over a frozen lake without falling into a hole (H); on
//! slippery ice the walker moves in the intended direction with probability 1/3 and in each
//! perpendicular direction with 1/3.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::check_discrete;
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

/// One possible outcome of an action (Gymnasium's `P[s][a]` entries).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Probability.
    pub prob: f64,
    /// The state reached.
    pub next: usize,
    /// The reward (1 at the goal).
    pub reward: f64,
    /// Whether `next` is terminal (hole or goal).
    pub terminated: bool,
}

/// The lake. Actions: 0 left, 1 down, 2 right, 3 up; states numbered row-major.
///
/// Deserialising (a checkpoint) checks the lake whole: a table of `rows x cols` states, every
/// outcome's state inside it, probabilities that sum to 1, the current state inside it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "LakeData")]
pub struct FrozenLake {
    rows: usize,
    cols: usize,
    /// `table[s][a]`: the outcomes of action `a` in state `s`.
    table: Vec<[Vec<Transition>; 4]>,
    state: Option<usize>,
    rng: SerdeRng,
}

/// [`FrozenLake`] as serialised, before it is checked.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LakeData {
    rows: usize,
    cols: usize,
    table: Vec<[Vec<Transition>; 4]>,
    state: Option<usize>,
    rng: SerdeRng,
}

impl TryFrom<LakeData> for FrozenLake {
    type Error = String;

    fn try_from(d: LakeData) -> std::result::Result<Self, String> {
        let n = d.rows.checked_mul(d.cols).ok_or("lake size overflows")?;
        if n == 0 || d.table.len() != n {
            return Err(format!(
                "a {} x {} lake with {} table rows",
                d.rows,
                d.cols,
                d.table.len()
            ));
        }
        for (s, actions) in d.table.iter().enumerate() {
            for outcomes in actions {
                let total: f64 = outcomes.iter().map(|t| t.prob).sum();
                let ok = !outcomes.is_empty()
                    && outcomes.iter().all(|t| {
                        t.next < n && (0.0..=1.0).contains(&t.prob) && t.reward.is_finite()
                    })
                    && (total - 1.0).abs() < 1e-9;
                if !ok {
                    return Err(format!(
                        "state {s} has outcomes that are not a distribution over the lake"
                    ));
                }
            }
        }
        if d.state.is_some_and(|s| s >= n) {
            return Err(format!("the current state {:?} is outside the lake", d.state));
        }
        Ok(Self { rows: d.rows, cols: d.cols, table: d.table, state: d.state, rng: d.rng })
    }
}

impl FrozenLake {
    /// The 4x4 map `SFFF / FHFH / FFFH / HFFG`.
    pub fn four_by_four(slippery: bool) -> Self {
        Self::from_map(&["SFFF", "FHFH", "FFFH", "HFFG"], slippery)
    }

    /// A lake from its map rows (letters S, F, H, G; one S).
    fn from_map(map: &[&str], slippery: bool) -> Self {
        let grid: Vec<&[u8]> = map.iter().map(|r| r.as_bytes()).collect();
        let (rows, cols) = (grid.len(), grid[0].len());
        let outcome = |row: usize, col: usize, a: usize, prob: f64| {
            let (r, c) = match a {
                0 => (row, col.saturating_sub(1)),
                1 => ((row + 1).min(rows - 1), col),
                2 => (row, (col + 1).min(cols - 1)),
                _ => (row.saturating_sub(1), col),
            };
            let letter = grid[r][c];
            Transition {
                prob,
                next: r * cols + c,
                reward: if letter == b'G' { 1.0 } else { 0.0 },
                terminated: letter == b'G' || letter == b'H',
            }
        };
        let mut table = Vec::with_capacity(rows * cols);
        for (row, letters) in grid.iter().enumerate() {
            for (col, &letter) in letters.iter().enumerate() {
                let s = row * cols + col;
                table.push(std::array::from_fn(|a| {
                    if matches!(letter, b'G' | b'H') {
                        vec![Transition { prob: 1.0, next: s, reward: 0.0, terminated: true }]
                    } else if slippery {
                        [(a + 3) % 4, a, (a + 1) % 4]
                            .into_iter()
                            .map(|b| outcome(row, col, b, 1.0 / 3.0))
                            .collect()
                    } else {
                        vec![outcome(row, col, a, 1.0)]
                    }
                }));
            }
        }
        Self { rows, cols, table, state: None, rng: SerdeRng::from_seed(0) }
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.rows * self.cols
    }

    /// The outcomes of `action` in `state` (for dynamic programming and tests).
    pub fn transitions(&self, state: usize, action: usize) -> &[Transition] {
        &self.table[state][action]
    }

    /// The current state.
    pub fn state(&self) -> Option<usize> {
        self.state
    }
}

impl Env for FrozenLake {
    type Action = usize;

    fn name(&self) -> &'static str {
        "FrozenLake"
    }

    fn observation_space(&self) -> Space {
        Space::Discrete { n: self.n_states() }
    }

    fn action_space(&self) -> Space {
        Space::Discrete { n: 4 }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(seed) = seed {
            self.rng = SerdeRng::from_seed(seed);
        }
        self.state = Some(0);
        Ok((vec![0.0], Info::new()))
    }

    fn step(&mut self, action: &usize) -> Result<Step> {
        check_discrete(self.name(), *action, 4)?;
        let s = self.state.ok_or(Error::NotReset { env: "FrozenLake" })?;
        let outcomes = &self.table[s][*action];
        // Gymnasium's categorical_sample: the first outcome whose cumulative probability
        // exceeds a uniform draw.
        let u: f64 = self.rng.0.random();
        let mut cumulative = 0.0;
        let mut chosen = outcomes[outcomes.len() - 1];
        for t in outcomes {
            cumulative += t.prob;
            if cumulative > u {
                chosen = *t;
                break;
            }
        }
        self.state = Some(chosen.next);
        let mut info = Info::new();
        info.insert("prob", chosen.prob);
        Ok(Step {
            obs: vec![chosen.next as f32],
            reward: chosen.reward,
            terminated: chosen.terminated,
            truncated: false,
            info,
        })
    }
}
