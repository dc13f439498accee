//! Everything the rock world is built from, in one TOML-readable config. The paper gives the
//! primitives and the joint impedance; the bin, rocks, bucket, camera and thresholds are ours
//! (docs/papers.md, "Values the papers leave open").

use serde::{Deserialize, Serialize};

use super::primitive::{BucketPose, PrimitiveParams};
use crate::{Error, Result};

/// Most rocks a pile may hold (the default is 180; more than this takes minutes to settle).
pub const MAX_ROCKS: usize = 2000;

/// The bin the rocks lie in: a floor at z = 0 and four walls.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinConfig {
    /// Centre of the floor (x, y) (m): (0.52, 0), in front of the robot base.
    pub center: [f64; 2],
    /// Inner length along x and width along y (m): 0.30 x 0.16.
    pub inner: [f64; 2],
    /// Wall height (m): 0.15.
    pub wall_height: f64,
    /// Wall thickness (m): 0.01.
    pub wall_thickness: f64,
    /// Friction of floor and walls: 0.5.
    pub friction: f64,
}

impl Default for BinConfig {
    fn default() -> Self {
        Self {
            center: [0.55, 0.0],
            inner: [0.36, 0.16],
            wall_height: 0.15,
            wall_thickness: 0.01,
            friction: 0.5,
        }
    }
}

/// The rocks: irregular convex hulls of points on jittered ellipsoids, and a share of concave
/// blocks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RockConfig {
    /// How many: 180 (at most [`MAX_ROCKS`]), a pile about 12 cm deep, so that the paper's deep
    /// path (8-10 cm beneath the surface while dragging) stays above the bin's floor (at 120 the
    /// pile was about 8 cm and the deep drag lay 1.8 cm below the floor on every evaluation
    /// pile; docs/papers.md).
    pub count: usize,
    /// Range of the longest extent (m), drawn uniformly: 4 to 7 cm.
    pub size: [f64; 2],
    /// Range of the two other extents relative to the longest, drawn uniformly: 0.5 to 1.
    pub aspect: [f64; 2],
    /// Points per hull: 18.
    pub vertices: usize,
    /// Share of the rocks that are concave blocks (a U or an L of boxes, 0.8 of the extents
    /// drawn as a hull's): 0.05, a few among the irregular blocks as the paper's red one
    /// (Fig. 8; at 0.1 a scripted 3 cm dig jammed on 6 of 8 piles, against 4 of 8 with none
    /// and with 0.05) (a file without the key: none, as piles were before).
    #[serde(default)]
    pub concave: f64,
    /// Radial jitter of the points (fraction): 0.15.
    pub jitter: f64,
    /// Density (kg/m^3): 600, wood.
    pub density: f64,
    /// Friction coefficient: 0.6.
    pub friction: f64,
    /// Restitution: 0.1.
    pub restitution: f64,
    /// Simulated time the dropped pile is given to come to rest (s): 4.
    pub settle_time: f64,
    /// Rocks farther than this from the bucket's bounding box (m) that are at rest are held
    /// fixed until the bucket comes near, so that the solver only works on the pile around the
    /// bucket: 0.08 (about 1.5 rock sizes; at 0.05 the held rocks stiffen the pile measurably).
    /// A value above the bin's size disables it.
    pub active_margin: f64,
}

impl Default for RockConfig {
    fn default() -> Self {
        Self {
            count: 180,
            size: [0.04, 0.07],
            aspect: [0.5, 1.0],
            vertices: 18,
            concave: 0.05,
            jitter: 0.15,
            density: 600.0,
            friction: 0.6,
            restitution: 0.1,
            settle_time: 4.0,
            active_margin: 0.08,
        }
    }
}

/// The bucket and the arm's impedance that carries it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BucketConfig {
    /// Inner width along y (m): 0.09.
    pub width: f64,
    /// Floor length, lip to back plate, along the floor (m): 0.08.
    pub length: f64,
    /// Rise of the floor from the lip towards the back (rad): 0.4, so the teeth lead into the
    /// pile at pitch 0.
    pub floor_angle: f64,
    /// Height of the rim above the lip (m): 0.07.
    pub height: f64,
    /// Plate thickness (m): 0.004.
    pub thickness: f64,
    /// Teeth on the lip: 3.
    pub teeth: usize,
    /// How far the teeth reach ahead of the lip (m): 0.012.
    pub tooth_length: f64,
    /// Friction coefficient: 0.5.
    pub friction: f64,
    /// Mass the impedance drives: bucket plus the arm's reflected inertia at the tool (kg): 2.5.
    pub effective_mass: f64,
    /// Rotational inertia about the pitch axis, likewise (kg m^2): 0.18 (it also keeps the
    /// explicit pitch spring stable at the physics step).
    pub effective_inertia: f64,
    /// Joint impedance of every arm joint (N m / rad): the paper's 100.
    pub joint_stiffness: f64,
    /// Damping ratio of the Cartesian spring-damper: 0.7.
    pub damping_ratio: f64,
    /// Halt threshold on the filtered contact force (N): 35, the paper's "a large contact
    /// force" calibrated on its baselines' jam rates (Table II; docs/papers.md: at 20 N, above
    /// the cost's 17.5 N knee by little, Closed-loop jammed more often than Follow).
    pub jam_force: f64,
    /// Length of the moving-average window of the force sensor (s): 0.2.
    pub force_window: f64,
    /// Where each primitive's command starts.
    pub anchor: CommandAnchor,
}

