//! egli-m545's evaluation stage (Sec. IV, Table IV): the learned policies, trained only in the
//! learned simulator, deployed at 100 Hz on a fresh variant of the ground-truth M545 (not the
//! machine the data came from), beside the machine's IK controller; the 1 m step of Fig. 7 and
//! the six circles of Fig. 8; and the same policies on the same references in the learned
//! simulator, which measures the sim-to-real gap.
//!
//! The policy's observations on the machine come from its sensors alone (quantised joint
//! positions, differentiated velocities, rpm, temperature) and the setpoints it sent, through
//! the same [`raw_observation`] as in training.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use excavo_nn::layers::Mlp;
use excavo_sim::hydraulic::ik_controller::{FeedForwardTable, IkConfig, IkController};
use excavo_sim::hydraulic::tracking::{
    StepResponse, TargetSample, TrackedArm, TrackingController, TrackingMetrics, TrackingTrace,
    Trajectory, ZeroSetpoints, joints_for, six_circles, track,
};
use excavo_sim::hydraulic::{
    ArmKinematics, CylinderMap, M545, M545Config, M545LogWriter, M545Readings, M545Sample,
    MachineRecord, OperatingConditions, VariationConfig,
};
use serde::{Deserialize, Serialize};

use super::m545_policy::{load_policy, policy_action};
use super::m545_reach::{
    OBS_DIM, ObsScaling, ReachConfig, raw_observation, sample_conditions, sample_start_and_goal,
};
use super::m545_sim::{ActuatorModel, LearnedArm, SampleHistory};
use crate::{Error, Progress, Result};

/// The stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingEvaluation {
    /// Seed of the deployed machine variant.
    pub variant_seed: u64,
    /// How far the variant is from the nominal machine.
    pub variation: VariationConfig,
    /// The IK baseline's gains.
    pub ik: IkConfig,
    /// Where the step starts (m, cabin frame); it goes 1 m in x.
    pub step_start: [f64; 2],
    /// Seconds held before the step and run after it.
    pub step_hold_s: f64,
    /// Seconds after the step.
    pub step_duration_s: f64,
}

impl Default for TrackingEvaluation {
    fn default() -> Self {
        Self {
            variant_seed: 545,
            variation: VariationConfig::default(),
            ik: IkConfig::default(),
            step_start: [4.5, 0.0],
            step_hold_s: 2.0,
            step_duration_s: 10.0,
        }
    }
}

impl TrackingEvaluation {
    /// The machine variant deployed on (the config checked first).
    pub fn variant(&self) -> Result<M545Config> {
        self.validate()?;
        let rng = &mut excavo_sim::rng_from_seed(self.variant_seed);
        Ok(M545Config::default().sample_variant(&self.variation, rng)?)
    }

    /// Checks the variation, the IK baseline's gains and the step's settings.
    pub fn validate(&self) -> Result<()> {
        self.variation.validate()?;
        self.ik.validate()?;
        // The variant is within a small spread of the nominal arm: its checks decide.
        let posture = self.ik.commissioning.posture;
        if let Some(v) = ArmKinematics::new(M545Config::default().geometry).violation(&posture) {
            return Err(Error::InvalidConfig {
                field: "evaluate.ik.commissioning.posture".into(),
                reason: format!("{posture:?} is not an allowed configuration ({v:?})"),
            });
        }
        let ok = self.step_start.iter().all(|v| v.is_finite())
            && self.step_hold_s.is_finite()
            && self.step_hold_s >= 0.0
            && self.step_duration_s.is_finite()
            && self.step_duration_s >= 0.1;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                field: "evaluate.step_*".into(),
                reason: format!(
                    "a finite start, a hold >= 0 s and a duration >= 0.1 s, got {:?}, {}, {}",
                    self.step_start, self.step_hold_s, self.step_duration_s
                ),
            })
        }
    }
}

