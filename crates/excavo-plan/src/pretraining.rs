//! Pretraining the dynamics models' image encoder on an auxiliary excavation task (the paper's
//! suggestion in Sec. VI-B, standing in for its ImageNet features, which cannot be fetched
//! here): images of fresh piles with the bucket among the rocks, each with
//!
//! - [`PretrainTask::HeightMap`]: the pile's height map under the camera (rocks and floor, not
//!   the bucket), a task about the surface the bucket digs into;
//! - [`PretrainTask::Reconstruction`]: the image itself at a lower resolution, a generic task
//!   whose features know nothing of excavation (the analogue of features learned elsewhere).
//!
//! The piles are drawn from their own seed, so none is a pile of the dynamics dataset. Targets
//! are normalised per output with the training piles' statistics; the report gives the
//! validation MSE beside that of predicting the training mean, which is what the encoder's
//! features explain.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use excavo_nn::layers::{ImageEncoder, ImageEncoderConfig};
use excavo_nn::models::ImageRegressorConfig;
use excavo_nn::train::{Dataset, EpochRecord, FitConfig, FitReport, ImageRegressionBatch, fit};
use excavo_nn::{Tensor, rng_from_seed};
use excavo_sim::rocks::{HeightImage, HeightMap, RgbImage, RocksConfig, RocksWorld, Stream};
use excavo_sim::stage::Progress;
use serde::{Deserialize, Serialize};

use crate::baselines::{BoundedRandom, PoseBounds};
use crate::path::{Depth, PathShape, dig_path};
use crate::{Error, Result};

/// What the image encoder's file `task` metadata says.
pub const ENCODER_TASK: &str = "ZhuRocksImageEncoder";

/// The auxiliary images.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuxiliaryDataConfig {
    /// Seed of the piles and the random primitives (keep it apart from the collection's).
    pub seed: u64,
    /// Fresh piles.
    pub piles: usize,
    /// Random primitives per pile; an image after the approach and after each one.
    pub primitives: usize,
    /// Worlds simulated at once.
    pub threads: usize,
    /// Height-map grid spacing (m).
    pub spacing: f64,
    /// The random primitives' safety bounds on the bucket pose.
    pub bounds: PoseBounds,
    /// The approach paths' shape (the bucket starts at a dig path's start, as in collection).
    #[serde(default)]
    pub path: PathShape,
    /// The world.
    #[serde(default)]
    pub world: RocksConfig,
}

impl AuxiliaryDataConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(Error::InvalidConfig { field: format!("pretrain.data.{field}"), reason })
        };
        if self.piles < 2 || self.piles > 100_000 {
            return bad(
                "piles",
                format!("{}: need 2 to 100000 (training and validation)", self.piles),
            );
        }
        if self.primitives > 1000 {
            return bad("primitives", format!("{}: at most 1000", self.primitives));
        }
        if self.threads == 0 || self.threads > 256 {
            return bad("threads", format!("{}: need 1 to 256", self.threads));
        }
        if !(self.spacing.is_finite() && self.spacing >= 0.005) {
            return bad("spacing", format!("{} m: need at least 5 mm", self.spacing));
        }
        self.bounds.validate()?;
        self.world.validate()?;
        self.path.validate(&self.world.bin)?;
        self.world.check_reachable(&excavo_sim::rocks::franka::Arm::panda_bucket())?;
        Ok(())
    }

    /// The seed of pile `i`.
    pub fn pile_seed(&self, i: usize) -> u64 {
        self.seed.wrapping_mul(1_000_003).wrapping_add(i as u64)
    }
}

/// One auxiliary image with its height map.
#[derive(Clone, Debug, PartialEq)]
pub struct AuxiliarySample {
    /// Which pile.
    pub pile: usize,
    /// The overhead camera's image (bucket included).
    pub image: RgbImage,
    /// Its height image (bucket included).
    pub height_image: HeightImage,
    /// The height image without the bucket (where the two differ, the bucket hides the pile).
    pub pile_height_image: HeightImage,
    /// The pile's heights on the grid (rocks and floor, not the bucket).
    pub height_map: HeightMap,
}

