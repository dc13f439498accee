//! cloud-rassor's 2D trenching task (Sec. III-B) on [`Rassor2d`], the one tabular Q-learning
//! learns in.
//!
//! - State: the paper's seven-bit binary from the pseudo time-of-flight sensors plus a direction
//!   bit, as eight binary components (`MultiDiscrete([2; 8])`, 256 states): bits 0-2 the front
//!   drum's height above the surface in one of eight bins, bits 3-5 the rear drum's, bit 6
//!   whether the chassis rides in a trench (more than `trench_depth_m` below its height on the
//!   surface plane), bit 7 the direction to dig in (1: +x; it flips when the robot comes within
//!   `edge_margin_m` of the far end of the dig site, and back at the near end).
//! - Actions: the paper's six (drive forward, drive backward, raise or lower either arm, as
//!   position increments); there is no idle action in 2D.
//! - Reward ([`Rewards2d`], magnitudes ours): + per litre taken in the step; a penalty per drum
//!   not engaging the soil; one for an arm command clamped at a joint limit; one per step within
//!   `edge_margin_m` of either end of the dig site; one for getting stuck or leaving the site,
//!   which end the episode. There is no positive terminal state (as in the paper, whose learner
//!   "would simply dig until it was stuck"); episodes are truncated after `max_steps`.
//! - The bins empty as they fill (capacity 100 t by default): the 2D task measures digging,
//!   not filling.

use excavo_sim::regolith::{Action2d, Config2d, Rassor2d, Readings2d};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::env::check_discrete;
use crate::{Env, Error, Info, Result, SerdeRng, Space, Step};

const NAME: &str = "RassorTrench2d";

/// The six actions of the 2D task, in index order.
pub const ACTIONS_2D: [Action2d; 6] = [
    Action2d::Forward,
    Action2d::Backward,
    Action2d::RaiseFront,
    Action2d::RaiseRear,
    Action2d::LowerFront,
    Action2d::LowerRear,
];

/// The 2D task's reward terms (ours; the paper names them without values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rewards2d {
    /// Per litre of regolith taken by both drums: 1.
    pub per_litre: f64,
    /// Per drum not engaging the soil, per step: -0.02.
    pub not_engaged: f64,
    /// An arm command clamped at a joint limit: -0.2.
    pub limit: f64,
    /// A step within the edge margin of the dig site: -0.1.
    pub near_edge: f64,
    /// Getting stuck (ends the episode): -1.
    pub stuck: f64,
    /// Leaving the dig site (ends the episode): -1.
    pub out_of_bounds: f64,
}

impl Default for Rewards2d {
    fn default() -> Self {
        Self {
            per_litre: 1.0,
            not_engaged: -0.02,
            limit: -0.2,
            near_edge: -0.1,
            stuck: -1.0,
            out_of_bounds: -1.0,
        }
    }
}

/// The task's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Trench2dConfig {
    /// The simulator (excavo's, with bins that do not fill).
    pub sim: Config2d,
    /// Upper edges of the first seven drum-height bins (cm; the eighth is open above):
    /// -8, -5, -3, -1.5, 0, 2, 5.
    pub height_bins_cm: [f64; 7],
    /// Depth of the chassis below its height on the surface plane that sets the trench bit (m):
    /// 0.03.
    pub trench_depth_m: f64,
    /// Width of the margins at the ends of the dig site (m): 0.5.
    pub edge_margin_m: f64,
    /// Steps after which an episode is truncated: 3,000.
    pub max_steps: u64,
    /// Half-width of the uniform start-position jitter (m): 0.2.
    pub start_jitter_m: f64,
    /// The reward terms.
    pub rewards: Rewards2d,
}

impl Default for Trench2dConfig {
    fn default() -> Self {
        let mut sim = Config2d::default();
        sim.robot.payload_capacity = 1e5;
        Self {
            sim,
            height_bins_cm: [-8.0, -5.0, -3.0, -1.5, 0.0, 2.0, 5.0],
            trench_depth_m: 0.03,
            edge_margin_m: 0.5,
            max_steps: 3000,
            start_jitter_m: 0.2,
            rewards: Rewards2d::default(),
        }
    }
}

