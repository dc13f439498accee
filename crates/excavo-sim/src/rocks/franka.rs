//! The Franka Panda as a serial chain read from URDF: forward kinematics, the geometric Jacobian,
//! inverse kinematics with joint limits as a sequence of QPs solved by clarabel, and the Cartesian
//! stiffness that a joint impedance presents at the tool.

use std::path::Path;

use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};

use super::primitive::BucketPose;
use crate::{Error, Result};

/// The Panda with the excavo bucket, as shipped in `assets/franka/panda_bucket.urdf`.
pub const PANDA_BUCKET_URDF: &str = include_str!("../../../../assets/franka/panda_bucket.urdf");

/// The Panda's "ready" configuration (rad), the usual start of Franka's examples.
pub const PANDA_READY: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// One revolute joint of the chain.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmJoint {
    /// The URDF name.
    pub name: String,
    /// Pose of the joint frame in its parent link's frame (fixed joints before it folded in).
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame (unit).
    pub axis: Vector3<f64>,
    /// Lower position limit (rad).
    pub lower: f64,
    /// Upper position limit (rad).
    pub upper: f64,
    /// Velocity limit (rad/s).
    pub velocity: f64,
}

/// Why [`Arm::ik`] stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkReport {
    /// Iterations taken.
    pub iterations: usize,
    /// Final position error (m).
    pub position_error: f64,
    /// Final orientation error (rad).
    pub angle_error: f64,
}

/// Settings of the inverse kinematics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkSettings {
    /// Position tolerance (m): 1e-6.
    pub position_tolerance: f64,
    /// Orientation tolerance (rad): 1e-6.
    pub angle_tolerance: f64,
    /// Most QP iterations: 100.
    pub max_iterations: usize,
    /// Largest joint step per iteration (rad): 0.2.
    pub max_step: f64,
    /// Levenberg-Marquardt damping of the joint step: 1e-4 (vanishes as the step does).
    pub damping: f64,
}

impl Default for IkSettings {
    fn default() -> Self {
        Self {
            position_tolerance: 1e-6,
            angle_tolerance: 1e-6,
            max_iterations: 100,
            max_step: 0.2,
            damping: 1e-4,
        }
    }
}

/// A serial arm of revolute joints from its base link to a tool link.
#[derive(Clone, Debug, PartialEq)]
pub struct Arm {
    /// The robot's URDF name.
    pub name: String,
    /// The joints from base to tool.
    pub joints: Vec<ArmJoint>,
    /// Pose of the tool frame in the last joint's frame (trailing fixed joints).
    pub tool: Isometry3<f64>,
    /// IK settings.
    pub ik_settings: IkSettings,
}

/// Largest joint offset a URDF may give (m): no arm is a kilometre long, and beyond this the
/// forward kinematics lose the millimetres the bucket needs.
pub const MAX_URDF_OFFSET_M: f64 = 1e3;

/// Largest angle a URDF may give in an origin or a joint limit (rad).
pub const MAX_URDF_ANGLE_RAD: f64 = 100.0;

fn urdf_pose(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [r, p, yaw] = pose.rpy.0;
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw))
}

impl Arm {
    /// The Panda with the excavo bucket ([`PANDA_BUCKET_URDF`]), tool link `bucket`.
    pub fn panda_bucket() -> Self {
        // The embedded file is tested; failing to parse it is a build defect.
        Self::from_urdf_str(PANDA_BUCKET_URDF, "bucket", "embedded panda_bucket.urdf")
            .unwrap_or_else(|e| unreachable!("the embedded URDF is valid: {e}"))
    }