/// Records pile `i`: settle, approach a dig path's start, then random primitives until
/// `primitives` are done or one jams.
pub fn record_pile(config: &AuxiliaryDataConfig, i: usize) -> Result<Vec<AuxiliarySample>> {
    let seed = config.pile_seed(i);
    let mut world = RocksWorld::new(config.world, seed)?;
    let surface = world.path_surface(0.0);
    let depth = [Depth::Shallow, Depth::Medium, Depth::Deep][i % 3];
    let path = dig_path(&config.path, depth, 0.0, &surface)?;
    let sample = |world: &RocksWorld| -> Result<AuxiliarySample> {
        let height_map = world.height_map(config.spacing)?;
        let (image, height_image) = world.images();
        let pile_height_image = world.pile_height_image();
        Ok(AuxiliarySample { pile: i, image, height_image, pile_height_image, height_map })
    };
    let approach = world.move_to(path.at(0.0), 0.05, Stream::Discard)?;
    let mut out = vec![sample(&world)?];
    if approach.jammed {
        return Ok(out);
    }
    let mut random = BoundedRandom::new(config.world.primitives, config.bounds, seed)?;
    for _ in 0..config.primitives {
        let p = random.choose(&world.pose());
        let e = world.execute(p, Stream::Discard)?;
        out.push(sample(&world)?);
        if e.jammed {
            break;
        }
    }
    Ok(out)
}

/// Records every pile of `config` on `config.threads` worlds, in pile order. `progress`
/// counts piles.
pub fn collect_auxiliary(
    config: &AuxiliaryDataConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<Vec<AuxiliarySample>> {
    config.validate()?;
    let n = config.piles;
    let next = AtomicUsize::new(0);
    let mut piles: BTreeMap<usize, Vec<AuxiliarySample>> = BTreeMap::new();
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..config.threads.min(n) {
            let (tx, next) = (tx.clone(), &next);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let result = record_pile(config, i);
                    let failed = result.is_err();
                    if tx.send((i, result)).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (i, result) in rx {
            let samples = result.inspect_err(|_| next.store(n, Ordering::Relaxed))?;
            piles.insert(i, samples);
            progress(Progress::new(piles.len() as u64, n as u64, "piles"));
        }
        Ok(())
    })?;
    if piles.len() != n {
        return Err(Error::Plant(format!("only {} of {n} piles finished", piles.len())));
    }
    Ok(piles.into_values().flatten().collect())
}

/// What the encoder learns to predict from an image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PretrainTask {
    /// The pile's height map under the camera.
    HeightMap,
    /// The image, average-pooled to `reconstruction_size` squared pixels.
    Reconstruction,
}

impl PretrainTask {
    /// A short name for reports and file names.
    pub fn name(self) -> &'static str {
        match self {
            Self::HeightMap => "height-map",
            Self::Reconstruction => "reconstruction",
        }
    }
}

/// How an encoder is pretrained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PretrainConfig {
    /// The training loop (Adam, MSE on the normalised targets, best validation epoch kept).
    pub fit: FitConfig,
    /// Seed of the initialisation.
    pub seed: u64,
    /// Share of the piles held out for validation (the last ones).
    pub validation: f64,
    /// Rows of the reconstruction target (px; the image's height must be a multiple, and its
    /// width a multiple of the pooling factor that gives).
    pub reconstruction_size: usize,
}

impl PretrainConfig {
    /// Checks the training loop, the validation share and that the reconstruction rows divide
    /// the encoder's image `[height, width]` into square pools.
    pub fn validate(&self, image_shape: [usize; 2]) -> Result<()> {
        let bad = |reason: String| Err(Error::InvalidConfig { field: "pretrain".into(), reason });
        self.fit.validate()?;
        let r = self.reconstruction_size;
        let [h, w] = image_shape;
        if r == 0 || !h.is_multiple_of(r) || !w.is_multiple_of(h / r) {
            return bad(format!(
                "reconstruction_size {r} must divide the image's {h} rows into square pools that \
                 also divide its {w} columns"
            ));
        }
        if !(self.validation > 0.0 && self.validation < 1.0) {
            return bad(format!("validation share {}: need (0, 1)", self.validation));
        }
        Ok(())
    }
}

/// How well a pretrained encoder does its task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PretrainReport {
    /// The task.
    pub task: PretrainTask,
    /// Images: train, validation.
    pub samples: [usize; 2],
    /// Outputs per image.
    pub outputs: usize,
    /// The epochs.
    pub fit: FitReport,
    /// Validation MSE of the best epoch (normalised targets).
    pub val_mse: f64,
    /// Validation MSE of predicting the training mean (the baseline).
    pub baseline_mse: f64,
}

