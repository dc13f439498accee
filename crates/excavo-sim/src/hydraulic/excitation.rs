//! The paper's data-collection excitation (Sec. III-B): a base signal covering each joint's range
//! plus the frequency- and amplitude-modulated sine of equation (1).
//!
//! The base signal is "manual" for boom and dipper — here a scripted operator who picks target
//! positions and drives to them with a smoothed, saturated stick — and randomised ramps for
//! telescope and shovel. Like the paper's operator, the script keeps the arm clear of the ground
//! and of the cabin: when a short look-ahead of the arm comes too close, it folds the arm or
//! raises the boom, or swings the dipper out. The bottom of the boom's range is clear only with
//! the arm folded, so the operator folds it for low boom targets.
//!
//! Now and then the operator rests (ours: the paper's Fig. 5 does not show it, but an operator
//! recording for 2 h stops): every valve closed, the sine paused, for a few seconds. The
//! recording then holds the machine standing still with closed valves, the state the learned
//! simulator's episodes start from.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::machine::{M545, M545Readings, STEP_S};
use super::record::M545Sample;
use crate::{ChaCha8Rng, Error, Result};

/// Parameters of the excitation. [`Default`] gives the paper's eq. (1) and our operator script;
/// a config file may give only the fields it changes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExcitationConfig {
    /// How long to record (s); the paper recorded 2 h = 7200 s.
    pub duration_s: f64,
    /// Amplitude of the modulated sine (eq. 1: 0.3).
    pub sine_amplitude: f64,
    /// Largest stick deflection of the scripted operator (boom, dipper).
    pub manual_stick_max: f64,
    /// Operator's stick per unit of joint-position error (1/rad).
    pub manual_gain: f64,
    /// Stick deflection the operator adds in the direction of the error: the valves move
    /// nothing below about 0.2, and an operator who knows it does not stall short of a target.
    pub manual_breakaway: f64,
    /// Time constant of the operator's thumb smoothing the stick (s).
    pub manual_smoothing_s: f64,
    /// Range of how long the operator holds a target before picking the next (s).
    pub manual_hold_s: [f64; 2],
    /// The operator gives up on a target not reached within this time (s).
    pub manual_timeout_s: f64,
    /// Range of ramp durations for telescope and shovel (s).
    pub ramp_duration_s: [f64; 2],
    /// Largest ramp level for telescope and shovel.
    pub ramp_level_max: f64,
    /// Distance from the joint limits at which targets stop and ramps turn back (rad or m),
    /// joint order.
    pub limit_margin: [f64; 4],
    /// Clearance to the ground and the cabin below which the operator intervenes (m); half of
    /// it to the cabin with the arm folded, which brings the shovel that close.
    pub clearance_m: f64,
    /// Boom targets below this angle (rad) are reached with the arm folded (dipper at
    /// `fold_dipper_rad`, telescope in, shovel curled): the bottom of the boom's range is clear
    /// of the ground and the cabin only so.
    pub fold_below_rad: f64,
    /// The dipper's angle in the folded posture (rad).
    pub fold_dipper_rad: f64,
    /// How far ahead the operator extrapolates the arm's motion (s).
    pub lookahead_s: f64,
    /// Range of how long the operator works between two rests (s).
    pub rest_every_s: [f64; 2],
    /// Range of how long a rest lasts (s); `[0, 0]`: no rests (eq. 1 without a pause).
    pub rest_s: [f64; 2],
}

impl Default for ExcitationConfig {
    fn default() -> Self {
        Self {
            duration_s: 7200.0,
            sine_amplitude: 0.3,
            manual_stick_max: 0.8,
            manual_gain: 2.5,
            manual_breakaway: 0.25,
            manual_smoothing_s: 0.3,
            manual_hold_s: [0.5, 4.0],
            manual_timeout_s: 15.0,
            ramp_duration_s: [1.0, 5.0],
            ramp_level_max: 0.75,
            limit_margin: [0.04, 0.08, 0.08, 0.1],
            clearance_m: 0.4,
            fold_below_rad: -0.1,
            fold_dipper_rad: -2.5,
            lookahead_s: 0.8,
            rest_every_s: [30.0, 90.0],
            rest_s: [2.0, 6.0],
        }
    }
}

