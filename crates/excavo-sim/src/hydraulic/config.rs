//! The M545 machine description: geometry, linkages, actuators, pump, engine, oil and sensors.
//!
//! [`M545Config::default`] is our nominal machine. The paper gives only the machine type (Menzi
//! Muck M545, 12 t) and qualitative effects, so every number below is our estimate from public
//! data of 12 t walking excavators, chosen so that the effects the paper names (delays up to
//! 0.7 s, dead-zones, pump coupling, rpm sag, temperature dependence, friction, gravity) have
//! realistic sizes; docs/papers.md lists them. [`M545Config::sample_variant`] draws "another
//! machine of the same type" around it.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::{ChaCha8Rng, Error, Result};

/// A whole M545 arm: everything that differs between two machines of the type.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct M545Config {
    /// Link lengths, joint limits, masses and collision geometry.
    pub geometry: GeometryConfig,
    /// Cylinder-to-joint linkages of the three revolute joints (the telescope is direct).
    pub linkages: LinkagesConfig,
    /// One hydraulic actuator per joint.
    pub actuators: ActuatorsConfig,
    /// The pump all four actuators share.
    pub pump: PumpConfig,
    /// The diesel engine driving the pump.
    pub engine: EngineConfig,
    /// Hydraulic oil: temperature dependence and heating.
    pub oil: OilConfig,
    /// Sensor resolutions.
    pub sensors: SensorConfig,
    /// Internal integration substeps per 10 ms step (1 = 100 Hz, 4 = 400 Hz).
    pub substeps: u32,
}

/// Arm geometry in the cabin frame: x forward, z up, origin on the cabin's turn axis at the
/// chassis top. Joint order everywhere: boom, dipper, telescope, shovel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryConfig {
    /// Boom pivot position `[x, z]` (m).
    pub boom_pivot_m: [f64; 2],
    /// Boom pivot to dipper pivot (m).
    pub boom_length_m: f64,
    /// Dipper pivot to shovel pivot with the telescope retracted (m).
    pub dipper_length_m: f64,
    /// Shovel pivot to shovel contact point (tooth tip) (m).
    pub shovel_length_m: f64,
    /// Lower joint limits: boom (rad, from horizontal), dipper (rad, relative to the boom),
    /// telescope (m of extension), shovel (rad, relative to the dipper).
    pub joint_min: [f64; 4],
    /// Upper joint limits, same units as `joint_min`.
    pub joint_max: [f64; 4],
    /// How far beyond the joint limits the cylinders' mechanical end stops lie (rad or m).
    pub end_stop_margin: [f64; 4],
    /// Masses of boom, dipper + telescope, shovel (kg), each centred on its link.
    pub link_mass_kg: [f64; 3],
    /// Ground height in the cabin frame (m); below it is a ground collision.
    pub ground_z_m: f64,
    /// The cabin and chassis as a box `[x_min, x_max, z_min, z_max]` (m) that the dipper tip and
    /// shovel must stay out of (self-collision).
    pub cabin_box_m: [f64; 4],
}

/// The linkages turning cylinder length into joint angle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkagesConfig {
    /// Boom cylinder: a plain triangle between chassis and boom.
    pub boom: LinkageConfig,
    /// Dipper: the M545's non-standard linkage, a cylinder on a rocker coupled to the dipper.
    pub dipper: LinkageConfig,
    /// Shovel: cylinder on a lever coupled to the shovel, as on most excavators.
    pub shovel: LinkageConfig,
}

/// A cylinder spanning a triangle at a pivot, optionally followed by a four-bar.
///
/// The cylinder joins two mounts at distances `mount_a_m` and `mount_b_m` from a pivot; the
/// angle between them there is `offset_rad + theta`, where `theta` is the joint angle, or with a
/// four-bar the input (rocker) angle of the four-bar, whose output angle minus
/// `four_bar.output_offset_rad` is the joint angle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkageConfig {
    /// Pivot to the cylinder's first mount (m).
    pub mount_a_m: f64,
    /// Pivot to the cylinder's second mount (m).
    pub mount_b_m: f64,
    /// Triangle angle at the pivot when `theta` is zero (rad).
    pub offset_rad: f64,
    /// The four-bar between the rocker and the joint, if any.
    pub four_bar: Option<FourBarConfig>,
}

