//! The M545's conventional controller, egli-m545's baseline (Sec. IV, ref. 4): hierarchical
//! inverse kinematics as two QPs with the joint limits as constraints, a velocity PID per joint
//! and a feed-forward look-up table from desired joint velocity to valve setpoint, identified
//! from the excitation dataset.
//!
//! Each 10 ms: the desired contact velocity is the spline's velocity plus a proportional
//! correction of the position error. The first QP finds joint velocities that realise it
//! (least squares, damped), inside velocity bounds that stop each joint before its limits; the
//! second keeps that contact velocity exactly and among its solutions takes the one closest to a
//! posture task (towards mid-range). Each joint's setpoint is the table's feed-forward for its
//! desired velocity plus a PI correction of the velocity error.

use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::kinematics::ArmKinematics;
use super::machine::{M545Readings, STEP_S};
use super::record::M545Sample;
use super::tracking::{TargetSample, TrackingController};
use crate::qp::{dense_to_csc, dense_to_csc_upper};
use crate::{Error, Result};

/// Setpoint bins of the feed-forward table over [-1, 1].
pub const TABLE_BINS: usize = 41;

/// The feed-forward table: per joint, the mean velocity each setpoint produces after the joint's
/// transport delay (monotone), read backwards.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeedForwardTable {
    /// Per joint, the delay (samples) at which setpoint and velocity correlate best.
    pub delay_steps: [usize; 4],
    /// Bin centres (setpoints), ascending.
    pub setpoints: Vec<f64>,
    /// Per joint, the velocity of each bin, non-decreasing in the setpoint.
    pub velocities: [Vec<f64>; 4],
}

impl FeedForwardTable {
    /// Identifies the table from a recording of the machine (e.g. the excitation dataset): per
    /// joint the best-correlated delay up to 0.99 s, then the mean velocity per setpoint bin,
    /// made monotone outwards from zero; empty bins take their neighbours' values.
    pub fn identify(samples: &[M545Sample]) -> Result<Self> {
        const MAX_DELAY: usize = 99;
        if samples.len() < 10 * MAX_DELAY {
            return Err(Error::invalid_config(
                "ik.table",
                format!(
                    "{} samples; identification needs at least {}",
                    samples.len(),
                    10 * MAX_DELAY
                ),
            ));
        }
        let setpoints: Vec<f64> =
            (0..TABLE_BINS).map(|b| -1.0 + 2.0 * b as f64 / (TABLE_BINS - 1) as f64).collect();
        let mut delay_steps = [0; 4];
        let mut velocities: [Vec<f64>; 4] = Default::default();
        for j in 0..4 {
            let corr = |d: usize| {
                let n = samples.len() - d;
                let (mut su, mut sv, mut suu, mut svv, mut suv) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for t in d..samples.len() {
                    let (u, v) = (samples[t - d].valve_cmd[j], samples[t].joint_vel[j]);
                    su += u;
                    sv += v;
                    suu += u * u;
                    svv += v * v;
                    suv += u * v;
                }
                let n = n as f64;
                let cov = suv / n - su * sv / (n * n);
                let var = (suu / n - (su / n).powi(2)) * (svv / n - (sv / n).powi(2));
                if var > 0.0 { cov / var.sqrt() } else { 0.0 }
            };
            // One pass over the recording per delay (not one per comparison).
            let correlations: Vec<f64> = (0..=MAX_DELAY).map(corr).collect();
            let best = (0..=MAX_DELAY)
                .max_by(|a, b| correlations[*a].total_cmp(&correlations[*b]))
                .unwrap_or(0);
            delay_steps[j] = best;
            let mut sum = vec![0.0; TABLE_BINS];
            let mut count = vec![0usize; TABLE_BINS];
            for t in best..samples.len() {
                let u = samples[t - best].valve_cmd[j];
                let b = (((u + 1.0) / 2.0) * (TABLE_BINS - 1) as f64).round() as usize;
                let b = b.min(TABLE_BINS - 1);
                sum[b] += samples[t].joint_vel[j];
                count[b] += 1;
            }
            let mid = TABLE_BINS / 2;
            let mut v: Vec<Option<f64>> =
                (0..TABLE_BINS).map(|b| (count[b] > 0).then(|| sum[b] / count[b] as f64)).collect();
            v[mid] = Some(0.0);
            // Empty bins: the nearest filled bin towards zero.
            for b in mid + 1..TABLE_BINS {
                v[b] = v[b].or(v[b - 1]);
            }
            for b in (0..mid).rev() {
                v[b] = v[b].or(v[b + 1]);
            }
            let mut out: Vec<f64> = v.into_iter().map(|x| x.unwrap_or(0.0)).collect();
            // Monotone outwards from zero: a larger opening never moves slower.
            for b in mid + 1..TABLE_BINS {
                out[b] = out[b].max(out[b - 1]);
            }
            for b in (0..mid).rev() {
                out[b] = out[b].min(out[b + 1]);
            }
            velocities[j] = out;
        }
        Ok(Self { delay_steps, setpoints, velocities })
    }

