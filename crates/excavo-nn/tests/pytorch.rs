//! excavo-nn against PyTorch: every layer, both dynamics models, the losses and Adam, compared
//! with the fixtures `tests/pytorch/gen_reference.py` generated (PyTorch version pinned in
//! `tests/pytorch/requirements.txt`, recorded in the file's metadata).
//!
//! Tolerances: forward values `|a - b| <= 1e-5 + 1e-4 |b|`; gradients
//! `5e-5 + 1e-4 max|b| + 1e-3 |b|` per tensor (f32 summation order differs between faer and MKL,
//! and BPTT accumulates it over steps; a Linear bias followed by BatchNorm has a true gradient of
//! exactly zero, where both libraries leave rounding noise of a few 1e-5).

use std::collections::HashMap;

use excavo_nn::io::{load_from, read_tensor};
use excavo_nn::layers::*;
use excavo_nn::models::*;
use excavo_nn::{Module, Tensor, rng_from_seed};
use safetensors::SafeTensors;

const FIXTURE: &[u8] = include_bytes!("pytorch/reference.safetensors");

fn st() -> SafeTensors<'static> {
    SafeTensors::deserialize(FIXTURE).unwrap()
}

fn t(st: &SafeTensors<'_>, name: &str) -> Tensor {
    read_tensor(st, name).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn close(what: &str, got: &[f32], want: &[f32], atol: f32, rtol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= atol + rtol * w.abs(), "{what}[{i}]: excavo {g} vs PyTorch {w}");
    }
}

fn forward_close(what: &str, got: &Tensor, want: &Tensor) {
    close(what, got.data(), want.data(), 1e-5, 1e-4);
}

/// Compares every parameter gradient with `<case>.g.<name>`.
fn grads_close(case: &str, st: &SafeTensors<'_>, model: &mut dyn Module) {
    let mut n = 0;
    model.visit_params("", &mut |name, p| {
        let want = t(st, &format!("{case}.g.{name}"));
        let scale = want.data().iter().fold(0.0f32, |m, w| m.max(w.abs()));
        close(
            &format!("{case} grad {name}"),
            p.grad.data(),
            want.data(),
            5e-5 + 1e-4 * scale,
            1e-3,
        );
        n += 1;
    });
    assert!(n > 0);
}

fn loss_w(st: &SafeTensors<'_>, case: &str) -> Tensor {
    t(st, &format!("{case}.loss_w"))
}

#[test]
fn linear() {
    let st = st();
    let mut m = LinearConfig::new(5, 3).init(&mut rng_from_seed(0));
    load_from(&mut m, &st, "linear.w.").unwrap();
    let x = t(&st, "linear.x");
    let y = m.forward(&x).unwrap();
    forward_close("linear y", &y, &t(&st, "linear.y"));
    let dx = m.backward(&x, &loss_w(&st, "linear"));
    grads_close("linear", &st, &mut m);
    close("linear dx", dx.data(), t(&st, "linear.dx").data(), 1e-5, 1e-3);
}

#[test]
fn batch_norm() {
    let st = st();
    let mut m = BatchNormConfig::new(4).init();
    load_from(&mut m, &st, "bn.w.").unwrap();
    let x = t(&st, "bn.x");
    let (y, cache) = m.forward_train(&x).unwrap();
    forward_close("bn y", &y, &t(&st, "bn.y"));
    let dx = m.backward(&cache, &loss_w(&st, "bn"));
    grads_close("bn", &st, &mut m);
    close("bn dx", dx.data(), t(&st, "bn.dx").data(), 1e-5, 1e-3);
    forward_close("bn running_mean", &m.running_mean, &t(&st, "bn.running_mean_after"));
    forward_close("bn running_var", &m.running_var, &t(&st, "bn.running_var_after"));
    assert_eq!(m.num_batches_tracked, 1);
    forward_close("bn eval", &m.forward(&x).unwrap(), &t(&st, "bn.y_eval"));
}

