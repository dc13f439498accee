//! The overhead RGB-D camera: a pinhole looking straight down, rendered by ray casting against
//! the scene's parts with Lambertian shading (albedo x (ambient + (1 - ambient) max(0, n . l)),
//! only the ambient share where a shadow ray towards the light meets a part), and beside each
//! colour image a height image: the world height of the surface each pixel sees, which is what
//! an RGB-D camera's depth channel gives once converted with the camera's known pose.
//! Image columns run along world +x and rows along world -y, so the image is the scene seen from
//! above with +x to the right.

use std::path::Path;

use rapier3d::parry::bounding_volume::Aabb;
use rapier3d::parry::query::{Ray, RayCast};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::CameraConfig;
use super::scene::Part;
use crate::{Error, Result};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RgbImage {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// `height * width * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// The pixel at column `u`, row `v`.
    pub fn pixel(&self, u: usize, v: usize) -> [u8; 3] {
        let i = 3 * (v * self.width + u);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// The image as `[3, height, width]` floats in [0, 1] (channel-major, as image networks take
    /// it).
    pub fn to_chw(&self) -> Vec<f32> {
        let n = self.width * self.height;
        let mut out = vec![0.0; 3 * n];
        for (i, px) in self.data.chunks_exact(3).enumerate() {
            for c in 0..3 {
                out[c * n + i] = f32::from(px[c]) / 255.0;
            }
        }
        out
    }

    /// The image scaled up by an integer `factor` (nearest neighbour), for viewing.
    pub fn upscaled(&self, factor: usize) -> Self {
        let f = factor.max(1);
        let (w, h) = (self.width * f, self.height * f);
        let mut data = Vec::with_capacity(w * h * 3);
        for v in 0..h {
            for u in 0..w {
                data.extend_from_slice(&self.pixel(u / f, v / f));
            }
        }
        Self { width: w, height: h, data }
    }

    /// Writes a PNG atomically ([`crate::stage::create_atomic`]).
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let io = |source: std::io::Error| Error::Io { path: path.to_path_buf(), source };
        let file = crate::stage::create_atomic(path)?;
        let mut writer = std::io::BufWriter::new(file);
        {
            let mut encoder = png::Encoder::new(&mut writer, self.width as u32, self.height as u32);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut w =
                encoder.write_header().map_err(|e| io(std::io::Error::other(e.to_string())))?;
            w.write_image_data(&self.data).map_err(|e| io(std::io::Error::other(e.to_string())))?;
        }
        let file = writer.into_inner().map_err(|e| io(e.into_error()))?;
        file.commit().map_err(io)
    }
}

/// Heights (m) one unit of [`HeightImage::to_channel`] spans: 0.1 m, about a pile's relief, so
/// that the channel spans about what a colour channel does.
pub const HEIGHT_CHANNEL_SCALE: f64 = 0.1;

/// A height image: per pixel, the world height (mm, clamped to 0 below the floor) of the surface
/// the pixel sees; 0 where the ray meets nothing. Recorded as a 16-bit single-channel image
/// (`16UC1`, millimetres, as depth images are).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HeightImage {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// `height * width` heights (mm), row-major.
    pub data: Vec<u16>,
}

impl HeightImage {
    /// The height (m) at column `u`, row `v`.
    pub fn height_at(&self, u: usize, v: usize) -> f64 {
        f64::from(self.data[v * self.width + u]) * 1e-3
    }

    /// The image as grey levels for viewing: 0 m black, `top` metres and above white.
    pub fn to_gray(&self, top: f64) -> RgbImage {
        let data = self
            .data
            .iter()
            .flat_map(|&h| {
                let g = (255.0 * f64::from(h) * 1e-3 / top.max(1e-6)).clamp(0.0, 255.0).round();
                [g as u8; 3]
            })
            .collect();
        RgbImage { width: self.width, height: self.height, data }
    }

    /// The image as one channel of floats: height over [`HEIGHT_CHANNEL_SCALE`].
    pub fn to_channel(&self) -> Vec<f32> {
        let scale = (1e-3 / HEIGHT_CHANNEL_SCALE) as f32;
        self.data.iter().map(|&h| f32::from(h) * scale).collect()
    }
}

/// What a model reads from the camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraInput {
    /// The colour image: 3 channels.
    Rgb,
    /// The colour image and the height image after it: 4 channels (an RGB-D camera).
    RgbHeight,
}

