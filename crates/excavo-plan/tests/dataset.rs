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
