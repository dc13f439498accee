//! egli-m545's training task (Sec. III-D): reach a random shovel position in the learned
//! simulator within 10 s, the agent at 10 Hz over the actuator model at 100 Hz.
//!
//! - Observations (Table III, 64): joint positions; velocities at t, t - 0.1, t - 0.2 s;
//!   setpoints at t - 0.1 ... t - 1.0 s; engine rpm; oil temperature; shovel position and
//!   velocity (2D); desired shovel position (2D). [`raw_observation`] builds them from a 100 Hz
//!   history, on the learned simulator and on the machine alike; [`ObsScaling`] maps them to
//!   the network's input with the dataset's statistics (ours: the paper does not say how it
//!   normalises).
//! - Actions: the four valve setpoints, clipped to [-1, 1].
//! - Reward eq. (2) ([`reward`]) with the curriculum factors of [`Curriculum`]; -1.0 and the end
//!   of the episode on a joint-limit violation, self-collision or ground collision (checked at
//!   every 100 Hz step).
//! - Uniform noise on observations and actions with the paper's amplitudes ([`NoiseConfig`]).
//!
//! [`M545Reach`] is one arm as an [`Env`]; copies of it that share their actuator model step
//! together through one batched model evaluation per 10 ms ([`Env::step_all`], which a
//! trainer with several envs calls); [`ReachBatch`] is such copies with automatic reset.

use std::sync::Arc;

use excavo_sim::hydraulic::actuator_data::Normalisation;
use excavo_sim::hydraulic::{ArmKinematics, GeometryConfig, M545Config, M545Sample};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::check_continuous;
use crate::tasks::m545_sim::{ActuatorModel, EndStops, SampleHistory, step_arms};
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

/// Observation components (Table III).
pub const OBS_DIM: usize = 4 + 12 + 40 + 2 + 2 + 2 + 2;
/// Setpoint lags in the observation (t - 0.1 ... t - 1.0 s).
pub const SETPOINT_LAGS: usize = 10;
/// 100 Hz samples per 0.1 s: the lag unit of the observation and the agent's period.
pub const LAG_SAMPLES: usize = 10;
/// The agent's period (s).
pub const AGENT_PERIOD_S: f64 = 0.1;
/// What the env reports as its name.
pub const NAME: &str = "M545Reach";

/// The noise of Sec. III-D: uniform, zero mean, these half-widths.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Joint positions (rad, rad, m, rad): 0.04, 0.05, 0.034, 0.08.
    pub joint_pos: [f64; 4],
    /// Joint velocities: 0.04.
    pub joint_vel: f64,
    /// Engine rpm: 50.
    pub rpm: f64,
    /// Shovel contact position (m): 0.02.
    pub shovel_pos: f64,
    /// Shovel contact velocity (m/s): 0.1.
    pub shovel_vel: f64,
    /// Valve setpoints (actions): 0.075.
    pub action: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            joint_pos: [0.04, 0.05, 0.034, 0.08],
            joint_vel: 0.04,
            rpm: 50.0,
            shovel_pos: 0.02,
            shovel_vel: 0.1,
            action: 0.075,
        }
    }
}

impl NoiseConfig {
    /// No noise (for evaluation).
    pub fn none() -> Self {
        Self {
            joint_pos: [0.0; 4],
            joint_vel: 0.0,
            rpm: 0.0,
            shovel_pos: 0.0,
            shovel_vel: 0.0,
            action: 0.0,
        }
    }

    /// Half-width per raw observation component (setpoint history, temperature and the goal
    /// get none: the paper names no noise for them).
    pub fn observation_half_widths(&self) -> [f64; OBS_DIM] {
        let mut w = [0.0; OBS_DIM];
        w[..4].copy_from_slice(&self.joint_pos);
        w[4..16].fill(self.joint_vel);
        w[56] = self.rpm;
        w[58..60].fill(self.shovel_pos);
        w[60..62].fill(self.shovel_vel);
        w
    }
}

/// The curriculum factors `k_c1` and `k_c2`: linear from 1 to `k_max` over `k1_iterations` and
/// `k2_iterations` TRPO iterations (the paper's 10, 200 and 400), constant after.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Curriculum {
    /// Final value of both factors.
    pub k_max: f64,
    /// Iterations over which `k_c1` grows.
    pub k1_iterations: u64,
    /// Iterations over which `k_c2` grows.
    pub k2_iterations: u64,
}

