//! Adam with PyTorch's arithmetic (`torch.optim.Adam`, L2 weight decay, not AdamW), and its state
//! in one format ([`AdamState`]) for every checkpoint that holds one.
//!
//! PyTorch keeps the hyper-parameters as Python floats (f64) and computes every scalar of a step
//! (`1 - beta2`, the bias corrections, the step size) in f64 before the f32 kernels take it; so
//! does this implementation, which keeps its second moments bit-identical to PyTorch's (computing
//! `1 - beta2` in f32 drifts them 1.3e-5 relative).

use serde::{Deserialize, Serialize};

use crate::module::Module;
use crate::{Error, Result};

/// Adam's hyper-parameters (PyTorch defaults but the learning rate), in f64 as PyTorch's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay (0.9).
    pub beta1: f64,
    /// Second-moment decay (0.999).
    pub beta2: f64,
    /// Denominator epsilon (1e-8).
    pub eps: f64,
    /// L2 penalty added to the gradient (0).
    pub weight_decay: f64,
}

impl AdamConfig {
    /// PyTorch's defaults with learning rate `lr`.
    pub fn new(lr: f64) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }

    /// Checks the ranges (finite, `lr > 0`, betas in [0, 1), `eps > 0`, `weight_decay >= 0`).
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, v: f64| {
            Err(Error::InvalidConfig {
                field: format!("adam.{field}"),
                reason: format!("{v} is out of range"),
            })
        };
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", self.lr);
        }
        for (field, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return bad(field, b);
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad("eps", self.eps);
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", self.weight_decay);
        }
        Ok(())
    }
}

/// Adam's state: the step count and the two moments of every parameter, in visiting order.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Hyper-parameters; `lr` may be changed between steps (schedules).
    pub config: AdamConfig,
    state: AdamState,
}

/// Adam's state without its hyper-parameters: what checkpoints store (as JSON through serde, f32
/// values as bit patterns, or as safetensors through [`AdamState::to_tensors`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamState {
    /// Steps taken.
    pub step: u64,
    /// Per parameter, in visiting order: the first and second moments.
    pub moments: Vec<Moments>,
}

/// The moments of one parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Moments {
    /// First moment (`exp_avg`).
    #[serde(with = "crate::io::f32_bits")]
    pub m: Vec<f32>,
    /// Second moment (`exp_avg_sq`).
    #[serde(with = "crate::io::f32_bits")]
    pub v: Vec<f32>,
}

impl AdamState {
    /// The state as named tensors `<prefix>m.<i>`, `<prefix>v.<i>` (and the step count in the
    /// caller's metadata).
    pub fn to_tensors(&self, prefix: &str) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let mut out = Vec::with_capacity(2 * self.moments.len());
        for (i, mo) in self.moments.iter().enumerate() {
            out.push((format!("{prefix}m.{i}"), vec![mo.m.len()], mo.m.clone()));
            out.push((format!("{prefix}v.{i}"), vec![mo.v.len()], mo.v.clone()));
        }
        out
    }

    /// Reads the state [`AdamState::to_tensors`] wrote (`n` parameters, `step` steps).
    pub fn from_tensors(
        st: &safetensors::SafeTensors<'_>,
        prefix: &str,
        n: usize,
        step: u64,
    ) -> Result<Self> {
        let mut moments = Vec::with_capacity(n);
        for i in 0..n {
            let m = crate::io::read_tensor(st, &format!("{prefix}m.{i}"))?.into_vec();
            let v = crate::io::read_tensor(st, &format!("{prefix}v.{i}"))?.into_vec();
            moments.push(Moments { m, v });
        }
        Ok(Self { step, moments })
    }

    /// Checks that the state fits `model` (one pair of moments per parameter, of its size, all
    /// finite); a fresh state (no moments, step 0) fits every model.
    pub fn check_fits(&self, model: &dyn Module) -> Result<()> {
        if self.moments.is_empty() && self.step == 0 {
            return Ok(());
        }
        let mut sizes = Vec::new();
        model.visit_params("", &mut |name, p| sizes.push((name.to_string(), p.value.numel())));
        let bad = |reason: String| Error::InvalidConfig { field: "adam state".into(), reason };
        if sizes.len() != self.moments.len() {
            return Err(bad(format!(
                "{} moment pairs for a model of {} parameters",
                self.moments.len(),
                sizes.len()
            )));
        }
        for ((name, n), mo) in sizes.iter().zip(&self.moments) {
            if mo.m.len() != *n || mo.v.len() != *n {
                return Err(bad(format!(
                    "`{name}` has {n} values, its moments {} and {}",
                    mo.m.len(),
                    mo.v.len()
                )));
            }
            if mo.m.iter().chain(&mo.v).any(|x| !x.is_finite()) || mo.v.iter().any(|x| *x < 0.0) {
                return Err(bad(format!("the moments of `{name}` are not finite (or v < 0)")));
            }
        }
        Ok(())
    }
}

impl Adam {
    /// A fresh optimiser.
    pub fn new(config: AdamConfig) -> Self {
        Self { config, state: AdamState::default() }
    }

    /// An optimiser resuming `state` for `model`; a state that does not fit the model is an error
    /// (nothing is half-restored).
    pub fn resume(config: AdamConfig, state: AdamState, model: &dyn Module) -> Result<Self> {
        state.check_fits(model)?;
        Ok(Self { config, state })
    }

    /// The state, for a checkpoint.
    pub fn state(&self) -> &AdamState {
        &self.state
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.state.step
    }

    /// One update of every parameter of `model` from its accumulated gradient.
    pub fn step(&mut self, model: &mut dyn Module) {
        // Saturating: a count past 2^64 (no run reaches it) keeps the bias corrections at 1.
        self.state.step = self.state.step.saturating_add(1);
        let c = self.config;
        let t = i32::try_from(self.state.step).unwrap_or(i32::MAX);
        // Every scalar in f64, as PyTorch's Python floats, then taken by the f32 kernel.
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2_sqrt = (1.0 - c.beta2.powi(t)).sqrt() as f32;
        let step_size = (c.lr / bias1) as f32;
        let one_minus_beta1 = (1.0 - c.beta1) as f32;
        let one_minus_beta2 = (1.0 - c.beta2) as f32;
        let (beta2, eps, wd) = (c.beta2 as f32, c.eps as f32, c.weight_decay as f32);
        let moments = &mut self.state.moments;
        let mut idx = 0;
        model.visit_params_mut("", &mut |_, p| {
            if moments.len() <= idx {
                let n = p.value.numel();
                moments.push(Moments { m: vec![0.0; n], v: vec![0.0; n] });
            }
            let mo = &mut moments[idx];
            let grad = p.grad.data();
            for (((w, g), m), v) in
                p.value.data_mut().iter_mut().zip(grad).zip(&mut mo.m).zip(&mut mo.v)
            {
                let g = if wd == 0.0 { *g } else { g + wd * *w };
                *m = flush_subnormal(*m + one_minus_beta1 * (g - *m));
                *v = flush_subnormal(*v * beta2 + one_minus_beta2 * g * g);
                let denom = v.sqrt() / bias2_sqrt + eps;
                *w -= step_size * *m / denom;
            }
            idx += 1;
        });
    }
}

/// Moments of parameters whose gradient stays zero (dead ReLU units) decay geometrically into
/// the subnormal range, where every arithmetic operation on them costs ~100x (measured: Adam took
/// 85 % of a DQN run on CartPole). Flushing them to zero changes a step by less than
/// `lr * 1e-38`.
#[inline]
fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}
