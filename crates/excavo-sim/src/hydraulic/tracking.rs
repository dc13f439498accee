//! egli-m545's evaluation (Sec. IV): shovel-position targets at 100 Hz — the 1 m step of Fig. 7
//! and circles timed by a fifth-order spline (Fig. 8) — run by any controller on any arm, and the
//! measures of Table IV.
//!
//! The controller sees only the arm's sensor readings and the target; the errors are measured on
//! the true shovel contact point, so that sensor quantisation cannot flatter a controller.

use serde::{Deserialize, Serialize};

use super::kinematics::ArmKinematics;
use super::machine::{M545, M545Readings, STEP_S};
use crate::{Error, Result};

/// The shovel target of one 100 Hz step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetSample {
    /// Desired shovel contact position `[x, z]` in the cabin frame (m).
    pub position: [f64; 2],
    /// Its time derivative (m/s): what the IK baseline is given beside the position.
    pub velocity: [f64; 2],
}

/// A reference for the shovel: a hold at the first target, then one target per 10 ms step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// What it is ("step", "circle 1", ...).
    pub name: String,
    /// Steps spent at the first target before the reference moves (the arm settles there).
    pub hold_steps: usize,
    /// The moving part, one target per step.
    pub targets: Vec<TargetSample>,
}

/// The fifth-order time scaling with zero velocity and acceleration at both ends:
/// `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5` and `ds/dtau`, for `tau` in [0, 1].
pub fn quintic(tau: f64) -> (f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let s = t * t * t * (10.0 + t * (-15.0 + 6.0 * t));
    let ds = 30.0 * t * t * (1.0 - t) * (1.0 - t);
    (s, ds)
}

/// The quintic's peak speed over its mean speed: `ds/dtau` at `tau = 0.5`, 1.875 (so that a mean
/// of 0.1 m/s peaks at the paper's 0.1875 m/s).
pub const QUINTIC_PEAK_OVER_MEAN: f64 = 1.875;

impl Trajectory {
    /// A full circle of `radius_m` about `centre`, starting at its rightmost point and running
    /// counter-clockwise, timed by [`quintic`] so that the contact's mean speed is `mean_speed`.
    pub fn circle(
        name: impl Into<String>,
        centre: [f64; 2],
        radius_m: f64,
        mean_speed: f64,
        hold_s: f64,
    ) -> Result<Self> {
        let ok = |v: f64, min: f64| v.is_finite() && v >= min;
        if !(ok(radius_m, f64::MIN_POSITIVE)
            && ok(mean_speed, f64::MIN_POSITIVE)
            && ok(hold_s, 0.0))
        {
            return Err(Error::invalid_config(
                "trajectory.circle",
                format!("radius {radius_m}, mean speed {mean_speed}, hold {hold_s}: need > 0"),
            ));
        }
        let length = 2.0 * std::f64::consts::PI * radius_m;
        let steps = (length / mean_speed / STEP_S).round().max(1.0) as usize;
        let duration = steps as f64 * STEP_S;
        let targets = (0..=steps)
            .map(|k| {
                let tau = k as f64 / steps as f64;
                let (s, ds) = quintic(tau);
                let angle = 2.0 * std::f64::consts::PI * s;
                let rate = 2.0 * std::f64::consts::PI * ds / duration;
                TargetSample {
                    position: [
                        centre[0] + radius_m * angle.cos(),
                        centre[1] + radius_m * angle.sin(),
                    ],
                    velocity: [-radius_m * angle.sin() * rate, radius_m * angle.cos() * rate],
                }
            })
            .collect();
        Ok(Self { name: name.into(), hold_steps: (hold_s / STEP_S).round() as usize, targets })
    }

    /// A step of `offset` from `start` after `hold_s`, held for `duration_s` (Fig. 7: 1 m in x).
    pub fn step(start: [f64; 2], offset: [f64; 2], hold_s: f64, duration_s: f64) -> Self {
        let goal = [start[0] + offset[0], start[1] + offset[1]];
        let n = (duration_s / STEP_S).round() as usize;
        let mut targets = vec![TargetSample { position: goal, velocity: [0.0; 2] }; n];
        if let Some(first) = targets.first_mut() {
            // The first target is where the hold ends: the step happens right after it.
            *first = TargetSample { position: start, velocity: [0.0; 2] };
        }
        Self { name: "step".into(), hold_steps: (hold_s / STEP_S).round() as usize, targets }
    }

