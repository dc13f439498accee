//! egli-m545's reaching task and policy stage over an actuator model learnt from a short
//! recording: eq. (2) and the curriculum by hand, Table III's layout, the noise amplitudes,
//! terminations, the batch matching single arms, the TRPO stage's resume, and the Dyna refresh
//! (deployment logs, retraining on them, fine-tuning, resume).

use std::path::PathBuf;

use excavo_rl::tasks::m545_actuator::{ActuatorTraining, train_actuator_model};
use excavo_rl::tasks::m545_policy::{PolicyTraining, load_policy, train_policy};
use excavo_rl::tasks::m545_reach::{
    Curriculum, M545Reach, MovingGoals, NoiseConfig, OBS_DIM, ReachBatch, ReachConfig,
    raw_observation, reward, sample_allowed_joints, sample_goal_path,
};
use excavo_rl::tasks::m545_sim::{ActuatorModel, HISTORY_LEN, SampleHistory};
use excavo_rl::trpo::TrpoConfig;
use excavo_rl::{Env, Error, rng_from_seed};
use excavo_sim::hydraulic::{
    ArmKinematics, DatasetConfig, ExcitationConfig, M545Config, M545Sample, collect_dataset,
};
use rand::RngExt;

/// A small actuator model from 60 s of the machine, in its own folder.
fn fixture(name: &str) -> (PathBuf, ActuatorModel) {
    let dir = std::env::temp_dir().join(format!("excavo-m545-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("m545.mcap");
    let data = DatasetConfig {
        seed: 3,
        machine: Default::default(),
        conditions: Default::default(),
        // Rests every 10-20 s: two minutes hold several, as two hours hold many.
        excitation: ExcitationConfig {
            duration_s: 120.0,
            rest_every_s: [10.0, 20.0],
            ..ExcitationConfig::default()
        },
    };
    collect_dataset(&data, &log, &mut |_| {}).unwrap();
    let mut config = ActuatorTraining { hidden: vec![32, 32], ..ActuatorTraining::default() };
    config.split.blocks = 5;
    config.fit.epochs = 30;
    config.fit.patience = None;
    let report = train_actuator_model(&config, &log, &[], &dir, &mut |_| {}).unwrap();
    assert!(report.rollout.duration_s > 5.0, "{:?}", report.rollout);
    let model = ActuatorModel::load(&dir.join(&report.weights), &[32, 32]).unwrap();
    (dir, model)
}

#[test]
fn reward_and_curriculum_by_hand() {
    let (g, x) = ([5.0, 0.0], [4.0, 0.0]);
    let u = [0.6, 0.0, 0.8, 0.0];
    let prev = [0.0, 0.0, 0.8, 0.0];
    // 0.005 (0.5 + e^-1) - 0.0005 * 1.0 - 0.025 * 0.6
    let expected = 0.005 * (0.5 + (-1.0f64).exp()) - 0.0005 - 0.025 * 0.6;
    assert!((reward(g, x, &u, &prev, (1.0, 1.0)) - expected).abs() < 1e-15);
    let expected = 0.005 * (0.5 + (-2.0f64).exp()) - 0.0005 * 3.0 - 0.025 * 3.0 * 0.6;
    assert!((reward(g, x, &u, &prev, (2.0, 3.0)) - expected).abs() < 1e-15);
    // At the goal with the valves closed: the constant 0.0075 per step.
    assert!((reward(g, g, &[0.0; 4], &[0.0; 4], (10.0, 10.0)) - 0.0075).abs() < 1e-15);
    let c = Curriculum::default();
    assert_eq!(c.factors(0), (1.0, 1.0));
    assert_eq!(c.factors(100), (5.5, 3.25));
    assert_eq!(c.factors(200), (10.0, 5.5));
    assert_eq!(c.factors(400), (10.0, 10.0));
    assert_eq!(c.factors(10_000), (10.0, 10.0));
}

#[test]
fn a_moving_goal_holds_then_travels_its_path_at_its_mean_speed() {
    let kin = ArmKinematics::new(M545Config::default().geometry);
    let moving = MovingGoals { share: 1.0, mean_speed_m_s: 0.1, hold_s: 1.0 };
    let config = ReachConfig { moving_goals: moving, ..ReachConfig::default() };
    let ground = config.geometry.ground_z_m;
    let mut rng = rng_from_seed(4);
    for _ in 0..20 {
        let q0 = sample_allowed_joints(&kin, 0.1, &mut rng, "test").unwrap();
        let path = sample_goal_path(&config, &kin, &q0, &mut rng).unwrap();
        let x0 = kin.shovel_position(&q0);
        assert_eq!(path.at(0.0), x0);
        assert_eq!(path.at(1.0), x0, "held 1 s");
        let travel_s = path.length_m() / 0.1;
        let (mut travelled, mut peak, mut prev) = (0.0, 0.0f64, x0);
        for k in 1..=((travel_s + 2.0) * 100.0) as usize {
            let p = path.at(1.0 + k as f64 * 0.01);
            let d = (p[0] - prev[0]).hypot(p[1] - prev[1]);
            travelled += d;
            peak = peak.max(d / 0.01);
            assert!(p[1] > ground, "above the ground: {p:?}");
            prev = p;
        }
        let end = path.at(1.0 + travel_s);
        // 100 Hz chords cut the path's corners a little.
        let length = path.length_m();
        assert!((travelled - length).abs() <= 1e-3 * length + 1e-12, "{travelled} of {length} m");
        assert_eq!(prev, end, "it stops at its end");
        assert!((end[0] - x0[0]).hypot(end[1] - x0[1]) <= config.max_goal_distance_m + 1e-12);
        // The circles' quintic: peak speed 1.875 times the mean.
        assert!((peak - 0.1875).abs() < 0.002, "peak {peak} m/s over {travel_s} s");
    }
    for (share, speed, hold) in [(1.5, 0.1, 1.0), (0.5, 0.0, 1.0), (0.5, 0.1, f64::NAN)] {
        let bad = ReachConfig {
            moving_goals: MovingGoals { share, mean_speed_m_s: speed, hold_s: hold },
            ..ReachConfig::default()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("moving_goals"), "{err}");
    }
}

#[test]
fn table_3_observation_layout_at_known_indices() {
    let kin = ArmKinematics::new(M545Config::default().geometry);
    let q = [0.3, -1.4, 0.5, -0.4];
    let history: Vec<M545Sample> = (0..HISTORY_LEN)
        .map(|i| {
            let f = i as f64;
            M545Sample {
                time_s: f * 0.01,
                joint_pos: q,
                joint_vel: [f, 0.0, 0.0, 0.0],
                valve_cmd: [-f, 0.0, 0.0, 0.0],
                engine_rpm: 1750.0,
                oil_temp_c: 45.0,
            }
        })
        .collect();
    let o = raw_observation(&history, &kin, [5.0, -1.0]);
    assert_eq!(OBS_DIM, 64);
    assert_eq!(&o[..4], &q);
    // Velocities at t, t - 0.1 s, t - 0.2 s: samples 100, 90, 80.
    assert_eq!([o[4], o[8], o[12]], [100.0, 90.0, 80.0]);
    // Setpoints at t - 0.1 s ... t - 1.0 s: each the mean over its interval, samples 90-99,
    // 80-89, ..., 0-9 (a 100 Hz controller's every command counts).
    assert_eq!([o[16], o[20], o[16 + 4 * 9]], [-94.5, -84.5, -4.5]);
    // At the training's 10 Hz a command is held for its interval: exactly that command.
    let held: Vec<M545Sample> = history
        .iter()
        .enumerate()
        .map(|(i, s)| M545Sample {
            valve_cmd: [0.1 * (i / 10) as f64 + 0.037, 0.0, -0.3, 0.7],
            ..*s
        })
        .collect();
    let o = raw_observation(&held, &kin, [5.0, -1.0]);
    for lag in 1..=10 {
        let k = 100 - 10 * lag;
        assert_eq!(&o[12 + 4 * lag..16 + 4 * lag], &held[k].valve_cmd, "lag {lag}");
    }
    assert_eq!([o[56], o[57]], [1750.0, 45.0]);
    assert_eq!(&o[58..60], &kin.shovel_position(&q));
    let j = kin.jacobian(&q);
    assert!((o[60] - j[0][0] * 100.0).abs() < 1e-9, "shovel velocity = J qdot");
    assert_eq!(&o[62..], &[5.0, -1.0]);
}

#[test]
fn the_task_noise_terminations_and_batch_behave_as_specified() {
    let (dir, model) = fixture("reach");
    // The paper's amplitudes.
    let w = NoiseConfig::default().observation_half_widths();
    assert_eq!(&w[..4], &[0.04, 0.05, 0.034, 0.08]);
    assert!(w[4..16].iter().all(|v| *v == 0.04));
    assert!(w[16..56].iter().all(|v| *v == 0.0));
    assert_eq!([w[56], w[58], w[59], w[60], w[61]], [50.0, 0.02, 0.02, 0.1, 0.1]);
    assert_eq!(NoiseConfig::default().action, 0.075);
    // Noisy and quiet envs reset to the same state: observations differ within the widths
    // (scaled as the env scales them: rpm / 100, positions / 2).
    let noisy_cfg = ReachConfig::default();
    let quiet_cfg = ReachConfig { noise: NoiseConfig::none(), ..ReachConfig::default() };
    let mut noisy = M545Reach::new(noisy_cfg.clone(), model.clone(), 0).unwrap();
    let scaling = noisy.scaling().clone();
    let mut quiet = M545Reach::new(quiet_cfg.clone(), model.clone(), 0)
        .unwrap()
        .with_scaling(scaling.clone())
        .unwrap();
    let (a, _) = noisy.reset(Some(7)).unwrap();
    let (b, _) = quiet.reset(Some(7)).unwrap();
    let mut moved = 0;
    for k in 0..OBS_DIM {
        let d = f64::from((a[k] - b[k]).abs());
        let bound = w[k] / f64::from(scaling.std[k]);
        assert!(d <= bound + 1e-5, "component {k}: {d} > {bound}");
        // No scale is below the noise amplitude: the noise stays within one unit.
        assert!(bound <= 1.0 + 1e-6, "component {k}");
        moved += usize::from(d > 0.0);
    }
    assert!(moved >= 20, "noise reaches the noisy components ({moved})");
    // A moving goal starts where the fixed goal's episode starts, at the start's contact; it
    // holds 1 s, then moves, and the reward is taken to where it is now.
    let moving_cfg = ReachConfig {
        moving_goals: MovingGoals { share: 1.0, ..MovingGoals::default() },
        ..quiet_cfg.clone()
    };
    let mut moving = M545Reach::new(moving_cfg, model.clone(), 0)
        .unwrap()
        .with_scaling(scaling.clone())
        .unwrap();
    moving.reset(Some(7)).unwrap();
    assert_eq!(moving.contact(), quiet.contact(), "the same start");
    let start = moving.contact();
    assert_eq!(moving.goal(), start);
    for t in 1..=30 {
        let step = moving.step(&[0.0; 4]).unwrap();
        let (g, x) = (moving.goal(), moving.contact());
        let expected = reward(g, x, &[0.0; 4], &[0.0; 4], moving.factors());
        assert!((step.reward - expected).abs() < 1e-12, "step {t}");
        if t <= 10 {
            assert_eq!(g, start, "held at step {t}");
        }
    }
    let g = moving.goal();
    assert!((g[0] - start[0]).hypot(g[1] - start[1]) > 0.01, "moved after 2 s: {g:?}");
    // Random full-scale commands end episodes on limits and collisions with -1.0; closed valves
    // run into the time limit at 100 agent steps.
    let mut rng = rng_from_seed(1);
    let (mut terminated, mut truncated, mut episode, mut length) = (0, 0, 0, 0);
    quiet.reset(Some(1)).unwrap();
    while episode < 20 {
        let action: Vec<f32> = if episode % 2 == 0 {
            (0..4).map(|_| if rng.random_bool(0.5) { 1.0 } else { -1.0 }).collect()
        } else {
            vec![0.0; 4]
        };
        let step = quiet.step(&action).unwrap();
        length += 1;
        if step.terminated {
            assert_eq!(step.reward, -1.0);
            terminated += 1;
        }
        if step.truncated {
            assert_eq!(length, 100);
            truncated += 1;
        }
        if step.done() {
            quiet.reset(None).unwrap();
            episode += 1;
            length = 0;
        }
    }
    assert!(terminated > 0 && truncated > 0, "{terminated} terminated, {truncated} truncated");
    // The reward by hand on steps with the paper's noise: eq. (2) on the agent's clipped
    // actions (not the noisy applied ones) and the contact the step ended at; without the
    // change term in the reward, the same less `0.025 k2 |u - u_prev|`.
    for change_in_reward in [true, false] {
        let config = ReachConfig { change_in_reward, ..ReachConfig::default() };
        let mut env = M545Reach::new(config, model.clone(), 0).unwrap();
        env.set_iteration(100);
        env.reset(Some(5)).unwrap();
        let (a1, a2) = ([0.6f32, -0.2, 1.7, 0.0], [0.1f32, 0.3, -0.4, 0.2]);
        env.step(&a1).unwrap();
        let step = env.step(&a2).unwrap();
        // The agent's actions, clipped to [-1, 1] (1.7 -> 1).
        let (u, prev) = (a2.map(f64::from), a1.map(|a| f64::from(a).clamp(-1.0, 1.0)));
        let prev = if change_in_reward { prev } else { u };
        let expected = reward(env.goal(), env.contact(), &u, &prev, env.factors());
        assert!(!step.terminated, "two small steps from seed 5's start violate nothing");
        assert!((step.reward - expected).abs() < 1e-12, "{} against {expected}", step.reward);
        assert_eq!(env.factors(), (5.5, 3.25));
    }
    assert!(quiet.step(&[f32::NAN, 0.0, 0.0, 0.0]).is_err(), "non-finite action");
    assert!(quiet.step(&[0.0; 3]).is_err(), "wrong length");
    // A batch of arms steps as the single arms do (one batched model evaluation).
    let mut batch = ReachBatch::new(quiet_cfg.clone(), model.clone(), 3, 10).unwrap();
    let mut singles: Vec<M545Reach> =
        (0..3).map(|i| M545Reach::new(quiet_cfg.clone(), model.clone(), 10 + i).unwrap()).collect();
    let mut single_obs: Vec<Vec<f32>> =
        singles.iter_mut().map(|e| e.reset(None).unwrap().0).collect();
    assert_eq!(batch.observe(), single_obs);
    for t in 0..30 {
        let actions: Vec<Vec<f32>> =
            (0..3).map(|i| vec![0.3 * ((t + i) as f32).sin(); 4]).collect();
        let steps = batch.step(&actions).unwrap();
        for i in 0..3 {
            let s = singles[i].step(&actions[i]).unwrap();
            let diff =
                s.obs.iter().zip(&steps[i].obs).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            assert!(
                diff < 1e-4 && (s.reward - steps[i].reward).abs() < 1e-9,
                "arm {i} step {t}: {diff}"
            );
            single_obs[i] = if s.done() { singles[i].reset(None).unwrap().0 } else { s.obs };
        }
    }
    // Arms over different models are not stepped together; over equal copies they are.
    let mut state = serde_json::to_value(&model).unwrap();
    let first = &mut state["params"][0];
    *first = serde_json::json!(first.as_u64().unwrap() + 1);
    let other: ActuatorModel = serde_json::from_value(state).unwrap();
    let mut mixed = vec![
        M545Reach::new(quiet_cfg.clone(), model.clone(), 0).unwrap(),
        M545Reach::new(quiet_cfg.clone(), other, 1).unwrap(),
    ];
    let zero = [0.0f32; 4];
    assert!(matches!(
        M545Reach::step_all(&mut mixed, &[&zero, &zero]),
        Err(Error::InvalidConfig { .. })
    ));
    mixed[1] = M545Reach::new(quiet_cfg.clone(), model.clone(), 1).unwrap();
    assert_eq!(M545Reach::step_all(&mut mixed, &[&zero, &zero]).unwrap().len(), 2);
    assert!(M545Reach::step_all(&mut mixed, &[&zero]).is_err(), "one action for two arms");
    let _ = SampleHistory::at_rest([0.0; 4], 1800.0, 50.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_policy_stage_trains_saves_and_resumes() {
    let (dir, _) = fixture("policy");
    let config = PolicyTraining {
        reach: ReachConfig::default(),
        trpo: TrpoConfig {
            total_steps: 512,
            n_steps: 64,
            n_envs: 4,
            hidden: vec![16, 16],
            eval_every: 256,
            eval_episodes: 2,
            ..TrpoConfig::egli_m545()
        },
        seeds: vec![0, 1],
        checkpoint_every: 256,
        eval_episodes: 3,
    };
    let run = |progress: &mut dyn FnMut(excavo_rl::Progress)| {
        train_policy(
            &config,
            &dir.join("actuator.safetensors"),
            &[32, 32],
            [1750.0, 1800.0],
            [40.0, 45.0],
            &dir,
            progress,
        )
        .unwrap()
    };
    let report = run(&mut |_| {});
    assert_eq!(report.runs.len(), 2);
    for r in &report.runs {
        assert_eq!(r.curve.len(), 2, "two iterations");
        assert!(r.curve.iter().all(|p| p.eval_return.is_some()));
        assert_eq!(r.reach.episodes, 3);
        load_policy(&dir.join(&r.weights), &[16, 16]).unwrap();
    }
    assert_ne!(report.runs[0].curve, report.runs[1].curve, "seeds differ");
    assert!(load_policy(&dir.join(&report.runs[0].weights), &[128, 128]).is_err());
    assert!(load_policy(&dir.join("actuator.safetensors"), &[32, 32]).is_err(), "another task");
    // Finished seeds are kept; a deleted result retrains to the same numbers.
    std::fs::remove_file(dir.join("trpo-seed-1.json")).unwrap();
    assert_eq!(run(&mut |_| {}), report);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_deployment_records_each_episode_as_its_own_segment() {
    use excavo_nn::layers::MlpConfig;
    use excavo_rl::tasks::m545_reach::ObsScaling;
    use excavo_rl::tasks::m545_tracking::{PolicyController, deploy_reaching};
    use excavo_sim::hydraulic::actuator_data::segments;
    let (dir, model) = fixture("deploy");
    let reach = ReachConfig { episode_s: 2.0, ..ReachConfig::default() };
    let scaling = ObsScaling::from_inputs(model.input_statistics(), &reach.noise).unwrap();
    let policy = MlpConfig::relu(OBS_DIM, &[16], 4).init(&mut rng_from_seed(5)).unwrap();
    let machine = M545Config::default();
    let deploy = |seed: u64, name: &str| {
        let mut c = PolicyController::new(policy.clone(), scaling.clone(), &reach).unwrap();
        let log = dir.join(name);
        let out = deploy_reaching(&machine, &reach, &mut c, 3, seed, &log).unwrap();
        let bytes = std::fs::read(&log).unwrap();
        (out, excavo_sim::hydraulic::read_log(&bytes).unwrap())
    };
    let (out, log) = deploy(7, "a.mcap");
    assert_eq!(out.episodes, 3);
    assert_eq!(out.samples as usize, log.samples.len());
    let parts = segments(&log.samples);
    assert_eq!(parts.len(), 3, "one segment per episode");
    for (e, part) in parts.iter().enumerate() {
        assert!(part.len() <= 200 && (part.len() == 200 || out.terminated > 0));
        assert!(
            (part[0].time_s - 3.0 * e as f64).abs() < 1e-9,
            "episode {e} starts at {} s",
            part[0].time_s
        );
    }
    assert_eq!(log.machine.as_ref().unwrap().config, machine);
    assert!(out.mean_final_distance_m.is_finite() && out.within_10cm <= 3);
    // Deterministic for its seed; another seed draws other starts.
    assert_eq!(deploy(7, "b.mcap"), (out.clone(), log.clone()));
    assert_ne!(deploy(8, "c.mcap").1.samples[0].joint_pos, log.samples[0].joint_pos);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_refresh_round_retrains_on_its_deployments_fine_tunes_and_resumes() {
    use excavo_rl::tasks::m545_dyna::{DynaConfig, DynaStart, refresh_rounds};
    use excavo_rl::tasks::m545_tracking::TrackingEvaluation;
    let (dir, _) = fixture("dyna");
    let mut actuator = ActuatorTraining { hidden: vec![32, 32], ..ActuatorTraining::default() };
    actuator.split.blocks = 5;
    actuator.fit.epochs = 2;
    let training = PolicyTraining {
        reach: ReachConfig { episode_s: 2.0, ..ReachConfig::default() },
        trpo: TrpoConfig {
            total_steps: 256,
            n_steps: 64,
            n_envs: 4,
            hidden: vec![16, 16],
            eval_every: 0,
            ..TrpoConfig::egli_m545()
        },
        seeds: vec![0],
        checkpoint_every: 256,
        eval_episodes: 2,
    };
    let policy_dir = dir.join("policy");
    std::fs::create_dir_all(&policy_dir).unwrap();
    let policies = train_policy(
        &training,
        &dir.join("actuator.safetensors"),
        &[32, 32],
        [1750.0, 1800.0],
        [40.0, 45.0],
        &policy_dir,
        &mut |_| {},
    )
    .unwrap();
    let recording = dir.join("m545.mcap");
    let evaluation = TrackingEvaluation::default();
    let start = DynaStart {
        recording: &recording,
        actuator: &actuator,
        training: &training,
        policies: &policies,
        policy_dir: &policy_dir,
        evaluation: &evaluation,
    };
    // The fine-tuning's goals move; the policy stage's did not.
    let moving = MovingGoals { share: 1.0, ..MovingGoals::default() };
    let config = DynaConfig {
        rounds: 1,
        episodes: 2,
        fine_tune_steps: 256,
        seed: 0,
        moving_goals: Some(moving.clone()),
    };
    let bad = DynaConfig {
        moving_goals: Some(MovingGoals { share: 2.0, ..moving.clone() }),
        ..config.clone()
    };
    let err = refresh_rounds(&bad, &start, &dir.join("bad"), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("dyna.moving_goals.share"), "{err}");
    let out = dir.join("dyna");
    let report = refresh_rounds(&config, &start, &out, &mut |_| {}).unwrap();
    let round = &report.rounds[0];
    assert_eq!(policies.reach.moving_goals.share, 0.0);
    assert_eq!(round.policies.reach.moving_goals, moving);
    assert_eq!(round.deployments.len(), 1);
    let samples = round.deployments[0].deployment.samples as usize;
    // Each 2 s episode gives its samples less the 0.99 s window and the last sample as rows.
    assert!(round.actuator.deployment_rows > 0 && round.actuator.deployment_rows < samples);
    assert_eq!(round.policies.runs.len(), 1);
    assert_eq!(round.tracking.learned.len(), 1);
    let tuned =
        load_policy(&out.join("round-1/policy").join(&round.policies.runs[0].weights), &[16, 16]);
    let first = load_policy(&policy_dir.join(&policies.runs[0].weights), &[16, 16]).unwrap();
    assert_ne!(excavo_rl::params::values(&tuned.unwrap().0), excavo_rl::params::values(&first.0));
    // A finished round is read back; a removed one reruns to the same numbers.
    assert_eq!(refresh_rounds(&config, &start, &out, &mut |_| {}).unwrap(), report);
    std::fs::remove_file(out.join("round-1/round.json")).unwrap();
    std::fs::remove_file(out.join("round-1/policy/trpo-seed-0.json")).unwrap();
    std::fs::remove_dir_all(out.join("round-1/actuator")).unwrap();
    assert_eq!(refresh_rounds(&config, &start, &out, &mut |_| {}).unwrap(), report);
    std::fs::remove_dir_all(&dir).unwrap();
}
