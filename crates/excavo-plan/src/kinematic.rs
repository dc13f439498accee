//! The dynamics baseline every learned model must beat: dead reckoning. The bucket is predicted
//! to move by each primitive's nominal displacement from the current pose, and the contact force
//! to stay at its last value. It needs no data and no training, so a learned model that predicts
//! the pose worse than it has learnt nothing about the motion that kinematics does not already
//! say.

use excavo_nn::Tensor;
use excavo_nn::models::DynamicsBatch;
use excavo_sim::rocks::{BucketState, Primitive, PrimitiveParams};

use crate::learned::StateScaling;
use crate::model::{DynamicsModel, History, check_predictions, check_sequences};
use crate::{Error, Result};

/// Kinematics for the pose, the last force held (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KinematicModel {
    primitives: PrimitiveParams,
}

impl KinematicModel {
    /// The baseline for the primitives `primitives` (the world's).
    pub fn new(primitives: PrimitiveParams) -> Result<Self> {
        primitives.validate()?;
        Ok(Self { primitives })
    }

    /// The state after `action` from `state`; the null action (index 9, which pads trajectory
    /// starts) holds still.
    pub fn step(&self, state: &BucketState, action: usize) -> BucketState {
        let delta = nominal_displacement(&self.primitives, action);
        BucketState { pose: state.pose.offset(delta), force: state.force }
    }

    /// Predictions for a model's batch, normalised like a learned model's (`[B * k, 7]`, rows
    /// `b * k + j`) so that the same evaluation measures both: each window starts from its last
    /// history state (`history` frames per window, `horizon` actions).
    pub fn predict_batch(
        &self,
        batch: &DynamicsBatch,
        history: usize,
        horizon: usize,
        scaling: &StateScaling,
    ) -> Result<Tensor> {
        let (poses, wrenches) = (&batch.frames.poses, &batch.frames.wrenches);
        if poses.rows() != batch.batch * history || batch.actions.len() != batch.batch * horizon {
            return Err(Error::InvalidConfig {
                field: "batch".into(),
                reason: format!(
                    "{} frames and {} actions for {} windows of l = {history}, k = {horizon}",
                    poses.rows(),
                    batch.actions.len(),
                    batch.batch
                ),
            });
        }
        let mut out = Vec::with_capacity(batch.batch * horizon * 7);
        for b in 0..batch.batch {
            let last = b * history + history - 1;
            let row: Vec<f32> = poses.row(last).iter().chain(wrenches.row(last)).copied().collect();
            let mut state = scaling.denormalise(&row);
            for &a in &batch.actions[b * horizon..(b + 1) * horizon] {
                state = self.step(&state, a);
                out.extend_from_slice(&scaling.normalise(&state));
            }
        }
        Ok(Tensor::from_vec(&[batch.batch * horizon, 7], out)?)
    }
}

/// Action slot `action`'s nominal displacement `[dx, dy, dz, dpitch]`; the null action's is zero.
fn nominal_displacement(primitives: &PrimitiveParams, action: usize) -> [f64; 4] {
    Primitive::from_index(action).map_or([0.0; 4], |p| primitives.displacement(p))
}

/// Each action's nominal displacement `[dx, dy, dz, dpitch]` in a model's normalised units
/// (over `scaling`'s deviations; the means cancel in a change), one row per action slot, the
/// null action's zero: the prior a residual pose head corrects.
pub fn normalised_displacements(
    primitives: &PrimitiveParams,
    scaling: &StateScaling,
) -> Vec<[f32; 4]> {
    (0..excavo_sim::rocks::N_ACTION_SLOTS)
        .map(|a| {
            let d = nominal_displacement(primitives, a);
            std::array::from_fn(|i| (d[i] / scaling.std[i]) as f32)
        })
        .collect()
}

