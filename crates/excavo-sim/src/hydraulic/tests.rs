//! Behaviour tests of the M545 model: delays, dead-zones, coupling, rpm, temperature, kinematics,
//! determinism, recording and config errors.

use super::*;
use crate::{Error, rng_from_seed};

fn machine_with(config: M545Config, conditions: OperatingConditions) -> M545 {
    M545::new(config, conditions).unwrap()
}

/// Joints in the middle of their ranges, clear of the ground and cabin.
fn mid_conditions() -> OperatingConditions {
    OperatingConditions {
        initial_joints: [0.2, -1.6, 0.75, -0.6],
        ..OperatingConditions::default()
    }
}

/// True joint trajectory under a constant command for `steps` steps.
fn run_constant(machine: &mut M545, u: [f64; 4], steps: usize) -> Vec<[f64; 4]> {
    (0..steps)
        .map(|_| {
            machine.step(u);
            machine.true_joint_positions()
        })
        .collect()
}

#[test]
fn nominal_machine_is_valid_and_round_trips_through_toml() {
    let config = M545Config::default();
    config.validate().unwrap();
    let text = toml::to_string(&config).unwrap();
    let back: M545Config = toml::from_str(&text).unwrap();
    assert_eq!(back, config);
    let with_unknown = format!("{text}\n[extra]\nvalue = 1\n");
    let err = toml::from_str::<M545Config>(&with_unknown).unwrap_err();
    assert!(err.to_string().contains("extra"), "{err}");
}

#[test]
fn bad_configs_are_typed_errors_naming_the_field() {
    let mut config = M545Config::default();
    config.actuators.boom.delay_s = -0.1;
    match M545::new(config, OperatingConditions::default()) {
        Err(Error::InvalidConfig { field, .. }) => assert_eq!(field, "actuators.boom.delay_s"),
        other => panic!("expected InvalidConfig, got {other:?}"),
    }
    let mut config = M545Config::default();
    config.pump.supply_pressure_pa = f64::NAN;
    assert!(matches!(
        M545::new(config, OperatingConditions::default()),
        Err(Error::InvalidConfig { field, .. }) if field == "pump.supply_pressure_pa"
    ));
    let mut config = M545Config::default();
    config.linkages.dipper.four_bar.as_mut().unwrap().coupler_m = 5.0;
    assert!(matches!(
        M545::new(config, OperatingConditions::default()),
        Err(Error::InvalidConfig { field, .. }) if field == "linkages.dipper"
    ));
    let conditions =
        OperatingConditions { initial_joints: [0.2, 0.5, 0.5, 0.0], ..Default::default() };
    assert!(matches!(
        M545::new(M545Config::default(), conditions),
        Err(Error::InvalidConfig { field, .. }) if field == "conditions.initial_joints[1]"
    ));
}

#[test]
fn a_step_moves_nothing_before_the_delay_then_responds_first_order() {
    let config = M545Config::default();
    let delays = config.actuators.in_joint_order().map(|a| a.delay_s);
    for j in 0..4 {
        let mut machine = machine_with(config.clone(), mid_conditions());
        let start = machine.true_joint_positions();
        let mut u = [0.0; 4];
        u[j] = 0.6;
        let traj = run_constant(&mut machine, u, 300);
        let delay_steps = (delays[j] / STEP_S).round() as usize;
        for (k, q) in traj.iter().enumerate().take(delay_steps.saturating_sub(1)) {
            assert_eq!(
                q, &start,
                "joint {j} moved at step {k}, before its delay of {} s",
                delays[j]
            );
        }
        let vel: Vec<f64> = traj.windows(2).map(|w| (w[1][j] - w[0][j]) / STEP_S).collect();
        // Well after the pilot and mechanical lags, before any end stop.
        let window = delay_steps + 60;
        let steady = vel[window];
        assert!(steady > 0.0, "joint {j}: positive u must increase the joint position");
        let first_motion = vel.iter().position(|v| *v != 0.0).unwrap();
        assert!(
            first_motion + 1 >= delay_steps && first_motion <= delay_steps + 10,
            "joint {j}: {first_motion}"
        );
        // First-order rise: 63 % of the final speed within a few time constants after the delay,
        // never overshooting by more than the slow load and rpm drift.
        let rise = vel.iter().position(|v| *v >= 0.63 * steady).unwrap();
        assert!(rise <= delay_steps + 40, "joint {j}: 63 % reached at step {rise}");
        assert!(
            vel[delay_steps..window].iter().all(|v| *v <= 1.05 * steady && *v >= 0.0),
            "joint {j}"
        );
        assert!(
            vel[delay_steps..window].windows(2).all(|w| w[1] >= w[0] - 1e-3 * steady),
            "joint {j}: not monotone"
        );
    }
}

