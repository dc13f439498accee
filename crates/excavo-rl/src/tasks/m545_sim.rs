//! egli-m545's learned simulator (Sec. III-C/D): the actuator MLP evaluated at 100 Hz on the
//! history of its own predictions, integrated to joint positions, with the arm's forward
//! kinematics from excavo-sim. Many arms step together through one batched evaluation of the
//! model, which dominates the step.
//!
//! The state of an arm is its last [`HISTORY_LEN`] samples in the recording's layout
//! ([`M545Sample`]): the model's inputs come from [`actuator_data::features_at`], the one
//! definition of Table I, so the simulator feeds the model exactly what it was trained on.
//!
//! A model with a still head ([`ActuatorModel::has_still_head`]) also predicts, per joint, whether
//! the machine measures it standing still at the next step; where it does and the joint is no
//! faster than the recording's joints ever stopped from ([`ActuatorModel::stop_speed`]), the
//! simulator stops the joint (velocity exactly zero) instead of adding a velocity change. The recording's joints
//! stand still in about half its samples; a regression alone leaves a small velocity there that
//! the integration turns into drift.
//!
//! The learned arm stops at the machine's end stops (the joint limits widened by
//! `end_stop_margin`, as the ground-truth machine's cylinders): a joint driven into one stays
//! there with zero velocity.
//!
//! [`open_loop_rollout`] is Fig. 6: the model started from a recorded state and fed the recorded
//! setpoints, rolled forward on its own predictions, against what the machine did.

use std::path::Path;

use excavo_nn::Tensor;
use excavo_nn::layers::{Mlp, MlpConfig};
use excavo_sim::hydraulic::actuator_data::{self, FEATURES, Normalisation, TARGETS};
use excavo_sim::hydraulic::tracking::TrackedArm;
use excavo_sim::hydraulic::{
    ArmKinematics, GeometryConfig, M545Config, M545Readings, M545Sample, STEP_S,
};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::checkpoint::Floats;
use crate::tasks::m545_actuator::load_actuator_file;
use crate::{Error, Result, params};

/// Samples an arm keeps: the actuator model's 0.99 s and the controller's 1.0 s of setpoints.
pub const HISTORY_LEN: usize = 101;

/// The learned actuator model with the normalisation it was trained with.
#[derive(Clone, Debug, PartialEq)]
pub struct ActuatorModel {
    mlp: Mlp,
    hidden: Vec<usize>,
    inputs: Normalisation,
    targets: Normalisation,
    /// With a still head: per joint, the fastest the joint may move and still be stopped.
    stop_speed: Option<[f32; TARGETS]>,
}

/// Network outputs of an actuator model: the four velocity changes, then with a still head the
/// four joints' standing-still logits.
pub fn model_outputs(still_head: bool) -> usize {
    if still_head { 2 * TARGETS } else { TARGETS }
}

#[derive(Serialize, Deserialize)]
struct ModelState {
    hidden: Vec<usize>,
    params: Floats,
    inputs: Normalisation,
    targets: Normalisation,
    #[serde(default)]
    stop_speed: Option<[f32; TARGETS]>,
}