impl Default for Curriculum {
    fn default() -> Self {
        Self { k_max: 10.0, k1_iterations: 200, k2_iterations: 400 }
    }
}

impl Curriculum {
    /// `(k_c1, k_c2)` before iteration `iteration` (0-based).
    pub fn factors(&self, iteration: u64) -> (f64, f64) {
        let ramp = |n: u64| {
            let f = if n == 0 { 1.0 } else { (iteration as f64 / n as f64).min(1.0) };
            1.0 + (self.k_max - 1.0) * f
        };
        (ramp(self.k1_iterations), ramp(self.k2_iterations))
    }
}

/// Episodes whose goal moves (ours, beyond the paper: its policy saw fixed goals only and, on
/// moving references, "needs a certain offset to the commanded position in order to move").
///
/// A moving episode's goal starts at the start's contact position, holds there `hold_s`, then
/// travels the contact's path from the start configuration to a second allowed one, joints
/// interpolated linearly (so the path stays inside the joint limits; one that touches the
/// ground or the cabin is redrawn), timed by the circles' quintic so that its mean speed is
/// `mean_speed_m_s` and its peak 1.875 times that. The observation is unchanged: the policy
/// still sees the current goal only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MovingGoals {
    /// Share of episodes whose goal moves, in [0, 1] (0: the paper's fixed goals).
    pub share: f64,
    /// The goal's mean speed along its path (m/s, at most 1).
    pub mean_speed_m_s: f64,
    /// Seconds the goal holds at the start's contact position before it moves (at most the
    /// episode's length).
    pub hold_s: f64,
}

impl Default for MovingGoals {
    fn default() -> Self {
        Self { share: 0.0, mean_speed_m_s: 0.1, hold_s: 1.0 }
    }
}

impl MovingGoals {
    /// Checks the ranges; field names are relative (`share`, ...).
    pub fn validate(&self) -> Result<()> {
        let bad =
            |field: &str, reason: String| Err(Error::InvalidConfig { field: field.into(), reason });
        if !(0.0..=1.0).contains(&self.share) {
            return bad("share", format!("must be in [0, 1], got {}", self.share));
        }
        // The arm's contact reaches about 1.4 m/s at full valves.
        if !(self.mean_speed_m_s > 0.0 && self.mean_speed_m_s <= 1.0) {
            let v = self.mean_speed_m_s;
            return bad("mean_speed_m_s", format!("must be in (0, 1] m/s, got {v}"));
        }
        if !(0.0..=60.0).contains(&self.hold_s) {
            return bad("hold_s", format!("must be in [0, 60] s, got {}", self.hold_s));
        }
        Ok(())
    }
}

/// Samples along a moving goal's path (joint interpolation between its two configurations).
const GOAL_PATH_SAMPLES: usize = 33;

/// A moving goal: the contact's path between two configurations and its timing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalPath {
    /// Contact positions along the path (m).
    points: Vec<[f64; 2]>,
    /// Arc length from the first point to each (m).
    arc: Vec<f64>,
    /// Seconds held at the first point.
    hold_s: f64,
    /// Seconds from the first point to the last.
    travel_s: f64,
}

impl GoalPath {
    /// The contact's path from `q0` to `q1`, `None` when a sample along it is not allowed.
    fn between(
        kin: &ArmKinematics,
        q0: &[f64; 4],
        q1: &[f64; 4],
        moving: &MovingGoals,
    ) -> Option<Self> {
        let mut points: Vec<[f64; 2]> = Vec::with_capacity(GOAL_PATH_SAMPLES);
        let mut arc = Vec::with_capacity(GOAL_PATH_SAMPLES);
        let mut length = 0.0;
        for k in 0..GOAL_PATH_SAMPLES {
            let s = k as f64 / (GOAL_PATH_SAMPLES - 1) as f64;
            let q: [f64; 4] = std::array::from_fn(|j| q0[j] + s * (q1[j] - q0[j]));
            if kin.violation(&q).is_some() {
                return None;
            }
            let x = kin.shovel_position(&q);
            if let Some(p) = points.last() {
                length += (x[0] - p[0]).hypot(x[1] - p[1]);
            }
            points.push(x);
            arc.push(length);
        }
        Some(Self { points, arc, hold_s: moving.hold_s, travel_s: length / moving.mean_speed_m_s })
    }