impl PretrainReport {
    /// The share of the baseline's error the encoder removes, `1 - val_mse / baseline_mse`.
    pub fn explained(&self) -> f64 {
        1.0 - self.val_mse / self.baseline_mse.max(f64::MIN_POSITIVE)
    }
}

/// Images and normalised targets.
struct ImageTargets {
    images: Vec<Vec<f32>>,
    targets: Vec<Vec<f32>>,
    shape: [usize; 2],
}

impl Dataset<ImageRegressionBatch> for ImageTargets {
    fn len(&self) -> usize {
        self.images.len()
    }

    fn batch(&self, indices: &[usize]) -> excavo_nn::Result<ImageRegressionBatch> {
        let n = indices.len();
        let d = self.targets.first().map_or(0, Vec::len);
        let images: Vec<f32> =
            indices.iter().flat_map(|&i| self.images[i].iter().copied()).collect();
        let target: Vec<f32> =
            indices.iter().flat_map(|&i| self.targets[i].iter().copied()).collect();
        Ok(ImageRegressionBatch {
            images: Tensor::from_vec(&[n, 3, self.shape[0], self.shape[1]], images)?,
            target: Tensor::from_vec(&[n, d], target)?,
        })
    }
}

/// The image average-pooled to `rows` rows (square pools), `[3, rows, cols]` in [0, 1].
fn pooled(image: &RgbImage, rows: usize) -> Vec<f32> {
    let f = image.height / rows;
    let cols = image.width / f;
    let mut out = vec![0.0f32; 3 * rows * cols];
    for c in 0..3 {
        for v in 0..rows {
            for u in 0..cols {
                let mut sum = 0.0f32;
                for dv in 0..f {
                    for du in 0..f {
                        sum += f32::from(image.pixel(u * f + du, v * f + dv)[c]);
                    }
                }
                out[(c * rows + v) * cols + u] = sum / (255.0 * (f * f) as f32);
            }
        }
    }
    out
}

/// The first validation pile when the last `share` of the piles of `samples` are held out
/// (at least one pile on each side).
pub(crate) fn first_validation_pile(samples: &[AuxiliarySample], share: f64) -> usize {
    let piles = samples.iter().map(|s| s.pile).max().map_or(0, |p| p + 1);
    let held = ((piles as f64 * share).round() as usize).clamp(1, piles.max(2) - 1);
    piles - held
}