impl Trench2dConfig {
    /// Checks every value, naming the field at fault.
    pub fn validate(&self) -> Result<()> {
        let invalid = |field: &str, reason: String| Error::InvalidConfig {
            field: format!("trench2d.{field}"),
            reason,
        };
        self.sim.validate()?;
        let bins = &self.height_bins_cm;
        if bins.iter().any(|b| !b.is_finite()) || bins.windows(2).any(|w| w[0] >= w[1]) {
            return Err(invalid(
                "height_bins_cm",
                format!("must be finite and increasing: {bins:?}"),
            ));
        }
        for (field, v) in [
            ("trench_depth_m", self.trench_depth_m),
            ("edge_margin_m", self.edge_margin_m),
            ("start_jitter_m", self.start_jitter_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(field, format!("must be finite and >= 0, got {v}")));
            }
        }
        let [lo, hi] = self.sim.dig_site;
        if 2.0 * self.edge_margin_m >= hi - lo {
            return Err(invalid("edge_margin_m", "the margins leave no dig site".into()));
        }
        let x = self.sim.start_x;
        if x - self.start_jitter_m < lo + self.edge_margin_m
            || x + self.start_jitter_m > hi - self.edge_margin_m
        {
            return Err(invalid("sim.start_x", "the start must lie inside the margins".into()));
        }
        if self.max_steps == 0 || self.max_steps > 10_000_000 {
            return Err(invalid("max_steps", "must be in 1..=10000000".into()));
        }
        let r = &self.rewards;
        let terms = [r.per_litre, r.not_engaged, r.limit, r.near_edge, r.stuck, r.out_of_bounds];
        if terms.iter().any(|v| !v.is_finite()) {
            return Err(invalid("rewards", "must be finite".into()));
        }
        Ok(())
    }

    /// The bin (0..8) of a drum height `h` (m).
    pub fn height_bin(&self, h: f64) -> usize {
        let cm = 100.0 * h;
        self.height_bins_cm.iter().take_while(|edge| cm >= **edge).count()
    }
}

/// The eight bits of a state, least significant first: front bin (3), rear bin (3), trench,
/// direction.
pub fn encode_state(front_bin: usize, rear_bin: usize, in_trench: bool, forward: bool) -> [u8; 8] {
    let mut bits = [0u8; 8];
    for b in 0..3 {
        bits[b] = ((front_bin >> b) & 1) as u8;
        bits[3 + b] = ((rear_bin >> b) & 1) as u8;
    }
    bits[6] = u8::from(in_trench);
    bits[7] = u8::from(forward);
    bits
}

/// The 2D trenching env.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trench2d {
    config: Trench2dConfig,
    rng: SerdeRng,
    sim: Option<Rassor2d>,
    forward: bool,
    steps: u64,
    last: Readings2d,
}

impl Trench2d {
    /// The env with its generator seeded from 0.
    pub fn new(config: Trench2dConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            rng: SerdeRng::from_seed(0),
            sim: None,
            forward: true,
            steps: 0,
            last: Readings2d::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Trench2dConfig {
        &self.config
    }

    /// The simulator of the episode in progress.
    pub fn sim(&self) -> Option<&Rassor2d> {
        self.sim.as_ref()
    }

    /// The latest readings.
    pub fn readings(&self) -> &Readings2d {
        &self.last
    }

    fn observation(&self) -> Vec<f32> {
        let c = &self.config;
        let r = &self.last;
        let in_trench = r.chassis_height < c.sim.robot.pivot_height - c.trench_depth_m;
        let bits = encode_state(
            c.height_bin(r.drum_heights[0]),
            c.height_bin(r.drum_heights[1]),
            in_trench,
            self.forward,
        );
        bits.iter().map(|b| f32::from(*b)).collect()
    }
}

impl Env for Trench2d {
    type Action = usize;

    fn name(&self) -> &'static str {
        NAME
    }

    fn observation_space(&self) -> Space {
        Space::MultiDiscrete { nvec: vec![2; 8] }
    }

