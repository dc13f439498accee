//! cloud-rassor's evaluation (Sec. VI-B): excavation trials of the learned policy, the auto-dig
//! routine and the teleoperator model over the same task, each recorded to MCAP, and the
//! paper's metrics computed from what the logs hold.
//!
//! Definitions (docs/papers.md):
//! - Efficiency: cumulative volume taken by both drum pairs (cm^3) over the cumulative bus
//!   energy (J) — the paper's "dividing cumulative regolith excavated by power", printed
//!   "cm^3/W". At time t it is the series of Fig. 15; a trial's efficiency is its value at the
//!   trial's end. This is the reading under which the paper's own figures agree: a learner that
//!   "consumed 155.40 % more battery charge over the same period of time, yet remained more
//!   efficient" is impossible under the alternative below.
//! - Time-averaged efficiency (the second reading, kept for comparison): the time average over
//!   the trial's frames of cumulative volume over the mean bus power since the trial began
//!   (cm^3/W), about `V_end / 2P` for a fill at a steady rate.
//! - Balance deviation: the time average of `|V_front - V_rear| / ((V_front + V_rear) / 2)` of
//!   the cumulative volumes, in percent, over the frames after the first 100 cm^3.
//! - Charge: ampere-hours drawn during the trial (bus power over the battery voltage); the
//!   report compares the mean current ("charge over the same period of time").
//! - Behaviour (the paper's description of its learner, Sec. VI-A: "move constantly while only
//!   skimming the surface", "balances the drums"): the distance driven (the chassis path along
//!   the dig axis), the share of frames moving faster than 2 cm/s, the share of frames in which
//!   both drum pairs take regolith, and the mean drum heights above the surface.
//!
//! Auto dig has one setting the paper leaves to its operator, the drum-current setpoint it
//! starts from; [`SetpointSweep`] runs it again from other setpoints, so that a comparison with
//! it can say how much it rests on that choice.

use std::path::Path;

use excavo_sim::mcap_log::read_file;
use excavo_sim::regolith::{
    AutoDig, AutoDigConfig, Operator, OperatorConfig, Rassor3dLog, read_log_3d,
};
use serde::{Deserialize, Serialize};

use super::trench3d::{Outcome3d, Trench3d, Trench3dConfig};
use crate::{Env, Error, Progress, Result};

/// The three ways of digging the paper compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The DQN policy, greedy.
    Learner,
    /// The auto-dig routine.
    AutoDig,
    /// The teleoperator model.
    Teleoperation,
}

impl Method {
    /// All three, in the paper's order.
    pub const ALL: [Method; 3] = [Self::Learner, Self::AutoDig, Self::Teleoperation];

    /// The name used in files and tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Learner => "learner",
            Self::AutoDig => "auto_dig",
            Self::Teleoperation => "teleoperation",
        }
    }
}

/// Trials per method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialCounts {
    /// Trials of the learned policy (paper: 20).
    pub learner: u64,
    /// Trials of auto dig (paper: 20).
    pub auto_dig: u64,
    /// Trials of teleoperation (paper: 10).
    pub teleoperation: u64,
}

impl TrialCounts {
    /// The count of `method`.
    pub fn of(&self, method: Method) -> u64 {
        match method {
            Method::Learner => self.learner,
            Method::AutoDig => self.auto_dig,
            Method::Teleoperation => self.teleoperation,
        }
    }
}

/// Auto dig again from other starting setpoints, on the same seeds as the main trials.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetpointSweep {
    /// The starting setpoints (A).
    pub setpoints_a: Vec<f64>,
    /// Trials at each setpoint, from seeds `first_seed ..`.
    pub trials: u64,
}

/// Auto dig's trials from one starting setpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    /// The starting setpoint (A).
    pub setpoint_a: f64,
    /// Each trial's metrics.
    pub trials: Vec<TrialMetrics>,
}

