//! Learning tests: the models fit known functions, training is deterministic for a seed, an
//! interrupted run resumes bit-identically, and a non-finite loss stops training with its place.

use excavo_nn::layers::{Mlp, MlpConfig};
use excavo_nn::models::*;
use excavo_nn::optim::AdamConfig;
use excavo_nn::train::{Dataset, DynamicsTrainBatch, FitConfig, RegressionBatch, evaluate, fit};
use excavo_nn::{Error, Module, Result, Tensor, rng_from_seed};
use rand::RngExt;

struct Regression {
    x: Vec<[f32; 3]>,
    y: Vec<f32>,
}

impl Regression {
    fn new(n: usize, seed: u64) -> Self {
        let mut rng = rng_from_seed(seed);
        let x: Vec<[f32; 3]> =
            (0..n).map(|_| [0, 1, 2].map(|_| rng.random_range(-1.0f32..1.0))).collect();
        let y = x.iter().map(|v| (2.0 * v[0]).sin() * v[1] + 0.5 * v[2]).collect();
        Self { x, y }
    }
}

impl Dataset<RegressionBatch> for Regression {
    fn len(&self) -> usize {
        self.x.len()
    }

    fn batch(&self, idx: &[usize]) -> Result<RegressionBatch> {
        let x = idx.iter().flat_map(|&i| self.x[i]).collect();
        let y = idx.iter().map(|&i| self.y[i]).collect();
        Ok(RegressionBatch {
            x: Tensor::from_vec(&[idx.len(), 3], x)?,
            y: Tensor::from_vec(&[idx.len(), 1], y)?,
        })
    }
}

fn fit_config(epochs: usize, lr: f64) -> FitConfig {
    FitConfig {
        epochs,
        batch_size: 32,
        seed: 4,
        adam: AdamConfig::new(lr),
        lr_decay_gamma: 0.7,
        lr_decay_epochs: 40,
        clip_grad_norm: Some(1.0),
        patience: None,
    }
}

fn mlp(seed: u64) -> Mlp {
    MlpConfig::relu(3, &[32, 32], 1).init(&mut rng_from_seed(seed)).unwrap()
}

#[test]
fn an_mlp_fits_a_regression() {
    let (train, val) = (Regression::new(512, 1), Regression::new(128, 2));
    let mut model = mlp(3);
    let before = evaluate(&model, &val, 64).unwrap();
    let report =
        fit(&mut model, &train, Some(&val), &fit_config(120, 1e-2), None, &mut |_| {}).unwrap();
    let after = evaluate(&model, &val, 64).unwrap();
    assert!(after < 0.01 && after < before / 20.0, "val MSE {before} -> {after}");
    assert_eq!(report.best_val_loss.map(|v| (v - after).abs() < 1e-9), Some(true));
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let train = Regression::new(200, 1);
    let run = || {
        let mut model = mlp(3);
        let report =
            fit(&mut model, &train, None, &fit_config(5, 1e-2), None, &mut |_| {}).unwrap();
        let mut weights = Vec::new();
        model.visit_params("", &mut |_, p| {
            weights.extend(p.value.data().iter().map(|x| x.to_bits()))
        });
        (report, weights)
    };
    assert_eq!(run(), run());
}

