//! The M545's conventional controller, egli-m545's baseline (Sec. IV, ref. 4): hierarchical
//! inverse kinematics as two QPs with the joint limits as constraints, then "velocity PID
//! controllers on cylinder level, including a lookup table containing feedforward valve current
//! setpoints" through "the geometric cylinder-joint conversion".
//!
//! Each 10 ms: the desired contact velocity is the spline's velocity plus a proportional
//! correction of the position error. The first QP finds joint velocities that realise it
//! (least squares, damped), inside velocity bounds that stop each joint before its limits; a
//! joint too slow to move steadily is held still and the QP solved again without it ([`IkController::plan`]);
//! the second QP keeps that contact velocity exactly and among its solutions takes the one
//! closest to a posture task (towards mid-range). Each joint's desired velocity becomes a
//! cylinder speed through its lever arm ([`CylinderMap`]); its setpoint is the table's
//! feed-forward for that speed (from the breakaway setpoint up, one delay ahead on the
//! spline) plus a PI correction of the cylinder speed error. The table is commissioned on the
//! machine with constant setpoints per joint and direction ([`FeedForwardTable::commission`]).

use std::collections::VecDeque;

use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::cylinders::CylinderMap;
use super::kinematics::ArmKinematics;
use super::machine::{M545Readings, STEP_S};
use super::tracking::{TargetSample, TrackedArm, TrackingController};
use crate::qp::{dense_to_csc, dense_to_csc_upper};
use crate::{Error, Result};

/// How the feed-forward table is commissioned on the machine: per joint and direction, a
/// constant setpoint at each level while the other valves stay closed, the steady cylinder speed
/// read once the response has settled (ours: the paper's table is "manually tuned" on the
/// machine and it gives no procedure).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Commissioning {
    /// Where the arm stands for it (joint positions; mid-range, clear of the ground and the
    /// cabin, so that every joint travels freely both ways).
    pub posture: [f64; 4],
    /// Setpoint magnitudes tried, ascending (each in both directions).
    pub levels: Vec<f64>,
    /// Longest a setpoint is held (s).
    pub hold_s: f64,
    /// Time after the motion's onset before the speed counts as steady (s).
    pub settle_s: f64,
    /// Shortest steady window that gives a point (s).
    pub min_window_s: f64,
    /// Valves closed between two setpoints (s).
    pub rest_s: f64,
    /// A setpoint ends where the joint, `lookahead_s` ahead at its speed, would be closer
    /// than this share of its range to its limit, or the arm in a collision.
    pub limit_share: f64,
    /// Look-ahead of the limit and collision checks (s).
    pub lookahead_s: f64,
}

impl Default for Commissioning {
    fn default() -> Self {
        Self {
            posture: [0.6, -2.0, 0.75, -1.2],
            // Fine steps across the dead zone and the breakaway band, coarser above.
            levels: (0..=12)
                .map(|k| 0.16 + 0.02 * f64::from(k))
                .chain((1..=12).map(|k| 0.4 + 0.05 * f64::from(k)))
                .collect(),
            hold_s: 4.0,
            settle_s: 0.6,
            min_window_s: 0.3,
            // Longer than the slowest joint's delay and lag, so that a setpoint's motion has
            // ended before the next begins.
            rest_s: 2.0,
            limit_share: 0.05,
            lookahead_s: 1.0,
        }
    }
}

impl Commissioning {
    /// Checks the levels and times.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: &str| Err(Error::invalid_config("ik.commissioning", reason.to_string()));
        if self.levels.is_empty()
            || self.levels.iter().any(|u| !(u.is_finite() && *u > 0.0 && *u <= 1.0))
            || self.levels.windows(2).any(|w| w[0] >= w[1])
        {
            return bad("levels must be ascending, each in (0, 1]");
        }
        let times = [self.hold_s, self.settle_s, self.min_window_s, self.rest_s, self.lookahead_s];
        if times.iter().any(|t| !(t.is_finite() && *t >= 0.0)) || self.hold_s > 60.0 {
            return bad("times must be finite, >= 0, and the hold at most 60 s");
        }
        if self.min_window_s + self.settle_s >= self.hold_s {
            return bad("settle_s + min_window_s must be shorter than hold_s");
        }
        if !(0.0..0.5).contains(&self.limit_share) {
            return bad("limit_share must be in [0, 0.5)");
        }
        if self.posture.iter().any(|q| !q.is_finite()) {
            return bad("posture must be finite");
        }
        Ok(())
    }
}