/// Pretrains an encoder of architecture `encoder` on `task` over `samples` (piles split by
/// `config.validation`); with `checkpoint`, resumable. Returns the encoder (the head dropped).
pub fn pretrain_encoder(
    encoder: &ImageEncoderConfig,
    task: PretrainTask,
    samples: &[AuxiliarySample],
    config: &PretrainConfig,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(&EpochRecord),
) -> Result<(ImageEncoder, PretrainReport)> {
    let bad = |reason: String| Error::InvalidConfig { field: "pretrain".into(), reason };
    let shape = encoder.image_shape();
    let [h, w] = shape;
    if let Some(s) = samples.iter().find(|s| [s.image.height, s.image.width] != shape) {
        return Err(bad(format!(
            "pile {}'s image is {}x{}, the encoder takes {w}x{h}",
            s.pile, s.image.width, s.image.height
        )));
    }
    if encoder.in_channels != 3 {
        return Err(bad(format!("{} input channels: pretraining reads RGB", encoder.in_channels)));
    }
    config.validate(shape)?;
    let r = config.reconstruction_size;
    let piles = samples.iter().map(|s| s.pile).max().map_or(0, |p| p + 1);
    let first_val = first_validation_pile(samples, config.validation);
    let raw: Vec<Vec<f32>> = samples
        .iter()
        .map(|s| match task {
            PretrainTask::HeightMap => s.height_map.heights.iter().map(|h| *h as f32).collect(),
            PretrainTask::Reconstruction => pooled(&s.image, r),
        })
        .collect();
    let is_train: Vec<bool> = samples.iter().map(|s| s.pile < first_val).collect();
    let d = raw.first().map_or(0, Vec::len);
    let train_rows: Vec<&Vec<f32>> =
        raw.iter().zip(&is_train).filter(|p| *p.1).map(|p| p.0).collect();
    if train_rows.is_empty() || train_rows.len() == raw.len() {
        return Err(bad(format!("{} images from {piles} piles leave a split empty", raw.len())));
    }
    let mut mean = vec![0.0f64; d];
    let mut var = vec![0.0f64; d];
    for row in &train_rows {
        for (m, v) in mean.iter_mut().zip(row.iter()) {
            *m += f64::from(*v) / train_rows.len() as f64;
        }
    }
    for row in &train_rows {
        for ((s, v), m) in var.iter_mut().zip(row.iter()).zip(&mean) {
            *s += (f64::from(*v) - m).powi(2) / train_rows.len() as f64;
        }
    }
    // An output that barely varies in training (a grid point the pile seldom reaches) is
    // scaled by a tenth of the typical spread, not by its own, which would blow up any
    // validation pile that differs there.
    let typical = var.iter().map(|v| v.sqrt()).sum::<f64>() / d.max(1) as f64;
    let floor = if typical > 0.0 { 0.1 * typical } else { 1.0 };
    let std: Vec<f64> = var.iter().map(|v| v.sqrt().max(floor)).collect();
    let normalise = |row: &Vec<f32>| -> Vec<f32> {
        row.iter()
            .zip(&mean)
            .zip(&std)
            .map(|((v, m), s)| ((f64::from(*v) - m) / s) as f32)
            .collect()
    };
    let mut train = ImageTargets { images: Vec::new(), targets: Vec::new(), shape };
    let mut val = ImageTargets { images: Vec::new(), targets: Vec::new(), shape };
    let mut baseline = 0.0f64;
    for ((s, row), t) in samples.iter().zip(&raw).zip(&is_train) {
        let target = normalise(row);
        let set = if *t { &mut train } else { &mut val };
        if !*t {
            baseline += target.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / d.max(1) as f64;
        }
        set.images.push(s.image.to_chw());
        set.targets.push(target);
    }
    baseline /= val.len().max(1) as f64;
    let regressor = ImageRegressorConfig { encoder: encoder.clone(), outputs: d };
    let mut model = regressor.init(&mut rng_from_seed(config.seed))?;
    let report = fit(&mut model, &train, Some(&val), &config.fit, checkpoint, progress)?;
    let val_mse = report.best_val_loss.unwrap_or(f64::NAN);
    let out = PretrainReport {
        task,
        samples: [train.len(), val.len()],
        outputs: d,
        fit: report,
        val_mse,
        baseline_mse: baseline,
    };
    Ok((model.encoder, out))
}

/// Writes a pretrained `encoder` of architecture `config` to `path`.
pub fn save_encoder(
    encoder: &ImageEncoder,
    config: &ImageEncoderConfig,
    task: PretrainTask,
    path: &Path,
) -> Result<()> {
    let mut meta = BTreeMap::new();
    meta.insert("task".to_string(), ENCODER_TASK.to_string());
    meta.insert("pretrained_on".to_string(), task.name().to_string());
    let config = serde_json::to_string(config)
        .map_err(|e| Error::InvalidConfig { field: "metadata".into(), reason: e.to_string() })?;
    meta.insert("config".to_string(), config);
    Ok(excavo_nn::io::save(encoder, path, &meta)?)
}

/// Loads an encoder written by [`save_encoder`], which must have architecture `config`.
pub fn load_encoder(path: &Path, config: &ImageEncoderConfig) -> Result<ImageEncoder> {
    let bad = |reason: String| Error::InvalidConfig { field: path.display().to_string(), reason };
    let meta = excavo_nn::io::read_metadata(path)?;
    if meta.get("task").map(String::as_str) != Some(ENCODER_TASK) {
        return Err(bad(format!("not a {ENCODER_TASK} file (task {:?})", meta.get("task"))));
    }
    let stored: ImageEncoderConfig =
        meta.get("config").ok_or_else(|| bad("no `config` metadata".into())).and_then(|c| {
            serde_json::from_str(c).map_err(|e| bad(format!("`config` metadata: {e}")))
        })?;
    if stored != *config {
        return Err(bad(format!(
            "architecture differs: the file's {stored:?}, asked for {config:?}"
        )));
    }
    let mut encoder = config.init(&mut rng_from_seed(0))?;
    excavo_nn::io::load(&mut encoder, path)?;
    Ok(encoder)
}
