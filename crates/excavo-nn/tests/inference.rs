//! The planner's inference path agrees with the model: BatchNorm folding, precomputed action
//! gates and prefix-tree evaluation give the eval-mode model's predictions for every sequence.

use excavo_nn::infer::Seq2SeqInference;
use excavo_nn::layers::{Conv2dConfig, ImageEncoderConfig};
use excavo_nn::models::*;
use excavo_nn::{Tensor, rng_from_seed};
use rand::RngExt;

fn random(shape: &[usize], rng: &mut excavo_nn::ChaCha8Rng) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()).unwrap()
}

/// Each action's prior pose change in the tests: distinct per action and dimension.
fn prior() -> Vec<[f32; 4]> {
    (0..N_ACTIONS).map(|a| std::array::from_fn(|d| 0.05 * a as f32 - 0.1 * d as f32)).collect()
}

fn model(images: bool, residual_pose: bool) -> Seq2SeqDynamics {
    model_with(images, residual_pose, None)
}

fn model_config(images: bool, pose_prior: Option<Vec<[f32; 4]>>) -> Seq2SeqConfig {
    Seq2SeqConfig {
        history: 4,
        horizon: 3,
        frame: FrameEncoderConfig {
            image: images.then(|| ImageEncoderConfig {
                image_size: 16,
                image_width: None,
                in_channels: 3,
                convs: vec![Conv2dConfig {
                    in_channels: 3,
                    out_channels: 4,
                    kernel: 3,
                    stride: 2,
                    padding: 1,
                }],
                feature_dim: 6,
            }),
            pose_feature: Some(8),
            wrench_feature: Some(6),
            latent: 12,
        },
        hidden: 16,
        action_feature: 6,
        attn_dim: 10,
        head_hidden: 8,
        residual_pose: pose_prior.is_some(),
        pose_prior,
    }
}

fn model_with(
    images: bool,
    residual_pose: bool,
    pose_prior: Option<Vec<[f32; 4]>>,
) -> Seq2SeqDynamics {
    let mut rng = rng_from_seed(3);
    let cfg = Seq2SeqConfig { residual_pose, ..model_config(images, pose_prior) };
    let mut m = cfg.init(&mut rng).unwrap();
    // Move the running statistics away from (0, 1) so that folding is exercised.
    for _ in 0..5 {
        let batch = DynamicsBatch {
            batch: 8,
            frames: Frames {
                image_features: None,
                images: images.then(|| random(&[32, 3, 16, 16], &mut rng)),
                poses: random(&[32, 4], &mut rng),
                wrenches: random(&[32, 3], &mut rng),
            },
            actions: (0..24).map(|_| rng.random_range(0..N_ACTIONS)).collect(),
        };
        m.forward_train(&batch).unwrap();
    }
    m
}

#[test]
fn tree_predictions_equal_the_models_for_every_sequence() {
    for (images, residual_pose, with_prior) in [
        (false, false, false),
        (true, false, false),
        (false, true, false),
        (true, true, false),
        (false, true, true),
    ] {
        let mut m = model_with(images, residual_pose, with_prior.then(prior));
        if with_prior {
            // Away from the zero start, so that the head's corrections count too.
            let mut rng = rng_from_seed(6);
            let shape = m.pose_head.out.weight.value.shape().to_vec();
            m.pose_head.out.weight.value = random(&shape, &mut rng);
        }
        let mut rng = rng_from_seed(4);
        let frames = Frames {
            image_features: None,
            images: images.then(|| random(&[4, 3, 16, 16], &mut rng)),
            poses: random(&[4, 4], &mut rng),
            wrenches: random(&[4, 3], &mut rng),
        };
        let mut inf = Seq2SeqInference::new(&m).unwrap();
        let ctx = inf.context(&m, &frames).unwrap();
        let actions: Vec<usize> = (0..9).collect();
        let tree = inf.evaluate_tree(&ctx, &actions, 3).unwrap();
        assert_eq!(tree.levels.iter().map(|l| l.rows()).collect::<Vec<_>>(), vec![9, 81, 729]);
        // Every leaf against the model run on that sequence alone.
        let leaves: Vec<usize> = (0..729).collect();
        let seqs: Vec<usize> = leaves.iter().flat_map(|&i| [i / 81, (i / 9) % 9, i % 9]).collect();
        let batch = DynamicsBatch {
            batch: 729,
            frames: Frames {
                image_features: None,
                images: frames.images.as_ref().map(|t| {
                    let reps: Vec<f32> =
                        t.data().iter().copied().cycle().take(729 * t.numel()).collect();
                    Tensor::from_vec(&[729 * 4, 3, 16, 16], reps).unwrap()
                }),
                poses: Tensor::from_vec(
                    &[729 * 4, 4],
                    frames.poses.data().iter().copied().cycle().take(729 * 16).collect(),
                )
                .unwrap(),
                wrenches: Tensor::from_vec(
                    &[729 * 4, 3],
                    frames.wrenches.data().iter().copied().cycle().take(729 * 12).collect(),
                )
                .unwrap(),
            },
            actions: seqs.clone(),
        };
        let reference = m.forward(&batch).unwrap();
        let explicit = inf.evaluate_sequences(&ctx, &seqs, 3).unwrap();
        for leaf in 0..729 {
            for step in 0..3 {
                let t = tree.state(leaf, step);
                let r = reference.row(leaf * 3 + step);
                let e = explicit.row(leaf * 3 + step);
                for d in 0..STATE_DIM {
                    assert!(
                        (t[d] - r[d]).abs() <= 2e-5 + 2e-5 * r[d].abs(),
                        "leaf {leaf} step {step} dim {d}: tree {} vs model {}",
                        t[d],
                        r[d]
                    );
                    assert!(
                        (t[d] - e[d]).abs() <= 1e-6 + 1e-6 * e[d].abs(),
                        "tree {} vs sequences {}",
                        t[d],
                        e[d]
                    );
                }
            }
        }
    }
}