impl Serialize for ActuatorModel {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        ModelState {
            hidden: self.hidden.clone(),
            params: Floats(params::values(&self.mlp)),
            inputs: self.inputs.clone(),
            targets: self.targets.clone(),
            stop_speed: self.stop_speed,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for ActuatorModel {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error as _;
        let state = ModelState::deserialize(d)?;
        let outputs = model_outputs(state.stop_speed.is_some());
        let mut mlp = MlpConfig::relu(FEATURES, &state.hidden, outputs)
            .init(&mut crate::rng_from_seed(0))
            .map_err(D::Error::custom)?;
        if state.params.0.len() != params::values(&mlp).len() {
            return Err(D::Error::custom("actuator parameters of another architecture"));
        }
        params::set_values(&mut mlp, &state.params.0);
        let mut model =
            Self::new(mlp, state.hidden, state.inputs, state.targets).map_err(D::Error::custom)?;
        if let Some(speeds) = state.stop_speed {
            model = model.with_stop_speed(speeds).map_err(D::Error::custom)?;
        }
        Ok(model)
    }
}

impl ActuatorModel {
    /// A model from its parts; the normalisations must have Table I's widths. A network with
    /// [`TARGETS`] outputs predicts velocity changes alone; one with twice as many also the
    /// still logits ([`model_outputs`]), and stops a joint at any speed until
    /// [`ActuatorModel::with_stop_speed`] says otherwise.
    pub fn new(
        mlp: Mlp,
        hidden: Vec<usize>,
        inputs: Normalisation,
        targets: Normalisation,
    ) -> Result<Self> {
        let outputs_ok = mlp.d_out() == model_outputs(false) || mlp.d_out() == model_outputs(true);
        if inputs.mean.len() != FEATURES
            || targets.mean.len() != TARGETS
            || mlp.d_in() != FEATURES
            || !outputs_ok
        {
            return Err(Error::InvalidConfig {
                field: "actuator_model".into(),
                reason: format!(
                    "needs {FEATURES} inputs and {TARGETS} targets (or twice as many outputs \
                     with a still head), got a {}-input, {}-output model with {} / {} statistics",
                    mlp.d_in(),
                    mlp.d_out(),
                    inputs.mean.len(),
                    targets.mean.len()
                ),
            });
        }
        // Any speed (finite, so that the model serialises as JSON).
        let stop_speed = (mlp.d_out() == model_outputs(true)).then_some([f32::MAX; TARGETS]);
        Ok(Self { mlp, hidden, inputs, targets, stop_speed })
    }

    /// The model with the fastest speed per joint from which its still head may stop the joint
    /// (the recording's: a cylinder stops from a few resolution steps per sample, not at full
    /// speed). An error for a model without a still head or a speed that is negative or NaN.
    pub fn with_stop_speed(mut self, speeds: [f32; TARGETS]) -> Result<Self> {
        if self.stop_speed.is_none() || speeds.iter().any(|s| s.is_nan() || *s < 0.0) {
            return Err(Error::InvalidConfig {
                field: "stop_speed".into(),
                reason: format!(
                    "needs a model with a still head and speeds >= 0, got {speeds:?} for a \
                     model with{} one",
                    if self.stop_speed.is_some() { "" } else { "out" }
                ),
            });
        }
        self.stop_speed = Some(speeds);
        Ok(self)
    }

    /// Whether the model predicts which joints stand still at the next step.
    pub fn has_still_head(&self) -> bool {
        self.stop_speed.is_some()
    }

    /// With a still head: per joint, the fastest speed from which it stops the joint.
    pub fn stop_speed(&self) -> Option<[f32; TARGETS]> {
        self.stop_speed
    }

    /// Whether joint `j`, moving at `velocity` with still logit `logit`, stands still next: the
    /// logit says more likely still than moving, and the joint is slow enough to stop.
    pub fn stops(&self, j: usize, logit: f32, velocity: f32) -> bool {
        self.stop_speed.is_some_and(|s| logit > 0.0 && velocity.abs() <= s[j])
    }

    /// The network.
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The statistics of the model's targets (the training rows' velocity changes).
    pub fn target_statistics(&self) -> &Normalisation {
        &self.targets
    }

    /// Loads the weights the actuator stage wrote (`hidden` as trained; the file says whether
    /// it has a still head).
    pub fn load(path: &Path, hidden: &[usize]) -> Result<Self> {
        let file = load_actuator_file(path, hidden)?;
        let model = Self::new(file.mlp, hidden.to_vec(), file.inputs, file.targets)?;
        match file.stop_speed {
            Some(speeds) => model.with_stop_speed(speeds),
            None => Ok(model),
        }
    }

    /// The statistics of the model's inputs (the dataset's training rows).
    pub fn input_statistics(&self) -> &Normalisation {
        &self.inputs
    }

