//! The zhu-rocks dataset end to end on real trajectories of the rock world: recorded with the
//! collection's policies, cut into windows, split, scaled, and trained on by excavo-nn's loop.

use excavo_nn::models::{FrameEncoderConfig, Seq2SeqConfig};
use excavo_nn::optim::AdamConfig;
use excavo_nn::train::{FitConfig, fit};
use excavo_plan::collection::{CollectionConfig, collect, record_trajectory};
use excavo_plan::dataset::{DatasetConfig, DynamicsData, WindowShape, prepare_dataset, windows};
use excavo_plan::learned::StateScaling;
use excavo_sim::rocks::CameraInput;

fn config() -> CollectionConfig {
    let text = r#"
        seed = 3
        trajectories = 3
        threads = 1
        max_actions = 6
        images = true
        p_follow = 0.7
        [mix]
        random = 0.5
        follow = 0.5
        closed_loop = 0.0
        open_loop = 0.0
        stochastic_follow = 0.0
        [bounds]
        min = [0.40, -0.03, 0.03, -0.3]
        max = [0.64, 0.03, 0.16, 0.8]
    "#;
    toml::from_str(text).unwrap()
}

#[test]
fn recorded_trajectories_become_windows_a_seq2seq_model_learns_from() {
    let c = config();
    let trajectories: Vec<_> =
        (0..c.trajectories).map(|i| record_trajectory(&c, i).unwrap().0).collect();
    let shape = WindowShape { history: 2, horizon: 2 };
    let w = windows(&trajectories, shape).unwrap();
    assert!(w.windows.len() >= 6, "{} windows", w.windows.len());
    let scaling =
        StateScaling::fit(trajectories.iter().flat_map(|t| t.steps.iter().map(|s| &s.state)))
            .unwrap();
    // The RGB-D input: the colour image and its height image, four channels.
    let data =
        DynamicsData::new(&trajectories, w.windows, scaling, Some(CameraInput::RgbHeight)).unwrap();
    let image = trajectories[0].steps[0].image.as_ref().unwrap();
    let (h, w) = (image.height, image.width);
    let model_config = Seq2SeqConfig {
        history: 2,
        horizon: 2,
        frame: FrameEncoderConfig {
            image: Some(excavo_nn::layers::ImageEncoderConfig::small(h, 16).for_images(4, h, w)),
            pose_feature: Some(8),
            wrench_feature: Some(8),
            latent: 16,
        },
        hidden: 16,
        action_feature: 8,
        attn_dim: 8,
        head_hidden: 8,
        residual_pose: false,
        pose_prior: None,
    };
    let mut model = model_config.init(&mut excavo_nn::rng_from_seed(0)).unwrap();
    let before = data.physical_errors(4, &mut |b| Ok(model.forward(b)?)).unwrap();
    let fit_config = FitConfig {
        epochs: 30,
        batch_size: 4,
        seed: 0,
        adam: AdamConfig::new(3e-3),
        lr_decay_gamma: 1.0,
        lr_decay_epochs: 1,
        clip_grad_norm: Some(1.0),
        patience: None,
    };
    let report = fit(&mut model, &data, None, &fit_config, None, &mut |_| {}).unwrap();
    let (first, last) = (&report.epochs[0], report.epochs.last().unwrap());
    assert!(
        last.train_loss < 0.5 * first.train_loss,
        "{} -> {}",
        first.train_loss,
        last.train_loss
    );
    let after = data.physical_errors(4, &mut |b| Ok(model.forward(b)?)).unwrap();
    let (b, a) = (before.last().unwrap(), after.last().unwrap());
    assert!(a.loss < b.loss && a.loss.is_finite(), "loss (1) {} -> {}", b.loss, a.loss);
}