    /// Reads the chain ending at link `tool` from a URDF file.
    pub fn from_urdf_file(path: &Path, tool: &str) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        Self::from_urdf_str(&text, tool, &path.display().to_string())
    }

    /// Reads the chain ending at link `tool` from URDF text; `source` names it in errors.
    ///
    /// Fixed joints are folded into the next joint's origin (or the tool transform); a joint type
    /// other than revolute or fixed, a missing or non-finite limit, or a tool link not reachable
    /// from a single root is an [`Error::InvalidUrdf`].
    pub fn from_urdf_str(text: &str, tool: &str, source: &str) -> Result<Self> {
        let bad = |reason: String| Error::InvalidUrdf { origin: source.to_string(), reason };
        let robot = urdf_rs::read_from_string(text).map_err(|e| bad(e.to_string()))?;
        if !robot.links.iter().any(|l| l.name == tool) {
            return Err(bad(format!("no link named `{tool}`")));
        }
        // Walk from the tool up to the root, then reverse.
        let mut chain = Vec::new();
        let mut link = tool.to_string();
        while let Some(joint) = robot.joints.iter().find(|j| j.child.link == link) {
            if chain.len() > robot.joints.len() {
                return Err(bad("the joints form a cycle".into()));
            }
            chain.push(joint);
            link = joint.parent.link.clone();
        }
        chain.reverse();
        let mut joints = Vec::new();
        let mut pending = Isometry3::identity();
        for j in chain {
            let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
            if !(finite(&j.origin.xyz.0) && finite(&j.origin.rpy.0) && finite(&j.axis.xyz.0)) {
                return Err(bad(format!("joint `{}` has a non-finite origin or axis", j.name)));
            }
            let within = |v: &[f64; 3], max: f64| v.iter().all(|x| x.abs() <= max);
            if !(within(&j.origin.xyz.0, MAX_URDF_OFFSET_M)
                && within(&j.origin.rpy.0, MAX_URDF_ANGLE_RAD))
            {
                return Err(bad(format!(
                    "joint `{}`'s origin {:?} m, {:?} rad is beyond {MAX_URDF_OFFSET_M} m or \
                     {MAX_URDF_ANGLE_RAD} rad: not an arm's geometry",
                    j.name, j.origin.xyz.0, j.origin.rpy.0
                )));
            }
            let origin = pending * urdf_pose(&j.origin);
            match j.joint_type {
                urdf_rs::JointType::Fixed => pending = origin,
                urdf_rs::JointType::Revolute => {
                    let axis = Vector3::from(j.axis.xyz.0);
                    let norm = axis.norm();
                    let l = &j.limit;
                    let limits_ok = l.lower.is_finite()
                        && l.upper.is_finite()
                        && l.lower.abs() <= MAX_URDF_ANGLE_RAD
                        && l.upper.abs() <= MAX_URDF_ANGLE_RAD
                        && l.lower < l.upper
                        && l.velocity.is_finite()
                        && l.velocity > 0.0;
                    if !(norm.is_finite() && norm > 1e-9) {
                        return Err(bad(format!("joint `{}` has a zero axis", j.name)));
                    }
                    if !limits_ok {
                        return Err(bad(format!(
                            "joint `{}` needs finite limits lower < upper and a velocity > 0 (got {} .. {}, {})",
                            j.name, l.lower, l.upper, l.velocity
                        )));
                    }
                    joints.push(ArmJoint {
                        name: j.name.clone(),
                        origin,
                        axis: axis / norm,
                        lower: l.lower,
                        upper: l.upper,
                        velocity: l.velocity,
                    });
                    pending = Isometry3::identity();
                }
                ref other => {
                    return Err(bad(format!(
                        "joint `{}` is {other:?}; only revolute and fixed joints are supported",
                        j.name
                    )));
                }
            }
        }
        if joints.is_empty() {
            return Err(bad(format!("no revolute joint between the root and `{tool}`")));
        }
        Ok(Self { name: robot.name, joints, tool: pending, ik_settings: IkSettings::default() })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    fn check_q(&self, q: &[f64]) -> Result<()> {
        if q.len() != self.dof() || q.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid_config(
                "joint positions",
                format!("need {} finite values, got {:?}", self.dof(), q),
            ));
        }
        Ok(())
    }

    /// Whether every joint is within its limits.
    pub fn within_limits(&self, q: &[f64]) -> bool {
        q.len() == self.dof()
            && self.joints.iter().zip(q).all(|(j, &v)| v >= j.lower - 1e-12 && v <= j.upper + 1e-12)
    }

    /// Frames of every joint (after its rotation) and the tool, in the base frame.
    fn frames(&self, q: &[f64]) -> (Vec<Isometry3<f64>>, Isometry3<f64>) {
        let mut t = Isometry3::identity();
        let mut frames = Vec::with_capacity(self.dof());
        for (j, &angle) in self.joints.iter().zip(q) {
            let rotation = UnitQuaternion::from_scaled_axis(j.axis * angle);
            t = t * j.origin * Isometry3::from_parts(Translation3::identity(), rotation);
            frames.push(t);
        }
        (frames, t * self.tool)
    }

    /// The tool pose in the base frame at `q`.
    pub fn fk(&self, q: &[f64]) -> Result<Isometry3<f64>> {
        self.check_q(q)?;
        Ok(self.frames(q).1)
    }

    /// The geometric Jacobian at `q`: 6 x dof, rows linear velocity then angular velocity of the
    /// tool frame, in the base frame.
    pub fn jacobian(&self, q: &[f64]) -> Result<DMatrix<f64>> {
        self.check_q(q)?;
        Ok(self.jacobian_unchecked(q).1)
    }

    fn jacobian_unchecked(&self, q: &[f64]) -> (Isometry3<f64>, DMatrix<f64>) {
        let (frames, tool) = self.frames(q);
        let p = tool.translation.vector;
        let mut jac = DMatrix::zeros(6, self.dof());
        for (i, (f, j)) in frames.iter().zip(&self.joints).enumerate() {
            let w = f.rotation * j.axis;
            let v = w.cross(&(p - f.translation.vector));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
        }
        (tool, jac)
    }

    /// Joint positions whose tool pose is `target`, starting from `seed`, within the joint
    /// limits.
    ///
    /// Each iteration solves the QP `min |J dq - e|^2 + d |dq|^2` subject to the joint limits and
    /// a step bound, where `e` is the pose error (position, rotation vector); `d` is a small
    /// Levenberg-Marquardt damping. A pose that cannot be reached within the limits (the
    /// iterations stall or run out) is [`Error::Unreachable`], never a silently clamped answer.
    pub fn ik(&self, target: &Isometry3<f64>, seed: &[f64]) -> Result<(Vec<f64>, IkReport)> {
        self.check_q(seed)?;
        let s = self.ik_settings;
        let n = self.dof();
        let mut q: Vec<f64> =
            seed.iter().zip(&self.joints).map(|(v, j)| v.clamp(j.lower, j.upper)).collect();
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(50)
            .build()
            .unwrap_or_else(|e| unreachable!("the settings are valid: {e:?}"));
        let mut a = DMatrix::zeros(2 * n, n);
        for i in 0..n {
            a[(i, i)] = 1.0;
            a[(n + i, i)] = -1.0;
        }
        let a = crate::qp::dense_to_csc(&a);
        let mut best = f64::INFINITY;
        let mut stalled = 0;
        let mut report = IkReport { iterations: 0, position_error: 0.0, angle_error: 0.0 };
        for iteration in 0..=s.max_iterations {
            let (tool, jac) = self.jacobian_unchecked(&q);
            let dp = target.translation.vector - tool.translation.vector;
            let dr = (target.rotation * tool.rotation.inverse()).scaled_axis();
            report = IkReport {
                iterations: iteration,
                position_error: dp.norm(),
                angle_error: dr.norm(),
            };
            if report.position_error <= s.position_tolerance
                && report.angle_error <= s.angle_tolerance
            {
                return Ok((q, report));
            }
            let err = report.position_error + 0.1 * report.angle_error;
            if err < best * (1.0 - 1e-3) {
                best = err;
                stalled = 0;
            } else {
                stalled += 1;
                if stalled >= 8 {
                    break;
                }
            }
            if iteration == s.max_iterations {
                break;
            }
            let e = DVector::from_iterator(6, dp.iter().chain(dr.iter()).copied());
            let mut p = jac.transpose() * &jac;
            for i in 0..n {
                p[(i, i)] += s.damping;
            }
            let lin = -(jac.transpose() * e);
            let b: Vec<f64> = (0..2 * n)
                .map(|r| {
                    let (i, upper) = if r < n { (r, true) } else { (r - n, false) };
                    let j = &self.joints[i];
                    let room = if upper { j.upper - q[i] } else { q[i] - j.lower };
                    room.max(0.0).min(s.max_step)
                })
                .collect();
            let p = crate::qp::dense_to_csc_upper(&p);
            let cones = [NonnegativeConeT(2 * n)];
            let mut solver =
                DefaultSolver::new(&p, lin.as_slice(), &a, &b, &cones, settings.clone()).map_err(
                    |e| Error::Unreachable {
                        pose: describe_pose(target),
                        reason: format!("the IK QP could not be set up: {e:?}"),
                    },
                )?;
            solver.solve();
            if !matches!(solver.solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved)
            {
                return Err(Error::Unreachable {
                    pose: describe_pose(target),
                    reason: format!("the IK QP ended {:?}", solver.solution.status),
                });
            }
            for (i, dq) in solver.solution.x.iter().enumerate() {
                let j = &self.joints[i];
                q[i] = (q[i] + dq).clamp(j.lower, j.upper);
            }
        }
        Err(Error::Unreachable {
            pose: describe_pose(target),
            reason: format!(
                "no joint positions within the limits reach it: {:.2e} m, {:.2e} rad left after {} iterations",
                report.position_error, report.angle_error, report.iterations
            ),
        })
    }

    /// The tool's 6 x 6 Cartesian stiffness `(J K^-1 J^T)^-1` (rows/columns: x, y, z, rx, ry, rz)
    /// when every joint is held by the same joint stiffness `k` (N m / rad), e.g. the paper's
    /// joint impedance of 100 N m / rad. `None` at a singular configuration.
    pub fn cartesian_stiffness(&self, q: &[f64], k: f64) -> Result<Option<Matrix6<f64>>> {
        let jac = self.jacobian(q)?;
        let compliance = &jac * jac.transpose() / k;
        let c = Matrix6::from_iterator(compliance.iter().copied());
        Ok(c.try_inverse())
    }
}

