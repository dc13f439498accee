//! The ground-truth M545: four pilot-operated hydraulic actuators on one pump, stepped at 100 Hz.
//!
//! Per joint and substep: setpoint `u` -> transport delay -> first-order pilot pressure -> main
//! spool opening (dead-zone, saturation, progressive gain) -> flow, scaled by the load pressure
//! (gravity) and by the pump's capacity shared among all four valves -> cylinder velocity through
//! the direction-dependent piston areas, with Coulomb, viscous and stiction friction -> cylinder
//! length, clamped at the end stops -> joint position through the linkage. The engine sags under
//! the hydraulic power and recovers through its governor; the oil heats with the power lost and
//! changes viscosity, which moves pilot lag, dead-zone, flow gain and friction.
//!
//! Positive `u` always moves a joint towards larger joint position (the valves are plumbed that
//! way), whatever the linkage's sign.

use serde::{Deserialize, Serialize};

use super::config::{ActuatorConfig, M545Config, OperatingConditions};
use super::cylinders::CylinderMap;
use super::kinematics::{ArmKinematics, ArmPoints};
use crate::Result;

/// The control and sensor period of the machine (s): 100 Hz as on the M545.
pub const STEP_S: f64 = 0.01;

/// What the machine's sensors report after a step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct M545Readings {
    /// Time of the reading (s since start).
    pub time_s: f64,
    /// Joint positions from the quantised draw-wire lengths through the linkages.
    pub joint_pos: [f64; 4],
    /// Joint velocities by differentiating `joint_pos` over one step.
    pub joint_vel: [f64; 4],
    /// Draw-wire cylinder lengths, quantised (m); the telescope's is its extension.
    pub cylinder_m: [f64; 4],
    /// Engine speed (rpm), quantised.
    pub engine_rpm: f64,
    /// Hydraulic oil temperature (deg C), quantised.
    pub oil_temp_c: f64,
}

/// Actuator parameters at the current oil temperature (refreshed when it changes).
#[derive(Clone, Copy, Debug, Default)]
struct WarmParams {
    temp_c: f64,
    pilot_alpha: f64,
    dead_zone: f64,
    flow_gain: f64,
    coulomb_m_s: f64,
    stiction_m_s: f64,
    viscous: f64,
}

/// Temperature change (K) below which the temperature-dependent parameters are not recomputed.
const TEMP_REFRESH_K: f64 = 0.01;

/// The simulated machine: state, parameters and sensors.
#[derive(Clone, Debug)]
pub struct M545 {
    config: M545Config,
    conditions: OperatingConditions,
    kinematics: ArmKinematics,
    cylinders: CylinderMap,
    /// Mechanical end stops as cylinder lengths `(min, max)`.
    strokes: [(f64, f64); 4],
    /// +1 or -1: the sign of dq/dL, so that positive `u` increases the joint position.
    valve_sign: [f64; 4],
    /// `1 - exp(-h / tau)` of each cylinder's velocity lag at the substep `h`.
    mech_alpha: [f64; 4],
    warm: [WarmParams; 4],
    step_idx: u64,
    cylinder_m: [f64; 4],
    cylinder_vel: [f64; 4],
    /// True joint positions and dq/dL at the current cylinder lengths.
    true_q: [f64; 4],
    dq_dl: [f64; 4],
    pilot: [f64; 4],
    stuck: [bool; 4],
    rpm: f64,
    oil_temp_c: f64,
    /// Ring buffer of past commands, one per step; index `k % len` holds step k's command.
    history: Vec<[f64; 4]>,
    measured_q: [f64; 4],
    last_readings: M545Readings,
    rejected_commands: u64,
    last_power_w: f64,
}

