//! The rock world's physics, primitives, determinism and recording, on small seeded piles.

use excavo_sim::Error;
use excavo_sim::rocks::{
    BucketPose, Capture, Primitive, PrimitiveParams, RocksConfig, RocksLogWriter, RocksWorld,
    Stream, Trajectory, read_log,
};

fn world(seed: u64) -> RocksWorld {
    RocksWorld::new(RocksConfig::default(), seed).unwrap()
}

/// Lowers the bucket onto the pile at x = 0.6 and pushes it down with -z primitives until its
/// command is `depth` below the surface; returns the executions' jam flag.
fn push_down(w: &mut RocksWorld, depth: f64) -> bool {
    let top = w.path_surface(0.0)(0.6);
    let approach =
        w.move_to(BucketPose { x: 0.6, y: 0.0, z: top + 0.01, pitch: 0.0 }, 0.05, Stream::Discard);
    assert!(!approach.unwrap().jammed);
    while w.command().z > top - depth + 1e-9 {
        if w.execute(Primitive::ZMinus, Stream::Discard).unwrap().jammed {
            return true;
        }
    }
    false
}

/// A scripted dig like the paper's Follow baseline, steered by the measured pose along a path
/// that descends to `depth` below the surface over the first 6 cm, drags to x = 0.45 and curls.
/// Returns (jammed, peak force).
fn scripted_dig(w: &mut RocksWorld, depth: f64) -> (bool, f64) {
    let profile = w.path_surface(0.0);
    let top = profile(0.6);
    w.move_to(BucketPose { x: 0.6, y: 0.0, z: top + 0.01, pitch: 0.0 }, 0.05, Stream::Discard)
        .unwrap();
    let target = |x: f64| profile(x) - depth * ((0.6 - x) / 0.06).clamp(0.0, 1.0);
    let mut peak: f64 = 0.0;
    for _ in 0..40 {
        let c = w.pose();
        let p = if c.x > 0.45 {
            let z = target(c.x - 0.015);
            if c.z > z + 0.0075 {
                Primitive::ZMinus
            } else if c.z < z - 0.0075 {
                Primitive::ZPlus
            } else {
                Primitive::XMinus
            }
        } else if c.pitch < 0.55 {
            Primitive::PitchPlus
        } else {
            break;
        };
        let e = w.execute(p, Stream::Discard).unwrap();
        peak = peak.max(e.peak_force);
        if e.jammed {
            return (true, peak);
        }
    }
    (false, peak)
}

#[test]
fn a_settled_pile_stays_at_rest() {
    // Every rock simulated (none held fixed), the bucket far above: nothing moves.
    let mut config = RocksConfig::default();
    config.rocks.active_margin = 10.0;
    let mut w = RocksWorld::new(config, 4).unwrap();
    assert!(
        w.rocks().len() >= config.rocks.count * 9 / 10,
        "{} rocks stayed in the bin",
        w.rocks().len()
    );
    let before = w.height_map(0.01).unwrap();
    w.hold(2.0, Stream::Discard).unwrap();
    let after = w.height_map(0.01).unwrap();
    let moved =
        before.heights.iter().zip(&after.heights).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(moved < 2e-3, "the surface moved by {moved} m");
    assert!(w.state().force_norm() < 1e-6);
    // The pile is as deep as the deep path needs: its drag runs 9 cm beneath the surface.
    let mean = after.heights.iter().sum::<f64>() / after.heights.len() as f64;
    assert!(mean > 0.10 && mean < 0.14, "mean pile height {mean}");
}

#[test]
fn every_primitive_moves_by_its_nominal_displacement_in_free_space() {
    let mut w = world(1);
    let params = PrimitiveParams::default();
    for p in Primitive::ALL {
        let start = w.pose();
        let commanded = w.command();
        let e = w.execute(p, Stream::Discard).unwrap();
        assert!(!e.jammed);
        assert!((e.duration - params.duration(p)).abs() < 1e-9);
        // Let the spring-damper come to rest, then compare with the nominal displacement.
        w.hold(0.5, Stream::Discard).unwrap();
        let end = w.pose();
        let expect = params.displacement(p);
        let moved = [end.x - start.x, end.y - start.y, end.z - start.z, end.pitch - start.pitch];
        let drift = [
            start.x - commanded.x,
            start.y - commanded.y,
            start.z - commanded.z,
            start.pitch - commanded.pitch,
        ];
        for k in 0..3 {
            assert!(
                (moved[k] - expect[k] + drift[k]).abs() < 5e-4,
                "{p:?} axis {k}: {moved:?} vs {expect:?}"
            );
        }
        assert!((moved[3] - expect[3] + drift[3]).abs() < 5e-3, "{p:?} pitch: {moved:?}");
        // Nothing touches the bucket up here.
        assert!(e.peak_force < 0.05, "{p:?} felt {} N in free space", e.peak_force);
    }
}