    /// The goal `t` seconds after the episode's start.
    pub fn at(&self, t: f64) -> [f64; 2] {
        let length = self.length_m();
        if t <= self.hold_s || length <= 0.0 {
            return self.points[0];
        }
        let tau = ((t - self.hold_s) / self.travel_s).min(1.0);
        let a = excavo_sim::hydraulic::tracking::quintic(tau).0 * length;
        let k = self.arc.partition_point(|&x| x <= a).clamp(1, self.points.len() - 1);
        let (a0, a1) = (self.arc[k - 1], self.arc[k]);
        let w = if a1 > a0 { ((a - a0) / (a1 - a0)).clamp(0.0, 1.0) } else { 1.0 };
        let (p, q) = (self.points[k - 1], self.points[k]);
        [p[0] + w * (q[0] - p[0]), p[1] + w * (q[1] - p[1])]
    }

    /// The path's length (m).
    pub fn length_m(&self) -> f64 {
        self.arc.last().copied().unwrap_or(0.0)
    }
}

/// A moving goal from `q0` ([`MovingGoals`]): a second allowed configuration whose contact lies
/// within `max_goal_distance_m` of the start's, redrawn until the path between them is allowed.
pub fn sample_goal_path(
    config: &ReachConfig,
    kin: &ArmKinematics,
    q0: &[f64; 4],
    rng: &mut crate::ChaCha8Rng,
) -> Result<GoalPath> {
    let field = "reach.moving_goals";
    let x0 = kin.shovel_position(q0);
    for _ in 0..10_000 {
        let q1 = sample_allowed_joints(kin, config.start_margin, rng, field)?;
        let g = kin.shovel_position(&q1);
        if (g[0] - x0[0]).hypot(g[1] - x0[1]) > config.max_goal_distance_m {
            continue;
        }
        if let Some(path) = GoalPath::between(kin, q0, &q1, &config.moving_goals) {
            return Ok(path);
        }
    }
    Err(Error::InvalidConfig {
        field: field.into(),
        reason: "no allowed goal path found in 10,000 draws".into(),
    })
}

/// Reward eq. (2): `0.005 (0.5 + exp(-k1 |x* - x|)) - 0.0005 k2 |u| - 0.025 k2 |u - u_prev|`.
pub fn reward(
    goal: [f64; 2],
    contact: [f64; 2],
    u: &[f64; 4],
    u_prev: &[f64; 4],
    k: (f64, f64),
) -> f64 {
    let dist = (goal[0] - contact[0]).hypot(goal[1] - contact[1]);
    let norm = |v: [f64; 4]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let du = std::array::from_fn(|j| u[j] - u_prev[j]);
    0.005 * (0.5 + (-k.0 * dist).exp()) - 0.0005 * k.1 * norm(*u) - 0.025 * k.1 * norm(du)
}

/// The task's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReachConfig {
    /// Episode length (s): 10.
    pub episode_s: f64,
    /// Engine speeds drawn per episode, uniformly (the data's range).
    pub rpm_range: [f64; 2],
    /// Oil temperatures drawn per episode, uniformly (the data's range).
    pub oil_temp_range_c: [f64; 2],
    /// Start and goal configurations are drawn this share of each joint's range inside its
    /// limits (ours).
    pub start_margin: f64,
    /// Goals are at most this far from the start (m; ours: the paper says "a valid random goal").
    pub max_goal_distance_m: f64,
    /// Observation and action noise.
    pub noise: NoiseConfig,
    /// The reward's curriculum.
    pub curriculum: Curriculum,
    /// Weight of eq. (2)'s two penalty terms (1: the paper's reward; 0: the goal term alone,
    /// an ablation).
    pub penalty_weight: f64,
    /// Whether the reward charges the change of the action, eq. (2)'s `r^r` (`true`, the
    /// paper's). `false` drops it from the reward, for a trainer that charges the change of its
    /// mean action in the policy step instead (TRPO's `smoothness_weight`): the reward's term
    /// charges the exploration noise too.
    pub change_in_reward: bool,
    /// Episodes whose goal moves (ours; none by default, as the paper's).
    pub moving_goals: MovingGoals,
    /// The arm the controller believes it has (the nominal M545's).
    pub geometry: GeometryConfig,
}

