//! excavo-rl: reinforcement learning for the excavation tasks of cloud-rassor and egli-m545.
//!
//! It will hold a Gymnasium-shaped `Env` trait (reset with a seed; step returning observation,
//! reward, terminated, truncated), wrappers and a vectorised env, classic-control envs that prove
//! each algorithm on a known problem, tabular Q-learning, DQN, TRPO with GAE, and the task
//! environments built on excavo-sim (RASSOR trenching, M545 shovel reaching in a learned actuator
//! simulator).
//!
//! **Never depends on** excavo-plan or excavo-hw.
//!
//! **Entry points:** none yet. They arrive with the excavo-rl issue ("Gymnasium-shaped
//! environments and tabular Q, DQN, TRPO+GAE"); until then the crate exports nothing, by design.
