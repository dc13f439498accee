//! The multi-threaded paths agree with the sequential ones: the image encoder and the
//! convolution split a batch into groups of images, one per thread.
//!
//! This file is its own test binary because the thread count is process-wide: no other test
//! runs while these change it.

use excavo_nn::layers::{Conv2d, Conv2dConfig, ImageEncoder, ImageEncoderConfig};
use excavo_nn::module::Module;
use excavo_nn::{Tensor, rng_from_seed, set_num_threads};
use rand::RngExt;

fn random(shape: &[usize], rng: &mut excavo_nn::ChaCha8Rng) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()).unwrap()
}

/// Every parameter gradient, in visiting order.
fn grads(m: &mut impl Module) -> Vec<f32> {
    let mut out = Vec::new();
    m.visit_params("", &mut |_, p| out.extend_from_slice(p.grad.data()));
    out
}

/// Gradients summed in another order: equal to within f32 rounding of the sums.
fn assert_close(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-5 + 1e-5 * x.abs().max(y.abs()), "{what}[{i}]: {x} vs {y}");
    }
}

/// From the same starting state: the eval-mode output, then two training passes (the second on
/// traces recycled from the first), each giving its output, image gradient and parameter
/// gradients.
fn encoder_passes(start: &ImageEncoder, x: &Tensor, dy: &Tensor) -> (Vec<f32>, Vec<[Vec<f32>; 3]>) {
    let mut enc = start.clone();
    let eval = enc.forward(x).unwrap().into_vec();
    let passes = (0..2)
        .map(|_| {
            enc.zero_grad();
            let (y, cache) = enc.forward_train(x).unwrap();
            let dx = enc.backward(&cache, dy);
            enc.recycle(cache);
            [y.into_vec(), dx.into_vec(), grads(&mut enc)]
        })
        .collect();
    (eval, passes)
}

fn conv_pass(conv: &mut Conv2d, x: &Tensor, dy: &Tensor) -> [Vec<f32>; 3] {
    conv.zero_grad();
    let y = conv.forward(x).unwrap();
    let dx = conv.backward(x, dy);
    [y.into_vec(), dx.into_vec(), grads(conv)]
}

#[test]
fn two_threads_give_the_sequential_results() {
    let mut rng = rng_from_seed(21);
    let cfg = ImageEncoderConfig {
        image_size: 24,
        image_width: None,
        in_channels: 3,
        convs: vec![
            Conv2dConfig { in_channels: 3, out_channels: 6, kernel: 5, stride: 2, padding: 2 },
            Conv2dConfig { in_channels: 6, out_channels: 8, kernel: 3, stride: 1, padding: 1 },
        ],
        feature_dim: 10,
    };
    let enc = cfg.init(&mut rng).unwrap();
    // An odd batch: the groups differ in size.
    let x = random(&[7, 3, 24, 24], &mut rng);
    let dy = random(&[7, 10], &mut rng);
    let mut conv =
        Conv2dConfig { in_channels: 3, out_channels: 4, kernel: 3, stride: 2, padding: 1 }
            .init(&mut rng);
    let dy_conv = random(&[7, 4, 12, 12], &mut rng);

    set_num_threads(1);
    let (e1, train1) = encoder_passes(&enc, &x, &dy);
    let [c1, cdx1, cg1] = conv_pass(&mut conv, &x, &dy_conv);
    set_num_threads(2);
    let (e2, train2) = encoder_passes(&enc, &x, &dy);
    let [c2, cdx2, cg2] = conv_pass(&mut conv, &x, &dy_conv);
    set_num_threads(1);
    // Images are independent: outputs and image gradients do not depend on the grouping.
    assert_eq!(e1, e2, "encoder eval output");
    for ([y1, dx1, g1], [y2, dx2, g2]) in train1.iter().zip(&train2) {
        assert_eq!(y1, y2, "encoder output");
        assert_eq!(dx1, dx2, "encoder image gradient");
        assert_close("encoder parameter gradients", g1, g2);
    }
    assert_eq!(c1, c2, "conv output");
    assert_eq!(cdx1, cdx2, "conv input gradient");
    assert_close("conv parameter gradients", &cg1, &cg2);
}
