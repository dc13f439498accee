//! The geometry of the rock world: random rock hulls, the bin's plates and the bucket's plates
//! and teeth. Each piece is kept both as a collision shape and as a ray-castable one for the
//! camera: boxes as exact cuboids, hulls as triangle meshes (parry's f32 ray casts against
//! `ConvexPolyhedron` mis-hit near silhouettes; against the same hull as a `TriMesh` they do not).

use rand::RngExt;
use rapier3d::parry::query::{Ray, RayCast};
use rapier3d::parry::shape::{Cuboid, TriMesh};
use rapier3d::prelude::*;

use super::config::{BinConfig, BucketConfig, RockConfig};
use crate::ChaCha8Rng;

/// A convex piece of a body, in the body's frame.
#[derive(Clone, Debug)]
pub struct Part {
    /// Pose in the body frame.
    pub local: Pose,
    /// Its shape.
    pub shape: PartShape,
    /// Albedo (RGB in [0, 1]).
    pub color: [f32; 3],
}

/// The shape of a [`Part`].
#[derive(Clone, Debug)]
pub enum PartShape {
    /// A box (exact ray casts).
    Cuboid(Cuboid),
    /// A convex hull, as its collision shape and its triangle mesh (for rays).
    Hull {
        /// The hull (shared, cheap to clone).
        shape: SharedShape,
        /// The hull's surface.
        mesh: Box<TriMesh>,
    },
}

impl Part {
    /// The collision shape.
    pub fn collider_shape(&self) -> SharedShape {
        match &self.shape {
            PartShape::Cuboid(c) => {
                SharedShape::cuboid(c.half_extents.x, c.half_extents.y, c.half_extents.z)
            }
            PartShape::Hull { shape, .. } => shape.clone(),
        }
    }

    /// The first hit of `ray` (world frame) with this part on a body at `body`: time of impact
    /// and world normal.
    pub fn cast(&self, body: &Pose, ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
        self.cast_placed(&(*body * self.local), ray, max_toi)
    }

    /// As [`cast`](Self::cast) with the part's own world pose (body pose times `local`), for
    /// callers that cast many rays against one placement.
    pub fn cast_placed(&self, pose: &Pose, ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
        let hit = match &self.shape {
            PartShape::Cuboid(c) => c.cast_ray_and_get_normal(pose, ray, max_toi, true),
            PartShape::Hull { mesh, .. } => mesh.cast_ray_and_get_normal(pose, ray, max_toi, true),
        }?;
        Some((hit.time_of_impact, hit.normal))
    }

    /// Volume (m^3).
    pub fn volume(&self) -> f64 {
        match &self.shape {
            PartShape::Cuboid(c) => {
                8.0 * f64::from(c.half_extents.x * c.half_extents.y * c.half_extents.z)
            }
            PartShape::Hull { mesh, .. } => mesh_volume(mesh),
        }
    }

    /// A box of half extents `half` centred at `center` of the body frame.
    pub fn cuboid(center: [f64; 3], half: [f64; 3], color: [f32; 3]) -> Self {
        cuboid(center, half, color)
    }

    /// World bounding box on a body at `body`.
    pub fn aabb(&self, body: &Pose) -> rapier3d::parry::bounding_volume::Aabb {
        let pose = *body * self.local;
        match &self.shape {
            PartShape::Cuboid(c) => c.compute_aabb(&pose),
            PartShape::Hull { mesh, .. } => mesh.compute_aabb(&pose),
        }
    }
}

fn hull_part(points: Vec<Vector>, local: Pose, color: [f32; 3]) -> Option<Part> {
    let hull = SharedShape::convex_hull(&points)?;
    let poly = hull.as_convex_polyhedron()?;
    let (vertices, indices) = poly.to_trimesh();
    let mesh = TriMesh::new(vertices, indices).ok()?;
    Some(Part { local, shape: PartShape::Hull { shape: hull, mesh: Box::new(mesh) }, color })
}

/// Wooden-block colours the rocks are painted in (the paper's blocks are coloured).
const PALETTE: [[f32; 3]; 6] = [
    [0.80, 0.15, 0.12],
    [0.15, 0.55, 0.20],
    [0.15, 0.30, 0.75],
    [0.90, 0.75, 0.15],
    [0.90, 0.45, 0.10],
    [0.75, 0.58, 0.38],
];