impl ExcitationConfig {
    /// Checks that every value is finite and in range.
    pub fn validate(&self) -> Result<()> {
        let check = |field: &str, ok: bool| {
            if ok {
                Ok(())
            } else {
                Err(Error::invalid_config(
                    format!("excitation.{field}"),
                    "out of range or not finite",
                ))
            }
        };
        let range_ok =
            |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && 0.0 < r[0] && r[0] <= r[1];
        check(
            "duration_s",
            self.duration_s.is_finite()
                && self.duration_s >= MIN_DURATION_S
                && self.duration_s <= MAX_DURATION_S,
        )?;
        check(
            "sine_amplitude",
            self.sine_amplitude.is_finite() && (0.0..=1.0).contains(&self.sine_amplitude),
        )?;
        check(
            "manual_stick_max",
            self.manual_stick_max.is_finite() && (0.0..=1.0).contains(&self.manual_stick_max),
        )?;
        check("manual_gain", self.manual_gain.is_finite() && self.manual_gain > 0.0)?;
        check(
            "manual_breakaway",
            self.manual_breakaway.is_finite() && (0.0..=1.0).contains(&self.manual_breakaway),
        )?;
        check(
            "manual_smoothing_s",
            self.manual_smoothing_s.is_finite() && self.manual_smoothing_s > 0.0,
        )?;
        check("manual_hold_s", range_ok(self.manual_hold_s))?;
        check(
            "manual_timeout_s",
            self.manual_timeout_s.is_finite() && self.manual_timeout_s > 0.0,
        )?;
        check("ramp_duration_s", range_ok(self.ramp_duration_s))?;
        check(
            "ramp_level_max",
            self.ramp_level_max.is_finite() && (0.0..=1.0).contains(&self.ramp_level_max),
        )?;
        check("limit_margin", self.limit_margin.iter().all(|m| m.is_finite() && *m >= 0.0))?;
        check("clearance_m", self.clearance_m.is_finite() && self.clearance_m >= 0.0)?;
        let angle = |a: f64| a.is_finite() && a.abs() <= std::f64::consts::PI;
        check("fold_below_rad", angle(self.fold_below_rad))?;
        check("fold_dipper_rad", angle(self.fold_dipper_rad))?;
        check("lookahead_s", self.lookahead_s.is_finite() && self.lookahead_s >= 0.0)?;
        check("rest_every_s", range_ok(self.rest_every_s))?;
        let r = self.rest_s;
        check("rest_s", r == [0.0, 0.0] || (range_ok(r) && r[1] <= MAX_DURATION_S))
    }

    /// Whether the operator rests at all.
    fn rests(&self) -> bool {
        self.rest_s[1] > 0.0
    }