#[test]
fn setpoints_inside_the_dead_zone_produce_no_motion() {
    let config = M545Config::default();
    // Below the dead-zone even on warm oil (which narrows it).
    let u = config.actuators.in_joint_order().map(|a| 0.8 * a.dead_zone * 0.7);
    let mut machine = machine_with(config, mid_conditions());
    let start = machine.true_joint_positions();
    let traj = run_constant(&mut machine, u, 300);
    assert!(traj.iter().all(|q| *q == start));
    let neg = u.map(|x| -x);
    assert!(run_constant(&mut machine, neg, 300).iter().all(|q| *q == start));
}

#[test]
fn joints_moving_together_are_slower_and_the_engine_sags_then_recovers() {
    let config = M545Config::default();
    let speed_alone: Vec<f64> = (0..4)
        .map(|j| {
            let mut machine = machine_with(config.clone(), mid_conditions());
            let mut u = [0.0; 4];
            u[j] = 1.0;
            let traj = run_constant(&mut machine, u, 200);
            (traj[199][j] - traj[99][j]).abs()
        })
        .collect();
    let mut machine = machine_with(config.clone(), mid_conditions());
    let setpoint = machine.conditions().rpm_setpoint;
    let traj = run_constant(&mut machine, [1.0; 4], 200);
    let loaded_rpm = machine.readings().engine_rpm;
    for j in 0..4 {
        let together = (traj[199][j] - traj[99][j]).abs();
        assert!(
            together < 0.9 * speed_alone[j],
            "joint {j}: together {together} vs alone {}",
            speed_alone[j]
        );
    }
    assert!(loaded_rpm < setpoint - 20.0, "rpm under load {loaded_rpm}");
    run_constant(&mut machine, [0.0; 4], 600);
    let recovered = machine.readings().engine_rpm;
    assert!((recovered - setpoint).abs() < 1.0, "rpm after release {recovered}");
}

#[test]
fn warm_oil_moves_faster_and_without_temperature_dependence_nothing_changes() {
    let travel = |config: &M545Config, temp_c: f64| {
        let conditions = OperatingConditions { initial_oil_temp_c: temp_c, ..mid_conditions() };
        let mut machine = machine_with(config.clone(), conditions);
        let traj = run_constant(&mut machine, [0.0, 0.6, 0.0, 0.6], 200);
        [traj[199][1] - traj[0][1], traj[199][3] - traj[0][3]]
    };
    let config = M545Config::default();
    let (cold, hot) = (travel(&config, 15.0), travel(&config, 70.0));
    for i in 0..2 {
        assert!(hot[i] > 1.1 * cold[i], "hot {hot:?} vs cold {cold:?}");
    }
    let mut flat = config.clone();
    flat.oil.viscosity_per_k = 0.0;
    assert_eq!(travel(&flat, 15.0), travel(&flat, 70.0));
}

#[test]
fn gravity_makes_the_boom_fall_faster_than_it_rises() {
    let mut up = machine_with(M545Config::default(), mid_conditions());
    let mut down = machine_with(M545Config::default(), mid_conditions());
    let rise = run_constant(&mut up, [0.7, 0.0, 0.0, 0.0], 150);
    let fall = run_constant(&mut down, [-0.7, 0.0, 0.0, 0.0], 150);
    let q0 = mid_conditions().initial_joints[0];
    assert!(q0 - fall[149][0] > 1.05 * (rise[149][0] - q0));
}

#[test]
fn non_finite_commands_are_neutral_and_counted() {
    let mut machine = machine_with(M545Config::default(), mid_conditions());
    let start = machine.true_joint_positions();
    let traj =
        run_constant(&mut machine, [f64::NAN, f64::INFINITY, f64::NAN, f64::NEG_INFINITY], 100);
    assert!(traj.iter().all(|q| *q == start));
    assert_eq!(machine.rejected_commands(), 400);
    assert!(machine.readings().joint_pos.iter().all(|q| q.is_finite()));
}

