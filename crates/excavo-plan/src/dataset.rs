//! zhu-rocks' dataset for dynamics learning (Sec. IV, VI-B): training windows cut from the
//! collected trajectories with the paper's padding, the 8:1:1 split of the trajectories, and
//! loss (1) in the paper's physical units.
//!
//! - [`padded`] pads a trajectory's start as the paper does: `l - 1` copies of the first state,
//!   joined to it by `l - 1` null actions (the bucket stays put). [`windows`] cuts every window
//!   of `l` history states, the `k` actions after them and the `k` states they lead to from that
//!   padded stream. A window never runs past the last state, so a trajectory of `n` states gives
//!   `n - 1 - k + 1 = n - k` windows, and one of at most `k` states gives none (it is counted).
//!   The decoder reads only the `k` actions after the history (Fig. 4), and those always follow
//!   a real state: the pads' null actions are in the stream the windows are cut from, never in a
//!   window's actions.
//! - [`stratified_split`] splits by trajectory, never by window, stratified by collection policy
//!   and path depth: each policy's trajectories are shuffled within their depths (seeded), dealt
//!   out depth by depth in turn, and the first ones of that order go to test, the next to
//!   validation. Every policy with at least three trajectories is in every split; the collection
//!   lays policies out in contiguous blocks, so a contiguous split would not be.
//! - [`PhysicalErrors`] is loss (1) in metres, radians and newtons under the reading that makes
//!   the paper's example come out (docs/papers.md): per predicted step `sum_d c_d e_d^2` with
//!   `c = 10` on the pose (x, y, z, pitch) and 1 on the force, averaged over windows and steps.
//!   An error of 4.5 mm in position, 0.18 rad in angle and 0.10 N in force is
//!   `10 (0.0045^2 + 0.18^2) + 0.10^2 = 0.334`, the paper's "about 0.3".

use std::collections::BTreeMap;

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use excavo_sim::rocks::Trajectory;

use crate::collection::{CollectionPolicy, TrajectoryRecord};
use crate::path::Depth;
use crate::{Error, Result};

/// The null action's index in the one-hot encoding (after the nine primitives).
pub const NULL_ACTION: usize = excavo_nn::models::N_ACTIONS - 1;

/// A window's shape: `l` history states, `k` predicted ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowShape {
    /// History length `l`.
    pub history: usize,
    /// Prediction horizon `k`.
    pub horizon: usize,
}

impl WindowShape {
    /// Checks that both are at least 1.
    pub fn validate(&self) -> Result<()> {
        if self.history == 0 || self.horizon == 0 {
            return Err(Error::InvalidConfig {
                field: "window".into(),
                reason: format!("l and k must be >= 1, got {} and {}", self.history, self.horizon),
            });
        }
        Ok(())
    }
}

/// A trajectory's padded stream: `states[i]` indexes the trajectory's steps (`l - 1` zeros in
/// front), and `actions[i]` leads from `states[i]` to `states[i + 1]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Padded {
    /// Step indices, padded.
    pub states: Vec<usize>,
    /// Action indices (`NULL_ACTION` for the pads), one fewer than the states.
    pub actions: Vec<usize>,
}

/// The padded stream of `trajectory` for history `l` (module docs). A step after the first
/// without its action is a damaged record: an error naming the trajectory and step.
pub fn padded(trajectory: &Trajectory, history: usize) -> Result<Padded> {
    let pad = history.saturating_sub(1);
    let mut states = vec![0; pad];
    let mut actions = vec![NULL_ACTION; pad];
    for (i, step) in trajectory.steps.iter().enumerate() {
        states.push(i);
        if i > 0 {
            let Some(a) = step.action else {
                return Err(Error::InvalidConfig {
                    field: "trajectory".into(),
                    reason: format!("trajectory {} step {i} has no action", trajectory.id),
                });
            };
            actions.push(a.index());
        }
    }
    Ok(Padded { states, actions })
}