/// A controller's runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerRuns {
    /// Who ("IK", "learned seed 0", ...).
    pub controller: String,
    /// The step's response.
    pub step: StepResponse,
    /// Table IV's measures of each circle.
    pub circles: Vec<TrackingMetrics>,
    /// Their mean (Table IV averages over the six circles; `rho_s` over those the contact moved
    /// in).
    pub mean: TrackingMetrics,
    /// Steps in a forbidden state over all runs.
    pub violation_steps: u64,
    /// Setpoint sign reversals per second and joint, averaged over the circles
    /// ([`TrackingTrace::setpoint_reversals_per_s`]); `None` in summaries written before it was
    /// measured.
    #[serde(default)]
    pub setpoint_reversals_per_s: Option<f64>,
    /// The circles' best time shift and the |e|avg left at it ([`TrackingTrace::best_lag`]),
    /// averaged over the circles: `(lag_s, e_avg_m)`; `None` in summaries written before.
    #[serde(default)]
    pub lag: Option<(f64, f64)>,
    /// Per joint, over every run (step and circles), the steps pushed for a second beyond the
    /// breakaway and, of those, the ones after which the joint stood still
    /// ([`TrackingTrace::held_while_pushed`]): `(held, pushed)`. On the machine no joint is held
    /// so; in a learned simulator it is the model. Zero in summaries written before it was
    /// counted.
    #[serde(default)]
    pub held_while_pushed: ([u64; 4], [u64; 4]),
}

/// What the stage measured; traces of every run are in `traces.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackingReport {
    /// The IK baseline on the machine.
    pub ik: ControllerRuns,
    /// The IK baseline in the learned simulator (how well the simulator answers a controller
    /// that never learnt from it).
    pub ik_sim: ControllerRuns,
    /// Each policy on the machine.
    pub learned: Vec<ControllerRuns>,
    /// Each policy in the learned simulator.
    pub learned_sim: Vec<ControllerRuns>,
    /// The feed-forward table's identified delays (samples).
    pub table_delays: [usize; 4],
    /// Holding still: every setpoint zero from each reference's start for its duration.
    pub rest: ZeroSetpointDrift,
}

/// How far the contact moves with every setpoint zero ([`ZeroSetpoints`]), per reference (the
/// step, then the circles), from its start configuration for as long as the reference lasts:
/// on the machine, and in the learned simulator, where the contact moves by whatever the
/// actuator model predicts at rest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ZeroSetpointDrift {
    /// The references' lengths (s, hold included).
    pub duration_s: Vec<f64>,
    /// Contact displacement on the machine (m).
    pub machine_m: Vec<f64>,
    /// Contact displacement in the learned simulator (m).
    pub learned_sim_m: Vec<f64>,
}

/// The policy as a 100 Hz controller: Table III's observation from the readings and its own
/// past setpoints, the mean action, clipped.
pub struct PolicyController {
    policy: Mlp,
    scaling: ObsScaling,
    kinematics: ArmKinematics,
    history: SampleHistory,
    fresh: bool,
    obs: Vec<f32>,
}

impl PolicyController {
    /// The policy with the observation scaling and arm geometry it was trained with.
    pub fn new(policy: Mlp, scaling: ObsScaling, reach: &ReachConfig) -> Result<Self> {
        if policy.d_in() != OBS_DIM {
            return Err(Error::InvalidConfig {
                field: "policy".into(),
                reason: format!("takes {} inputs, Table III has {OBS_DIM}", policy.d_in()),
            });
        }
        Ok(Self {
            policy,
            scaling,
            kinematics: ArmKinematics::new(reach.geometry.clone()),
            history: SampleHistory::at_rest([0.0; 4], 1800.0, 50.0),
            fresh: true,
            obs: vec![0.0; OBS_DIM],
        })
    }
}

impl TrackingController for PolicyController {
    fn reset(&mut self, r: &M545Readings) {
        self.history = SampleHistory::at_rest(r.joint_pos, r.engine_rpm, r.oil_temp_c);
        self.fresh = true;
    }

    fn command(
        &mut self,
        r: &M545Readings,
        reference: &[TargetSample],
    ) -> excavo_sim::Result<[f64; 4]> {
        // The paper's policy gets the current position command only.
        let Some(target) = reference.first() else {
            return Err(excavo_sim::Error::invalid_config("policy.reference", "is empty"));
        };
        if !self.fresh {
            self.history.push(M545Sample::new(r, self.history.now().valve_cmd));
        }
        self.fresh = false;
        let raw = raw_observation(self.history.samples(), &self.kinematics, target.position);
        self.scaling.apply(&raw, &mut self.obs);
        let a = policy_action(&self.policy, &self.obs)
            .map_err(|e| excavo_sim::Error::invalid_config("policy", e.to_string()))?;
        let u = std::array::from_fn(|j| f64::from(a[j]).clamp(-1.0, 1.0));
        self.history.command(u);
        Ok(u)
    }
}

