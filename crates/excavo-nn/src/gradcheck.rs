//! Finite-difference checks of every backward pass (test only).
//!
//! The loss is `L = sum_i w_i y_i` with fixed random `w` (accumulated in f64), so `dL/dy = w`.
//! Parameters and inputs are perturbed by `h = 2e-3` (central differences) in f32. Justification
//! of the tolerance: the truncation error is O(h^2 |f'''|) ~ 1e-5 relative for these smooth
//! compositions, and f32 rounding of L (~1e-7 |L| per evaluation) divided by 2h gives an absolute
//! noise of about 1e-4 |L| / (|grad| scale); we accept an entry when
//! `|fd - an| <= 0.05 max(|fd|, |an|) + 5e-3 (1 + max |grad|)`. LeakyReLU and max-pooling have
//! kinks, and a perturbation that crosses one gives a meaningless difference. Such entries are
//! detected by differencing with `h` and `h/2` as well: where the two disagree the loss is not
//! smooth at that point, and the entry is skipped. At least half of the sampled entries of each
//! tensor must be smooth, and 95 % of the smooth ones must match (a wrong formula fails nearly all
//! of them).

use rand::RngExt;

use crate::layers::*;
use crate::models::*;
use crate::module::Module;
use crate::{ChaCha8Rng, Tensor, rng_from_seed};

const H: f32 = 2e-3;

fn random_tensor(shape: &[usize], rng: &mut ChaCha8Rng) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()).unwrap()
}

fn weighted_sum(y: &Tensor, w: &[f32]) -> f64 {
    y.data().iter().zip(w).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
}

fn accept(fd: f64, an: f64, scale: f64) -> bool {
    (fd - an).abs() <= 0.05 * fd.abs().max(an.abs()) + 5e-3 * (1.0 + scale)
}

/// Checks every parameter of `model`: `loss` evaluates L, `grad` zeroes and accumulates dL/dθ.
fn check_params<M: Module>(
    model: &mut M,
    loss: &dyn Fn(&mut M) -> f64,
    grad: &dyn Fn(&mut M),
    samples: usize,
) {
    check_params_where(model, &|_| true, loss, grad, samples);
}

/// [`check_params`] for the parameters whose names `checked` accepts.
fn check_params_where<M: Module>(
    model: &mut M,
    checked: &dyn Fn(&str) -> bool,
    loss: &dyn Fn(&mut M) -> f64,
    grad: &dyn Fn(&mut M),
    samples: usize,
) {
    grad(model);
    let mut analytic: Vec<(String, Vec<f32>)> = Vec::new();
    model
        .visit_params("", &mut |name, p| analytic.push((name.to_string(), p.grad.data().to_vec())));
    let mut rng = rng_from_seed(99);
    for (pi, (name, an)) in analytic.iter().enumerate() {
        if !checked(name) {
            continue;
        }
        let scale = an.iter().fold(0.0f32, |m, g| m.max(g.abs())) as f64;
        let picks: Vec<usize> =
            (0..samples.min(an.len())).map(|_| rng.random_range(0..an.len())).collect();
        let (mut ok, mut smooth) = (0, 0);
        for &i in &picks {
            let set = |m: &mut M, delta: f32| {
                let mut k = 0;
                m.visit_params_mut("", &mut |_, p| {
                    if k == pi {
                        p.value.data_mut()[i] += delta;
                    }
                    k += 1;
                });
            };
            let central = |m: &mut M, h: f32| {
                set(m, h);
                let plus = loss(m);
                set(m, -2.0 * h);
                let minus = loss(m);
                set(m, h);
                (plus - minus) / (2.0 * f64::from(h))
            };
            let fd = central(model, H);
            let fd_half = central(model, H / 2.0);
            if !accept(fd_half, fd, scale) {
                continue;
            }
            smooth += 1;
            if accept(fd, f64::from(an[i]), scale) {
                ok += 1;
            } else {
                eprintln!("{name}[{i}]: fd {fd:.6} vs analytic {:.6}", an[i]);
            }
        }
        assert!(
            smooth * 2 >= picks.len(),
            "{name}: only {smooth}/{} sampled entries are smooth",
            picks.len()
        );
        assert!(
            ok * 20 >= smooth * 19,
            "{name}: only {ok}/{smooth} smooth entries match finite differences"
        );
    }
}

