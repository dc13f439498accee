//! Wrappers that change an env from outside, as Gymnasium's do: a time limit, uniform noise on
//! observations and actions (egli-m545 trains with both), and running observation normalisation.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

/// Truncates episodes after `max_steps` steps (Gymnasium's `TimeLimit`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeLimit<E> {
    /// The wrapped env.
    pub inner: E,
    max_steps: u32,
    elapsed: u32,
}

impl<E> TimeLimit<E> {
    /// Wraps `inner` with a limit of `max_steps` steps per episode.
    pub fn new(inner: E, max_steps: u32) -> Self {
        Self { inner, max_steps, elapsed: 0 }
    }

    /// Steps taken in the current episode.
    pub fn elapsed(&self) -> u32 {
        self.elapsed
    }

    /// The limit.
    pub fn max_steps(&self) -> u32 {
        self.max_steps
    }
}

impl<E: Env> Env for TimeLimit<E> {
    type Action = E::Action;

    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn observation_space(&self) -> Space {
        self.inner.observation_space()
    }

    fn action_space(&self) -> Space {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        self.elapsed = 0;
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &E::Action) -> Result<Step> {
        let mut step = self.inner.step(action)?;
        self.elapsed = self.elapsed.saturating_add(1);
        if self.elapsed >= self.max_steps {
            step.truncated = true;
        }
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<u64> {
        let own = u64::from(self.max_steps);
        Some(self.inner.max_episode_steps().map_or(own, |inner| inner.min(own)))
    }

    fn check_restored(&self) -> std::result::Result<(), String> {
        if self.max_steps == 0 || self.elapsed > self.max_steps {
            return Err(format!(
                "time limit: {} steps elapsed of a limit of {}",
                self.elapsed, self.max_steps
            ));
        }
        self.inner.check_restored()
    }
}

/// Adds independent uniform noise in `[-scale_i, scale_i]` to every observation component.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationNoise<E> {
    /// The wrapped env.
    pub inner: E,
    scale: Vec<f32>,
    rng: SerdeRng,
}

impl<E: Env> ObservationNoise<E> {
    /// Wraps `inner`; `scale` has one half-width per observation component.
    pub fn new(inner: E, scale: Vec<f32>, seed: u64) -> Result<Self> {
        let dim = inner.observation_space().dim();
        check_scale("observation_noise.scale", &scale, dim)?;
        Ok(Self { inner, scale, rng: SerdeRng::from_seed(seed) })
    }

    fn noisy(&mut self, mut obs: Vec<f32>) -> Vec<f32> {
        for (o, s) in obs.iter_mut().zip(&self.scale) {
            *o += self.rng.0.random_range(-1.0f32..=1.0) * s;
        }
        obs
    }
}

fn check_scale(field: &str, scale: &[f32], dim: usize) -> Result<()> {
    if scale.len() != dim {
        return Err(Error::InvalidConfig {
            field: field.into(),
            reason: format!("{} entries for {dim} components", scale.len()),
        });
    }
    if scale.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
        return Err(Error::InvalidConfig {
            field: field.into(),
            reason: "half-widths must be finite and >= 0".into(),
        });
    }
    Ok(())
}

impl<E: Env> Env for ObservationNoise<E> {
    type Action = E::Action;

    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn observation_space(&self) -> Space {
        self.inner.observation_space()
    }

    fn action_space(&self) -> Space {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        let (obs, info) = self.inner.reset(seed)?;
        Ok((self.noisy(obs), info))
    }

    fn step(&mut self, action: &E::Action) -> Result<Step> {
        let mut step = self.inner.step(action)?;
        step.obs = self.noisy(std::mem::take(&mut step.obs));
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<u64> {
        self.inner.max_episode_steps()
    }

    fn check_restored(&self) -> std::result::Result<(), String> {
        let dim = self.inner.observation_space().dim();
        check_scale("observation_noise.scale", &self.scale, dim).map_err(|e| e.to_string())?;
        self.inner.check_restored()
    }
}

/// Adds independent uniform noise in `[-scale_i, scale_i]` to every action component before the
/// env sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionNoise<E> {
    /// The wrapped env.
    pub inner: E,
    scale: Vec<f32>,
    rng: SerdeRng,
    #[serde(skip)]
    buffer: Vec<f32>,
}

impl<E: Env<Action = [f32]>> ActionNoise<E> {
    /// Wraps `inner`; `scale` has one half-width per action component.
    pub fn new(inner: E, scale: Vec<f32>, seed: u64) -> Result<Self> {
        let dim = inner.action_space().dim();
        check_scale("action_noise.scale", &scale, dim)?;
        Ok(Self { inner, scale, rng: SerdeRng::from_seed(seed), buffer: Vec::new() })
    }
}

impl<E: Env<Action = [f32]>> Env for ActionNoise<E> {
    type Action = [f32];

    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn observation_space(&self) -> Space {
        self.inner.observation_space()
    }

    fn action_space(&self) -> Space {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        crate::env::check_continuous(self.inner.name(), action, self.scale.len())?;
        self.buffer.clear();
        for (a, s) in action.iter().zip(&self.scale) {
            self.buffer.push(a + self.rng.0.random_range(-1.0f32..=1.0) * s);
        }
        self.inner.step(&self.buffer)
    }

    fn max_episode_steps(&self) -> Option<u64> {
        self.inner.max_episode_steps()
    }