impl CameraInput {
    /// The input of a network with `channels` input channels (3 or 4).
    pub fn from_channels(channels: usize) -> Result<Self> {
        match channels {
            3 => Ok(Self::Rgb),
            4 => Ok(Self::RgbHeight),
            n => Err(Error::invalid_config(
                "image input channels",
                format!("{n}: the camera gives 3 (RGB) or 4 (RGB and height)"),
            )),
        }
    }

    /// Its channel count.
    pub fn channels(self) -> usize {
        match self {
            Self::Rgb => 3,
            Self::RgbHeight => 4,
        }
    }

    /// Whether a frame with these images has what this input reads (the tensor of
    /// [`CameraInput::tensor`] without building it).
    pub fn available(self, rgb: Option<&RgbImage>, height: Option<&HeightImage>) -> bool {
        match (self, rgb, height) {
            (_, None, _) => false,
            (Self::Rgb, Some(_), _) => true,
            (Self::RgbHeight, Some(c), Some(h)) => (h.width, h.height) == (c.width, c.height),
            (Self::RgbHeight, Some(_), None) => false,
        }
    }

    /// The `[channels, height, width]` floats of a frame, or `None` where the frame lacks an
    /// image this input reads.
    pub fn tensor(self, rgb: Option<&RgbImage>, height: Option<&HeightImage>) -> Option<Vec<f32>> {
        if !self.available(rgb, height) {
            return None;
        }
        let mut out = rgb?.to_chw();
        if self == Self::RgbHeight {
            out.extend(height?.to_channel());
        }
        Some(out)
    }
}

/// A set of parts on one body, for rendering and ray queries.
pub struct Object<'a> {
    /// The body's pose.
    pub pose: Pose,
    /// Its parts.
    pub parts: &'a [Part],
}

/// Casts rays against many parts, each placed once (world pose and bounding box), with a
/// bounding-box test before each exact cast.
pub struct RayScene<'a> {
    items: Vec<(Aabb, Pose, &'a Part)>,
}

impl<'a> RayScene<'a> {
    /// The parts of `objects` at their current poses.
    pub fn new(objects: &[Object<'a>]) -> Self {
        let mut items = Vec::new();
        for o in objects {
            for p in o.parts {
                items.push((p.aabb(&o.pose), o.pose * p.local, p));
            }
        }
        Self { items }
    }

    /// The nearest hit: time of impact, world normal, and the albedo of the part hit.
    pub fn cast(&self, ray: &Ray, max_toi: f32) -> Option<(f32, Vector, [f32; 3])> {
        let mut best: Option<(f32, Vector, [f32; 3])> = None;
        for (aabb, pose, part) in &self.items {
            let limit = best.map_or(max_toi, |b| b.0);
            if aabb.cast_local_ray(ray, limit, true).is_none() {
                continue;
            }
            if let Some((toi, n)) = part.cast_placed(pose, ray, limit)
                && best.is_none_or(|b| toi < b.0)
            {
                best = Some((toi, n, part.color));
            }
        }
        best
    }
}

/// A pinhole camera: the overhead one of a [`CameraConfig`], or any other view
/// ([`Camera::look_at`]) for figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    config: CameraConfig,
    forward: [f64; 3],
    right: [f64; 3],
    up: [f64; 3],
}