    /// Where the reference starts.
    pub fn start(&self) -> [f64; 2] {
        self.targets.first().map_or([0.0; 2], |t| t.position)
    }
}

/// The paper's six circles across the workspace (Sec. IV: "circular trajectories in different
/// parts of the excavator's workspace"; positions and radius ours), at the paper's mean speed of
/// 0.1 m/s, each after a 2 s hold at its start.
pub fn six_circles() -> Result<Vec<Trajectory>> {
    const CENTRES: [[f64; 2]; 6] =
        [[4.2, 0.6], [5.2, 0.6], [6.2, 0.6], [4.2, -0.6], [5.2, -0.6], [6.2, -0.6]];
    CENTRES
        .iter()
        .enumerate()
        .map(|(i, c)| Trajectory::circle(format!("circle {}", i + 1), *c, 0.5, 0.1, 2.0))
        .collect()
}

/// An arm a controller can drive at 100 Hz: the ground-truth [`M545`], or a learned simulator.
pub trait TrackedArm {
    /// The latest sensor readings.
    fn readings(&self) -> M545Readings;
    /// Applies valve setpoints for one 10 ms step.
    fn step(&mut self, u: [f64; 4]) -> Result<M545Readings>;
    /// The shovel contact point the errors are measured on (the true one where there is one).
    fn contact(&self) -> [f64; 2];
    /// Whether the arm is now in a state the machine forbids (joint limit, collision).
    fn violates(&self) -> bool;
}

impl TrackedArm for M545 {
    fn readings(&self) -> M545Readings {
        *M545::readings(self)
    }

    fn step(&mut self, u: [f64; 4]) -> Result<M545Readings> {
        Ok(M545::step(self, u))
    }

    fn contact(&self) -> [f64; 2] {
        self.true_points().contact
    }

    fn violates(&self) -> bool {
        self.kinematics().violation(&self.true_joint_positions()).is_some()
    }
}

/// A controller of the shovel position: valve setpoints from the readings and the target.
pub trait TrackingController {
    /// Called once before a trajectory, with the arm's readings at rest.
    fn reset(&mut self, readings: &M545Readings);
    /// The setpoints for the next 10 ms. `reference[0]` is this step's target, the rest the
    /// reference's future steps (a trajectory controller may look ahead; a position-command
    /// controller reads only the first).
    fn command(&mut self, readings: &M545Readings, reference: &[TargetSample]) -> Result<[f64; 4]>;
}

/// Every setpoint zero, whatever the reference: the valves closed. On the machine the arm holds
/// still (inside the valves' dead zone); in a learned simulator whatever it does is its model's
/// error at rest, integrated.
#[derive(Clone, Copy, Debug, Default)]
pub struct ZeroSetpoints;

impl TrackingController for ZeroSetpoints {
    fn reset(&mut self, _readings: &M545Readings) {}

    fn command(
        &mut self,
        _readings: &M545Readings,
        _reference: &[TargetSample],
    ) -> Result<[f64; 4]> {
        Ok([0.0; 4])
    }
}

/// One run of a trajectory: per step (hold included) the target, the contact reached and the
/// setpoints sent.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackingTrace {
    /// Steps of the hold before the reference moved.
    pub hold_steps: usize,
    /// Time of each step's end (s since the start of the hold).
    pub time_s: Vec<f64>,
    /// Target of each step.
    pub target: Vec<[f64; 2]>,
    /// Contact point after each step.
    pub contact: Vec<[f64; 2]>,
    /// Setpoints of each step.
    pub commands: Vec<[f64; 4]>,
    /// Steps that ended in a forbidden state.
    pub violation_steps: u64,
    /// Per joint, the steps that ended inside the allowed states after [`PUSH_WINDOW_S`] of
    /// setpoints beyond [`PUSH_SETPOINT`] one way (hold included); zero in traces written
    /// before it was counted.
    #[serde(default)]
    pub pushed_steps: [u64; 4],
    /// Per joint, those of `pushed_steps` after which the joint read exactly zero velocity
    /// ([`TrackingTrace::held_while_pushed`]).
    #[serde(default)]
    pub held_while_pushed_steps: [u64; 4],
}

