//! Every paper's stages run through the library functions alone, as a crate user calls them
//! (nothing here depends on xtask): the egli-m545 and zhu-rocks collections, the cloud-rassor
//! simulator check, training stages and trials, at smoke scale, each writing its outputs and a
//! summary that matches them.

use excavo_plan::baselines::PoseBounds;
use excavo_plan::collection::{self, CollectionConfig, PolicyMix};
use excavo_sim::hydraulic::{self, DatasetConfig, ExcitationConfig};
use excavo_sim::regolith::{self, Config2d, Config3d, CycleScript};
use excavo_sim::stage::{Progress, Shard};

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("excavo-it-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn egli_m545_collection_through_the_library() {
    let dir = temp("egli");
    let config = DatasetConfig {
        seed: 1,
        machine: Default::default(),
        conditions: Default::default(),
        excitation: ExcitationConfig { duration_s: 10.0, ..Default::default() },
    };
    let mut last = None;
    let summary =
        hydraulic::collect_dataset(&config, &dir.join("m545.mcap"), &mut |p: Progress| {
            last = Some(p)
        })
        .unwrap();
    let log = hydraulic::read_log(&std::fs::read(dir.join("m545.mcap")).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(summary.samples, 1000);
    assert_eq!(log.samples.len(), 1000);
    assert_eq!(last.map(|p| (p.done, p.total, p.unit)), Some((1000, 1000, "samples")));
}

#[test]
fn zhu_rocks_collection_through_the_library() {
    let dir = temp("zhu");
    let config = CollectionConfig {
        seed: 1,
        trajectories: 2,
        threads: 2,
        max_actions: 3,
        images: true,
        mix: PolicyMix {
            random: 1.0,
            follow: 1.0,
            closed_loop: 0.0,
            open_loop: 0.0,
            stochastic_follow: 0.0,
        },
        p_follow: 0.7,
        bounds: PoseBounds { min: [0.40, -0.03, 0.03, -0.3], max: [0.64, 0.03, 0.16, 0.8] },
        path: Default::default(),
        family: None,
        world: Default::default(),
    };
    let summary =
        collection::collect(&config, Shard::WHOLE, &dir.join("rocks.mcap"), &mut |_| {}).unwrap();
    let log = excavo_sim::rocks::read_log_file(&dir.join("rocks.mcap")).unwrap().whole().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(summary.trajectories.len(), 2);
    assert_eq!(log.trajectories.len(), 2);
    assert!(log.trajectories.iter().all(|t| t.steps.iter().all(|s| s.image.is_some())));
    let states: usize = log.trajectories.iter().map(|t| t.steps.len()).sum();
    assert_eq!(summary.states(), states);
}

#[test]
fn cloud_rassor_simulator_check_through_the_library() {
    let dir = temp("cloud");
    let script = CycleScript {
        seed: 1,
        duration_s: 2.0,
        dig_depth_m: 0.03,
        depth_tolerance_m: 0.01,
        wheel_speed: 0.5,
        drum_speed: 5.0,
        arm_gain: 4.0,
        terrain_every_s: 1.0,
    };
    let two =
        regolith::run_cycle_2d(&Config2d::default(), &script, &dir.join("c2.mcap"), &mut |_| {})
            .unwrap();
    let three =
        regolith::run_cycle_3d(&Config3d::default(), &script, &dir.join("c3.mcap"), &mut |_| {})
            .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(two.samples_read_back as u64, two.steps);
    assert_eq!(three.samples_read_back as u64, three.steps);
    assert!(three.used_ah > 0.0);
}

#[test]
fn cloud_rassor_training_resumes_from_its_checkpoint_and_its_policies_drive_the_trials() {
    use excavo_rl::Agent;
    use excavo_rl::dqn::{Dqn, DqnConfig};
    use excavo_rl::schedule::Schedule;
    use excavo_rl::tabular::{QLearner, QLearningConfig};
    use excavo_rl::tasks::selection::Selection3d;
    use excavo_rl::tasks::training::{self, DqnTraining3d, QTraining2d};
    use excavo_rl::tasks::trench2d::{Trench2d, Trench2dConfig};
    use excavo_rl::tasks::trench3d::{Trench3d, Trench3dConfig};
    use excavo_rl::tasks::trials::{self, EvaluationConfig, Method, TrialCounts};

    let q_learning = QLearningConfig {
        epsilon: Schedule::Linear { start: 1.0, end: 0.05, duration: 20.0 },
        ..QLearningConfig::default()
    };
    let config = QTraining2d {
        task: Trench2dConfig::default(),
        q_learning: q_learning.clone(),
        steps: 6_000,
        seeds: vec![3, 4],
        eval_episodes: 2,
        checkpoint_every: 1_000,
    };
    let whole = temp("rassor-whole");
    let uninterrupted = training::train_q_2d(&config, &whole, &mut |_| {}).unwrap();
    // A stage killed after 2,500 steps of seed 3: its checkpoint is on disk, no result yet.
    let killed = temp("rassor-killed");
    let ckpt = killed.join("q2d-seed-3.ckpt.json");
    let partial = |alpha: f64| {
        let env = Trench2d::new(config.task.clone()).unwrap();
        let q = QLearningConfig { seed: 3, alpha, ..q_learning.clone() };
        let mut learner = QLearner::new(q, env.clone(), env).unwrap();
        learner.learn(2_500, &mut ()).unwrap();
        learner.save_checkpoint(&ckpt).unwrap();
    };
    // One of another config is refused, and stays for its owner to look at.
    partial(0.5);
    let one_seed = QTraining2d { seeds: vec![3], ..config.clone() };
    let err = training::train_q_2d(&one_seed, &killed, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("another task or trainer config"), "{err}");
    assert!(ckpt.exists());
    partial(config.q_learning.alpha);
    let mut reported = Vec::new();
    let resumed = training::train_q_2d(&one_seed, &killed, &mut |p| reported.push(p.done)).unwrap();
    assert_eq!(resumed.runs[0], uninterrupted.runs[0], "the resumed seed ends as the whole one");
    assert!(reported.iter().all(|d| *d >= 2_500), "resumed at its checkpoint: {reported:?}");
    assert!(!ckpt.exists(), "the finished seed's checkpoint goes");
    // Finished seeds are read back, not retrained.
    assert_eq!(training::train_q_2d(&config, &whole, &mut |_| {}).unwrap(), uninterrupted);

    let task = Trench3dConfig { max_steps: 40, ..Trench3dConfig::default() };
    let dqn = DqnConfig {
        total_steps: 200,
        learning_starts: 50,
        ..excavo_rl::dqn::DqnConfig::cloud_rassor()
    };
    let dqn = DqnTraining3d {
        task: task.clone(),
        dqn,
        seeds: vec![0],
        eval_episodes: 1,
        checkpoint_every: 100,
        selection: None,
    };
    let trained = training::train_dqn_3d(&dqn, &whole, &mut |_| {}).unwrap();
    assert_eq!(trained.runs[0].selection, None, "no selection: the last network, as the paper");
    // With a selection every checkpoint's network is scored on validation episodes; a stage
    // killed at its first checkpoint, before that checkpoint's score was written, ends as the
    // whole one.
    let selecting =
        DqnTraining3d { selection: Some(Selection3d { episodes: 1, from_step: 0 }), ..dqn.clone() };
    let selecting_dir = temp("rassor-selecting");
    let selected =
        training::train_dqn_3d(&selecting, &selecting_dir, &mut |_| {}).unwrap().runs.remove(0);
    let log = selected.selection.as_ref().unwrap();
    let steps: Vec<u64> = log.candidates.iter().map(|c| c.step).collect();
    assert_eq!(steps, [100, 200]);
    assert!(steps.contains(&log.chosen_step));
    assert!(log.candidates.iter().all(|c| c.episodes == 1 && c.filled <= 1));
    let killed_3d = temp("rassor-killed-3d");
    let mut agent = Dqn::new(
        DqnConfig { seed: 0, ..dqn.dqn.clone() },
        Trench3d::new(task.clone()).unwrap(),
        Trench3d::new(task.clone()).unwrap(),
    )
    .unwrap();
    agent.learn(100, &mut ()).unwrap();
    agent.save_checkpoint(&killed_3d.join("dqn3d-seed-0.ckpt.json")).unwrap();
    let resumed = training::train_dqn_3d(&selecting, &killed_3d, &mut |_| {}).unwrap();
    assert_eq!(resumed.runs[0], selected, "the resumed seed scores its step and ends the same");
    assert!(!killed_3d.join("dqn3d-seed-0.selection.json").exists(), "the state goes at the end");
    std::fs::remove_dir_all(&killed_3d).unwrap();
    std::fs::remove_dir_all(&selecting_dir).unwrap();
    let weights = whole.join(&trained.runs[0].weights);
    let q = training::load_q_network(&weights, &dqn.dqn.hidden).unwrap();
    let mut policies = vec![training::greedy_policy(q)];
    let evaluation = EvaluationConfig {
        trials: TrialCounts { learner: 1, auto_dig: 1, teleoperation: 1 },
        first_seed: 0,
        series_dt_s: 0.5,
        auto_dig: Default::default(),
        operator: Default::default(),
        auto_dig_sweep: trials::SetpointSweep { setpoints_a: vec![5.5], trials: 1 },
    };
    let e = trials::evaluate(&task, &evaluation, &mut policies, &whole, &mut |_| {}).unwrap();
    for m in Method::ALL {
        assert_eq!(e.of(m).trials.len(), 1, "{m:?}");
        assert!(whole.join(format!("{}-0.mcap", m.name())).exists());
    }
    assert_eq!(e.auto_dig_sweep.len(), 1);
    assert_eq!((e.auto_dig_sweep[0].setpoint_a, e.auto_dig_sweep[0].trials.len()), (5.5, 1));
    assert!(whole.join("auto_dig-at-5.5A-0.mcap").exists());
    assert_eq!(e.learner.trials[0].policy, Some(0));
    std::fs::remove_dir_all(&whole).unwrap();
    std::fs::remove_dir_all(&killed).unwrap();
}