impl M545 {
    /// A machine at rest in the given conditions. Fails on an invalid config or conditions.
    pub fn new(config: M545Config, conditions: OperatingConditions) -> Result<Self> {
        config.validate()?;
        conditions.validate(&config)?;
        let cylinders = CylinderMap::new(&config)?;
        let mut strokes = [(0.0, 0.0); 4];
        let mut valve_sign = [1.0; 4];
        for j in 0..4 {
            let (lo, hi) = config.geometry.end_stops(j);
            // Validated linkages assemble over the whole range, so these lengths exist.
            let (a, b) = (
                cylinders.length(j, lo).unwrap_or(f64::NAN),
                cylinders.length(j, hi).unwrap_or(f64::NAN),
            );
            strokes[j] = (a.min(b), a.max(b));
            valve_sign[j] = if b >= a { 1.0 } else { -1.0 };
        }
        let h = STEP_S / f64::from(config.substeps);
        let acts = config.actuators.in_joint_order();
        let mech_alpha = acts.map(|a| 1.0 - (-h / a.mechanical_time_constant_s).exp());
        let max_delay = acts.iter().map(|a| a.delay_s).fold(0.0, f64::max);
        let history_len = (max_delay / STEP_S).ceil() as usize + 2;
        let kinematics = ArmKinematics::new(config.geometry.clone());
        let mut machine = Self {
            kinematics,
            cylinders,
            strokes,
            valve_sign,
            mech_alpha,
            warm: [WarmParams::default(); 4],
            step_idx: 0,
            cylinder_m: [0.0; 4],
            cylinder_vel: [0.0; 4],
            true_q: [0.0; 4],
            dq_dl: [0.0; 4],
            pilot: [0.0; 4],
            stuck: [true; 4],
            rpm: conditions.rpm_setpoint,
            oil_temp_c: conditions.initial_oil_temp_c,
            history: vec![[0.0; 4]; history_len],
            measured_q: [0.0; 4],
            last_readings: M545Readings {
                time_s: 0.0,
                joint_pos: [0.0; 4],
                joint_vel: [0.0; 4],
                cylinder_m: [0.0; 4],
                engine_rpm: 0.0,
                oil_temp_c: 0.0,
            },
            rejected_commands: 0,
            last_power_w: 0.0,
            config,
            conditions,
        };
        for j in 0..4 {
            let q = machine.conditions.initial_joints[j];
            machine.cylinder_m[j] = machine.cylinders.length(j, q).unwrap_or(f64::NAN);
        }
        machine.update_truth();
        machine.refresh_warm_params(true);
        machine.measured_q = machine.measure_joints();
        machine.last_readings = machine.read_sensors([0.0; 4]);
        Ok(machine)
    }

    /// The machine's parameters.
    pub fn config(&self) -> &M545Config {
        &self.config
    }

    /// The conditions the machine was started in.
    pub fn conditions(&self) -> &OperatingConditions {
        &self.conditions
    }

    /// The arm's kinematics.
    pub fn kinematics(&self) -> &ArmKinematics {
        &self.kinematics
    }

    /// The latest sensor readings (at construction: the initial state, zero velocity).
    pub fn readings(&self) -> &M545Readings {
        &self.last_readings
    }

    /// True joint positions (not quantised), for evaluation.
    pub fn true_joint_positions(&self) -> [f64; 4] {
        self.true_q
    }

    /// True arm points (shovel contact and pivots), for evaluation.
    pub fn true_points(&self) -> ArmPoints {
        self.kinematics.points(&self.true_joint_positions())
    }

    /// Cylinder end stops as lengths `(min, max)` (m), joint order.
    pub fn strokes(&self) -> [(f64, f64); 4] {
        self.strokes
    }

    /// Hydraulic power drawn in the last step (W).
    pub fn hydraulic_power_w(&self) -> f64 {
        self.last_power_w
    }

    /// Commands that were not finite and were replaced by 0 (neutral).
    pub fn rejected_commands(&self) -> u64 {
        self.rejected_commands
    }

    /// Steps taken since construction.
    pub fn step_count(&self) -> u64 {
        self.step_idx
    }