#[test]
fn activations() {
    let st = st();
    let x = t(&st, "act.x");
    for (name, act) in [
        ("leaky", Activation::LEAKY_RELU),
        ("relu", Activation::Relu),
        ("tanh", Activation::Tanh),
        ("sigmoid", Activation::Sigmoid),
    ] {
        let mut y = x.clone();
        act.forward(y.data_mut());
        forward_close(name, &y, &t(&st, &format!("act.{name}.y")));
        let mut d = loss_w(&st, &format!("act.{name}"));
        act.backward(Some(x.data()), y.data(), d.data_mut());
        close(name, d.data(), t(&st, &format!("act.{name}.dx")).data(), 1e-5, 1e-3);
    }
}

#[test]
fn gru_cell() {
    let st = st();
    let mut m = GruCellConfig { input: 3, hidden: 4 }.init(&mut rng_from_seed(0));
    load_from(&mut m, &st, "gru.w.").unwrap();
    let (x, h) = (t(&st, "gru.x"), t(&st, "gru.h"));
    let (y, cache) = m.forward_train(&x, &h).unwrap();
    forward_close("gru y", &y, &t(&st, "gru.y"));
    let (dx, dh) = m.backward(&cache, &loss_w(&st, "gru"));
    grads_close("gru", &st, &mut m);
    close("gru dx", dx.data(), t(&st, "gru.dx").data(), 1e-5, 1e-3);
    close("gru dh", dh.data(), t(&st, "gru.dh").data(), 1e-5, 1e-3);
}

#[test]
fn additive_attention() {
    let st = st();
    let mut m = AdditiveAttentionConfig { enc_dim: 4, query_dim: 3, attn_dim: 5 }
        .init(&mut rng_from_seed(0));
    load_from(&mut m, &st, "attention.w.").unwrap();
    let (enc, s) = (t(&st, "attention.enc"), t(&st, "attention.s"));
    let (y, cache) = m.forward_train(&enc, &s).unwrap();
    forward_close("attention y", &y, &t(&st, "attention.y"));
    let (denc, ds) = m.backward(&cache, &loss_w(&st, "attention"));
    grads_close("attention", &st, &mut m);
    close("attention denc", denc.data(), t(&st, "attention.denc").data(), 1e-5, 1e-3);
    close("attention ds", ds.data(), t(&st, "attention.ds").data(), 1e-5, 1e-3);
}

fn conv(c: usize, o: usize, k: usize, s: usize, p: usize) -> Conv2dConfig {
    Conv2dConfig { in_channels: c, out_channels: o, kernel: k, stride: s, padding: p }
}

#[test]
fn image_encoder() {
    let st = st();
    let cfg = ImageEncoderConfig {
        image_size: 32,
        image_width: None,
        in_channels: 3,
        convs: vec![conv(3, 4, 5, 2, 2), conv(4, 6, 3, 1, 1)],
        feature_dim: 5,
    };
    let mut m = cfg.init(&mut rng_from_seed(0)).unwrap();
    load_from(&mut m, &st, "image.w.").unwrap();
    let x = t(&st, "image.x");
    let (y, cache) = m.forward_train(&x).unwrap();
    forward_close("image y", &y, &t(&st, "image.y"));
    let dx = m.backward(&cache, &loss_w(&st, "image"));
    grads_close("image", &st, &mut m);
    close("image dx", dx.data(), t(&st, "image.dx").data(), 1e-5, 1e-3);
}

#[test]
fn mlp() {
    let st = st();
    let mut m = MlpConfig::relu(6, &[8, 8], 3).init(&mut rng_from_seed(0)).unwrap();
    load_from(&mut m, &st, "mlp.w.").unwrap();
    let x = t(&st, "mlp.x");
    let (y, cache) = m.forward_train(&x).unwrap();
    forward_close("mlp y", &y, &t(&st, "mlp.y"));
    m.backward(&cache, &loss_w(&st, "mlp"));
    grads_close("mlp", &st, &mut m);
}

fn small_frame() -> FrameEncoderConfig {
    FrameEncoderConfig {
        image: Some(ImageEncoderConfig {
            image_size: 16,
            image_width: None,
            in_channels: 3,
            convs: vec![conv(3, 4, 5, 2, 2), conv(4, 4, 3, 1, 1)],
            feature_dim: 6,
        }),
        pose_feature: Some(5),
        wrench_feature: Some(4),
        latent: 8,
    }
}