    /// Checks that the margins leave some of every joint's range `[q_min, q_max]` to excite
    /// (the machine's geometry, which [`ExcitationConfig::validate`] does not know).
    pub fn check_margins(&self, q_min: [f64; 4], q_max: [f64; 4]) -> Result<()> {
        for j in 0..4 {
            let (lo, hi) = (q_min[j] + self.limit_margin[j], q_max[j] - self.limit_margin[j]);
            // NaN compares false both ways: the range is empty then too.
            if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                return Err(Error::invalid_config(
                    format!("excitation.limit_margin[{j}]"),
                    format!(
                        "{} on each side leaves nothing of the joint's range [{}, {}]",
                        self.limit_margin[j], q_min[j], q_max[j]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Shortest recording an excitation may ask for (s): 100 samples, less than any dataset split
/// can use (a shorter one would finish "done" with next to nothing recorded).
pub const MIN_DURATION_S: f64 = 1.0;

/// Longest recording an excitation may ask for (s): 10 h, five times the paper's (a typo must
/// not run for days).
pub const MAX_DURATION_S: f64 = 36_000.0;

/// Equation (1): `0.3 sin(2 pi 0.02 t + phi1) * sin(2 pi (t + 0.99 sin(2 pi 0.1 t) + phi2))`,
/// with the amplitude as a parameter; `phi1` in radians, `phi2` in cycles, as printed.
pub fn modulated_sine(amplitude: f64, t: f64, phi1: f64, phi2: f64) -> f64 {
    use std::f64::consts::TAU;
    amplitude
        * (TAU * 0.02 * t + phi1).sin()
        * (TAU * (t + 0.99 * (TAU * 0.1 * t).sin() + phi2)).sin()
}

/// What a collection run did, beyond the samples it produced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CollectionSummary {
    /// Samples produced.
    pub samples: u64,
    /// Steps at which the true arm was in ground or self-collision.
    pub collision_steps: u64,
    /// Steps at which the operator's clearance reflex overrode the base signal.
    pub reflex_steps: u64,
    /// Steps at which the operator rested (every valve closed).
    #[serde(default)]
    pub rest_steps: u64,
    /// Lowest height of the shovel contact above the ground seen (m).
    pub min_ground_clearance_m: f64,
}

#[derive(Clone, Copy, Debug)]
struct ManualJoint {
    target: f64,
    stick: f64,
    reached_at: Option<f64>,
    hold_s: f64,
    started_at: f64,
}

#[derive(Clone, Copy, Debug)]
struct Ramp {
    from: f64,
    to: f64,
    t0: f64,
    t1: f64,
}

impl Ramp {
    fn level(&self, t: f64) -> f64 {
        if self.t1 <= self.t0 {
            return self.to;
        }
        let s = ((t - self.t0) / (self.t1 - self.t0)).clamp(0.0, 1.0);
        self.from + (self.to - self.from) * s
    }
}

/// Runs the excitation on `machine` for `config.duration_s`, handing every sample to `sink`.
///
/// Sample k holds the readings at step k and the setpoints applied from them. Deterministic for
/// the machine, the config and the generator's state. Stops at the first error from `sink`.
pub fn collect(
    machine: &mut M545,
    config: &ExcitationConfig,
    rng: &mut ChaCha8Rng,
    mut sink: impl FnMut(&M545Sample) -> Result<()>,
) -> Result<CollectionSummary> {
    config.validate()?;
    let geometry = machine.kinematics().geometry().clone();
    let (q_min, q_max) = (geometry.joint_min, geometry.joint_max);
    config.check_margins(q_min, q_max)?;
    let lo = |j: usize| q_min[j] + config.limit_margin[j];
    let hi = |j: usize| q_max[j] - config.limit_margin[j];
    let phases: [(f64, f64); 4] = std::array::from_fn(|_| {
        (rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.0..1.0))
    });
    let mut manual = [0, 1].map(|j| ManualJoint {
        target: rng.random_range(lo(j)..hi(j)),
        stick: 0.0,
        reached_at: None,
        hold_s: 1.0,
        started_at: 0.0,
    });
    let mut ramps = [2, 3].map(|_| Ramp { from: 0.0, to: 0.0, t0: 0.0, t1: 0.0 });
    let n_steps = (config.duration_s / STEP_S).round() as u64;
    let smooth = 1.0 - (-STEP_S / config.manual_smoothing_s).exp();
    let mut summary =
        CollectionSummary { min_ground_clearance_m: f64::INFINITY, ..Default::default() };
    let mut readings: M545Readings = *machine.readings();
    let draw = |rng: &mut ChaCha8Rng, r: [f64; 2]| rng.random_range(r[0]..=r[1]);
    // The next rest: (start, end).
    let mut rest = config.rests().then(|| {
        let start = draw(rng, config.rest_every_s);
        (start, start + draw(rng, config.rest_s))
    });
    for step in 0..n_steps {
        let t = step as f64 * STEP_S;
        let q = readings.joint_pos;
        if let Some((start, end)) = rest {
            if t >= end {
                let next = end + draw(rng, config.rest_every_s);
                rest = Some((next, next + draw(rng, config.rest_s)));
            } else if t >= start {
                summary.rest_steps += 1;
                readings = advance(machine, &readings, [0.0; 4], &mut sink, &mut summary)?;
                continue;
            }
        }
        let mut base = [0.0; 4];
        // Folded at a higher boom angle, the arm would swing into the cabin: the operator folds
        // once the boom is down there (the ground reflex folds the dipper on the way).
        let fold = manual[0].target < config.fold_below_rad && q[0] < config.fold_below_rad;
        for (m, j) in manual.iter_mut().zip([0usize, 1]) {
            if fold && j == 1 {
                m.target = config.fold_dipper_rad.clamp(lo(1), hi(1));
            }
            let error = m.target - q[j];
            if m.reached_at.is_none()
                && (error.abs() < 0.03 || t - m.started_at > config.manual_timeout_s)
            {
                m.reached_at = Some(t);
                m.hold_s = rng.random_range(config.manual_hold_s[0]..=config.manual_hold_s[1]);
            }
            if m.reached_at.is_some_and(|at| t - at > m.hold_s) {
                m.target = rng.random_range(lo(j)..hi(j));
                m.reached_at = None;
                m.started_at = t;
            }
            let wanted = if m.reached_at.is_some() {
                0.0
            } else {
                (config.manual_gain * error + config.manual_breakaway * error.signum())
                    .clamp(-config.manual_stick_max, config.manual_stick_max)
            };
            m.stick += (wanted - m.stick) * smooth;
            base[j] = m.stick;
        }
        for (r, j) in ramps.iter_mut().zip([2usize, 3]) {
            if t >= r.t1 {
                let d = rng.random_range(config.ramp_duration_s[0]..=config.ramp_duration_s[1]);
                let to = rng.random_range(-config.ramp_level_max..=config.ramp_level_max);
                *r = Ramp { from: r.level(t), to, t0: t, t1: t + d };
            }
            // Turn back near a limit: positive setpoints increase the joint position.
            let level = r.level(t);
            base[j] = if fold {
                // Telescope in, shovel curled: toward the lower limit, and stop there.
                if q[j] > lo(j) { -config.ramp_level_max } else { 0.0 }
            } else if q[j] > hi(j) {
                -level.abs()
            } else if q[j] < lo(j) {
                level.abs()
            } else {
                level
            };
        }
        // Clearance reflex on the extrapolated arm.
        let ahead: [f64; 4] =
            std::array::from_fn(|j| q[j] + readings.joint_vel[j] * config.lookahead_s);
        let kin = machine.kinematics();
        let now = kin.points(&q);
        let pts = kin.points(&ahead);
        summary.min_ground_clearance_m =
            summary.min_ground_clearance_m.min(now.contact[1] - geometry.ground_z_m);
        // The points the collision check watches, now and ahead.
        let points = [now.collision_points(), pts.collision_points()].concat();
        let lowest = points.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let [x0, x1, z0, z1] = geometry.cabin_box_m;
        let cabin_c = if fold { 0.5 * config.clearance_m } else { config.clearance_m };
        let near_cabin = points.iter().any(|p| {
            p[0] > x0 - cabin_c && p[0] < x1 + cabin_c && p[1] > z0 - cabin_c && p[1] < z1 + cabin_c
        });
        // The reflex moves the joints it takes over in the direction that gains clearance (the
        // sign of the contact point's Jacobian), and moves the operator's targets along, so that
        // the script does not steer straight back.
        let level = |j: usize| if j < 2 { config.manual_stick_max } else { config.ramp_level_max };
        let ground_c = config.clearance_m;
        let ground = lowest < geometry.ground_z_m + ground_c;
        // Only an intervening operator needs the Jacobian (the rare case: ~2 % of steps).
        let jac = if ground || near_cabin { kin.jacobian(&q) } else { [[0.0; 4]; 2] };
        // The joints the reflex takes over. The bottom of the boom's range is clear of the
        // ground only with the arm folded: near the ground the operator folds the dipper and the
        // shovel first, and raises the boom and pulls in the telescope only once the clearance
        // has halved (or the cabin is near too), so that low boom targets stay reachable. Near
        // the cabin the dipper and the telescope swing out, whatever the ground asks.
        let emergency = ground && (lowest < geometry.ground_z_m + 0.5 * ground_c || near_cabin);
        let overridden = [emergency, ground || near_cabin, emergency || near_cabin, ground];
        for j in (0..4).filter(|&j| overridden[j]) {
            // Row 1 of the Jacobian: up, away from the ground; row 0: out, away from the cabin.
            let row = if near_cabin && (j == 1 || j == 2) { 0 } else { 1 };
            base[j] = level(j) * jac[row][j].signum();
        }
        for (m, j) in manual.iter_mut().zip([0usize, 1]) {
            if overridden[j] {
                m.stick = base[j];
                m.target = (q[j] + 0.2 * base[j].signum()).clamp(lo(j), hi(j));
                m.reached_at = None;
                m.started_at = t;
            }
        }
        summary.reflex_steps += u64::from(overridden.contains(&true));
        let u: [f64; 4] = std::array::from_fn(|j| {
            let (phi1, phi2) = phases[j];
            (base[j] + modulated_sine(config.sine_amplitude, t, phi1, phi2)).clamp(-1.0, 1.0)
        });
        readings = advance(machine, &readings, u, &mut sink, &mut summary)?;
    }
    Ok(summary)
}

/// Records the sample of `readings` with setpoints `u`, steps the machine with them and counts a
/// collision of the true arm; returns the next readings.
fn advance(
    machine: &mut M545,
    readings: &M545Readings,
    u: [f64; 4],
    sink: &mut impl FnMut(&M545Sample) -> Result<()>,
    summary: &mut CollectionSummary,
) -> Result<M545Readings> {
    sink(&M545Sample::new(readings, u))?;
    summary.samples += 1;
    let next = machine.step(u);
    let truth = machine.true_joint_positions();
    use super::kinematics::ArmViolation;
    if matches!(
        machine.kinematics().violation(&truth),
        Some(ArmViolation::GroundCollision | ArmViolation::SelfCollision)
    ) {
        summary.collision_steps += 1;
    }
    Ok(next)
}
