//! The fragmented-rock digging world of zhu-rocks: a Franka Panda with a bucket digging a pile of
//! irregular rocks.
//!
//! The vocabulary planners and learners share: the bucket pose restricted to x, y, z and pitch
//! ([`BucketPose`]), the observed state ([`BucketState`]) and the paper's nine motion primitives
//! plus the null action ([`Primitive`]). The world itself, [`RocksWorld`] on rapier: a bin with a
//! settled pile of random rock hulls, the bucket carried by a Franka Panda ([`franka::Arm`], from
//! URDF, with clarabel IK) through the Cartesian equivalent of its joint impedance, the contact
//! force, the halt on a jam, the open-loop lift and weighing, an overhead ray-cast [`Camera`],
//! and MCAP recording of trajectories ([`RocksLogWriter`], [`read_log`]).
//!
//! ```no_run
//! use excavo_sim::rocks::{Primitive, RocksConfig, RocksWorld, Stream};
//! let mut world = RocksWorld::new(RocksConfig::default(), 7)?;
//! let done = world.execute(Primitive::ZMinus, Stream::Discard)?;
//! println!("{:?} -> {:?}, jammed: {}", done.before.pose, done.after.pose, done.jammed);
//! let image = world.image(); // 96 x 48 RGB from above
//! # let _ = image;
//! # Ok::<(), excavo_sim::Error>(())
//! ```

pub mod camera;
mod config;
pub mod franka;
mod primitive;
mod record;
pub mod scene;
mod world;

pub use camera::{Camera, CameraInput, HEIGHT_CHANNEL_SCALE, HeightImage, HeightMap, RgbImage};
pub use config::{
    BinConfig, BucketConfig, CameraConfig, CommandAnchor, LiftConfig, MAX_ROCKS, RockConfig,
    RocksConfig,
};
pub use primitive::{
    BucketPose, BucketState, N_ACTION_SLOTS, N_PRIMITIVES, NULL_ACTION, Primitive, PrimitiveParams,
};
pub use record::{
    CONFIG_METADATA, FORCE_TOPIC, HEIGHT_TOPIC, IMAGE_TOPIC, OUTCOME_TOPIC, POSE_TOPIC, RocksLog,
    RocksLogWriter, STEP_TOPIC, Trajectory, TrajectoryStep, read_log, read_log_file,
};
pub use world::{
    Capture, Execution, Lift, MAX_HOLD_S, PlacedRock, Rock, RocksSnapshot, RocksWorld, Stream,
    StreamSample, random_pile,
};
