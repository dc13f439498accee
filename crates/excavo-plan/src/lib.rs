//! excavo-plan: discrete model-predictive search for zhu-rocks' bucket path tracking.
//!
//! It will hold the batched `Model` trait (predict the next k bucket poses and contact forces for a
//! batch of action sequences, or for a whole prefix tree of them), reference paths in the x-z
//! plane, the paper's cost J = w1 g_prog + w2 g_track + w3 g_col, the planners (brute force over
//! the prefix tree, random shooting, MCTS), the scripted baselines (Follow, Closed-loop,
//! Open-loop) and an MPC loop generic over a plant.
//!
//! **Never depends on** excavo-rl or excavo-hw; it sees models only through its `Model` trait and
//! the world only through a plant.
//!
//! **Entry points:** none yet. They arrive with the excavo-plan issue ("discrete MPC search");
//! until then the crate exports nothing, by design.