    /// Velocity changes (physical units, `rows x 4`) for raw feature rows (`rows x 186`,
    /// normalised in place). With a still head, a joint predicted to stand still gets minus its
    /// current velocity (the next one is exactly zero).
    pub fn predict(&self, features: &mut Vec<f32>) -> Result<Vec<f32>> {
        let rows = features.len() / FEATURES;
        // The current velocities, before normalisation, where a joint may be stopped.
        let mut velocity = Vec::new();
        if self.has_still_head() {
            velocity.reserve(rows * TARGETS);
            for r in features.chunks_exact(FEATURES) {
                velocity.extend_from_slice(&r[4..4 + TARGETS]);
            }
        }
        self.inputs.apply(features);
        let x = Tensor::from_vec(&[rows, FEATURES], std::mem::take(features))?;
        let raw = self.mlp.forward(&x)?.into_vec();
        *features = x.into_vec();
        let width = self.mlp.d_out();
        if width == TARGETS {
            let mut out = raw;
            self.targets.invert(&mut out);
            return Ok(out);
        }
        let mut out = Vec::with_capacity(rows * TARGETS);
        for r in raw.chunks_exact(width) {
            out.extend_from_slice(&r[..TARGETS]);
        }
        self.targets.invert(&mut out);
        for (row, (o, r)) in out.chunks_exact_mut(TARGETS).zip(raw.chunks_exact(width)).enumerate()
        {
            for j in 0..TARGETS {
                let v = velocity[row * TARGETS + j];
                if self.stops(j, r[TARGETS + j], v) {
                    o[j] = -v;
                }
            }
        }
        Ok(out)
    }
}

/// One arm's recent samples, oldest first; the last one is "now", its `valve_cmd` the setpoint
/// being applied.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleHistory {
    samples: Vec<M545Sample>,
}

impl SampleHistory {
    /// An arm at rest at `q` for [`HISTORY_LEN`] samples (zero velocity, closed valves).
    pub fn at_rest(q: [f64; 4], rpm: f64, oil_temp_c: f64) -> Self {
        let samples = (0..HISTORY_LEN)
            .map(|k| M545Sample {
                time_s: (k as f64 - (HISTORY_LEN - 1) as f64) * STEP_S,
                joint_pos: q,
                joint_vel: [0.0; 4],
                valve_cmd: [0.0; 4],
                engine_rpm: rpm,
                oil_temp_c,
            })
            .collect();
        Self { samples }
    }

    /// A history from recorded samples (at least [`HISTORY_LEN`]; the last ones are kept).
    pub fn from_samples(samples: &[M545Sample]) -> Result<Self> {
        if samples.len() < HISTORY_LEN {
            return Err(Error::InvalidConfig {
                field: "history".into(),
                reason: format!("{} samples, needs {HISTORY_LEN}", samples.len()),
            });
        }
        Ok(Self { samples: samples[samples.len() - HISTORY_LEN..].to_vec() })
    }

    /// The samples, oldest first.
    pub fn samples(&self) -> &[M545Sample] {
        &self.samples
    }

    /// The current sample.
    pub fn now(&self) -> &M545Sample {
        &self.samples[self.samples.len() - 1]
    }

    /// Sets the setpoint applied from now on.
    pub fn command(&mut self, u: [f64; 4]) {
        let last = self.samples.len() - 1;
        self.samples[last].valve_cmd = u;
    }

    /// Replaces the current sample.
    fn push_replace(&mut self, sample: M545Sample) {
        let last = self.samples.len() - 1;
        self.samples[last] = sample;
    }

    /// Appends the next sample (the oldest beyond twice the length are dropped in one go, so
    /// that pushing stays amortised O(1)).
    pub fn push(&mut self, sample: M545Sample) {
        if self.samples.len() >= 2 * HISTORY_LEN {
            self.samples.drain(..self.samples.len() - HISTORY_LEN + 1);
        }
        self.samples.push(sample);
    }
}

/// Where the learned arm's joints stop: the machine's end stops, or nowhere.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EndStops {
    /// Lowest position per joint.
    pub low: [f64; 4],
    /// Highest position per joint.
    pub high: [f64; 4],
}

impl EndStops {
    /// The end stops of an arm of `geometry`: its joint limits widened by `end_stop_margin`.
    pub fn of(geometry: &GeometryConfig) -> Self {
        Self {
            low: std::array::from_fn(|j| geometry.end_stops(j).0),
            high: std::array::from_fn(|j| geometry.end_stops(j).1),
        }
    }

    /// No end stops (the model alone).
    pub fn none() -> Self {
        Self { low: [f64::NEG_INFINITY; 4], high: [f64::INFINITY; 4] }
    }

    /// Moves joint `j` from `q` by `v dt`, stopping at an end stop: the position is held there
    /// and the velocity is zero (the recording measures a stopped cylinder as zero velocity).
    fn integrate(&self, j: usize, q: f64, v: f64) -> (f64, f64) {
        let next = q + v * STEP_S;
        if next > self.high[j] {
            (self.high[j].max(q), 0.0)
        } else if next < self.low[j] {
            (self.low[j].min(q), 0.0)
        } else {
            (next, v)
        }
    }
}

