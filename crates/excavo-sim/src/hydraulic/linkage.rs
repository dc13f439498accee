//! Cylinder-to-joint linkages: a cylinder spanning a triangle, optionally driving a four-bar.
//!
//! The machine integrates cylinder lengths (what the draw-wire sensors measure) and turns them into
//! joint angles here, the way the paper's "known geometry of the linkage mechanisms" does.

use super::config::{FourBarConfig, LinkageConfig};

/// Smallest lever arm |dL/dq| accepted over the joint range (m/rad): below it the linkage is
/// near a toggle and the joint speed per cylinder speed explodes.
const MIN_LEVER_ARM_M: f64 = 0.02;

/// A validated linkage, ready to map lengths and angles both ways.
#[derive(Clone, Debug)]
pub(crate) struct Linkage {
    a: f64,
    b: f64,
    offset: f64,
    four_bar: Option<FourBarConfig>,
}

impl Linkage {
    /// Builds the linkage and checks it over the joint range `[q_lo, q_hi]`: it assembles, the
    /// two directions agree, and the joint moves monotonically with a usable lever arm.
    pub(crate) fn new(cfg: &LinkageConfig, q_lo: f64, q_hi: f64) -> Result<Self, String> {
        let values = [cfg.mount_a_m, cfg.mount_b_m, cfg.offset_rad];
        if values.iter().any(|v| !v.is_finite()) || cfg.mount_a_m <= 0.0 || cfg.mount_b_m <= 0.0 {
            return Err("mount distances must be finite and > 0, offset finite".into());
        }
        if let Some(fb) = &cfg.four_bar {
            let lengths = [fb.ground_m, fb.input_m, fb.coupler_m, fb.output_m];
            if lengths.iter().any(|v| !(v.is_finite() && *v > 0.0))
                || !fb.output_offset_rad.is_finite()
            {
                return Err("four-bar lengths must be finite and > 0, offset finite".into());
            }
        }
        let linkage = Self {
            a: cfg.mount_a_m,
            b: cfg.mount_b_m,
            offset: cfg.offset_rad,
            four_bar: cfg.four_bar.clone(),
        };
        let n = 200;
        let mut sign = 0.0;
        for i in 0..=n {
            let q = q_lo + (q_hi - q_lo) * i as f64 / n as f64;
            let length = linkage
                .length_from_joint(q)
                .ok_or_else(|| format!("does not assemble at joint position {q:.4}"))?;
            let back = linkage.joint_from_length(length);
            if (back - q).abs().is_nan() || (back - q).abs() >= 1e-7 {
                return Err(format!(
                    "length {length:.5} m maps back to {back:.5}, not {q:.5} (branch flip)"
                ));
            }
            let dq_dl = linkage.djoint_dlength(length);
            if !dq_dl.is_finite() || dq_dl.abs() * MIN_LEVER_ARM_M > 1.0 {
                return Err(format!("near a toggle at joint position {q:.4} (dq/dL = {dq_dl:.3})"));
            }
            if sign == 0.0 {
                sign = dq_dl.signum();
            } else if dq_dl.signum() != sign {
                return Err(format!("not monotone: dq/dL changes sign near joint position {q:.4}"));
            }
        }
        Ok(linkage)
    }

    /// Joint position for a cylinder length.
    pub(crate) fn joint_from_length(&self, length: f64) -> f64 {
        let theta = self.triangle_angle(length) - self.offset;
        match &self.four_bar {
            None => theta,
            Some(fb) => four_bar_output(fb, theta).unwrap_or(f64::NAN) - fb.output_offset_rad,
        }
    }

    /// Cylinder length for a joint position, `None` where the linkage does not assemble.
    pub(crate) fn length_from_joint(&self, q: f64) -> Option<f64> {
        let theta = match &self.four_bar {
            None => q,
            Some(fb) => four_bar_input(fb, q + fb.output_offset_rad)?,
        };
        let alpha = theta + self.offset;
        if !(0.05..std::f64::consts::PI - 0.05).contains(&alpha) {
            return None;
        }
        Some((self.a * self.a + self.b * self.b - 2.0 * self.a * self.b * alpha.cos()).sqrt())
    }

    /// dq/dL at a cylinder length: joint velocity per cylinder velocity.
    pub(crate) fn djoint_dlength(&self, length: f64) -> f64 {
        self.eval(length).1
    }

    /// Joint position and dq/dL at a cylinder length, sharing the work of both.
    pub(crate) fn eval(&self, length: f64) -> (f64, f64) {
        let alpha = self.triangle_angle(length);
        let dalpha_dl = length / (self.a * self.b * alpha.sin());
        let theta = alpha - self.offset;
        match &self.four_bar {
            None => (theta, dalpha_dl),
            Some(fb) => match four_bar_output(fb, theta) {
                Some(gamma) => {
                    (gamma - fb.output_offset_rad, four_bar_ratio(fb, theta, gamma) * dalpha_dl)
                }
                None => (f64::NAN, f64::NAN),
            },
        }
    }

    /// The triangle angle at the pivot for a cylinder length (law of cosines).
    fn triangle_angle(&self, length: f64) -> f64 {
        let cos = (self.a * self.a + self.b * self.b - length * length) / (2.0 * self.a * self.b);
        cos.clamp(-1.0, 1.0).acos()
    }
}