impl Default for ReachConfig {
    fn default() -> Self {
        Self {
            episode_s: 10.0,
            rpm_range: [1700.0, 1800.0],
            oil_temp_range_c: [40.0, 60.0],
            start_margin: 0.1,
            max_goal_distance_m: 2.0,
            noise: NoiseConfig::default(),
            curriculum: Curriculum::default(),
            penalty_weight: 1.0,
            change_in_reward: true,
            moving_goals: MovingGoals::default(),
            geometry: M545Config::default().geometry,
        }
    }
}

impl ReachConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |field: &str, reason: String| Err(Error::InvalidConfig { field: field.into(), reason });
        self.geometry.validate()?;
        if !(self.episode_s.is_finite() && self.episode_s >= 0.1) {
            return bad("episode_s", format!("must be >= 0.1, got {}", self.episode_s));
        }
        for (field, r) in
            [("rpm_range", self.rpm_range), ("oil_temp_range_c", self.oil_temp_range_c)]
        {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]) {
                return bad(field, format!("needs finite low <= high, got {r:?}"));
            }
        }
        if self.rpm_range[0] <= 0.0 {
            return bad(
                "rpm_range",
                format!("engine speeds must be > 0, got {:?}", self.rpm_range),
            );
        }
        if !(0.0..0.5).contains(&self.start_margin) {
            return bad("start_margin", format!("must be in [0, 0.5), got {}", self.start_margin));
        }
        if !(self.max_goal_distance_m.is_finite() && self.max_goal_distance_m > 0.0) {
            return bad(
                "max_goal_distance_m",
                format!("must be > 0, got {}", self.max_goal_distance_m),
            );
        }
        let n = &self.noise;
        let widths = n.observation_half_widths();
        if widths.iter().chain([&n.action]).any(|w| !(w.is_finite() && *w >= 0.0)) {
            return bad("noise", "half-widths must be finite and >= 0".into());
        }
        if !(self.penalty_weight.is_finite() && self.penalty_weight >= 0.0) {
            return bad("penalty_weight", format!("must be >= 0, got {}", self.penalty_weight));
        }
        if !(self.curriculum.k_max.is_finite() && self.curriculum.k_max >= 1.0) {
            return bad("curriculum.k_max", format!("must be >= 1, got {}", self.curriculum.k_max));
        }
        let m = &self.moving_goals;
        m.validate().map_err(|e| e.prefixed("moving_goals."))?;
        if m.hold_s > self.episode_s {
            let h = m.hold_s;
            return bad("moving_goals.hold_s", format!("must be at most episode_s, got {h}"));
        }
        Ok(())
    }

    /// Agent steps per episode.
    pub fn episode_steps(&self) -> u64 {
        (self.episode_s * 10.0).round() as u64
    }
}

/// Table III's observation (raw units) at the last sample of `history` (at least 101 samples at
/// 100 Hz), with the shovel position and velocity from `kinematics` and the goal `goal`. The
/// setpoint at t - 0.1k s is the mean command over that 0.1 s interval: the held command at
/// the training's 10 Hz, every command of it at the deployment's 100 Hz (ours: the paper does
/// not say how its 100 Hz deployment builds the 0.1 s history).
pub fn raw_observation(
    history: &[M545Sample],
    kinematics: &ArmKinematics,
    goal: [f64; 2],
) -> [f64; OBS_DIM] {
    let n = history.len();
    let now = &history[n - 1];
    let mut o = [0.0; OBS_DIM];
    o[..4].copy_from_slice(&now.joint_pos);
    for lag in 0..3 {
        let s = &history[n - 1 - lag * LAG_SAMPLES];
        o[4 + 4 * lag..8 + 4 * lag].copy_from_slice(&s.joint_vel);
    }
    // Each setpoint lag is the mean over its 0.1 s interval: at the training's 10 Hz the held
    // command itself (exactly: the deviations from the first sum to 0), at the deployment's
    // 100 Hz every command of the interval rather than the one 10k samples back, which alone
    // would split the policy into ten interleaved 10 Hz loops that dither against each other.
    for lag in 1..=SETPOINT_LAGS {
        let end = n - 1 - (lag - 1) * LAG_SAMPLES;
        let window = &history[end - LAG_SAMPLES..end];
        let first = window[0].valve_cmd;
        for j in 0..4 {
            let deviation: f64 = window.iter().map(|s| s.valve_cmd[j] - first[j]).sum();
            o[16 + 4 * (lag - 1) + j] = first[j] + deviation / LAG_SAMPLES as f64;
        }
    }
    o[56] = now.engine_rpm;
    o[57] = now.oil_temp_c;
    let q = now.joint_pos;
    let x = kinematics.shovel_position(&q);
    let j = kinematics.jacobian(&q);
    let dx = [0, 1].map(|r| (0..4).map(|c| j[r][c] * now.joint_vel[c]).sum::<f64>());
    o[58..60].copy_from_slice(&x);
    o[60..62].copy_from_slice(&dx);
    o[62..64].copy_from_slice(&goal);
    o
}