/// The feed-forward table at cylinder level: per joint and direction, the steady cylinder
/// speed each setpoint magnitude gives, from the first level that moved (the breakaway
/// setpoint) up; read backwards it gives the setpoint for a desired cylinder speed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeedForwardTable {
    /// Per joint, the steps from a setpoint step to the cylinder's first motion (median over
    /// the levels of at least 0.5).
    pub delay_steps: [usize; 4],
    /// Per joint, per direction (0: towards larger joint position, 1: smaller), `(speed,
    /// setpoint)` pairs: steady cylinder speed (m/s, > 0, non-decreasing) and setpoint magnitude
    /// (ascending).
    pub points: [[Vec<(f64, f64)>; 2]; 4],
}

impl FeedForwardTable {
    /// Commissions the table on `arm` from where it stands (in `config.posture`, for the
    /// caller to arrange): for each joint, each level of
    /// `config` in both directions (towards the farther limit first, so the joint stays near its
    /// start), the valve held until `hold_s`, a limit or a collision ahead, then closed for
    /// `rest_s`. `cylinders` converts joint speeds to cylinder speeds; `kinematics` checks limits
    /// and collisions. Fails on an invalid config, an arm that errs, or a joint that never moved.
    pub fn commission(
        arm: &mut dyn TrackedArm,
        kinematics: &ArmKinematics,
        cylinders: &CylinderMap,
        config: &Commissioning,
    ) -> Result<Self> {
        config.validate()?;
        let steps = |s: f64| (s / STEP_S).round() as usize;
        let g = kinematics.geometry().clone();
        let mut points: [[Vec<(f64, f64)>; 2]; 4] = Default::default();
        let mut delay_steps = [0; 4];
        for j in 0..4 {
            let margin = config.limit_share * (g.joint_max[j] - g.joint_min[j]);
            let mut onsets = Vec::new();
            for &level in &config.levels {
                let q = arm.readings().joint_pos[j];
                let up_first = g.joint_max[j] - q >= q - g.joint_min[j];
                for up in [up_first, !up_first] {
                    let sign = if up { 1.0 } else { -1.0 };
                    let mut u = [0.0; 4];
                    u[j] = sign * level;
                    let (mut onset, mut speeds) = (None, Vec::new());
                    for k in 0..steps(config.hold_s) {
                        let r = arm.step(u)?;
                        let q = r.joint_pos;
                        if onset.is_none() && r.joint_vel[j] != 0.0 {
                            onset = Some(k);
                        }
                        if let Some(o) = onset
                            && k >= o + steps(config.settle_s)
                        {
                            speeds.push(sign * r.joint_vel[j] * cylinders.lever_arms(&q)[j]);
                        }
                        // Stop where the joint would be past its margin, or the arm in a
                        // collision, one look-ahead on: the motion goes on for the delay.
                        let ahead: [f64; 4] =
                            std::array::from_fn(|i| q[i] + r.joint_vel[i] * config.lookahead_s);
                        let past_margin = if up {
                            ahead[j] >= g.joint_max[j] - margin
                        } else {
                            ahead[j] <= g.joint_min[j] + margin
                        };
                        // (An arm already in violation may move on: away is the way out.)
                        let collides = kinematics.violation(&ahead).is_some()
                            && kinematics.violation(&q).is_none();
                        if past_margin || collides {
                            break;
                        }
                    }
                    for _ in 0..steps(config.rest_s) {
                        arm.step([0.0; 4])?;
                    }
                    if let Some(o) = onset
                        && level >= 0.5
                    {
                        onsets.push(o);
                    }
                    if speeds.len() >= steps(config.min_window_s).max(1) {
                        let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
                        if mean > 0.0 {
                            points[j][usize::from(!up)].push((mean, level));
                        }
                    }
                }
            }
            for side in &mut points[j] {
                if side.is_empty() {
                    return Err(Error::invalid_config(
                        "ik.commissioning",
                        format!("joint {j} never moved steadily in one direction"),
                    ));
                }
                // A larger opening never moves slower (what the noise of a short window breaks).
                for k in 1..side.len() {
                    side[k].0 = side[k].0.max(side[k - 1].0);
                }
            }
            onsets.sort_unstable();
            delay_steps[j] = onsets.get(onsets.len() / 2).copied().unwrap_or(0);
        }
        Ok(Self { delay_steps, points })
    }

    /// The slowest steady cylinder speed of joint `j` in the direction of `speed`'s sign (m/s):
    /// what its breakaway setpoint gives.
    pub fn breakaway_speed(&self, j: usize, speed: f64) -> f64 {
        self.side(j, speed).first().map_or(0.0, |p| p.0)
    }

    fn side(&self, j: usize, speed: f64) -> &[(f64, f64)] {
        &self.points[j][usize::from(speed < 0.0)]
    }