/// The evaluation's settings (the task is the one the learner was trained in).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationConfig {
    /// The auto-dig routine (its defaults where a key is left out).
    #[serde(default)]
    pub auto_dig: AutoDigConfig,
    /// The teleoperator model (its defaults where a key is left out).
    #[serde(default)]
    pub operator: OperatorConfig,
    /// Trials per method.
    pub trials: TrialCounts,
    /// Trial `i` of every method starts from seed `first_seed + i` (the same starts for all).
    pub first_seed: u64,
    /// Spacing of the time series in the summary (s).
    pub series_dt_s: f64,
    /// Auto dig from other starting setpoints (none unless given).
    #[serde(default)]
    pub auto_dig_sweep: SetpointSweep,
}

impl EvaluationConfig {
    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.auto_dig.validate()?;
        self.operator.validate()?;
        let t = &self.trials;
        if t.learner + t.auto_dig + t.teleoperation == 0
            || t.learner.max(t.auto_dig).max(t.teleoperation) > 10_000
        {
            return Err(Error::InvalidConfig {
                field: "trials".into(),
                reason: "at least one trial, at most 10,000 per method".into(),
            });
        }
        let sweep = &self.auto_dig_sweep;
        if sweep.trials > 10_000 || sweep.setpoints_a.iter().any(|a| !(a.is_finite() && *a > 0.0)) {
            return Err(Error::InvalidConfig {
                field: "auto_dig_sweep".into(),
                reason: "setpoints must be finite and > 0, at most 10,000 trials each".into(),
            });
        }
        if !(self.series_dt_s.is_finite() && self.series_dt_s > 0.0) {
            return Err(Error::InvalidConfig {
                field: "series_dt_s".into(),
                reason: "must be finite and > 0".into(),
            });
        }
        Ok(())
    }
}

/// One trial's numbers, computed from its log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialMetrics {
    /// The trial's seed.
    pub seed: u64,
    /// The learner's trials: which of the trained policies drove it.
    pub policy: Option<usize>,
    /// How it ended.
    pub outcome: Outcome3d,
    /// Physics frames recorded.
    pub frames: u64,
    /// Duration (s).
    pub duration_s: f64,
    /// Regolith taken by the front and rear drum pairs (cm^3).
    pub volume_cm3: [f64; 2],
    /// Charge drawn (Ah).
    pub charge_ah: f64,
    /// Mean bus power (W).
    pub mean_power_w: f64,
    /// Bus energy drawn (J).
    pub energy_j: f64,
    /// Efficiency: the volume taken over the bus energy drawn (cm^3/J, the paper's "cm^3/W").
    pub efficiency_cm3_per_j: f64,
    /// The second reading: the time average of cumulative volume over the mean bus power
    /// since the start (cm^3/W).
    pub time_averaged_efficiency_cm3_per_w: f64,
    /// Time-averaged front/rear imbalance of the cumulative volumes (%).
    pub balance_deviation_pct: f64,
    /// When both drum pairs reached the fill level (s), if they did.
    pub time_to_full_s: Option<f64>,
    /// Mean drum heights above the surface (cm): front, rear.
    pub mean_drum_height_cm: [f64; 2],
    /// Their standard deviations over the trial (cm).
    pub std_drum_height_cm: [f64; 2],
    /// Path length of the chassis along the dig axis (m).
    pub distance_m: f64,
    /// Share of frames in which the chassis moved faster than [`MOVING_M_PER_S`].
    pub moving_share: f64,
    /// Share of frames in which both drum pairs took regolith.
    pub both_digging_share: f64,
    /// The bus energy by consumer (J): drums, arms, wheels, the rest (hotel); zero in
    /// summaries written before it was measured.
    #[serde(default)]
    pub energy_parts_j: [f64; 4],
}

/// A chassis faster than this along the dig axis (m/s) is moving.
pub const MOVING_M_PER_S: f64 = 0.02;

impl TrialMetrics {
    /// Regolith taken by both drum pairs (cm^3).
    pub fn total_volume_cm3(&self) -> f64 {
        self.volume_cm3[0] + self.volume_cm3[1]
    }