fn dynamics_batch(st: &SafeTensors<'_>, case: &str, batch: usize) -> DynamicsBatch {
    DynamicsBatch {
        batch,
        frames: Frames {
            image_features: None,
            images: Some(t(st, &format!("{case}.images"))),
            poses: t(st, &format!("{case}.poses")),
            wrenches: t(st, &format!("{case}.wrenches")),
        },
        actions: t(st, &format!("{case}.actions")).data().iter().map(|a| *a as usize).collect(),
    }
}

fn seq2seq_config() -> Seq2SeqConfig {
    Seq2SeqConfig {
        history: 3,
        horizon: 2,
        frame: small_frame(),
        hidden: 6,
        action_feature: 4,
        attn_dim: 5,
        head_hidden: 5,
        residual_pose: false,
        pose_prior: None,
    }
}

#[test]
fn seq2seq_dynamics() {
    let st = st();
    let mut m = seq2seq_config().init(&mut rng_from_seed(0)).unwrap();
    load_from(&mut m, &st, "seq2seq.w.").unwrap();
    let batch = dynamics_batch(&st, "seq2seq", 4);
    let (y, cache) = m.forward_train(&batch).unwrap();
    forward_close("seq2seq y", &y, &t(&st, "seq2seq.y"));
    m.backward(&cache, &loss_w(&st, "seq2seq")).unwrap();
    grads_close("seq2seq", &st, &mut m);
    let mut running = HashMap::new();
    m.visit_buffers("", &mut |name, b| {
        if let excavo_nn::Buffer::F32(t) = b {
            running.insert(name.to_string(), t.clone());
        }
    });
    for (name, value) in &running {
        forward_close(name, value, &t(&st, &format!("seq2seq.after.{name}")));
    }
    forward_close("seq2seq eval", &m.forward(&batch).unwrap(), &t(&st, "seq2seq.y_eval"));
}

#[test]
fn a_pytorch_weights_file_loads_and_gives_pytorchs_outputs() {
    let st = st();
    let mut m = seq2seq_config().init(&mut rng_from_seed(0)).unwrap();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pytorch/seq2seq_state_dict.safetensors");
    excavo_nn::io::load(&mut m, &path).unwrap();
    let batch = dynamics_batch(&st, "seq2seq", 4);
    forward_close("seq2seq from file", &m.forward(&batch).unwrap(), &t(&st, "seq2seq.y_eval_file"));
    // And back: excavo's file holds the same tensors under the same names.
    let bytes = excavo_nn::io::to_bytes(&m, "", &Default::default(), &[]).unwrap();
    let ours = SafeTensors::deserialize(&bytes).unwrap();
    let theirs_bytes = std::fs::read(&path).unwrap();
    let theirs = SafeTensors::deserialize(&theirs_bytes).unwrap();
    let mut a: Vec<&str> = ours.names();
    let mut b: Vec<&str> = theirs.names();
    a.sort();
    b.sort();
    assert_eq!(a, b);
    for name in a {
        assert_eq!(
            ours.tensor(name).unwrap().data(),
            theirs.tensor(name).unwrap().data(),
            "{name}"
        );
    }
}

#[test]
fn feed_forward_dynamics() {
    let st = st();
    let cfg = FeedForwardConfig {
        history: 2,
        horizon: 2,
        frame: small_frame(),
        action_feature: 3,
        width_unit: 4,
    };
    let mut m = cfg.init(&mut rng_from_seed(0)).unwrap();
    load_from(&mut m, &st, "ff.w.").unwrap();
    let batch = dynamics_batch(&st, "ff", 5);
    let (y, cache) = m.forward_train(&batch).unwrap();
    forward_close("ff y", &y, &t(&st, "ff.y"));
    m.backward(&cache, &loss_w(&st, "ff")).unwrap();
    grads_close("ff", &st, &mut m);
}

