//! A model of a human teleoperating RASSOR with a gamepad (cloud-rassor's third baseline). A
//! person cannot be reproduced; this operator has the limits the paper describes of one: it
//! watches one arm at a time and switches between them, judges drum height from the video with
//! noise, reacts after a delay, and presses coarse buttons (drive forward, raise or lower an arm
//! at a fixed rate) rather than setting continuous setpoints. Its parameters are ours
//! (docs/papers.md); reports label its results as this model's, not a person's.

use std::collections::VecDeque;

use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::sim3d::{Command3d, Readings3d};
use crate::{ChaCha8Rng, Error, Result, rng_from_seed};

/// The operator's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OperatorConfig {
    /// Delay from a look to the button press it leads to (s): 0.5.
    pub reaction_s: f64,
    /// How often the operator looks again (s): 0.25.
    pub look_every_s: f64,
    /// Time spent on one arm before attending to the other (s): 5.0, the value at which the
    /// model's front/rear imbalance matches the paper's teleoperator's (62.64 %, Sec. VI-B; 64 %
    /// over 50 trials of the `full` task, 38 % at 2 s; docs/papers.md).
    pub attention_s: f64,
    /// Standard deviation of the judged drum height (m): 0.03.
    pub height_noise_m: f64,
    /// Depth below the surface aimed for (m): 0.04.
    pub target_depth_m: f64,
    /// Judged error tolerated before pressing an arm button (m): 0.02.
    pub band_m: f64,
    /// Arm rate while an arm button is held (rad/s): 0.3.
    pub arm_rate: f64,
    /// Wheel speed while the drive button is held (rad/s): 0.5.
    pub wheel_speed: f64,
    /// Drum speed (rad/s): 5, switched on from the start.
    pub drum_speed: f64,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            reaction_s: 0.5,
            look_every_s: 0.25,
            attention_s: 5.0,
            height_noise_m: 0.03,
            target_depth_m: 0.04,
            band_m: 0.02,
            arm_rate: 0.3,
            wheel_speed: 0.5,
            drum_speed: 5.0,
        }
    }
}

impl OperatorConfig {
    /// Checks the values (times and rates > 0, the rest >= 0).
    pub fn validate(&self) -> Result<()> {
        let fields = [
            ("reaction_s", self.reaction_s, false),
            ("look_every_s", self.look_every_s, true),
            ("attention_s", self.attention_s, true),
            ("height_noise_m", self.height_noise_m, false),
            ("target_depth_m", self.target_depth_m, false),
            ("band_m", self.band_m, false),
            ("arm_rate", self.arm_rate, true),
        ];
        for (field, v, strictly) in fields {
            let ok = v.is_finite() && if strictly { v > 0.0 } else { v >= 0.0 };
            if !ok {
                return Err(Error::invalid_config(
                    format!("operator.{field}"),
                    format!(
                        "must be finite and {}, got {v}",
                        if strictly { "> 0" } else { ">= 0" }
                    ),
                ));
            }
        }
        for (field, v) in [("wheel_speed", self.wheel_speed), ("drum_speed", self.drum_speed)] {
            if !v.is_finite() {
                return Err(Error::invalid_config(format!("operator.{field}"), "must be finite"));
            }
        }
        Ok(())
    }
}

/// The buttons held: drive forward, and each arm raised (-1), held (0) or lowered (+1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Buttons {
    drive: bool,
    arms: [i8; 2],
}

/// The operator at work.
#[derive(Debug)]
pub struct Operator {
    config: OperatorConfig,
    arm_limits: [f64; 2],
    rng: ChaCha8Rng,
    time: f64,
    next_look: f64,
    next_switch: f64,
    attended: usize,
    /// Presses decided but not yet made: (when, buttons).
    pending: VecDeque<(f64, Buttons)>,
    held: Buttons,
    arm_targets: [f64; 2],
}