/// How raw observations become the network's input: `(raw - mean) / std` per component.
///
/// The paper normalises the actuator model's inputs and does not say what it does for the
/// policy's; ours takes each Table III component's statistics from the dataset through the
/// actuator model's input normalisation (joint positions, velocities, setpoints, rpm and
/// temperature are Table I columns), fixed scales for the shovel and goal (centre (4.5, 0) m,
/// 1.5 m; velocities 0.2 m/s), and never divides by less than the component's noise amplitude,
/// so that the training noise stays within one unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsScaling {
    /// Per-component offsets.
    pub mean: Vec<f32>,
    /// Per-component scales.
    pub std: Vec<f32>,
}

impl ObsScaling {
    /// The scaling of a model trained on data with input statistics `inputs` (Table I layout).
    pub fn from_inputs(inputs: &Normalisation, noise: &NoiseConfig) -> Result<Self> {
        use excavo_sim::hydraulic::actuator_data::{FEATURES, VELOCITY_LAGS};
        if inputs.mean.len() != FEATURES {
            return Err(Error::InvalidConfig {
                field: "obs_scaling".into(),
                reason: format!("needs Table I's {FEATURES} statistics, got {}", inputs.mean.len()),
            });
        }
        let velocity = 4;
        let setpoint = 4 + 4 * VELOCITY_LAGS;
        // (Table III component, Table I column) pairs.
        let mut column = [usize::MAX; OBS_DIM];
        for j in 0..4 {
            column[j] = j;
            for lag in 0..3 {
                column[4 + 4 * lag + j] = velocity + j;
            }
            for lag in 0..SETPOINT_LAGS {
                column[16 + 4 * lag + j] = setpoint + j;
            }
        }
        column[56] = FEATURES - 2;
        column[57] = FEATURES - 1;
        let floor = noise.observation_half_widths();
        let mut mean = vec![0.0f32; OBS_DIM];
        let mut std = vec![1.0f32; OBS_DIM];
        for k in 0..OBS_DIM {
            let (m, sd) = match (k, column[k]) {
                (_, c) if c != usize::MAX => (f64::from(inputs.mean[c]), f64::from(inputs.std[c])),
                (58 | 62, _) => (4.5, 1.5),
                (59 | 63, _) => (0.0, 1.5),
                _ => (0.0, 0.2),
            };
            mean[k] = m as f32;
            std[k] = sd.max(floor[k]).max(1e-6) as f32;
        }
        Ok(Self { mean, std })
    }

    /// The network's input for `raw`.
    pub fn apply(&self, raw: &[f64; OBS_DIM], out: &mut [f32]) {
        for (k, (o, r)) in out.iter_mut().zip(raw).enumerate() {
            *o = ((r - f64::from(self.mean[k])) / f64::from(self.std[k])) as f32;
        }
    }
}

/// A configuration drawn uniformly inside each joint's limits shrunk by `margin` of its range on
/// each side that violates nothing (no limit, self- or ground collision): the reaching task's
/// starts and goals. `field` names the setting to blame when 10,000 draws find none.
pub fn sample_allowed_joints(
    kin: &ArmKinematics,
    margin: f64,
    rng: &mut crate::ChaCha8Rng,
    field: &str,
) -> Result<[f64; 4]> {
    let g = kin.geometry();
    for _ in 0..10_000 {
        let q: [f64; 4] = std::array::from_fn(|j| {
            let m = margin * (g.joint_max[j] - g.joint_min[j]);
            rng.random_range(g.joint_min[j] + m..=g.joint_max[j] - m)
        });
        if kin.violation(&q).is_none() {
            return Ok(q);
        }
    }
    Err(Error::InvalidConfig {
        field: field.into(),
        reason: "no allowed configuration found in 10,000 draws".into(),
    })
}

