//! Reference paths `f_ref: [0, 1] -> SE(2)` in the x-z plane (zhu-rocks Sec. V-B): a polyline of
//! bucket poses (x, z, pitch) with phases dig, drag and close, parametrised by the arc length of
//! the position, with closest-point queries, and generators for shallow, medium and deep paths
//! below a pile surface.

use excavo_sim::rocks::{BinConfig, BucketPose};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The phase a stretch of path belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Entering the pile.
    Dig,
    /// Dragging through it at depth.
    Drag,
    /// Curling the bucket closed (lift follows, open loop).
    Close,
}

/// One waypoint: a pose in the x-z plane and the phase of the segment that starts at it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Waypoint {
    /// x (m).
    pub x: f64,
    /// z (m).
    pub z: f64,
    /// Pitch (rad).
    pub pitch: f64,
    /// Phase of the segment from this waypoint to the next.
    pub phase: Phase,
}

/// The closest point of a path to a pose, by position (x, z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Progress in [0, 1]: arc length to the point over the total length.
    pub progress: f64,
    /// The point's pose on the path (y is the path's plane).
    pub pose: BucketPose,
    /// The phase there.
    pub phase: Phase,
}

/// A reference path at `y = y`; positions are linear between waypoints, and so is the pitch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferencePath {
    /// The plane the path lies in.
    pub y: f64,
    waypoints: Vec<Waypoint>,
    /// Cumulative position arc length at each waypoint.
    arc: Vec<f64>,
}

impl ReferencePath {
    /// A path through `waypoints` (at least two, finite, consecutive positions distinct).
    pub fn new(y: f64, waypoints: Vec<Waypoint>) -> Result<Self> {
        if waypoints.len() < 2 {
            return Err(Error::InvalidPath("at least two waypoints are needed".into()));
        }
        if !y.is_finite()
            || waypoints
                .iter()
                .any(|w| !(w.x.is_finite() && w.z.is_finite() && w.pitch.is_finite()))
        {
            return Err(Error::InvalidPath("waypoints must be finite".into()));
        }
        let mut arc = vec![0.0];
        for pair in waypoints.windows(2) {
            let length = (pair[1].x - pair[0].x).hypot(pair[1].z - pair[0].z);
            if length < 1e-9 {
                return Err(Error::InvalidPath(format!(
                    "waypoints {} and {} coincide in position",
                    arc.len() - 1,
                    arc.len()
                )));
            }
            arc.push(arc[arc.len() - 1] + length);
        }
        Ok(Self { y, waypoints, arc })
    }

    /// The waypoints.
    pub fn waypoints(&self) -> &[Waypoint] {
        &self.waypoints
    }

    /// Total position arc length (m).
    pub fn length(&self) -> f64 {
        self.arc[self.arc.len() - 1]
    }

    /// The pose at progress `u` in [0, 1] (clamped).
    pub fn at(&self, u: f64) -> BucketPose {
        self.at_arc(u.clamp(0.0, 1.0) * self.length()).0
    }

    /// The pose and phase at arc length `s` (clamped to the path).
    pub fn at_arc(&self, s: f64) -> (BucketPose, Phase) {
        let s = s.clamp(0.0, self.length());
        let i = match self.arc.binary_search_by(|a| a.total_cmp(&s)) {
            Ok(i) => i.min(self.waypoints.len() - 2),
            Err(i) => i.saturating_sub(1).min(self.waypoints.len() - 2),
        };
        let t = (s - self.arc[i]) / (self.arc[i + 1] - self.arc[i]);
        (self.lerp(i, t), self.waypoints[i].phase)
    }

    fn lerp(&self, i: usize, t: f64) -> BucketPose {
        let (a, b) = (&self.waypoints[i], &self.waypoints[i + 1]);
        BucketPose {
            x: a.x + t * (b.x - a.x),
            y: self.y,
            z: a.z + t * (b.z - a.z),
            pitch: a.pitch + t * (b.pitch - a.pitch),
        }
    }