impl Operator {
    /// An operator starting with the arms at `start_arms`, judging with noise from `seed`.
    pub fn new(
        config: OperatorConfig,
        start_arms: [f64; 2],
        arm_limits: [f64; 2],
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            next_switch: config.attention_s,
            config,
            arm_limits,
            rng: rng_from_seed(seed),
            time: 0.0,
            next_look: 0.0,
            attended: 0,
            pending: VecDeque::new(),
            held: Buttons::default(),
            arm_targets: start_arms,
        })
    }

    /// The arm being watched (0 front, 1 rear).
    pub fn attended(&self) -> usize {
        self.attended
    }

    /// A standard normal draw (Box-Muller).
    fn normal(&mut self) -> f64 {
        let u: f64 = 1.0 - self.rng.random::<f64>();
        let v: f64 = self.rng.random::<f64>();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// The setpoints for the next `dt` seconds, given what the operator can see now.
    pub fn command(&mut self, readings: &Readings3d, dt: f64) -> Command3d {
        let c = self.config.clone();
        if self.time >= self.next_switch {
            self.attended = 1 - self.attended;
            self.next_switch += c.attention_s;
        }
        if self.time >= self.next_look {
            self.next_look += c.look_every_s;
            let k = self.attended;
            let judged = readings.drum_heights[k] + c.height_noise_m * self.normal();
            let error = judged + c.target_depth_m; // > 0: the drum is too high
            let mut press = Buttons { drive: judged < 0.0, arms: [0; 2] };
            press.arms[k] = if error > c.band_m {
                1
            } else if error < -c.band_m {
                -1
            } else {
                0
            };
            self.pending.push_back((self.time + c.reaction_s, press));
        }
        while let Some(&(when, press)) = self.pending.front() {
            if when > self.time {
                break;
            }
            self.held = press;
            self.pending.pop_front();
        }
        let [lo, hi] = self.arm_limits;
        for k in 0..2 {
            let step = f64::from(self.held.arms[k]) * c.arm_rate * dt;
            self.arm_targets[k] = (self.arm_targets[k] + step).clamp(lo, hi);
        }
        self.time += dt;
        Command3d {
            wheel_speed: if self.held.drive { c.wheel_speed } else { 0.0 },
            arm_targets: self.arm_targets,
            drum_speed: c.drum_speed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn readings(heights: [f64; 2]) -> Readings3d {
        Readings3d { drum_heights: heights, ..Readings3d::default() }
    }

    fn quiet() -> OperatorConfig {
        OperatorConfig { height_noise_m: 0.0, ..OperatorConfig::default() }
    }

    #[test]
    fn it_reacts_after_its_delay_to_the_arm_it_watches() {
        let mut op = Operator::new(quiet(), [0.0; 2], [-0.6, 1.4], 0).unwrap();
        let dt = 1.0 / 60.0;
        // Both drums high above the surface: lower the watched (front) arm, after 0.5 s.
        let mut commands = Vec::new();
        for _ in 0..60 {
            commands.push(op.command(&readings([0.2, 0.2]), dt));
        }
        assert_eq!(commands[20].arm_targets, [0.0, 0.0], "nothing before the reaction time");
        let last = commands.last().unwrap();
        assert!(last.arm_targets[0] > 0.05 && last.arm_targets[1] == 0.0, "{last:?}");
        assert_eq!(last.wheel_speed, 0.0, "no driving while the drum does not dig");
        // Once the watched drum digs at the target depth, it holds the arm and drives.
        for _ in 0..60 {
            commands.push(op.command(&readings([-0.04, 0.2]), dt));
        }
        let last = commands.last().unwrap();
        assert!(last.wheel_speed > 0.0);
        let held = last.arm_targets;
        let next = op.command(&readings([-0.04, 0.2]), dt);
        assert_eq!(next.arm_targets, held);
    }

    #[test]
    fn attention_switches_between_the_arms() {
        let config = OperatorConfig { attention_s: 2.0, ..quiet() };
        let mut op = Operator::new(config, [0.0; 2], [-0.6, 1.4], 0).unwrap();
        let dt = 1.0 / 60.0;
        let mut watched = Vec::new();
        for _ in 0..(5.0 / dt) as usize {
            op.command(&readings([0.2, 0.2]), dt);
            watched.push(op.attended());
        }
        assert_eq!(watched[60], 0);
        assert_eq!(watched[150], 1);
        assert_eq!(watched[270], 0);
        // Seeded noise: the same seed judges the same.
        let run = |seed| {
            let config = OperatorConfig::default();
            let mut op = Operator::new(config, [0.0; 2], [-0.6, 1.4], seed).unwrap();
            (0..300).map(|_| op.command(&readings([-0.03, -0.03]), dt)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
        let bad = OperatorConfig { look_every_s: 0.0, ..OperatorConfig::default() };
        let err = Operator::new(bad, [0.0; 2], [-0.6, 1.4], 0).unwrap_err();
        assert!(err.to_string().contains("operator.look_every_s"), "{err}");
    }
}