#[test]
fn an_interrupted_run_resumes_bit_identically() {
    let (train, val) = (Regression::new(200, 1), Regression::new(64, 2));
    let dir = std::env::temp_dir().join(format!("excavo-nn-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.ckpt");
    let weights = |m: &mut Mlp| {
        let mut w = Vec::new();
        m.visit_params("", &mut |_, p| w.extend(p.value.data().iter().map(|x| x.to_bits())));
        w
    };
    let mut straight = mlp(3);
    let full =
        fit(&mut straight, &train, Some(&val), &fit_config(6, 1e-2), None, &mut |_| {}).unwrap();

    let mut first = mlp(3);
    fit(&mut first, &train, Some(&val), &fit_config(3, 1e-2), Some(&path), &mut |_| {}).unwrap();
    // A fresh process: a model with other initial weights, resumed from the checkpoint.
    let mut resumed = mlp(77);
    let report =
        fit(&mut resumed, &train, Some(&val), &fit_config(6, 1e-2), Some(&path), &mut |_| {})
            .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(report, full);
    assert_eq!(weights(&mut resumed), weights(&mut straight));
}

#[test]
fn early_stopping_keeps_the_best_epoch() {
    let (train, val) = (Regression::new(64, 1), Regression::new(64, 9));
    let mut model = mlp(3);
    let mut config = fit_config(400, 3e-2);
    config.patience = Some(5);
    config.lr_decay_gamma = 1.0;
    let report = fit(&mut model, &train, Some(&val), &config, None, &mut |_| {}).unwrap();
    assert!(report.stopped_early);
    assert_eq!(report.epochs.len(), report.best_epoch + 6);
    let final_val = evaluate(&model, &val, 32).unwrap();
    assert!((final_val - report.best_val_loss.unwrap()).abs() < 1e-9);
}

#[test]
fn a_non_finite_loss_is_an_error_naming_epoch_and_step() {
    let mut train = Regression::new(100, 1);
    train.y[57] = f32::NAN;
    let mut model = mlp(3);
    let err = fit(&mut model, &train, None, &fit_config(3, 1e-2), None, &mut |_| {}).unwrap_err();
    match err {
        Error::NonFinite { what: "loss", epoch: 0, step } => assert!(step < 4),
        other => panic!("expected NonFinite, got {other:?}"),
    }
}

/// History states, future actions, future states.
type Window = (Vec<[f32; 7]>, Vec<usize>, Vec<[f32; 7]>);

/// A point driven by 9 discrete moves; force = stiffness x depth below z = 0.
struct ToyDynamics {
    windows: Vec<Window>,
}

const L: usize = 3;
const K: usize = 3;

fn toy_step(s: [f32; 7], a: usize) -> [f32; 7] {
    let moves = [
        [0.1, 0.0, 0.0, 0.0],
        [-0.1, 0.0, 0.0, 0.0],
        [0.0, 0.1, 0.0, 0.0],
        [0.0, -0.1, 0.0, 0.0],
        [0.0, 0.0, 0.1, 0.0],
        [0.0, 0.0, -0.1, 0.0],
        [0.0, 0.0, 0.0, 0.1],
        [0.0, 0.0, 0.0, -0.1],
        [0.05, 0.0, 0.0, 0.0],
        [0.0; 4],
    ];
    let mut n = s;
    for i in 0..4 {
        // Moves are damped when in contact (z < 0), like a bucket in a pile.
        let damp = if s[2] < 0.0 { 0.5 } else { 1.0 };
        n[i] = s[i] + damp * moves[a][i];
    }
    let depth = (-n[2]).max(0.0);
    n[4] = 0.0;
    n[5] = 0.0;
    n[6] = 3.0 * depth;
    n
}

impl ToyDynamics {
    fn new(n: usize, seed: u64) -> Self {
        let mut rng = rng_from_seed(seed);
        let windows = (0..n)
            .map(|_| {
                let mut s = [
                    rng.random_range(-0.3f32..0.3),
                    rng.random_range(-0.3f32..0.3),
                    rng.random_range(-0.3f32..0.3),
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ];
                s = toy_step(s, 9);
                let mut hist = vec![s];
                for _ in 1..L {
                    s = toy_step(s, rng.random_range(0..9));
                    hist.push(s);
                }
                let actions: Vec<usize> = (0..K).map(|_| rng.random_range(0..9)).collect();
                let fut = actions
                    .iter()
                    .map(|&a| {
                        s = toy_step(s, a);
                        s
                    })
                    .collect();
                (hist, actions, fut)
            })
            .collect();
        Self { windows }
    }
}

impl Dataset<DynamicsTrainBatch> for ToyDynamics {
    fn len(&self) -> usize {
        self.windows.len()
    }

    fn batch(&self, idx: &[usize]) -> Result<DynamicsTrainBatch> {
        let b = idx.len();
        let (mut poses, mut wrenches, mut actions, mut target) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &i in idx {
            let (h, a, f) = &self.windows[i];
            for s in h {
                poses.extend_from_slice(&s[..4]);
                wrenches.extend_from_slice(&s[4..]);
            }
            actions.extend_from_slice(a);
            for s in f {
                target.extend_from_slice(s);
            }
        }
        Ok(DynamicsTrainBatch {
            input: DynamicsBatch {
                batch: b,
                frames: Frames {
                    image_features: None,
                    images: None,
                    poses: Tensor::from_vec(&[b * L, 4], poses)?,
                    wrenches: Tensor::from_vec(&[b * L, 3], wrenches)?,
                },
                actions,
            },
            target: Tensor::from_vec(&[b * K, 7], target)?,
            weights: vec![10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 1.0],
        })
    }
}

#[test]
fn seq2seq_fits_a_small_dynamical_system() {
    let (train, val) = (ToyDynamics::new(600, 1), ToyDynamics::new(100, 2));
    let cfg = Seq2SeqConfig {
        history: L,
        horizon: K,
        frame: FrameEncoderConfig {
            image: None,
            pose_feature: Some(16),
            wrench_feature: Some(8),
            latent: 32,
        },
        hidden: 32,
        action_feature: 8,
        attn_dim: 16,
        head_hidden: 16,
        residual_pose: false,
        pose_prior: None,
    };
    let mut model = cfg.init(&mut rng_from_seed(5)).unwrap();
    let before = evaluate(&model, &val, 50).unwrap();
    let mut config = fit_config(40, 3e-3);
    config.batch_size = 16;
    fit(&mut model, &train, Some(&val), &config, None, &mut |_| {}).unwrap();
    let after = evaluate(&model, &val, 50).unwrap();
    // The loss weights pose x10: a constant guess of the mean is about `before`; a model that
    // learned the moves and the contact force is far below it.
    assert!(after < before / 10.0, "val loss {before} -> {after}");
}

/// 16x16 images of a bright 4x4 square at a random place on noise, with the square's centre.
struct Squares {
    images: Vec<Vec<f32>>,
    centres: Vec<[f32; 2]>,
}

impl Squares {
    fn new(n: usize, seed: u64) -> Self {
        let mut rng = rng_from_seed(seed);
        let (mut images, mut centres) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let (u0, v0) = (rng.random_range(0..12usize), rng.random_range(0..12usize));
            let mut im: Vec<f32> = (0..3 * 256).map(|_| rng.random_range(0.0f32..0.3)).collect();
            for c in 0..3 {
                for v in v0..v0 + 4 {
                    for u in u0..u0 + 4 {
                        im[c * 256 + v * 16 + u] = 1.0;
                    }
                }
            }
            images.push(im);
            // Centred and scaled to about unit spread.
            centres.push([(u0 as f32 - 5.5) / 3.5, (v0 as f32 - 5.5) / 3.5]);
        }
        Self { images, centres }
    }
}