/// A planar four-bar: input pivot at the origin, output pivot at `(ground_m, 0)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FourBarConfig {
    /// Distance between the two pivots (m).
    pub ground_m: f64,
    /// Input (rocker) link length (m).
    pub input_m: f64,
    /// Coupler link length (m).
    pub coupler_m: f64,
    /// Output lever length (m).
    pub output_m: f64,
    /// Output angle at joint angle zero (rad).
    pub output_offset_rad: f64,
    /// Which of the two assembly branches the linkage is built in (`true`: the coupler's far end
    /// lies to the left of the line from the input crank tip to the output pivot).
    pub left_branch: bool,
}

/// The four actuators, one per joint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorsConfig {
    /// Boom cylinder.
    pub boom: ActuatorConfig,
    /// Dipper cylinder.
    pub dipper: ActuatorConfig,
    /// Telescope cylinder.
    pub telescope: ActuatorConfig,
    /// Shovel cylinder.
    pub shovel: ActuatorConfig,
}

impl ActuatorsConfig {
    /// The actuators in joint order.
    pub fn in_joint_order(&self) -> [&ActuatorConfig; 4] {
        [&self.boom, &self.dipper, &self.telescope, &self.shovel]
    }
}

/// One pilot-operated valve and its cylinder: setpoint -> pilot pressure -> spool flow -> motion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Transport delay from setpoint to pilot pressure (s).
    pub delay_s: f64,
    /// Time constant of the pilot pressure's first-order response at the reference temperature (s).
    pub pilot_time_constant_s: f64,
    /// Dead-zone of the main spool in setpoint units at the reference temperature (0..1).
    pub dead_zone: f64,
    /// Exponent of the spool's progressive opening (1 = linear).
    pub flow_exponent: f64,
    /// Flow at full opening with no load (m^3/s).
    pub max_flow_m3_s: f64,
    /// Piston-side area (extension) (m^2).
    pub piston_area_m2: f64,
    /// Rod-side (annulus) area (retraction) (m^2).
    pub rod_area_m2: f64,
    /// Time constant of cylinder velocity following the flow (inertia and oil compliance) (s).
    pub mechanical_time_constant_s: f64,
    /// Coulomb friction as a velocity deficit at the reference temperature (m/s).
    pub coulomb_velocity_m_s: f64,
    /// Breakaway (stiction) threshold: a stuck cylinder moves only above this flow velocity (m/s).
    pub stiction_velocity_m_s: f64,
    /// Viscous friction as a fraction of velocity lost at the reference temperature.
    pub viscous_ratio: f64,
}

/// The one pump feeding all four valves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PumpConfig {
    /// Displacement (m^3 per revolution); max flow = displacement x rpm / 60.
    pub displacement_m3_per_rev: f64,
    /// Supply pressure (Pa).
    pub supply_pressure_pa: f64,
    /// Pressure lost over valves and lines on top of the load pressure (Pa), for the power drawn.
    pub margin_pressure_pa: f64,
}

/// The diesel engine: a governor holding a setpoint, sagging under hydraulic load.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineConfig {
    /// Steady-state rpm drop per kW of hydraulic power.
    pub sag_rpm_per_kw: f64,
    /// Governor time constant (s).
    pub governor_time_constant_s: f64,
    /// Lowest rpm the engine reaches before stalling is prevented (rpm).
    pub min_rpm: f64,
}

/// Hydraulic oil: how temperature changes the hydraulics, and how the oil heats.
///
/// Relative viscosity `nu = exp(-viscosity_per_k * (T - reference_temp_c))` scales each effect
/// as `nu^exponent`: cold oil (nu > 1) slows the pilot stage, widens the dead-zone, lowers flow
/// and raises friction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OilConfig {
    /// Temperature at which the actuator parameters hold as written (deg C).
    pub reference_temp_c: f64,
    /// Viscosity-temperature coefficient (1/K).
    pub viscosity_per_k: f64,
    /// Exponent of nu on the pilot time constant.
    pub pilot_lag_exponent: f64,
    /// Exponent of nu on the dead-zone.
    pub dead_zone_exponent: f64,
    /// Exponent of nu on the flow gain (negative: thicker oil flows less).
    pub flow_exponent: f64,
    /// Exponent of nu on Coulomb and viscous friction.
    pub friction_exponent: f64,
    /// Fraction of hydraulic power turned into heat.
    pub heat_fraction: f64,
    /// Heat capacity of the oil circuit (J/K).
    pub heat_capacity_j_per_k: f64,
    /// Cooler conductance to ambient (W/K).
    pub cooling_w_per_k: f64,
}