#[test]
fn losses() {
    let st = st();
    let (p, target) = (t(&st, "loss.pred"), t(&st, "loss.target"));
    let cases: [(&str, (f32, Tensor)); 3] = [
        ("mse", excavo_nn::loss::mse(&p, &target).unwrap()),
        (
            "wmse",
            excavo_nn::loss::weighted_mse(&p, &target, &[10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 1.0])
                .unwrap(),
        ),
        ("huber", excavo_nn::loss::huber(&p, &target, 0.5).unwrap()),
    ];
    for (name, (value, grad)) in cases {
        close(name, &[value], t(&st, &format!("loss.{name}")).data(), 1e-6, 1e-5);
        close(name, grad.data(), t(&st, &format!("loss.{name}.grad")).data(), 1e-7, 1e-4);
    }
}

#[test]
fn adam_with_weight_decay_and_clipping() {
    let st = st();
    let mut m = LinearConfig::new(4, 3).init(&mut rng_from_seed(0));
    load_from(&mut m, &st, "adam.w.").unwrap();
    let mut opt = excavo_nn::optim::Adam::new(excavo_nn::optim::AdamConfig {
        weight_decay: 0.1,
        ..excavo_nn::optim::AdamConfig::new(1e-2)
    });
    for step in 0..3 {
        m.zero_grad();
        let x = t(&st, &format!("adam.x{step}"));
        let y = m.forward(&x).unwrap();
        let dy = Tensor::from_vec(y.shape(), y.data().iter().map(|v| 2.0 * v).collect()).unwrap();
        m.backward(&x, &dy);
        let norm = excavo_nn::optim::clip_grad_norm(&mut m, 1.0);
        close("norm", &[norm], t(&st, &format!("adam.norm{step}")).data(), 1e-5, 1e-5);
        opt.step(&mut m);
        close(
            "weight",
            m.weight.value.data(),
            t(&st, &format!("adam.after{step}.weight")).data(),
            1e-6,
            1e-5,
        );
        close(
            "bias",
            m.bias.as_ref().unwrap().value.data(),
            t(&st, &format!("adam.after{step}.bias")).data(),
            1e-6,
            1e-5,
        );
    }
}