/// The bucket pose of the world as a tool pose: position and a pitch `pitch` about world y.
pub fn bucket_isometry(pose: &BucketPose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose.x, pose.y, pose.z),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pose.pitch),
    )
}

/// A pose in one line: its position (m) and its rotation as an axis-angle vector (rad).
fn describe_pose(pose: &Isometry3<f64>) -> String {
    let (p, r) = (pose.translation.vector, pose.rotation.scaled_axis());
    format!(
        "at [{:.3}, {:.3}, {:.3}] m, rotated [{:.3}, {:.3}, {:.3}] rad",
        p.x, p.y, p.z, r.x, r.y, r.z
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_pose_flange_matches_franka() {
        // Up to the flange, the ready pose puts it at (0.307, 0, 0.590) pointing down (Franka's
        // documented value); the bucket lip hangs 11 cm below and 3.7 cm ahead of it.
        let arm = Arm::panda_bucket();
        assert_eq!(arm.dof(), 7);
        let tool = arm.fk(&PANDA_READY).unwrap();
        let flange = tool * Isometry3::translation(0.037, 0.0, 0.11);
        let p = flange.translation.vector;
        assert!((p - Vector3::new(0.307, 0.0, 0.590)).norm() < 2e-3, "{p}");
        // Bucket z is up.
        let up = tool.rotation * Vector3::z();
        assert!((up - Vector3::z()).norm() < 1e-9, "{up}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let arm = Arm::panda_bucket();
        let q = [0.1, -0.5, 0.2, -2.0, 0.3, 1.8, 0.5];
        let jac = arm.jacobian(&q).unwrap();
        let h = 1e-6;
        for i in 0..7 {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (tp, tm) = (arm.fk(&qp).unwrap(), arm.fk(&qm).unwrap());
            let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for r in 0..3 {
                assert!((jac[(r, i)] - v[r]).abs() < 1e-6);
                assert!((jac[(r + 3, i)] - w[r]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn ik_reaches_a_digging_pose_within_limits() {
        let arm = Arm::panda_bucket();
        let target = bucket_isometry(&BucketPose { x: 0.55, y: 0.03, z: 0.08, pitch: 0.3 });
        let (q, report) = arm.ik(&target, &PANDA_READY).unwrap();
        assert!(arm.within_limits(&q));
        let reached = arm.fk(&q).unwrap();
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-6);
        assert!((reached.rotation * target.rotation.inverse()).angle() < 1e-6);
        assert!(report.iterations < 60, "{report:?}");
    }

    #[test]
    fn unreachable_pose_is_an_error() {
        let arm = Arm::panda_bucket();
        let far = bucket_isometry(&BucketPose { x: 1.5, y: 0.0, z: 0.1, pitch: 0.0 });
        let err = arm.ik(&far, &PANDA_READY).unwrap_err();
        assert!(matches!(err, Error::Unreachable { .. }), "{err}");
    }

    #[test]
    fn invalid_urdf_is_a_typed_error() {
        let far_origin =
            PANDA_BUCKET_URDF.replacen(r#"xyz="0 0 0.333""#, r#"xyz="1e308 0 0.333""#, 1);
        assert_ne!(far_origin, PANDA_BUCKET_URDF);
        let missing_limit = PANDA_BUCKET_URDF.replace(
            r#"<limit lower="-1.7628" upper="1.7628" velocity="2.1750" effort="87"/>"#,
            "",
        );
        for (text, tool) in [
            ("<robot name='x'><link name='a'/>", "a"),
            (PANDA_BUCKET_URDF, "gripper"),
            (missing_limit.as_str(), "bucket"),
            (&PANDA_BUCKET_URDF.replace("revolute", "prismatic"), "bucket"),
            // An origin of 1e308 m is finite but no arm's: the probe's finding.
            (&far_origin, "bucket"),
        ] {
            let err = Arm::from_urdf_str(text, tool, "test").unwrap_err();
            assert!(matches!(err, Error::InvalidUrdf { .. }), "{err}");
        }
        let err = Arm::from_urdf_str(&far_origin, "bucket", "test").unwrap_err();
        assert!(err.to_string().contains("not an arm's geometry"), "{err}");
    }

    #[test]
    fn urdf_files_load_and_a_missing_one_is_an_io_error() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../assets/franka/panda_bucket.urdf");
        assert_eq!(Arm::from_urdf_file(&path, "bucket").unwrap(), Arm::panda_bucket());
        let err = Arm::from_urdf_file(&path.with_extension("missing"), "bucket").unwrap_err();
        assert!(matches!(err, Error::Io { .. }), "{err}");
        // Joint positions of the wrong length or not finite are typed errors too.
        let arm = Arm::panda_bucket();
        assert!(arm.fk(&[0.0; 6]).is_err());
        assert!(arm.jacobian(&[f64::NAN; 7]).is_err());
    }

    #[test]
    fn joint_impedance_gives_a_symmetric_positive_cartesian_stiffness() {
        let arm = Arm::panda_bucket();
        let target = bucket_isometry(&BucketPose { x: 0.5, y: 0.0, z: 0.1, pitch: 0.0 });
        let (q, _) = arm.ik(&target, &PANDA_READY).unwrap();
        let k = arm.cartesian_stiffness(&q, 100.0).unwrap().unwrap();
        assert!((k - k.transpose()).norm() < 1e-6 * k.norm());
        assert!(k.symmetric_eigenvalues().iter().all(|e| *e > 0.0));
    }
}
