//! excavo-rl: reinforcement learning for the excavation tasks of cloud-rassor and egli-m545,
//! each algorithm first proven on the problems the RL community checks algorithms on.
//!
//! - [`Env`]: Gymnasium's interface (`reset(seed)`, `step` returning observation, reward,
//!   terminated, truncated), [`Space`]s, wrappers ([`TimeLimit`], [`ObservationNoise`],
//!   [`ActionNoise`], [`NormalizeObservation`]) and a vectorised [`VecEnv`] with autoreset.
//! - [`envs`]: CartPole-v1, Pendulum-v1, MountainCar-v0 and FrozenLake 4x4 with Gymnasium's exact
//!   dynamics (checked against trajectories recorded from Gymnasium).
//! - [`tabular`]: Q-learning over a finite observation space (cloud-rassor's 2D agent).
//! - [`dqn`]: DQN with replay, Polyak-averaged target network, epsilon schedule, Huber or MSE
//!   loss (cloud-rassor's 3D agent; its Table 2 as [`dqn::DqnConfig::cloud_rassor`]).
//! - [`tasks`]: the papers' task environments (cloud-rassor's 2D and 3D trenching) and the
//!   stages that train and evaluate in them (Q-learning, DQN, the auto-dig and teleoperation
//!   baselines, the efficiency trials).
//! - [`trpo`]: TRPO with GAE, conjugate gradient on exact Fisher-vector products and a KL line
//!   search (egli-m545's controller), with a per-iteration curriculum hook.
//!
//! Every trainer has one shape ([`Agent`]: it owns its envs, `learn(until_steps, callback)`,
//! `evaluate(episodes, first_seed)`, `save_checkpoint` / `load_checkpoint`), is deterministic for
//! a seed, reports progress in env steps through a [`Callback`] (it never prints), logs
//! per-episode statistics ([`log`]), and checkpoints so that an interrupted run resumed from its
//! checkpoint ends bit-identical to an uninterrupted one ([`checkpoint`]). Configs default to
//! stable-baselines3's values, with the papers' settings as named presets.
//!
//! **Never depends on** excavo-plan or excavo-hw. Networks come from excavo-nn.

pub mod agent;
pub mod checkpoint;
pub mod dqn;
pub mod env;
pub mod envs;
mod error;
pub mod gae;
pub mod log;
pub mod params;
pub mod policy;
pub mod replay;
mod rng;
pub mod schedule;
mod space;
pub mod tabular;
pub mod tasks;
pub mod trpo;
mod vec_env;
mod wrappers;

pub use agent::{Agent, Callback, Evaluation, OnProgress, Progress};
pub use env::{Env, Info, Step};
pub use error::{Error, Result};
pub use rng::{ChaCha8Rng, SerdeRng, rng_from_seed};
pub use space::Space;
pub use vec_env::{VecEnv, VecStep};
pub use wrappers::{
    ActionNoise, NormalizeObservation, ObservationNoise, RunningMeanStd, TimeLimit,
};

/// Most env steps a trainer's config may ask for (50 times the papers' largest run, cloud-rassor's
/// 2 x 10^7 Q-learning steps).
pub const MAX_TOTAL_STEPS: u64 = 1_000_000_000;

/// Most episodes an evaluation may ask for.
pub const MAX_EVAL_EPISODES: u64 = 100_000;

/// This crate's version (the workspace's).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