    fn action_space(&self) -> Space {
        Space::Discrete { n: ACTIONS_2D.len() }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)> {
        if let Some(seed) = seed {
            self.rng = SerdeRng::from_seed(seed);
        }
        let mut config = self.config.sim.clone();
        let half = self.config.start_jitter_m;
        config.start_x += half * (2.0 * self.rng.0.random::<f64>() - 1.0);
        let terrain_seed: u64 = self.rng.0.random();
        let sim = Rassor2d::new(config, terrain_seed)?;
        self.last = sim.readings();
        self.sim = Some(sim);
        self.forward = true;
        self.steps = 0;
        Ok((self.observation(), Info::new()))
    }

    fn step(&mut self, action: &usize) -> Result<Step> {
        check_discrete(NAME, *action, ACTIONS_2D.len())?;
        let sim = self.sim.as_mut().ok_or(Error::NotReset { env: NAME })?;
        let r = sim.step(ACTIONS_2D[*action]);
        self.last = r;
        self.steps += 1;
        let c = &self.config;
        let w = &c.rewards;
        let [lo, hi] = c.sim.dig_site;
        let litres = 1e3 * (r.removed[0] + r.removed[1]);
        let mut reward = w.per_litre * litres;
        reward += w.not_engaged * r.drum_heights.iter().filter(|h| **h > 0.0).count() as f64;
        if r.limit {
            reward += w.limit;
        }
        let near_far = r.x > hi - c.edge_margin_m;
        let near_start = r.x < lo + c.edge_margin_m;
        if near_far || near_start {
            reward += w.near_edge;
        }
        if near_far {
            self.forward = false;
        } else if near_start {
            self.forward = true;
        }
        let mut terminated = false;
        if r.stuck {
            reward += w.stuck;
            terminated = true;
        }
        if r.out_of_bounds {
            reward += w.out_of_bounds;
            terminated = true;
        }
        let truncated = !terminated && self.steps >= c.max_steps;
        Ok(Step { obs: self.observation(), reward, terminated, truncated, info: Info::new() })
    }

    fn max_episode_steps(&self) -> Option<u64> {
        Some(self.config.max_steps)
    }

    fn check_restored(&self) -> std::result::Result<(), String> {
        self.config.validate().map_err(|e| e.to_string())?;
        if self.steps > self.config.max_steps {
            return Err(format!(
                "{NAME}: {} steps into an episode of at most {}",
                self.steps, self.config.max_steps
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_is_seven_sensor_bits_and_a_direction_bit() {
        assert_eq!(encode_state(0, 0, false, false), [0; 8]);
        assert_eq!(encode_state(7, 0, false, false), [1, 1, 1, 0, 0, 0, 0, 0]);
        assert_eq!(encode_state(0, 5, true, false), [0, 0, 0, 1, 0, 1, 1, 0]);
        assert_eq!(encode_state(2, 3, false, true), [0, 1, 0, 1, 1, 0, 0, 1]);
        let c = Trench2dConfig::default();
        assert_eq!(c.height_bin(-0.20), 0, "deep below the surface");
        assert_eq!(c.height_bin(-0.08), 1, "bin edges belong to the bin above");
        assert_eq!(c.height_bin(-0.001), 4);
        assert_eq!(c.height_bin(0.0), 5, "touching the surface");
        assert_eq!(c.height_bin(0.049), 6);
        assert_eq!(c.height_bin(0.30), 7);
        let space = Space::MultiDiscrete { nvec: vec![2; 8] };
        let obs: Vec<f32> = encode_state(7, 7, true, true).iter().map(|b| f32::from(*b)).collect();
        assert_eq!(space.index_of(&obs), Some(255));
    }

    #[test]
    fn bad_actions_and_configs_are_errors() {
        let mut env = Trench2d::new(Trench2dConfig::default()).unwrap();
        assert!(matches!(env.step(&0), Err(Error::NotReset { .. })));
        env.reset(Some(0)).unwrap();
        assert!(matches!(env.step(&6), Err(Error::InvalidAction { .. })));
        let bad = Trench2dConfig { edge_margin_m: 4.0, ..Trench2dConfig::default() };
        let err = Trench2d::new(bad).unwrap_err();
        assert!(err.to_string().contains("trench2d.edge_margin_m"), "{err}");
        let mut bad = Trench2dConfig::default();
        bad.height_bins_cm[3] = f64::NAN;
        assert!(Trench2d::new(bad).is_err());
    }
}