impl Default for BucketConfig {
    fn default() -> Self {
        Self {
            width: 0.09,
            length: 0.08,
            floor_angle: 0.4,
            height: 0.07,
            thickness: 0.004,
            teeth: 3,
            tooth_length: 0.012,
            friction: 0.5,
            effective_mass: 2.5,
            effective_inertia: 0.18,
            joint_stiffness: 100.0,
            damping_ratio: 0.7,
            jam_force: 35.0,
            force_window: 0.2,
            anchor: CommandAnchor::Commanded,
        }
    }
}

/// Where each primitive's commanded motion starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandAnchor {
    /// From where the previous command ended (the default): the impedance controller keeps
    /// its desired trajectory between primitives, so a blocked bucket falls further behind with
    /// every primitive into the blockage and the spring keeps loading until the halt. With the
    /// paper's 100 N m / rad this is what lets the bucket penetrate the pile at all.
    Commanded,
    /// From the measured pose: each trajectory starts where the bucket is and a lag left by the
    /// previous primitive is released. At 100 N m / rad a 1.5 cm step then pushes with at most
    /// a few newtons in z and the bucket creeps without penetrating (measured: Follow never
    /// finishes a path).
    Measured,
}

/// The overhead camera: a pinhole looking straight down.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width and height (px): 96 x 48, the bin's 2.25:1 inside cropped to 2:1, so that
    /// 90 % of the pixels see the pile (a 64 x 64 square showed 44 % pile, the rest table and
    /// walls) at about the same pixel count.
    pub resolution: [usize; 2],
    /// Position (m): 0.6 m above the bin centre.
    pub position: [f64; 3],
    /// Full horizontal field of view (deg): 33, the bin's length at its floor.
    pub fov_deg: f64,
    /// Direction towards the light (normalised on use): low, 30 degrees over the bin's long
    /// axis, so that the rocks cast shadows across their neighbours (relief shows in the image).
    pub light: [f64; 3],
    /// Ambient share of the shading in [0, 1]: 0.35.
    pub ambient: f64,
    /// Whether parts between a surface and the light shade it to the ambient share (a file
    /// without the key: no shadows, as worlds rendered before shadows were).
    #[serde(default)]
    pub shadows: bool,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            resolution: [96, 48],
            position: [0.55, 0.0, 0.6],
            fov_deg: 33.0,
            light: [0.85, 0.15, 0.5],
            ambient: 0.35,
            shadows: true,
        }
    }
}

/// The open-loop lift after the close phase.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiftConfig {
    /// Rise (m): 0.15.
    pub height: f64,
    /// Speed (m/s): 0.05.
    pub speed: f64,
    /// Hold before weighing (s): 0.5.
    pub hold: f64,
}

impl Default for LiftConfig {
    fn default() -> Self {
        Self { height: 0.15, speed: 0.05, hold: 0.5 }
    }
}

/// Everything the rock world needs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RocksConfig {
    /// The bin.
    pub bin: BinConfig,
    /// The rocks.
    pub rocks: RockConfig,
    /// The bucket and impedance.
    pub bucket: BucketConfig,
    /// The camera.
    pub camera: CameraConfig,
    /// The lift.
    pub lift: LiftConfig,
    /// The primitives (the paper's values).
    pub primitives: PrimitiveParams,
    /// Where the bucket waits after a reset, above the pile (m, rad).
    pub home: BucketPose,
    /// Physics step (s): 1/60 (the pile is dropped and settled at a quarter of it).
    pub dt: f64,
    /// Gravity (m/s^2): 9.81.
    pub gravity: f64,
    /// Solver iterations per physics step (rapier's substeps): 4, rapier's default.
    pub solver_iterations: usize,
}

impl Default for RocksConfig {
    fn default() -> Self {
        Self {
            bin: BinConfig::default(),
            rocks: RockConfig::default(),
            bucket: BucketConfig::default(),
            camera: CameraConfig::default(),
            lift: LiftConfig::default(),
            primitives: PrimitiveParams::default(),
            home: BucketPose { x: 0.62, y: 0.0, z: 0.2, pitch: 0.0 },
            dt: 1.0 / 60.0,
            gravity: 9.81,
            solver_iterations: 4,
        }
    }
}

fn positive(field: &str, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite() && *v > 0.0) {
        Ok(())
    } else {
        Err(Error::invalid_config(field, format!("every value must be finite and > 0: {values:?}")))
    }
}