    fn check_restored(&self) -> std::result::Result<(), String> {
        let dim = self.inner.action_space().dim();
        check_scale("action_noise.scale", &self.scale, dim).map_err(|e| e.to_string())?;
        self.inner.check_restored()
    }
}

/// Running mean and variance (Chan's parallel update, as Gymnasium's `RunningMeanStd`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Per-component mean.
    pub mean: Vec<f64>,
    /// Per-component (population) variance.
    pub var: Vec<f64>,
    /// Observations counted (starts at 1e-4 as Gymnasium's, which keeps the first update finite).
    pub count: f64,
}

impl RunningMeanStd {
    /// Statistics for `dim` components.
    pub fn new(dim: usize) -> Self {
        Self { mean: vec![0.0; dim], var: vec![1.0; dim], count: 1e-4 }
    }

    /// Adds one observation.
    pub fn update(&mut self, x: &[f32]) {
        let total = self.count + 1.0;
        for ((m, v), &xi) in self.mean.iter_mut().zip(&mut self.var).zip(x) {
            let delta = f64::from(xi) - *m;
            let new_mean = *m + delta / total;
            let m2 = *v * self.count + delta * delta * self.count / total;
            *m = new_mean;
            *v = m2 / total;
        }
        self.count = total;
    }
}

/// Normalises observations by running statistics: `(obs - mean) / sqrt(var + 1e-8)`
/// (Gymnasium's `NormalizeObservation`). Statistics update only while `training` is set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormalizeObservation<E> {
    /// The wrapped env.
    pub inner: E,
    /// The statistics.
    pub stats: RunningMeanStd,
    /// Whether observations update the statistics.
    pub training: bool,
}

impl<E: Env> NormalizeObservation<E> {
    /// Wraps `inner` with fresh statistics.
    pub fn new(inner: E) -> Self {
        let dim = inner.observation_space().dim();
        Self { inner, stats: RunningMeanStd::new(dim), training: true }
    }

    fn normalise(&mut self, mut obs: Vec<f32>) -> Vec<f32> {
        if self.training {
            self.stats.update(&obs);
        }
        for ((o, m), v) in obs.iter_mut().zip(&self.stats.mean).zip(&self.stats.var) {
            *o = ((f64::from(*o) - m) / (v + 1e-8).sqrt()) as f32;
        }
        obs
    }
}

impl<E: Env> Env for NormalizeObservation<E> {
    type Action = E::Action;

    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn observation_space(&self) -> Space {
        let dim = self.inner.observation_space().dim();
        Space::Box { low: vec![f32::NEG_INFINITY; dim], high: vec![f32::INFINITY; dim] }
    }

    fn action_space(&self) -> Space {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        let (obs, info) = self.inner.reset(seed)?;
        Ok((self.normalise(obs), info))
    }

    fn step(&mut self, action: &E::Action) -> Result<Step> {
        let mut step = self.inner.step(action)?;
        step.obs = self.normalise(std::mem::take(&mut step.obs));
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<u64> {
        self.inner.max_episode_steps()
    }

    fn check_restored(&self) -> std::result::Result<(), String> {
        let dim = self.inner.observation_space().dim();
        let s = &self.stats;
        if s.mean.len() != dim || s.var.len() != dim {
            return Err(format!(
                "observation statistics of {} and {} components for {dim}",
                s.mean.len(),
                s.var.len()
            ));
        }
        let finite = s.mean.iter().all(|m| m.is_finite())
            && s.var.iter().all(|v| v.is_finite() && *v >= 0.0)
            && s.count.is_finite()
            && s.count > 0.0;
        if !finite {
            return Err(
                "observation statistics are not finite (or a variance or count <= 0)".into()
            );
        }
        self.inner.check_restored()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::{CartPole, Pendulum};

    #[test]
    fn time_limit_truncates_at_the_limit() {
        let mut env = TimeLimit::new(Pendulum::default(), 3);
        env.reset(Some(0)).unwrap();
        let flags: Vec<bool> = (0..3).map(|_| env.step(&[0.0]).unwrap().truncated).collect();
        assert_eq!(flags, [false, false, true]);
        env.reset(None).unwrap();
        assert!(!env.step(&[0.0]).unwrap().truncated);
    }

    #[test]
    fn noise_stays_within_its_half_width() {
        let mut clean = CartPole::default();
        let mut noisy = ObservationNoise::new(CartPole::default(), vec![0.1; 4], 3).unwrap();
        let (a, _) = clean.reset(Some(5)).unwrap();
        let (b, _) = noisy.reset(Some(5)).unwrap();
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 0.1 + 1e-6));
        assert_ne!(a, b);
        assert!(ObservationNoise::new(CartPole::default(), vec![0.1; 3], 3).is_err());
        assert!(ActionNoise::new(Pendulum::default(), vec![f32::NAN], 3).is_err());
    }

    #[test]
    fn running_statistics_match_the_batch_moments() {
        let mut rms = RunningMeanStd::new(1);
        let xs = [1.0f32, 2.0, 4.0, 7.0];
        for x in xs {
            rms.update(&[x]);
        }
        let mean = 3.5;
        let var = xs.iter().map(|x| (f64::from(*x) - mean).powi(2)).sum::<f64>() / 4.0;
        assert!((rms.mean[0] - mean).abs() < 1e-3);
        assert!((rms.var[0] - var).abs() < 1e-2);
    }
}