#[test]
fn bad_actions_and_histories_are_errors() {
    let m = model(false, false);
    let mut inf = Seq2SeqInference::new(&m).unwrap();
    let mut rng = rng_from_seed(5);
    let short = Frames {
        image_features: None,
        images: None,
        poses: random(&[2, 4], &mut rng),
        wrenches: random(&[2, 3], &mut rng),
    };
    assert!(inf.context(&m, &short).is_err());
    let frames = Frames {
        image_features: None,
        images: None,
        poses: random(&[4, 4], &mut rng),
        wrenches: random(&[4, 3], &mut rng),
    };
    let ctx = inf.context(&m, &frames).unwrap();
    assert!(inf.evaluate_tree(&ctx, &[0, 11], 2).is_err());
    assert!(inf.evaluate_sequences(&ctx, &[0, 1, 2, 3], 3).is_err());
}

/// One model at any (l, k): a prediction at horizon 3 starts with the horizon-1 prediction for
/// the same first action, and a shorter history is read as given.
#[test]
fn the_model_predicts_at_any_history_and_horizon() {
    let mut m = model(false, false);
    let mut rng = rng_from_seed(9);
    let frames = |rows: usize, rng: &mut excavo_nn::ChaCha8Rng| Frames {
        image_features: None,
        images: None,
        poses: random(&[rows, 4], rng),
        wrenches: random(&[rows, 3], rng),
    };
    let f = frames(2 * 4, &mut rng);
    let long =
        m.forward(&DynamicsBatch { batch: 2, frames: f.clone(), actions: vec![1, 2, 3, 4, 5, 6] });
    let long = long.unwrap();
    m.set_shape(4, 1).unwrap();
    let short = m.forward(&DynamicsBatch { batch: 2, frames: f, actions: vec![1, 4] }).unwrap();
    assert_eq!(short.shape(), [2, 7]);
    for b in 0..2 {
        assert_eq!(short.row(b), long.row(b * 3), "window {b}");
    }
    m.set_shape(2, 5).unwrap();
    let out = m
        .forward(&DynamicsBatch { batch: 1, frames: frames(2, &mut rng), actions: vec![0; 5] })
        .unwrap();
    assert_eq!(out.shape(), [5, 7]);
    assert!(m.set_shape(0, 1).is_err() && m.set_shape(1, 0).is_err());
}

/// A residual pose is the last history pose plus the pose head's changes so far, and the
/// force head is untouched: the same weights read absolutely give the changes themselves.
#[test]
fn a_residual_pose_sums_the_heads_changes_onto_the_last_history_pose() {
    let residual = model(false, true);
    let mut rng = rng_from_seed(11);
    let frames = Frames {
        image_features: None,
        images: None,
        poses: random(&[2 * 4, 4], &mut rng),
        wrenches: random(&[2 * 4, 3], &mut rng),
    };
    let batch = DynamicsBatch { batch: 2, frames, actions: vec![0, 5, 8, 2, 2, 7] };
    let out = residual.forward(&batch).unwrap();
    let absolute = model(false, false).forward(&batch).unwrap();
    for b in 0..2 {
        let mut pose = batch.frames.poses.row(b * 4 + 3).to_vec();
        for j in 0..3 {
            let (r, a) = (out.row(b * 3 + j), absolute.row(b * 3 + j));
            for d in 0..4 {
                pose[d] += a[d];
                assert!((r[d] - pose[d]).abs() < 1e-5, "window {b} step {j} dim {d}");
            }
            assert_eq!(&r[4..], &a[4..], "the force is absolute");
        }
    }
}

/// With a pose prior the untrained model is kinematics in the model's units: the last history
/// pose plus each action's prior change, the head's output layer starting at zero.
#[test]
fn an_untrained_model_with_a_pose_prior_predicts_the_prior() {
    let m = model_with(false, true, Some(prior()));
    let mut rng = rng_from_seed(12);
    let frames = Frames {
        image_features: None,
        images: None,
        poses: random(&[4, 4], &mut rng),
        wrenches: random(&[4, 3], &mut rng),
    };
    let actions = vec![3, 9, 1];
    let out =
        m.forward(&DynamicsBatch { batch: 1, frames: frames.clone(), actions: actions.clone() });
    let out = out.unwrap();
    let mut pose = frames.poses.row(3).to_vec();
    for (j, &a) in actions.iter().enumerate() {
        for (d, p) in pose.iter_mut().enumerate() {
            *p += prior()[a][d];
            assert!((out.row(j)[d] - *p).abs() < 1e-6, "step {j} dim {d}");
        }
    }
    let bad = Seq2SeqConfig { residual_pose: false, ..model_config(false, Some(prior())) };
    assert!(bad.init(&mut rng_from_seed(0)).is_err(), "a prior needs the residual pose");
    let short = model_config(false, Some(prior()[..3].to_vec()));
    assert!(short.init(&mut rng_from_seed(0)).is_err(), "one row per action");
}