#[test]
fn pushing_into_the_pile_meets_a_force_that_opposes_the_motion() {
    for seed in 0..3 {
        let mut w = world(seed);
        assert!(!push_down(&mut w, 0.03));
        let down = w.state();
        assert!(down.force[2] > 3.0, "seed {seed}, pushing down: {:?}", down.force);
        // Dragging in -x loads the bucket in +x (from wherever the push left the x force: the
        // inclined floor pressed into the pile can feel a -x push).
        let e = w.execute(Primitive::XMinus, Stream::Discard).unwrap();
        assert!(!e.jammed);
        let rise = e.after.force[0] - down.force[0];
        assert!(
            rise > 1.0,
            "seed {seed}, dragging in -x: Fx {:?} -> {:?}",
            down.force,
            e.after.force
        );
    }
}

#[test]
fn a_deep_push_jams_and_a_shallow_one_does_not() {
    let mut deep_jams = 0;
    for seed in 0..3 {
        assert!(!push_down(&mut world(seed), 0.02), "seed {seed}: a 2 cm push jammed");
        // The pile is about 8 cm deep: this command reaches 12 cm into the floor.
        deep_jams += usize::from(push_down(&mut world(seed), 0.2));
    }
    assert_eq!(deep_jams, 3, "only {deep_jams} of 3 pushes through the pile jammed");
}

#[test]
fn deeper_digs_jam_more_often() {
    // Six piles: a shallow dig jams on about half of them (as the paper's Follow on its shallow
    // path), a deep one on nearly all.
    let (mut shallow, mut deep) = (0, 0);
    for seed in 0..6 {
        let (jammed, peak) = scripted_dig(&mut world(seed), 0.03);
        assert!(peak > 3.0, "seed {seed}: the shallow dig felt only {peak} N");
        shallow += usize::from(jammed);
        deep += usize::from(scripted_dig(&mut world(seed), 0.09).0);
    }
    assert!(
        shallow <= 4 && deep >= 5 && deep >= shallow + 2,
        "jams: {shallow} of 6 shallow digs, {deep} of 6 deep ones"
    );
}

#[test]
fn a_wiggle_lowers_the_force_of_the_following_drag() {
    // The paper's premise: wiggling loosens the rocks around a loaded bucket. Same pile, same
    // depth: drag -x twice, with or without a wiggle first. A wiggle that itself jams counts
    // against the premise.
    // 3 cm deep: with the 20 N halt a wiggle 4 cm deep jams in 3 of these 6 piles (it did in at
    // most 2 with the earlier 40 N halt), 3 cm deep in 1, and the premise is about a loaded
    // bucket that can still wiggle.
    let depth = 0.03;
    let (mut straight, mut wiggled, mut wiggle_jams) = (0.0, 0.0, 0);
    let seeds = 0..6u64;
    let n = seeds.clone().count();
    for seed in seeds {
        let drag = |w: &mut RocksWorld| {
            let mut peak: f64 = 0.0;
            for _ in 0..2 {
                let e = w.execute(Primitive::XMinus, Stream::Discard).unwrap();
                peak = peak.max(e.peak_force);
            }
            peak
        };
        let mut a = world(seed);
        assert!(!push_down(&mut a, depth));
        let plain = drag(&mut a);
        let mut b = world(seed);
        assert!(!push_down(&mut b, depth));
        if b.execute(Primitive::Wiggle, Stream::Discard).unwrap().jammed {
            wiggle_jams += 1;
            continue;
        }
        straight += plain;
        wiggled += drag(&mut b);
    }
    assert!(wiggle_jams <= n / 3, "{wiggle_jams} of {n} wiggles jammed");
    let kept = (n - wiggle_jams) as f64;
    let (straight, wiggled) = (straight / kept, wiggled / kept);
    assert!(
        wiggled < 0.9 * straight,
        "mean drag peak {wiggled:.1} N after a wiggle vs {straight:.1} N without"
    );
}

