//! excavo-sim: the simulated machines of excavo.
//!
//! It owns the machine vocabulary (states, commands, sensor readings) and the simulators that stand
//! in for the papers' hardware. Every simulator is deterministic for a seed and steps without a
//! renderer.
//!
//! **Never depends on** another excavo crate: learning, planning and hardware code build on it,
//! never the other way round.