/// Runs `trajectory` on `arm` with `controller`: the hold, then every target for one step.
pub fn track(
    arm: &mut dyn TrackedArm,
    controller: &mut dyn TrackingController,
    trajectory: &Trajectory,
) -> Result<TrackingTrace> {
    let Some(first) = trajectory.targets.first().copied() else {
        return Err(Error::invalid_config("trajectory.targets", "is empty"));
    };
    let mut readings = arm.readings();
    controller.reset(&readings);
    let mut trace = TrackingTrace { hold_steps: trajectory.hold_steps, ..Default::default() };
    let reference: Vec<TargetSample> = std::iter::repeat_n(first, trajectory.hold_steps)
        .chain(trajectory.targets.iter().copied())
        .collect();
    let window = (PUSH_WINDOW_S / STEP_S).round() as usize;
    // Per joint: the sign of the setpoints beyond PUSH_SETPOINT and how many steps in a row.
    let mut push = [(0.0f64, 0usize); 4];
    for (k, target) in reference.iter().enumerate() {
        let u = controller.command(&readings, &reference[k..])?;
        readings = arm.step(u)?;
        trace.time_s.push((k + 1) as f64 * STEP_S);
        trace.target.push(target.position);
        trace.contact.push(arm.contact());
        trace.commands.push(u);
        let violates = arm.violates();
        trace.violation_steps += u64::from(violates);
        for (j, (sign, run)) in push.iter_mut().enumerate() {
            let s = if u[j].abs() > PUSH_SETPOINT { u[j].signum() } else { 0.0 };
            *run = if s != 0.0 && s == *sign { *run + 1 } else { usize::from(s != 0.0) };
            *sign = s;
            if *run >= window && !violates {
                trace.pushed_steps[j] += 1;
                trace.held_while_pushed_steps[j] += u64::from(readings.joint_vel[j] == 0.0);
            }
        }
    }
    Ok(trace)
}

/// Table IV's measures of one run (over the moving part, after the hold).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackingMetrics {
    /// Mean distance between target and contact (m).
    pub e_avg_m: f64,
    /// Largest distance (m).
    pub e_max_m: f64,
    /// Largest contact speed (m/s).
    pub v_max_m_s: f64,
    /// `e_max / v_max` (s): the lag the largest error amounts to at the largest speed; `None`
    /// when the contact never moved.
    pub rho_s: Option<f64>,
}

/// How the step of Fig. 7 was followed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepResponse {
    /// Largest travel past the goal along the step's direction (m; 0 when it never passes).
    pub overshoot_m: f64,
    /// Time after the step until the contact stays within [`SETTLING_BAND_M`] of the goal (s);
    /// `None` when it never settles.
    pub settling_time_s: Option<f64>,
    /// Distance to the goal at the end (m).
    pub final_error_m: f64,
}

/// The band a step response settles into (m).
pub const SETTLING_BAND_M: f64 = 0.05;

/// A setpoint beyond this, held one way for [`PUSH_WINDOW_S`], moves every joint of the M545:
/// it is above every valve's breakaway (about 0.27 with the dead zone and stiction) and the
/// window is longer than the longest delay and lag (about 0.9 s). A joint that stands still
/// then, inside the allowed states, is held by something other than the valves: in a learned
/// simulator, its model ([`TrackingTrace::held_while_pushed`]).
pub const PUSH_SETPOINT: f64 = 0.4;

/// How long a setpoint stays beyond [`PUSH_SETPOINT`] before its joint must move (s).
pub const PUSH_WINDOW_S: f64 = 1.0;

/// The largest shift [`TrackingTrace::best_lag`] tries (s).
pub const MAX_LAG_S: f64 = 4.0;