/// One training point of trajectory `trajectory`: step indices of its history (oldest first,
/// padded), the actions after it and the steps they lead to.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    /// Index of the trajectory in the list the windows were cut from.
    pub trajectory: usize,
    /// `l` step indices.
    pub history: Vec<usize>,
    /// `k` action indices.
    pub actions: Vec<usize>,
    /// `k` step indices: the prediction targets.
    pub targets: Vec<usize>,
}

/// The windows of a list of trajectories.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Windows {
    /// Every window, trajectory by trajectory, in time order.
    pub windows: Vec<Window>,
    /// Ids of the trajectories too short for one window (at most `k` states).
    pub too_short: Vec<u32>,
}

/// Every window of `shape` in `trajectories` (module docs).
pub fn windows(trajectories: &[Trajectory], shape: WindowShape) -> Result<Windows> {
    shape.validate()?;
    let (l, k) = (shape.history, shape.horizon);
    let mut out = Windows::default();
    for (t, trajectory) in trajectories.iter().enumerate() {
        let p = padded(trajectory, l)?;
        if p.states.len() < l + k {
            out.too_short.push(trajectory.id);
            continue;
        }
        for start in 0..=p.states.len() - l - k {
            out.windows.push(Window {
                trajectory: t,
                history: p.states[start..start + l].to_vec(),
                actions: p.actions[start + l - 1..start + l - 1 + k].to_vec(),
                targets: p.states[start + l..start + l + k].to_vec(),
            });
        }
    }
    Ok(out)
}

/// How the trajectories are divided.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SplitConfig {
    /// Share of each policy's trajectories held out for validation (the paper: 0.1).
    pub validation: f64,
    /// Share held out for testing (the paper: 0.1).
    pub test: f64,
    /// Seed of the shuffles.
    pub seed: u64,
}

impl Default for SplitConfig {
    fn default() -> Self {
        Self { validation: 0.1, test: 0.1, seed: 0 }
    }
}

impl SplitConfig {
    /// Checks the shares.
    pub fn validate(&self) -> Result<()> {
        let ok = |s: f64| s.is_finite() && (0.0..1.0).contains(&s);
        if ok(self.validation) && ok(self.test) && self.validation + self.test < 1.0 {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                field: "split".into(),
                reason: format!(
                    "validation and test shares in [0, 1) summing below 1, got {} and {}",
                    self.validation, self.test
                ),
            })
        }
    }
}

/// Trajectory ids per split, each list ascending.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrajectorySplit {
    /// Training trajectories.
    pub train: Vec<u32>,
    /// Validation trajectories.
    pub validation: Vec<u32>,
    /// Test trajectories.
    pub test: Vec<u32>,
    /// Policies with fewer than three trajectories, kept whole in training.
    pub train_only: Vec<CollectionPolicy>,
}

/// Held-out count of `n` for `share`: rounded, and at least one when `n >= 3` and the share is
/// not zero.
fn held_out(n: usize, share: f64) -> usize {
    if share == 0.0 {
        return 0;
    }
    let k = (share * n as f64).round() as usize;
    if n >= 3 { k.max(1) } else { k }
}