    /// Applies valve setpoints `u` for one 10 ms step and returns the new readings.
    ///
    /// Setpoints are clamped to [-1, 1]; a non-finite setpoint is replaced by 0 (valve closed)
    /// and counted in [`rejected_commands`](Self::rejected_commands). Never fails.
    pub fn step(&mut self, u: [f64; 4]) -> M545Readings {
        let mut command = u;
        for c in &mut command {
            if !c.is_finite() {
                *c = 0.0;
                self.rejected_commands += 1;
            }
            *c = c.clamp(-1.0, 1.0);
        }
        let len = self.history.len();
        self.history[(self.step_idx as usize) % len] = command;
        self.refresh_warm_params(false);

        // Loads change slowly against 10 ms: evaluate once per step.
        let gravity = self.kinematics.gravity_forces(&self.true_q);
        let supply = self.config.pump.supply_pressure_pa;
        let margin = self.config.pump.margin_pressure_pa;
        let acts = self.config.actuators.in_joint_order().map(|a| *a);
        let mut load_pa = [[0.0; 2]; 4];
        let mut flow_factor = [[0.0; 2]; 4];
        for j in 0..4 {
            // Gravity force along cylinder extension, and the pressure it puts on each side.
            let f_ext = gravity[j] * self.dq_dl[j];
            let extend = -f_ext / acts[j].piston_area_m2;
            let retract = f_ext / acts[j].rod_area_m2;
            load_pa[j] = [extend, retract];
            flow_factor[j] =
                [extend, retract].map(|p| ((supply - p) / supply).clamp(0.02, 2.0).sqrt());
        }

        let substeps = self.config.substeps;
        let h = STEP_S / f64::from(substeps);
        let t0 = self.step_idx as f64 * STEP_S;
        let mut energy_j = 0.0;
        for s in 0..substeps {
            let t = t0 + f64::from(s) * h;
            let mut demand = [0.0; 4];
            for j in 0..4 {
                let delayed = self.delayed_command(j, t, acts[j].delay_s);
                let w = &self.warm[j];
                self.pilot[j] += (delayed - self.pilot[j]) * w.pilot_alpha;
                let x = self.pilot[j];
                let opening = ((x.abs() - w.dead_zone) / (1.0 - w.dead_zone)).clamp(0.0, 1.0);
                if opening > 0.0 {
                    let dir = x.signum() * self.valve_sign[j];
                    let side = usize::from(dir < 0.0);
                    demand[j] = dir
                        * acts[j].max_flow_m3_s
                        * opening.powf(acts[j].flow_exponent)
                        * w.flow_gain
                        * flow_factor[j][side];
                }
            }
            let total: f64 = demand.iter().map(|d| d.abs()).sum();
            // The pump turns with the engine: a sagging engine delivers less flow.
            let pump_max = self.config.pump.displacement_m3_per_rev * self.rpm / 60.0;
            let share = if total > pump_max { pump_max / total } else { 1.0 };
            let mut power_w = 0.0;
            for j in 0..4 {
                let flow = demand[j] * share;
                let side = usize::from(flow < 0.0);
                power_w += flow.abs() * (load_pa[j][side].max(0.0) + margin);
                let area = if flow >= 0.0 { acts[j].piston_area_m2 } else { acts[j].rod_area_m2 };
                self.move_cylinder(j, flow / area, h);
            }
            energy_j += power_w * h;
            let e = &self.config.engine;
            let target = self.conditions.rpm_setpoint - e.sag_rpm_per_kw * power_w / 1000.0;
            self.rpm += (target - self.rpm) * (1.0 - (-h / e.governor_time_constant_s).exp());
            self.rpm = self.rpm.max(e.min_rpm);
        }
        self.last_power_w = energy_j / STEP_S;
        let o = &self.config.oil;
        let heat_w = o.heat_fraction * self.last_power_w
            - o.cooling_w_per_k * (self.oil_temp_c - self.conditions.ambient_temp_c);
        self.oil_temp_c += heat_w * STEP_S / o.heat_capacity_j_per_k;

        self.update_truth();
        self.step_idx += 1;
        let previous = self.measured_q;
        self.measured_q = self.measure_joints();
        let mut readings = self.read_sensors(previous);
        readings.time_s = self.step_idx as f64 * STEP_S;
        self.last_readings = readings;
        readings
    }