/// One random rock: with probability `concave` a concave block ([`concave_block`]), otherwise a
/// convex one ([`random_hull`]). Also returns its volume (m^3).
pub fn random_rock(config: &RockConfig, rng: &mut ChaCha8Rng) -> (Vec<Part>, f64) {
    let parts = if config.concave > 0.0 && rng.random::<f64>() < config.concave {
        // A box of the hull's drawn extents holds about twice the hull's volume: 0.8 of them
        // keeps the pile's volume and height about what it is with hulls alone.
        let length = 0.8 * rng.random_range(config.size[0]..=config.size[1]);
        let depth = length * rng.random_range(config.aspect[0]..=config.aspect[1]);
        let height = length * rng.random_range(config.aspect[0]..=config.aspect[1]);
        let prongs = if rng.random::<f64>() < 0.5 { 2 } else { 1 };
        concave_block(length, depth, height, prongs, PALETTE[rng.random_range(0..PALETTE.len())])
    } else {
        vec![random_hull(config, rng)]
    };
    let volume = parts.iter().map(Part::volume).sum();
    (parts, volume)
}

/// A concave block of `length` (x) x `depth` (y) x `height` (z), centred on its bounding box:
/// a base with `prongs` standing on it along x — two make a U whose notch (a third of the
/// length, at least 1.2 cm, half the height deep) runs along y and takes a tooth; one, over
/// half the length, makes an L. As the arches and steps of a wooden block set, it is what hooks a tooth (the paper's
/// Fig. 8).
pub fn concave_block(
    length: f64,
    depth: f64,
    height: f64,
    prongs: usize,
    color: [f32; 3],
) -> Vec<Part> {
    let notch_w = (length / 3.0).max(0.012).min(0.6 * length);
    let notch_d = 0.5 * height;
    let (hx, hy, hz) = (0.5 * length, 0.5 * depth, 0.5 * height);
    let base_top = hz - notch_d;
    let mut parts =
        vec![cuboid([0.0, 0.0, 0.5 * (base_top - hz)], [hx, hy, 0.5 * (base_top + hz)], color)];
    let prong_z = 0.5 * (base_top + hz);
    if prongs >= 2 {
        let half = [0.25 * (length - notch_w), hy, 0.5 * notch_d];
        for side in [-1.0, 1.0] {
            parts.push(cuboid([side * (hx - half[0]), 0.0, prong_z], half, color));
        }
    } else {
        // An L: one prong over the -x half.
        let half = [0.25 * length, hy, 0.5 * notch_d];
        parts.push(cuboid([-(hx - half[0]), 0.0, prong_z], half, color));
    }
    parts
}

/// One random convex rock: a hull of `vertices` points on an ellipsoid whose longest extent is
/// drawn from `size` and whose other two are `aspect` times it, each point pushed in radially
/// by up to `jitter`.
pub fn random_hull(config: &RockConfig, rng: &mut ChaCha8Rng) -> Part {
    loop {
        let extent = rng.random_range(config.size[0]..=config.size[1]);
        let semi = [
            0.5 * extent,
            0.5 * extent * rng.random_range(config.aspect[0]..=config.aspect[1]),
            0.5 * extent * rng.random_range(config.aspect[0]..=config.aspect[1]),
        ];
        let points: Vec<Vector> = (0..config.vertices)
            .map(|_| {
                // A uniform direction from three normals (Box-Muller on the rng).
                let mut d = [0.0f64; 3];
                for v in &mut d {
                    let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
                    *v = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                }
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
                let r = 1.0 - config.jitter * rng.random::<f64>();
                Vector::new(
                    (semi[0] * r * d[0] / n) as f32,
                    (semi[1] * r * d[1] / n) as f32,
                    (semi[2] * r * d[2] / n) as f32,
                )
            })
            .collect();
        let color = PALETTE[rng.random_range(0..PALETTE.len())];
        if let Some(part) = hull_part(points, Pose::IDENTITY, color) {
            // A degenerate (flat) draw has next to no volume; draw again.
            if part.volume() > 0.05 * semi[0] * semi[1] * semi[2] {
                return part;
            }
        }
    }
}

/// Volume enclosed by a closed, outward-oriented triangle mesh.
fn mesh_volume(mesh: &TriMesh) -> f64 {
    let v = mesh.vertices();
    mesh.indices()
        .iter()
        .map(|t| {
            let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
            f64::from(a.dot(b.cross(c))) / 6.0
        })
        .sum::<f64>()
        .abs()
}

fn cuboid(center: [f64; 3], half: [f64; 3], color: [f32; 3]) -> Part {
    Part {
        local: Pose::from_translation(Vector::new(
            center[0] as f32,
            center[1] as f32,
            center[2] as f32,
        )),
        shape: PartShape::Cuboid(Cuboid::new(Vector::new(
            half[0] as f32,
            half[1] as f32,
            half[2] as f32,
        ))),
        color,
    }
}