/// Intersections of the circles (c0, r0) and (c1, r1): `(left, right)` of the line c0 -> c1.
fn circle_intersections(
    c0: [f64; 2],
    r0: f64,
    c1: [f64; 2],
    r1: f64,
) -> Option<([f64; 2], [f64; 2])> {
    let d = [c1[0] - c0[0], c1[1] - c0[1]];
    let dist2 = d[0] * d[0] + d[1] * d[1];
    let dist = dist2.sqrt();
    if dist == 0.0 {
        return None;
    }
    let along = (r0 * r0 - r1 * r1 + dist2) / (2.0 * dist);
    let h2 = r0 * r0 - along * along;
    if h2 < 0.0 {
        return None;
    }
    let h = h2.sqrt();
    let (ux, uy) = (d[0] / dist, d[1] / dist);
    let mid = [c0[0] + along * ux, c0[1] + along * uy];
    Some(([mid[0] - h * uy, mid[1] + h * ux], [mid[0] + h * uy, mid[1] - h * ux]))
}

/// Output angle of the four-bar for input angle `theta`, on the configured branch.
fn four_bar_output(fb: &FourBarConfig, theta: f64) -> Option<f64> {
    let crank = [fb.input_m * theta.cos(), fb.input_m * theta.sin()];
    let pivot = [fb.ground_m, 0.0];
    let (left, right) = circle_intersections(crank, fb.coupler_m, pivot, fb.output_m)?;
    let tip = if fb.left_branch { left } else { right };
    Some((tip[1] - pivot[1]).atan2(tip[0] - pivot[0]))
}

/// Input angle giving output angle `gamma`: the candidate whose forward map reproduces it.
fn four_bar_input(fb: &FourBarConfig, gamma: f64) -> Option<f64> {
    let tip = [fb.ground_m + fb.output_m * gamma.cos(), fb.output_m * gamma.sin()];
    let (p, q) = circle_intersections([0.0, 0.0], fb.input_m, tip, fb.coupler_m)?;
    [p, q].into_iter().map(|c| c[1].atan2(c[0])).find(|&theta| {
        four_bar_output(fb, theta).is_some_and(|g| angle_diff(g, gamma).abs() < 1e-9)
    })
}

/// d(output angle)/d(input angle) at input `theta` and output `gamma`, from differentiating
/// |tip - crank| = coupler.
fn four_bar_ratio(fb: &FourBarConfig, theta: f64, gamma: f64) -> f64 {
    let crank = [fb.input_m * theta.cos(), fb.input_m * theta.sin()];
    let tip = [fb.ground_m + fb.output_m * gamma.cos(), fb.output_m * gamma.sin()];
    let e = [tip[0] - crank[0], tip[1] - crank[1]];
    let dcrank = [-fb.input_m * theta.sin(), fb.input_m * theta.cos()];
    let dtip = [-fb.output_m * gamma.sin(), fb.output_m * gamma.cos()];
    (e[0] * dcrank[0] + e[1] * dcrank[1]) / (e[0] * dtip[0] + e[1] * dtip[1])
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b) % std::f64::consts::TAU;
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else if d < -std::f64::consts::PI {
        d + std::f64::consts::TAU
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulic::M545Config;

    fn nominal() -> Vec<(Linkage, f64, f64)> {
        let cfg = M545Config::default();
        let g = &cfg.geometry;
        [(&cfg.linkages.boom, 0), (&cfg.linkages.dipper, 1), (&cfg.linkages.shovel, 3)]
            .into_iter()
            .map(|(l, j)| {
                let (lo, hi) = g.end_stops(j);
                (Linkage::new(l, lo, hi).unwrap(), lo, hi)
            })
            .collect()
    }

    #[test]
    fn derivative_matches_finite_differences() {
        for (linkage, lo, hi) in nominal() {
            for i in 1..20 {
                let q = lo + (hi - lo) * i as f64 / 20.0;
                let l = linkage.length_from_joint(q).unwrap();
                let h = 1e-6;
                let fd = (linkage.joint_from_length(l + h) - linkage.joint_from_length(l - h))
                    / (2.0 * h);
                let an = linkage.djoint_dlength(l);
                assert!((fd - an).abs() <= 1e-5 * an.abs().max(1.0), "q={q}: fd {fd} vs {an}");
            }
        }
    }

    #[test]
    fn nominal_strokes_are_plausible_cylinders() {
        for (linkage, lo, hi) in nominal() {
            let (l0, l1) =
                (linkage.length_from_joint(lo).unwrap(), linkage.length_from_joint(hi).unwrap());
            let stroke = (l1 - l0).abs();
            assert!((0.2..2.0).contains(&stroke), "stroke {stroke} m");
        }
    }

    #[test]
    fn a_linkage_through_a_toggle_is_rejected() {
        let cfg = LinkageConfig { mount_a_m: 0.5, mount_b_m: 0.5, offset_rad: 0.0, four_bar: None };
        // Triangle angle from 0 to 3 rad passes through the degenerate angle 0.
        let err = Linkage::new(&cfg, 0.0, 3.0).unwrap_err();
        assert!(err.contains("does not assemble"), "{err}");
        let four = LinkageConfig {
            four_bar: Some(FourBarConfig {
                ground_m: 2.0,
                input_m: 0.3,
                coupler_m: 0.3,
                output_m: 0.3,
                output_offset_rad: 0.0,
                left_branch: true,
            }),
            ..cfg
        };
        assert!(Linkage::new(&four, -0.5, 0.5).is_err());
    }
}