#[test]
fn sensors_quantise_the_draw_wires_and_differentiate() {
    let mut machine = machine_with(M545Config::default(), mid_conditions());
    let r = (0..150).map(|_| machine.step([0.5, -0.5, 0.5, 0.5])).last().unwrap();
    for l in r.cylinder_m {
        let ticks = l / 1e-5;
        assert!((ticks - ticks.round()).abs() < 1e-6, "{l} is not a multiple of 0.01 mm");
    }
    let before = *machine.readings();
    let after = machine.step([0.5, -0.5, 0.5, 0.5]);
    for j in 0..4 {
        let diff = (after.joint_pos[j] - before.joint_pos[j]) / STEP_S;
        assert!((after.joint_vel[j] - diff).abs() < 1e-9);
    }
    let truth = machine.true_joint_positions();
    for (measured, true_q) in after.joint_pos.iter().zip(truth) {
        assert!((measured - true_q).abs() < 1e-4);
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    let kin = ArmKinematics::new(M545Config::default().geometry);
    let mut rng = rng_from_seed(7);
    use rand::RngExt;
    for _ in 0..50 {
        let q: [f64; 4] = std::array::from_fn(|j| {
            let g = kin.geometry();
            rng.random_range(g.joint_min[j]..g.joint_max[j])
        });
        let jac = kin.jacobian(&q);
        for j in 0..4 {
            let h = 1e-6;
            let (mut qp, mut qm) = (q, q);
            qp[j] += h;
            qm[j] -= h;
            let (p, m) = (kin.shovel_position(&qp), kin.shovel_position(&qm));
            for row in 0..2 {
                let fd = (p[row] - m[row]) / (2.0 * h);
                assert!(
                    (fd - jac[row][j]).abs() < 1e-6,
                    "q {q:?} joint {j}: {fd} vs {}",
                    jac[row][j]
                );
            }
        }
    }
}

#[test]
fn limits_and_collisions_are_detected() {
    let kin = ArmKinematics::new(M545Config::default().geometry);
    let clear = OperatingConditions::default().initial_joints;
    assert_eq!(kin.violation(&clear), None);
    assert_eq!(
        kin.violation(&[1.2, clear[1], clear[2], clear[3]]),
        Some(ArmViolation::JointLimit(0))
    );
    assert_eq!(
        kin.violation(&[clear[0], clear[1], 1.6, clear[3]]),
        Some(ArmViolation::JointLimit(2))
    );
    // Boom down, dipper pointing down: the shovel is below the ground.
    assert_eq!(kin.violation(&[-0.4, -0.6, 1.4, -0.5]), Some(ArmViolation::GroundCollision));
    // Boom up, dipper folded all the way in: the shovel swings into the cabin.
    assert_eq!(kin.violation(&[1.0, -2.65, 0.1, -1.5]), Some(ArmViolation::SelfCollision));
    // Gravity pulls the raised boom down (negative generalised force on joint 0).
    assert!(kin.gravity_forces(&[0.2, -1.6, 0.75, -0.6])[0] < 0.0);
}

fn collect_samples(
    config: &M545Config,
    seed: u64,
    duration_s: f64,
) -> (Vec<M545Sample>, CollectionSummary) {
    let mut machine = machine_with(config.clone(), OperatingConditions::default());
    let excitation = ExcitationConfig { duration_s, ..ExcitationConfig::default() };
    let mut samples = Vec::new();
    let summary = collect(&mut machine, &excitation, &mut rng_from_seed(seed), |s| {
        samples.push(*s);
        Ok(())
    })
    .unwrap();
    (samples, summary)
}

fn digest(samples: &[M545Sample]) -> u64 {
    // FNV-1a over the bits of every field.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for s in samples {
        let fields = [s.time_s, s.engine_rpm, s.oil_temp_c];
        for x in s.joint_pos.iter().chain(&s.joint_vel).chain(&s.valve_cmd).chain(&fields) {
            for b in x.to_bits().to_le_bytes() {
                h = (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
            }
        }
    }
    h
}

#[test]
fn collection_is_deterministic_for_a_seed() {
    let config = M545Config::default();
    let (a, _) = collect_samples(&config, 11, 30.0);
    let (b, _) = collect_samples(&config, 11, 30.0);
    let (c, _) = collect_samples(&config, 12, 30.0);
    assert_eq!(digest(&a), digest(&b));
    assert_ne!(digest(&a), digest(&c));
}

#[test]
fn collection_covers_the_joint_ranges_without_collisions() {
    let config = M545Config::default();
    let (samples, summary) = collect_samples(&config, 3, 600.0);
    assert_eq!(summary.samples, 60_000);
    assert_eq!(summary.collision_steps, 0, "{summary:?}");
    let g = &config.geometry;
    for j in 0..4 {
        let lo = samples.iter().map(|s| s.joint_pos[j]).fold(f64::INFINITY, f64::min);
        let hi = samples.iter().map(|s| s.joint_pos[j]).fold(f64::NEG_INFINITY, f64::max);
        let covered = (hi - lo) / (g.joint_max[j] - g.joint_min[j]);
        // Ten minutes with the operator's rests; the paper's two hours cover more (ours: 90 %
        // or more of every joint).
        assert!(covered > 0.35, "joint {j} covered {covered:.2} of its range");
    }
    // Setpoints use the whole range and the engine sags at times.
    assert!(samples.iter().any(|s| s.valve_cmd.iter().any(|u| u.abs() > 0.95)));
    assert!(samples.iter().any(|s| s.engine_rpm < 1780.0));
}

#[test]
fn variants_are_deterministic_valid_and_different() {
    let nominal = M545Config::default();
    let variation = VariationConfig::default();
    let a = nominal.sample_variant(&variation, &mut rng_from_seed(5)).unwrap();
    let b = nominal.sample_variant(&variation, &mut rng_from_seed(5)).unwrap();
    let c = nominal.sample_variant(&variation, &mut rng_from_seed(6)).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_ne!(a.actuators.telescope.delay_s, nominal.actuators.telescope.delay_s);
    assert_eq!(a.geometry.joint_min, nominal.geometry.joint_min);
    let bad = VariationConfig { hydraulics: f64::NAN, ..variation };
    assert!(nominal.sample_variant(&bad, &mut rng_from_seed(5)).is_err());
}

#[test]
fn logs_round_trip_and_damage_is_an_error_that_keeps_the_good_part() {
    let config = M545Config::default();
    let (samples, _) = collect_samples(&config, 21, 60.0);
    let dir = std::env::temp_dir().join(format!("excavo-m545-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m545.mcap");
    let machine =
        MachineRecord { config: config.clone(), conditions: OperatingConditions::default() };
    write_log(&path, &machine, &samples).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let log = read_log(&bytes).unwrap();
    assert_eq!(log.samples, samples);
    assert_eq!(log.machine, Some(machine));

    let truncated = &bytes[..bytes.len() * 2 / 3];
    assert!(matches!(read_log(truncated), Err(Error::DamagedLog { .. })));
    let crate::mcap_log::Salvaged { value: partial, damage } = read_log_salvage(truncated).unwrap();
    assert!(damage.is_some());
    assert!(!partial.samples.is_empty() && partial.samples.len() < samples.len());
    assert_eq!(partial.samples[..], samples[..partial.samples.len()]);

    // Every cut gives a typed error, never a panic; a flipped byte anywhere gives an error or,
    // where it hit only an index the reader skips, exactly the original samples: never wrong data.
    for cut in (0..bytes.len() - 1).step_by(bytes.len() / 97 + 1) {
        assert!(read_log(&bytes[..cut]).is_err(), "cut at {cut} read as whole");
    }
    let mut errors = 0;
    for pos in (0..bytes.len()).step_by(bytes.len() / 211 + 1) {
        let mut corrupt = bytes.clone();
        corrupt[pos] ^= 0x5a;
        match read_log(&corrupt) {
            Ok(log) => assert_eq!(log.samples, samples, "flip at {pos} changed the data silently"),
            Err(_) => errors += 1,
        }
    }
    assert!(errors > 0);
}

#[test]
fn the_papers_circle_start_is_reachable_without_violations() {
    // Fig. 8: a circle starting at x = 4.75 m, z = 0.69 m relative to the cabin.
    let kin = ArmKinematics::new(M545Config::default().geometry);
    let g = kin.geometry().clone();
    let grid = |j: usize, i: usize, n: usize| {
        g.joint_min[j] + (g.joint_max[j] - g.joint_min[j]) * i as f64 / (n - 1) as f64
    };
    let mut best = f64::INFINITY;
    for a in 0..25 {
        for b in 0..25 {
            for c in 0..8 {
                for d in 0..12 {
                    let q = [grid(0, a, 25), grid(1, b, 25), grid(2, c, 8), grid(3, d, 12)];
                    if kin.violation(&q).is_none() {
                        let p = kin.shovel_position(&q);
                        best = best.min(((p[0] - 4.75).powi(2) + (p[1] - 0.69).powi(2)).sqrt());
                    }
                }
            }
        }
    }
    assert!(best < 0.1, "closest allowed configuration is {best} m away");
}

#[test]
fn a_collected_recording_builds_the_actuator_dataset() {
    use super::actuator_data::{self, FEATURES, SplitConfig, TARGETS};
    let (samples, _) = collect_samples(&M545Config::default(), 5, 60.0);
    let d = actuator_data::build(&samples, &SplitConfig::default()).unwrap();
    // 20 blocks of 300 samples, 200 rows each: 16 train, 2 validation, 2 test.
    assert_eq!((d.train.len(), d.validation.len(), d.test.len()), (3200, 400, 400));
    assert_eq!(d.train.inputs.len(), 3200 * FEATURES);
    assert!(d.train.inputs.iter().chain(&d.test.inputs).all(|v| v.is_finite()));
    // The machine moves: every joint's velocity changes vary.
    let raw: Vec<f64> = d.targets.std.iter().map(|s| f64::from(*s)).collect();
    assert!(raw.iter().all(|s| *s > 1e-6 && *s != 1.0), "{raw:?}");
    assert_eq!(d.targets.mean.len(), TARGETS);
}

#[test]
fn ridge_beats_the_identity_on_held_out_blocks_of_a_recording() {
    use super::actuator_baselines::{Ridge, identity_rmse, rmse};
    use super::actuator_data::{self, SplitConfig};
    let (samples, _) = collect_samples(&M545Config::default(), 5, 300.0);
    let d = actuator_data::build(&samples, &SplitConfig::default()).unwrap();
    let ridge = Ridge::fit(&d.train, 1e-4).unwrap();
    let fitted = rmse(&d.test, &d.targets, |x, out| ridge.predict(x, out));
    let identity = identity_rmse(&d.test, &d.targets);
    let ratio: Vec<f64> = fitted.iter().zip(&identity).map(|(f, i)| f / i).collect();
    eprintln!("ridge / identity RMSE on the test blocks: {ratio:?}");
    assert!(ratio.iter().all(|r| *r < 1.0), "{ratio:?}");
}

#[test]
fn the_six_circles_lie_in_the_allowed_workspace() {
    use super::tracking::{joints_for, six_circles};
    let kin = ArmKinematics::new(M545Config::default().geometry);
    for circle in six_circles().unwrap() {
        let mut seed = OperatingConditions::default().initial_joints;
        for t in circle.targets.iter().step_by(50) {
            let q = joints_for(&kin, t.position, seed)
                .unwrap_or_else(|| panic!("{} at {:?} unreachable", circle.name, t.position));
            seed = q;
        }
    }
}

/// The IK baseline on the nominal machine with its table commissioned there, from where the
/// reference starts.
fn ik_on_machine(
    reference: &super::tracking::Trajectory,
) -> (super::ik_controller::IkController, M545) {
    use super::ik_controller::{FeedForwardTable, IkConfig, IkController};
    use super::tracking::joints_for;
    let config = M545Config::default();
    let kin = ArmKinematics::new(config.geometry.clone());
    let cylinders = CylinderMap::new(&config).unwrap();
    let q0 =
        joints_for(&kin, reference.start(), OperatingConditions::default().initial_joints).unwrap();
    let conditions = OperatingConditions { initial_joints: q0, ..OperatingConditions::default() };
    let ik = IkConfig::default();
    let posture =
        OperatingConditions { initial_joints: ik.commissioning.posture, ..conditions.clone() };
    let mut bench = machine_with(config.clone(), posture);
    let table =
        FeedForwardTable::commission(&mut bench, &kin, &cylinders, &ik.commissioning).unwrap();
    // Transport delay plus the pilot's lag to the dead zone: 0.3-0.9 s at the nominal machine.
    assert!(table.delay_steps.iter().all(|d| (25..=95).contains(d)), "{:?}", table.delay_steps);
    for j in 0..4 {
        for side in &table.points[j] {
            // The first level that moves sits past the 0.18 dead zone, within the breakaway band.
            let (speed, u) = side[0];
            assert!((0.18..0.4).contains(&u) && speed > 0.0, "joint {j}: {side:?}");
            assert!(side.windows(2).all(|w| w[0].0 <= w[1].0 && w[0].1 < w[1].1), "{side:?}");
        }
    }
    (IkController::new(kin, cylinders, table, ik), machine_with(config, conditions))
}

#[test]
fn the_ik_baseline_tracks_a_slow_line_and_a_slow_circle_on_the_machine_within_centimetres() {
    use super::tracking::{TargetSample, Trajectory, quintic, track};
    let circle = Trajectory::circle("slow", [4.75, 0.19], 0.5, 0.05, 2.0).unwrap();
    // A 0.6 m line down and out over 12 s, quintic-timed as the circles.
    let (start, offset, duration_s) = ([4.6, 0.5], [0.4, -0.45], 12.0);
    let n = (duration_s / STEP_S) as usize;
    let targets = (1..=n)
        .map(|k| {
            let (s, ds) = quintic(k as f64 / n as f64);
            TargetSample {
                position: [start[0] + s * offset[0], start[1] + s * offset[1]],
                velocity: [ds * offset[0] / duration_s, ds * offset[1] / duration_s],
            }
        })
        .collect();
    let line = Trajectory { name: "slow line".into(), hold_steps: 200, targets };
    for reference in [line, circle] {
        let (mut ik, mut machine) = ik_on_machine(&reference);
        let trace = track(&mut machine, &mut ik, &reference).unwrap();
        let m = trace.metrics();
        eprintln!("{}: {m:?}", reference.name);
        assert_eq!(trace.violation_steps, 0, "{}", reference.name);
        // 1.5 / 3.1 cm on the line and 1.5 / 5.0 cm on the circle when written.
        assert!(m.e_avg_m < 0.025 && m.e_max_m < 0.07, "{}: {m:?}", reference.name);
    }
}

#[test]
fn zero_setpoints_hold_the_machine_still() {
    use super::tracking::{Trajectory, ZeroSetpoints, joints_for, track};
    let config = M545Config::default();
    let kin = ArmKinematics::new(config.geometry.clone());
    let step = Trajectory::step([4.5, 0.0], [1.0, 0.0], 2.0, 10.0);
    let q0 = joints_for(&kin, step.start(), OperatingConditions::default().initial_joints).unwrap();
    let conditions = OperatingConditions { initial_joints: q0, ..OperatingConditions::default() };
    let mut machine = machine_with(config, conditions);
    let trace = track(&mut machine, &mut ZeroSetpoints, &step).unwrap();
    assert!(trace.commands.iter().all(|u| *u == [0.0; 4]));
    // Closed valves hold the arm: under a millimetre in 12 s.
    assert!(trace.displacement_m() < 1e-3, "moved {} m", trace.displacement_m());
    assert_eq!(trace.violation_steps, 0);
}

#[test]
fn the_operator_folds_the_arm_to_reach_the_bottom_of_the_booms_range() {
    // The bottom of the boom's range is clear of the ground and the cabin only with the dipper,
    // telescope and shovel folded; an operator who only raises the boom when the ground is near
    // never gets below -0.06 rad in 2 h.
    let config = M545Config::default();
    let (samples, summary) = collect_samples(&config, 1, 1800.0);
    assert_eq!(summary.collision_steps, 0, "{summary:?}");
    let lowest = samples.iter().map(|s| s.joint_pos[0]).fold(f64::INFINITY, f64::min);
    assert!(lowest < -0.25, "the boom went down to {lowest:.3} rad only");
    let folded = samples.iter().filter(|s| s.joint_pos[0] < -0.2);
    assert!(folded.clone().all(|s| s.joint_pos[1] < -2.0), "a low boom with the dipper out");
}