/// A policy's reaching episodes on a machine ([`deploy_reaching`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Deployment {
    /// Episodes run.
    pub episodes: u64,
    /// Samples recorded.
    pub samples: u64,
    /// Mean distance from the contact to the goal at the episode's start (m): where holding
    /// still ends. `None` in summaries written before it was measured.
    #[serde(default)]
    pub mean_start_distance_m: Option<f64>,
    /// Mean distance from the contact to the goal at the episode's end (m).
    pub mean_final_distance_m: f64,
    /// Episodes ending within 0.1 m of the goal.
    pub within_10cm: u64,
    /// Episodes ended early in a forbidden state (the machine's controller stops there, as the
    /// training episodes terminate).
    pub terminated: u64,
}

/// Runs `controller` on `machine` (a machine config) for `episodes` reaching episodes of the
/// training task `reach`: each from rest at a start and towards a goal drawn as in training
/// ([`sample_start_and_goal`], the machine's own kinematics), the engine speed and oil
/// temperature drawn from the task's ranges, for the episode's length or until the arm is in
/// a forbidden state. Every 100 Hz sample goes to an M545 log at `log`, episode `e` from
/// `e * (episode_s + 1)` s on, so that the 1 s gaps separate episodes
/// ([`excavo_sim::hydraulic::actuator_data::segments`]). Deterministic for `seed`.
pub fn deploy_reaching(
    machine: &M545Config,
    reach: &ReachConfig,
    controller: &mut dyn TrackingController,
    episodes: u64,
    seed: u64,
    log: &Path,
) -> Result<Deployment> {
    reach.validate()?;
    let kin = ArmKinematics::new(machine.geometry.clone());
    let record =
        MachineRecord { config: machine.clone(), conditions: OperatingConditions::default() };
    let mut writer = M545LogWriter::create(log, &record)?;
    let rng = &mut excavo_sim::rng_from_seed(seed);
    let steps = (reach.episode_s / excavo_sim::hydraulic::STEP_S).round() as u64;
    let mut out = Deployment {
        episodes,
        samples: 0,
        mean_start_distance_m: None,
        mean_final_distance_m: 0.0,
        within_10cm: 0,
        terminated: 0,
    };
    let mut start_sum = 0.0;
    for e in 0..episodes {
        let (rpm, temp) = sample_conditions(reach, rng);
        let (q0, goal) = sample_start_and_goal(reach, &kin, rng)?;
        let conditions = OperatingConditions {
            rpm_setpoint: rpm,
            initial_oil_temp_c: temp,
            initial_joints: q0,
            ..Default::default()
        };
        let mut arm = M545::new(machine.clone(), conditions)?;
        let offset = e as f64 * (reach.episode_s + 1.0);
        let target = [TargetSample { position: goal, velocity: [0.0; 2] }];
        let mut readings = TrackedArm::readings(&arm);
        let c = arm.contact();
        start_sum += (c[0] - goal[0]).hypot(c[1] - goal[1]);
        controller.reset(&readings);
        for _ in 0..steps {
            let u = controller.command(&readings, &target)?;
            let sample =
                M545Sample { time_s: offset + readings.time_s, ..M545Sample::new(&readings, u) };
            writer.write(&sample)?;
            out.samples += 1;
            readings = TrackedArm::step(&mut arm, u)?;
            if arm.violates() {
                out.terminated += 1;
                break;
            }
        }
        let c = arm.contact();
        let d = (c[0] - goal[0]).hypot(c[1] - goal[1]);
        out.mean_final_distance_m += d / episodes.max(1) as f64;
        out.within_10cm += u64::from(d < 0.1);
    }
    writer.finish()?;
    out.mean_start_distance_m = Some(start_sum / episodes.max(1) as f64);
    Ok(out)
}

/// The references: the step, then the six circles.
fn references(config: &TrackingEvaluation) -> Result<Vec<Trajectory>> {
    let step =
        Trajectory::step(config.step_start, [1.0, 0.0], config.step_hold_s, config.step_duration_s);
    Ok(std::iter::once(step).chain(six_circles()?).collect())
}

