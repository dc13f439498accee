//! MountainCar-v0: drive an under-powered car up a hill by rocking it.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::check_discrete;
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

const MIN_POSITION: f64 = -1.2;
const MAX_POSITION: f64 = 0.6;
const MAX_SPEED: f64 = 0.07;
const GOAL_POSITION: f64 = 0.5;
const GOAL_VELOCITY: f64 = 0.0;
const FORCE: f64 = 0.001;
const GRAVITY: f64 = 0.0025;

/// The mountain car: accelerate left (0), none (1), right (2); reward -1 per step until the car
/// reaches x >= 0.5 with non-negative velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MountainCar {
    /// `(position, velocity)`; `None` before the first reset.
    state: Option<[f64; 2]>,
    rng: SerdeRng,
}

impl Default for MountainCar {
    fn default() -> Self {
        Self { state: None, rng: SerdeRng::from_seed(0) }
    }
}

impl MountainCar {
    /// Sets `(position, velocity)`.
    pub fn set_state(&mut self, state: [f64; 2]) {
        self.state = Some(state);
    }

    /// The physical state.
    pub fn state(&self) -> Option<[f64; 2]> {
        self.state
    }

    fn obs(state: [f64; 2]) -> Vec<f32> {
        state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for MountainCar {
    type Action = usize;

    fn name(&self) -> &'static str {
        "MountainCar"
    }

    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![MIN_POSITION as f32, -MAX_SPEED as f32],
            high: vec![MAX_POSITION as f32, MAX_SPEED as f32],
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete { n: 3 }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(seed) = seed {
            self.rng = SerdeRng::from_seed(seed);
        }
        let state = [self.rng.0.random_range(-0.6..-0.4), 0.0];
        self.state = Some(state);
        Ok((Self::obs(state), Info::new()))
    }

    fn step(&mut self, action: &usize) -> Result<Step> {
        check_discrete(self.name(), *action, 3)?;
        let [mut position, mut velocity] =
            self.state.ok_or(Error::NotReset { env: "MountainCar" })?;
        velocity += (*action as f64 - 1.0) * FORCE + (3.0 * position).cos() * (-GRAVITY);
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        position += velocity;
        position = position.clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        let terminated = position >= GOAL_POSITION && velocity >= GOAL_VELOCITY;
        let state = [position, velocity];
        self.state = Some(state);
        Ok(Step {
            obs: Self::obs(state),
            reward: -1.0,
            terminated,
            truncated: false,
            info: Info::new(),
        })
    }
}