impl Dataset<excavo_nn::train::ImageRegressionBatch> for Squares {
    fn len(&self) -> usize {
        self.images.len()
    }

    fn batch(&self, indices: &[usize]) -> Result<excavo_nn::train::ImageRegressionBatch> {
        let n = indices.len();
        let images = indices.iter().flat_map(|&i| self.images[i].iter().copied()).collect();
        let target = indices.iter().flat_map(|&i| self.centres[i]).collect();
        Ok(excavo_nn::train::ImageRegressionBatch {
            images: Tensor::from_vec(&[n, 3, 16, 16], images)?,
            target: Tensor::from_vec(&[n, 2], target)?,
        })
    }
}

/// The pretraining model solves a known problem first: where a square is, on images it has
/// not seen.
#[test]
fn an_image_regressor_finds_a_square_on_new_images() {
    use excavo_nn::layers::{Conv2dConfig, ImageEncoderConfig};
    let conv =
        |i, o| Conv2dConfig { in_channels: i, out_channels: o, kernel: 3, stride: 1, padding: 1 };
    let encoder = ImageEncoderConfig {
        image_size: 16,
        image_width: None,
        in_channels: 3,
        convs: vec![conv(3, 8), conv(8, 8)],
        feature_dim: 16,
    };
    let mut model =
        ImageRegressorConfig { encoder, outputs: 2 }.init(&mut rng_from_seed(0)).unwrap();
    let (train, test) = (Squares::new(512, 1), Squares::new(128, 2));
    let mut config = fit_config(30, 3e-3);
    config.batch_size = 32;
    fit(&mut model, &train, None, &config, None, &mut |_| {}).unwrap();
    // The centres' variance is about 1 per coordinate: the error must be a small part of it.
    let mse = evaluate(&model, &test, 64).unwrap();
    assert!(mse < 0.1, "test MSE {mse}");
}
