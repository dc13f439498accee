//! Schedules of a scalar over training: exploration rates, curriculum coefficients.

use serde::{Deserialize, Serialize};

/// A value as a function of progress.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum Schedule {
    /// Always `value`.
    Constant {
        /// The value.
        value: f64,
    },
    /// From `start` to `end` linearly over the first `duration` units, then `end`
    /// (stable-baselines3's exploration schedule; egli-m545's k_c ramps).
    Linear {
        /// Value at 0.
        start: f64,
        /// Value from `duration` on.
        end: f64,
        /// Length of the ramp (steps, episodes or iterations, as the user decides).
        duration: f64,
    },
    /// `max(end, start * rate^t)`.
    Exponential {
        /// Value at 0.
        start: f64,
        /// Floor.
        end: f64,
        /// Factor per unit.
        rate: f64,
    },
}

impl Schedule {
    /// The value at `t`.
    pub fn at(&self, t: f64) -> f64 {
        match *self {
            Self::Constant { value } => value,
            Self::Linear { start, end, duration } => {
                if duration <= 0.0 || t >= duration {
                    end
                } else {
                    start + (end - start) * t / duration
                }
            }
            Self::Exponential { start, end, rate } => (start * rate.powf(t)).max(end),
        }
    }

    /// Checks every value the schedule takes lies in `[lo, hi]` and its parameters are finite
    /// (a ramp's duration >= 0, a decay rate in (0, 1]).
    pub fn validate(&self, field: &str, lo: f64, hi: f64) -> crate::Result<()> {
        let (values, shape_ok) = match *self {
            Self::Constant { value } => (vec![value], true),
            Self::Linear { start, end, duration } => {
                (vec![start, end], duration.is_finite() && duration >= 0.0)
            }
            Self::Exponential { start, end, rate } => (vec![start, end], rate > 0.0 && rate <= 1.0),
        };
        if !shape_ok || values.iter().any(|v| !v.is_finite() || *v < lo || *v > hi) {
            return Err(crate::Error::InvalidConfig {
                field: field.into(),
                reason: format!("{self:?} is not a schedule within [{lo}, {hi}]"),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_ramp_then_constant() {
        let s = Schedule::Linear { start: 1.0, end: 10.0, duration: 200.0 };
        assert_eq!(s.at(0.0), 1.0);
        assert_eq!(s.at(100.0), 5.5);
        assert_eq!(s.at(500.0), 10.0);
        let e = Schedule::Exponential { start: 1.0, end: 0.1, rate: 0.5 };
        assert_eq!(e.at(2.0), 0.25);
        assert_eq!(e.at(20.0), 0.1);
        assert!(Schedule::Constant { value: 1.5 }.validate("eps", 0.0, 1.0).is_err());
    }
}