/// Advances every arm in `arms` by one 10 ms step through one batched model evaluation: the
/// velocity change of each is predicted from its history, the velocity updated and the position
/// integrated (`q += v dt`, the inverse of the sensors' differentiation) up to the end stops.
/// Engine speed and oil temperature carry over. `features` is scratch.
pub fn step_arms(
    model: &ActuatorModel,
    stops: &EndStops,
    arms: &mut [&mut SampleHistory],
    features: &mut Vec<f32>,
) -> Result<()> {
    features.clear();
    features.resize(arms.len() * FEATURES, 0.0);
    for (arm, row) in arms.iter().zip(features.chunks_exact_mut(FEATURES)) {
        let s = arm.samples();
        actuator_data::features_at(s, s.len() - 1, row)?;
    }
    let dv = model.predict(features)?;
    for (arm, d) in arms.iter_mut().zip(dv.chunks_exact(TARGETS)) {
        let now = *arm.now();
        let mut next = now;
        next.time_s = now.time_s + STEP_S;
        for (j, dv) in d.iter().enumerate() {
            let v = now.joint_vel[j] + f64::from(*dv);
            (next.joint_pos[j], next.joint_vel[j]) = stops.integrate(j, now.joint_pos[j], v);
        }
        if next.joint_pos.iter().chain(&next.joint_vel).any(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "learned simulator state", step: 0 });
        }
        arm.push(next);
    }
    Ok(())
}

/// One arm in the learned simulator as a [`TrackedArm`], for running the evaluation's
/// trajectories in the simulator the policy was trained in (the sim-to-real comparison).
#[derive(Clone, Debug)]
pub struct LearnedArm {
    model: ActuatorModel,
    kinematics: ArmKinematics,
    stops: EndStops,
    history: SampleHistory,
    features: Vec<f32>,
}

impl LearnedArm {
    /// An arm of `machine`'s kinematics at rest at `q`.
    pub fn new(
        model: ActuatorModel,
        machine: &M545Config,
        q: [f64; 4],
        rpm: f64,
        oil_temp_c: f64,
    ) -> Self {
        Self {
            model,
            kinematics: ArmKinematics::new(machine.geometry.clone()),
            stops: EndStops::of(&machine.geometry),
            history: SampleHistory::at_rest(q, rpm, oil_temp_c),
            features: Vec::new(),
        }
    }
}

fn readings_of(s: &M545Sample) -> M545Readings {
    M545Readings {
        time_s: s.time_s,
        joint_pos: s.joint_pos,
        joint_vel: s.joint_vel,
        cylinder_m: [f64::NAN; 4],
        engine_rpm: s.engine_rpm,
        oil_temp_c: s.oil_temp_c,
    }
}

impl TrackedArm for LearnedArm {
    fn readings(&self) -> M545Readings {
        readings_of(self.history.now())
    }

    fn step(&mut self, u: [f64; 4]) -> excavo_sim::Result<M545Readings> {
        self.history.command(u.map(|c| if c.is_finite() { c.clamp(-1.0, 1.0) } else { 0.0 }));
        step_arms(&self.model, &self.stops, &mut [&mut self.history], &mut self.features)
            .map_err(|e| excavo_sim::Error::invalid_config("learned_arm", e.to_string()))?;
        Ok(readings_of(self.history.now()))
    }

    fn contact(&self) -> [f64; 2] {
        self.kinematics.shovel_position(&self.history.now().joint_pos)
    }

    fn violates(&self) -> bool {
        self.kinematics.violation(&self.history.now().joint_pos).is_some()
    }
}

/// Fig. 6: the model against the machine from the same state with the same setpoints.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopRollout {
    /// Time since the start of the rollout (s).
    pub time_s: Vec<f64>,
    /// Recorded setpoints.
    pub setpoints: Vec<[f64; 4]>,
    /// The machine's joint positions and velocities.
    pub machine_pos: Vec<[f64; 4]>,
    /// Its velocities.
    pub machine_vel: Vec<[f64; 4]>,
    /// The model's, fed its own predictions.
    pub model_pos: Vec<[f64; 4]>,
    /// Its velocities.
    pub model_vel: Vec<[f64; 4]>,
}

