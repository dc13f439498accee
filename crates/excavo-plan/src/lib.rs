//! excavo-plan: discrete model-predictive search for zhu-rocks' bucket path tracking, fast
//! enough that the paper's expensive settings run in real time on a CPU.
//!
//! - [`model`]: the batched [`DynamicsModel`] trait — predict the next k bucket states for a
//!   batch of primitive sequences, or for the whole prefix tree of `9^k` sequences — and the
//!   [`History`] it conditions on. Implementations: [`learned::Seq2SeqModel`] (excavo-nn's
//!   multimodal GRU through its prefix-tree inference), [`learned::FeedForwardModel`] (the FF
//!   baseline), [`kinematic::KinematicModel`] (dead reckoning: the baseline a learned model must
//!   beat) and [`analytic::AnalyticModel`] (nominal kinematics and a depth-dependent force).
//! - [`path`]: reference paths in the x-z plane with dig, drag and close phases, closest-point
//!   queries, and shallow / medium / deep generators.
//! - [`cost`]: the paper's objective `J = w1 g_prog + w2 g_track + w3 g_col`, maximised.
//! - Planners ([`Planner`]): [`BruteForce`] through the prefix tree, [`RandomShooting`], [`Mcts`]
//!   (UCT with batched random rollouts); each reports what it used ([`PlanStats`]).
//! - [`baselines`]: Follow, Closed-loop, Open-loop and the stochastic Follow of data collection.
//! - [`mpc`]: the MPC loop over any [`mpc::Plant`] (the rocks world, [`rocks_plant::RocksPlant`],
//!   later the real arm); [`mpc_evaluation`]: Table II's trials — every method on the three
//!   evaluation paths, on piles no model saw, one MCAP log per trial, shardable by trial;
//!   [`oracle`]: the true world as a planner's model (snapshot and restore), an upper bound.
//! - [`collection`]: the dataset-collection stage (the paper's policies in the rock world,
//!   recorded to MCAP, shardable by trajectory).
//! - [`dataset`]: training windows with the paper's padding, the stratified 8:1:1 split by
//!   trajectory and loss (1) in physical units; [`dynamics_training`]: the RNN's two-stage
//!   training and the FF baseline's, saved with their configs and statistics;
//!   [`dynamics_evaluation`]: test errors, the (l, k) grid and predictions along a trajectory;
//!   [`dynamics_study`]: Table I's and Fig. 5's models as units, trained and evaluated one by one;
//!   [`pretraining`]: the image encoder pretrained on auxiliary tasks (height map,
//!   reconstruction); [`image_readout`]: how much of the pile's height a linear reader gets
//!   from the camera's patches (R² per channel set).
//!
//! **Never depends on** excavo-rl or excavo-hw; it sees models only through [`DynamicsModel`] and
//! the world only through a plant. Planners are seeded: the same seed gives the same decisions.

pub mod analytic;
pub mod baselines;
mod brute_force;
pub mod collection;
pub mod cost;
pub mod dataset;
pub mod dynamics_evaluation;
pub mod dynamics_study;
pub mod dynamics_training;
mod error;
pub mod image_readout;
pub mod kinematic;
pub mod learned;
mod mcts;
pub mod model;
pub mod mpc;
pub mod mpc_evaluation;
pub mod oracle;
pub mod path;
mod planner;
pub mod pretraining;
mod random_shooting;
pub mod rocks_plant;

pub use brute_force::BruteForce;
pub use error::{Error, Result};
pub use mcts::{Mcts, Selection};
pub use model::{DynamicsModel, History, TreeStates};
pub use planner::{Plan, PlanContext, PlanStats, Planner, PlannerConfig};
pub use random_shooting::RandomShooting;

/// This crate's version (the workspace's).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
