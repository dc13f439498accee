//! The excavo side of `cargo xtask bench nn`: times one scenario in-process and prints one JSON
//! line `{"scenario", "threads", "seconds": [...], "median_s"}`. The PyTorch side is
//! `benches/pytorch_bench.py` with the same scenarios, shapes and arguments.
//!
//! Scenarios (hidden 128, l = 7, as the excavo-nn issue specifies):
//! - `planner`: all 59,049 sequences of length 5 from one history (brute force), prefix tree.
//! - `train-epoch`: one epoch of `Seq2SeqDynamics` with the zhu-rocks camera's 96 x 48 images on 300 trajectories x 60
//!   steps, batch 16, l = k = 7 (random data: speed only).
//! - `actuator-step`: one full-batch Adam step of the 186-128-128-128-4 ReLU MLP on 720,000 rows.
//!
//! Usage: `nn_bench <scenario> [--threads N] [--reps R]`
// A benchmark program: its output is the point.
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::time::Instant;

use excavo_nn::infer::Seq2SeqInference;
use excavo_nn::layers::MlpConfig;
use excavo_nn::models::*;
use excavo_nn::optim::{Adam, AdamConfig};
use excavo_nn::train::{Dataset, DynamicsTrainBatch, FitConfig, RegressionBatch, Trainable, fit};
use excavo_nn::{Module, Result, Tensor, rng_from_seed};
use rand::RngExt;

fn random(shape: &[usize], rng: &mut excavo_nn::ChaCha8Rng) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()).unwrap()
}

fn seq2seq(horizon: usize, images: bool) -> Seq2SeqDynamics {
    Seq2SeqConfig::zhu_rocks(horizon, images).init(&mut rng_from_seed(1)).unwrap()
}

fn planner(reps: usize) -> Vec<f64> {
    let m = seq2seq(5, false);
    let mut rng = rng_from_seed(2);
    let frames = Frames {
        image_features: None,
        images: None,
        poses: random(&[7, 4], &mut rng),
        wrenches: random(&[7, 3], &mut rng),
    };
    let actions: Vec<usize> = (0..9).collect();
    // Prepared once per model, as a planner does; each decision encodes its history and
    // evaluates the whole tree.
    let mut inf = Seq2SeqInference::new(&m).unwrap();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            let ctx = inf.context(&m, &frames).unwrap();
            let tree = inf.evaluate_tree(&ctx, &actions, 5).unwrap();
            std::hint::black_box(&tree);
            t.elapsed().as_secs_f64()
        })
        .collect()
}

/// 300 trajectories x 60 frames; a window starts at every frame with at least k frames after it
/// (the history before the start is padded with the first frame, as the paper does).
struct Trajectories {
    images: Tensor,
    poses: Tensor,
    wrenches: Tensor,
    windows: Vec<(usize, usize)>,
    actions: Vec<usize>,
}

const T: usize = 60;

/// A frame's channels, rows and columns, read from the model's config (the zhu-rocks camera's),
/// so that the bench follows the camera.
fn frame_shape() -> [usize; 3] {
    let image = Seq2SeqConfig::zhu_rocks(7, true).frame.image.expect("the preset reads images");
    let [h, w] = image.image_shape();
    [image.in_channels, h, w]
}

impl Dataset<DynamicsTrainBatch> for Trajectories {
    fn len(&self) -> usize {
        self.windows.len()
    }

    fn batch(&self, idx: &[usize]) -> Result<DynamicsTrainBatch> {
        let [c, h, w] = frame_shape();
        let (l, k, px) = (7, 7, c * h * w);
        let b = idx.len();
        let (mut img, mut pose, mut wr, mut act, mut target) =
            (Vec::with_capacity(b * l * px), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &w in idx {
            let (traj, start) = self.windows[w];
            for t in 0..l {
                let frame = traj * T + (start + t).saturating_sub(l - 1);
                img.extend_from_slice(&self.images.data()[frame * px..(frame + 1) * px]);
                pose.extend_from_slice(self.poses.row(frame));
                wr.extend_from_slice(self.wrenches.row(frame));
            }
            for j in 0..k {
                let frame = traj * T + start + 1 + j;
                act.push(self.actions[frame]);
                target.extend_from_slice(self.poses.row(frame));
                target.extend_from_slice(self.wrenches.row(frame));
            }
        }
        Ok(DynamicsTrainBatch {
            input: DynamicsBatch {
                batch: b,
                frames: Frames {
                    image_features: None,
                    images: Some(Tensor::from_vec(&[b * l, c, h, w], img)?),
                    poses: Tensor::from_vec(&[b * l, 4], pose)?,
                    wrenches: Tensor::from_vec(&[b * l, 3], wr)?,
                },
                actions: act,
            },
            target: Tensor::from_vec(&[b * k, 7], target)?,
            weights: vec![10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 1.0],
        })
    }
}

fn train_epoch(reps: usize) -> Vec<f64> {
    let mut rng = rng_from_seed(3);
    let n = 300 * T;
    let [c, h, w] = frame_shape();
    let data = Trajectories {
        images: random(&[n, c, h, w], &mut rng),
        poses: random(&[n, 4], &mut rng),
        wrenches: random(&[n, 3], &mut rng),
        windows: (0..300).flat_map(|tr| (0..T - 7).map(move |s| (tr, s))).collect(),
        actions: (0..n).map(|_| rng.random_range(0..9)).collect(),
    };
    let config = FitConfig {
        epochs: 1,
        batch_size: 16,
        seed: 1,
        adam: AdamConfig::new(1e-4),
        lr_decay_gamma: 1.0,
        lr_decay_epochs: 1,
        clip_grad_norm: Some(1.0),
        patience: None,
    };
    (0..reps)
        .map(|_| {
            let mut m = seq2seq(7, true);
            let t = Instant::now();
            fit(&mut m, &data, None, &config, None, &mut |_| {}).unwrap();
            t.elapsed().as_secs_f64()
        })
        .collect()
}

fn actuator_step(reps: usize) -> Vec<f64> {
    let mut rng = rng_from_seed(4);
    let rows = 720_000;
    let batch =
        RegressionBatch { x: random(&[rows, 186], &mut rng), y: random(&[rows, 4], &mut rng) };
    let mut m = MlpConfig::relu(186, &[128, 128, 128], 4).init(&mut rng).unwrap();
    let mut adam = Adam::new(AdamConfig::new(1e-3));
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            m.zero_grad();
            m.train_batch(&batch).unwrap();
            adam.step(&mut m);
            t.elapsed().as_secs_f64()
        })
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scenario = args.get(1).cloned().unwrap_or_else(|| "planner".into());
    let opt = |name: &str, default: usize| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let threads = opt("--threads", 1);
    excavo_nn::set_num_threads(threads);
    let seconds = match scenario.as_str() {
        "planner" => planner(opt("--reps", 5)),
        "train-epoch" => train_epoch(opt("--reps", 1)),
        "actuator-step" => actuator_step(opt("--reps", 3)),
        other => {
            eprintln!("unknown scenario {other}");
            std::process::exit(2);
        }
    };
    let mut sorted = seconds.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    println!(
        "{{\"impl\":\"excavo\",\"scenario\":\"{scenario}\",\"threads\":{threads},\"seconds\":{seconds:?},\"median_s\":{median}}}"
    );
}
