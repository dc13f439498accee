//! Pendulum-v1: swing up and balance an under-actuated pendulum.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::check_continuous;
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f32 = 2.0;
const DT: f64 = 0.05;
const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;

/// The pendulum: torque in [-2, 2]; reward `-(angle^2 + 0.1 thdot^2 + 0.001 u^2)`; never
/// terminates (the time limit truncates).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pendulum {
    /// `(theta, theta_dot)`; `None` before the first reset.
    state: Option<[f64; 2]>,
    rng: SerdeRng,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self { state: None, rng: SerdeRng::from_seed(0) }
    }
}

/// Wraps an angle into `[-pi, pi)` exactly as Gymnasium's `angle_normalize`.
fn angle_normalize(x: f64) -> f64 {
    use std::f64::consts::PI;
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    /// Sets `(theta, theta_dot)`.
    pub fn set_state(&mut self, state: [f64; 2]) {
        self.state = Some(state);
    }

    /// The physical state.
    pub fn state(&self) -> Option<[f64; 2]> {
        self.state
    }

    fn obs([th, thdot]: [f64; 2]) -> Vec<f32> {
        vec![th.cos() as f32, th.sin() as f32, thdot as f32]
    }
}

impl Env for Pendulum {
    type Action = [f32];

    fn name(&self) -> &'static str {
        "Pendulum"
    }

    fn observation_space(&self) -> Space {
        Space::Box { low: vec![-1.0, -1.0, -8.0], high: vec![1.0, 1.0, 8.0] }
    }

    fn action_space(&self) -> Space {
        Space::Box { low: vec![-MAX_TORQUE], high: vec![MAX_TORQUE] }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(seed) = seed {
            self.rng = SerdeRng::from_seed(seed);
        }
        use std::f64::consts::PI;
        let state = [self.rng.0.random_range(-PI..PI), self.rng.0.random_range(-1.0..1.0)];
        self.state = Some(state);
        Ok((Self::obs(state), Info::new()))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        check_continuous(self.name(), action, 1)?;
        let [th, thdot] = self.state.ok_or(Error::NotReset { env: "Pendulum" })?;
        // Gymnasium keeps the torque in float32, so its terms are float32 products (NumPy 2
        // promotion rules) before they meet the float64 state.
        let u = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        let angle = angle_normalize(th);
        let cost = angle * angle + 0.1 * thdot * thdot + f64::from(0.001f32 * (u * u));
        let torque_term = f64::from((3.0 / (M * L * L)) as f32 * u);
        let new_thdot = (thdot + (3.0 * G / (2.0 * L) * th.sin() + torque_term) * DT)
            .clamp(-MAX_SPEED, MAX_SPEED);
        let new_th = th + new_thdot * DT;
        let state = [new_th, new_thdot];
        self.state = Some(state);
        Ok(Step {
            obs: Self::obs(state),
            reward: -cost,
            terminated: false,
            truncated: false,
            info: Info::new(),
        })
    }
}
