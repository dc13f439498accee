//! CartPole-v1 (Barto, Sutton & Anderson's cart-pole, Gymnasium's Euler integration).

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::check_discrete;
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_CART + MASS_POLE;
/// Half the pole's length.
const LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;

/// The cart-pole: push left (0) or right (1); reward 1 per step until the pole leaves +-12 deg or
/// the cart +-2.4 m (then reward 1 on the terminating step and 0 after, as Gymnasium).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CartPole {
    /// `(x, x_dot, theta, theta_dot)`; `None` before the first reset.
    state: Option<[f64; 4]>,
    steps_beyond_terminated: Option<u32>,
    rng: SerdeRng,
}

impl Default for CartPole {
    fn default() -> Self {
        Self { state: None, steps_beyond_terminated: None, rng: SerdeRng::from_seed(0) }
    }
}

impl CartPole {
    /// Sets the physical state `(x, x_dot, theta, theta_dot)` (as after a reset).
    pub fn set_state(&mut self, state: [f64; 4]) {
        self.state = Some(state);
        self.steps_beyond_terminated = None;
    }

    /// The physical state.
    pub fn state(&self) -> Option<[f64; 4]> {
        self.state
    }

    fn obs(state: [f64; 4]) -> Vec<f32> {
        state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for CartPole {
    type Action = usize;

    fn name(&self) -> &'static str {
        "CartPole"
    }

    fn observation_space(&self) -> Space {
        let high =
            [X_THRESHOLD * 2.0, f64::from(f32::MAX), THETA_THRESHOLD * 2.0, f64::from(f32::MAX)]
                .map(|v| v as f32);
        Space::Box { low: high.iter().map(|v| -v).collect(), high: high.to_vec() }
    }

    fn action_space(&self) -> Space {
        Space::Discrete { n: 2 }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(seed) = seed {
            self.rng = SerdeRng::from_seed(seed);
        }
        let state = std::array::from_fn(|_| self.rng.0.random_range(-0.05..0.05));
        self.set_state(state);
        Ok((Self::obs(state), Info::new()))
    }

    fn step(&mut self, action: &usize) -> Result<Step> {
        check_discrete(self.name(), *action, 2)?;
        let [mut x, mut x_dot, mut theta, mut theta_dot] =
            self.state.ok_or(Error::NotReset { env: "CartPole" })?;
        let force = if *action == 1 { FORCE_MAG } else { -FORCE_MAG };
        let (sin, cos) = theta.sin_cos();
        let temp = (force + POLE_MASS_LENGTH * theta_dot * theta_dot * sin) / TOTAL_MASS;
        let theta_acc = (GRAVITY * sin - cos * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * cos * cos / TOTAL_MASS));
        let x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos / TOTAL_MASS;
        x += TAU * x_dot;
        x_dot += TAU * x_acc;
        theta += TAU * theta_dot;
        theta_dot += TAU * theta_acc;
        let state = [x, x_dot, theta, theta_dot];
        self.state = Some(state);
        let terminated = !(-X_THRESHOLD..=X_THRESHOLD).contains(&x)
            || !(-THETA_THRESHOLD..=THETA_THRESHOLD).contains(&theta);
        let reward = if !terminated {
            1.0
        } else if self.steps_beyond_terminated.is_none() {
            self.steps_beyond_terminated = Some(0);
            1.0
        } else {
            self.steps_beyond_terminated = self.steps_beyond_terminated.map(|s| s + 1);
            0.0
        };
        Ok(Step { obs: Self::obs(state), reward, terminated, truncated: false, info: Info::new() })
    }
}
