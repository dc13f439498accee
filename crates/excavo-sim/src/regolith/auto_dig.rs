//! RASSOR's auto-dig routine (cloud-rassor Sec. IV-C), the paper's non-learning baseline: the
//! wheels and drums turn at constant speeds while each arm is servoed on the current of its own
//! drum pair, lowered when the current is below the setpoint (the drums are not biting) and
//! raised when it is above (they are pressed too hard), with a deadband around the setpoint in
//! which the arm holds still. PID on the hardware; the paper's simulation uses PD, as our
//! default does (`ki` = 0).

use serde::{Deserialize, Serialize};

use super::sim3d::{Command3d, Readings3d};
use crate::{Error, Result};

/// The routine's settings (tuned once on flat regolith; docs/papers.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutoDigConfig {
    /// Current of one arm's drum pair held (A): 6.0 (ours, tuned once: the lowest setpoint on a 0.5 A grid that fills 40 kg per arm within the first 3.5 m of the 5 m dig site; 0.9 A of it spins the empty drums).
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
}

impl Default for AutoDigConfig {
    fn default() -> Self {
        Self {
            current_setpoint_a: 6.0,
            deadband_a: 0.3,
            kp: 0.08,
            ki: 0.0,
            kd: 0.01,
            max_arm_rate: 0.3,
            wheel_speed: 0.5,
            drum_speed: 5.0,
        }
    }
}

impl AutoDigConfig {
    /// Checks the values: setpoint and rate limit > 0, gains and deadband >= 0, speeds finite.
    pub fn validate(&self) -> Result<()> {
        let fields = [
            ("current_setpoint_a", self.current_setpoint_a, true),
            ("max_arm_rate", self.max_arm_rate, true),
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

/// The controller's state: the arm targets it commands and each loop's memory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AutoDig {
    config: AutoDigConfig,
    arm_limits: [f64; 2],
    arm_targets: [f64; 2],
    integral: [f64; 2],
    last_current: Option<[f64; 2]>,
}

impl AutoDig {
    /// A controller starting from `start_arms` (rad below the chassis axis), keeping its targets
    /// within `arm_limits`.
    pub fn new(config: AutoDigConfig, start_arms: [f64; 2], arm_limits: [f64; 2]) -> Result<Self> {
        config.validate()?;
        Ok(Self {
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

    /// The setpoints for the next `dt` seconds from the latest readings (the drum currents are
    /// `readings.currents[0..2]`).
    pub fn command(&mut self, readings: &Readings3d, dt: f64) -> Command3d {
        let c = &self.config;
        let current = [readings.currents[0], readings.currents[1]];
        for k in 0..2 {
            // Positive error: too little current, the drums are not biting: lower the arm.
            let error = c.current_setpoint_a - current[k];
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

    #[test]
    fn bad_settings_name_their_field() {
        let bad = AutoDigConfig { kp: f64::NAN, ..AutoDigConfig::default() };
        let err = AutoDig::new(bad, [0.0; 2], [-0.6, 1.4]).unwrap_err();
        assert!(err.to_string().contains("auto_dig.kp"), "{err}");
        let bad = AutoDigConfig { current_setpoint_a: 0.0, ..AutoDigConfig::default() };
        assert!(AutoDig::new(bad, [0.0; 2], [-0.6, 1.4]).is_err());
    }
}
