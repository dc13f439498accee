//! excavo-sim: the simulated machines of excavo.
//!
//! It owns the machine vocabulary (states, commands, sensor readings) and the simulators that stand
//! in for the papers' hardware. Every simulator is deterministic for a seed and steps without a
//! renderer.
//!
//! **Never depends on** another excavo crate: learning, planning and hardware code build on it,
//! never the other way round.
//!
//! **Entry points:**
//! - [`hydraulic`]: the Menzi Muck M545 arm of egli-m545 — kinematics ([`hydraulic::ArmKinematics`]),
//!   a ground-truth pilot-valve hydraulic model stepped at 100 Hz ([`hydraulic::M545`]), machine
//!   variation ([`hydraulic::M545Config::sample_variant`]) and the paper's data-collection
//!   excitation ([`hydraulic::collect`]) recorded to MCAP ([`hydraulic::write_log`]).
//! - [`regolith`]: cloud-rassor's RASSOR — its power model and battery, the fast 2D
//!   line-terrain simulator ([`regolith::Rassor2d`]) and the 3D deformable-heightfield simulator
//!   on rapier ([`regolith::Rassor3d`]), both recorded to MCAP.
//! - [`rocks`]: zhu-rocks' world — a Franka Panda ([`rocks::franka::Arm`], URDF + IK) digging a
//!   settled pile of rock hulls through its joint impedance ([`rocks::RocksWorld`]), with the
//!   bucket pose and contact force, the nine primitives, jam halts, the lift and weighing, an
//!   overhead camera and MCAP trajectories.
//! - [`mcap_log`]: JSON-over-MCAP logs (Foxglove opens them) written atomically, and a reader that
//!   keeps what came before any damage.
//! - [`stage`]: what every pipeline stage shares ([`stage::Progress`], [`stage::Shard`], atomic
//!   writes).
//! - [`ChaCha8Rng`] and [`rng_from_seed`]: the one seeded generator every simulator draws from.

pub mod error;
pub mod hydraulic;
pub mod mcap_log;
mod qp;
pub mod regolith;
pub mod rocks;
pub mod stage;

pub use error::{Error, Result};
pub use rand::rngs::ChaCha8Rng;

/// The seeded generator of excavo: the same seed gives the same stream on every platform.
pub fn rng_from_seed(seed: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    ChaCha8Rng::seed_from_u64(seed)
}

/// This crate's version (the workspace's).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