    /// The closest path point to `pose` by Euclidean distance in (x, z), ignoring the angle (and
    /// y, constant along the path). Ties go to the earlier point.
    pub fn closest(&self, pose: &BucketPose) -> Closest {
        let mut best = (f64::INFINITY, 0usize, 0.0f64);
        for i in 0..self.waypoints.len() - 1 {
            let (a, b) = (&self.waypoints[i], &self.waypoints[i + 1]);
            let (dx, dz) = (b.x - a.x, b.z - a.z);
            let len2 = dx * dx + dz * dz;
            let t = (((pose.x - a.x) * dx + (pose.z - a.z) * dz) / len2).clamp(0.0, 1.0);
            let (px, pz) = (a.x + t * dx, a.z + t * dz);
            let d2 = (pose.x - px).powi(2) + (pose.z - pz).powi(2);
            if d2 < best.0 {
                best = (d2, i, t);
            }
        }
        let (_, i, t) = best;
        let s = self.arc[i] + t * (self.arc[i + 1] - self.arc[i]);
        Closest {
            progress: s / self.length(),
            pose: self.lerp(i, t),
            phase: self.waypoints[i].phase,
        }
    }
}

/// How deep the drag phase runs below the pile surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Depth {
    /// 3 cm.
    Shallow,
    /// 6 cm.
    Medium,
    /// 9 cm (the paper's deep path: 8-10 cm in the drag phase).
    Deep,
}

impl Depth {
    /// The three, shallow first.
    pub const ALL: [Depth; 3] = [Self::Shallow, Self::Medium, Self::Deep];

    /// The drag depth below the surface (m).
    pub fn meters(self) -> f64 {
        match self {
            Self::Shallow => 0.03,
            Self::Medium => 0.06,
            Self::Deep => 0.09,
        }
    }
}

/// The shape of a generated dig path. The bucket moves toward the robot base, which is at
/// smaller x: the path starts at `start_x` and runs in -x.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathShape {
    /// Where the teeth enter the pile (m).
    pub start_x: f64,
    /// Height above the surface at the start (m).
    pub start_clearance: f64,
    /// Horizontal length of the dig (descent) phase (m).
    pub dig_length: f64,
    /// Horizontal length of the drag phase (m).
    pub drag_length: f64,
    /// Horizontal length of the close phase (m).
    pub close_length: f64,
    /// Rise during the close phase (m).
    pub close_rise: f64,
    /// Bucket pitch while digging and dragging (rad).
    pub dig_pitch: f64,
    /// Pitch at the end of the close phase (rad).
    pub close_pitch: f64,
}

impl Default for PathShape {
    /// Our choice (the paper draws its paths only in a figure): a 6 cm descent over 6 cm, a
    /// 9 cm drag, a 4.5 cm close rising 3 cm while curling 0.6 rad.
    fn default() -> Self {
        Self {
            start_x: 0.60,
            start_clearance: 0.01,
            dig_length: 0.06,
            drag_length: 0.09,
            close_length: 0.045,
            close_rise: 0.03,
            dig_pitch: 0.0,
            close_pitch: 0.6,
        }
    }
}

impl PathShape {
    /// Checks that every value is finite, the phase lengths are >= 0, and the whole path (from
    /// `start_x` to the end of its close) lies over the floor of `bin`: a path outside the bin
    /// digs nothing, and its start would be out of the arm's reach.
    pub fn validate(&self, bin: &BinConfig) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(Error::InvalidConfig { field: format!("path.{field}"), reason })
        };
        let fields = [
            ("start_x", self.start_x),
            ("start_clearance", self.start_clearance),
            ("dig_length", self.dig_length),
            ("drag_length", self.drag_length),
            ("close_length", self.close_length),
            ("close_rise", self.close_rise),
            ("dig_pitch", self.dig_pitch),
            ("close_pitch", self.close_pitch),
        ];
        if let Some((field, v)) = fields.iter().find(|(_, v)| !v.is_finite()) {
            return bad(field, format!("must be finite, got {v}"));
        }
        for (field, v) in &fields[2..5] {
            if *v < 0.0 {
                return bad(field, format!("must be >= 0, got {v}"));
            }
        }
        for (field, v) in [("dig_pitch", self.dig_pitch), ("close_pitch", self.close_pitch)] {
            if v.abs() > std::f64::consts::PI {
                return bad(field, format!("must be in [-pi, pi], got {v}"));
            }
        }
        let (lo, hi) = (bin.center[0] - 0.5 * bin.inner[0], bin.center[0] + 0.5 * bin.inner[0]);
        let end = self.start_x - self.dig_length - self.drag_length - self.close_length;
        if !(lo <= end && self.start_x <= hi) {
            return bad(
                "start_x",
                format!(
                    "the path runs over x in [{end:.3}, {:.3}] m, outside the bin's floor [{lo:.3}, \
                     {hi:.3}] m",
                    self.start_x
                ),
            );
        }
        Ok(())
    }
}