/// Sensor resolutions (the machine quantises, the model learns from what it reads).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Draw-wire resolution on cylinder length (m); the paper's Sick sensors: 0.01 mm.
    pub cylinder_resolution_m: f64,
    /// Engine rpm resolution (J1939 EEC1: 0.125 rpm).
    pub rpm_resolution: f64,
    /// Oil temperature resolution (deg C).
    pub temp_resolution_c: f64,
}

/// The operating point a run starts from: not part of the machine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatingConditions {
    /// Engine speed setpoint (rpm).
    pub rpm_setpoint: f64,
    /// Ambient temperature (deg C).
    pub ambient_temp_c: f64,
    /// Oil temperature at the start (deg C).
    pub initial_oil_temp_c: f64,
    /// Joint positions at the start (boom, dipper, telescope, shovel).
    pub initial_joints: [f64; 4],
}

impl Default for OperatingConditions {
    fn default() -> Self {
        Self {
            rpm_setpoint: 1800.0,
            ambient_temp_c: 20.0,
            initial_oil_temp_c: 40.0,
            initial_joints: [0.5, -1.2, 0.3, 0.2],
        }
    }
}

impl Default for M545Config {
    fn default() -> Self {
        let actuator = |delay_s, max_flow_l_min: f64, bore_m: f64, rod_m: f64| {
            let piston = std::f64::consts::PI * bore_m * bore_m / 4.0;
            ActuatorConfig {
                delay_s,
                pilot_time_constant_s: 0.12,
                dead_zone: 0.18,
                flow_exponent: 1.5,
                max_flow_m3_s: max_flow_l_min / 60_000.0,
                piston_area_m2: piston,
                rod_area_m2: piston - std::f64::consts::PI * rod_m * rod_m / 4.0,
                mechanical_time_constant_s: 0.06,
                coulomb_velocity_m_s: 0.004,
                stiction_velocity_m_s: 0.008,
                viscous_ratio: 0.05,
            }
        };
        Self {
            geometry: GeometryConfig {
                boom_pivot_m: [0.55, 0.45],
                boom_length_m: 3.2,
                dipper_length_m: 1.9,
                shovel_length_m: 1.1,
                joint_min: [-0.45, -2.7, 0.05, -1.9],
                joint_max: [1.05, -0.55, 1.5, 0.7],
                end_stop_margin: [0.05, 0.05, 0.03, 0.05],
                link_mass_kg: [1200.0, 850.0, 450.0],
                ground_z_m: -1.8,
                cabin_box_m: [-1.6, 1.3, -1.8, 2.6],
            },
            linkages: LinkagesConfig {
                boom: LinkageConfig {
                    mount_a_m: 0.9,
                    mount_b_m: 1.3,
                    offset_rad: 1.2,
                    four_bar: None,
                },
                dipper: LinkageConfig {
                    mount_a_m: 0.908,
                    mount_b_m: 0.794,
                    offset_rad: -0.619,
                    four_bar: Some(FourBarConfig {
                        ground_m: 0.457,
                        input_m: 0.489,
                        coupler_m: 0.614,
                        output_m: 0.382,
                        output_offset_rad: 3.083,
                        left_branch: true,
                    }),
                },
                shovel: LinkageConfig {
                    mount_a_m: 0.457,
                    mount_b_m: 0.434,
                    offset_rad: -0.674,
                    four_bar: Some(FourBarConfig {
                        ground_m: 0.512,
                        input_m: 0.59,
                        coupler_m: 0.849,
                        output_m: 0.259,
                        output_offset_rad: 1.874,
                        left_branch: true,
                    }),
                },
            },
            actuators: ActuatorsConfig {
                boom: actuator(0.25, 160.0, 0.125, 0.07),
                dipper: actuator(0.35, 120.0, 0.11, 0.06),
                telescope: actuator(0.7, 90.0, 0.09, 0.05),
                shovel: actuator(0.45, 90.0, 0.09, 0.05),
            },
            pump: PumpConfig {
                displacement_m3_per_rev: 110e-6,
                supply_pressure_pa: 25e6,
                margin_pressure_pa: 3e6,
            },
            engine: EngineConfig {
                sag_rpm_per_kw: 3.0,
                governor_time_constant_s: 0.6,
                min_rpm: 900.0,
            },
            oil: OilConfig {
                reference_temp_c: 50.0,
                viscosity_per_k: 0.03,
                pilot_lag_exponent: 0.5,
                dead_zone_exponent: 0.25,
                flow_exponent: -0.2,
                friction_exponent: 0.6,
                heat_fraction: 0.25,
                heat_capacity_j_per_k: 2.0e5,
                cooling_w_per_k: 250.0,
            },
            sensors: SensorConfig {
                cylinder_resolution_m: 1e-5,
                rpm_resolution: 0.125,
                temp_resolution_c: 0.1,
            },
            substeps: 2,
        }
    }
}

