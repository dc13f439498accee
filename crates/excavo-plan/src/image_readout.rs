//! How much of the pile's height the camera's images carry, measured without a network: a
//! ridge regression from the pixels of a small patch around where the camera sees a surface
//! point to that point's height, fitted on the auxiliary images of the training piles and scored
//! (R²) on those of the held-out piles. A network that reads the images can do better than this
//! linear reader, but an image whose patches explain nothing gives it little to start from.
//!
//! The patch is centred on the projection of the height map's surface point (x, y, h), so where
//! the pixel sees the pile its height channel reads h itself; where the bucket or a nearer rock
//! hides the point, it does not. The grid's border rows and columns are left out; a reader may
//! also leave out the points the bucket hides (known from a rendering without it), which asks
//! what the images carry of the pile the camera can see.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use excavo_sim::rocks::{Camera, CameraConfig};

use crate::pretraining::{AuxiliarySample, first_validation_pile};
use crate::{Error, Result};

/// Which of the camera's channels the reader sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PatchChannels {
    /// The colour image.
    Rgb,
    /// The height image.
    Height,
    /// Both.
    RgbHeight,
}

impl PatchChannels {
    /// All three, in report order.
    pub const ALL: [PatchChannels; 3] = [Self::Rgb, Self::Height, Self::RgbHeight];

    /// Its name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rgb => "RGB",
            Self::Height => "height",
            Self::RgbHeight => "RGB + height",
        }
    }

    fn count(self) -> usize {
        match self {
            Self::Rgb => 3,
            Self::Height => 1,
            Self::RgbHeight => 4,
        }
    }
}

/// The reader's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReadoutConfig {
    /// Patch side (px, odd): 7.
    pub patch: usize,
    /// Ridge penalty per training row on the standardised features: 1e-3.
    pub lambda: f64,
    /// Share of the piles held out (the last ones), as pretraining holds them out.
    pub validation: f64,
}

impl Default for ReadoutConfig {
    fn default() -> Self {
        Self { patch: 7, lambda: 1e-3, validation: 0.2 }
    }
}

/// One reader's score.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Readout {
    /// What it read.
    pub channels: PatchChannels,
    /// Whether the points the bucket hides were left out.
    #[serde(default)]
    pub visible_only: bool,
    /// Validation R² (1 - SSE / SST about the validation mean).
    pub r2: f64,
    /// Rows: training, validation (grid points whose patch lies inside the image).
    pub rows: [usize; 2],
}

/// The patch features and the height of every usable grid point of `samples`, split by pile.
struct Rows {
    x: [Vec<f64>; 2],
    y: [Vec<f64>; 2],
}

fn rows(
    samples: &[AuxiliarySample],
    camera: &Camera,
    channels: PatchChannels,
    visible_only: bool,
    patch: usize,
    first_val: usize,
) -> Rows {
    let mut out = Rows { x: [Vec::new(), Vec::new()], y: [Vec::new(), Vec::new()] };
    let half = (patch / 2) as isize;
    for s in samples {
        let set = usize::from(s.pile >= first_val);
        let (w, h) = (s.image.width as isize, s.image.height as isize);
        let m = &s.height_map;
        // The grid's border can lie on the bin's walls, whose tops a vertical ray and a pixel
        // decide differently; the reader sees the inside.
        for j in 1..m.ny.saturating_sub(1) {
            for i in 1..m.nx.saturating_sub(1) {
                let z = m.heights[j * m.nx + i];
                let (x, y) = (m.x0 + i as f64 * m.spacing, m.y0 + j as f64 * m.spacing);
                let Some([u, v]) = camera.project([x, y, z]) else { continue };
                let (u, v) = (u.floor() as isize, v.floor() as isize);
                if u - half < 0 || v - half < 0 || u + half >= w || v + half >= h {
                    continue;
                }
                let (cu, cv) = (u as usize, v as usize);
                if visible_only
                    && s.height_image.height_at(cu, cv) != s.pile_height_image.height_at(cu, cv)
                {
                    continue;
                }
                for dv in -half..=half {
                    for du in -half..=half {
                        let (pu, pv) = ((u + du) as usize, (v + dv) as usize);
                        if channels != PatchChannels::Height {
                            let px = s.image.pixel(pu, pv);
                            out.x[set].extend(px.iter().map(|c| f64::from(*c) / 255.0));
                        }
                        if channels != PatchChannels::Rgb {
                            out.x[set].push(s.height_image.height_at(pu, pv));
                        }
                    }
                }
                out.y[set].push(z);
            }
        }
    }
    out
}

