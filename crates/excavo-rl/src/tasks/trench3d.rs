//! cloud-rassor's 3D trenching task (Sec. V) on [`Rassor3d`]: fill both drum pairs to a set
//! level inside a prescribed dig site, without leaving it or tipping the chassis.
//!
//! - Observation (Sec. V-D): the digitised position `p_d` of eq. (11) in `0..20`, the front and
//!   rear drum heights above the surface (pseudo time-of-flight, in cm, clipped to
//!   `height_clip_m`), and the dig count `c_i` of the current segment in `0..=100`.
//! - The seven actions of Sec. V-C ([`Action3d`]): idle, drive forward or backward for one
//!   step, raise or lower one arm by one increment; the drums always turn (5 rad/s).
//! - Rewards of Table 1 ([`Rewards3d`]), summed when several apply in one step: null 0; dig
//!   `1 - 0.0001 c_i` when the dig-volume perception detects a capture (then `c_i` grows by
//!   one, up to 100); out of bounds -1; excessive angle -1; full drums +1. By default
//!   ([`CaptureRule::PerStep`]) a step captures, as Table 1 reads ("each time RASSOR detected
//!   that it had captured material"), when it takes at least the perception's threshold: one
//!   reward per step at most, so that the return grows with the number of steps that dig, not
//!   with the volume of any one of them. The threshold (250 cm³ per 0.2 s step) is above what
//!   one drum pair's scoops hold in a step, so that a capture takes both pairs, and an episode
//!   that captures at every step fills in about 213 steps, the paper's 189,000 / 963 = 196.
//!   [`CaptureRule::PerVolume`] counts a capture per quantum of volume instead (the earlier
//!   reading, kept for the ablation).
//! - The episode terminates on full drums, out of bounds, or a chassis tilt above 20 deg
//!   against gravity, checked after every physics frame (the step ends there); it is truncated
//!   after `max_steps` steps.
//!
//! One step is `frames_per_step` physics frames. An episode starts from the robot dropped and
//! settled at the start of the site (the paper's "the episode does not begin until contact is
//! reached"); its seed draws the start position and arm angles within small jitters, so that
//! trials differ as the paper's did (its Unity physics was not deterministic).
//!
//! The env serialises as its config, generator and the actions of the episode in progress, and
//! deserialises by replaying them (the simulator is deterministic), so that training checkpoints
//! resume bit-identically without a serialisable physics world.

use std::path::Path;

use excavo_sim::regolith::{
    Command3d, Config3d, Rassor3d, Rassor3dLogWriter, Readings3d, Sample3d, SimRecord3d,
    TerrainConfig3d,
};
use rand::RngExt;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::env::check_discrete;
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

const NAME: &str = "RassorTrench3d";

/// The seven actions, in index order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Action3d {
    /// Remain idle (the drums keep turning).
    Idle,
    /// Drive forward for one step.
    Forward,
    /// Drive backward for one step.
    Backward,
    /// Raise the front arm one increment.
    RaiseFront,
    /// Lower the front arm one increment.
    LowerFront,
    /// Raise the rear arm one increment.
    RaiseRear,
    /// Lower the rear arm one increment.
    LowerRear,
}

impl Action3d {
    /// All seven, in index order (the env's `Discrete(7)`).
    pub const ALL: [Action3d; 7] = [
        Self::Idle,
        Self::Forward,
        Self::Backward,
        Self::RaiseFront,
        Self::LowerFront,
        Self::RaiseRear,
        Self::LowerRear,
    ];
}

/// When the dig-volume perception counts a capture (one dig reward, one count of `c_i`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum CaptureRule {
    /// A step that takes at least `threshold_cm3` captures once (the default: 250 cm^3).
    PerStep {
        /// Regolith a step must take to count (cm^3).
        threshold_cm3: f64,
    },
    /// Every `quantum_cm3` taken captures once, the rest carried over to the next step.
    PerVolume {
        /// Regolith per capture (cm^3).
        quantum_cm3: f64,
    },
}