/// How far a sampled machine may differ from nominal: each parameter is scaled by
/// `1 + spread * U(-1, 1)`, independently.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariationConfig {
    /// Relative spread of geometry, linkages and masses (manufacturing tolerance, bending).
    pub geometry: f64,
    /// Relative spread of every hydraulic, engine and oil parameter (wear, valve tolerance).
    pub hydraulics: f64,
}

impl GeometryConfig {
    /// Joint `j`'s end stops: its limits widened by `end_stop_margin` (where the cylinder's
    /// stroke ends).
    pub fn end_stops(&self, j: usize) -> (f64, f64) {
        (self.joint_min[j] - self.end_stop_margin[j], self.joint_max[j] + self.end_stop_margin[j])
    }

    /// Checks lengths, masses, the cabin box and the joint limits (finite, ordered, the
    /// telescope's end stop at extension >= 0).
    pub fn validate(&self) -> Result<()> {
        let geo = self;
        positive("geometry.boom_length_m", geo.boom_length_m)?;
        positive("geometry.dipper_length_m", geo.dipper_length_m)?;
        positive("geometry.shovel_length_m", geo.shovel_length_m)?;
        finite("geometry.ground_z_m", geo.ground_z_m)?;
        for (i, x) in geo.boom_pivot_m.iter().enumerate() {
            finite(&format!("geometry.boom_pivot_m[{i}]"), *x)?;
        }
        for (i, m) in geo.link_mass_kg.iter().enumerate() {
            non_negative(&format!("geometry.link_mass_kg[{i}]"), *m)?;
        }
        for (i, x) in geo.cabin_box_m.iter().enumerate() {
            finite(&format!("geometry.cabin_box_m[{i}]"), *x)?;
        }
        if geo.cabin_box_m[0] >= geo.cabin_box_m[1] || geo.cabin_box_m[2] >= geo.cabin_box_m[3] {
            return Err(Error::invalid_config(
                "geometry.cabin_box_m",
                "needs x_min < x_max and z_min < z_max",
            ));
        }
        for j in 0..4 {
            finite(&format!("geometry.joint_min[{j}]"), geo.joint_min[j])?;
            finite(&format!("geometry.joint_max[{j}]"), geo.joint_max[j])?;
            non_negative(&format!("geometry.end_stop_margin[{j}]"), geo.end_stop_margin[j])?;
            if geo.joint_min[j] >= geo.joint_max[j] {
                return Err(Error::invalid_config(
                    format!("geometry.joint_min[{j}]"),
                    format!(
                        "must be below joint_max ({} >= {})",
                        geo.joint_min[j], geo.joint_max[j]
                    ),
                ));
            }
        }
        if geo.joint_min[2] - geo.end_stop_margin[2] < 0.0 {
            return Err(Error::invalid_config(
                "geometry.joint_min[2]",
                "the telescope's end stop (joint_min - end_stop_margin) must be at extension >= 0",
            ));
        }
        Ok(())
    }
}

impl VariationConfig {
    /// Checks both spreads are finite and in [0, 1).
    pub fn validate(&self) -> Result<()> {
        for (field, spread) in [("geometry", self.geometry), ("hydraulics", self.hydraulics)] {
            if !(spread.is_finite() && (0.0..1.0).contains(&spread)) {
                return Err(Error::invalid_config(
                    format!("variation.{field}"),
                    format!("must be finite and in [0, 1), got {spread}"),
                ));
            }
        }
        Ok(())
    }
}

