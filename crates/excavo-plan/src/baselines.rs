//! zhu-rocks' scripted baselines (Sec. VI-A): Follow, Closed-loop, Open-loop, and the
//! stochastic Follow and bounded random policies used for data collection.
//!
//! Follow chases a reference point on the path: once the bucket is within 4 cm of it in x, the
//! point advances 2 cm along the path (but not beyond 2 cm past the bucket's closest path point:
//! our reading); each step takes the non-wiggle primitive whose nominal result is closest to the
//! point by the unscaled tracking distance (angle weighted 0.15).

use excavo_sim::rocks::{BucketPose, BucketState, N_PRIMITIVES, Primitive, PrimitiveParams};
use excavo_sim::{ChaCha8Rng, rng_from_seed};
use rand::RngExt;

use crate::Result;
use crate::cost::CostConfig;
use crate::model::History;
use crate::mpc::{Controller, EpisodeConfig};
use crate::path::ReferencePath;

/// The eight primitives Follow chooses from (no wiggle).
const CARTESIAN: [Primitive; 8] = [
    Primitive::XPlus,
    Primitive::XMinus,
    Primitive::YPlus,
    Primitive::YMinus,
    Primitive::ZPlus,
    Primitive::ZMinus,
    Primitive::PitchPlus,
    Primitive::PitchMinus,
];

/// The Follow baseline.
#[derive(Clone, Debug, PartialEq)]
pub struct Follow {
    /// Primitive parameters (for the nominal results).
    pub primitives: PrimitiveParams,
    /// The distance (angle weight).
    pub cost: CostConfig,
    /// How far the reference point advances (m of path): 0.02.
    pub advance: f64,
    /// The x distance under which it advances (m): 0.04.
    pub x_tolerance: f64,
    /// The reference point's arc length.
    reference: f64,
}

impl Follow {
    /// The paper's Follow, starting at the path's beginning.
    pub fn new(primitives: PrimitiveParams, cost: CostConfig) -> Self {
        Self { primitives, cost, advance: 0.02, x_tolerance: 0.04, reference: 0.0 }
    }

    /// The reference point now.
    pub fn reference(&self, path: &ReferencePath) -> BucketPose {
        path.at_arc(self.reference).0
    }

    /// The greedy primitive from `pose` (advancing the reference point first if close).
    pub fn choose(&mut self, pose: &BucketPose, path: &ReferencePath) -> Primitive {
        if (pose.x - self.reference(path).x).abs() < self.x_tolerance {
            // Our reading: the point never runs more than one advance ahead of the bucket's
            // closest path point, or it would leave a bucket that lags in z behind for good.
            let closest = path.closest(pose).progress * path.length();
            let next = (self.reference + self.advance).min(closest + self.advance);
            self.reference = self.reference.max(next).min(path.length());
        }
        let target = self.reference(path);
        let mut best = (f64::INFINITY, CARTESIAN[0]);
        for p in CARTESIAN {
            let d = self.cost.distance(&pose.offset(self.primitives.displacement(p)), &target);
            if d < best.0 {
                best = (d, p);
            }
        }
        best.1
    }
}

impl Controller for Follow {
    fn name(&self) -> String {
        "follow".into()
    }

    fn history_len(&self) -> usize {
        1
    }

    fn decide(&mut self, history: &History, path: &ReferencePath) -> Result<Option<Primitive>> {
        Ok(Some(self.choose(&history.current().pose, path)))
    }
}

/// Follow with a wiggle after every two other actions.
#[derive(Clone, Debug, PartialEq)]
pub struct ClosedLoop {
    /// The Follow it wraps.
    pub follow: Follow,
    since_wiggle: usize,
}

impl ClosedLoop {
    /// The paper's Closed-loop baseline.
    pub fn new(primitives: PrimitiveParams, cost: CostConfig) -> Self {
        Self { follow: Follow::new(primitives, cost), since_wiggle: 0 }
    }

    fn choose(&mut self, pose: &BucketPose, path: &ReferencePath) -> Primitive {
        if self.since_wiggle == 2 {
            self.since_wiggle = 0;
            Primitive::Wiggle
        } else {
            self.since_wiggle += 1;
            self.follow.choose(pose, path)
        }
    }
}

impl Controller for ClosedLoop {
    fn name(&self) -> String {
        "closed-loop".into()
    }

    fn history_len(&self) -> usize {
        1
    }

    fn decide(&mut self, history: &History, path: &ReferencePath) -> Result<Option<Primitive>> {
        Ok(Some(self.choose(&history.current().pose, path)))
    }
}

/// The Closed-loop sequence planned ahead from the start, assuming perfect execution, then
/// replayed blind.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoop {
    /// The planned sequence.
    pub plan: Vec<Primitive>,
    next: usize,
}

impl OpenLoop {
    /// Plans from `start` until the path's end (or `episode.max_actions`).
    pub fn plan(
        start: &BucketState,
        path: &ReferencePath,
        primitives: PrimitiveParams,
        cost: CostConfig,
        episode: &EpisodeConfig,
    ) -> Self {
        let mut closed = ClosedLoop::new(primitives, cost);
        let mut pose = start.pose;
        let mut plan = Vec::new();
        while plan.len() < episode.max_actions
            && path.closest(&pose).progress < episode.end_progress
        {
            let p = closed.choose(&pose, path);
            pose = pose.offset(primitives.displacement(p));
            plan.push(p);
        }
        Self { plan, next: 0 }
    }
}

impl Controller for OpenLoop {
    fn name(&self) -> String {
        "open-loop".into()
    }

    fn history_len(&self) -> usize {
        1
    }