/// The bin: a table top (its upper face is the floor, z = 0) and four walls.
pub fn bin_parts(bin: &BinConfig) -> Vec<Part> {
    let [cx, cy] = bin.center;
    let [lx, ly] = bin.inner;
    let (h, t) = (bin.wall_height, bin.wall_thickness);
    let floor = [0.55, 0.55, 0.55];
    let wall = [0.35, 0.35, 0.38];
    vec![
        cuboid([cx, cy, -0.025], [0.5 * lx + 0.2, 0.5 * ly + 0.2, 0.025], floor),
        cuboid([cx + 0.5 * (lx + t), cy, 0.5 * h], [0.5 * t, 0.5 * ly + t, 0.5 * h], wall),
        cuboid([cx - 0.5 * (lx + t), cy, 0.5 * h], [0.5 * t, 0.5 * ly + t, 0.5 * h], wall),
        cuboid([cx, cy + 0.5 * (ly + t), 0.5 * h], [0.5 * lx, 0.5 * t, 0.5 * h], wall),
        cuboid([cx, cy - 0.5 * (ly + t), 0.5 * h], [0.5 * lx, 0.5 * t, 0.5 * h], wall),
    ]
}

/// The bucket's side profile in its x-z plane: lip, back of the floor, top of the back plate,
/// top of the opening. The floor rises from the lip at `floor_angle`, so at pitch 0 the teeth lead
/// into the pile like an excavator bucket's.
pub fn bucket_profile(b: &BucketConfig) -> [[f64; 2]; 4] {
    let (a, rise) = (b.length * b.floor_angle.cos(), b.length * b.floor_angle.sin());
    [[0.0, 0.0], [a, rise], [a, b.height], [0.0, b.height]]
}

/// The bucket in its frame (origin at the middle of the lip, +x back into the bucket, +z up):
/// an inclined floor, a back plate, two side plates and wedge-shaped teeth reaching ahead of the
/// lip.
pub fn bucket_parts(b: &BucketConfig) -> Vec<Part> {
    let (w, t) = (b.width, b.thickness);
    let steel = [0.62, 0.64, 0.68];
    let p = |x: f64, y: f64, z: f64| Vector::new(x as f32, y as f32, z as f32);
    let [_, [a, rise], _, _] = bucket_profile(b);
    let (s, c) = b.floor_angle.sin_cos();
    // Plates as prisms: the floor follows the incline (thickness below it), the back plate
    // stands at x = a, the sides close the profile.
    let prism = |corners: &[[f64; 2]], y0: f64, y1: f64| -> Option<Part> {
        let mut points = Vec::new();
        for [x, z] in corners {
            points.push(p(*x, y0, *z));
            points.push(p(*x, y1, *z));
        }
        hull_part(points, Pose::IDENTITY, steel)
    };
    let floor = [[0.0, 0.0], [a, rise], [a + t * s, rise - t * c], [t * s, -t * c]];
    let back = [[a - t, rise], [a, rise], [a, b.height], [a - t, b.height]];
    let profile = bucket_profile(b);
    let mut parts: Vec<Part> = [
        prism(&floor, -0.5 * w, 0.5 * w),
        prism(&back, -0.5 * w, 0.5 * w),
        prism(&profile, 0.5 * w - t, 0.5 * w),
        prism(&profile, -0.5 * w, -0.5 * w + t),
    ]
    .into_iter()
    .flatten()
    .collect();
    let n = b.teeth;
    let spacing = w / n as f64;
    let half = 0.25 * spacing;
    for i in 0..n {
        let yc = -0.5 * w + (i as f64 + 0.5) * spacing;
        // A wedge from the lip along the floor's direction, ahead by `tooth_length`.
        let (dx, dz) = (-b.tooth_length * c, -b.tooth_length * s);
        let points = vec![
            p(0.01 * c, yc - half, 0.01 * s),
            p(0.01 * c, yc + half, 0.01 * s),
            p(0.01 * c + t * s, yc - half, 0.01 * s - t * c),
            p(0.01 * c + t * s, yc + half, 0.01 * s - t * c),
            p(0.0, yc - half, 0.0),
            p(0.0, yc + half, 0.0),
            p(dx, yc - 0.3 * half, dz),
            p(dx, yc + 0.3 * half, dz),
        ];
        if let Some(part) = hull_part(points, Pose::IDENTITY, steel) {
            parts.push(part);
        }
    }
    parts
}