    /// Mean bus current (A): the charge drawn over the trial's duration, the paper's "charge
    /// over the same period of time".
    pub fn mean_current_a(&self) -> f64 {
        3600.0 * self.charge_ah / self.duration_s
    }

    /// Bus energy per litre taken (Wh/L), `None` before any regolith: the efficiency's
    /// reciprocal in the units of a battery budget.
    pub fn energy_wh_per_litre(&self) -> Option<f64> {
        let litres = self.total_volume_cm3() / 1e3;
        (litres > 0.0).then(|| self.energy_j / 3600.0 / litres)
    }
}

/// One trial's series on a regular time grid.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrialSeries {
    /// Times (s from the trial's start).
    pub time_s: Vec<f64>,
    /// Front drum height above the surface (cm).
    pub front_height_cm: Vec<f64>,
    /// Rear drum height above the surface (cm).
    pub rear_height_cm: Vec<f64>,
    /// Efficiency at that time: cumulative volume over cumulative energy (cm^3/J).
    pub efficiency: Vec<f64>,
    /// Cumulative volume (cm^3).
    pub cumulative_cm3: Vec<f64>,
    /// Front/rear imbalance of the cumulative volumes at that time (%; 0 before 100 cm^3).
    #[serde(default)]
    pub balance_pct: Vec<f64>,
}

/// Metrics and series of a recorded trial (`outcome` as the env reported it): the paper's
/// definitions over every frame of the log.
pub fn trial_metrics(
    log: &Rassor3dLog,
    seed: u64,
    outcome: Outcome3d,
    fill_target_kg: f64,
    series_dt_s: f64,
) -> Result<(TrialMetrics, TrialSeries)> {
    let sim = log.sim.as_ref().ok_or_else(|| Error::InvalidConfig {
        field: "log".into(),
        reason: "the log has no simulator record".into(),
    })?;
    let (dt, voltage) = (sim.config.dt, sim.config.power.voltage);
    let first = log.samples.first().ok_or_else(|| Error::InvalidConfig {
        field: "log".into(),
        reason: "the log has no samples".into(),
    })?;
    let t0 = first.readings.time_s - dt;
    let mut volume = [0.0f64; 2];
    let mut energy_j = 0.0;
    let (mut eff_sum, mut balance_sum, mut balance_n) = (0.0, 0.0, 0u64);
    let mut heights = [Vec::new(), Vec::new()];
    let mut time_to_full = None;
    let (mut distance_m, mut moving, mut both) = (0.0, 0u64, 0u64);
    let mut last_x = first.readings.position[0];
    let mut parts = [0.0f64; 4];
    let mut series = TrialSeries::default();
    let mut next_sample = series_dt_s;
    let target = fill_target_kg * (1.0 - 1e-9);
    for s in &log.samples {
        let r = &s.readings;
        let t = r.time_s - t0;
        volume[0] += 1e6 * r.removed[0];
        volume[1] += 1e6 * r.removed[1];
        energy_j += r.power * dt;
        let mean_power = energy_j / t;
        let total = volume[0] + volume[1];
        eff_sum += total / mean_power;
        let efficiency = if energy_j > 0.0 { total / energy_j } else { 0.0 };
        let balance =
            if total >= 100.0 { (volume[0] - volume[1]).abs() / (0.5 * total) } else { 0.0 };
        if total >= 100.0 {
            balance_sum += balance;
            balance_n += 1;
        }
        let step_x = (r.position[0] - last_x).abs();
        last_x = r.position[0];
        distance_m += step_x;
        moving += u64::from(step_x > MOVING_M_PER_S * dt);
        both += u64::from(r.removed.iter().all(|v| *v > 0.0));
        let drums = voltage * (r.currents[0] + r.currents[1]) * dt;
        let arms = voltage * (r.currents[2] + r.currents[3]) * dt;
        let wheels = r.wheel_power * dt;
        for (part, e) in
            parts.iter_mut().zip([drums, arms, wheels, r.power * dt - drums - arms - wheels])
        {
            *part += e;
        }
        for (series, h) in heights.iter_mut().zip(r.drum_heights) {
            series.push(100.0 * h);
        }
        if time_to_full.is_none() && r.fill.iter().all(|f| *f >= target) {
            time_to_full = Some(t);
        }
        if t + 1e-9 >= next_sample {
            next_sample += series_dt_s;
            series.time_s.push(t);
            series.front_height_cm.push(100.0 * r.drum_heights[0]);
            series.rear_height_cm.push(100.0 * r.drum_heights[1]);
            series.efficiency.push(efficiency);
            series.cumulative_cm3.push(total);
            series.balance_pct.push(100.0 * balance);
        }
    }
    let n = log.samples.len() as f64;
    let duration_s = n * dt;
    let mean_power_w = energy_j / duration_s;
    let moments = |h: &[f64]| {
        let mean = h.iter().sum::<f64>() / h.len() as f64;
        let var = h.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / h.len() as f64;
        (mean, var.sqrt())
    };
    let (mf, sf) = moments(&heights[0]);
    let (mr, sr) = moments(&heights[1]);
    let metrics = TrialMetrics {
        seed,
        policy: None,
        outcome,
        frames: log.samples.len() as u64,
        duration_s,
        volume_cm3: volume,
        charge_ah: energy_j / voltage / 3600.0,
        mean_power_w,
        energy_j,
        efficiency_cm3_per_j: if energy_j > 0.0 { (volume[0] + volume[1]) / energy_j } else { 0.0 },
        time_averaged_efficiency_cm3_per_w: eff_sum / n,
        balance_deviation_pct: if balance_n > 0 {
            100.0 * balance_sum / balance_n as f64
        } else {
            0.0
        },
        time_to_full_s: time_to_full,
        mean_drum_height_cm: [mf, mr],
        std_drum_height_cm: [sf, sr],
        distance_m,
        moving_share: moving as f64 / n,
        both_digging_share: both as f64 / n,
        energy_parts_j: parts,
    };
    Ok((metrics, series))
}