/// The validation R² of a ridge reader of `channels` patches over `samples` seen by `camera`
/// (with `visible_only`, over the points the bucket does not hide); `None` when the samples give
/// no more training rows than features, or fewer than two validation rows (too few piles to
/// measure).
pub fn patch_readout(
    samples: &[AuxiliarySample],
    camera: &CameraConfig,
    channels: PatchChannels,
    visible_only: bool,
    config: &ReadoutConfig,
) -> Result<Option<Readout>> {
    let bad = |reason: String| Error::InvalidConfig { field: "readout".into(), reason };
    if config.patch.is_multiple_of(2) || config.patch > 31 {
        return Err(bad(format!("patch {}: need an odd side up to 31", config.patch)));
    }
    if !(config.lambda.is_finite() && config.lambda > 0.0) {
        return Err(bad(format!("lambda {}: need > 0", config.lambda)));
    }
    if !(config.validation > 0.0 && config.validation < 1.0) {
        return Err(bad(format!("validation share {}: need (0, 1)", config.validation)));
    }
    let first_val = first_validation_pile(samples, config.validation);
    let d = config.patch * config.patch * channels.count();
    let r = rows(samples, &Camera::new(*camera), channels, visible_only, config.patch, first_val);
    let n = [r.y[0].len(), r.y[1].len()];
    if n[0] <= d || n[1] < 2 {
        return Ok(None);
    }
    // Standardise with the training rows, then solve the ridge normal equations.
    let train = DMatrix::from_row_slice(n[0], d, &r.x[0]);
    let mean: Vec<f64> = (0..d).map(|c| train.column(c).mean()).collect();
    let std: Vec<f64> = (0..d)
        .map(|c| {
            let var = train.column(c).iter().map(|v| (v - mean[c]).powi(2)).sum::<f64>();
            (var / n[0] as f64).sqrt().max(1e-9)
        })
        .collect();
    let standardise = |m: &mut DMatrix<f64>| {
        for c in 0..d {
            m.column_mut(c).apply(|v| *v = (*v - mean[c]) / std[c]);
        }
    };
    let mut xt = train;
    standardise(&mut xt);
    let y_mean = r.y[0].iter().sum::<f64>() / n[0] as f64;
    let yt = DVector::from_iterator(n[0], r.y[0].iter().map(|y| y - y_mean));
    let mut gram = xt.transpose() * &xt;
    for c in 0..d {
        gram[(c, c)] += config.lambda * n[0] as f64;
    }
    let rhs = xt.transpose() * yt;
    let weights = gram
        .cholesky()
        .ok_or_else(|| bad("the ridge system is not positive definite".into()))?
        .solve(&rhs);
    let mut xv = DMatrix::from_row_slice(n[1], d, &r.x[1]);
    standardise(&mut xv);
    let predicted = xv * weights;
    let val_mean = r.y[1].iter().sum::<f64>() / n[1] as f64;
    let (mut sse, mut sst) = (0.0, 0.0);
    for (p, y) in predicted.iter().zip(&r.y[1]) {
        sse += (p + y_mean - y).powi(2);
        sst += (y - val_mean).powi(2);
    }
    let r2 = 1.0 - sse / sst.max(f64::MIN_POSITIVE);
    Ok(Some(Readout { channels, visible_only, r2, rows: n }))
}

#[cfg(test)]
mod tests {
    use excavo_nn::rng_from_seed;
    use excavo_sim::rocks::camera::{Object, RayScene};
    use excavo_sim::rocks::scene::{Part, PartShape};
    use excavo_sim::rocks::{HeightMap, RgbImage};
    use rand::RngExt;
    use rapier3d::parry::shape::Cuboid;
    use rapier3d::prelude::{Pose, Vector};

    use super::*;