/// An episode's engine speed and oil temperature, drawn uniformly from the config's ranges.
pub fn sample_conditions(config: &ReachConfig, rng: &mut crate::ChaCha8Rng) -> (f64, f64) {
    let rpm = rng.random_range(config.rpm_range[0]..=config.rpm_range[1]);
    let temp = rng.random_range(config.oil_temp_range_c[0]..=config.oil_temp_range_c[1]);
    (rpm, temp)
}

/// An episode's start configuration and goal: both allowed configurations
/// ([`sample_allowed_joints`]), the goal the contact position of the second, redrawn until it
/// lies within `max_goal_distance_m` of the start's.
pub fn sample_start_and_goal(
    config: &ReachConfig,
    kin: &ArmKinematics,
    rng: &mut crate::ChaCha8Rng,
) -> Result<([f64; 4], [f64; 2])> {
    let field = "reach.start_margin";
    let q0 = sample_allowed_joints(kin, config.start_margin, rng, field)?;
    let x0 = kin.shovel_position(&q0);
    loop {
        let g = kin.shovel_position(&sample_allowed_joints(kin, config.start_margin, rng, field)?);
        if (g[0] - x0[0]).hypot(g[1] - x0[1]) <= config.max_goal_distance_m {
            return Ok((q0, g));
        }
    }
}

/// One episode's state, apart from the model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct ReachState {
    history: SampleHistory,
    goal: [f64; 2],
    /// The goal's path in a moving episode ([`MovingGoals`]).
    #[serde(default)]
    goal_path: Option<GoalPath>,
    prev_action: [f64; 4],
    /// The action being applied (agent's, clipped).
    action: [f64; 4],
    elapsed: u64,
    terminated: bool,
    rng: SerdeRng,
}

impl ReachState {
    fn new(seed: u64) -> Self {
        Self {
            history: SampleHistory::at_rest([0.0; 4], 1800.0, 50.0),
            goal: [0.0; 2],
            goal_path: None,
            prev_action: [0.0; 4],
            action: [0.0; 4],
            elapsed: 0,
            terminated: false,
            rng: SerdeRng::from_seed(seed),
        }
    }

    fn reset(&mut self, config: &ReachConfig, kin: &ArmKinematics) -> Result<()> {
        let (rpm, temp) = sample_conditions(config, &mut self.rng.0);
        let (q0, goal) = sample_start_and_goal(config, kin, &mut self.rng.0)?;
        self.history = SampleHistory::at_rest(q0, rpm, temp);
        self.goal = goal;
        // No draw at share 0, so that fixed-goal runs draw what they drew before moving goals.
        let share = config.moving_goals.share;
        self.goal_path = if share > 0.0 && self.rng.0.random_bool(share) {
            Some(sample_goal_path(config, kin, &q0, &mut self.rng.0)?)
        } else {
            None
        };
        if let Some(path) = &self.goal_path {
            self.goal = path.at(0.0);
        }
        self.prev_action = [0.0; 4];
        self.action = [0.0; 4];
        self.elapsed = 0;
        self.terminated = false;
        Ok(())
    }

    fn observe(
        &mut self,
        config: &ReachConfig,
        kin: &ArmKinematics,
        scaling: &ObsScaling,
    ) -> Vec<f32> {
        let mut raw = raw_observation(self.history.samples(), kin, self.goal);
        for (r, w) in raw.iter_mut().zip(config.noise.observation_half_widths()) {
            if w > 0.0 {
                *r += self.rng.0.random_range(-w..=w);
            }
        }
        let mut out = vec![0.0; OBS_DIM];
        scaling.apply(&raw, &mut out);
        out
    }

    /// Takes the agent's action: clipped, noise added, applied from now.
    fn begin(&mut self, config: &ReachConfig, action: &[f32]) -> Result<()> {
        check_continuous(NAME, action, 4)?;
        self.prev_action = self.action;
        self.action = std::array::from_fn(|j| f64::from(action[j]).clamp(-1.0, 1.0));
        let w = config.noise.action;
        let applied = self.action.map(|a| {
            let noise = if w > 0.0 { self.rng.0.random_range(-w..=w) } else { 0.0 };
            (a + noise).clamp(-1.0, 1.0)
        });
        self.history.command(applied);
        Ok(())
    }

    fn check(&mut self, kin: &ArmKinematics) {
        if kin.violation(&self.history.now().joint_pos).is_some() {
            self.terminated = true;
        }
    }