/// The range a collected path's shape is drawn from, so that the paths the model learns from
/// are not the three it is evaluated on (Table II's paths are "previously unseen"). Each
/// draw is uniform per field; a draw within [`PathFamily::SAME`] of an evaluation path in every
/// field is drawn again.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathFamily {
    /// Drag depth below the surface (m), `[low, high]`.
    pub depth: [f64; 2],
    /// Where the teeth enter (m).
    pub start_x: [f64; 2],
    /// The dig phase's horizontal length (m).
    pub dig_length: [f64; 2],
    /// The drag phase's horizontal length (m).
    pub drag_length: [f64; 2],
    /// The pitch while digging and dragging (rad).
    pub dig_pitch: [f64; 2],
}

/// A path's shape and its drag depth (m): what a collected trajectory tracked.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DrawnPath {
    /// The shape.
    pub shape: PathShape,
    /// Drag depth below the surface (m).
    pub depth: f64,
}

impl DrawnPath {
    /// The evaluation path of `depth` on `shape`.
    pub fn evaluation(shape: PathShape, depth: Depth) -> Self {
        Self { shape, depth: depth.meters() }
    }

    /// The nearest of the three evaluation depths (for per-depth strata).
    pub fn depth_class(&self) -> Depth {
        let mut best = Depth::Shallow;
        for d in [Depth::Medium, Depth::Deep] {
            if (self.depth - d.meters()).abs() < (self.depth - best.meters()).abs() {
                best = d;
            }
        }
        best
    }

    /// The fields a family draws, in [`PathFamily`]'s order.
    fn drawn(&self) -> [f64; 5] {
        let s = &self.shape;
        [self.depth, s.start_x, s.dig_length, s.drag_length, s.dig_pitch]
    }

    /// Whether every drawn field is within `tolerance` (per field) of `other`'s.
    pub fn same_as(&self, other: &DrawnPath, tolerance: [f64; 5]) -> bool {
        self.drawn().iter().zip(other.drawn()).zip(tolerance).all(|((a, b), t)| (a - b).abs() <= t)
    }

    /// The path below `surface_z(x)` at `y`.
    pub fn path(&self, y: f64, surface_z: &dyn Fn(f64) -> f64) -> Result<ReferencePath> {
        dig_path_at(&self.shape, self.depth, y, surface_z)
    }
}

impl PathFamily {
    /// Two paths are the same path when every drawn field is this close: 5 mm in depth and
    /// lengths, 0.05 rad in pitch.
    pub const SAME: [f64; 5] = [0.005, 0.005, 0.005, 0.005, 0.05];

    /// Checks each range is finite and ordered, the depth positive, and the lengths >= 0; the
    /// widest path must lie over `bin`'s floor (checked through `base`).
    pub fn validate(&self, base: &PathShape, bin: &BinConfig) -> Result<()> {
        let ranges = [
            ("depth", self.depth),
            ("start_x", self.start_x),
            ("dig_length", self.dig_length),
            ("drag_length", self.drag_length),
            ("dig_pitch", self.dig_pitch),
        ];
        for (field, [lo, hi]) in ranges {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(Error::InvalidConfig {
                    field: format!("family.{field}"),
                    reason: format!(
                        "must be a finite [low, high] with low <= high, got [{lo}, {hi}]"
                    ),
                });
            }
        }
        if self.depth[0] <= 0.0 || self.dig_length[0] < 0.0 || self.drag_length[0] < 0.0 {
            return Err(Error::InvalidConfig {
                field: "family".into(),
                reason: "depths must be > 0 and lengths >= 0".into(),
            });
        }
        // The extremes: the furthest start with the longest phases, and the nearest.
        for (start_x, dig, drag) in [
            (self.start_x[1], self.dig_length[1], self.drag_length[1]),
            (self.start_x[0], self.dig_length[1], self.drag_length[1]),
        ] {
            let shape = PathShape { start_x, dig_length: dig, drag_length: drag, ..*base };
            shape.validate(bin).map_err(|e| Error::InvalidConfig {
                field: "family".into(),
                reason: format!("its longest path leaves the bin: {e}"),
            })?;
        }
        Ok(())
    }

    /// Draws a path from `rng`, never one the same as any of `evaluation`'s.
    pub fn draw(
        &self,
        base: &PathShape,
        evaluation: &[DrawnPath],
        rng: &mut excavo_sim::ChaCha8Rng,
    ) -> DrawnPath {
        use rand::RngExt as _;
        let mut uniform = |[lo, hi]: [f64; 2]| lo + (hi - lo) * rng.random::<f64>();
        loop {
            let depth = uniform(self.depth);
            let shape = PathShape {
                start_x: uniform(self.start_x),
                dig_length: uniform(self.dig_length),
                drag_length: uniform(self.drag_length),
                dig_pitch: uniform(self.dig_pitch),
                ..*base
            };
            let drawn = DrawnPath { shape, depth };
            if !evaluation.iter().any(|e| drawn.same_as(e, Self::SAME)) {
                return drawn;
            }
        }
    }
}