    /// The setpoint the table gives joint `j` for the signed cylinder speed `speed` (positive:
    /// towards larger joint position): 0 for 0, the breakaway setpoint up to the breakaway
    /// speed, linear between the points above, the largest level beyond.
    pub fn setpoint(&self, j: usize, speed: f64) -> f64 {
        if speed == 0.0 || !speed.is_finite() {
            return 0.0;
        }
        let side = self.side(j, speed);
        let m = speed.abs();
        let Some(&(s0, u0)) = side.first() else { return 0.0 };
        let mut u = u0;
        if m > s0 {
            u = side.last().map_or(u0, |p| p.1);
            for w in side.windows(2) {
                let ((sa, ua), (sb, ub)) = (w[0], w[1]);
                if m <= sb {
                    u = if sb > sa { ua + (m - sa) / (sb - sa) * (ub - ua) } else { ub };
                    break;
                }
            }
        }
        speed.signum() * u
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
    /// Proportional gain of each cylinder's velocity loop (setpoint per m/s of cylinder speed).
    pub kp: [f64; 4],
    /// Integral gain of each cylinder's velocity loop (setpoint per m of cylinder travel).
    pub ki: [f64; 4],
    /// First-order filter of the measured velocity (0 = none, towards 1 = heavier).
    pub velocity_filter: f64,
    /// Whether the feed-forward looks one commissioned delay ahead on the reference (the
    /// controller is given the whole spline): each joint's IK velocity plus the spline's
    /// velocity change by then through the damped pseudo-inverse.
    pub preview: bool,
    /// A joint whose IK cylinder speed is below this share of its breakaway speed is held
    /// still (valve closed) and the others take the motion over, down to two moving joints; one
    /// moving in the previous step is held only below half of it (hysteresis). 0 never holds.
    pub hold_below: f64,
    /// Delay compensation (a Smith predictor on each joint's commissioned onset delay): the
    /// position error, the Jacobian and the limit bounds at the joints' predicted position
    /// once the joint velocities already asked for have taken effect, against the reference
    /// the joints' mean delay ahead; each PI on the velocity asked for one delay ago, which is
    /// the one the measured velocity answers.
    pub smith_predictor: bool,
    /// How the feed-forward table is commissioned.
    pub commissioning: Commissioning,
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
        )?;
        check(
            "hold_below",
            self.hold_below.is_finite() && (0.0..=10.0).contains(&self.hold_below),
        )?;
        self.commissioning.validate()
    }
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            task_gain: 3.0,
            damping: 1e-3,
            posture_gain: 0.2,
            max_joint_speed: [0.3, 0.4, 0.4, 0.6],
            limit_margin: [0.03, 0.03, 0.02, 0.03],
            limit_horizon_s: 0.5,
            kp: [2.0; 4],
            ki: [2.0; 4],
            velocity_filter: 0.8,
            preview: true,
            hold_below: 1.0,
            smith_predictor: true,
            commissioning: Commissioning::default(),
        }
    }
}

/// The baseline controller on one machine.
#[derive(Clone, Debug)]
pub struct IkController {
    kinematics: ArmKinematics,
    cylinders: CylinderMap,
    table: FeedForwardTable,
    config: IkConfig,
    velocity: [f64; 4],
    integral: [f64; 4],
    /// The joints held still in the last step.
    held: [bool; 4],
    /// The joint velocities asked for in the last steps, the latest last (as many as the
    /// longest delay).
    asked: VecDeque<[f64; 4]>,
    /// The joint velocities of the last step's IK, for reporting.
    last_joint_velocity: [f64; 4],
}

impl IkController {
    /// The controller with the machine's `kinematics`, its cylinder-joint conversion and a
    /// commissioned `table`.
    pub fn new(
        kinematics: ArmKinematics,
        cylinders: CylinderMap,
        table: FeedForwardTable,
        config: IkConfig,
    ) -> Self {
        Self {
            kinematics,
            cylinders,
            table,
            config,
            velocity: [0.0; 4],
            integral: [0.0; 4],
            held: [false; 4],
            asked: VecDeque::new(),
            last_joint_velocity: [0.0; 4],
        }
    }

    /// The joint velocities the IK asked for in the last step.
    pub fn last_joint_velocity(&self) -> [f64; 4] {
        self.last_joint_velocity
    }

    /// The desired joint velocities for contact velocity `v` at joint positions `q`, and which
    /// joints are held still: joints too slow to move steadily are held one at a time (the
    /// slowest against its breakaway speed first) while more than two move.
    pub fn plan(&self, q: &[f64; 4], v: [f64; 2]) -> Result<([f64; 4], [bool; 4])> {
        self.plan_with(q, v, &self.lever_arms(q))
    }

