//! egli-m545's actuator-model stage on a short recording of the ground-truth machine: the MLP
//! learns (beats the identity on held-out blocks), the learned simulator holds still where the
//! recording does, the file carries the normalisation it was trained with, and a rerun resumes
//! from the checkpoint to the same result.

use excavo_rl::tasks::m545_actuator::{
    ActuatorTraining, load_actuator_model, train_actuator_model,
};
use excavo_rl::tasks::m545_sim::{ActuatorModel, EndStops, HISTORY_LEN, SampleHistory, step_arms};
use excavo_sim::hydraulic::{
    ArmKinematics, DatasetConfig, ExcitationConfig, M545Config, collect_dataset,
};

#[test]
fn the_actuator_mlp_learns_and_its_file_carries_its_normalisation() {
    let dir = std::env::temp_dir().join(format!("excavo-m545-actuator-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("m545.mcap");
    let data = DatasetConfig {
        seed: 2,
        machine: Default::default(),
        conditions: Default::default(),
        excitation: ExcitationConfig { duration_s: 240.0, ..ExcitationConfig::default() },
    };
    collect_dataset(&data, &log, &mut |_| {}).unwrap();
    let mut config = ActuatorTraining { hidden: vec![64, 64], ..ActuatorTraining::default() };
    config.fit.epochs = 20;
    config.fit.patience = None;
    let report = train_actuator_model(&config, &log, &[], &dir, &mut |_| {}).unwrap();
    // 24,000 samples in 20 blocks of 1,200: 1,100 rows each, 16 / 2 / 2 blocks.
    assert_eq!(report.rows, [17600, 2200, 2200]);
    assert_eq!(report.fit.epochs.len(), 20);
    for j in 0..4 {
        assert!(
            report.mlp_rmse[j] < report.identity_rmse[j],
            "joint {j}: MLP {:?} identity {:?}",
            report.mlp_rmse,
            report.identity_rmse
        );
        assert!(report.ridge_rmse[j] < report.identity_rmse[j], "{report:?}");
    }
    // The operator's rests: wherever the recording holds still with closed valves, the learned
    // simulator started from the recorded second before holds still too.
    let samples = excavo_sim::hydraulic::read_log(&excavo_sim::mcap_log::read_file(&log).unwrap())
        .unwrap()
        .samples;
    let model = ActuatorModel::load(&dir.join(&report.weights), &[64, 64]).unwrap();
    assert!(model.has_still_head());
    let kin = ArmKinematics::new(M545Config::default().geometry);
    let stops = EndStops::of(&M545Config::default().geometry);
    let rests: Vec<usize> = (HISTORY_LEN..samples.len())
        .filter(|&t| {
            samples[t + 1 - HISTORY_LEN..=t]
                .iter()
                .all(|s| s.valve_cmd == [0.0; 4] && s.joint_vel == [0.0; 4])
        })
        .step_by(HISTORY_LEN)
        .collect();
    assert!(rests.len() >= 3, "{} rests in 4 minutes", rests.len());
    for &t in &rests {
        let mut history = SampleHistory::from_samples(&samples[..=t]).unwrap();
        let start = kin.shovel_position(&history.now().joint_pos);
        let mut features = Vec::new();
        for _ in 0..1000 {
            step_arms(&model, &stops, &mut [&mut history], &mut features).unwrap();
        }
        let end = kin.shovel_position(&history.now().joint_pos);
        let moved = (end[0] - start[0]).hypot(end[1] - start[1]);
        assert!(moved <= 0.02, "rest at sample {t}: the contact moved {moved} m in 10 s");
    }
    assert!(report.still_accuracy.unwrap() > 0.8, "{:?}", report.still_accuracy);
    assert!(report.simulator_rmse.is_some() && report.rest.contact_m.len() == 12);
    let (mlp, inputs, targets) =
        load_actuator_model(&dir.join(&report.weights), &[64, 64]).unwrap();
    assert_eq!(inputs.mean.len(), 186);
    assert_eq!(targets.mean.len(), 4);
    assert_eq!(mlp.layers.len(), 2, "two hidden blocks");
    assert!(load_actuator_model(&dir.join(&report.weights), &[128, 128, 128]).is_err());
    // The checkpoint holds every epoch: a rerun resumes from it to the same report.
    assert_eq!(train_actuator_model(&config, &log, &[], &dir, &mut |_| {}).unwrap(), report);
    // Bad settings are errors naming the field.
    let bad = ActuatorTraining { ridge_lambda: -1.0, ..config.clone() };
    let err = train_actuator_model(&bad, &log, &[], &dir, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("ridge_lambda"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
