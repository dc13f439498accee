//! The Menzi Muck M545 arm of egli-m545: kinematics and a ground-truth hydraulic actuator model.
//!
//! The paper learns an actuator model from 2 h of data recorded on the real 12 t excavator. This
//! module is excavo's "real machine": a physically motivated model with every effect the paper
//! says makes the machine hard to control — transport delays up to 0.7 s, dead-zones, one pump
//! shared by four actuators, engine rpm sagging under load, oil temperature, friction with
//! stiction, gravity on the boom — and the draw-wire sensors' 0.01 mm quantisation. Data is
//! collected from it with the paper's excitation ([`collect`]), recorded to MCAP
//! ([`M545LogWriter`]), and learned controllers are finally evaluated on it.
//!
//! - [`M545Config`]: the machine (nominal by [`Default`], variants by
//!   [`M545Config::sample_variant`]); [`OperatingConditions`]: where a run starts.
//! - [`M545`]: the machine; [`M545::step`] applies valve setpoints for 10 ms.
//! - [`collect_dataset`]: the collection stage (excitation -> MCAP -> summary).
//! - [`actuator_data`]: the actuator model's dataset of Table I (186 inputs, velocity-change
//!   targets), split by contiguous time blocks and normalised; [`actuator_baselines`]: the
//!   identity and ridge-regression baselines the learned model is measured against.
//! - [`tracking`]: the evaluation — the step and the six spline-timed circles at 100 Hz, any
//!   [`tracking::TrackingController`] on any [`tracking::TrackedArm`], Table IV's measures;
//!   [`ik_controller`]: the machine's conventional controller, the paper's baseline.
//! - [`ArmKinematics`]: forward kinematics of the shovel contact point, Jacobian, gravity loads,
//!   joint-limit / self-collision / ground-collision checks.

pub mod actuator_baselines;
pub mod actuator_data;
mod config;
mod cylinders;
mod dataset;
mod excitation;
pub mod ik_controller;
mod kinematics;
mod linkage;
mod machine;
mod record;
#[cfg(test)]
mod tests;
pub mod tracking;

pub use config::{
    ActuatorConfig, ActuatorsConfig, EngineConfig, FourBarConfig, GeometryConfig, LinkageConfig,
    LinkagesConfig, M545Config, OilConfig, OperatingConditions, PumpConfig, SensorConfig,
    VariationConfig,
};
pub use cylinders::CylinderMap;
pub use dataset::{COVERAGE_BINS, DatasetConfig, DatasetSummary, collect_dataset};
pub use excitation::{
    CollectionSummary, ExcitationConfig, MAX_DURATION_S, collect, modulated_sine,
};
pub use kinematics::{ArmKinematics, ArmPoints, ArmViolation, GRAVITY_M_S2};
pub use machine::{M545, M545Readings, STEP_S};
pub use record::{
    M545Log, M545LogWriter, M545Sample, MACHINE_METADATA, MachineRecord, STATE_TOPIC, read_log,
    read_log_salvage, write_log,
};