impl Default for VariationConfig {
    fn default() -> Self {
        Self { geometry: 0.005, hydraulics: 0.1 }
    }
}

impl M545Config {
    /// Another machine of the same type: every real-valued parameter drawn around this one.
    ///
    /// Geometry and linkages get `variation.geometry`, everything hydraulic gets
    /// `variation.hydraulics`; joint limits, collision geometry, sensor resolutions, branch
    /// choices and the substep count are properties of the type and stay. The result is
    /// validated, so a spread that breaks a linkage is an error, not a broken machine.
    pub fn sample_variant(
        &self,
        variation: &VariationConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        variation.validate()?;
        let mut out = self.clone();
        let mut scale =
            |x: &mut f64, spread: f64| *x *= 1.0 + spread * rng.random_range(-1.0..=1.0);
        let g = variation.geometry;
        let h = variation.hydraulics;
        let geo = &mut out.geometry;
        for x in geo.boom_pivot_m.iter_mut().chain(geo.link_mass_kg.iter_mut()) {
            scale(x, g);
        }
        for x in [&mut geo.boom_length_m, &mut geo.dipper_length_m, &mut geo.shovel_length_m] {
            scale(x, g);
        }
        for linkage in [&mut out.linkages.boom, &mut out.linkages.dipper, &mut out.linkages.shovel]
        {
            for x in [&mut linkage.mount_a_m, &mut linkage.mount_b_m, &mut linkage.offset_rad] {
                scale(x, g);
            }
            if let Some(fb) = &mut linkage.four_bar {
                for x in [
                    &mut fb.ground_m,
                    &mut fb.input_m,
                    &mut fb.coupler_m,
                    &mut fb.output_m,
                    &mut fb.output_offset_rad,
                ] {
                    scale(x, g);
                }
            }
        }
        let acts = &mut out.actuators;
        for a in [&mut acts.boom, &mut acts.dipper, &mut acts.telescope, &mut acts.shovel] {
            for x in [
                &mut a.delay_s,
                &mut a.pilot_time_constant_s,
                &mut a.dead_zone,
                &mut a.flow_exponent,
                &mut a.max_flow_m3_s,
                &mut a.piston_area_m2,
                &mut a.rod_area_m2,
                &mut a.mechanical_time_constant_s,
                &mut a.coulomb_velocity_m_s,
                &mut a.stiction_velocity_m_s,
                &mut a.viscous_ratio,
            ] {
                scale(x, h);
            }
        }
        let p = &mut out.pump;
        let e = &mut out.engine;
        let o = &mut out.oil;
        for x in [
            &mut p.displacement_m3_per_rev,
            &mut p.supply_pressure_pa,
            &mut p.margin_pressure_pa,
            &mut e.sag_rpm_per_kw,
            &mut e.governor_time_constant_s,
            &mut o.reference_temp_c,
            &mut o.viscosity_per_k,
            &mut o.pilot_lag_exponent,
            &mut o.dead_zone_exponent,
            &mut o.flow_exponent,
            &mut o.friction_exponent,
            &mut o.heat_fraction,
            &mut o.heat_capacity_j_per_k,
            &mut o.cooling_w_per_k,
        ] {
            scale(x, h);
        }
        out.validate()?;
        Ok(out)
    }