/// Checks an input gradient: `loss(x)` evaluates L, `an` is the analytic dL/dx.
fn check_input(x: &Tensor, an: &Tensor, loss: &dyn Fn(&Tensor) -> f64, samples: usize) {
    let mut rng = rng_from_seed(98);
    let scale = an.data().iter().fold(0.0f32, |m, g| m.max(g.abs())) as f64;
    let mut ok = 0;
    for _ in 0..samples {
        let i = rng.random_range(0..x.numel());
        let mut xp = x.clone();
        xp.data_mut()[i] += H;
        let mut xm = x.clone();
        xm.data_mut()[i] -= H;
        let fd = (loss(&xp) - loss(&xm)) / (2.0 * f64::from(H));
        if accept(fd, f64::from(an.data()[i]), scale) {
            ok += 1;
        } else {
            eprintln!("input[{i}]: fd {fd:.6} vs analytic {:.6}", an.data()[i]);
        }
    }
    assert!(ok * 20 >= samples * 19, "input: only {ok}/{samples} entries match finite differences");
}

#[test]
fn linear() {
    let mut rng = rng_from_seed(1);
    let mut layer = LinearConfig::new(5, 3).init(&mut rng);
    let x = random_tensor(&[4, 5], &mut rng);
    let w: Vec<f32> = random_tensor(&[12], &mut rng).into_vec();
    let loss = |m: &mut Linear| weighted_sum(&m.forward(&x).unwrap(), &w);
    let grad = |m: &mut Linear| {
        m.zero_grad();
        m.backward(&x, &Tensor::from_vec(&[4, 3], w.clone()).unwrap());
    };
    check_params(&mut layer, &loss, &grad, 15);
    let dx = layer.backward(&x, &Tensor::from_vec(&[4, 3], w.clone()).unwrap());
    check_input(&x, &dx, &|x| weighted_sum(&layer.forward(x).unwrap(), &w), 20);
}

#[test]
fn activations() {
    let mut rng = rng_from_seed(2);
    for act in [
        Activation::Relu,
        Activation::LEAKY_RELU,
        // A negative slope: the derivative from the input's sign, as PyTorch's.
        Activation::LeakyRelu(-0.5),
        Activation::Tanh,
        Activation::Sigmoid,
        Activation::Identity,
    ] {
        // Inputs kept at least 0.05 away from the kink at 0.
        let x = Tensor::from_vec(
            &[30],
            (0..30)
                .map(|_| {
                    let v: f32 = rng.random_range(0.05..1.5);
                    if rng.random_bool(0.5) { v } else { -v }
                })
                .collect(),
        )
        .unwrap();
        let w = random_tensor(&[30], &mut rng).into_vec();
        let f = |x: &Tensor| {
            let mut y = x.clone();
            act.forward(y.data_mut());
            weighted_sum(&y, &w)
        };
        let mut y = x.clone();
        act.forward(y.data_mut());
        let mut d = Tensor::from_vec(&[30], w.clone()).unwrap();
        act.backward(Some(x.data()), y.data(), d.data_mut());
        check_input(&x, &d, &f, 30);
    }
}

#[test]
fn batch_norm_training_mode() {
    let mut rng = rng_from_seed(3);
    let mut bn = BatchNormConfig::new(4).init();
    // Non-trivial affine parameters.
    bn.weight.value = random_tensor(&[4], &mut rng);
    bn.bias.value = random_tensor(&[4], &mut rng);
    let x = random_tensor(&[6, 4], &mut rng);
    let w = random_tensor(&[24], &mut rng).into_vec();
    let loss = |m: &mut BatchNorm1d| weighted_sum(&m.forward_train(&x).unwrap().0, &w);
    let grad = |m: &mut BatchNorm1d| {
        m.zero_grad();
        let (_, c) = m.forward_train(&x).unwrap();
        m.backward(&c, &Tensor::from_vec(&[6, 4], w.clone()).unwrap());
    };
    check_params(&mut bn, &loss, &grad, 4);
    let (_, c) = bn.forward_train(&x).unwrap();
    let dx = bn.backward(&c, &Tensor::from_vec(&[6, 4], w.clone()).unwrap());
    let mut probe = bn.clone();
    check_input(&x, &dx, &|x| weighted_sum(&probe.clone().forward_train(x).unwrap().0, &w), 24);
    let _ = &mut probe;
}