impl DynamicsModel for KinematicModel {
    fn name(&self) -> &'static str {
        "kinematics"
    }

    fn history_len(&self) -> usize {
        1
    }

    fn predict(
        &mut self,
        history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>> {
        check_sequences(sequences, k)?;
        let mut out = Vec::with_capacity(sequences.len());
        for seq in sequences.chunks(k) {
            let mut s = *history.current();
            for p in seq {
                s = self.step(&s, p.index());
                out.push(s);
            }
        }
        check_predictions(self.name(), &out, sequences.len())?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use excavo_nn::models::Frames;
    use excavo_sim::rocks::{BucketPose, NULL_ACTION};

    use super::*;

    fn state(x: f64, z: f64, pitch: f64, fz: f64) -> BucketState {
        BucketState { pose: BucketPose { x, y: 0.0, z, pitch }, force: [1.0, 0.0, fz] }
    }

    /// A constructed window worked by hand: from (0.5, 0, 0.1, 0.2) with force (1, 0, 7),
    /// `-z, +x, pitch up` leads to z 0.085, then x 0.515, then pitch 0.3, the force held.
    #[test]
    fn a_window_is_predicted_by_its_nominal_displacements_and_its_last_force() {
        let scaling = StateScaling {
            mean: [0.5, 0.0, 0.1, 0.0, 0.0, 0.0, 5.0],
            std: [0.1, 1.0, 0.05, 0.5, 2.0, 1.0, 4.0],
        };
        let history = [state(0.4, 0.2, 0.0, 0.0), state(0.5, 0.1, 0.2, 7.0)];
        let (mut poses, mut wrenches) = (Vec::new(), Vec::new());
        for s in &history {
            let n = scaling.normalise(s);
            poses.extend_from_slice(&n[..4]);
            wrenches.extend_from_slice(&n[4..]);
        }
        let batch = DynamicsBatch {
            batch: 1,
            frames: Frames {
                images: None,
                image_features: None,
                poses: Tensor::from_vec(&[2, 4], poses).unwrap(),
                wrenches: Tensor::from_vec(&[2, 3], wrenches).unwrap(),
            },
            actions: vec![
                Primitive::ZMinus.index(),
                Primitive::XPlus.index(),
                Primitive::PitchPlus.index(),
            ],
        };
        let model = KinematicModel::new(PrimitiveParams::default()).unwrap();
        let out = model.predict_batch(&batch, 2, 3, &scaling).unwrap();
        let expected = [[0.5, 0.0, 0.085, 0.2], [0.515, 0.0, 0.085, 0.2], [0.515, 0.0, 0.085, 0.3]];
        for (j, e) in expected.iter().enumerate() {
            let s = scaling.denormalise(out.row(j));
            for (got, want) in s.pose.to_array().iter().zip(e) {
                assert!((got - want).abs() < 1e-6, "step {j}: {:?} vs {e:?}", s.pose);
            }
            assert!((s.force[0] - 1.0).abs() < 1e-5 && (s.force[2] - 7.0).abs() < 1e-5);
        }
        // The planner's interface gives the same, and the null action holds still.
        let mut m = model;
        let h = History::padded(&history, None, 1).unwrap();
        let p =
            m.predict(&h, &[Primitive::ZMinus, Primitive::XPlus, Primitive::PitchPlus], 3).unwrap();
        assert!((p[2].pose.pitch - 0.3).abs() < 1e-12 && (p[1].pose.x - 0.515).abs() < 1e-12);
        assert_eq!(model.step(&history[1], NULL_ACTION), history[1]);
        assert!(model.predict_batch(&batch, 3, 3, &scaling).is_err(), "wrong history length");
        // The same displacements as a residual model's prior, in its normalised units.
        let prior = normalised_displacements(&PrimitiveParams::default(), &scaling);
        assert_eq!(prior.len(), 10);
        assert!((prior[Primitive::ZMinus.index()][2] - (-0.015 / 0.05) as f32).abs() < 1e-6);
        assert_eq!(prior[NULL_ACTION], [0.0; 4]);
    }
}