/// Setpoints within this of zero have no sign for [`TrackingTrace::setpoint_reversals_per_s`]
/// (below the valves' dead zone, so a reversal there moves nothing).
pub const REVERSAL_BAND: f64 = 0.1;

/// `held / pushed` per joint, `None` where nothing was pushed.
pub fn held_share(held: &[u64; 4], pushed: &[u64; 4]) -> [Option<f64>; 4] {
    std::array::from_fn(|j| (pushed[j] > 0).then(|| held[j] as f64 / pushed[j] as f64))
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl TrackingTrace {
    /// Distance from the contact after the first step to the contact after the last (m).
    pub fn displacement_m(&self) -> f64 {
        match (self.contact.first(), self.contact.last()) {
            (Some(a), Some(b)) => distance(*a, *b),
            _ => 0.0,
        }
    }

    /// Table IV's measures over the steps after the hold.
    pub fn metrics(&self) -> TrackingMetrics {
        let from = self.hold_steps.min(self.contact.len());
        let errors: Vec<f64> =
            (from..self.contact.len()).map(|k| distance(self.target[k], self.contact[k])).collect();
        let e_avg_m = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
        let e_max_m = errors.iter().copied().fold(0.0, f64::max);
        let v_max_m_s = (from.max(1)..self.contact.len())
            .map(|k| distance(self.contact[k], self.contact[k - 1]) / STEP_S)
            .fold(0.0, f64::max);
        let rho_s = (v_max_m_s > 0.0).then(|| e_max_m / v_max_m_s);
        TrackingMetrics { e_avg_m, e_max_m, v_max_m_s, rho_s }
    }

    /// The time shift that best aligns the contact with the target after the hold, and the
    /// |e|avg left at it: `(lag_s, e_avg_m)` over shifts of 0 to [`MAX_LAG_S`] in steps of 0.1 s,
    /// the contact at t against the target at t - lag. A controller that follows the reference
    /// late, as one trained on fixed goals may, has most of its error in the lag.
    pub fn best_lag(&self) -> (f64, f64) {
        let from = self.hold_steps.min(self.contact.len());
        let n = self.contact.len();
        let stride = (0.1 / STEP_S).round() as usize;
        let max = (MAX_LAG_S / STEP_S).round() as usize;
        let mut best = (0.0, f64::INFINITY);
        for shift in (0..=max).step_by(stride) {
            // The target before the hold's end is the hold's own (it stood still there).
            let e: f64 = (from..n)
                .map(|k| distance(self.contact[k], self.target[k.saturating_sub(shift).max(from)]))
                .sum::<f64>();
            let e = e / (n - from).max(1) as f64;
            if e < best.1 {
                best = (shift as f64 * STEP_S, e);
            }
        }
        best
    }

    /// How often a setpoint reverses after the hold: sign changes per second and joint, a
    /// setpoint counting as signed only beyond [`REVERSAL_BAND`] (so that one hovering at zero
    /// reverses nothing). A smooth controller reverses a joint a few times a circle; one that
    /// dithers its valves many times a second.
    pub fn setpoint_reversals_per_s(&self) -> f64 {
        let from = self.hold_steps.min(self.commands.len());
        let moving = &self.commands[from..];
        if moving.is_empty() {
            return 0.0;
        }
        let mut reversals = 0usize;
        for j in 0..4 {
            let mut sign = 0.0;
            for u in moving {
                if u[j].abs() > REVERSAL_BAND {
                    let s = u[j].signum();
                    reversals += usize::from(sign != 0.0 && s != sign);
                    sign = s;
                }
            }
        }
        reversals as f64 / (4.0 * moving.len() as f64 * STEP_S)
    }

    /// Per joint, the share of the steps pushed for [`PUSH_WINDOW_S`] beyond [`PUSH_SETPOINT`]
    /// (inside the allowed states) after which the joint stood still; `None` for a joint never
    /// pushed that long. On the machine every such joint moves, so a share above zero in a
    /// learned simulator is its model holding a joint the valves would move.
    pub fn held_while_pushed(&self) -> [Option<f64>; 4] {
        held_share(&self.held_while_pushed_steps, &self.pushed_steps)
    }

    /// The step response: overshoot along the step, settling time, final error.
    pub fn step_response(&self) -> StepResponse {
        let from = self.hold_steps.min(self.contact.len());
        let (Some(start), Some(goal)) = (self.target.get(from), self.target.last()) else {
            return StepResponse { overshoot_m: 0.0, settling_time_s: None, final_error_m: 0.0 };
        };
        let d = [goal[0] - start[0], goal[1] - start[1]];
        let len = d[0].hypot(d[1]).max(1e-12);
        let dir = [d[0] / len, d[1] / len];
        let past = |c: &[f64; 2]| (c[0] - goal[0]) * dir[0] + (c[1] - goal[1]) * dir[1];
        let overshoot_m = self.contact[from..].iter().map(past).fold(0.0, f64::max);
        let last_out = (from..self.contact.len())
            .rev()
            .find(|&k| distance(self.contact[k], *goal) > SETTLING_BAND_M);
        let settling_time_s = match last_out {
            None => Some(0.0),
            Some(k) if k + 1 < self.contact.len() => Some((k + 1 - from) as f64 * STEP_S),
            Some(_) => None,
        };
        let final_error_m = self.contact.last().map_or(0.0, |c| distance(*c, *goal));
        StepResponse { overshoot_m, settling_time_s, final_error_m }
    }
}

/// Joint positions that put the shovel contact at `target`: damped least squares from `seed`,
/// and where that stalls at a limit, from the starts of a 3^4 grid over the joint ranges nearest
/// to `seed` first. `None` when no allowed configuration reaches it to 1 mm.
pub fn joints_for(
    kinematics: &ArmKinematics,
    target: [f64; 2],
    seed: [f64; 4],
) -> Option<[f64; 4]> {
    let g = kinematics.geometry();
    let mut starts: Vec<[f64; 4]> = (0..81)
        .map(|k| {
            let mut q = [0.0; 4];
            let mut code = k;
            for (i, qi) in q.iter_mut().enumerate() {
                let f = 0.2 + 0.3 * (code % 3) as f64;
                code /= 3;
                *qi = g.joint_min[i] + f * (g.joint_max[i] - g.joint_min[i]);
            }
            q
        })
        .collect();
    let far = |q: &[f64; 4]| q.iter().zip(&seed).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    starts.sort_by(|a, b| far(a).total_cmp(&far(b)));
    std::iter::once(seed).chain(starts).find_map(|s| descend(kinematics, target, s))
}

/// Damped least squares from `q` inside the joint limits.
fn descend(kinematics: &ArmKinematics, target: [f64; 2], mut q: [f64; 4]) -> Option<[f64; 4]> {
    let g = kinematics.geometry();
    for _ in 0..300 {
        let c = kinematics.shovel_position(&q);
        let e = [target[0] - c[0], target[1] - c[1]];
        if e[0].hypot(e[1]) < 1e-3 {
            return kinematics.violation(&q).is_none().then_some(q);
        }
        let j = kinematics.jacobian(&q);
        // dq = J^T (J J^T + l^2 I)^-1 e
        let l2 = 1e-2;
        let a = [
            [dot4(&j[0], &j[0]) + l2, dot4(&j[0], &j[1])],
            [dot4(&j[1], &j[0]), dot4(&j[1], &j[1]) + l2],
        ];
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        let y = [(a[1][1] * e[0] - a[0][1] * e[1]) / det, (a[0][0] * e[1] - a[1][0] * e[0]) / det];
        for i in 0..4 {
            let dq = j[0][i] * y[0] + j[1][i] * y[1];
            q[i] = (q[i] + 0.5 * dq).clamp(g.joint_min[i], g.joint_max[i]);
        }
    }
    None
}

fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spline_starts_and_ends_at_rest_with_the_papers_mean_and_peak_speed() {
        let c = Trajectory::circle("c", [5.0, 0.0], 0.5, 0.1, 2.0).unwrap();
        assert_eq!(c.hold_steps, 200);
        let speed = |t: &TargetSample| t.velocity[0].hypot(t.velocity[1]);
        let (first, last) = (c.targets[0], c.targets[c.targets.len() - 1]);
        assert!(speed(&first) < 1e-12 && speed(&last) < 1e-12, "zero velocity at the ends");
        assert!(distance(first.position, last.position) < 1e-9, "a closed circle");
        // Acceleration at the ends: the speed's first difference vanishes to second order.
        let dv = speed(&c.targets[1]) / STEP_S;
        assert!(dv < 1e-3, "zero acceleration at the start: {dv}");
        let mean = c.targets.iter().map(speed).sum::<f64>() / c.targets.len() as f64;
        let peak = c.targets.iter().map(speed).fold(0.0, f64::max);
        assert!((mean - 0.1).abs() < 1e-3, "mean {mean}");
        assert!((peak - 0.1875).abs() < 1e-4, "peak {peak}");
        // The velocities are the positions' derivative.
        let k = c.targets.len() / 3;
        let fd = [
            (c.targets[k + 1].position[0] - c.targets[k - 1].position[0]) / (2.0 * STEP_S),
            (c.targets[k + 1].position[1] - c.targets[k - 1].position[1]) / (2.0 * STEP_S),
        ];
        assert!(distance(fd, c.targets[k].velocity) < 1e-5);
        assert_eq!(quintic(0.5), (0.5, QUINTIC_PEAK_OVER_MEAN));
        assert!(Trajectory::circle("bad", [0.0; 2], -1.0, 0.1, 0.0).is_err());
    }

    #[test]
    fn the_best_lag_finds_a_contact_that_follows_the_target_late() {
        // A target moving 1 cm a step for 300 steps after a 10-step hold, and a contact 50
        // steps (0.5 s) behind it: the lag is 0.5 s and nothing is left at it.
        let mut trace = TrackingTrace { hold_steps: 10, ..Default::default() };
        for k in 0..310usize {
            let x = |k: usize| 0.01 * k.saturating_sub(10) as f64;
            trace.target.push([x(k), 0.0]);
            trace.contact.push([x(k.saturating_sub(50)), 0.0]);
        }
        let (lag, left) = trace.best_lag();
        assert!((lag - 0.5).abs() < 1e-9 && left < 1e-12, "{lag} {left}");
        assert!(trace.metrics().e_avg_m > 0.4, "unshifted, it is 50 cm behind most of the way");
        assert_eq!(TrackingTrace::default().best_lag().0, 0.0);
    }

    #[test]
    fn setpoint_reversals_count_sign_changes_beyond_the_band_after_the_hold() {
        let mut trace = TrackingTrace { hold_steps: 2, ..Default::default() };
        // The hold's reversals do not count; 0.05 has no sign; the boom reverses twice
        // (+0.5 -> -0.3 -> +0.2), the others never, over 5 steps after the hold.
        let boom = [0.9, -0.9, 0.5, 0.05, -0.3, -0.05, 0.2];
        for u in boom {
            trace.commands.push([u, 0.4, 0.0, -0.2]);
        }
        let per_s = trace.setpoint_reversals_per_s();
        assert!((per_s - 2.0 / (4.0 * 5.0 * STEP_S)).abs() < 1e-9, "{per_s}");
        assert_eq!(TrackingTrace::default().setpoint_reversals_per_s(), 0.0);
    }

    #[test]
    fn step_responses_and_metrics_by_hand() {
        let s = Trajectory::step([4.0, 0.0], [1.0, 0.0], 1.0, 2.0);
        assert_eq!((s.hold_steps, s.targets.len()), (100, 200));
        assert_eq!(s.targets[1].position, [5.0, 0.0]);
        // A contact that moves 2 cm/step, passes the goal by 10 cm and comes back.
        let mut trace = TrackingTrace { hold_steps: 1, ..Default::default() };
        let xs = [4.0, 4.0, 4.5, 5.1, 5.02, 5.0, 5.0];
        for (k, x) in xs.iter().enumerate() {
            trace.time_s.push(k as f64 * STEP_S);
            trace.target.push(if k <= 1 { [4.0, 0.0] } else { [5.0, 0.0] });
            trace.contact.push([*x, 0.0]);
        }
        let r = trace.step_response();
        assert!((r.overshoot_m - 0.1).abs() < 1e-12);
        assert_eq!(r.settling_time_s, Some(3.0 * STEP_S));
        let m = trace.metrics();
        assert!((m.v_max_m_s - 0.6 / STEP_S).abs() < 1e-9);
        assert!((m.e_max_m - 0.5).abs() < 1e-12, "the first step after the target moved");
    }

    /// Setpoints that never change.
    struct Constant([f64; 4]);

    impl TrackingController for Constant {
        fn reset(&mut self, _readings: &M545Readings) {}

        fn command(&mut self, _: &M545Readings, _: &[TargetSample]) -> Result<[f64; 4]> {
            Ok(self.0)
        }
    }

    /// Constant setpoints but the boom's, negated for call `at` (0-based).
    struct FlipOnce {
        u: [f64; 4],
        calls: usize,
        at: usize,
    }

    impl TrackingController for FlipOnce {
        fn reset(&mut self, _readings: &M545Readings) {}

        fn command(&mut self, _: &M545Readings, _: &[TargetSample]) -> Result<[f64; 4]> {
            let mut u = self.u;
            if self.calls == self.at {
                u[0] = -u[0];
            }
            self.calls += 1;
            Ok(u)
        }
    }

    /// An arm whose boom never moves and whose other joints move with their setpoints: a
    /// learned simulator holding one joint.
    struct HeldBoom(M545Readings);

    impl TrackedArm for HeldBoom {
        fn readings(&self) -> M545Readings {
            self.0
        }

        fn step(&mut self, u: [f64; 4]) -> Result<M545Readings> {
            self.0.joint_vel = [0.0, 0.1 * u[1], 0.1 * u[2], 0.1 * u[3]];
            Ok(self.0)
        }

        fn contact(&self) -> [f64; 2] {
            [0.0; 2]
        }

        fn violates(&self) -> bool {
            false
        }
    }

    #[test]
    fn joints_held_while_pushed_count_after_the_window_and_the_machine_moves_every_one() {
        // 0.5 s hold + 1.5 s: 200 steps, of which the last 101 follow a full 1 s window.
        let reference = Trajectory::step([5.0, 0.0], [0.0, 0.0], 0.5, 1.5);
        let u = [0.5, -0.5, 0.3, 0.6];
        let readings = M545Readings {
            time_s: 0.0,
            joint_pos: [0.5, -1.2, 0.3, 0.2],
            joint_vel: [0.0; 4],
            cylinder_m: [0.0; 4],
            engine_rpm: 1800.0,
            oil_temp_c: 40.0,
        };
        let trace = track(&mut HeldBoom(readings), &mut Constant(u), &reference).unwrap();
        assert_eq!(trace.pushed_steps, [101, 101, 0, 101], "the telescope's 0.3 is no push");
        assert_eq!(trace.held_while_pushed(), [Some(1.0), Some(0.0), None, Some(0.0)]);
        // A boom setpoint that flips sign for step 149 restarts its window: steps 99-148 end
        // a full one, and the run after the flip ends before another fills.
        let mut flip = FlipOnce { u, calls: 0, at: 149 };
        let trace = track(&mut HeldBoom(readings), &mut flip, &reference).unwrap();
        assert_eq!(trace.pushed_steps, [50, 101, 0, 101]);
        // The machine: every joint pushed that long moves (the valves' breakaway is below the
        // push and their delays shorter than the window).
        let conditions = crate::hydraulic::OperatingConditions::default();
        let mut machine = M545::new(crate::hydraulic::M545Config::default(), conditions).unwrap();
        let trace = track(&mut machine, &mut Constant(u), &reference).unwrap();
        assert_eq!(trace.pushed_steps, [101, 101, 0, 101]);
        assert_eq!(trace.held_while_pushed(), [Some(0.0), Some(0.0), None, Some(0.0)]);
    }
}