/// The 8:1:1 split of `records` by trajectory, stratified by policy and depth (module docs).
pub fn stratified_split(
    records: &[TrajectoryRecord],
    config: &SplitConfig,
) -> Result<TrajectorySplit> {
    config.validate()?;
    let mut groups: BTreeMap<CollectionPolicy, BTreeMap<Depth, Vec<u32>>> = BTreeMap::new();
    for r in records {
        groups.entry(r.policy).or_default().entry(r.depth).or_default().push(r.id);
    }
    let mut rng = excavo_sim::rng_from_seed(config.seed);
    let mut split = TrajectorySplit::default();
    for (policy, depths) in groups {
        // Shuffled within each depth, then dealt depth by depth in turn.
        let mut columns: Vec<Vec<u32>> = depths.into_values().collect();
        for c in &mut columns {
            c.shuffle(&mut rng);
        }
        let longest = columns.iter().map(Vec::len).max().unwrap_or(0);
        let order: Vec<u32> = (0..longest)
            .flat_map(|i| columns.iter().filter_map(move |c| c.get(i).copied()))
            .collect();
        let n = order.len();
        if n < 3 {
            split.train_only.push(policy);
            split.train.extend(&order);
            continue;
        }
        let (n_test, n_val) = (held_out(n, config.test), held_out(n, config.validation));
        if n_test + n_val >= n {
            return Err(Error::InvalidConfig {
                field: "split".into(),
                reason: format!(
                    "policy {} has {n} trajectories: {n_test} test and {n_val} validation leave \
                     none to train on",
                    policy.name()
                ),
            });
        }
        split.test.extend(&order[..n_test]);
        split.validation.extend(&order[n_test..n_test + n_val]);
        split.train.extend(&order[n_test + n_val..]);
    }
    for ids in [&mut split.train, &mut split.validation, &mut split.test] {
        ids.sort_unstable();
    }
    Ok(split)
}

/// The weights `c` of loss (1): 10 on the pose (x, y, z, pitch), 1 on the force.
pub const LOSS_WEIGHTS: [f64; 7] = [10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 1.0];

/// Prediction errors in physical units over predicted steps (pose x, y, z in m, pitch in rad,
/// force in N).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhysicalErrors {
    /// Loss (1): mean over steps of `sum_d c_d e_d^2` ([`LOSS_WEIGHTS`]).
    pub loss: f64,
    /// Mean Euclidean position error (mm).
    pub position_mm: f64,
    /// Mean absolute pitch error (rad).
    pub angle_rad: f64,
    /// Mean Euclidean force error (N).
    pub force_n: f64,
    /// Steps measured.
    pub steps: usize,
}