#[test]
fn same_seed_and_actions_give_a_bitwise_identical_world() {
    let run = |seed: u64| {
        let mut w = world(seed);
        let mut digests = vec![w.digest()];
        push_down(&mut w, 0.02);
        for p in [Primitive::XMinus, Primitive::Wiggle, Primitive::PitchPlus] {
            let e = w.execute(p, Stream::Keep).unwrap();
            digests.push(w.digest());
            digests.push(e.stream.iter().map(|s| s.state.force[2].to_bits()).fold(0, |a, b| a ^ b));
        }
        (digests, w.image())
    };
    let (a, image_a) = run(7);
    let (b, image_b) = run(7);
    assert_eq!(a, b);
    assert_eq!(image_a, image_b);
    let (c, _) = run(8);
    assert_ne!(a[0], c[0]);
}

/// A restored snapshot replays what followed it bit for bit, in contact and through a jam, and
/// another pile's snapshot is refused.
#[test]
fn a_restored_snapshot_reproduces_what_followed_it_bit_for_bit() {
    let mut w = world(7);
    push_down(&mut w, 0.02);
    let snap = w.snapshot();
    let follow = |w: &mut RocksWorld| {
        let mut out = Vec::new();
        for p in [Primitive::XMinus, Primitive::Wiggle, Primitive::ZMinus, Primitive::ZMinus] {
            match w.execute(p, Stream::Keep) {
                Ok(e) => out.push((e.after, e.jammed, w.digest(), e.stream.len())),
                Err(Error::Halted) => break,
                Err(e) => panic!("{e}"),
            }
        }
        (out, w.image())
    };
    let original = follow(&mut w);
    for _ in 0..2 {
        w.restore(&snap).unwrap();
        assert_eq!(follow(&mut w), original);
    }
    // A fresh world of the same pile, restored to the snapshot, follows the same way too.
    let mut other = world(7);
    other.restore(&snap).unwrap();
    assert_eq!(follow(&mut other), original);
    let mut elsewhere = world(8);
    assert!(elsewhere.restore(&snap).is_err());
}

#[test]
fn unreachable_poses_are_errors_and_nothing_moves() {
    let mut w = world(3);
    let digest = w.digest();
    let err = w
        .move_to(BucketPose { x: 1.4, y: 0.0, z: 0.1, pitch: 0.0 }, 0.05, Stream::Discard)
        .unwrap_err();
    assert!(matches!(err, Error::Unreachable { .. }), "{err}");
    assert_eq!(w.digest(), digest);
    let err =
        w.move_to(BucketPose { x: f64::NAN, ..w.command() }, 0.05, Stream::Discard).unwrap_err();
    assert!(matches!(err, Error::InvalidConfig { .. }), "{err}");
    // A home the arm cannot reach is refused before any pile is built.
    let mut config = RocksConfig::default();
    config.home.x = 1.5;
    let err = RocksWorld::new(config, 0).err().unwrap();
    assert!(matches!(err, Error::Unreachable { .. }), "{err}");
}

#[test]
fn a_jam_halts_the_arm_until_reset() {
    let mut w = world(1);
    // Straight down through the pile into the floor.
    let floor = BucketPose { x: 0.5, y: 0.0, z: -0.25, pitch: 0.0 };
    let e = w.move_to(floor, 0.05, Stream::Discard).unwrap();
    assert!(e.jammed);
    assert!(e.after.force_norm() > w.config().bucket.jam_force);
    assert!(e.after.force[2] > 0.0, "the floor pushes up: {:?}", e.after.force);
    assert!(w.halted());
    assert!(matches!(w.execute(Primitive::ZPlus, Stream::Discard), Err(Error::Halted)));
    assert_eq!(w.lift_and_weigh().unwrap().mass, 0.0);
    w.reset(1).unwrap();
    assert!(!w.halted());
    assert!(!w.execute(Primitive::ZPlus, Stream::Discard).unwrap().jammed);
}

