//! The zhu-rocks dataset end to end on real trajectories of the rock world: recorded with the
//! collection's policies, cut into windows, split, scaled, and trained on by excavo-nn's loop.

use excavo_nn::models::{FrameEncoderConfig, Seq2SeqConfig};
use excavo_nn::optim::AdamConfig;
use excavo_nn::train::{FitConfig, fit};
use excavo_plan::collection::{CollectionConfig, collect, record_trajectory};
use excavo_plan::dataset::{DatasetConfig, DynamicsData, WindowShape, prepare_dataset, windows};
use excavo_plan::learned::StateScaling;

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
    let data = DynamicsData::new(&trajectories, w.windows, scaling, true).unwrap();
    let side = trajectories[0].steps[0].image.as_ref().unwrap().width;
    let model_config = Seq2SeqConfig {
        history: 2,
        horizon: 2,
        frame: FrameEncoderConfig {
            image: Some(excavo_nn::layers::ImageEncoderConfig::small(side, side)),
            pose_feature: Some(8),
            wrench_feature: Some(8),
            latent: 16,
        },
        hidden: 16,
        action_feature: 8,
        attn_dim: 8,
        head_hidden: 8,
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
    use excavo_plan::dynamics_training::{RnnTraining, load_rnn, save_rnn, train_rnn};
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
    let (rnn, runs) =
        train_rnn(&config, &trajectories, &report.split, report.scaling, &dir, &mut |s, e| {
            seen.push((s, e.epoch))
        })
        .unwrap();
    assert_eq!(seen, [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1)]);
    assert_eq!((rnn.history(), rnn.horizon()), (3, 2));
    assert!(runs.stage1.epochs.iter().all(|e| e.val_loss.is_some()), "validated");
    // Resumed from the checkpoints: nothing left to run, the same result.
    let (again, runs_again) =
        train_rnn(&config, &trajectories, &report.split, report.scaling, &dir, &mut |_, _| {
            panic!("ran again")
        })
        .unwrap();
    assert_eq!(runs_again, runs);
    let weights = |m: &excavo_nn::models::Seq2SeqDynamics| excavo_nn::io::state_dict(m);
    assert!(weights(&again) == weights(&rnn), "the same weights and statistics");
    let path = dir.join("rnn.safetensors");
    save_rnn(&rnn, &config.model, &report.scaling, &path).unwrap();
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