    /// The setpoint that the table says gives joint `j` the velocity `v` (clamped to [-1, 1]).
    pub fn setpoint(&self, j: usize, v: f64) -> f64 {
        let table = &self.velocities[j];
        let mid = TABLE_BINS / 2;
        let side: Box<dyn Iterator<Item = usize>> =
            if v >= 0.0 { Box::new(mid + 1..TABLE_BINS) } else { Box::new((0..mid).rev()) };
        let mut prev = mid;
        for b in side {
            let (lo, hi) = (table[prev], table[b]);
            if (v >= 0.0 && hi >= v) || (v < 0.0 && hi <= v) {
                let f = if hi != lo { (v - lo) / (hi - lo) } else { 1.0 };
                return self.setpoints[prev] + f * (self.setpoints[b] - self.setpoints[prev]);
            }
            prev = b;
        }
        self.setpoints[prev]
    }
}

/// The IK controller's gains and limits (ours: the paper gives none; tuned on the nominal machine,
/// where the joints' 0.4-0.9 s of delay and lag bound the loop gains).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IkConfig {
    /// Proportional gain on the contact position error (1/s).
    pub task_gain: f64,
    /// Damping of the first QP (its `||q_dot||^2` weight).
    pub damping: f64,
    /// Gain of the posture task towards mid-range (1/s).
    pub posture_gain: f64,
    /// Joint speed limits (rad/s, rad/s, m/s, rad/s).
    pub max_joint_speed: [f64; 4],
    /// The joints stop this far inside their limits (rad or m).
    pub limit_margin: [f64; 4],
    /// Time to the limit the velocity bound allows (s): `q_dot <= (q_max - margin - q) / t`.
    pub limit_horizon_s: f64,
    /// Proportional gain of each joint's velocity loop (setpoint per rad/s or m/s).
    pub kp: [f64; 4],
    /// Integral gain of each joint's velocity loop (setpoint per rad or m).
    pub ki: [f64; 4],
    /// First-order filter of the measured velocity (0 = none, towards 1 = heavier).
    pub velocity_filter: f64,
    /// Whether the feed-forward looks one identified delay ahead on the reference (the
    /// controller is given the whole spline); off by default: it gave no measurable gain on the
    /// slow circle of the tests (2.57 against 2.52 cm mean error).
    pub preview: bool,
}