    fn finish(
        &mut self,
        config: &ReachConfig,
        kin: &ArmKinematics,
        scaling: &ObsScaling,
        k: (f64, f64),
    ) -> Step {
        self.elapsed += 1;
        if let Some(path) = &self.goal_path {
            self.goal = path.at(self.elapsed as f64 * AGENT_PERIOD_S);
        }
        let contact = kin.shovel_position(&self.history.now().joint_pos);
        let r = if self.terminated {
            -1.0
        } else {
            // Without the change term the previous action is the action itself.
            let prev = if config.change_in_reward { &self.prev_action } else { &self.action };
            reward(self.goal, contact, &self.action, prev, (k.0, k.1 * config.penalty_weight))
        };
        let mut info = Info::new();
        info.insert("distance_m", (self.goal[0] - contact[0]).hypot(self.goal[1] - contact[1]));
        Step {
            obs: self.observe(config, kin, scaling),
            reward: r,
            terminated: self.terminated,
            truncated: !self.terminated && self.elapsed >= config.episode_steps(),
            info,
        }
    }
}

/// What one arm and a batch both derive from the config and the model: the checked config's
/// kinematics and the observation scaling.
fn prepare(config: &ReachConfig, model: &ActuatorModel) -> Result<(ArmKinematics, ObsScaling)> {
    config.validate()?;
    let scaling = ObsScaling::from_inputs(model.input_statistics(), &config.noise)?;
    Ok((ArmKinematics::new(config.geometry.clone()), scaling))
}

/// One arm reaching in the learned simulator.
///
/// Clones share the actuator model (and step together through [`Env::step_all`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct M545Reach {
    config: ReachConfig,
    model: Arc<ActuatorModel>,
    kinematics: ArmKinematics,
    scaling: ObsScaling,
    state: ReachState,
    factors: (f64, f64),
    #[serde(skip)]
    features: Vec<f32>,
}

impl M545Reach {
    /// The task over `model` (an [`ActuatorModel`], or an `Arc` of one to share it); `seed`
    /// seeds its draws until a reset gives another.
    pub fn new(
        config: ReachConfig,
        model: impl Into<Arc<ActuatorModel>>,
        seed: u64,
    ) -> Result<Self> {
        let model = model.into();
        let (kinematics, scaling) = prepare(&config, &model)?;
        Ok(Self {
            config,
            model,
            kinematics,
            scaling,
            state: ReachState::new(seed),
            factors: (1.0, 1.0),
            features: Vec::new(),
        })
    }

    /// Sets the curriculum to iteration `iteration`'s factors.
    pub fn set_iteration(&mut self, iteration: u64) {
        self.factors = self.config.curriculum.factors(iteration);
    }

    /// The curriculum factors in use.
    pub fn factors(&self) -> (f64, f64) {
        self.factors
    }

    /// The goal of the episode.
    pub fn goal(&self) -> [f64; 2] {
        self.state.goal
    }

    /// The current shovel contact position.
    pub fn contact(&self) -> [f64; 2] {
        self.kinematics.shovel_position(&self.state.history.now().joint_pos)
    }

    /// The task's settings.
    pub fn config(&self) -> &ReachConfig {
        &self.config
    }

    /// The observation scaling the policy sees through.
    pub fn scaling(&self) -> &ObsScaling {
        &self.scaling
    }

    /// The task seen through `scaling` instead of its own (a noise-free evaluation of a policy
    /// trained with noise keeps the training's scaling).
    pub fn with_scaling(mut self, scaling: ObsScaling) -> Result<Self> {
        if scaling.mean.len() != OBS_DIM || scaling.std.len() != OBS_DIM {
            return Err(Error::InvalidConfig {
                field: "obs_scaling".into(),
                reason: format!("needs {OBS_DIM} components, got {}", scaling.mean.len()),
            });
        }
        self.scaling = scaling;
        Ok(self)
    }

    /// Makes every env of `envs` hold the first's model, refusing envs over another model or
    /// another arm (a copy equal in value, as a resumed checkpoint's are, is shared from then
    /// on).
    fn share_model(envs: &mut [Self]) -> Result<Arc<ActuatorModel>> {
        let model = Arc::clone(&envs[0].model);
        let geometry = envs[0].config.geometry.clone();
        for env in &mut envs[1..] {
            if env.config.geometry != geometry {
                return Err(Error::InvalidConfig {
                    field: "step_all".into(),
                    reason: "the envs stepped together have different arms (end stops)".into(),
                });
            }
            if !Arc::ptr_eq(&env.model, &model) {
                if *env.model != *model {
                    return Err(Error::InvalidConfig {
                        field: "step_all".into(),
                        reason: "the envs stepped together have different actuator models".into(),
                    });
                }
                env.model = Arc::clone(&model);
            }
        }
        Ok(model)
    }
}

