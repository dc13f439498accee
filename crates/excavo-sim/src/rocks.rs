//! The fragmented-rock digging world of zhu-rocks: a Franka Panda with a bucket digging a pile of
//! irregular rocks.
//!
//! Today this module holds the world's vocabulary that planners and learners share: the bucket
//! pose restricted to x, y, z and pitch ([`BucketPose`]), the observed state ([`BucketState`]) and
//! the paper's nine motion primitives plus the null action ([`Primitive`]). The rapier world itself
//! (bin, rocks, impedance-driven bucket, camera, jam detection) builds on these.

pub mod camera;
mod config;
pub mod franka;
mod primitive;
mod record;
pub mod scene;
mod world;

pub use camera::{Camera, HeightMap, RgbImage};
pub use config::{
    BinConfig, BucketConfig, CameraConfig, CommandAnchor, LiftConfig, RockConfig, RocksConfig,
};
pub use record::{
    CONFIG_METADATA, FORCE_TOPIC, IMAGE_TOPIC, OUTCOME_TOPIC, POSE_TOPIC, RocksLog, RocksLogWriter, STEP_TOPIC,
    Trajectory, TrajectoryStep, read_log, read_log_file,
};
pub use world::{Execution, Lift, Rock, RocksWorld, StreamSample};
pub use primitive::{
    BucketPose, BucketState, N_ACTION_SLOTS, NULL_ACTION, Primitive, PrimitiveParams,
};