fn normalized(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    v.map(|c| c / n)
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

impl Camera {
    /// The overhead camera of `config` (validated with the world's config): looking down, image
    /// right along world +x, image up along world +y.
    pub fn new(config: CameraConfig) -> Self {
        Self { config, forward: [0.0, 0.0, -1.0], right: [1.0, 0.0, 0.0], up: [0.0, 1.0, 0.0] }
    }

    /// A camera at `config.position` looking at `target`, with `up_hint` roughly up in the image.
    pub fn look_at(config: CameraConfig, target: [f64; 3], up_hint: [f64; 3]) -> Self {
        let p = config.position;
        let forward = normalized([target[0] - p[0], target[1] - p[1], target[2] - p[2]]);
        let right = normalized(cross(forward, up_hint));
        let up = cross(right, forward);
        Self { config, forward, right, up }
    }

    /// The ray through the centre of pixel (u, v).
    pub fn ray(&self, u: usize, v: usize) -> Ray {
        let [w, h] = self.config.resolution;
        let tan_x = (0.5 * self.config.fov_deg.to_radians()).tan();
        let tan_y = tan_x * h as f64 / w as f64;
        let dx = ((u as f64 + 0.5) / w as f64 - 0.5) * 2.0 * tan_x;
        let dy = -((v as f64 + 0.5) / h as f64 - 0.5) * 2.0 * tan_y;
        let d: [f64; 3] =
            std::array::from_fn(|k| self.forward[k] + dx * self.right[k] + dy * self.up[k]);
        let d = normalized(d);
        let [x, y, z] = self.config.position;
        Ray::new(
            Vector::new(x as f32, y as f32, z as f32),
            Vector::new(d[0] as f32, d[1] as f32, d[2] as f32),
        )
    }

    /// Renders `scene`; a ray that hits nothing is black.
    pub fn render(&self, scene: &RayScene<'_>) -> RgbImage {
        self.render_with_heights(scene).0
    }

    /// Renders `scene` as colour and as the height of what each pixel sees (see the module
    /// docs), from the same rays.
    pub fn render_with_heights(&self, scene: &RayScene<'_>) -> (RgbImage, HeightImage) {
        let [w, h] = self.config.resolution;
        let l = self.config.light;
        let light = Vector::new(l[0] as f32, l[1] as f32, l[2] as f32).normalize();
        let ambient = self.config.ambient as f32;
        let mut data = Vec::with_capacity(w * h * 3);
        let mut heights = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let ray = self.ray(u, v);
                let (rgb, height) = match scene.cast(&ray, 10.0) {
                    Some((toi, n, albedo)) => {
                        let hit = ray.point_at(toi);
                        let lit = n.dot(light).max(0.0);
                        // Lifted off the surface along its normal so that the shadow ray does
                        // not hit the part it starts on.
                        let shadowed = self.config.shadows
                            && lit > 0.0
                            && scene.cast(&Ray::new(hit + 1e-4 * n, light), 10.0).is_some();
                        let shade = ambient + if shadowed { 0.0 } else { (1.0 - ambient) * lit };
                        let rgb =
                            albedo.map(|c| (255.0 * (c * shade).clamp(0.0, 1.0)).round() as u8);
                        (
                            rgb,
                            (1e3 * f64::from(hit.z)).round().clamp(0.0, f64::from(u16::MAX)) as u16,
                        )
                    }
                    None => ([0, 0, 0], 0),
                };
                data.extend_from_slice(&rgb);
                heights.push(height);
            }
        }
        (RgbImage { width: w, height: h, data }, HeightImage { width: w, height: h, data: heights })
    }

    /// The (continuous) pixel coordinates `[u, v]` at which the overhead camera sees the world
    /// point `p`: pixel (u, v) spans `[u, u + 1) x [v, v + 1)`; `None` for a point not below
    /// the camera, or for a camera made with [`Camera::look_at`] that does not look straight
    /// down.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if self.forward != [0.0, 0.0, -1.0] {
            return None;
        }
        let [w, h] = self.config.resolution;
        let [cx, cy, cz] = self.config.position;
        let depth = cz - p[2];
        if depth <= 0.0 {
            return None;
        }
        let tan_x = (0.5 * self.config.fov_deg.to_radians()).tan();
        let tan_y = tan_x * h as f64 / w as f64;
        let dx = (p[0] - cx) / depth;
        let dy = (p[1] - cy) / depth;
        Some([(dx / (2.0 * tan_x) + 0.5) * w as f64, (0.5 - dy / (2.0 * tan_y)) * h as f64])
    }
}

/// Heights of a surface on a regular grid, from vertical rays.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeightMap {
    /// x of the first column (m).
    pub x0: f64,
    /// y of the first row (m).
    pub y0: f64,
    /// Grid spacing (m).
    pub spacing: f64,
    /// Columns (along x).
    pub nx: usize,
    /// Rows (along y).
    pub ny: usize,
    /// `ny * nx` heights (m), row-major.
    pub heights: Vec<f64>,
}