impl CaptureRule {
    /// Its volume: the threshold or the quantum (cm^3).
    pub fn volume_cm3(&self) -> f64 {
        match *self {
            Self::PerStep { threshold_cm3 } => threshold_cm3,
            Self::PerVolume { quantum_cm3 } => quantum_cm3,
        }
    }

    /// The captures of a step that took `taken_cm3`, with `carried_cm3` left from earlier
    /// steps (updated; only [`CaptureRule::PerVolume`] carries).
    pub fn captures(&self, taken_cm3: f64, carried_cm3: &mut f64) -> u64 {
        match *self {
            Self::PerStep { threshold_cm3 } => u64::from(taken_cm3 >= threshold_cm3),
            Self::PerVolume { quantum_cm3 } => {
                *carried_cm3 += taken_cm3;
                let n = (*carried_cm3 / quantum_cm3).floor();
                *carried_cm3 -= n * quantum_cm3;
                n as u64
            }
        }
    }
}

/// Table 1's reward values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rewards3d {
    /// A step with nothing else: 0.
    pub null: f64,
    /// A step that captured regolith, before the decay: 1.
    pub dig: f64,
    /// Decay of the dig reward per count of the segment: 0.0001.
    pub dig_decay: f64,
    /// Leaving the dig site: -1.
    pub out_of_bounds: f64,
    /// Tilting past the limit: -1.
    pub excessive_angle: f64,
    /// Both drum pairs at the fill level: 1.
    pub full_drums: f64,
}

impl Default for Rewards3d {
    fn default() -> Self {
        Self {
            null: 0.0,
            dig: 1.0,
            dig_decay: 0.0001,
            out_of_bounds: -1.0,
            excessive_angle: -1.0,
            full_drums: 1.0,
        }
    }
}

/// The task's settings. The paper's where it gives them, ours (docs/papers.md) otherwise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Trench3dConfig {
    /// The simulator: excavo's, with the dig site kept flat as the paper's (Sec. IV-A) and the
    /// robot starting 0.625 m inside it (x = 2.125 m in [1.5, 6.5]).
    pub sim: Config3d,
    /// Drum speed (rad/s): 5, the paper's.
    pub drum_speed: f64,
    /// Physics frames per env step: 12 (0.2 s at 60 Hz; ours).
    pub frames_per_step: usize,
    /// Time the robot settles on the ground before an episode begins (s): 1.
    pub settle_s: f64,
    /// Arm increment of a raise or lower action (rad): 0.04 (ours).
    pub arm_step: f64,
    /// A lower action moves the arm no further than brings its drum's tooth tips the scoop
    /// depth below the surface, so that the drum body does not meet the soil: true. The paper's
    /// rate limit (Sec. IV-D: "if the angle of the drum with respect to the ground is known,
    /// then the angular rate the motors can send to the arms can be limited to avoid collisions
    /// that would cause the drums to get stuck"), on the learner's actions only: auto dig and
    /// the operator command the arms themselves.
    pub arm_limit_at_scoops: bool,
    /// Wheel speed during a drive step (rad/s): 0.5, i.e. 0.1 m/s (ours).
    pub drive_speed: f64,
    /// Regolith in each drum pair at which the drums count as full (kg): 40, RASSOR's capacity
    /// (the paper's "predetermined level" is not given).
    pub fill_target_kg: f64,
    /// Segments the dig site is split into (eq. 11): 20.
    pub segments: usize,
    /// Largest dig count of a segment: 100.
    pub max_dig_count: u32,
    /// When a capture is counted: per step that takes at least 250 cm^3 (ours: the paper does not
    /// give its perception's threshold; see the module's documentation).
    pub capture: CaptureRule,
    /// Tilt against gravity that ends an episode (deg): 20.
    pub max_tilt_deg: f64,
    /// Steps after which an episode is truncated: 1,000 (ours).
    pub max_steps: u64,
    /// Half-width of the uniform start-position jitter along x (m): 0.05 (ours).
    pub start_jitter_m: f64,
    /// Half-width of the uniform start-arm jitter (rad): 0.02 (ours).
    pub arm_jitter: f64,
    /// Drum heights beyond this are reported at it (m): 0.5.
    pub height_clip_m: f64,
    /// Factors the four observation components are multiplied by before the policy sees them
    /// (segment, front and rear height in cm, dig count): all 1, the raw values. The paper
    /// gives the components, not their scale; a network fits inputs of order one more
    /// evenly than a count up to 100 beside heights of a few centimetres.
    pub observation_scale: [f64; 4],
    /// Table 1.
    pub rewards: Rewards3d,
}

