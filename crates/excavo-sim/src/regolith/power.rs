//! RASSOR's current and power model (cloud-rassor eqs. 6-10) and a constant-voltage battery
//! tracked in ampere-hours.
//!
//! Drum: `i_drum = i_f + i_d` with `i_f = B w + C (m_d + m_r)` (eq. 7) and the excavation current
//! `i_d` either as printed, `(gamma w A)^(-alpha w)` (eq. 8), or a monotone alternative
//! `k (w A)^p` (current grows with the engaged area). Arm: `i = D w + E I cos(theta)` (eq. 9).
//! Wheels: `P = F v` (eq. 10). Plus a constant hotel power. The coefficients are ours (the
//! paper fits them to data it does not print), chosen so that the relative magnitudes of the
//! actions match the paper's account: digging costs more than spinning, arms more when loaded.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The excavation-current model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum ExcavationCurrent {
    /// Eq. (8) as printed: `(gamma w A)^(-alpha w)` for `A > 0`, 0 without engagement. It falls
    /// as the engaged area grows (for `gamma w A > 1`) and diverges as `A -> 0+`; kept to
    /// reproduce the paper, not recommended.
    Printed {
        /// gamma.
        gamma: f64,
        /// alpha.
        alpha: f64,
    },
    /// `k (w A)^p`: zero without engagement, growing with the engaged area (the default).
    Monotone {
        /// Gain (A per (rad/s m^2)^p).
        k: f64,
        /// Exponent p in (0, 1].
        exponent: f64,
    },
}

impl ExcavationCurrent {
    /// The excavation current (A) of a drum spinning at `w` (rad/s) with `area` (m^2) of
    /// regolith engaged by its scoops.
    pub fn current(&self, w: f64, area: f64) -> f64 {
        if area <= 0.0 || w <= 0.0 {
            return 0.0;
        }
        match *self {
            Self::Printed { gamma, alpha } => (gamma * w * area).powf(-alpha * w),
            Self::Monotone { k, exponent } => k * (w * area).powf(exponent),
        }
    }
}

/// Coefficients of the current and power model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PowerConfig {
    /// Battery voltage (V), constant: 28 (ours).
    pub voltage: f64,
    /// Battery capacity (Ah): 20 (ours).
    pub capacity_ah: f64,
    /// Hotel power: compute, radios (W): 20 (ours).
    pub hotel_w: f64,
    /// B: drum friction current per rad/s (A s): 0.15.
    pub drum_b: f64,
    /// C: drum current per kg of drum and regolith (A/kg): 0.12 (ours: a full drum pair's free
    /// current is 6.51 A at 5 rad/s, so a fixed setpoint below it raises the drums clear of the
    /// soil before they fill, as the paper's: "without manually incrementing the setpoint,
    /// RASSOR would slowly raise its arms over the course of excavation until the drums no
    /// longer engaged with the soil", Sec. VI).
    pub drum_c: f64,
    /// The excavation current.
    pub excavation: ExcavationCurrent,
    /// D: arm current per rad/s (A s): 2.0.
    pub arm_d: f64,
    /// E: arm current per kg m^2 of inertia at horizontal (A / (kg m^2)): 0.5.
    pub arm_e: f64,
    /// F: wheel power per m/s (W s / m): 120.
    pub wheel_f: f64,
}

impl Default for PowerConfig {
    fn default() -> Self {
        Self {
            voltage: 28.0,
            capacity_ah: 20.0,
            hotel_w: 20.0,
            drum_b: 0.15,
            drum_c: 0.12,
            excavation: ExcavationCurrent::Monotone { k: 60.0, exponent: 0.8 },
            arm_d: 2.0,
            arm_e: 0.5,
            wheel_f: 120.0,
        }
    }
}