/// A dig path whose drag runs `depth` below the surface height `surface_z(x)`.
pub fn dig_path(
    shape: &PathShape,
    depth: Depth,
    y: f64,
    surface_z: &dyn Fn(f64) -> f64,
) -> Result<ReferencePath> {
    dig_path_at(shape, depth.meters(), y, surface_z)
}

/// A dig path whose drag runs `depth` (m) below the surface height `surface_z(x)`.
pub fn dig_path_at(
    shape: &PathShape,
    depth: f64,
    y: f64,
    surface_z: &dyn Fn(f64) -> f64,
) -> Result<ReferencePath> {
    let s = shape;
    let x0 = s.start_x;
    let x1 = x0 - s.dig_length;
    let x2 = x1 - s.drag_length;
    let x3 = x2 - s.close_length;
    let d = depth;
    let waypoints = vec![
        Waypoint {
            x: x0,
            z: surface_z(x0) + s.start_clearance,
            pitch: s.dig_pitch,
            phase: Phase::Dig,
        },
        Waypoint { x: x1, z: surface_z(x1) - d, pitch: s.dig_pitch, phase: Phase::Drag },
        Waypoint { x: x2, z: surface_z(x2) - d, pitch: s.dig_pitch, phase: Phase::Close },
        Waypoint {
            x: x3,
            z: surface_z(x2) - d + s.close_rise,
            pitch: s.close_pitch,
            phase: Phase::Close,
        },
    ];
    ReferencePath::new(y, waypoints)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> ReferencePath {
        let w = |x, z, phase| Waypoint { x, z, pitch: 0.0, phase };
        ReferencePath::new(
            0.0,
            vec![w(0.0, 0.0, Phase::Dig), w(-1.0, 0.0, Phase::Drag), w(-1.0, -1.0, Phase::Close)],
        )
        .unwrap()
    }

    #[test]
    fn closest_point_and_progress() {
        let p = square();
        assert_eq!(p.length(), 2.0);
        let c = p.closest(&BucketPose { x: -0.5, y: 0.3, z: 0.2, pitch: 1.0 });
        assert!((c.progress - 0.25).abs() < 1e-12);
        assert_eq!(c.phase, Phase::Dig);
        let c = p.closest(&BucketPose { x: -1.4, y: 0.0, z: -0.5, pitch: 0.0 });
        assert!((c.progress - 0.75).abs() < 1e-12);
        assert_eq!(c.phase, Phase::Drag);
        let end = p.at(1.0);
        assert_eq!((end.x, end.z), (-1.0, -1.0));
    }

    #[test]
    fn degenerate_paths_are_errors() {
        let w = Waypoint { x: 0.0, z: 0.0, pitch: 0.0, phase: Phase::Dig };
        assert!(ReferencePath::new(0.0, vec![w]).is_err());
        assert!(ReferencePath::new(0.0, vec![w, w]).is_err());
        assert!(ReferencePath::new(0.0, vec![w, Waypoint { x: f64::NAN, ..w }]).is_err());
    }

    #[test]
    fn deep_path_drags_nine_centimetres_down() {
        let p = dig_path(&PathShape::default(), Depth::Deep, 0.0, &|_| 0.10).unwrap();
        let drag = p.waypoints()[1];
        assert!((drag.z - 0.01).abs() < 1e-12);
        assert_eq!(drag.phase, Phase::Drag);
        assert!(p.waypoints().windows(2).all(|w| w[1].x < w[0].x), "toward the base");
    }
}