    /// Cylinder velocity follows the flow velocity through friction and the mechanical lag.
    fn move_cylinder(&mut self, j: usize, flow_velocity: f64, h: f64) {
        let w = &self.warm[j];
        if self.stuck[j] {
            if flow_velocity.abs() <= w.stiction_m_s {
                self.cylinder_vel[j] = 0.0;
                return;
            }
            self.stuck[j] = false;
        }
        let target = flow_velocity.signum() * (flow_velocity.abs() - w.coulomb_m_s).max(0.0)
            / (1.0 + w.viscous);
        let v = self.cylinder_vel[j] + (target - self.cylinder_vel[j]) * self.mech_alpha[j];
        if target == 0.0 && v.abs() < 1e-4 {
            self.stuck[j] = true;
            self.cylinder_vel[j] = 0.0;
            return;
        }
        let (lo, hi) = self.strokes[j];
        let next = self.cylinder_m[j] + v * h;
        if next <= lo || next >= hi {
            self.cylinder_m[j] = next.clamp(lo, hi);
            self.cylinder_vel[j] = 0.0;
        } else {
            self.cylinder_m[j] = next;
            self.cylinder_vel[j] = v;
        }
    }

    /// The command joint `j` sees at time `t` after its transport delay (zero before the start).
    fn delayed_command(&self, j: usize, t: f64, delay_s: f64) -> f64 {
        let k = ((t - delay_s) / STEP_S + 1e-9).floor();
        if k < 0.0 {
            return 0.0;
        }
        let len = self.history.len();
        self.history[(k as usize) % len][j]
    }

    fn refresh_warm_params(&mut self, force: bool) {
        let temp = self.oil_temp_c;
        if !force && (temp - self.warm[0].temp_c).abs() < TEMP_REFRESH_K {
            return;
        }
        let o = &self.config.oil;
        let nu = (-o.viscosity_per_k * (temp - o.reference_temp_c)).exp();
        let h = STEP_S / f64::from(self.config.substeps);
        let acts = self.config.actuators.in_joint_order();
        self.warm = acts.map(|a: &ActuatorConfig| {
            let friction = nu.powf(o.friction_exponent);
            WarmParams {
                temp_c: temp,
                pilot_alpha: 1.0
                    - (-h / (a.pilot_time_constant_s * nu.powf(o.pilot_lag_exponent))).exp(),
                dead_zone: (a.dead_zone * nu.powf(o.dead_zone_exponent)).min(0.9),
                flow_gain: nu.powf(o.flow_exponent),
                coulomb_m_s: a.coulomb_velocity_m_s * friction,
                stiction_m_s: a.stiction_velocity_m_s * friction,
                viscous: a.viscous_ratio * friction,
            }
        });
    }

    fn update_truth(&mut self) {
        for j in 0..4 {
            (self.true_q[j], self.dq_dl[j]) = self.cylinders.map(j).eval(self.cylinder_m[j]);
        }
    }

    fn quantised_lengths(&self) -> [f64; 4] {
        let res = self.config.sensors.cylinder_resolution_m;
        self.cylinder_m.map(|l| (l / res).round() * res)
    }

    fn measure_joints(&self) -> [f64; 4] {
        let lengths = self.quantised_lengths();
        std::array::from_fn(|j| self.cylinders.map(j).joint(lengths[j]))
    }

    fn read_sensors(&self, previous_q: [f64; 4]) -> M545Readings {
        let s = &self.config.sensors;
        let quantise = |x: f64, res: f64| if res > 0.0 { (x / res).round() * res } else { x };
        let mut joint_vel = [0.0; 4];
        if self.step_idx > 0 {
            for j in 0..4 {
                joint_vel[j] = (self.measured_q[j] - previous_q[j]) / STEP_S;
            }
        }
        M545Readings {
            time_s: self.step_idx as f64 * STEP_S,
            joint_pos: self.measured_q,
            joint_vel,
            cylinder_m: self.quantised_lengths(),
            engine_rpm: quantise(self.rpm, s.rpm_resolution),
            oil_temp_c: quantise(self.oil_temp_c, s.temp_resolution_c),
        }
    }
}