impl HeightMap {
    /// Casts a vertical ray at every grid point of `[x0, x0 + (nx-1) s] x [y0, y0 + (ny-1) s]`
    /// from `top` down; a miss reads 0.
    pub fn sample(
        scene: &RayScene<'_>,
        origin: [f64; 2],
        spacing: f64,
        nx: usize,
        ny: usize,
        top: f64,
    ) -> Self {
        let mut heights = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (origin[0] + i as f64 * spacing, origin[1] + j as f64 * spacing);
                let ray = Ray::new(
                    Vector::new(x as f32, y as f32, top as f32),
                    Vector::new(0.0, 0.0, -1.0),
                );
                let h = scene
                    .cast(&ray, (top + 1.0) as f32)
                    .map_or(0.0, |(toi, _, _)| top - f64::from(toi));
                heights.push(h);
            }
        }
        Self { x0: origin[0], y0: origin[1], spacing, nx, ny, heights }
    }

    /// Bilinear height at (x, y), clamped to the grid.
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let fx = ((x - self.x0) / self.spacing).clamp(0.0, (self.nx - 1) as f64);
        let fy = ((y - self.y0) / self.spacing).clamp(0.0, (self.ny - 1) as f64);
        let (i, j) = (fx.floor() as usize, fy.floor() as usize);
        let (i1, j1) = ((i + 1).min(self.nx - 1), (j + 1).min(self.ny - 1));
        let (tx, ty) = (fx - i as f64, fy - j as f64);
        let at = |i: usize, j: usize| self.heights[j * self.nx + i];
        let a = at(i, j) + tx * (at(i1, j) - at(i, j));
        let b = at(i, j1) + tx * (at(i1, j1) - at(i, j1));
        a + ty * (b - a)
    }

    /// The mean height over the band `|y' - y| <= half_width` at `x`, smoothed over `window`
    /// metres along x: a point of the surface profile a reference path can follow.
    pub fn band_mean(&self, x: f64, y: f64, half_width: f64, window: f64) -> f64 {
        let n = 7;
        let mut sum = 0.0;
        for a in 0..n {
            for b in 0..n {
                let dx = (a as f64 / (n - 1) as f64 - 0.5) * window;
                let dy = (b as f64 / (n - 1) as f64 - 0.5) * 2.0 * half_width;
                sum += self.height_at(x + dx, y + dy);
            }
        }
        sum / (n * n) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rocks::scene::PartShape;
    use rapier3d::parry::shape::Cuboid;

    #[test]
    fn a_flat_top_face_under_the_camera_has_its_shaded_colour() {
        let config = CameraConfig {
            resolution: [64, 64],
            fov_deg: 34.0,
            light: [0.0, 0.0, 1.0],
            ambient: 0.25,
            shadows: false,
            ..CameraConfig::default()
        };
        let camera = Camera::new(config);
        let block = Part {
            local: Pose::from_translation(Vector::new(0.52, 0.0, 0.05)),
            shape: PartShape::Cuboid(Cuboid::new(Vector::new(0.05, 0.05, 0.05))),
            color: [0.8, 0.4, 0.2],
        };
        let parts = [block];
        let scene = RayScene::new(&[Object { pose: Pose::IDENTITY, parts: &parts }]);
        let image = camera.render(&scene);
        // Straight up normal, light overhead: full albedo.
        assert_eq!(image.pixel(32, 32), [204, 102, 51]);
        // A corner pixel sees past the block: black.
        assert_eq!(image.pixel(0, 0), [0, 0, 0]);
        // Tilt the light 60 degrees: shade = 0.25 + 0.75 * 0.5.
        let tilted = Camera::new(CameraConfig { light: [3f64.sqrt(), 0.0, 1.0], ..config });
        let px = tilted.render(&scene).pixel(32, 32);
        let expect = |c: f32| (255.0 * c * 0.625).round() as u8;
        assert_eq!(px, [expect(0.8), expect(0.4), expect(0.2)]);
        // Its footprint: 10 cm at 0.5 m below the camera spans 10/(2*0.5*tan 17deg)*64 px.
        let lit = (0..64).filter(|u| image.pixel(*u, 32) != [0, 0, 0]).count() as f64;
        let expected = 0.1 / (2.0 * 0.5 * 17f64.to_radians().tan()) * 64.0;
        assert!((lit - expected).abs() <= 1.5, "{lit} vs {expected}");
    }

    fn block(center: [f32; 3], half: [f32; 3]) -> Part {
        Part {
            local: Pose::from_translation(Vector::new(center[0], center[1], center[2])),
            shape: PartShape::Cuboid(Cuboid::new(Vector::new(half[0], half[1], half[2]))),
            color: [1.0; 3],
        }
    }

    #[test]
    fn the_height_image_equals_the_pile_height_under_the_camera() {
        // A floor and two blocks of different heights: every pixel's height is the height map's
        // at the point its ray meets, and projecting that point gives the pixel back.
        let parts = [
            block([0.55, 0.0, -0.025], [0.4, 0.3, 0.025]),
            block([0.48, 0.02, 0.03], [0.03, 0.02, 0.03]),
            block([0.62, -0.03, 0.045], [0.02, 0.03, 0.045]),
        ];
        let scene = RayScene::new(&[Object { pose: Pose::IDENTITY, parts: &parts }]);
        let camera = Camera::new(CameraConfig::default());
        let (rgb, heights) = camera.render_with_heights(&scene);
        assert_eq!((heights.width, heights.height), (rgb.width, rgb.height));
        let mut seen = [0; 3];
        for v in 0..heights.height {
            for u in 0..heights.width {
                let ray = camera.ray(u, v);
                let (toi, n, _) = scene.cast(&ray, 10.0).unwrap();
                let p = ray.point_at(toi);
                let h = heights.height_at(u, v);
                // Where the pixel sees a top face, the height straight under it; where it sees
                // a side, the height of the point on the side.
                let under = if n.z > 0.5 {
                    let at = [f64::from(p.x), f64::from(p.y)];
                    HeightMap::sample(&scene, at, 1.0, 1, 1, 0.5).heights[0]
                } else {
                    f64::from(p.z)
                };
                assert!((h - under).abs() <= 1e-3, "pixel ({u}, {v}): {h} m, the pile {under} m");
                let [pu, pv] = camera.project([p.x, p.y, p.z].map(f64::from)).unwrap();
                assert_eq!((pu.floor() as usize, pv.floor() as usize), (u, v));
                if let Some(i) = [0.0, 0.06, 0.09].iter().position(|t| (h - t).abs() < 1e-3) {
                    seen[i] += 1;
                }
            }
        }
        // Both tops and the floor are in view.
        assert!(seen.iter().all(|n| *n > 20), "{seen:?}");
        // The channel is the height over 0.1 m.
        let channel = heights.to_channel();
        let i = channel.iter().position(|c| (c - 0.9).abs() < 1e-6).unwrap();
        assert_eq!(heights.data[i], 90);
    }

    #[test]
    fn a_block_shades_its_neighbour_towards_the_light() {
        // A tall block at -x of a low one, the light low from -x: the low block's top is in
        // shadow near the tall one and lit beyond the shadow's reach.
        let parts = [
            block([0.50, 0.0, 0.05], [0.02, 0.05, 0.05]),
            block([0.58, 0.0, 0.01], [0.06, 0.05, 0.01]),
        ];
        let scene = RayScene::new(&[Object { pose: Pose::IDENTITY, parts: &parts }]);
        let config = CameraConfig { light: [-1.0, 0.0, 1.0], ..CameraConfig::default() };
        let image = |shadows| Camera::new(CameraConfig { shadows, ..config }).render(&scene);
        let (with, without) = (image(true), image(false));
        let camera = Camera::new(config);
        let pixel = |x: f64| {
            let [u, v] = camera.project([x, 0.0, 0.02]).unwrap();
            (u as usize, v as usize)
        };
        // At 45 degrees the 8 cm step shades 8 cm of the low top: x in (0.52, 0.60).
        let (u, v) = pixel(0.55);
        let ambient = (255.0 * 0.35f64).round() as u8;
        assert_eq!(with.pixel(u, v), [ambient; 3]);
        assert!(without.pixel(u, v)[0] > ambient + 100);
        let (u, v) = pixel(0.63);
        assert_eq!(with.pixel(u, v), without.pixel(u, v));
    }

    #[test]
    fn height_map_reads_the_top_of_a_box() {
        let parts = [Part {
            local: Pose::from_translation(Vector::new(0.0, 0.0, 0.03)),
            shape: PartShape::Cuboid(Cuboid::new(Vector::new(0.02, 0.02, 0.03))),
            color: [1.0; 3],
        }];
        let scene = RayScene::new(&[Object { pose: Pose::IDENTITY, parts: &parts }]);
        let map = HeightMap::sample(&scene, [-0.04, -0.04], 0.01, 9, 9, 0.5);
        assert!((map.height_at(0.0, 0.0) - 0.06).abs() < 1e-5);
        assert_eq!(map.height_at(-0.04, -0.04), 0.0);
        assert!((map.height_at(0.005, 0.0) - 0.06).abs() < 1e-5);
    }
}