impl IkConfig {
    /// Checks that every gain and bound is finite and in range.
    pub fn validate(&self) -> Result<()> {
        let check = |field: &str, ok: bool| {
            if ok {
                Ok(())
            } else {
                Err(Error::invalid_config(format!("ik.{field}"), "out of range or not finite"))
            }
        };
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        check("task_gain", non_negative(self.task_gain))?;
        check("damping", positive(self.damping))?;
        check("posture_gain", non_negative(self.posture_gain))?;
        check("max_joint_speed", self.max_joint_speed.iter().all(|v| positive(*v)))?;
        check("limit_margin", self.limit_margin.iter().all(|v| non_negative(*v)))?;
        check("limit_horizon_s", positive(self.limit_horizon_s))?;
        check("kp", self.kp.iter().all(|v| non_negative(*v)))?;
        check("ki", self.ki.iter().all(|v| non_negative(*v)))?;
        check(
            "velocity_filter",
            self.velocity_filter.is_finite() && (0.0..1.0).contains(&self.velocity_filter),
        )
    }
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            task_gain: 1.0,
            damping: 1e-3,
            posture_gain: 0.2,
            max_joint_speed: [0.3, 0.4, 0.4, 0.6],
            limit_margin: [0.03, 0.03, 0.02, 0.03],
            limit_horizon_s: 0.5,
            kp: [0.2; 4],
            ki: [0.05; 4],
            velocity_filter: 0.8,
            preview: false,
        }
    }
}

/// The baseline controller on one machine.
#[derive(Clone, Debug)]
pub struct IkController {
    kinematics: ArmKinematics,
    table: FeedForwardTable,
    config: IkConfig,
    velocity: [f64; 4],
    integral: [f64; 4],
    /// The joint velocities of the last step's IK, for reporting.
    last_joint_velocity: [f64; 4],
}

impl IkController {
    /// The controller with the machine's `kinematics` and an identified `table`.
    pub fn new(kinematics: ArmKinematics, table: FeedForwardTable, config: IkConfig) -> Self {
        Self {
            kinematics,
            table,
            config,
            velocity: [0.0; 4],
            integral: [0.0; 4],
            last_joint_velocity: [0.0; 4],
        }
    }

    /// The joint velocities the IK asked for in the last step.
    pub fn last_joint_velocity(&self) -> [f64; 4] {
        self.last_joint_velocity
    }

    /// The desired joint velocities for contact velocity `v` at joint positions `q`.
    pub fn joint_velocities(&self, q: &[f64; 4], v: [f64; 2]) -> Result<[f64; 4]> {
        let c = &self.config;
        let g = self.kinematics.geometry();
        let jac = self.kinematics.jacobian(q);
        let j = DMatrix::from_fn(2, 4, |r, k| jac[r][k]);
        let mut lo = [0.0; 4];
        let mut hi = [0.0; 4];
        for i in 0..4 {
            let up = (g.joint_max[i] - c.limit_margin[i] - q[i]) / c.limit_horizon_s;
            let down = (g.joint_min[i] + c.limit_margin[i] - q[i]) / c.limit_horizon_s;
            hi[i] = up.min(c.max_joint_speed[i]);
            lo[i] = down.max(-c.max_joint_speed[i]);
            if lo[i] > hi[i] {
                // Outside the band: only motion back inside is allowed.
                let m = 0.5 * (lo[i] + hi[i]);
                (lo[i], hi[i]) = (m, m);
            }
        }
        let bounds_a = DMatrix::from_fn(8, 4, |r, k| match (r < 4, r % 4 == k) {
            (true, true) => 1.0,
            (false, true) => -1.0,
            _ => 0.0,
        });
        let bounds_b: Vec<f64> = hi.iter().copied().chain(lo.iter().map(|l| -l)).collect();
        // Task 1: J q_dot = v in least squares.
        let mut p = j.transpose() * &j;
        for i in 0..4 {
            p[(i, i)] += c.damping;
        }
        let vt = nalgebra::DVector::from_row_slice(&v);
        let lin = -(j.transpose() * vt);
        let first = solve(&p, lin.as_slice(), &bounds_a, &bounds_b, 0)?;
        // Task 2: keep task 1's contact velocity, closest to the posture task.
        let achieved = &j * nalgebra::DVector::from_row_slice(&first);
        let posture: Vec<f64> = (0..4)
            .map(|i| c.posture_gain * (0.5 * (g.joint_min[i] + g.joint_max[i]) - q[i]))
            .collect();
        let mut a2 = DMatrix::zeros(10, 4);
        a2.view_mut((0, 0), (2, 4)).copy_from(&j);
        a2.view_mut((2, 0), (8, 4)).copy_from(&bounds_a);
        let mut b2 = vec![achieved[0], achieved[1]];
        b2.extend_from_slice(&bounds_b);
        let lin2: Vec<f64> = posture.iter().map(|x| -x).collect();
        let second = solve(&DMatrix::identity(4, 4), &lin2, &a2, &b2, 2).unwrap_or(first.clone());
        Ok([second[0], second[1], second[2], second[3]])
    }
}