/// Runs every reference with a fresh arm from `make(start)` and summarises.
fn run_all(
    name: &str,
    refs: &[Trajectory],
    make: &mut dyn FnMut(&Trajectory) -> Result<Box<dyn TrackedArm>>,
    controller: &mut dyn TrackingController,
    traces: &mut BTreeMap<String, TrackingTrace>,
) -> Result<ControllerRuns> {
    let mut out = Vec::new();
    let mut violation_steps = 0;
    let mut held_while_pushed = ([0; 4], [0; 4]);
    for r in refs {
        let mut arm = make(r)?;
        let trace = track(arm.as_mut(), controller, r)?;
        violation_steps += trace.violation_steps;
        for j in 0..4 {
            held_while_pushed.0[j] += trace.held_while_pushed_steps[j];
            held_while_pushed.1[j] += trace.pushed_steps[j];
        }
        out.push(trace.clone());
        traces.insert(format!("{name} / {}", r.name), trace);
    }
    let circles: Vec<TrackingMetrics> = out[1..].iter().map(TrackingTrace::metrics).collect();
    let n = circles.len().max(1) as f64;
    let avg = |f: fn(&TrackingMetrics) -> f64| circles.iter().map(f).sum::<f64>() / n;
    Ok(ControllerRuns {
        controller: name.to_string(),
        step: out[0].step_response(),
        mean: TrackingMetrics {
            e_avg_m: avg(|m| m.e_avg_m),
            e_max_m: avg(|m| m.e_max_m),
            v_max_m_s: avg(|m| m.v_max_m_s),
            rho_s: {
                // Over the circles the contact moved in (a still one has no finite lag).
                let moved: Vec<f64> = circles.iter().filter_map(|m| m.rho_s).collect();
                (!moved.is_empty()).then(|| moved.iter().sum::<f64>() / moved.len() as f64)
            },
        },
        circles,
        violation_steps,
        setpoint_reversals_per_s: Some(
            out[1..].iter().map(TrackingTrace::setpoint_reversals_per_s).sum::<f64>() / n,
        ),
        lag: Some(
            out[1..]
                .iter()
                .map(TrackingTrace::best_lag)
                .fold((0.0, 0.0), |a, b| (a.0 + b.0 / n, a.1 + b.1 / n)),
        ),
        held_while_pushed,
    })
}

/// The stage: draws the machine variant, commissions the IK baseline's table on it, and runs the
/// IK controller and every policy (`(seed, file)`, `policy_hidden` wide)
/// on it, and every policy in the learned simulator over the actuator model at `actuator`.
/// `progress` counts controller runs.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_tracking(
    config: &TrackingEvaluation,
    reach: &ReachConfig,
    actuator: &Path,
    actuator_hidden: &[usize],
    policies: &[(u64, PathBuf)],
    policy_hidden: &[usize],
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<TrackingReport> {
    let variant = config.variant()?;
    let nominal = M545Config::default();
    let model = ActuatorModel::load(actuator, actuator_hidden)?;
    let refs = references(config)?;
    let total = (1 + 2 * policies.len()) as u64;
    let mut traces = BTreeMap::new();
    let seed_q = OperatingConditions::default().initial_joints;
    let start_of = |kin: &ArmKinematics, r: &Trajectory| {
        joints_for(kin, r.start(), seed_q).ok_or_else(|| Error::InvalidConfig {
            field: "trajectory".into(),
            reason: format!("{} starts at {:?}, outside the workspace", r.name, r.start()),
        })
    };
    let variant_kin = ArmKinematics::new(variant.geometry.clone());
    let mut on_machine = |r: &Trajectory| -> Result<Box<dyn TrackedArm>> {
        let conditions = OperatingConditions {
            initial_joints: start_of(&variant_kin, r)?,
            ..Default::default()
        };
        Ok(Box::new(M545::new(variant.clone(), conditions)?))
    };
    let sim_config = M545Config { geometry: reach.geometry.clone(), ..nominal.clone() };
    let sim_kin = ArmKinematics::new(reach.geometry.clone());
    let temp = 0.5 * (reach.oil_temp_range_c[0] + reach.oil_temp_range_c[1]);
    let rpm = reach.rpm_range[1];
    let mut in_sim = |r: &Trajectory| -> Result<Box<dyn TrackedArm>> {
        let q = start_of(&sim_kin, r)?;
        Ok(Box::new(LearnedArm::new(model.clone(), &sim_config, q, rpm, temp)))
    };
    // The IK's table is commissioned on the machine it runs on.
    let variant_cylinders = CylinderMap::new(&variant)?;
    let posture = OperatingConditions {
        initial_joints: config.ik.commissioning.posture,
        ..Default::default()
    };
    let table = FeedForwardTable::commission(
        &mut M545::new(variant.clone(), posture)?,
        &variant_kin,
        &variant_cylinders,
        &config.ik.commissioning,
    )?;
    let mut ik =
        IkController::new(variant_kin.clone(), variant_cylinders, table.clone(), config.ik.clone());
    let ik_runs = run_all("IK", &refs, &mut on_machine, &mut ik, &mut traces)?;
    let mut ik_nominal = IkController::new(
        sim_kin.clone(),
        CylinderMap::new(&sim_config)?,
        table.clone(),
        config.ik.clone(),
    );
    let ik_sim =
        run_all("IK in the learned simulator", &refs, &mut in_sim, &mut ik_nominal, &mut traces)?;
    let mut done = 1;
    progress(Progress::new(done, total, "controllers"));
    let (mut learned, mut learned_sim) = (Vec::new(), Vec::new());
    for (seed, file) in policies {
        let (policy, scaling) = load_policy(file, policy_hidden)?;
        let mut controller = PolicyController::new(policy, scaling, reach)?;
        let name = format!("learned seed {seed}");
        learned.push(run_all(&name, &refs, &mut on_machine, &mut controller, &mut traces)?);
        done += 1;
        progress(Progress::new(done, total, "controllers"));
        let name = format!("learned seed {seed} in the learned simulator");
        learned_sim.push(run_all(&name, &refs, &mut in_sim, &mut controller, &mut traces)?);
        done += 1;
        progress(Progress::new(done, total, "controllers"));
    }
    let hold = |make: &mut dyn FnMut(&Trajectory) -> Result<Box<dyn TrackedArm>>| {
        refs.iter()
            .map(|r| Ok(track(make(r)?.as_mut(), &mut ZeroSetpoints, r)?.displacement_m()))
            .collect::<Result<Vec<f64>>>()
    };
    let rest = ZeroSetpointDrift {
        duration_s: refs
            .iter()
            .map(|r| (r.hold_steps + r.targets.len()) as f64 * excavo_sim::hydraulic::STEP_S)
            .collect(),
        machine_m: hold(&mut on_machine)?,
        learned_sim_m: hold(&mut in_sim)?,
    };
    excavo_sim::stage::write_json(&dir.join("traces.json"), &traces)?;
    Ok(TrackingReport {
        ik: ik_runs,
        ik_sim,
        learned,
        learned_sim,
        table_delays: table.delay_steps,
        rest,
    })
}