    fn decide(&mut self, _history: &History, _path: &ReferencePath) -> Result<Option<Primitive>> {
        let p = self.plan.get(self.next).copied();
        self.next += 1;
        Ok(p)
    }
}

/// Follow's choice with probability `p_follow`, otherwise a uniformly random primitive (the
/// biased random policy of the paper's data collection).
#[derive(Debug)]
pub struct StochasticFollow {
    /// The Follow it wraps.
    pub follow: Follow,
    /// Probability of Follow's choice.
    pub p_follow: f64,
    rng: ChaCha8Rng,
}

impl StochasticFollow {
    /// A stochastic Follow drawing from `seed`.
    pub fn new(primitives: PrimitiveParams, cost: CostConfig, p_follow: f64, seed: u64) -> Self {
        Self { follow: Follow::new(primitives, cost), p_follow, rng: rng_from_seed(seed) }
    }
}

impl Controller for StochasticFollow {
    fn name(&self) -> String {
        format!("stochastic-follow p={}", self.p_follow)
    }

    fn history_len(&self) -> usize {
        1
    }

    fn decide(&mut self, history: &History, path: &ReferencePath) -> Result<Option<Primitive>> {
        let greedy = self.follow.choose(&history.current().pose, path);
        Ok(Some(if self.rng.random::<f64>() < self.p_follow {
            greedy
        } else {
            Primitive::ALL[self.rng.random_range(0..N_PRIMITIVES)]
        }))
    }
}

/// A box of bucket poses: `[min, max]` for x, y, z and pitch.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseBounds {
    /// Lower corner `[x, y, z, pitch]`.
    pub min: [f64; 4],
    /// Upper corner `[x, y, z, pitch]`.
    pub max: [f64; 4],
}

impl PoseBounds {
    /// Checks that every bound is finite and `min <= max` per coordinate (reversed or NaN bounds
    /// would admit no pose and silently switch a bounded policy's safety off).
    pub fn validate(&self) -> Result<()> {
        for (k, name) in ["x", "y", "z", "pitch"].iter().enumerate() {
            let (lo, hi) = (self.min[k], self.max[k]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(crate::Error::InvalidConfig {
                    field: format!("bounds.{name}"),
                    reason: format!("need finite min <= max, got [{lo}, {hi}]"),
                });
            }
        }
        Ok(())
    }

    /// Whether `pose` lies inside.
    pub fn contains(&self, pose: &BucketPose) -> bool {
        let p = pose.to_array();
        (0..4).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }
}

/// The paper's random data-collection policy: each of the nine primitives with equal probability
/// among those whose nominal result stays inside safety bounds on the pose (all nine if none
/// does, so that a bucket pushed outside can come back).
#[derive(Debug)]
pub struct BoundedRandom {
    /// The primitives' parameters (for the nominal results).
    pub primitives: PrimitiveParams,
    /// The safety bounds.
    pub bounds: PoseBounds,
    rng: ChaCha8Rng,
}

impl BoundedRandom {
    /// A random policy drawing from `seed`; bounds that are not valid ([`PoseBounds::validate`])
    /// are an error.
    pub fn new(primitives: PrimitiveParams, bounds: PoseBounds, seed: u64) -> Result<Self> {
        bounds.validate()?;
        Ok(Self { primitives, bounds, rng: rng_from_seed(seed) })
    }

    /// The next primitive from `pose`.
    pub fn choose(&mut self, pose: &BucketPose) -> Primitive {
        let allowed: Vec<Primitive> = Primitive::ALL
            .into_iter()
            .filter(|p| self.bounds.contains(&pose.offset(self.primitives.displacement(*p))))
            .collect();
        let choices = if allowed.is_empty() { &Primitive::ALL[..] } else { &allowed[..] };
        choices[self.rng.random_range(0..choices.len())]
    }
}

impl Controller for BoundedRandom {
    fn name(&self) -> String {
        "random".into()
    }

    fn history_len(&self) -> usize {
        1
    }

    fn decide(&mut self, history: &History, _path: &ReferencePath) -> Result<Option<Primitive>> {
        Ok(Some(self.choose(&history.current().pose)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::{Depth, PathShape, dig_path};

    #[test]
    fn bounded_random_stays_inside_its_bounds_and_is_seeded() {
        let bounds = PoseBounds { min: [0.4, -0.02, 0.0, -0.2], max: [0.6, 0.02, 0.1, 0.2] };
        let path = dig_path(&PathShape::default(), Depth::Shallow, 0.0, &|_| 0.05).unwrap();
        let params = PrimitiveParams::default();
        let run = |seed| {
            let mut policy = BoundedRandom::new(params, bounds, seed).unwrap();
            let mut state = BucketState {
                pose: BucketPose { x: 0.41, y: 0.015, z: 0.005, pitch: 0.15 },
                force: [0.0; 3],
            };
            let mut chosen = Vec::new();
            for _ in 0..200 {
                let history = History::padded(&[state], None, 1).unwrap();
                let p = policy.decide(&history, &path).unwrap().unwrap();
                state.pose = state.pose.offset(params.displacement(p));
                assert!(bounds.contains(&state.pose), "{p:?} left the bounds: {:?}", state.pose);
                chosen.push(p);
            }
            chosen
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        // All nine occur.
        assert!(Primitive::ALL.iter().all(|p| a.contains(p)));
        // Reversed or NaN bounds are refused, not silently ignored.
        let reversed = PoseBounds { min: [0.6, -0.02, 0.0, -0.2], max: [0.4, 0.02, 0.1, 0.2] };
        let nan = PoseBounds { min: [f64::NAN, -0.02, 0.0, -0.2], ..bounds };
        for bad in [reversed, nan] {
            assert!(BoundedRandom::new(params, bad, 0).is_err(), "{bad:?}");
        }
    }
}