#[test]
fn batch_norm_eval_mode() {
    let mut rng = rng_from_seed(4);
    let mut bn = BatchNormConfig::new(4).init();
    bn.weight.value = random_tensor(&[4], &mut rng);
    bn.bias.value = random_tensor(&[4], &mut rng);
    bn.running_mean = random_tensor(&[4], &mut rng);
    bn.running_var = Tensor::from_vec(&[4], vec![0.5, 1.5, 2.0, 0.8]).unwrap();
    let x = random_tensor(&[6, 4], &mut rng);
    let w = random_tensor(&[24], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[6, 4], w.clone()).unwrap();
    let loss = |m: &mut BatchNorm1d| weighted_sum(&m.forward(&x).unwrap(), &w);
    let grad = |m: &mut BatchNorm1d| {
        m.zero_grad();
        m.backward_eval(&x, &dy);
    };
    check_params(&mut bn, &loss, &grad, 4);
    let before = (bn.running_mean.clone(), bn.running_var.clone(), bn.num_batches_tracked);
    let dx = bn.backward_eval(&x, &dy);
    assert_eq!(before, (bn.running_mean.clone(), bn.running_var.clone(), bn.num_batches_tracked));
    check_input(&x, &dx, &|x| weighted_sum(&bn.forward(x).unwrap(), &w), 24);
}

#[test]
fn gru_sequence() {
    let mut rng = rng_from_seed(5);
    let mut gru = GruConfig { input: 3, hidden: 4 }.init(&mut rng);
    let x = random_tensor(&[2, 5, 3], &mut rng);
    let h0 = random_tensor(&[2, 4], &mut rng);
    let w_out = random_tensor(&[40], &mut rng).into_vec();
    let w_last = random_tensor(&[8], &mut rng).into_vec();
    let d_out = Tensor::from_vec(&[2, 5, 4], w_out.clone()).unwrap();
    let d_last = Tensor::from_vec(&[2, 4], w_last.clone()).unwrap();
    let value = |m: &Gru, x: &Tensor, h0: &Tensor| {
        let (out, last) = m.forward(x, Some(h0)).unwrap();
        weighted_sum(&out, &w_out) + weighted_sum(&last, &w_last)
    };
    let loss = |m: &mut Gru| value(m, &x, &h0);
    let grad = |m: &mut Gru| {
        m.zero_grad();
        let (_, cache) = m.forward_train(&x, Some(&h0)).unwrap();
        m.backward(&cache, &d_out, Some(&d_last)).unwrap();
    };
    check_params(&mut gru, &loss, &grad, 8);
    let (_, cache) = gru.forward_train(&x, Some(&h0)).unwrap();
    let (dx, dh0) = gru.backward(&cache, &d_out, Some(&d_last)).unwrap();
    check_input(&x, &dx, &|x| value(&gru, x, &h0), 20);
    check_input(&h0, &dh0, &|h| value(&gru, &x, h), 8);
}

#[test]
fn gru_cell() {
    let mut rng = rng_from_seed(4);
    let mut cell = GruCellConfig { input: 3, hidden: 4 }.init(&mut rng);
    let x = random_tensor(&[2, 3], &mut rng);
    let h = random_tensor(&[2, 4], &mut rng);
    let w = random_tensor(&[8], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[2, 4], w.clone()).unwrap();
    let loss = |m: &mut GruCell| weighted_sum(&m.forward(&x, &h).unwrap(), &w);
    let grad = |m: &mut GruCell| {
        m.zero_grad();
        let (_, c) = m.forward_train(&x, &h).unwrap();
        m.backward(&c, &dy);
    };
    check_params(&mut cell, &loss, &grad, 20);
    let (_, c) = cell.forward_train(&x, &h).unwrap();
    let (dx, dh) = cell.backward(&c, &dy);
    check_input(&x, &dx, &|x| weighted_sum(&cell.forward(x, &h).unwrap(), &w), 6);
    check_input(&h, &dh, &|h| weighted_sum(&cell.forward(&x, h).unwrap(), &w), 8);
}