fn range(field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<()> {
    if r[0].is_finite() && r[1].is_finite() && lo <= r[0] && r[0] <= r[1] && r[1] <= hi {
        Ok(())
    } else {
        Err(Error::invalid_config(field, format!("need {lo} <= min <= max <= {hi}, got {r:?}")))
    }
}

impl RocksConfig {
    /// Reads a config from TOML; unknown keys are errors, missing sections take defaults only
    /// where written as `[section]` with all fields.
    pub fn from_toml(text: &str) -> Result<Self> {
        let config: Self = toml::from_str(text)
            .map_err(|e| Error::invalid_config("rocks config (TOML)", e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every value; returns the first problem with its field.
    pub fn validate(&self) -> Result<()> {
        let b = &self.bin;
        positive("bin", &[b.inner[0], b.inner[1], b.wall_height, b.wall_thickness, b.friction])?;
        if !(b.center.iter().all(|v| v.is_finite())) {
            return Err(Error::invalid_config("bin.center", "must be finite"));
        }
        let r = &self.rocks;
        range("rocks.size", r.size, 1e-3, 0.5 * b.inner[0].min(b.inner[1]))?;
        range("rocks.aspect", r.aspect, 0.1, 1.0)?;
        positive("rocks", &[r.density, r.friction, r.settle_time, r.active_margin])?;
        if !(r.concave.is_finite() && (0.0..=1.0).contains(&r.concave)) {
            return Err(Error::invalid_config("rocks.concave", "must be in [0, 1]"));
        }
        if !(r.jitter.is_finite() && (0.0..0.9).contains(&r.jitter)) {
            return Err(Error::invalid_config("rocks.jitter", "must be in [0, 0.9)"));
        }
        if !(r.restitution.is_finite() && (0.0..=1.0).contains(&r.restitution)) {
            return Err(Error::invalid_config("rocks.restitution", "must be in [0, 1]"));
        }
        if r.vertices < 4 || r.vertices > 256 {
            return Err(Error::invalid_config("rocks.vertices", "a hull needs 4 to 256 points"));
        }
        if r.count == 0 || r.count > MAX_ROCKS {
            return Err(Error::invalid_config(
                "rocks.count",
                format!("must be 1..={MAX_ROCKS} (got {})", r.count),
            ));
        }
        if r.settle_time > 60.0 {
            return Err(Error::invalid_config("rocks.settle_time", "at most 60 s"));
        }
        let k = &self.bucket;
        positive(
            "bucket",
            &[
                k.width,
                k.length,
                k.height,
                k.thickness,
                k.tooth_length,
                k.friction,
                k.effective_mass,
                k.effective_inertia,
                k.joint_stiffness,
                k.damping_ratio,
                k.jam_force,
                k.force_window,
            ],
        )?;
        if k.teeth > MAX_TEETH {
            return Err(Error::invalid_config(
                "bucket.teeth",
                format!("at most {MAX_TEETH} (each is a collider), got {}", k.teeth),
            ));
        }
        if k.teeth == 0
            || 2.0 * k.thickness >= k.width.min(k.length)
            || !(0.0..1.2).contains(&k.floor_angle)
            || k.length * k.floor_angle.sin() + k.thickness >= k.height
        {
            return Err(Error::invalid_config(
                "bucket",
                "at least one tooth, plates thinner than half the bucket, a floor angle in [0, 1.2) rad and a back plate above the floor",
            ));
        }
        let c = &self.camera;
        if c.resolution.iter().any(|v| *v == 0 || *v > 4096)
            || !(c.fov_deg.is_finite() && c.fov_deg > 0.0 && c.fov_deg < 170.0)
            || !(c.ambient.is_finite() && (0.0..=1.0).contains(&c.ambient))
            || c.position.iter().chain(&c.light).any(|v| !v.is_finite())
            || c.light.iter().all(|v| *v == 0.0)
        {
            return Err(Error::invalid_config(
                "camera",
                "resolution in 1..=4096, fov in (0, 170) deg, ambient in [0, 1], finite position and a non-zero light",
            ));
        }
        let l = &self.lift;
        positive("lift", &[l.height, l.speed, l.hold])?;
        self.primitives.validate()?;
        let h = self.home.to_array();
        if h.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid_config("home", "must be finite"));
        }
        positive("dt, gravity", &[self.dt, self.gravity])?;
        if !(1..=64).contains(&self.solver_iterations) {
            return Err(Error::invalid_config("solver_iterations", "must be in 1..=64"));
        }
        if self.dt > 0.02 {
            return Err(Error::invalid_config(
                "dt",
                "at most 0.02 s: the rocks tunnel at larger steps",
            ));
        }
        Ok(())
    }
}

/// Most teeth on the bucket's lip.
pub const MAX_TEETH: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml() {
        let c = RocksConfig::default();
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        assert_eq!(RocksConfig::from_toml(&text).unwrap(), c);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors_naming_the_field() {
        let text = toml::to_string(&RocksConfig::default()).unwrap();
        let unknown = text.replace("[bin]", "[bin]\ncolour = 3");
        let err = RocksConfig::from_toml(&unknown).unwrap_err();
        assert!(err.to_string().contains("colour"), "{err}");
        let mut c = RocksConfig::default();
        c.rocks.size = [0.05, 0.02];
        assert!(c.validate().unwrap_err().to_string().contains("rocks.size"));
        let mut c = RocksConfig::default();
        c.bucket.jam_force = f64::NAN;
        assert!(c.validate().unwrap_err().to_string().contains("bucket"));
    }
}