    /// [`IkController::plan`] with the lever arms at `q` already taken.
    fn plan_with(
        &self,
        q: &[f64; 4],
        v: [f64; 2],
        lever: &[f64; 4],
    ) -> Result<([f64; 4], [bool; 4])> {
        let mut held = [false; 4];
        loop {
            let qd = self.joint_velocities(q, v, &held)?;
            if self.config.hold_below == 0.0 || held.iter().filter(|h| !**h).count() <= 2 {
                return Ok((qd, held));
            }
            let slowest = (0..4)
                .filter(|&j| !held[j])
                .map(|j| {
                    let s = qd[j] * lever[j];
                    let floor = self.table.breakaway_speed(j, s);
                    let share = if self.held[j] {
                        self.config.hold_below
                    } else {
                        0.5 * self.config.hold_below
                    };
                    (j, s.abs() / (floor * share).max(1e-12))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match slowest {
                Some((j, ratio)) if ratio < 1.0 => held[j] = true,
                _ => return Ok((qd, held)),
            }
        }
    }

    /// The joints' positions once the velocities asked for within each joint's delay have
    /// taken effect.
    fn predicted(&self, q: &[f64; 4]) -> [f64; 4] {
        std::array::from_fn(|i| {
            let d = self.table.delay_steps[i].min(self.asked.len());
            q[i] + self.asked.iter().rev().take(d).map(|a| a[i]).sum::<f64>() * STEP_S
        })
    }

    /// The velocity asked of joint `i` one delay ago (0 before the first).
    fn asked_ago(&self, i: usize) -> f64 {
        let d = self.table.delay_steps[i].max(1);
        self.asked.len().checked_sub(d).and_then(|k| self.asked.get(k)).map_or(0.0, |a| a[i])
    }

    /// Each joint's lever arm at `q`, 1 where the linkage is out of its range.
    fn lever_arms(&self, q: &[f64; 4]) -> [f64; 4] {
        self.cylinders.lever_arms(q).map(|l| if l.is_finite() { l } else { 1.0 })
    }

    /// The desired joint velocities for contact velocity `v` at joint positions `q`, the
    /// joints in `held` kept at zero.
    pub fn joint_velocities(
        &self,
        q: &[f64; 4],
        v: [f64; 2],
        held: &[bool; 4],
    ) -> Result<[f64; 4]> {
        let c = &self.config;
        let g = self.kinematics.geometry();
        let jac = self.kinematics.jacobian(q);
        let j = DMatrix::from_fn(2, 4, |r, k| jac[r][k]);
        let mut lo = [0.0; 4];
        let mut hi = [0.0; 4];
        for i in 0..4 {
            if held[i] {
                continue;
            }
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
        self.held = [false; 4];
        self.asked.clear();
    }

    fn command(&mut self, readings: &M545Readings, reference: &[TargetSample]) -> Result<[f64; 4]> {
        if reference.is_empty() {
            return Err(Error::invalid_config("ik.reference", "is empty"));
        }
        let c = self.config.clone();
        // With the predictor the arm is compared with the reference where its prediction is:
        // the joints' mean delay ahead.
        let lead =
            if c.smith_predictor { self.table.delay_steps.iter().sum::<usize>() / 4 } else { 0 };
        let target = &reference[lead.min(reference.len() - 1)];
        let q = readings.joint_pos;
        let q = if c.smith_predictor { self.predicted(&q) } else { q };
        let x = self.kinematics.shovel_position(&q);
        let v = [
            target.velocity[0] + c.task_gain * (target.position[0] - x[0]),
            target.velocity[1] + c.task_gain * (target.position[1] - x[1]),
        ];
        let lever = self.lever_arms(&q);
        let (qd, held) = self.plan_with(&q, v, &lever)?;
        self.held = held;
        self.last_joint_velocity = qd;
        let jac = self.kinematics.jacobian(&q);
        let mut u = [0.0; 4];
        for i in 0..4 {
            self.velocity[i] = c.velocity_filter * self.velocity[i]
                + (1.0 - c.velocity_filter) * readings.joint_vel[i];
            if held[i] {
                // Closed valves hold the joint; nothing to integrate.
                self.integral[i] = 0.0;
                continue;
            }
            // Cylinder level: the joint's speeds through its lever arm.
            let answered = if c.smith_predictor { self.asked_ago(i) } else { qd[i] };
            let err = (answered - self.velocity[i]) * lever[i];
            // Feed-forward one commissioned delay ahead: the spline's velocity change by then,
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
            let ff = self.table.setpoint(i, ahead * lever[i]);
            let raw = ff + c.kp[i] * err + c.ki[i] * self.integral[i];
            // Anti-windup: integrate only while the valve is not saturated.
            if raw.abs() < 1.0 {
                self.integral[i] += err * STEP_S;
            }
            u[i] = raw.clamp(-1.0, 1.0);
        }
        let longest = self.table.delay_steps.iter().copied().max().unwrap_or(0).max(1);
        if self.asked.len() == longest {
            self.asked.pop_front();
        }
        self.asked.push_back(qd);
        Ok(u)
    }
}