impl Env for M545Reach {
    type Action = [f32];

    fn name(&self) -> &'static str {
        NAME
    }

    fn observation_space(&self) -> Space {
        Space::Box { low: vec![f32::NEG_INFINITY; OBS_DIM], high: vec![f32::INFINITY; OBS_DIM] }
    }

    fn action_space(&self) -> Space {
        Space::Box { low: vec![-1.0; 4], high: vec![1.0; 4] }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(s) = seed {
            self.state.rng = SerdeRng::from_seed(s);
        }
        self.state.reset(&self.config, &self.kinematics)?;
        Ok((self.state.observe(&self.config, &self.kinematics, &self.scaling), Info::new()))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        let mut steps = Self::step_all(std::slice::from_mut(self), &[action])?;
        Ok(steps.remove(0))
    }

    fn max_episode_steps(&self) -> Option<u64> {
        Some(self.config.episode_steps())
    }

    fn check_restored(&self) -> std::result::Result<(), String> {
        self.config.validate().map_err(|e| e.to_string())?;
        let limit = self.config.episode_steps();
        if self.state.elapsed > limit {
            return Err(format!(
                "{NAME}: {} steps into an episode of at most {limit}",
                self.state.elapsed
            ));
        }
        Ok(())
    }

    /// One batched model evaluation per 10 ms for every arm still in its episode.
    fn step_all(envs: &mut [Self], actions: &[&[f32]]) -> Result<Vec<Step>> {
        crate::env::check_counts(envs, actions.len())?;
        if envs.is_empty() {
            return Ok(Vec::new());
        }
        let model = Self::share_model(envs)?;
        for (env, action) in envs.iter_mut().zip(actions) {
            env.state.begin(&env.config, action)?;
        }
        let mut features = std::mem::take(&mut envs[0].features);
        let stops = EndStops::of(&envs[0].config.geometry);
        for _ in 0..LAG_SAMPLES {
            let mut live: Vec<&mut SampleHistory> = envs
                .iter_mut()
                .filter(|e| !e.state.terminated)
                .map(|e| &mut e.state.history)
                .collect();
            if live.is_empty() {
                break;
            }
            step_arms(&model, &stops, &mut live, &mut features)?;
            for env in envs.iter_mut().filter(|e| !e.state.terminated) {
                env.state.check(&env.kinematics);
            }
        }
        envs[0].features = features;
        Ok(envs
            .iter_mut()
            .map(|e| e.state.finish(&e.config, &e.kinematics, &e.scaling, e.factors))
            .collect())
    }
}

/// Many arms reaching together ([`Env::step_all`] over copies of one [`M545Reach`]); a
/// finished arm is reset at once (its step reports the end).
#[derive(Clone, Debug)]
pub struct ReachBatch {
    arms: Vec<M545Reach>,
}

impl ReachBatch {
    /// `n` arms; arm `i` draws from seed `seed + i`.
    pub fn new(config: ReachConfig, model: ActuatorModel, n: usize, seed: u64) -> Result<Self> {
        let first = M545Reach::new(config, model, seed)?;
        let mut arms = vec![first; n];
        for (i, arm) in arms.iter_mut().enumerate() {
            arm.reset(Some(seed.wrapping_add(i as u64)))?;
        }
        Ok(Self { arms })
    }

    /// The arms' observations.
    pub fn observe(&mut self) -> Vec<Vec<f32>> {
        self.arms
            .iter_mut()
            .map(|a| a.state.observe(&a.config, &a.kinematics, &a.scaling))
            .collect()
    }

    /// Steps arm `i` with `actions[i]`.
    pub fn step(&mut self, actions: &[Vec<f32>]) -> Result<Vec<Step>> {
        let actions: Vec<&[f32]> = actions.iter().map(Vec::as_slice).collect();
        let steps = M545Reach::step_all(&mut self.arms, &actions)?;
        for (arm, step) in self.arms.iter_mut().zip(&steps) {
            if step.done() {
                arm.reset(None)?;
            }
        }
        Ok(steps)
    }

    /// Number of arms.
    pub fn len(&self) -> usize {
        self.arms.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.arms.is_empty()
    }
}