impl Default for Trench3dConfig {
    fn default() -> Self {
        let sim = Config3d {
            terrain: TerrainConfig3d { amplitude: 0.0, ..TerrainConfig3d::default() },
            // The middle of segment 2, so that the start jitter stays in one segment.
            start: [2.125, 2.0],
            ..Config3d::default()
        };
        Self {
            sim,
            drum_speed: 5.0,
            frames_per_step: 12,
            settle_s: 1.0,
            arm_step: 0.04,
            arm_limit_at_scoops: true,
            drive_speed: 0.5,
            fill_target_kg: 40.0,
            segments: 20,
            max_dig_count: 100,
            capture: CaptureRule::PerStep { threshold_cm3: 250.0 },
            max_tilt_deg: 20.0,
            max_steps: 1000,
            start_jitter_m: 0.05,
            arm_jitter: 0.02,
            height_clip_m: 0.5,
            observation_scale: [1.0; 4],
            rewards: Rewards3d::default(),
        }
    }
}

fn invalid(field: &str, reason: impl Into<String>) -> Error {
    Error::InvalidConfig { field: format!("trench3d.{field}"), reason: reason.into() }
}

impl Trench3dConfig {
    /// Checks every value, naming the field at fault.
    pub fn validate(&self) -> Result<()> {
        self.sim.validate()?;
        let positive = [
            ("drum_speed", self.drum_speed),
            ("arm_step", self.arm_step),
            ("fill_target_kg", self.fill_target_kg),
            ("max_tilt_deg", self.max_tilt_deg),
            ("height_clip_m", self.height_clip_m),
            ("capture", self.capture.volume_cm3()),
            ("observation_scale[0]", self.observation_scale[0]),
            ("observation_scale[1]", self.observation_scale[1]),
            ("observation_scale[2]", self.observation_scale[2]),
            ("observation_scale[3]", self.observation_scale[3]),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(field, format!("must be finite and > 0, got {v}")));
            }
        }
        let non_negative = [
            ("settle_s", self.settle_s),
            ("start_jitter_m", self.start_jitter_m),
            ("arm_jitter", self.arm_jitter),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(field, format!("must be finite and >= 0, got {v}")));
            }
        }
        if !self.drive_speed.is_finite() {
            return Err(invalid("drive_speed", "must be finite"));
        }
        let capacity = self.sim.robot.arm_capacity();
        if self.fill_target_kg > capacity {
            return Err(invalid(
                "fill_target_kg",
                format!("{} kg exceeds the drums' {capacity} kg per arm", self.fill_target_kg),
            ));
        }
        if !(1..=10_000).contains(&self.frames_per_step) {
            return Err(invalid("frames_per_step", "must be in 1..=10000"));
        }
        if !(1..=1000).contains(&self.segments) {
            return Err(invalid("segments", "must be in 1..=1000"));
        }
        if self.max_dig_count == 0 {
            return Err(invalid(
                "max_dig_count",
                "must be >= 1 (the observation's last component)",
            ));
        }
        if self.max_steps == 0 || self.max_steps > 1_000_000 {
            return Err(invalid("max_steps", "must be in 1..=1000000"));
        }
        if self.max_tilt_deg >= 180.0 {
            return Err(invalid("max_tilt_deg", "must be below 180"));
        }
        let [lo, hi] = self.sim.dig_site;
        let x = self.sim.start[0];
        if x - self.start_jitter_m < lo || x + self.start_jitter_m > hi {
            return Err(invalid(
                "sim.start",
                "the start (with its jitter) must lie in the dig site",
            ));
        }
        let r = &self.rewards;
        let rewards =
            [r.null, r.dig, r.dig_decay, r.out_of_bounds, r.excessive_angle, r.full_drums];
        if rewards.iter().any(|v| !v.is_finite()) {
            return Err(invalid("rewards", "must be finite"));
        }
        Ok(())
    }

    /// The physics time of one env step (s).
    pub fn step_s(&self) -> f64 {
        self.frames_per_step as f64 * self.sim.dt
    }
}

