//! RASSOR's auto-dig routine (cloud-rassor Sec. IV-C), the paper's non-learning baseline: the
//! wheels and drums turn at constant speeds while each arm is servoed on the current of its own
//! drum pair, lowered when the current is below the setpoint (the drums are not biting) and
//! raised when it is above (they are pressed too hard), with a deadband around the setpoint in
//! which the arm holds still. PID on the hardware; the paper's simulation uses PD, as our
//! default does (`ki` = 0).
//!
//! The setpoint is the operator's: "selected (and updated) by the robot operator throughout the
//! execution of the routine" (Sec. II-A.2). As the drums fill, their free-spinning current
//! (eq. 7's mass term) takes more of a fixed setpoint, so the routine raises its arms until the
//! drums no longer engage ("auto dig currently assumes active monitoring by an operator",
//! Sec. VI). The operator modelled here checks the drums at a fixed interval and steps a pair's
//! setpoint up when its drums are clear of the soil, down when they stall.

use serde::{Deserialize, Serialize};

use super::sim3d::{Command3d, Readings3d};
use crate::{Error, Result};

/// The routine's settings (tuned once on flat regolith; docs/papers.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutoDigConfig {
    /// The starting setpoint of each arm's drum-pair current (A): 6.5 (ours, tuned once with
    /// the operator's steps: the lowest on a 0.5 A grid that fills 40 kg per arm within the first
    /// 3.5 m of the 5 m dig site; 1.7 A of it spins the empty drums, 6.5 A full ones).
    pub current_setpoint_a: f64,
    /// The arm holds while the current is within this of the setpoint (A): 0.3.
    pub deadband_a: f64,
    /// Proportional gain: arm lowering rate per ampere below the setpoint (rad/s per A): 0.08.
    pub kp: f64,
    /// Integral gain (rad/s per A s): 0 (PD, as the paper's simulation).
    pub ki: f64,
    /// Derivative gain on the measured current (rad per A): 0.01.
    pub kd: f64,
    /// Fastest arm motion (rad/s): 0.3.
    pub max_arm_rate: f64,
    /// Constant wheel speed (rad/s): 0.5 (0.1 m/s).
    pub wheel_speed: f64,
    /// Constant drum speed (rad/s): 5, the paper's.
    pub drum_speed: f64,
    /// The operator's setpoint step (A): 0.5 (ours). A check that finds a pair's drums held
    /// clear of the soil raises that pair's setpoint by it; one that finds them stalled (turning at
    /// less than half the drum speed) lowers it. 0 leaves the setpoint fixed, as in the paper's
    /// Fig. 17 remark.
    pub setpoint_step_a: f64,
    /// How often the operator checks the drums (s): 2.0 (ours).
    pub check_every_s: f64,
}

impl Default for AutoDigConfig {
    fn default() -> Self {
        Self {
            current_setpoint_a: 6.5,
            deadband_a: 0.3,
            kp: 0.08,
            ki: 0.0,
            kd: 0.01,
            max_arm_rate: 0.3,
            wheel_speed: 0.5,
            drum_speed: 5.0,
            setpoint_step_a: 0.5,
            check_every_s: 2.0,
        }
    }
}

impl AutoDigConfig {
    /// Checks the values: setpoint and rate limit > 0, gains and deadband >= 0, speeds finite.
    pub fn validate(&self) -> Result<()> {
        let fields = [
            ("current_setpoint_a", self.current_setpoint_a, true),
            ("max_arm_rate", self.max_arm_rate, true),
            ("check_every_s", self.check_every_s, true),
            ("setpoint_step_a", self.setpoint_step_a, false),
            ("deadband_a", self.deadband_a, false),
            ("kp", self.kp, false),
            ("ki", self.ki, false),
            ("kd", self.kd, false),
        ];
        for (field, v, strictly) in fields {
            let ok = v.is_finite() && if strictly { v > 0.0 } else { v >= 0.0 };
            if !ok {
                let bound = if strictly { "> 0" } else { ">= 0" };
                return Err(Error::invalid_config(
                    format!("auto_dig.{field}"),
                    format!("must be finite and {bound}, got {v}"),
                ));
            }
        }
        for (field, v) in [("wheel_speed", self.wheel_speed), ("drum_speed", self.drum_speed)] {
            if !v.is_finite() {
                return Err(Error::invalid_config(format!("auto_dig.{field}"), "must be finite"));
            }
        }
        Ok(())
    }
}