/// What drives a trial.
// One is built per trial and moved once: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
pub enum Controller<'a> {
    /// A policy over the task's observations (the learner, greedy).
    Policy(&'a mut dyn FnMut(&[f32]) -> Result<usize>),
    /// The auto-dig routine.
    AutoDig(AutoDig),
    /// The teleoperator model.
    Operator(Operator),
}

/// Runs one trial of the task from `seed` with `controller`, recording every frame to
/// `log_path`; returns how it ended. The episode is the env's, so that every method meets the
/// same starts, terminations and time limit.
pub fn run_trial(
    env: &mut Trench3d,
    seed: u64,
    mut controller: Controller<'_>,
    log_path: &Path,
) -> Result<Outcome3d> {
    let dt = env.config().sim.dt;
    let (mut obs, _) = env.reset(Some(seed))?;
    env.record_to(log_path, seed)?;
    loop {
        let step = match &mut controller {
            Controller::Policy(policy) => {
                let action = policy(&obs)?;
                env.step(&action)?
            }
            Controller::AutoDig(dig) => env.step_with(&mut |r| dig.command(r, dt))?,
            Controller::Operator(op) => env.step_with(&mut |r| op.command(r, dt))?,
        };
        if step.done() {
            break;
        }
        obs = step.obs;
    }
    env.finish_recording()?;
    Ok(env.outcome())
}

/// One method's trials.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MethodTrials {
    /// Each trial's metrics.
    pub trials: Vec<TrialMetrics>,
    /// Each trial's series.
    pub series: Vec<TrialSeries>,
}

/// The evaluation stage's result: every method's trials, in [`Method::ALL`] order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Evaluation3d {
    /// The learner's trials.
    pub learner: MethodTrials,
    /// Auto dig's.
    pub auto_dig: MethodTrials,
    /// The teleoperator model's.
    pub teleoperation: MethodTrials,
    /// Auto dig from the sweep's other starting setpoints.
    #[serde(default)]
    pub auto_dig_sweep: Vec<SweepPoint>,
}