#[test]
fn the_camera_sees_the_rocks_and_the_bucket() {
    let w = world(5);
    let image = w.image();
    let [width, height] = w.config().camera.resolution;
    assert_eq!((image.width, image.height, image.data.len()), (width, height, width * height * 3));
    // The middle of the image is the pile: coloured, lit pixels.
    let centre = image.pixel(width / 2, height / 2);
    assert!(centre.iter().any(|c| *c > 40), "{centre:?}");
    let distinct: std::collections::BTreeSet<[u8; 3]> =
        (0..width).map(|u| image.pixel(u, height / 2)).collect();
    assert!(distinct.len() > 10, "only {} colours across the middle row", distinct.len());
    let chw = image.to_chw();
    assert_eq!(chw.len(), 3 * width * height);
    assert!(chw.iter().all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn trajectories_round_trip_through_mcap_and_damage_keeps_complete_ones() {
    let dir = std::env::temp_dir().join(format!("excavo-rocks-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("rocks.mcap");
    let config = RocksConfig::default();
    let mut trajectories = Vec::new();
    for id in 0..3u32 {
        let mut w = RocksWorld::new(config, u64::from(id)).unwrap();
        let mut steps = vec![w.record_step(None, Capture::WithImage)];
        for p in [Primitive::ZMinus, Primitive::XMinus, Primitive::Wiggle] {
            let e = w.execute(p, Stream::Discard).unwrap();
            steps.push(w.record_step(Some(&e), Capture::WithImage));
        }
        let lift = w.lift_and_weigh().unwrap();
        trajectories.push(Trajectory {
            id,
            seed: u64::from(id),
            policy: "scripted".into(),
            steps,
            jammed: lift.jammed,
            mass: lift.mass,
        });
    }
    let mut writer = RocksLogWriter::create(&path, &config).unwrap();
    for t in &trajectories {
        writer.write_trajectory(t).unwrap();
    }
    writer.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let log = read_log(&bytes).unwrap();
    assert!(log.damage.is_none());
    assert_eq!(log.value.config, Some(config));
    assert_eq!(log.value.trajectories, trajectories);

    // Cut at every tenth of the file: never a panic; whatever is returned is whole and in order.
    let mut salvaged = 0;
    for cut in 1..10 {
        let part = &bytes[..bytes.len() * cut / 10];
        match read_log(part) {
            Ok(log) => {
                assert!(log.damage.is_some());
                for (got, want) in log.value.trajectories.iter().zip(&trajectories) {
                    assert_eq!(got, want);
                }
                salvaged = salvaged.max(log.value.trajectories.len());
            }
            Err(e) => assert!(matches!(e, Error::DamagedLog { .. }), "{e}"),
        }
    }
    assert!(salvaged >= 1, "a file cut at 90 % kept no trajectory");
    // Garbage is an error, not a panic.
    assert!(read_log(b"not an mcap file at all").is_err());
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0xff;
    let _ = read_log(&flipped);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Fig. 8's jam: the tooth in a concave block's notch catches the wall in front of it, and the
/// block goes with the bucket; over a block without the notch's walls (its base alone) the
/// same motion passes and the block stays.
#[test]
fn a_concave_block_catches_a_tooth() {
    use excavo_sim::rocks::PlacedRock;
    use excavo_sim::rocks::scene::{Part, concave_block};
    use rapier3d::prelude::{Pose, Vector};
    // 9 cm long, 4 deep, 5 high; the notch 3 cm wide (x 0.535 to 0.565) and 2.5 cm deep.
    let u = concave_block(0.09, 0.04, 0.05, 2, [0.8, 0.2, 0.1]);
    let base = vec![Part::cuboid([0.0, 0.0, -0.0125], [0.045, 0.02, 0.0125], [0.8, 0.2, 0.1])];
    let drag = |parts: Vec<Part>| -> (f64, f64) {
        let mut w = world(0);
        let pose = Pose::from_translation(Vector::new(0.55, 0.0, 0.0252));
        w.reset_with(vec![PlacedRock { parts, pose }]).unwrap();
        let before = w.rock_pose(0).unwrap().translation;
        // The middle tooth's tip (1.1 cm ahead of the lip, 0.5 cm below it at pitch 0) 5 mm
        // into the notch, 5 mm behind its -x wall.
        let over = BucketPose { x: 0.551, y: 0.0, z: 0.07, pitch: 0.0 };
        assert!(!w.move_to(over, 0.05, Stream::Discard).unwrap().jammed);
        let into = BucketPose { z: 0.0497, ..over };
        assert!(!w.move_to(into, 0.02, Stream::Discard).unwrap().jammed);
        let e = w.move_to(BucketPose { x: 0.531, ..into }, 0.02, Stream::Discard).unwrap();
        let after = w.rock_pose(0).unwrap().translation;
        (f64::from(before.x - after.x), e.peak_force)
    };
    // A constructed rock without parts, or at a pose that is not one, is refused.
    let mut w = world(0);
    let nowhere = Pose::from_translation(Vector::new(f32::NAN, 0.0, 0.1));
    for (parts, pose) in [(vec![], Pose::IDENTITY), (u.clone(), nowhere)] {
        let err = w.reset_with(vec![PlacedRock { parts, pose }]).unwrap_err().to_string();
        assert!(err.contains("pile[0]"), "{err}");
    }
    let (caught, force) = drag(u);
    let (passed, _) = drag(base);
    assert!(caught > 0.01, "the U block moved {caught} m with the bucket (peak {force} N)");
    assert!(passed.abs() < 0.002, "the base alone moved {passed} m");
}
