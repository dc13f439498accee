//! zhu-rocks' planning objective (eq. 2, Sec. V-B), maximised:
//! `J = w1 g_prog + w2 g_track + w3 g_col` with `w = (0.8, -1.05, -1/1500)`.
//!
//! For k predicted states: `g_prog` is the mean progress of their closest path points;
//! `g_track` the mean *adjusted* distance to those points, the distance being Euclidean over
//! (x, y, z, 0.15 pitch) and its part below 0.015 scaled by 0.2; `g_col` the mean excess of
//! `|F|` over 17.5 N.

use excavo_sim::rocks::{BucketPose, BucketState};
use serde::{Deserialize, Serialize};

use crate::path::ReferencePath;
use crate::{Error, Result};

/// The objective's weights and thresholds (the paper's by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostConfig {
    /// `(w1, w2, w3)`.
    pub weights: [f64; 3],
    /// Weight of the angle (rad) against positions (m) in distances.
    pub angle_weight: f64,
    /// Distances below this (m) count only `tolerance_scale` of their length.
    pub tolerance: f64,
    /// Scale of the part below `tolerance`.
    pub tolerance_scale: f64,
    /// Contact forces below this (N) are free.
    pub force_threshold: f64,
}

impl Default for CostConfig {
    fn default() -> Self {
        Self {
            weights: [0.8, -1.05, -1.0 / 1500.0],
            angle_weight: 0.15,
            tolerance: 0.015,
            tolerance_scale: 0.2,
            force_threshold: 17.5,
        }
    }
}

/// The three terms and the objective for one predicted trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostTerms {
    /// Mean progress.
    pub progress: f64,
    /// Mean adjusted tracking distance.
    pub tracking: f64,
    /// Mean force excess (N).
    pub collision: f64,
    /// `J`.
    pub objective: f64,
}

impl CostConfig {
    /// Whether these are the paper's values.
    pub fn is_paper(&self) -> bool {
        *self == Self::default()
    }