impl OpenLoopRollout {
    /// Per joint, the RMSE of the model's positions against the machine's over the rollout.
    pub fn position_rmse(&self) -> [f64; 4] {
        rmse_of(&self.model_pos, &self.machine_pos)
    }

    /// Per joint, the RMSE of the model's velocities.
    pub fn velocity_rmse(&self) -> [f64; 4] {
        rmse_of(&self.model_vel, &self.machine_vel)
    }

    /// Per joint, the position error at the end.
    pub fn final_position_error(&self) -> [f64; 4] {
        match (self.model_pos.last(), self.machine_pos.last()) {
            (Some(a), Some(b)) => std::array::from_fn(|j| (a[j] - b[j]).abs()),
            _ => [0.0; 4],
        }
    }

    /// Per joint, the distance the machine travelled (sum of |dq|): what the errors compare to.
    pub fn machine_travel(&self) -> [f64; 4] {
        let mut t = [0.0; 4];
        for w in self.machine_pos.windows(2) {
            for j in 0..4 {
                t[j] += (w[1][j] - w[0][j]).abs();
            }
        }
        t
    }
}

fn rmse_of(a: &[[f64; 4]], b: &[[f64; 4]]) -> [f64; 4] {
    let n = a.len().max(1) as f64;
    std::array::from_fn(|j| {
        (a.iter().zip(b).map(|(x, y)| (x[j] - y[j]).powi(2)).sum::<f64>() / n).sqrt()
    })
}

/// Rolls `model` forward from recorded sample `start` for `steps` steps with the recorded
/// setpoints, engine speed and oil temperature, on its own predicted positions and velocities,
/// within `stops`.
pub fn open_loop_rollout(
    model: &ActuatorModel,
    stops: &EndStops,
    samples: &[M545Sample],
    start: usize,
    steps: usize,
) -> Result<OpenLoopRollout> {
    if start + 1 < HISTORY_LEN || start + steps >= samples.len() {
        return Err(Error::InvalidConfig {
            field: "rollout".into(),
            reason: format!(
                "samples {start}..{} of {} (needs {} before the start)",
                start + steps,
                samples.len(),
                HISTORY_LEN - 1
            ),
        });
    }
    let mut history = SampleHistory::from_samples(&samples[..=start])?;
    let mut features = Vec::new();
    let mut out = OpenLoopRollout::default();
    for k in 0..steps {
        let recorded = &samples[start + k];
        history.command(recorded.valve_cmd);
        step_arms(model, stops, &mut [&mut history], &mut features)?;
        let machine = &samples[start + k + 1];
        let mut now = *history.now();
        // Inputs the model does not predict come from the recording.
        now.engine_rpm = machine.engine_rpm;
        now.oil_temp_c = machine.oil_temp_c;
        history.push_replace(now);
        out.time_s.push((k + 1) as f64 * STEP_S);
        out.setpoints.push(recorded.valve_cmd);
        out.machine_pos.push(machine.joint_pos);
        out.machine_vel.push(machine.joint_vel);
        out.model_pos.push(now.joint_pos);
        out.model_vel.push(now.joint_vel);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learned_arm_stops_at_its_end_stops() {
        let geometry = M545Config::default().geometry;
        let stops = EndStops::of(&geometry);
        let high = geometry.joint_max[0] + geometry.end_stop_margin[0];
        let low = geometry.joint_min[0] - geometry.end_stop_margin[0];
        assert_eq!((stops.high[0], stops.low[0]), (high, low));
        // Driven into the stop: held there, the velocity zero.
        assert_eq!(stops.integrate(0, high - 1e-4, 0.5), (high, 0.0));
        assert_eq!(stops.integrate(0, low + 1e-4, -0.5), (low, 0.0));
        // Inside: integrated; moving away from a stop: free.
        let (q, v) = stops.integrate(0, 0.0, 0.5);
        assert!((q - 0.005).abs() < 1e-12 && v == 0.5);
        assert_eq!(stops.integrate(0, high, -0.5).1, -0.5);
        // A joint already past a stop (a recorded start) is not pulled back to it.
        assert_eq!(stops.integrate(0, high + 0.01, 0.5), (high + 0.01, 0.0));
        assert_eq!(EndStops::none().integrate(0, 1e6, 1.0).1, 1.0);
    }
}
