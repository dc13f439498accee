//! Gymnasium's classic-control and toy-text environments, with its exact dynamics, termination
//! rules and time limits, to prove each algorithm on a known problem before it meets excavation.
//!
//! The dynamics are computed in `f64` as Gymnasium's NumPy code does (observations are returned
//! as `f32`, as Gymnasium's are), including its float32 corner cases, so that the reference
//! trajectories recorded from Gymnasium by `tests/gymnasium/gen_reference.py` are reproduced.
//! Initial states are drawn from the same distributions with excavo's own generator (NumPy's
//! PCG64 stream is not reproduced); `set_state` starts from a given state.

mod cartpole;
mod frozen_lake;
mod mountain_car;
mod pendulum;

pub use cartpole::CartPole;
pub use frozen_lake::{FrozenLake, Transition};
pub use mountain_car::MountainCar;
pub use pendulum::Pendulum;

use crate::TimeLimit;

/// `gymnasium.make("CartPole-v1")`: 500 steps.
pub fn cartpole_v1() -> TimeLimit<CartPole> {
    TimeLimit::new(CartPole::default(), 500)
}

/// `gymnasium.make("Pendulum-v1")`: 200 steps.
pub fn pendulum_v1() -> TimeLimit<Pendulum> {
    TimeLimit::new(Pendulum::default(), 200)
}

/// `gymnasium.make("MountainCar-v0")`: 200 steps.
pub fn mountain_car_v0() -> TimeLimit<MountainCar> {
    TimeLimit::new(MountainCar::default(), 200)
}

/// `gymnasium.make("FrozenLake-v1", is_slippery=...)` on the 4x4 map: 100 steps.
pub fn frozen_lake_4x4(slippery: bool) -> TimeLimit<FrozenLake> {
    TimeLimit::new(FrozenLake::four_by_four(slippery), 100)
}