    /// Piles of boxes on a floor: a 6 x 3 grid of touching 4.8 x 5 cm boxes of random heights
    /// from 1 to 5 cm (low, so that a box hides little of its neighbours from the camera),
    /// painted by `paint(height, rng)`.
    fn samples(
        paint: &dyn Fn(f64, &mut excavo_nn::ChaCha8Rng) -> [f32; 3],
    ) -> Vec<AuxiliarySample> {
        let camera =
            CameraConfig { shadows: false, light: [0.0, 0.0, 1.0], ..CameraConfig::default() };
        let mut rng = rng_from_seed(5);
        (0..10)
            .map(|pile| {
                let mut parts = vec![Part {
                    local: Pose::from_translation(Vector::new(0.55, 0.0, -0.025)),
                    shape: PartShape::Cuboid(Cuboid::new(Vector::new(0.4, 0.3, 0.025))),
                    color: paint(0.0, &mut rng),
                }];
                for i in 0..6 {
                    for j in 0..3 {
                        let h: f64 = rng.random_range(0.01..0.05);
                        // No edge on the height map's 1 cm grid.
                        let (x, y) = (0.429 + 0.048 * i as f64, -0.05 + 0.05 * j as f64);
                        parts.push(Part {
                            local: Pose::from_translation(Vector::new(
                                x as f32,
                                y as f32,
                                (0.5 * h) as f32,
                            )),
                            shape: PartShape::Cuboid(Cuboid::new(Vector::new(
                                0.024,
                                0.025,
                                (0.5 * h) as f32,
                            ))),
                            color: paint(h, &mut rng),
                        });
                    }
                }
                let scene = RayScene::new(&[Object { pose: Pose::IDENTITY, parts: &parts }]);
                let (image, height_image): (RgbImage, _) =
                    Camera::new(camera).render_with_heights(&scene);
                let height_map = HeightMap::sample(&scene, [0.41, -0.07], 0.01, 28, 15, 0.5);
                let pile_height_image = height_image.clone();
                AuxiliarySample { pile, image, height_image, pile_height_image, height_map }
            })
            .collect()
    }

    fn r2(samples: &[AuxiliarySample], channels: PatchChannels) -> f64 {
        let camera =
            CameraConfig { shadows: false, light: [0.0, 0.0, 1.0], ..CameraConfig::default() };
        let config = ReadoutConfig { patch: 3, ..ReadoutConfig::default() };
        let all = patch_readout(samples, &camera, channels, false, &config).unwrap().unwrap();
        // No bucket in these scenes: leaving out what it hides leaves everything.
        let visible = patch_readout(samples, &camera, channels, true, &config).unwrap().unwrap();
        assert_eq!((visible.r2, visible.rows), (all.r2, all.rows));
        all.r2
    }

    #[test]
    fn the_height_image_reads_the_height_and_colour_reads_it_only_where_it_encodes_it() {
        // Random colours, overhead light: the top faces say nothing of the height.
        let random = samples(&|_, rng| [rng.random(), rng.random(), rng.random()]);
        let (rgb, height) = (r2(&random, PatchChannels::Rgb), r2(&random, PatchChannels::Height));
        assert!(height > 0.95, "height channel R² {height}");
        assert!(rgb < 0.3, "random colours R² {rgb}");
        // Paint that darkens with height: now the colour carries it.
        let painted = samples(&|h, _| [(1.0 - 15.0 * h) as f32; 3]);
        let rgb = r2(&painted, PatchChannels::Rgb);
        assert!(rgb > 0.8, "height-coded colours R² {rgb}");
    }

    #[test]
    fn bad_settings_are_refused() {
        let s = samples(&|_, _| [0.5; 3]);
        let camera = CameraConfig::default();
        for config in [
            ReadoutConfig { patch: 4, ..ReadoutConfig::default() },
            ReadoutConfig { lambda: 0.0, ..ReadoutConfig::default() },
            ReadoutConfig { validation: 1.0, ..ReadoutConfig::default() },
        ] {
            assert!(patch_readout(&s, &camera, PatchChannels::Rgb, false, &config).is_err());
        }
        // One pile leaves no training pile: not measured, not an error.
        let config = ReadoutConfig::default();
        let few = patch_readout(&s[..1], &camera, PatchChannels::RgbHeight, false, &config);
        assert!(few.unwrap().is_none());
    }
}