    /// Checks the values: weights finite with |w| <= 1,000; the angle weight in [0, 10], the
    /// tolerance in [0, 1] m and its scale in [0, 1]; the force threshold in [0, 1,000] N.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(Error::InvalidConfig { field: format!("cost.{field}"), reason })
        };
        if let Some(w) = self.weights.iter().find(|w| !(w.is_finite() && w.abs() <= 1e3)) {
            return bad("weights", format!("each must be finite with |w| <= 1000, got {w}"));
        }
        let ranges = [
            ("angle_weight", self.angle_weight, 10.0),
            ("tolerance", self.tolerance, 1.0),
            ("tolerance_scale", self.tolerance_scale, 1.0),
            ("force_threshold", self.force_threshold, 1e3),
        ];
        for (field, v, max) in ranges {
            if !(0.0..=max).contains(&v) {
                return bad(field, format!("must be in [0, {max}], got {v}"));
            }
        }
        Ok(())
    }

    /// The unscaled distance between two poses: Euclidean over (x, y, z, angle_weight * pitch).
    pub fn distance(&self, a: &BucketPose, b: &BucketPose) -> f64 {
        let dp = self.angle_weight * (a.pitch - b.pitch);
        ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2) + dp * dp).sqrt()
    }

    /// The adjusted distance: the part below `tolerance` scaled by `tolerance_scale`.
    pub fn adjusted(&self, d: f64) -> f64 {
        self.tolerance_scale * d.min(self.tolerance) + (d - self.tolerance).max(0.0)
    }

    /// One state's contribution `(progress, adjusted distance, force excess)`.
    pub fn state_terms(&self, path: &ReferencePath, state: &BucketState) -> (f64, f64, f64) {
        let closest = path.closest(&state.pose);
        let d = self.distance(&state.pose, &closest.pose);
        let excess = (state.force_norm() - self.force_threshold).max(0.0);
        (closest.progress, self.adjusted(d), excess)
    }

    /// One state's share of `J` in a trajectory of `k` states (J is the sum of these).
    pub fn state_objective(&self, path: &ReferencePath, state: &BucketState, k: usize) -> f64 {
        let (p, t, c) = self.state_terms(path, state);
        let [w1, w2, w3] = self.weights;
        (w1 * p + w2 * t + w3 * c) / k as f64
    }

    /// The terms and `J` of a predicted trajectory.
    pub fn evaluate(&self, path: &ReferencePath, states: &[BucketState]) -> CostTerms {
        let k = states.len().max(1) as f64;
        let (mut p, mut t, mut c) = (0.0, 0.0, 0.0);
        for s in states {
            let (sp, st, sc) = self.state_terms(path, s);
            p += sp;
            t += st;
            c += sc;
        }
        let (progress, tracking, collision) = (p / k, t / k, c / k);
        let [w1, w2, w3] = self.weights;
        CostTerms {
            progress,
            tracking,
            collision,
            objective: w1 * progress + w2 * tracking + w3 * collision,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::{Phase, Waypoint};

    fn line() -> ReferencePath {
        let w = |x, phase| Waypoint { x, z: 0.0, pitch: 0.0, phase };
        ReferencePath::new(0.0, vec![w(0.0, Phase::Dig), w(-1.0, Phase::Drag)]).unwrap()
    }

    fn state(x: f64, z: f64, pitch: f64, force: [f64; 3]) -> BucketState {
        BucketState { pose: BucketPose { x, y: 0.0, z, pitch }, force }
    }

    #[test]
    fn terms_match_hand_computation() {
        let c = CostConfig::default();
        let path = line();
        // On the path at 25 %, 1 cm above (below the 1.5 cm threshold), 20 N force.
        let a = state(-0.25, 0.01, 0.0, [0.0, 0.0, 20.0]);
        // At 75 %, 3 cm above and 0.2 rad off: d = sqrt(0.03^2 + 0.03^2), 10 N.
        let b = state(-0.75, 0.03, 0.2, [6.0, 8.0, 0.0]);
        let t = c.evaluate(&path, &[a, b]);
        let d_b = (0.03f64.powi(2) + (0.15f64 * 0.2).powi(2)).sqrt();
        let adj_a = 0.2 * 0.01;
        let adj_b = 0.2 * 0.015 + (d_b - 0.015);
        assert!((t.progress - 0.5).abs() < 1e-12);
        assert!((t.tracking - (adj_a + adj_b) / 2.0).abs() < 1e-12);
        assert!((t.collision - 2.5 / 2.0).abs() < 1e-12);
        let j = 0.8 * 0.5 - 1.05 * (adj_a + adj_b) / 2.0 - 1.25 / 1500.0;
        assert!((t.objective - j).abs() < 1e-12);
        let split: f64 = [a, b].iter().map(|s| c.state_objective(&path, s, 2)).sum();
        assert!((split - j).abs() < 1e-12);
    }

    /// The angle and lateral terms are differences: a path that pitches and lies off y = 0 (the
    /// close phase's curl), where adding the two pitches or the two y's would give other numbers.
    #[test]
    fn the_angle_and_lateral_terms_are_differences_to_the_path() {
        let c = CostConfig::default();
        let w = |x, pitch, phase| Waypoint { x, z: 0.0, pitch, phase };
        let path =
            ReferencePath::new(0.05, vec![w(0.0, 0.2, Phase::Close), w(-1.0, 0.2, Phase::Close)])
                .unwrap();
        let s = BucketState {
            pose: BucketPose { x: -0.5, y: 0.02, z: 0.0, pitch: 0.3 },
            force: [0.0; 3],
        };
        let closest = path.closest(&s.pose);
        assert_eq!((closest.pose.y, closest.pose.pitch), (0.05, 0.2));
        let d = c.distance(&s.pose, &closest.pose);
        let expected = (0.03f64.powi(2) + (0.15f64 * 0.1).powi(2)).sqrt();
        assert!((d - expected).abs() < 1e-12, "{d} against {expected}");
        let (_, tracking, _) = c.state_terms(&path, &s);
        assert!((tracking - (0.2 * 0.015 + (expected - 0.015))).abs() < 1e-12);
        // On the path's plane at its pitch the distance is zero.
        let on = BucketState { pose: BucketPose { y: 0.05, pitch: 0.2, ..s.pose }, ..s };
        assert_eq!(c.distance(&on.pose, &path.closest(&on.pose).pose), 0.0);
    }

    #[test]
    fn thresholds_are_exact() {
        let c = CostConfig::default();
        assert_eq!(c.adjusted(0.015), 0.2 * 0.015);
        assert!((c.adjusted(0.025) - (0.003 + 0.01)).abs() < 1e-15);
        let at = state(0.0, 0.0, 0.0, [0.0, 17.5, 0.0]);
        assert_eq!(c.state_terms(&line(), &at).2, 0.0);
        assert!(CostConfig { force_threshold: -1.0, ..c }.validate().is_err());
        assert!(CostConfig { tolerance_scale: 2.0, ..c }.validate().is_err());
        assert!(CostConfig { weights: [0.8, f64::NAN, 0.0], ..c }.validate().is_err());
        assert!(CostConfig { weights: [0.2, -1.05, 0.0], ..c }.validate().is_ok());
        assert!(c.validate().is_ok() && c.is_paper());
    }
}