/// Eq. (11): the segment `p_d` of position `p_w` in a dig site `[lo, hi]` split into
/// `segments`, `floor(((p_w - D_x) / D_l + 0.5) * segments)` with `D_x` the site's centre and
/// `D_l` its length, clamped to `0..segments` (outside the site the episode ends anyway).
/// Computed as the equal `floor((p_w - lo) * segments / D_l)`, which is exact at the segment
/// edges where the printed form rounds down across them.
pub fn digitise(p_w: f64, [lo, hi]: [f64; 2], segments: usize) -> usize {
    let p_d = ((p_w - lo) * segments as f64 / (hi - lo)).floor();
    if p_d.is_nan() { 0 } else { p_d.clamp(0.0, (segments - 1) as f64) as usize }
}

/// How an episode ended (or that it goes on).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome3d {
    /// Not over.
    Running,
    /// Both drum pairs full.
    Full,
    /// The chassis left the dig site.
    OutOfBounds,
    /// The chassis tilted past the limit.
    Tilted,
    /// Truncated after `max_steps`.
    TimeLimit,
}

/// What a finished episode did, by the definitions of the evaluation ([`super::trials`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// Env steps.
    pub steps: u64,
    /// Physics time (s).
    pub duration_s: f64,
    /// Regolith taken by both drum pairs (cm^3).
    pub volume_cm3: f64,
    /// Energy drawn from the bus (J).
    pub energy_j: f64,
    /// Efficiency: volume over bus energy (cm^3/J, the paper's "cm^3/W", [`super::trials`]).
    pub efficiency_cm3_per_j: f64,
    /// How it ended.
    pub outcome: Outcome3d,
}

/// Running sums of an episode's frames.
#[derive(Clone, Copy, Debug, Default)]
struct Totals {
    frames: u64,
    volume_cm3: f64,
    energy_j: f64,
}

/// An MCAP recording of the episode in progress.
struct Recording {
    writer: Rassor3dLogWriter,
}

/// The 3D trenching env.
pub struct Trench3d {
    config: Trench3dConfig,
    rng: SerdeRng,
    episode: Option<Episode>,
    recording: Option<Recording>,
    finished: Vec<EpisodeStats>,
}

/// The episode in progress.
struct Episode {
    sim: Rassor3d,
    /// The generator as it was when the episode was reset (for replay).
    rng_at_reset: SerdeRng,
    /// The actions taken (for replay); `None` once a controller drove a step.
    actions: Option<Vec<u8>>,
    counts: Vec<u32>,
    command: Command3d,
    last: Readings3d,
    steps: u64,
    outcome: Outcome3d,
    totals: Totals,
    /// Regolith taken since the last counted capture, where the rule carries it (cm^3).
    uncounted_cm3: f64,
}