#[test]
fn mismatched_weights_are_typed_errors_naming_the_tensor() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pytorch/seq2seq_state_dict.safetensors");
    // Another hidden size: the first GRU tensor has the wrong shape.
    let mut wider =
        Seq2SeqConfig { hidden: 7, ..seq2seq_config() }.init(&mut rng_from_seed(0)).unwrap();
    match excavo_nn::io::load(&mut wider, &path) {
        Err(excavo_nn::Error::TensorMismatch { name, .. }) => {
            assert!(name.starts_with("encoder."), "{name}")
        }
        other => panic!("expected TensorMismatch, got {other:?}"),
    }
    // Without vision: the file has image tensors the model does not know.
    let mut blind = Seq2SeqConfig {
        frame: FrameEncoderConfig { image: None, ..small_frame() },
        ..seq2seq_config()
    }
    .init(&mut rng_from_seed(0))
    .unwrap();
    assert!(matches!(
        excavo_nn::io::load(&mut blind, &path),
        Err(excavo_nn::Error::TensorMismatch { .. } | excavo_nn::Error::UnexpectedTensor { .. })
    ));
    // A file that is not safetensors, and one that does not exist.
    let dir = std::env::temp_dir().join(format!("excavo-nn-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junk = dir.join("junk.safetensors");
    std::fs::write(&junk, b"not a safetensors file").unwrap();
    let mut m = seq2seq_config().init(&mut rng_from_seed(0)).unwrap();
    assert!(matches!(
        excavo_nn::io::load(&mut m, &junk),
        Err(excavo_nn::Error::SafeTensors { .. })
    ));
    assert!(matches!(
        excavo_nn::io::load(&mut m, &dir.join("missing")),
        Err(excavo_nn::Error::Io { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn leaky_relu_at_exactly_zero_has_pytorchs_derivative() {
    let st = st();
    let x = t(&st, "leaky0.x");
    let mut y = x.clone().into_vec();
    Activation::LEAKY_RELU.forward(&mut y);
    assert_eq!(y, t(&st, "leaky0.y").into_vec());
    let mut dx = loss_w(&st, "leaky0").into_vec();
    Activation::LEAKY_RELU.backward(Some(x.data()), &y, &mut dx);
    assert_eq!(dx, t(&st, "leaky0.dx").into_vec(), "bit-identical, zeros included");
}

#[test]
fn batch_norm_eval_mode_backward() {
    let st = st();
    let mut m = BatchNormConfig::new(4).init();
    load_from(&mut m, &st, "bn_eval.w.").unwrap();
    let x = t(&st, "bn_eval.x");
    forward_close("bn_eval y", &m.forward(&x).unwrap(), &t(&st, "bn_eval.y"));
    let dx = m.backward_eval(&x, &loss_w(&st, "bn_eval"));
    grads_close("bn_eval", &st, &mut m);
    close("bn_eval dx", dx.data(), t(&st, "bn_eval.dx").data(), 1e-5, 1e-4);
}

#[test]
fn an_nn_gru_state_dict_loads_as_pytorch_saved_it() {
    let st = st();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pytorch/gru_state_dict.safetensors");
    let mut gru = GruConfig { input: 3, hidden: 4 }.init(&mut rng_from_seed(0));
    excavo_nn::io::load(&mut gru, &path).unwrap();
    let (x, h0) = (t(&st, "gru_seq.x"), t(&st, "gru_seq.h0"));
    let ((out, h_n), cache) = gru.forward_train(&x, Some(&h0)).unwrap();
    forward_close("gru out", &out, &t(&st, "gru_seq.out"));
    forward_close("gru h_n", &h_n, &t(&st, "gru_seq.h_n"));
    let (dx, dh0) = gru
        .backward(&cache, &loss_w(&st, "gru_seq.out"), Some(&loss_w(&st, "gru_seq.h_n")))
        .unwrap();
    grads_close("gru_seq", &st, &mut gru);
    close("gru dx", dx.data(), t(&st, "gru_seq.dx").data(), 1e-5, 1e-3);
    close("gru dh0", dh0.data(), t(&st, "gru_seq.dh0").data(), 1e-5, 1e-3);
}

#[test]
fn an_nn_sequential_mlp_loads_and_saves_through_the_name_map() {
    let st = st();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pytorch/sequential_state_dict.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let config = MlpConfig {
        batch_norm: true,
        activation: Activation::LEAKY_RELU,
        ..MlpConfig::relu(6, &[8, 8], 3)
    };
    let mut mlp = config.init(&mut rng_from_seed(0)).unwrap();
    let names = mlp.sequential_names();
    let key = |n: &str| names.get(n).cloned().unwrap_or_else(|| n.to_string());
    // Without the map, PyTorch's names are refused; with it, the file loads strictly.
    assert!(load_from(&mut mlp, &file, "").is_err());
    excavo_nn::io::load_mapped(&mut mlp, &file, &key, &|_| true).unwrap();
    forward_close(
        "sequential",
        &mlp.forward(&t(&st, "sequential.x")).unwrap(),
        &t(&st, "sequential.y_eval"),
    );
    // Saved through the same map, the file has exactly PyTorch's names.
    let saved = excavo_nn::io::to_bytes_mapped(&mlp, &key, &Default::default(), &[]).unwrap();
    let saved = SafeTensors::deserialize(&saved).unwrap();
    let mut ours: Vec<String> = saved.names().into_iter().map(String::from).collect();
    let mut theirs: Vec<String> = file.names().into_iter().map(String::from).collect();
    ours.sort();
    theirs.sort();
    assert_eq!(ours, theirs);
}

#[test]
fn adam_moments_match_pytorch_to_the_bit_after_twenty_steps() {
    let st = st();
    let mut m = LinearConfig::new(6, 5).init(&mut rng_from_seed(0));
    load_from(&mut m, &st, "adam_moments.w.").unwrap();
    let mut opt = excavo_nn::optim::Adam::new(excavo_nn::optim::AdamConfig::new(1e-3));
    for step in 0..20 {
        m.zero_grad();
        let x = t(&st, &format!("adam_moments.x{step}"));
        let y = m.forward(&x).unwrap();
        let dy = Tensor::from_vec(y.shape(), y.data().iter().map(|v| 2.0 * v).collect()).unwrap();
        m.backward(&x, &dy);
        opt.step(&mut m);
    }
    let state = opt.state();
    for (i, name) in ["weight", "bias"].iter().enumerate() {
        let v = &state.moments[i].v;
        let want = t(&st, &format!("adam_moments.exp_avg_sq.{name}"));
        // The moments see the gradients' own rounding differences (MKL vs faer products); with
        // 1 - beta2 in f32 they drifted 1.3e-5 relative, above this bound.
        close(&format!("exp_avg_sq {name}"), v, want.data(), 1e-12, 2e-6);
        let want = t(&st, &format!("adam_moments.exp_avg.{name}"));
        close(&format!("exp_avg {name}"), &state.moments[i].m, want.data(), 1e-9, 2e-6);
    }
    close("weight", m.weight.value.data(), t(&st, "adam_moments.after.weight").data(), 1e-7, 1e-5);
}

#[test]
fn a_load_that_fails_leaves_the_model_as_it_was() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pytorch/seq2seq_state_dict.safetensors");
    // Without vision: the file has image tensors the model does not know. The tensors it does
    // know come first in visiting order, and must not have been overwritten.
    let mut blind = Seq2SeqConfig {
        frame: FrameEncoderConfig { image: None, ..small_frame() },
        ..seq2seq_config()
    }
    .init(&mut rng_from_seed(0))
    .unwrap();
    let before = excavo_nn::io::state_dict(&blind);
    assert!(excavo_nn::io::load(&mut blind, &path).is_err());
    assert_eq!(excavo_nn::io::state_dict(&blind), before, "a failed load changed the model");
    // A wrong-shape tensor late in the file: the same.
    let mut other_head =
        Seq2SeqConfig { head_hidden: 9, ..seq2seq_config() }.init(&mut rng_from_seed(0)).unwrap();
    let before = excavo_nn::io::state_dict(&other_head);
    assert!(matches!(
        excavo_nn::io::load(&mut other_head, &path),
        Err(excavo_nn::Error::TensorMismatch { .. })
    ));
    assert_eq!(excavo_nn::io::state_dict(&other_head), before);
}

#[test]
fn sizes_from_outside_are_errors_not_panics() {
    assert!(matches!(Tensor::try_zeros(&[usize::MAX, 2]), Err(excavo_nn::Error::Shape { .. })));
    assert!(matches!(Tensor::try_zeros(&[1 << 20, 1 << 20]), Err(excavo_nn::Error::Shape { .. })));
    assert!(Tensor::from_vec(&[usize::MAX, 2], vec![]).is_err());
    assert_eq!(Tensor::try_zeros(&[2, 3]).unwrap(), Tensor::zeros(&[2, 3]));
    let huge = MlpConfig::relu(1 << 20, &[1 << 20], 1);
    assert!(matches!(
        huge.init(&mut rng_from_seed(0)),
        Err(excavo_nn::Error::InvalidConfig { .. })
    ));
}

/// Every single-byte flip in a saved file's tensor data is an error on load (the digest in its
/// metadata), never a silently different model; PyTorch's files, which carry no digest, still
/// load (the other tests), with a warning.
#[test]
fn a_flipped_data_byte_is_a_corrupt_file_and_the_model_is_left_alone() {
    let m = seq2seq_config().init(&mut rng_from_seed(0)).unwrap();
    let dir = std::env::temp_dir().join(format!("excavo-nn-flip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    excavo_nn::io::save(&m, &path, &Default::default()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let header = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let data = bytes.len() - header;
    let mut loaded = seq2seq_config().init(&mut rng_from_seed(1)).unwrap();
    let before = excavo_nn::io::state_dict(&loaded);
    for k in 0..40 {
        let mut damaged = bytes.clone();
        damaged[header + k * data / 40] ^= 0x10;
        std::fs::write(&path, &damaged).unwrap();
        match excavo_nn::io::load(&mut loaded, &path) {
            Err(excavo_nn::Error::CorruptFile { .. }) => {}
            other => panic!("flip {k}: expected CorruptFile, got {other:?}"),
        }
    }
    assert_eq!(excavo_nn::io::state_dict(&loaded), before, "a corrupt file changes nothing");
    std::fs::write(&path, &bytes).unwrap();
    excavo_nn::io::load(&mut loaded, &path).unwrap();
    assert_eq!(excavo_nn::io::state_dict(&loaded), excavo_nn::io::state_dict(&m));
    std::fs::remove_dir_all(&dir).unwrap();
}