/// The controller's state: the arm targets it commands, each loop's memory and the setpoints
/// the operator has set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AutoDig {
    config: AutoDigConfig,
    arm_limits: [f64; 2],
    arm_targets: [f64; 2],
    setpoints: [f64; 2],
    until_check_s: f64,
    integral: [f64; 2],
    last_current: Option<[f64; 2]>,
}

impl AutoDig {
    /// A controller starting from `start_arms` (rad below the chassis axis), keeping its targets
    /// within `arm_limits`.
    pub fn new(config: AutoDigConfig, start_arms: [f64; 2], arm_limits: [f64; 2]) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            setpoints: [config.current_setpoint_a; 2],
            until_check_s: config.check_every_s,
            config,
            arm_limits,
            arm_targets: start_arms,
            integral: [0.0; 2],
            last_current: None,
        })
    }

    /// The settings.
    pub fn config(&self) -> &AutoDigConfig {
        &self.config
    }

    /// Each arm pair's drum-current setpoint now (A): front, rear.
    pub fn setpoints(&self) -> [f64; 2] {
        self.setpoints
    }

    /// The operator's check: a pair held clear of the soil (taking no regolith while its
    /// free-spinning current is not below the setpoint, so the loop will not lower it) gets a
    /// higher setpoint, a stalled pair a lower one (never below the step).
    fn update_setpoints(&mut self, readings: &Readings3d, dt: f64) {
        let c = &self.config;
        self.until_check_s -= dt;
        if self.until_check_s > 0.0 || c.setpoint_step_a == 0.0 {
            return;
        }
        self.until_check_s += c.check_every_s;
        for k in 0..2 {
            let held_clear = readings.removed[k] == 0.0
                && readings.currents[k] >= self.setpoints[k] - c.deadband_a;
            if held_clear {
                self.setpoints[k] += c.setpoint_step_a;
            } else if readings.drum_speeds[k] < 0.5 * c.drum_speed.abs() {
                self.setpoints[k] = (self.setpoints[k] - c.setpoint_step_a).max(c.setpoint_step_a);
            }
        }
    }

    /// The setpoints for the next `dt` seconds from the latest readings (the drum currents are
    /// `readings.currents[0..2]`).
    pub fn command(&mut self, readings: &Readings3d, dt: f64) -> Command3d {
        self.update_setpoints(readings, dt);
        let c = &self.config;
        let current = [readings.currents[0], readings.currents[1]];
        for k in 0..2 {
            // Positive error: too little current, the drums are not biting: lower the arm.
            let error = self.setpoints[k] - current[k];
            let slope = match self.last_current {
                Some(last) if dt > 0.0 => (current[k] - last[k]) / dt,
                _ => 0.0,
            };
            let rate = if error.abs() <= c.deadband_a {
                0.0
            } else {
                let outside = error - c.deadband_a * error.signum();
                let raw = c.kp * outside + c.ki * self.integral[k] - c.kd * slope;
                let rate = raw.clamp(-c.max_arm_rate, c.max_arm_rate);
                // Integrate only while the output is not saturated (anti-windup).
                if rate == raw {
                    self.integral[k] += outside * dt;
                }
                rate
            };
            let [lo, hi] = self.arm_limits;
            self.arm_targets[k] = (self.arm_targets[k] + rate * dt).clamp(lo, hi);
        }
        self.last_current = Some(current);
        Command3d {
            wheel_speed: c.wheel_speed,
            arm_targets: self.arm_targets,
            drum_speed: c.drum_speed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::regolith::{Config3d, Rassor3d, TerrainConfig3d};

    #[test]
    fn it_holds_its_current_setpoint_on_flat_regolith() {
        let config = Config3d {
            terrain: TerrainConfig3d { amplitude: 0.0, ..TerrainConfig3d::default() },
            ..Config3d::default()
        };
        let dt = config.dt;
        let mut sim = Rassor3d::new(config.clone(), 0).unwrap();
        let mut dig =
            AutoDig::new(AutoDigConfig::default(), config.start_arms, config.robot.arm_limits)
                .unwrap();
        let mut readings = sim.step(&Command3d::default());
        let mut settled = Vec::new();
        for k in 0..(20.0 / dt) as usize {
            let command = dig.command(&readings, dt);
            readings = sim.step(&command);
            if k as f64 * dt > 8.0 {
                settled.push([readings.currents[0], readings.currents[1]]);
            }
        }
        let set = dig.config().current_setpoint_a;
        for arm in 0..2 {
            let mean = settled.iter().map(|c| c[arm]).sum::<f64>() / settled.len() as f64;
            assert!((mean - set).abs() < 0.5, "arm {arm}: mean current {mean} A, setpoint {set}");
        }
        assert!(readings.drum_heights.iter().all(|h| *h < 0.0), "both drums dig: {readings:?}");
        assert!(readings.fill.iter().all(|f| *f > 1.0), "and fill: {:?}", readings.fill);
    }

    /// Runs auto dig on flat regolith for `seconds`; returns the last readings and the setpoints.
    fn dig_for(dig: AutoDigConfig, seconds: f64) -> (Readings3d, [f64; 2]) {
        let config = Config3d {
            terrain: TerrainConfig3d { amplitude: 0.0, ..TerrainConfig3d::default() },
            ..Config3d::default()
        };
        let dt = config.dt;
        let mut sim = Rassor3d::new(config.clone(), 0).unwrap();
        let mut dig = AutoDig::new(dig, config.start_arms, config.robot.arm_limits).unwrap();
        let mut readings = sim.step(&Command3d::default());
        for _ in 0..(seconds / dt) as usize {
            let command = dig.command(&readings, dt);
            readings = sim.step(&command);
        }
        (readings, dig.setpoints())
    }

    #[test]
    fn a_fixed_setpoint_lifts_the_drums_clear_before_they_fill_and_the_operator_steps_it_up() {
        // 6 A is below a full pair's free-spinning current (6.5 A): the paper's "without manually
        // incrementing the setpoint, RASSOR would slowly raise its arms ... until the drums no
        // longer engaged with the soil".
        let fixed = AutoDigConfig {
            current_setpoint_a: 6.0,
            setpoint_step_a: 0.0,
            ..AutoDigConfig::default()
        };
        let (clear, setpoints) = dig_for(fixed.clone(), 38.0);
        assert_eq!(setpoints, [6.0; 2]);
        assert!(clear.removed.iter().all(|r| *r == 0.0), "drums clear: {clear:?}");
        assert!(clear.fill.iter().all(|f| *f < 36.0), "before they fill: {:?}", clear.fill);
        let (stepped, setpoints) = dig_for(AutoDigConfig { setpoint_step_a: 0.5, ..fixed }, 38.0);
        assert!(setpoints.iter().all(|s| *s > 6.0), "the operator stepped up: {setpoints:?}");
        for k in 0..2 {
            assert!(stepped.fill[k] > clear.fill[k] + 2.0, "and it dug on: {stepped:?}");
        }
    }

    #[test]
    fn bad_settings_name_their_field() {
        let bad = AutoDigConfig { kp: f64::NAN, ..AutoDigConfig::default() };
        let err = AutoDig::new(bad, [0.0; 2], [-0.6, 1.4]).unwrap_err();
        assert!(err.to_string().contains("auto_dig.kp"), "{err}");
        let bad = AutoDigConfig { current_setpoint_a: 0.0, ..AutoDigConfig::default() };
        assert!(AutoDig::new(bad, [0.0; 2], [-0.6, 1.4]).is_err());
    }
}