#[test]
fn additive_attention() {
    let mut rng = rng_from_seed(5);
    let mut att = AdditiveAttentionConfig { enc_dim: 4, query_dim: 3, attn_dim: 5 }.init(&mut rng);
    let enc = random_tensor(&[2, 3, 4], &mut rng);
    let q = random_tensor(&[2, 3], &mut rng);
    let w = random_tensor(&[8], &mut rng).into_vec();
    let dctx = Tensor::from_vec(&[2, 4], w.clone()).unwrap();
    let loss = |m: &mut AdditiveAttention| weighted_sum(&m.forward(&enc, &q).unwrap().0, &w);
    let grad = |m: &mut AdditiveAttention| {
        m.zero_grad();
        let (_, c) = m.forward_train(&enc, &q).unwrap();
        m.backward(&c, &dctx);
    };
    check_params(&mut att, &loss, &grad, 15);
    let (_, c) = att.forward_train(&enc, &q).unwrap();
    let (de, dq) = att.backward(&c, &dctx);
    check_input(&enc, &de, &|e| weighted_sum(&att.forward(e, &q).unwrap().0, &w), 24);
    check_input(&q, &dq, &|q| weighted_sum(&att.forward(&enc, q).unwrap().0, &w), 6);
}

/// Checks a convolution's parameter and input gradients on a random `x_shape` input.
fn check_conv(cfg: Conv2dConfig, x_shape: &[usize], rng: &mut ChaCha8Rng) {
    let mut conv = cfg.init(rng);
    let x = random_tensor(x_shape, rng);
    let y = conv.forward(&x).unwrap();
    let w = random_tensor(&[y.numel()], rng).into_vec();
    let dy = Tensor::from_vec(y.shape(), w.clone()).unwrap();
    let loss = |m: &mut Conv2d| weighted_sum(&m.forward(&x).unwrap(), &w);
    let grad = |m: &mut Conv2d| {
        m.zero_grad();
        m.backward(&x, &dy);
    };
    check_params(&mut conv, &loss, &grad, 20);
    let dx = conv.backward(&x, &dy);
    check_input(&x, &dx, &|x| weighted_sum(&conv.forward(x).unwrap(), &w), 30);
}

/// Checks an image encoder's parameter and image gradients on `batch` random images.
fn check_image_encoder(cfg: &ImageEncoderConfig, batch: usize, rng: &mut ChaCha8Rng) {
    let mut enc = cfg.init(rng).unwrap();
    let [h, w] = cfg.image_shape();
    let img = random_tensor(&[batch, cfg.in_channels, h, w], rng);
    let w = random_tensor(&[batch * cfg.feature_dim], rng).into_vec();
    let dy = Tensor::from_vec(&[batch, cfg.feature_dim], w.clone()).unwrap();
    let loss = |m: &mut ImageEncoder| weighted_sum(&m.forward_train(&img).unwrap().0, &w);
    let grad = |m: &mut ImageEncoder| {
        m.zero_grad();
        let (_, c) = m.forward_train(&img).unwrap();
        m.backward(&c, &dy);
    };
    check_params(&mut enc, &loss, &grad, 20);
    let (_, c) = enc.forward_train(&img).unwrap();
    let dimg = enc.backward(&c, &dy);
    let loss = |x: &Tensor| weighted_sum(&enc.clone().forward_train(x).unwrap().0, &w);
    check_input(&img, &dimg, &loss, 30);
}