impl Trench3d {
    /// The env with its generator seeded from 0 (`reset(Some(seed))` re-seeds it).
    pub fn new(config: Trench3dConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            rng: SerdeRng::from_seed(0),
            episode: None,
            recording: None,
            finished: Vec::new(),
        })
    }

    /// Every episode finished so far, in order (training's per-episode efficiency, Fig. 12).
    pub fn finished_episodes(&self) -> &[EpisodeStats] {
        &self.finished
    }

    /// The configuration.
    pub fn config(&self) -> &Trench3dConfig {
        &self.config
    }

    /// The simulator of the episode in progress.
    pub fn sim(&self) -> Option<&Rassor3d> {
        self.episode.as_ref().map(|e| &e.sim)
    }

    /// The latest readings of the episode in progress.
    pub fn readings(&self) -> Option<&Readings3d> {
        self.episode.as_ref().map(|e| &e.last)
    }

    /// How the episode in progress stands.
    pub fn outcome(&self) -> Outcome3d {
        self.episode.as_ref().map_or(Outcome3d::Running, |e| e.outcome)
    }

    /// The dig counts of the episode in progress.
    pub fn dig_counts(&self) -> &[u32] {
        self.episode.as_ref().map_or(&[], |e| &e.counts)
    }

    /// Records every physics frame of the episode in progress to an MCAP file at `path` (Sample3d
    /// messages, with the terrain at the start and the end) until [`Trench3d::finish_recording`].
    pub fn record_to(&mut self, path: &Path, seed: u64) -> Result<()> {
        let episode = self.episode.as_ref().ok_or(Error::NotReset { env: NAME })?;
        let record = SimRecord3d { config: self.config.sim.clone(), seed };
        let mut writer = Rassor3dLogWriter::create(path, &record)?;
        writer.write_terrain(episode.last.time_s, episode.sim.terrain())?;
        self.recording = Some(Recording { writer });
        Ok(())
    }

    /// Writes the final terrain and closes the recording.
    pub fn finish_recording(&mut self) -> Result<()> {
        if let Some(mut rec) = self.recording.take() {
            if let Some(e) = &self.episode {
                rec.writer.write_terrain(e.last.time_s, e.sim.terrain())?;
            }
            rec.writer.finish()?;
        }
        Ok(())
    }

    fn start_episode(&mut self) -> Result<Vec<f32>> {
        let rng_at_reset = self.rng.clone();
        let c = &self.config;
        let jitter = |rng: &mut SerdeRng, half: f64| half * (2.0 * rng.0.random::<f64>() - 1.0);
        let mut sim_config = c.sim.clone();
        sim_config.start[0] += jitter(&mut self.rng, c.start_jitter_m);
        for arm in &mut sim_config.start_arms {
            let [lo, hi] = sim_config.robot.arm_limits;
            *arm = (*arm + jitter(&mut self.rng, c.arm_jitter)).clamp(lo, hi);
        }
        let terrain_seed: u64 = self.rng.0.random();
        let mut sim = Rassor3d::new(sim_config.clone(), terrain_seed)?;
        let rest =
            Command3d { wheel_speed: 0.0, arm_targets: sim_config.start_arms, drum_speed: 0.0 };
        let mut last = sim.step(&rest);
        for _ in 1..(c.settle_s / c.sim.dt).round() as usize {
            last = sim.step(&rest);
        }
        let command = Command3d { drum_speed: c.drum_speed, ..rest };
        self.episode = Some(Episode {
            sim,
            rng_at_reset,
            actions: Some(Vec::new()),
            counts: vec![0; c.segments],
            command,
            last,
            steps: 0,
            outcome: Outcome3d::Running,
            totals: Totals::default(),
            uncounted_cm3: 0.0,
        });
        Ok(self.observation())
    }

    /// The observation of the episode in progress.
    fn observation(&self) -> Vec<f32> {
        let Some(e) = &self.episode else { return vec![0.0; 4] };
        let c = &self.config;
        let segment = digitise(e.last.position[0], c.sim.dig_site, c.segments);
        let clip = c.height_clip_m;
        let height = |h: f64| 100.0 * h.clamp(-clip, clip);
        let raw = [
            segment as f64,
            height(e.last.drum_heights[0]),
            height(e.last.drum_heights[1]),
            f64::from(e.counts[segment]),
        ];
        self.scaled(raw)
    }

    /// Observation components in the policy's units (`observation_scale`).
    fn scaled(&self, raw: [f64; 4]) -> Vec<f32> {
        raw.iter().zip(self.config.observation_scale).map(|(v, k)| (v * k) as f32).collect()
    }

    /// The setpoints an action leads to, from the last ones and the latest readings.
    fn command_for(&self, action: Action3d, last: &Command3d, readings: &Readings3d) -> Command3d {
        let c = &self.config;
        let robot = &c.sim.robot;
        let [lo, hi] = robot.arm_limits;
        let mut command = Command3d { wheel_speed: 0.0, ..*last };
        let mut arm = |k: usize, sign: f64| {
            let mut step = c.arm_step;
            if sign > 0.0 && c.arm_limit_at_scoops {
                // What the drum may still descend before its body meets the soil, as an arm
                // angle (the arm's vertical travel is at most its length per radian).
                let room = readings.drum_heights[k] + c.sim.drum_soil.scoop_depth;
                step = step.min(room.max(0.0) / robot.arm_length);
            }
            command.arm_targets[k] = (command.arm_targets[k] + sign * step).clamp(lo, hi);
        };
        match action {
            Action3d::Idle => {}
            Action3d::Forward => command.wheel_speed = c.drive_speed,
            Action3d::Backward => command.wheel_speed = -c.drive_speed,
            Action3d::RaiseFront => arm(0, -1.0),
            Action3d::LowerFront => arm(0, 1.0),
            Action3d::RaiseRear => arm(1, -1.0),
            Action3d::LowerRear => arm(1, 1.0),
        }
        command
    }

    /// Runs one env step with setpoints from `control`, called before every physics frame with
    /// the latest readings (the baselines' interface; [`Env::step`] holds one action's
    /// setpoints). An episode driven this way can no longer be checkpointed.
    pub fn step_with(&mut self, control: &mut dyn FnMut(&Readings3d) -> Command3d) -> Result<Step> {
        let e = self.episode.as_mut().ok_or(Error::NotReset { env: NAME })?;
        e.actions = None;
        self.advance(control)
    }

    fn advance(&mut self, control: &mut dyn FnMut(&Readings3d) -> Command3d) -> Result<Step> {
        let c = &self.config;
        let e = self.episode.as_mut().ok_or(Error::NotReset { env: NAME })?;
        if e.outcome != Outcome3d::Running {
            return Err(Error::InvalidAction {
                env: NAME,
                reason: "the episode is over: reset first".into(),
            });
        }
        let max_tilt = c.max_tilt_deg.to_radians();
        let target = c.fill_target_kg * (1.0 - 1e-9);
        let segment = digitise(e.last.position[0], c.sim.dig_site, c.segments);
        let mut removed = 0.0;
        let mut outcome = Outcome3d::Running;
        for _ in 0..c.frames_per_step {
            let command = control(&e.last);
            e.command = command;
            e.last = e.sim.step(&command);
            removed += e.last.removed[0] + e.last.removed[1];
            let t = &mut e.totals;
            t.frames += 1;
            t.volume_cm3 += 1e6 * (e.last.removed[0] + e.last.removed[1]);
            t.energy_j += e.last.power * c.sim.dt;
            if let Some(rec) = &mut self.recording {
                rec.writer.write_step(&Sample3d { command, readings: e.last })?;
            }
            outcome = if e.last.fill.iter().all(|f| *f >= target) {
                Outcome3d::Full
            } else if e.last.out_of_bounds {
                Outcome3d::OutOfBounds
            } else if e.last.tilt > max_tilt || e.last.tilt.is_nan() {
                Outcome3d::Tilted
            } else {
                Outcome3d::Running
            };
            if outcome != Outcome3d::Running {
                break;
            }
        }
        e.steps += 1;
        let r = &c.rewards;
        let mut reward = r.null;
        let captures = c.capture.captures(removed * 1e6, &mut e.uncounted_cm3);
        for _ in 0..captures {
            let count = &mut e.counts[segment];
            reward += r.dig - r.dig_decay * f64::from(*count);
            *count = (*count + 1).min(c.max_dig_count);
        }
        reward += match outcome {
            Outcome3d::Full => r.full_drums,
            Outcome3d::OutOfBounds => r.out_of_bounds,
            Outcome3d::Tilted => r.excessive_angle,
            Outcome3d::Running | Outcome3d::TimeLimit => 0.0,
        };
        let terminated = outcome != Outcome3d::Running;
        let truncated = !terminated && e.steps >= c.max_steps;
        e.outcome = if truncated { Outcome3d::TimeLimit } else { outcome };
        let last = e.last;
        if terminated || truncated {
            let t = e.totals;
            self.finished.push(EpisodeStats {
                steps: e.steps,
                duration_s: t.frames as f64 * c.sim.dt,
                volume_cm3: t.volume_cm3,
                energy_j: t.energy_j,
                efficiency_cm3_per_j: if t.energy_j > 0.0 {
                    t.volume_cm3 / t.energy_j
                } else {
                    0.0
                },
                outcome: e.outcome,
            });
        }
        let mut info = Info::new();
        info.insert("removed_cm3", removed * 1e6);
        info.insert("captures", captures as f64);
        info.insert("fill_front_kg", last.fill[0]);
        info.insert("fill_rear_kg", last.fill[1]);
        info.insert("power_w", last.power);
        info.insert("used_ah", last.used_ah);
        info.insert("tilt_rad", last.tilt);
        info.insert("x_m", last.position[0]);
        Ok(Step { obs: self.observation(), reward, terminated, truncated, info })
    }
}