#[cfg(test)]
mod tests {
    use excavo_nn::layers::MlpConfig;
    use excavo_sim::hydraulic::actuator_data::{FEATURES, Normalisation};

    use super::*;

    fn scaling() -> ObsScaling {
        ObsScaling { mean: vec![0.0; OBS_DIM], std: vec![1.0; OBS_DIM] }
    }

    #[test]
    fn bad_models_policies_and_goals_are_typed_errors() {
        let rng = &mut crate::rng_from_seed(0);
        // A policy of another input size.
        let wrong = MlpConfig::relu(10, &[8], 4).init(rng).unwrap();
        let err = PolicyController::new(wrong, scaling(), &ReachConfig::default()).err().unwrap();
        assert!(err.to_string().contains("Table III"), "{err}");
        // A policy whose output is not finite: an error, never a command.
        let mut nan = MlpConfig::relu(OBS_DIM, &[8], 4).init(rng).unwrap();
        let n = crate::params::values(&nan).len();
        crate::params::set_values(&mut nan, &vec![f32::NAN; n]);
        let mut c = PolicyController::new(nan, scaling(), &ReachConfig::default()).unwrap();
        let machine = M545::new(M545Config::default(), OperatingConditions::default()).unwrap();
        c.reset(machine.readings());
        let target = TargetSample { position: [5.0, 0.0], velocity: [0.0; 2] };
        assert!(c.command(machine.readings(), &[target]).is_err());
        // An actuator model whose statistics are not Table I's.
        let mlp = MlpConfig::relu(FEATURES, &[8], 4).init(rng).unwrap();
        let stats = |n: usize| Normalisation { mean: vec![0.0; n], std: vec![1.0; n] };
        assert!(ActuatorModel::new(mlp.clone(), vec![8], stats(10), stats(4)).is_err());
        assert!(ActuatorModel::new(mlp, vec![8], stats(FEATURES), stats(4)).is_ok());
        // A goal outside the workspace has no joint positions.
        let kin = ArmKinematics::new(M545Config::default().geometry);
        assert!(
            joints_for(&kin, [20.0, 0.0], OperatingConditions::default().initial_joints).is_none()
        );
    }
}