/// The stage over a collection's log: every trajectory read and split, the statistics from the
/// training split; a damaged log keeps the trajectories before the damage and says where.
#[test]
fn the_dataset_stage_splits_a_collected_log_and_salvages_a_damaged_one() {
    let c = CollectionConfig { trajectories: 6, max_actions: 3, ..config() };
    let dir = std::env::temp_dir().join(format!("excavo-dataset-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("rocks.mcap");
    let whole = excavo_sim::stage::Shard::new(0, 1).unwrap();
    let summary = collect(&c, whole, &log, &mut |_| {}).unwrap();
    let config =
        DatasetConfig { window: WindowShape { history: 2, horizon: 2 }, split: Default::default() };
    let (report, trajectories) = prepare_dataset(&log, &summary.trajectories, &config).unwrap();
    assert_eq!((report.expected, report.read, report.damage.clone()), (6, 6, None));
    assert_eq!(trajectories.len(), 6);
    let s = &report.split;
    assert_eq!(s.train.len() + s.validation.len() + s.test.len(), 6);
    // Two policies of three trajectories each: one of each in validation and test.
    assert_eq!((s.validation.len(), s.test.len()), (2, 2));
    report.scaling.validate().unwrap();
    assert!(report.windows[0] > 0);
    // Cut the log short: the complete trajectories before the cut are kept, the damage named;
    // a log with none left is an error.
    let bytes = std::fs::read(&log).unwrap();
    let mut partial = 0;
    for tenth in 1..10 {
        std::fs::write(&log, &bytes[..bytes.len() * tenth / 10]).unwrap();
        match prepare_dataset(&log, &summary.trajectories, &config) {
            Ok((cut, kept)) => {
                assert!(cut.damage.is_some(), "{tenth}/10: {cut:?}");
                assert_eq!(kept.len(), cut.read);
                partial += usize::from(cut.read < 6);
            }
            Err(e) => assert!(e.to_string().contains("no complete trajectory"), "{e}"),
        }
    }
    assert!(partial > 0, "some cut keeps part of the trajectories");
    // A record that disagrees with the log is refused by name.
    std::fs::write(&log, &bytes).unwrap();
    let mut wrong = summary.trajectories.clone();
    wrong[0].policy = excavo_plan::collection::CollectionPolicy::OpenLoop;
    let err = prepare_dataset(&log, &wrong, &config).unwrap_err();
    assert!(err.to_string().contains("trajectory 0"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The RNN's two stages on a collected split: horizon 1, then k; a finished run resumed from its
/// checkpoints ends the same; the saved model loads only under its own config and statistics.
#[test]
fn the_rnn_trains_in_two_stages_resumes_and_saves_with_its_statistics() {
    use excavo_nn::models::Seq2SeqDynamics;
    use excavo_plan::dynamics_training::{
        ImageInit, RnnTraining, load_dynamics, save_dynamics, train_rnn,
    };
    let load_rnn = load_dynamics::<Seq2SeqDynamics>;
    let c = CollectionConfig { trajectories: 6, max_actions: 5, images: false, ..config() };
    let dir = std::env::temp_dir().join(format!("excavo-rnn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("rocks.mcap");
    let summary = collect(&c, excavo_sim::stage::Shard::WHOLE, &log, &mut |_| {}).unwrap();
    let data_config =
        DatasetConfig { window: WindowShape { history: 3, horizon: 2 }, split: Default::default() };
    let (report, trajectories) =
        prepare_dataset(&log, &summary.trajectories, &data_config).unwrap();
    let small = |epochs| FitConfig {
        epochs,
        batch_size: 4,
        seed: 0,
        adam: AdamConfig::new(1e-3),
        lr_decay_gamma: 0.7,
        lr_decay_epochs: 10,
        clip_grad_norm: Some(1.0),
        patience: None,
    };
    let mut model = Seq2SeqConfig::zhu_rocks(2, false);
    model.history = 3;
    model.hidden = 16;
    let config = RnnTraining { model: model.clone(), stage1: small(3), stage2: small(2), seed: 0 };
    let mut seen = Vec::new();
    let (rnn, runs) = train_rnn(
        &config,
        &trajectories,
        &report.split,
        report.scaling,
        ImageInit::Fresh,
        &dir,
        &mut |s: u8, e: &excavo_nn::train::EpochRecord| seen.push((s, e.epoch)),
    )
    .unwrap();
    assert_eq!(seen, [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1)]);
    assert_eq!((rnn.history(), rnn.horizon()), (3, 2));
    assert!(runs.stage1.epochs.iter().all(|e| e.val_loss.is_some()), "validated");
    // Resumed from the checkpoints: nothing left to run, the same result.
    let (again, runs_again) = train_rnn(
        &config,
        &trajectories,
        &report.split,
        report.scaling,
        ImageInit::Fresh,
        &dir,
        &mut |_, _| panic!("ran again"),
    )
    .unwrap();
    assert_eq!(runs_again, runs);
    let weights = |m: &excavo_nn::models::Seq2SeqDynamics| excavo_nn::io::state_dict(m);
    assert!(weights(&again) == weights(&rnn), "the same weights and statistics");
    let path = dir.join("rnn.safetensors");
    save_dynamics(&rnn, &config.model, &report.scaling, &path).unwrap();
    let (loaded, scaling) = load_rnn(&path, &config.model, Some(&report.scaling)).unwrap();
    assert_eq!((loaded.history(), loaded.horizon()), (3, 2));
    assert_eq!(scaling, report.scaling);
    let mut vision = config.model.clone();
    vision.frame.image = Some(excavo_nn::layers::ImageEncoderConfig::small(64, 64));
    let err = load_rnn(&path, &vision, None).unwrap_err().to_string();
    assert!(err.contains("modalities"), "{err}");
    let mut wider = config.model.clone();
    wider.hidden = 32;
    assert!(load_rnn(&path, &wider, None).unwrap_err().to_string().contains("sizes"));
    let mut other = report.scaling;
    other.mean[0] += 1.0;
    assert!(
        load_rnn(&path, &config.model, Some(&other))
            .unwrap_err()
            .to_string()
            .contains("statistics")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn small_fit(epochs: usize) -> FitConfig {
    FitConfig {
        epochs,
        batch_size: 8,
        seed: 0,
        adam: AdamConfig::new(1e-3),
        lr_decay_gamma: 1.0,
        lr_decay_epochs: 10,
        clip_grad_norm: Some(1.0),
        patience: None,
    }
}

/// The auxiliary task on fresh piles: images with height maps of the pile, the encoder trained
/// on both tasks and measured against the training mean on held-out piles; the saved encoder
/// loads only under its own architecture.
#[test]
fn an_image_encoder_pretrains_on_height_maps_of_fresh_piles() {
    use excavo_nn::layers::ImageEncoderConfig;
    use excavo_plan::pretraining::{
        AuxiliaryDataConfig, PretrainConfig, PretrainTask, collect_auxiliary, load_encoder,
        pretrain_encoder, save_encoder,
    };
    let data = AuxiliaryDataConfig {
        seed: 101,
        piles: 4,
        primitives: 4,
        threads: 2,
        spacing: 0.04,
        bounds: config().bounds,
        path: Default::default(),
        world: Default::default(),
    };
    let samples = collect_auxiliary(&data, &mut |_| {}).unwrap();
    assert!(samples.len() >= 8, "{} images", samples.len());
    assert_eq!(samples[0].height_map.heights.len(), 10 * 5, "a 4 cm grid over the 36 x 16 cm bin");
    assert!(
        samples.iter().any(|s| s.height_map.heights.iter().any(|h| *h > 0.02)),
        "rocks on the floor"
    );
    let encoder = ImageEncoderConfig::small(48, 16).for_images(3, 48, 96);
    let pre =
        PretrainConfig { fit: small_fit(25), seed: 0, validation: 0.25, reconstruction_size: 16 };
    let (enc, report) =
        pretrain_encoder(&encoder, PretrainTask::HeightMap, &samples, &pre, None, &mut |_| {})
            .unwrap();
    assert_eq!(report.outputs, 50);
    // It learns its training piles (whether that carries to new piles is what the report
    // measures; excavo-nn's tests show the model finding what an image does hold).
    let (first, last) = (&report.fit.epochs[0], report.fit.epochs.last().unwrap());
    assert!(
        last.train_loss < 0.8 * first.train_loss,
        "{} -> {}",
        first.train_loss,
        last.train_loss
    );
    assert!(report.explained().is_finite() && report.baseline_mse > 0.0);
    let (_, rec) =
        pretrain_encoder(&encoder, PretrainTask::Reconstruction, &samples, &pre, None, &mut |_| {})
            .unwrap();
    assert_eq!(rec.outputs, 3 * 16 * 32, "16 rows of square 3 x 3 pools over 96 x 48");
    let dir = std::env::temp_dir().join(format!("excavo-pretrain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("encoder.safetensors");
    save_encoder(&enc, &encoder, PretrainTask::HeightMap, &path).unwrap();
    let loaded = load_encoder(&path, &encoder).unwrap();
    assert!(excavo_nn::io::state_dict(&loaded) == excavo_nn::io::state_dict(&enc));
    let err = load_encoder(&path, &ImageEncoderConfig::small(48, 32).for_images(3, 48, 96))
        .unwrap_err()
        .to_string();
    assert!(err.contains("architecture"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A pretrained encoder, frozen, is not moved by the dynamics training (weights and running
/// statistics bit for bit) while the rest learns; fine-tuned, it is. Evaluation through the
/// feature cache equals evaluation from the images; the grid re-shapes one model; FF trains at
/// its own shape; predictions along a trajectory have k steps.
#[test]
fn frozen_and_fine_tuned_encoders_the_grid_and_the_ff_baseline() {
    use excavo_nn::models::{FeedForwardConfig, Seq2SeqDynamics};
    use excavo_plan::dataset::select;
    use excavo_plan::dynamics_evaluation::{eval_features, rnn_grid, snapshots, test_errors};
    use excavo_plan::dynamics_training::{FfTraining, ImageInit, RnnTraining, train_ff, train_rnn};
    let c = CollectionConfig { trajectories: 6, max_actions: 5, ..config() };
    let dir = std::env::temp_dir().join(format!("excavo-frozen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("rocks.mcap");
    let summary = collect(&c, excavo_sim::stage::Shard::WHOLE, &log, &mut |_| {}).unwrap();
    let shape = WindowShape { history: 2, horizon: 2 };
    let data_config = DatasetConfig { window: shape, split: Default::default() };
    let (report, trajectories) =
        prepare_dataset(&log, &summary.trajectories, &data_config).unwrap();
    let mut model = Seq2SeqConfig::zhu_rocks(2, true);
    model.history = 2;
    model.hidden = 16;
    model.frame.image =
        Some(excavo_nn::layers::ImageEncoderConfig::small(48, 8).for_images(3, 48, 96));
    let config =
        RnnTraining { model: model.clone(), stage1: small_fit(2), stage2: small_fit(1), seed: 0 };
    let pretrained = model.init(&mut excavo_nn::rng_from_seed(7)).unwrap().frame.image.unwrap();
    let run = |name: &str, frozen: bool| {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        let image = ImageInit::Pretrained { encoder: &pretrained, frozen };
        train_rnn(&config, &trajectories, &report.split, report.scaling, image, &d, &mut |_, _| {})
            .unwrap()
            .0
    };
    let frozen = run("frozen", true);
    assert!(frozen.frame.image.as_ref() == Some(&pretrained), "the frozen encoder moved");
    assert!(!frozen.frame.image_frozen, "handed back as a plain model");
    let untouched = model.init(&mut excavo_nn::rng_from_seed(0)).unwrap();
    assert!(frozen.frame.fuse != untouched.frame.fuse, "the rest learned");
    let tuned = run("tuned", false);
    assert!(tuned.frame.image.as_ref() != Some(&pretrained), "fine-tuning moved it");

    let test = select(&trajectories, &report.split.test);
    let mut m = frozen.clone();
    let features = eval_features(&mut m, &test).unwrap();
    let cached =
        test_errors(&mut m, &test, shape, report.scaling, features.as_ref()).unwrap().unwrap();
    let data = DynamicsData::new(
        test.iter().copied(),
        windows(&test, shape).unwrap().windows,
        report.scaling,
        Some(CameraInput::Rgb),
    )
    .unwrap();
    let direct = data.physical_errors(16, &mut |b| Ok(frozen.forward(b)?)).unwrap();
    assert_eq!(cached.per_step.len(), 2);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * (1.0 + b.abs());
    assert!(close(cached.all.loss, direct[2].loss), "{} vs {}", cached.all.loss, direct[2].loss);
    assert!(close(cached.per_step[1].position_mm, direct[1].position_mm));

    let grid = rnn_grid(&frozen, &test, report.scaling, &[1, 2], &[1, 2]).unwrap();
    assert_eq!(grid.len(), 4);
    assert!(grid.iter().all(|g| g.all.loss.is_finite() && g.windows > 0));
    let cell = grid.iter().find(|g| (g.history, g.horizon) == (2, 2)).unwrap();
    assert!(close(cell.all.loss, cached.all.loss), "the grid's (2, 2) is the model's own");

    let ff = FfTraining {
        model: FeedForwardConfig { width_unit: 8, ..FeedForwardConfig::zhu_rocks(1, 2, false) },
        fit: small_fit(2),
        seed: 0,
    };
    let ff_dir = dir.join("ff");
    std::fs::create_dir_all(&ff_dir).unwrap();
    let (mut ffm, fr) =
        train_ff(&ff, &trajectories, &report.split, report.scaling, &ff_dir, &mut |_| {}).unwrap();
    assert_eq!(fr.epochs.len(), 2);
    let e =
        test_errors(&mut ffm, &test, WindowShape { history: 1, horizon: 2 }, report.scaling, None)
            .unwrap()
            .unwrap();
    assert!(e.all.loss.is_finite());

    let mut m: Seq2SeqDynamics = frozen.clone();
    let t = test[0];
    let snaps = snapshots(&mut m, shape, t, report.scaling, &[0, 1, 100]).unwrap();
    assert!(
        !snaps.is_empty() && snaps.iter().all(|s| s.truth.len() == 2 && s.predicted.len() == 2)
    );
    assert!(snaps.iter().all(|s| s.step < t.steps.len()));
    std::fs::remove_dir_all(&dir).unwrap();
}