impl PhysicalErrors {
    /// The errors of `predicted` against `truth`, one `[x, y, z, pitch, fx, fy, fz]` row per
    /// predicted step; rows of different counts or non-finite values are errors.
    pub fn of(predicted: &[[f64; 7]], truth: &[[f64; 7]]) -> Result<Self> {
        if predicted.len() != truth.len() {
            return Err(Error::InvalidConfig {
                field: "physical_errors".into(),
                reason: format!("{} predictions for {} targets", predicted.len(), truth.len()),
            });
        }
        let mut out = Self { steps: predicted.len(), ..Self::default() };
        for (i, (p, t)) in predicted.iter().zip(truth).enumerate() {
            if p.iter().chain(t).any(|v| !v.is_finite()) {
                return Err(Error::InvalidConfig {
                    field: "physical_errors".into(),
                    reason: format!("row {i} is not finite"),
                });
            }
            let e: [f64; 7] = std::array::from_fn(|d| p[d] - t[d]);
            out.loss += e.iter().zip(LOSS_WEIGHTS).map(|(e, c)| c * e * e).sum::<f64>();
            out.position_mm += 1000.0 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            out.angle_rad += e[3].abs();
            out.force_n += (e[4] * e[4] + e[5] * e[5] + e[6] * e[6]).sqrt();
        }
        let n = out.steps.max(1) as f64;
        out.loss /= n;
        out.position_mm /= n;
        out.angle_rad /= n;
        out.force_n /= n;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use excavo_sim::rocks::{BucketPose, BucketState, Primitive, TrajectoryStep};

    use super::*;

    fn records(per_policy: &[(CollectionPolicy, usize)]) -> Vec<TrajectoryRecord> {
        let mut out = Vec::new();
        for &(policy, n) in per_policy {
            for _ in 0..n {
                let id = out.len() as u32;
                out.push(TrajectoryRecord {
                    id,
                    seed: u64::from(id),
                    policy,
                    depth: [Depth::Shallow, Depth::Medium, Depth::Deep][id as usize % 3],
                    states: 10,
                    jammed: false,
                    mass_kg: 0.0,
                    simulated_s: 1.0,
                });
            }
        }
        out
    }

    fn trajectory(id: u32, actions: &[Primitive]) -> Trajectory {
        let state = |i: usize| BucketState {
            pose: BucketPose { x: 0.5 - 0.01 * i as f64, y: 0.0, z: 0.1, pitch: 0.0 },
            force: [i as f64, 0.0, 0.0],
        };
        let mut steps = vec![TrajectoryStep {
            time: 0.0,
            action: None,
            jammed: false,
            state: state(0),
            image: None,
        }];
        for (i, a) in actions.iter().enumerate() {
            steps.push(TrajectoryStep {
                time: (i + 1) as f64,
                action: Some(*a),
                jammed: false,
                state: state(i + 1),
                image: None,
            });
        }
        Trajectory { id, seed: 0, policy: "random".into(), steps, jammed: false, mass: 0.0 }
    }

    #[test]
    fn windows_pad_the_start_with_null_actions_and_stop_at_the_last_state() {
        use Primitive::*;
        let acts = [XPlus, XMinus, ZPlus, ZMinus, PitchPlus, PitchMinus];
        let long = trajectory(4, &acts); // 7 states
        let (l, k) = (3, 2);
        let p = padded(&long, l).unwrap();
        // l - 1 = 2 copies of the first state, joined to it by 2 null actions, then the trajectory.
        assert_eq!(p.states, [0, 0, 0, 1, 2, 3, 4, 5, 6]);
        assert_eq!(p.actions[..2], [NULL_ACTION; 2]);
        assert_eq!(p.actions.iter().filter(|a| **a == NULL_ACTION).count(), l - 1);
        assert_eq!(p.actions[2..], acts.map(Primitive::index));
        let short = trajectory(9, &[XPlus, XPlus]); // 3 states: one window at k = 2
        let tiny = trajectory(10, &[XPlus]); // 2 states: none
        let trajectories = [long.clone(), short, tiny];
        let w = windows(&trajectories, WindowShape { history: l, horizon: k }).unwrap();
        // n - k windows per trajectory: 7 - 2 = 5, 3 - 2 = 1; the 2-state one is counted.
        assert_eq!(w.windows.len(), 5 + 1);
        assert_eq!(w.too_short, [10]);
        // The first window: the first state three times, the first two actions, states 1 and 2.
        let first = &w.windows[0];
        assert_eq!((first.history.clone(), first.targets.clone()), (vec![0, 0, 0], vec![1, 2]));
        assert_eq!(first.actions, [XPlus.index(), XMinus.index()]);
        // The last stops at the last state: history 2, 3, 4, targets 5, 6.
        let last = &w.windows[4];
        assert_eq!((last.history.clone(), last.targets.clone()), (vec![2, 3, 4], vec![5, 6]));
        assert_eq!(last.actions, [PitchPlus.index(), PitchMinus.index()]);
        // Targets follow their actions: target j is reached by action j from the step before.
        for win in &w.windows {
            let steps = &trajectories[win.trajectory].steps;
            for (j, t) in win.targets.iter().enumerate() {
                assert_eq!(steps[*t].action.map(Primitive::index), Some(win.actions[j]));
            }
            assert!(!win.actions.contains(&NULL_ACTION), "the decoder never reads a pad");
        }
        // l = 1: no padding.
        assert_eq!(padded(&long, 1).unwrap().states.len(), 7);
        let mut broken = long;
        broken.steps[3].action = None;
        assert!(windows(&[broken], WindowShape { history: l, horizon: k }).is_err());
        assert!(windows(&[], WindowShape { history: 0, horizon: 1 }).is_err());
    }

    #[test]
    fn the_split_is_by_trajectory_stratified_and_seeded() {
        use CollectionPolicy::*;
        // Contiguous blocks per policy, as the collection lays them out.
        let recs = records(&[
            (Random, 120),
            (Follow, 45),
            (ClosedLoop, 45),
            (OpenLoop, 45),
            (StochasticFollow, 45),
        ]);
        let split = stratified_split(&recs, &SplitConfig::default()).unwrap();
        let all: Vec<u32> =
            split.train.iter().chain(&split.validation).chain(&split.test).copied().collect();
        let mut sorted = all.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), recs.len(), "every trajectory in exactly one split");
        assert_eq!(all.len(), recs.len());
        let policy_of = |id: &u32| recs[*id as usize].policy;
        for ids in [&split.train, &split.validation, &split.test] {
            for p in CollectionPolicy::ALL {
                assert!(ids.iter().any(|id| policy_of(id) == p), "{} missing", p.name());
            }
        }
        // 8:1:1 per policy: 120 -> 12 / 12 / 96, 45 -> 5 (4.5 rounds up) / 5 / 35.
        assert_eq!(split.test.len(), 12 + 4 * 5);
        assert_eq!(split.validation.len(), 12 + 4 * 5);
        // Depths are dealt in turn: a policy's 12 test trajectories hold 4 of each depth.
        let random_test: Vec<&u32> =
            split.test.iter().filter(|id| policy_of(id) == Random).collect();
        for depth in [Depth::Shallow, Depth::Medium, Depth::Deep] {
            let n = random_test.iter().filter(|id| recs[***id as usize].depth == depth).count();
            assert_eq!(n, 4, "{depth:?}");
        }
        assert_eq!(stratified_split(&recs, &SplitConfig::default()).unwrap(), split);
        let other = stratified_split(&recs, &SplitConfig { seed: 1, ..SplitConfig::default() });
        assert_ne!(other.unwrap().test, split.test, "the seed matters");
        // A policy too small to split stays in training, and says so.
        let tiny =
            stratified_split(&records(&[(Random, 30), (Follow, 2)]), &SplitConfig::default())
                .unwrap();
        assert_eq!(tiny.train_only, vec![Follow]);
        assert!(tiny.train.contains(&30) && tiny.train.contains(&31));
        assert!(SplitConfig { validation: 0.6, test: 0.5, seed: 0 }.validate().is_err());
    }

    #[test]
    fn the_loss_in_physical_units_matches_the_papers_example_and_a_hand_computation() {
        // The paper's scale: 4.5 mm in position, 0.18 rad in angle, 0.10 N in force.
        let truth = [[0.3, 0.0, 0.1, 0.5, 1.0, 0.0, 2.0]];
        let pred = [[0.3 + 0.0045, 0.0, 0.1, 0.5 + 0.18, 1.0, 0.0, 2.1]];
        let e = PhysicalErrors::of(&pred, &truth).unwrap();
        assert!((e.loss - 0.334_202_5).abs() < 1e-9, "{}", e.loss);
        assert!((e.loss - 0.3).abs() < 0.05, "the paper's 'about 0.3'");
        assert!((e.position_mm - 4.5).abs() < 1e-9 && (e.angle_rad - 0.18).abs() < 1e-12);
        assert!((e.force_n - 0.1).abs() < 1e-9);
        // Two steps: the means. Step 2 errs 3 cm in z and 1 N in fx: 10 * 0.03^2 + 1 = 1.009.
        let truth2 = [truth[0], [0.0; 7]];
        let pred2 = [pred[0], [0.0, 0.0, 0.03, 0.0, 1.0, 0.0, 0.0]];
        let e2 = PhysicalErrors::of(&pred2, &truth2).unwrap();
        assert!((e2.loss - (0.334_202_5 + 1.009) / 2.0).abs() < 1e-9, "{}", e2.loss);
        assert!((e2.position_mm - (4.5 + 30.0) / 2.0).abs() < 1e-9);
        assert_eq!(e2.steps, 2);
        assert!(PhysicalErrors::of(&pred2, &truth).is_err(), "counts differ");
        let nan = [[f64::NAN; 7]];
        assert!(PhysicalErrors::of(&nan, &truth).is_err());
    }
}
