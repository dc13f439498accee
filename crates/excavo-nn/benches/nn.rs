//! Criterion benches of excavo-nn's hot paths (the side-by-side comparison with PyTorch at the
//! issue's full shapes is `cargo xtask bench nn`).

use criterion::{Criterion, criterion_group, criterion_main};
use excavo_nn::infer::Seq2SeqInference;
use excavo_nn::layers::{ImageEncoderConfig, MlpConfig};
use excavo_nn::models::*;
use excavo_nn::optim::{Adam, AdamConfig};
use excavo_nn::train::{RegressionBatch, Trainable};
use excavo_nn::{Module, Tensor, rng_from_seed};
use rand::RngExt;

fn random(shape: &[usize], rng: &mut excavo_nn::ChaCha8Rng) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()).unwrap()
}

fn planner(c: &mut Criterion) {
    let cfg = Seq2SeqConfig::zhu_rocks(5, false);
    let mut rng = rng_from_seed(1);
    let m = cfg.init(&mut rng).unwrap();
    let frames = Frames {
        image_features: None,
        images: None,
        poses: random(&[7, 4], &mut rng),
        wrenches: random(&[7, 3], &mut rng),
    };
    let mut inf = Seq2SeqInference::new(&m).unwrap();
    let actions: Vec<usize> = (0..9).collect();
    let mut group = c.benchmark_group("planner");
    group.sample_size(10);
    for depth in [3usize, 5] {
        group.bench_function(format!("brute_force_tree_k{depth}"), |b| {
            b.iter(|| {
                let ctx = inf.context(&m, &frames).unwrap();
                std::hint::black_box(inf.evaluate_tree(&ctx, &actions, depth).unwrap())
            })
        });
    }
    let seqs: Vec<usize> = (0..2000 * 7).map(|_| rng.random_range(0..9)).collect();
    group.bench_function("random_shooting_2000x7", |b| {
        b.iter(|| {
            let ctx = inf.context(&m, &frames).unwrap();
            std::hint::black_box(inf.evaluate_sequences(&ctx, &seqs, 7).unwrap())
        })
    });
    group.finish();
}

fn actuator_mlp(c: &mut Criterion) {
    let mut rng = rng_from_seed(2);
    let rows = 20_000;
    let batch =
        RegressionBatch { x: random(&[rows, 186], &mut rng), y: random(&[rows, 4], &mut rng) };
    let mut m = MlpConfig::relu(186, &[128, 128, 128], 4).init(&mut rng).unwrap();
    let mut adam = Adam::new(AdamConfig::new(1e-3));
    c.bench_function("actuator_mlp_adam_step_20k_rows", |b| {
        b.iter(|| {
            m.zero_grad();
            let loss = m.train_batch(&batch).unwrap();
            adam.step(&mut m);
            std::hint::black_box(loss)
        })
    });
}

/// One training step of the image encoder on a seq2seq batch's frames (16 windows x l = 7, 64x64
/// RGB): most of a zhu-rocks training epoch.
fn image_encoder(c: &mut Criterion) {
    let mut rng = rng_from_seed(3);
    let mut enc = ImageEncoderConfig::small(64, 64).init(&mut rng).unwrap();
    let x = random(&[112, 3, 64, 64], &mut rng);
    let dy = random(&[112, 64], &mut rng);
    let mut group = c.benchmark_group("image_encoder");
    group.sample_size(20);
    for threads in [1usize, 2] {
        group.bench_function(format!("train_step_112x64x64_threads{threads}"), |b| {
            excavo_nn::set_num_threads(threads);
            b.iter(|| {
                let (y, cache) = enc.forward_train(&x).unwrap();
                enc.backward_params(&cache, &dy);
                enc.recycle(cache);
                std::hint::black_box(y)
            })
        });
    }
    excavo_nn::set_num_threads(1);
    group.finish();
}

criterion_group!(benches, planner, actuator_mlp, image_encoder);
criterion_main!(benches);