impl Env for Trench3d {
    type Action = usize;

    fn name(&self) -> &'static str {
        NAME
    }

    fn observation_space(&self) -> Space {
        let c = &self.config;
        let h = 100.0 * c.height_clip_m;
        Space::Box {
            low: self.scaled([0.0, -h, -h, 0.0]),
            high: self.scaled([(c.segments - 1) as f64, h, h, f64::from(c.max_dig_count)]),
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete { n: Action3d::ALL.len() }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(seed) = seed {
            self.rng = SerdeRng::from_seed(seed);
        }
        self.recording = None;
        Ok((self.start_episode()?, Info::new()))
    }

    fn step(&mut self, action: &usize) -> Result<Step> {
        check_discrete(NAME, *action, Action3d::ALL.len())?;
        let e = self.episode.as_ref().ok_or(Error::NotReset { env: NAME })?;
        let command = self.command_for(Action3d::ALL[*action], &e.command, &e.last);
        let step = self.advance(&mut |_| command)?;
        if let Some(actions) = self.episode.as_mut().and_then(|e| e.actions.as_mut()) {
            actions.push(*action as u8);
        }
        Ok(step)
    }

    /// The episode's counters need no check here: a restored env replays its episode's actions
    /// from the generator at its reset (see its `Deserialize`).
    fn max_episode_steps(&self) -> Option<u64> {
        Some(self.config.max_steps)
    }
}