    /// Checks every value: finite, in range, and linkages that assemble and move monotonically
    /// over the whole joint range. The error names the field.
    pub fn validate(&self) -> Result<()> {
        self.geometry.validate()?;
        super::cylinders::CylinderMap::new(self)?;
        let names = ["boom", "dipper", "telescope", "shovel"];
        for (name, a) in names.iter().zip(self.actuators.in_joint_order()) {
            let f = |field: &str| format!("actuators.{name}.{field}");
            non_negative(&f("delay_s"), a.delay_s)?;
            if a.delay_s > 5.0 {
                return Err(Error::invalid_config(f("delay_s"), "longer than 5 s"));
            }
            positive(&f("pilot_time_constant_s"), a.pilot_time_constant_s)?;
            if !(a.dead_zone.is_finite() && (0.0..0.9).contains(&a.dead_zone)) {
                return Err(Error::invalid_config(
                    f("dead_zone"),
                    format!("must be in [0, 0.9), got {}", a.dead_zone),
                ));
            }
            positive(&f("flow_exponent"), a.flow_exponent)?;
            positive(&f("max_flow_m3_s"), a.max_flow_m3_s)?;
            positive(&f("piston_area_m2"), a.piston_area_m2)?;
            positive(&f("rod_area_m2"), a.rod_area_m2)?;
            if a.rod_area_m2 > a.piston_area_m2 {
                return Err(Error::invalid_config(f("rod_area_m2"), "larger than the piston area"));
            }
            positive(&f("mechanical_time_constant_s"), a.mechanical_time_constant_s)?;
            non_negative(&f("coulomb_velocity_m_s"), a.coulomb_velocity_m_s)?;
            non_negative(&f("stiction_velocity_m_s"), a.stiction_velocity_m_s)?;
            non_negative(&f("viscous_ratio"), a.viscous_ratio)?;
        }
        positive("pump.displacement_m3_per_rev", self.pump.displacement_m3_per_rev)?;
        positive("pump.supply_pressure_pa", self.pump.supply_pressure_pa)?;
        non_negative("pump.margin_pressure_pa", self.pump.margin_pressure_pa)?;
        non_negative("engine.sag_rpm_per_kw", self.engine.sag_rpm_per_kw)?;
        positive("engine.governor_time_constant_s", self.engine.governor_time_constant_s)?;
        positive("engine.min_rpm", self.engine.min_rpm)?;
        let o = &self.oil;
        finite("oil.reference_temp_c", o.reference_temp_c)?;
        non_negative("oil.viscosity_per_k", o.viscosity_per_k)?;
        finite("oil.pilot_lag_exponent", o.pilot_lag_exponent)?;
        finite("oil.dead_zone_exponent", o.dead_zone_exponent)?;
        finite("oil.flow_exponent", o.flow_exponent)?;
        finite("oil.friction_exponent", o.friction_exponent)?;
        if !(o.heat_fraction.is_finite() && (0.0..=1.0).contains(&o.heat_fraction)) {
            return Err(Error::invalid_config("oil.heat_fraction", "must be in [0, 1]"));
        }
        positive("oil.heat_capacity_j_per_k", o.heat_capacity_j_per_k)?;
        non_negative("oil.cooling_w_per_k", o.cooling_w_per_k)?;
        positive("sensors.cylinder_resolution_m", self.sensors.cylinder_resolution_m)?;
        non_negative("sensors.rpm_resolution", self.sensors.rpm_resolution)?;
        non_negative("sensors.temp_resolution_c", self.sensors.temp_resolution_c)?;
        if !(1..=100).contains(&self.substeps) {
            return Err(Error::invalid_config(
                "substeps",
                format!("must be 1..=100, got {}", self.substeps),
            ));
        }
        Ok(())
    }
}

impl OperatingConditions {
    /// Checks the conditions against a machine: finite values, joints inside the limits.
    pub fn validate(&self, machine: &M545Config) -> Result<()> {
        positive("conditions.rpm_setpoint", self.rpm_setpoint)?;
        if self.rpm_setpoint < machine.engine.min_rpm {
            return Err(Error::invalid_config("conditions.rpm_setpoint", "below engine.min_rpm"));
        }
        finite("conditions.ambient_temp_c", self.ambient_temp_c)?;
        finite("conditions.initial_oil_temp_c", self.initial_oil_temp_c)?;
        for j in 0..4 {
            let q = self.initial_joints[j];
            let (lo, hi) = (machine.geometry.joint_min[j], machine.geometry.joint_max[j]);
            if !(q.is_finite() && q >= lo && q <= hi) {
                return Err(Error::invalid_config(
                    format!("conditions.initial_joints[{j}]"),
                    format!("{q} is outside the joint limits [{lo}, {hi}]"),
                ));
            }
        }
        Ok(())
    }
}

fn finite(field: &str, x: f64) -> Result<()> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid_config(field, format!("must be finite, got {x}")))
    }
}

fn positive(field: &str, x: f64) -> Result<()> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid_config(field, format!("must be finite and > 0, got {x}")))
    }
}

fn non_negative(field: &str, x: f64) -> Result<()> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(Error::invalid_config(field, format!("must be finite and >= 0, got {x}")))
    }
}