impl PowerConfig {
    /// Checks the coefficients are finite and non-negative (voltage and capacity positive).
    pub fn validate(&self) -> Result<()> {
        let (k1, k2) = match self.excavation {
            ExcavationCurrent::Printed { gamma, alpha } => (gamma, alpha),
            ExcavationCurrent::Monotone { k, exponent } => (k, exponent),
        };
        let values =
            [self.hotel_w, self.drum_b, self.drum_c, self.arm_d, self.arm_e, self.wheel_f, k1, k2];
        if values.iter().any(|v| !(v.is_finite() && *v >= 0.0))
            || !(self.voltage.is_finite() && self.voltage > 0.0)
            || !(self.capacity_ah.is_finite() && self.capacity_ah > 0.0)
        {
            return Err(Error::InvalidConfig {
                field: "power".into(),
                reason: "coefficients must be finite and >= 0, voltage and capacity > 0".into(),
            });
        }
        Ok(())
    }

    /// Eq. (6)-(8): the current of one arm's drums spinning at `w` carrying `regolith` kg, with
    /// `area` m^2 engaged.
    pub fn drum_current(&self, w: f64, drum_mass: f64, regolith: f64, area: f64) -> f64 {
        let free = self.drum_b * w.abs() + self.drum_c * (drum_mass + regolith);
        free + self.excavation.current(w.abs(), area)
    }

    /// Eq. (9): the current of an arm moving at `w` rad/s with inertia `inertia` about its pivot
    /// at `theta` from the horizontal; zero at `w == 0`. The simulators charge it while the
    /// arm's servo is moving it, and nothing once its brake holds it.
    pub fn arm_current(&self, w: f64, inertia: f64, theta: f64) -> f64 {
        if w == 0.0 { 0.0 } else { self.arm_d * w.abs() + self.arm_e * inertia * theta.cos().abs() }
    }

    /// Eq. (10): wheel power at speed `v` (W).
    pub fn wheel_power(&self, v: f64) -> f64 {
        self.wheel_f * v.abs()
    }
}

/// A battery at constant voltage, tracked in ampere-hours.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Battery {
    /// Voltage (V).
    pub voltage: f64,
    /// Capacity (Ah).
    pub capacity_ah: f64,
    /// Charge drawn so far (Ah).
    pub used_ah: f64,
    /// Energy drawn so far (J).
    pub energy_j: f64,
}

impl Battery {
    /// A full battery.
    pub fn new(config: &PowerConfig) -> Self {
        Self {
            voltage: config.voltage,
            capacity_ah: config.capacity_ah,
            used_ah: 0.0,
            energy_j: 0.0,
        }
    }

    /// Draws `power` W for `dt` s.
    pub fn draw(&mut self, power: f64, dt: f64) {
        self.energy_j += power * dt;
        self.used_ah += power / self.voltage * dt / 3600.0;
    }

    /// Charge left (Ah).
    pub fn remaining_ah(&self) -> f64 {
        self.capacity_ah - self.used_ah
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotone_excavation_grows_with_area_and_printed_is_as_printed() {
        let m = ExcavationCurrent::Monotone { k: 60.0, exponent: 0.8 };
        assert_eq!(m.current(3.0, 0.0), 0.0);
        assert!(m.current(3.0, 0.002) > m.current(3.0, 0.001));
        let p = ExcavationCurrent::Printed { gamma: 2.0, alpha: 0.5 };
        let want = (2.0f64 * 3.0 * 0.01).powf(-0.5 * 3.0);
        assert!((p.current(3.0, 0.01) - want).abs() < 1e-12);
        assert_eq!(p.current(3.0, 0.0), 0.0);
    }

    #[test]
    fn battery_counts_ampere_hours() {
        let mut b = Battery::new(&PowerConfig::default());
        b.draw(28.0, 3600.0);
        assert!((b.used_ah - 1.0).abs() < 1e-12);
        assert!((b.remaining_ah() - 19.0).abs() < 1e-12);
        let bad = PowerConfig { voltage: 0.0, ..PowerConfig::default() };
        assert!(bad.validate().is_err());
    }
}