/// What a checkpoint holds of the env.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Trench3dState<R, F> {
    config: Trench3dConfig,
    rng: R,
    /// The generator at the episode's reset and its actions.
    episode: Option<(R, Vec<u8>)>,
    /// The finished episodes before it.
    finished: F,
}

impl Serialize for Trench3d {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let episode = match &self.episode {
            None => None,
            Some(e) => match &e.actions {
                Some(actions) => Some((&e.rng_at_reset, actions.clone())),
                None => {
                    return Err(serde::ser::Error::custom(
                        "an episode driven by a controller cannot be checkpointed",
                    ));
                }
            },
        };
        let finished = &self.finished;
        Trench3dState { config: self.config.clone(), rng: &self.rng, episode, finished }
            .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Trench3d {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error as _;
        let state = Trench3dState::<SerdeRng, Vec<EpisodeStats>>::deserialize(d)?;
        let mut env = Trench3d::new(state.config).map_err(D::Error::custom)?;
        if let Some((rng_at_reset, actions)) = state.episode {
            env.rng = rng_at_reset;
            env.start_episode().map_err(D::Error::custom)?;
            for (k, &a) in actions.iter().enumerate() {
                let step = env.step(&usize::from(a)).map_err(D::Error::custom)?;
                if step.done() && k + 1 < actions.len() {
                    return Err(D::Error::custom(
                        "the replayed episode ended before its last action",
                    ));
                }
            }
        }
        if env.rng != state.rng {
            return Err(D::Error::custom("the generator does not match the replayed episode"));
        }
        env.finished = state.finished;
        Ok(env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env() -> Trench3d {
        Trench3d::new(Trench3dConfig::default()).unwrap()
    }

    #[test]
    fn eq_11_bins_the_dig_site_into_twenty_segments() {
        let site = [1.5, 6.5];
        assert_eq!(digitise(1.5, site, 20), 0, "the near edge");
        assert_eq!(digitise(1.5 + 0.2499, site, 20), 0);
        assert_eq!(digitise(1.75, site, 20), 1, "each segment 0.25 m");
        assert_eq!(digitise(4.0, site, 20), 10, "the centre starts segment 10");
        assert_eq!(digitise(6.4999, site, 20), 19);
        assert_eq!(digitise(6.5, site, 20), 19, "the far edge, clamped");
        assert_eq!(digitise(0.0, site, 20), 0);
        assert_eq!(digitise(9.0, site, 20), 19);
        assert_eq!(digitise(f64::NAN, site, 20), 0);
    }

    #[test]
    fn a_step_captures_once_at_the_threshold_and_a_volume_rule_carries_the_rest() {
        let per_step = CaptureRule::PerStep { threshold_cm3: 250.0 };
        let mut carried = 0.0;
        assert_eq!(per_step.captures(249.9, &mut carried), 0);
        assert_eq!(per_step.captures(250.0, &mut carried), 1);
        assert_eq!(per_step.captures(2000.0, &mut carried), 1, "one per step, however much");
        assert_eq!(carried, 0.0);
        let per_volume = CaptureRule::PerVolume { quantum_cm3: 250.0 };
        assert_eq!(per_volume.captures(600.0, &mut carried), 2);
        assert!((carried - 100.0).abs() < 1e-12);
        assert_eq!(per_volume.captures(150.0, &mut carried), 1, "the carried 100 counts");
        assert!(carried.abs() < 1e-12);
        let text = "capture = { per_step = { threshold_cm3 = 100.0 } }";
        let config: Trench3dConfig = toml::from_str(text).unwrap();
        assert_eq!(config.capture, CaptureRule::PerStep { threshold_cm3: 100.0 });
    }

    #[test]
    fn observation_is_segment_heights_and_count() {
        let mut env = env();
        let (obs, _) = env.reset(Some(1)).unwrap();
        assert_eq!(obs.len(), 4);
        assert_eq!(obs[0], 2.0, "start at x = 2.125 m in [1.5, 6.5]: segment 2");
        assert!(obs[1] > 5.0 && obs[2] > 5.0, "drums up at the start: {obs:?}");
        assert_eq!(obs[3], 0.0);
        assert!(env.observation_space().contains(&obs));
    }

    #[test]
    fn an_observation_scale_multiplies_each_component_and_its_bounds() {
        let (raw, _) = env().reset(Some(1)).unwrap();
        let scale = [0.05, 0.1, 0.2, 0.01];
        let mut c = env().config;
        c.observation_scale = scale;
        let mut scaled_env = Trench3d::new(c.clone()).unwrap();
        let (scaled, _) = scaled_env.reset(Some(1)).unwrap();
        for i in 0..4 {
            let want = (f64::from(raw[i]) * scale[i]) as f32;
            assert!((scaled[i] - want).abs() <= 1e-6 * want.abs().max(1.0), "{i}: {scaled:?}");
        }
        let Space::Box { low, high } = scaled_env.observation_space() else { panic!("a box") };
        assert_eq!(high, vec![0.95, 5.0, 10.0, 1.0]);
        assert_eq!(low[1], -5.0);
        assert!(scaled_env.observation_space().contains(&scaled));
        c.observation_scale[3] = 0.0;
        assert!(matches!(Trench3d::new(c), Err(Error::InvalidConfig { .. })));
    }

    #[test]
    fn bad_actions_and_configs_are_errors() {
        let mut env = env();
        assert!(matches!(env.step(&0), Err(Error::NotReset { .. })));
        env.reset(Some(0)).unwrap();
        assert!(matches!(env.step(&7), Err(Error::InvalidAction { .. })));
        let bad = Trench3dConfig { fill_target_kg: 0.0, ..Trench3dConfig::default() };
        let err = Trench3d::new(bad).err().unwrap();
        assert!(err.to_string().contains("trench3d.fill_target_kg"), "{err}");
        let mut bad = Trench3dConfig::default();
        bad.sim.dig_site = [5.0, 2.0];
        assert!(Trench3d::new(bad).is_err());
        let text = toml::to_string(&Trench3dConfig::default()).unwrap() + "\nbogus = 1\n";
        assert!(toml::from_str::<Trench3dConfig>(&text).is_err());
    }
}
