//! Forward kinematics of the M545 arm in the cabin frame (x forward, z up), its Jacobian, gravity
//! loads, and the checks that end an episode: joint limits, self-collision, ground collision.

use serde::{Deserialize, Serialize};

use super::config::GeometryConfig;

/// Standard gravity (m/s^2).
pub const GRAVITY_M_S2: f64 = 9.81;

/// The arm's key points for a joint configuration, cabin frame `[x, z]` (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmPoints {
    /// Boom pivot on the cabin.
    pub boom_pivot: [f64; 2],
    /// Dipper pivot at the boom tip.
    pub dipper_pivot: [f64; 2],
    /// Shovel pivot at the telescope tip.
    pub shovel_pivot: [f64; 2],
    /// Shovel contact point (tooth tip): the point the controller tracks.
    pub contact: [f64; 2],
    /// Absolute angles of boom, dipper and shovel from the x axis (rad).
    pub link_angles: [f64; 3],
}

impl ArmPoints {
    /// The points the ground and self-collision checks watch: dipper pivot, shovel pivot, the
    /// shovel's middle and its contact point.
    pub fn collision_points(&self) -> [[f64; 2]; 4] {
        let shovel_mid = scale(add(self.shovel_pivot, self.contact), 0.5);
        [self.dipper_pivot, self.shovel_pivot, shovel_mid, self.contact]
    }
}

/// Why a configuration is not allowed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ArmViolation {
    /// Joint `0..4` (boom, dipper, telescope, shovel) is outside its limits.
    JointLimit(usize),
    /// The shovel or the dipper tip is inside the cabin/chassis box.
    SelfCollision,
    /// A point of the arm is below the ground.
    GroundCollision,
}

/// Kinematics of one M545 arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmKinematics {
    geometry: GeometryConfig,
}

impl ArmKinematics {
    /// Kinematics for a (validated) geometry.
    pub fn new(geometry: GeometryConfig) -> Self {
        Self { geometry }
    }

    /// The geometry these kinematics use.
    pub fn geometry(&self) -> &GeometryConfig {
        &self.geometry
    }

    /// Key points of the arm at joint positions `q` (boom, dipper, telescope, shovel).
    pub fn points(&self, q: &[f64; 4]) -> ArmPoints {
        let g = &self.geometry;
        let boom_pivot = g.boom_pivot_m;
        let t1 = q[0];
        let t2 = t1 + q[1];
        let t4 = t2 + q[3];
        let dipper_pivot = add(boom_pivot, scale(unit(t1), g.boom_length_m));
        let shovel_pivot = add(dipper_pivot, scale(unit(t2), g.dipper_length_m + q[2]));
        let contact = add(shovel_pivot, scale(unit(t4), g.shovel_length_m));
        ArmPoints { boom_pivot, dipper_pivot, shovel_pivot, contact, link_angles: [t1, t2, t4] }
    }

    /// Shovel contact position `[x, z]` (m).
    pub fn shovel_position(&self, q: &[f64; 4]) -> [f64; 2] {
        self.points(q).contact
    }

    /// d(contact)/dq as rows x and z, columns boom, dipper, telescope, shovel.
    pub fn jacobian(&self, q: &[f64; 4]) -> [[f64; 4]; 2] {
        let p = self.points(q);
        let c = p.contact;
        let rot = |about: [f64; 2]| [-(c[1] - about[1]), c[0] - about[0]];
        let d1 = rot(p.boom_pivot);
        let d2 = rot(p.dipper_pivot);
        let d3 = unit(p.link_angles[1]);
        let d4 = rot(p.shovel_pivot);
        [[d1[0], d2[0], d3[0], d4[0]], [d1[1], d2[1], d3[1], d4[1]]]
    }

    /// The first violated rule at `q`, or `None` when the configuration is allowed.
    pub fn violation(&self, q: &[f64; 4]) -> Option<ArmViolation> {
        let g = &self.geometry;
        if let Some(j) = (0..4).find(|&j| !(q[j] >= g.joint_min[j] && q[j] <= g.joint_max[j])) {
            return Some(ArmViolation::JointLimit(j));
        }
        let tips = self.points(q).collision_points();
        if tips.iter().any(|pt| pt[1] < g.ground_z_m) {
            return Some(ArmViolation::GroundCollision);
        }
        let [x0, x1, z0, z1] = g.cabin_box_m;
        let inside = |pt: &[f64; 2]| pt[0] > x0 && pt[0] < x1 && pt[1] > z0 && pt[1] < z1;
        if tips[1..].iter().any(inside) {
            return Some(ArmViolation::SelfCollision);
        }
        None
    }

    /// Generalised gravity forces on the joints (N m for revolute, N for the telescope), positive
    /// in the direction of increasing joint position: what gravity does to each actuator.
    pub fn gravity_forces(&self, q: &[f64; 4]) -> [f64; 4] {
        let g = &self.geometry;
        let p = self.points(q);
        let [m_boom, m_dipper, m_shovel] = g.link_mass_kg;
        let com_boom = scale(add(p.boom_pivot, p.dipper_pivot), 0.5);
        let com_dipper = scale(add(p.dipper_pivot, p.shovel_pivot), 0.5);
        let com_shovel = scale(add(p.shovel_pivot, p.contact), 0.5);
        let sin2 = p.link_angles[1].sin();
        // dz/dq_j of each centre of mass (rotation about a pivot moves z by the lever in x).
        let dz_boom = m_boom * (com_boom[0] - p.boom_pivot[0])
            + m_dipper * (com_dipper[0] - p.boom_pivot[0])
            + m_shovel * (com_shovel[0] - p.boom_pivot[0]);
        let dz_dipper = m_dipper * (com_dipper[0] - p.dipper_pivot[0])
            + m_shovel * (com_shovel[0] - p.dipper_pivot[0]);
        let dz_telescope = (0.5 * m_dipper + m_shovel) * sin2;
        let dz_shovel = m_shovel * (com_shovel[0] - p.shovel_pivot[0]);
        [dz_boom, dz_dipper, dz_telescope, dz_shovel].map(|dz| -GRAVITY_M_S2 * dz)
    }
}

fn unit(angle: f64) -> [f64; 2] {
    [angle.cos(), angle.sin()]
}

fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

fn scale(a: [f64; 2], s: f64) -> [f64; 2] {
    [a[0] * s, a[1] * s]
}
