//! The cylinder-joint conversion of the M545's arm: each joint's cylinder length for a joint
//! position and its lever arm `dL/dq`, from the machine's linkage geometry.
//!
//! The machine integrates its cylinders through it; a controller that works "on cylinder
//! level" (the paper's IK baseline, Sec. IV: it "requires the geometric cylinder-joint
//! conversion") maps joint velocities to cylinder velocities through it.

use super::config::M545Config;
use super::linkage::Linkage;
use crate::Result;

/// How one joint's cylinder moves the joint.
#[derive(Clone, Debug)]
pub(crate) enum JointMap {
    Linkage(Linkage),
    /// The telescope: joint position is the cylinder's extension.
    Direct,
}

impl JointMap {
    pub(crate) fn joint(&self, length: f64) -> f64 {
        match self {
            Self::Linkage(l) => l.joint_from_length(length),
            Self::Direct => length,
        }
    }

    pub(crate) fn length(&self, q: f64) -> Option<f64> {
        match self {
            Self::Linkage(l) => l.length_from_joint(q),
            Self::Direct => Some(q),
        }
    }

    /// Joint position and dq/dL.
    pub(crate) fn eval(&self, length: f64) -> (f64, f64) {
        match self {
            Self::Linkage(l) => l.eval(length),
            Self::Direct => (length, 1.0),
        }
    }
}

/// The four joints' cylinder-joint conversions (boom, dipper, telescope, shovel), checked over
/// each joint's range out to its end stop.
#[derive(Clone, Debug)]
pub struct CylinderMap {
    maps: [JointMap; 4],
}

impl CylinderMap {
    /// The conversion of `config`'s linkages over its joint ranges widened by the end-stop
    /// margins. Fails where a linkage does not assemble or is near a toggle in that range.
    pub fn new(config: &M545Config) -> Result<Self> {
        let linkage = |name: &str, cfg, j: usize| {
            let (lo, hi) = config.geometry.end_stops(j);
            Linkage::new(cfg, lo, hi)
                .map(JointMap::Linkage)
                .map_err(|reason| crate::Error::invalid_config(format!("linkages.{name}"), reason))
        };
        Ok(Self {
            maps: [
                linkage("boom", &config.linkages.boom, 0)?,
                linkage("dipper", &config.linkages.dipper, 1)?,
                JointMap::Direct,
                linkage("shovel", &config.linkages.shovel, 3)?,
            ],
        })
    }

    /// Joint `j`'s map, for the machine.
    pub(crate) fn map(&self, j: usize) -> &JointMap {
        &self.maps[j]
    }

    /// Joint `j`'s cylinder length at joint position `q` (m), `None` where it does not assemble.
    pub fn length(&self, j: usize, q: f64) -> Option<f64> {
        self.maps[j].length(q)
    }

    /// Each joint's lever arm `|dL/dq|` at joint positions `q`: cylinder speed per joint speed
    /// (m/rad; 1 for the telescope). Where a joint is outside its linkage's range the lever arm
    /// is NaN.
    pub fn lever_arms(&self, q: &[f64; 4]) -> [f64; 4] {
        std::array::from_fn(|j| match self.maps[j].length(q[j]) {
            Some(length) => 1.0 / self.maps[j].eval(length).1.abs(),
            None => f64::NAN,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lever_arms_match_finite_differences_of_the_lengths() {
        let config = M545Config::default();
        let map = CylinderMap::new(&config).unwrap();
        let g = &config.geometry;
        let q: [f64; 4] = std::array::from_fn(|j| 0.5 * (g.joint_min[j] + g.joint_max[j]));
        let arms = map.lever_arms(&q);
        for j in 0..4 {
            let h = 1e-6;
            let d =
                (map.length(j, q[j] + h).unwrap() - map.length(j, q[j] - h).unwrap()) / (2.0 * h);
            assert!(
                (arms[j] - d.abs()).abs() < 1e-6 * (1.0 + d.abs()),
                "joint {j}: {} vs {d}",
                arms[j]
            );
        }
        assert_eq!(arms[2], 1.0);
        // Outside the range the linkage does not assemble: NaN, not a panic.
        assert!(map.lever_arms(&[10.0, q[1], q[2], q[3]])[0].is_nan());
    }
}