impl Evaluation3d {
    /// The trials of `method`.
    pub fn of(&self, method: Method) -> &MethodTrials {
        match method {
            Method::Learner => &self.learner,
            Method::AutoDig => &self.auto_dig,
            Method::Teleoperation => &self.teleoperation,
        }
    }

    fn of_mut(&mut self, method: Method) -> &mut MethodTrials {
        match method {
            Method::Learner => &mut self.learner,
            Method::AutoDig => &mut self.auto_dig,
            Method::Teleoperation => &mut self.teleoperation,
        }
    }
}

/// A policy over the task's observations.
pub type Policy<'a> = Box<dyn FnMut(&[f32]) -> Result<usize> + 'a>;

/// The evaluation stage: every method's trials of `task`, each logged to
/// `dir/<method>-<seed>.mcap` and measured from the log read back. The learner's trial `i` is
/// driven by `policies[i % policies.len()]` (one per trained seed, so that the trials show the
/// seeds' spread).
pub fn evaluate(
    task: &Trench3dConfig,
    config: &EvaluationConfig,
    policies: &mut [Policy<'_>],
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<Evaluation3d> {
    config.validate()?;
    if policies.is_empty() && config.trials.learner > 0 {
        return Err(Error::InvalidConfig {
            field: "trials.learner".into(),
            reason: "learner trials need at least one policy".into(),
        });
    }
    let mut env = Trench3d::new(task.clone())?;
    let sweep = &config.auto_dig_sweep;
    let total: u64 = Method::ALL.iter().map(|m| config.trials.of(*m)).sum::<u64>()
        + sweep.trials * sweep.setpoints_a.len() as u64;
    let mut done = 0;
    let mut out = Evaluation3d::default();
    let limits = task.sim.robot.arm_limits;
    let mut measured = |env: &mut Trench3d, seed, controller: Controller<'_>, log: &Path| {
        let outcome = run_trial(env, seed, controller, log)?;
        let recorded = read_log_3d(&read_file(log)?)?.whole()?;
        done += 1;
        progress(Progress::new(done, total, "trials"));
        trial_metrics(&recorded, seed, outcome, task.fill_target_kg, config.series_dt_s)
    };
    let start_arms = |env: &mut Trench3d, seed| -> Result<[f64; 2]> {
        env.reset(Some(seed))?;
        Ok(env.readings().map_or([0.0; 2], |r| r.arms))
    };
    for method in Method::ALL {
        for i in 0..config.trials.of(method) {
            let seed = config.first_seed + i;
            let log = dir.join(format!("{}-{seed}.mcap", method.name()));
            let arms = start_arms(&mut env, seed)?;
            let policy = i as usize % policies.len().max(1);
            let controller = match method {
                Method::Learner => Controller::Policy(&mut *policies[policy]),
                Method::AutoDig => {
                    Controller::AutoDig(AutoDig::new(config.auto_dig.clone(), arms, limits)?)
                }
                Method::Teleoperation => Controller::Operator(Operator::new(
                    config.operator.clone(),
                    arms,
                    limits,
                    seed,
                )?),
            };
            let (mut metrics, series) = measured(&mut env, seed, controller, &log)?;
            metrics.policy = (method == Method::Learner).then_some(policy);
            let slot = out.of_mut(method);
            slot.trials.push(metrics);
            slot.series.push(series);
        }
    }
    for &setpoint_a in &sweep.setpoints_a {
        let settings = AutoDigConfig { current_setpoint_a: setpoint_a, ..config.auto_dig.clone() };
        let mut point = SweepPoint { setpoint_a, trials: Vec::new() };
        for i in 0..sweep.trials {
            let seed = config.first_seed + i;
            let log = dir.join(format!("auto_dig-at-{setpoint_a}A-{seed}.mcap"));
            let arms = start_arms(&mut env, seed)?;
            let controller = Controller::AutoDig(AutoDig::new(settings.clone(), arms, limits)?);
            point.trials.push(measured(&mut env, seed, controller, &log)?.0);
        }
        out.auto_dig_sweep.push(point);
    }
    Ok(out)
}
