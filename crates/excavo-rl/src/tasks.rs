//! The papers' task environments and the stages that train and evaluate in them.
//!
//! cloud-rassor:
//! - [`trench2d`]: the 2D trenching task on `Rassor2d` (seven-bit ToF state plus a direction
//!   bit, six increment actions), learnt by tabular Q-learning.
//! - [`trench3d`]: the 3D trenching task on `Rassor3d` (eq. 11's digitised position, drum
//!   heights, dig count; seven actions; Table 1's rewards), learnt by DQN.
//! - [`training`]: the training stages (several seeds, checkpointed, resumable).
//! - [`selection`]: beyond the paper, which checkpoint's network a 3D run deploys (scored on
//!   validation episodes by fills and efficiency).
//! - [`trials`]: the evaluation stage (learner, auto dig and teleoperator model over the same
//!   task, logged to MCAP) and the paper's metrics.
//!
//! egli-m545:
//! - [`m545_actuator`]: the actuator-model stage (Table I's features, the MLP against the
//!   identity and ridge baselines on held-out blocks).
//! - [`m545_sim`]: the learned simulator (the actuator model at 100 Hz on its own predictions,
//!   batched over arms) and the open-loop rollout of Fig. 6.
//! - [`m545_reach`]: the reaching task TRPO trains in (Table III's observations, eq. (2) with
//!   its curriculum, terminations, the paper's noise), one arm or a batch.
//! - [`m545_policy`]: the policy stage (TRPO with the curriculum per seed, resumable; reaching
//!   in the learned simulator afterwards).
//! - [`m545_tracking`]: the evaluation stage (policies and the IK baseline on a fresh machine
//!   variant, the step and six circles, Table IV, the same policies in the learned simulator).
//! - [`m545_dyna`]: beyond the paper, Dyna refresh rounds (deploy on the machine, retrain the
//!   actuator model on the deployments too, fine-tune the policies, evaluate again).

pub mod m545_actuator;
pub mod m545_dyna;
pub mod m545_policy;
pub mod m545_reach;
pub mod m545_sim;
pub mod m545_tracking;
pub mod selection;
pub mod training;
pub mod trench2d;
pub mod trench3d;
pub mod trials;
