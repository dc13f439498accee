//! Observation and action spaces (Gymnasium's `Discrete`, `MultiDiscrete` and `Box`).

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::ChaCha8Rng;

/// A space of observations or actions. Observations are always `f32` vectors; a `Discrete`
/// observation is a one-element vector holding the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Space {
    /// `{0, 1, ..., n - 1}`.
    Discrete {
        /// Number of elements.
        n: usize,
    },
    /// A vector of independent discrete components, component `i` in `0..nvec[i]`.
    MultiDiscrete {
        /// Size of each component.
        nvec: Vec<usize>,
    },
    /// A box `low <= x <= high` (bounds may be infinite).
    Box {
        /// Lower bounds.
        low: Vec<f32>,
        /// Upper bounds.
        high: Vec<f32>,
    },
}

impl Space {
    /// Length of a vector in this space (1 for `Discrete`).
    pub fn dim(&self) -> usize {
        match self {
            Self::Discrete { .. } => 1,
            Self::MultiDiscrete { nvec } => nvec.len(),
            Self::Box { low, .. } => low.len(),
        }
    }

    /// Number of elements of a finite space (`None` for a box).
    pub fn cardinality(&self) -> Option<usize> {
        match self {
            Self::Discrete { n } => Some(*n),
            Self::MultiDiscrete { nvec } => Some(nvec.iter().product()),
            Self::Box { .. } => None,
        }
    }

    /// The index of `x` in a finite space (mixed radix for `MultiDiscrete`, first component
    /// most significant); `None` when `x` is not an element.
    pub fn index_of(&self, x: &[f32]) -> Option<usize> {
        let nvec: &[usize] = match self {
            Self::Discrete { n } => std::slice::from_ref(n),
            Self::MultiDiscrete { nvec } => nvec,
            Self::Box { .. } => return None,
        };
        if x.len() != nvec.len() {
            return None;
        }
        let mut index = 0;
        for (&v, &n) in x.iter().zip(nvec) {
            if !(v >= 0.0 && v.fract() == 0.0 && (v as usize) < n) {
                return None;
            }
            index = index * n + v as usize;
        }
        Some(index)
    }

    /// Whether `x` lies in the space (finite, within bounds, integral where discrete).
    pub fn contains(&self, x: &[f32]) -> bool {
        match self {
            Self::Box { low, high } => {
                x.len() == low.len()
                    && x.iter().zip(low.iter().zip(high)).all(|(v, (l, h))| v >= l && v <= h)
            }
            _ => self.index_of(x).is_some(),
        }
    }

    /// A uniform sample (a box must be bounded).
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        match self {
            Self::Discrete { n } => vec![rng.random_range(0..*n) as f32],
            Self::MultiDiscrete { nvec } => {
                nvec.iter().map(|&n| rng.random_range(0..n) as f32).collect()
            }
            Self::Box { low, high } => {
                low.iter().zip(high).map(|(&l, &h)| l + (h - l) * rng.random::<f32>()).collect()
            }
        }
    }

    /// Clips `x` into a box (other spaces are returned unchanged).
    pub fn clip(&self, x: &mut [f32]) {
        if let Self::Box { low, high } = self {
            for (v, (l, h)) in x.iter_mut().zip(low.iter().zip(high)) {
                *v = v.clamp(*l, *h);
            }
        }
    }

    /// A short description for error messages.
    pub fn describe(&self) -> String {
        match self {
            Self::Discrete { n } => format!("Discrete({n})"),
            Self::MultiDiscrete { nvec } => format!("MultiDiscrete({nvec:?})"),
            Self::Box { low, .. } => format!("Box({})", low.len()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multi_discrete_index_is_mixed_radix() {
        let s = Space::MultiDiscrete { nvec: vec![2, 3] };
        assert_eq!(s.cardinality(), Some(6));
        assert_eq!(s.index_of(&[1.0, 2.0]), Some(5));
        assert_eq!(s.index_of(&[0.0, 1.0]), Some(1));
        assert_eq!(s.index_of(&[2.0, 0.0]), None);
        assert_eq!(s.index_of(&[0.5, 0.0]), None);
        assert_eq!(s.index_of(&[f32::NAN, 0.0]), None);
    }

    #[test]
    fn box_contains_and_clips() {
        let s = Space::Box { low: vec![-1.0], high: vec![1.0] };
        assert!(s.contains(&[0.5]));
        assert!(!s.contains(&[f32::NAN]));
        let mut x = [3.0];
        s.clip(&mut x);
        assert_eq!(x, [1.0]);
    }
}