/// Whether a point in the bucket frame is inside the bucket (between the side plates, above the
/// floor, before the back plate), up to `heap` above its rim.
pub fn inside_bucket(b: &BucketConfig, x: f64, y: f64, z: f64, heap: f64) -> bool {
    let [_, [a, _], _, _] = bucket_profile(b);
    y.abs() < 0.5 * b.width - b.thickness
        && x > -b.tooth_length
        && x < a - b.thickness
        && z > x.max(0.0) * b.floor_angle.tan()
        && z < b.height + heap
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng_from_seed;

    #[test]
    fn rocks_are_solid_hulls_of_the_configured_size() {
        let config = RockConfig::default();
        let mut rng = rng_from_seed(3);
        for _ in 0..50 {
            let part = random_hull(&config, &mut rng);
            let volume = part.volume();
            let aabb = part.aabb(&Pose::IDENTITY);
            let ext = aabb.maxs - aabb.mins;
            assert!(ext.max_element() <= config.size[1] as f32 + 1e-4);
            assert!(volume > 0.0 && volume < config.size[1].powi(3));
            // The mesh and the hull agree: a ray down the middle hits the top face.
            let ray = Ray::new(Vector::new(0.0, 0.0, 1.0), Vector::new(0.0, 0.0, -1.0));
            let (toi, n) = part.cast(&Pose::IDENTITY, &ray, 2.0).unwrap();
            assert!(toi > 0.9 && toi < 1.0 && n.z > 0.0);
        }
    }

    #[test]
    fn concave_blocks_have_a_notch_and_their_parts_fill_their_box() {
        let (l, d, h) = (0.06, 0.04, 0.05);
        let u = concave_block(l, d, h, 2, [1.0; 3]);
        let l_block = concave_block(l, d, h, 1, [1.0; 3]);
        let volume = |parts: &[Part]| parts.iter().map(Part::volume).sum::<f64>();
        let notch = (l / 3.0) * d * (0.5 * h);
        assert!((volume(&u) - (l * d * h - notch)).abs() < 1e-9);
        // The L fills its box but for a step over half its length.
        assert!((volume(&l_block) - 0.75 * l * d * h).abs() < 1e-9);
        let mut bounds = u[0].aabb(&Pose::IDENTITY);
        for p in &u[1..] {
            bounds.merge(&p.aabb(&Pose::IDENTITY));
        }
        assert!((bounds.mins.x + 0.03).abs() < 1e-6 && (bounds.maxs.z - 0.025).abs() < 1e-6);
        // A ray down the notch meets the base half-way down; one beside it, the prong's top.
        let down = |x: f32| {
            let ray = Ray::new(Vector::new(x, 0.0, 1.0), Vector::new(0.0, 0.0, -1.0));
            u.iter()
                .filter_map(|p| p.cast(&Pose::IDENTITY, &ray, 2.0))
                .map(|h| h.0)
                .fold(f32::INFINITY, f32::min)
        };
        assert!((down(0.0) - 1.0).abs() < 1e-5, "the notch floor at z = 0");
        assert!((down(0.025) - 0.975).abs() < 1e-5, "a prong's top at z = 2.5 cm");
        // A config that asks for concave rocks gets some.
        let config = RockConfig { concave: 0.5, ..RockConfig::default() };
        let mut rng = rng_from_seed(1);
        let shapes: Vec<usize> = (0..40).map(|_| random_rock(&config, &mut rng).0.len()).collect();
        assert!(shapes.contains(&1) && shapes.contains(&2) && shapes.contains(&3), "{shapes:?}");
    }

    #[test]
    fn bucket_has_plates_and_teeth() {
        let b = BucketConfig::default();
        let parts = bucket_parts(&b);
        assert_eq!(parts.len(), 4 + b.teeth);
        let mut lo = f32::INFINITY;
        for p in &parts {
            lo = lo.min(p.aabb(&Pose::IDENTITY).mins.x);
        }
        let reach = b.tooth_length * b.floor_angle.cos();
        assert!((f64::from(lo) + reach).abs() < 1e-6, "{lo} {reach}");
        // A point in the middle of the bucket is inside, one below the floor is not.
        assert!(inside_bucket(&b, 0.04, 0.0, 0.04, 0.0));
        assert!(!inside_bucket(&b, 0.06, 0.0, 0.01, 0.0));
        assert!(!inside_bucket(&b, 0.04, 0.05, 0.04, 0.0));
    }
}