/// Component `i` of `J^T (J J^T + 1e-4 I)^-1 v`.
fn pseudo_inverse_row(j: &[[f64; 4]; 2], i: usize, v: [f64; 2]) -> f64 {
    let dot = |a: &[f64; 4], b: &[f64; 4]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let l2 = 1e-4;
    let a =
        [[dot(&j[0], &j[0]) + l2, dot(&j[0], &j[1])], [dot(&j[1], &j[0]), dot(&j[1], &j[1]) + l2]];
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let y = [(a[1][1] * v[0] - a[0][1] * v[1]) / det, (a[0][0] * v[1] - a[1][0] * v[0]) / det];
    j[0][i] * y[0] + j[1][i] * y[1]
}

/// `min 1/2 x'Px + q'x` s.t. the first `equalities` rows of `A x = b` hold exactly and the rest as
/// `A x <= b`.
fn solve(
    p: &DMatrix<f64>,
    q: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    equalities: usize,
) -> Result<Vec<f64>> {
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .map_err(|e| Error::invalid_config("ik.qp", format!("{e:?}")))?;
    let mut cones = Vec::new();
    if equalities > 0 {
        cones.push(ZeroConeT(equalities));
    }
    cones.push(NonnegativeConeT(a.nrows() - equalities));
    let mut solver =
        DefaultSolver::new(&dense_to_csc_upper(p), q, &dense_to_csc(a), b, &cones, settings)
            .map_err(|e| Error::invalid_config("ik.qp", format!("could not be set up: {e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(solver.solution.x.clone()),
        status => Err(Error::Unreachable {
            pose: "the M545 IK's joint velocities".into(),
            reason: format!("the QP ended {status:?}"),
        }),
    }
}

impl TrackingController for IkController {
    fn reset(&mut self, readings: &M545Readings) {
        self.velocity = readings.joint_vel;
        self.integral = [0.0; 4];
    }

    fn command(&mut self, readings: &M545Readings, reference: &[TargetSample]) -> Result<[f64; 4]> {
        let Some(target) = reference.first() else {
            return Err(Error::invalid_config("ik.reference", "is empty"));
        };
        let c = self.config.clone();
        let q = readings.joint_pos;
        let x = self.kinematics.shovel_position(&q);
        let v = [
            target.velocity[0] + c.task_gain * (target.position[0] - x[0]),
            target.velocity[1] + c.task_gain * (target.position[1] - x[1]),
        ];
        let qd = self.joint_velocities(&q, v)?;
        self.last_joint_velocity = qd;
        let jac = self.kinematics.jacobian(&q);
        let mut u = [0.0; 4];
        for i in 0..4 {
            self.velocity[i] = c.velocity_filter * self.velocity[i]
                + (1.0 - c.velocity_filter) * readings.joint_vel[i];
            let err = qd[i] - self.velocity[i];
            // Feed-forward one identified delay ahead: the spline's velocity change by then,
            // through the damped pseudo-inverse, added to this step's joint velocity.
            let mut ahead = qd[i];
            if c.preview {
                let later = reference[self.table.delay_steps[i].min(reference.len() - 1)];
                let dv = [
                    later.velocity[0] - target.velocity[0],
                    later.velocity[1] - target.velocity[1],
                ];
                ahead += pseudo_inverse_row(&jac, i, dv);
            }
            let ff = self.table.setpoint(i, ahead);
            let raw = ff + c.kp[i] * err + c.ki[i] * self.integral[i];
            // Anti-windup: integrate only while the valve is not saturated.
            if raw.abs() < 1.0 {
                self.integral[i] += err * STEP_S;
            }
            u[i] = raw.clamp(-1.0, 1.0);
        }
        Ok(u)
    }
}
