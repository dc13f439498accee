//! zhu-rocks' dataset for dynamics learning (Sec. IV, VI-B): the 8:1:1 split of the collected
//! trajectories, and loss (1) in the paper's physical units.
//!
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

use crate::collection::{CollectionPolicy, TrajectoryRecord};
use crate::path::Depth;
use crate::{Error, Result};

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