fn conv(
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> Conv2dConfig {
    Conv2dConfig { in_channels, out_channels, kernel, stride, padding }
}

#[test]
fn conv2d_and_image_encoder() {
    let mut rng = rng_from_seed(6);
    check_conv(conv(2, 3, 3, 2, 1), &[2, 2, 7, 7], &mut rng);
    let cfg = ImageEncoderConfig {
        image_size: 16,
        image_width: None,
        in_channels: 3,
        convs: vec![conv(3, 4, 5, 2, 2), conv(4, 4, 3, 1, 1)],
        feature_dim: 5,
    };
    check_image_encoder(&cfg, 3, &mut rng);
}

/// The unfolding's other paths: no padding, a stride without a special case, a non-square
/// input, and pooling of odd sizes (a row and a column in no window).
#[test]
fn conv2d_and_image_encoder_odd_shapes() {
    let mut rng = rng_from_seed(16);
    check_conv(conv(2, 3, 2, 3, 0), &[2, 2, 10, 8], &mut rng);
    let cfg = ImageEncoderConfig {
        image_size: 15,
        image_width: None,
        in_channels: 2,
        convs: vec![conv(2, 3, 3, 1, 0), conv(3, 3, 2, 1, 1)],
        feature_dim: 4,
    };
    check_image_encoder(&cfg, 3, &mut rng);
    // A wide image (the zhu-rocks camera's 2:1) with a fourth (height) channel.
    check_image_encoder(&cfg.clone().for_images(4, 8, 14), 2, &mut rng);
}

#[test]
fn mlp_with_batch_norm() {
    let mut rng = rng_from_seed(7);
    let cfg = MlpConfig {
        d_in: 4,
        hidden: vec![6, 5],
        d_out: 3,
        activation: Activation::Tanh,
        batch_norm: true,
    };
    let mut mlp = cfg.init(&mut rng).unwrap();
    let x = random_tensor(&[8, 4], &mut rng);
    let w = random_tensor(&[24], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[8, 3], w.clone()).unwrap();
    let loss = |m: &mut Mlp| weighted_sum(&m.forward_train(&x).unwrap().0, &w);
    let grad = |m: &mut Mlp| {
        m.zero_grad();
        let (_, c) = m.forward_train(&x).unwrap();
        m.backward(&c, &dy);
    };
    check_params(&mut mlp, &loss, &grad, 15);
}

/// A tiny multimodal batch: `b` windows, history `l`, horizon `k`, 8x8 images.
pub(crate) fn tiny_batch(
    b: usize,
    l: usize,
    k: usize,
    images: bool,
    rng: &mut ChaCha8Rng,
) -> DynamicsBatch {
    DynamicsBatch {
        batch: b,
        frames: Frames {
            image_features: None,
            images: images.then(|| random_tensor(&[b * l, 3, 8, 8], rng)),
            poses: random_tensor(&[b * l, POSE_DIM], rng),
            wrenches: random_tensor(&[b * l, WRENCH_DIM], rng),
        },
        actions: (0..b * k).map(|_| rng.random_range(0..N_ACTIONS)).collect(),
    }
}

pub(crate) fn tiny_frame(images: bool) -> FrameEncoderConfig {
    FrameEncoderConfig {
        image: images.then(|| ImageEncoderConfig {
            image_size: 8,
            image_width: None,
            in_channels: 3,
            convs: vec![Conv2dConfig {
                in_channels: 3,
                out_channels: 2,
                kernel: 3,
                stride: 1,
                padding: 1,
            }],
            feature_dim: 3,
        }),
        pose_feature: Some(3),
        wrench_feature: Some(2),
        latent: 4,
    }
}

#[test]
fn seq2seq_dynamics() {
    check_seq2seq(false, false, 8);
}

/// The residual pose decoder: each step's pose change moves every later pose, so the pose
/// head's gradient collects the later steps' (a reverse cumulative sum).
#[test]
fn seq2seq_dynamics_with_a_residual_pose() {
    check_seq2seq(true, false, 28);
}

/// The residual on each action's prior change: the prior is a constant, and the head's output
/// layer, zero at the start, is moved away from zero first so that every path is exercised.
#[test]
fn seq2seq_dynamics_with_a_residual_on_a_pose_prior() {
    check_seq2seq(true, true, 38);
}

fn check_seq2seq(residual_pose: bool, prior: bool, seed: u64) {
    let mut rng = rng_from_seed(seed);
    let cfg = Seq2SeqConfig {
        history: 3,
        horizon: 3,
        frame: tiny_frame(true),
        hidden: 5,
        action_feature: 3,
        attn_dim: 4,
        head_hidden: 4,
        residual_pose,
        pose_prior: prior.then(|| {
            (0..N_ACTIONS).map(|a| std::array::from_fn(|d| 0.1 * (a + d) as f32 - 0.3)).collect()
        }),
    };
    let mut model = cfg.init(&mut rng).unwrap();
    if prior {
        let w = random_tensor(model.pose_head.out.weight.value.shape(), &mut rng);
        model.pose_head.out.weight.value = w;
    }
    let batch = tiny_batch(4, 3, 3, true, &mut rng);
    let w = random_tensor(&[4 * 3 * STATE_DIM], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[12, STATE_DIM], w.clone()).unwrap();
    let loss = |m: &mut Seq2SeqDynamics| weighted_sum(&m.forward_train(&batch).unwrap().0, &w);
    let grad = |m: &mut Seq2SeqDynamics| {
        m.zero_grad();
        let (_, c) = m.forward_train(&batch).unwrap();
        m.backward(&c, &dy).unwrap();
    };
    check_params(&mut model, &loss, &grad, 12);
}

/// With the image encoder frozen, the other parameters' gradients still match finite
/// differences (the image part of the fused gradient is skipped, not handed to the pose FC),
/// and the encoder's own gradients are exactly zero.
#[test]
fn seq2seq_dynamics_with_a_frozen_image_encoder() {
    let mut rng = rng_from_seed(18);
    let cfg = Seq2SeqConfig {
        history: 2,
        horizon: 2,
        frame: tiny_frame(true),
        hidden: 5,
        action_feature: 3,
        attn_dim: 4,
        head_hidden: 4,
        residual_pose: false,
        pose_prior: None,
    };
    let mut model = cfg.init(&mut rng).unwrap();
    model.frame.image_frozen = true;
    let batch = tiny_batch(4, 2, 2, true, &mut rng);
    let w = random_tensor(&[4 * 2 * STATE_DIM], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[8, STATE_DIM], w.clone()).unwrap();
    let loss = |m: &mut Seq2SeqDynamics| weighted_sum(&m.forward_train(&batch).unwrap().0, &w);
    let grad = |m: &mut Seq2SeqDynamics| {
        m.zero_grad();
        let (_, c) = m.forward_train(&batch).unwrap();
        m.backward(&c, &dy).unwrap();
    };
    check_params_where(&mut model, &|name| !name.starts_with("frame.image."), &loss, &grad, 12);
    grad(&mut model);
    let mut image_grads = 0;
    model.visit_params("", &mut |name, p| {
        if name.starts_with("frame.image.") {
            image_grads += 1;
            assert!(p.grad.data().iter().all(|g| *g == 0.0), "{name} has a gradient");
        }
    });
    assert!(image_grads > 0);
}

#[test]
fn image_regressor() {
    // (Seed 19 puts a conv bias within the step of a pooling kink: fd and fd/2 agree there,
    // yet differ from the derivative on either side.)
    let mut rng = rng_from_seed(20);
    let cfg = ImageRegressorConfig { encoder: tiny_frame(true).image.unwrap(), outputs: 5 };
    let mut model = cfg.init(&mut rng).unwrap();
    let x = random_tensor(&[4, 3, 8, 8], &mut rng);
    let w = random_tensor(&[4 * 5], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[4, 5], w.clone()).unwrap();
    let loss = |m: &mut ImageRegressor| weighted_sum(&m.forward_train(&x).unwrap().0, &w);
    let grad = |m: &mut ImageRegressor| {
        m.zero_grad();
        let (_, c) = m.forward_train(&x).unwrap();
        m.backward(&c, &dy);
    };
    check_params(&mut model, &loss, &grad, 12);
}

#[test]
fn feed_forward_dynamics() {
    let mut rng = rng_from_seed(9);
    let cfg = FeedForwardConfig {
        history: 2,
        horizon: 2,
        frame: tiny_frame(false),
        action_feature: 3,
        width_unit: 8,
    };
    let mut model = cfg.init(&mut rng).unwrap();
    let batch = tiny_batch(5, 2, 2, false, &mut rng);
    let w = random_tensor(&[5 * 2 * STATE_DIM], &mut rng).into_vec();
    let dy = Tensor::from_vec(&[10, STATE_DIM], w.clone()).unwrap();
    let loss = |m: &mut FeedForwardDynamics| weighted_sum(&m.forward_train(&batch).unwrap().0, &w);
    let grad = |m: &mut FeedForwardDynamics| {
        m.zero_grad();
        let (_, c) = m.forward_train(&batch).unwrap();
        m.backward(&c, &dy).unwrap();
    };
    check_params(&mut model, &loss, &grad, 30);
}

#[test]
fn losses() {
    let mut rng = rng_from_seed(10);
    let p = random_tensor(&[4, 3], &mut rng);
    let t = random_tensor(&[4, 3], &mut rng);
    let weights = [10.0, 1.0, 2.0];
    let (_, g) = crate::loss::weighted_mse(&p, &t, &weights).unwrap();
    check_input(&p, &g, &|p| f64::from(crate::loss::weighted_mse(p, &t, &weights).unwrap().0), 12);
    let (_, g) = crate::loss::huber(&p, &t, 0.5).unwrap();
    check_input(&p, &g, &|p| f64::from(crate::loss::huber(p, &t, 0.5).unwrap().0), 12);
    let y = Tensor::from_vec(&[4, 3], t.data().iter().map(|v| (v.abs() * 3.0).fract()).collect())
        .unwrap();
    let (_, g) = crate::loss::bce_with_logits(&p, &y).unwrap();
    check_input(&p, &g, &|p| f64::from(crate::loss::bce_with_logits(p, &y).unwrap().0), 12);
}

#[test]
fn mlp_param_jvp_matches_differences_and_backward() {
    // Tanh, and LeakyReLU with a negative slope, whose backward needs the pre-activations.
    for (seed, activation) in [(17, Activation::Tanh), (18, Activation::LeakyRelu(-0.5))] {
        check_mlp_jvp(seed, activation);
    }
}

fn check_mlp_jvp(seed: u64, activation: Activation) {
    let mut rng = rng_from_seed(seed);
    let mut mlp =
        MlpConfig { activation, ..MlpConfig::relu(3, &[8, 8], 2) }.init(&mut rng).unwrap();
    let x = random_tensor(&[5, 3], &mut rng);
    let n = mlp.num_params();
    let dir: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let (y, dy) = mlp.param_jvp(&x, &dir).unwrap();
    assert_eq!(y, mlp.forward(&x).unwrap());
    let shifted = |m: &Mlp, h: f32| {
        let mut m = m.clone();
        let mut k = 0;
        m.visit_params_mut("", &mut |_, p| {
            for v in p.value.data_mut() {
                *v += h * dir[k];
                k += 1;
            }
        });
        m.forward(&x).unwrap()
    };
    let (plus, minus) = (shifted(&mlp, H), shifted(&mlp, -H));
    for i in 0..dy.numel() {
        let fd = f64::from(plus.data()[i] - minus.data()[i]) / (2.0 * f64::from(H));
        assert!(
            accept(fd, f64::from(dy.data()[i]), 1.0),
            "{activation:?} entry {i}: fd {fd} jvp {}",
            dy.data()[i]
        );
    }
    // Adjoint identity <w, J d> = <J^T w, d>.
    let w = random_tensor(y.shape(), &mut rng);
    let (_, cache) = mlp.forward_train(&x).unwrap();
    assert_eq!(mlp.param_jvp_cached(&cache, &dir).unwrap(), dy);
    mlp.zero_grad();
    mlp.backward(&cache, &w);
    let mut jt_w = Vec::new();
    mlp.visit_params("", &mut |_, p| jt_w.extend_from_slice(p.grad.data()));
    let lhs = weighted_sum(&dy, w.data());
    let rhs: f64 = jt_w.iter().zip(&dir).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum();
    assert!((lhs - rhs).abs() < 1e-4 * (1.0 + lhs.abs()), "{activation:?}: {lhs} vs {rhs}");
    // The buffered training step gives the same gradients as forward_train + backward.
    mlp.zero_grad();
    mlp.train_step(&x, &mut |_| Ok((0.0, w.clone()))).unwrap();
    let mut stepped = Vec::new();
    mlp.visit_params("", &mut |_, p| stepped.extend_from_slice(p.grad.data()));
    assert_eq!(stepped, jt_w, "{activation:?}: train_step against backward");
    let bad = mlp.param_jvp(&x, &dir[1..]);
    assert!(matches!(bad, Err(crate::Error::Shape { .. })));
}
