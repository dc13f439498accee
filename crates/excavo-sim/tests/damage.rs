//! Damaged logs, every kind: random truncations and byte flips never panic or abort, salvage
//! returns a prefix of the original (never an altered message), and a salvage that reports no
//! damage is the original; plus one test per way a log used to be read wrong (a chunk's messages
//! handed out before its CRC was checked, a size field that allocated exabytes, one bad message
//! ending the salvage, a flipped opcode or metadata digit read as whole, a damaged metadata
//! record failing the salvage, an empty topic reported missing).

use std::collections::BTreeMap;
use std::path::PathBuf;

use excavo_sim::hydraulic::{
    self, ExcitationConfig, M545, M545Config, M545Sample, MachineRecord, OperatingConditions,
};
use excavo_sim::mcap_log::{JsonMcapWriter, Salvaged};
use excavo_sim::regolith::{
    self, Action2d, Command3d, Config2d, Config3d, Rassor2d, Rassor2dLogWriter, Rassor3d,
    Rassor3dLogWriter, Sample2d, Sample3d, SimRecord2d, SimRecord3d,
};
use excavo_sim::rocks::{
    self, Capture, Primitive, RocksConfig, RocksLogWriter, RocksWorld, Stream, Trajectory,
};
use excavo_sim::{Error, rng_from_seed};
use rand::RngExt;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("excavo-damage-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("log.mcap")
}

fn m545_log() -> (Vec<u8>, Vec<M545Sample>, MachineRecord) {
    let config = M545Config::default();
    let conditions = OperatingConditions::default();
    let mut machine = M545::new(config.clone(), conditions.clone()).unwrap();
    // Several chunks of messages (256 KiB each, about 1,000 samples).
    let excitation = ExcitationConfig { duration_s: 30.0, ..Default::default() };
    let mut samples = Vec::new();
    hydraulic::collect(&mut machine, &excitation, &mut rng_from_seed(3), |s| {
        samples.push(*s);
        Ok(())
    })
    .unwrap();
    let record = MachineRecord { config, conditions };
    let path = temp("m545");
    hydraulic::write_log(&path, &record, &samples).unwrap();
    (std::fs::read(&path).unwrap(), samples, record)
}

fn rassor2d_log() -> (Vec<u8>, Vec<Sample2d>) {
    let config = Config2d::default();
    let mut sim = Rassor2d::new(config.clone(), 4).unwrap();
    let path = temp("r2d");
    let mut writer = Rassor2dLogWriter::create(&path, &SimRecord2d { config, seed: 4 }).unwrap();
    let mut samples = Vec::new();
    for k in 0..400 {
        let action = Action2d::ALL[k % 7];
        let sample = Sample2d { time_s: 0.1 * (k + 1) as f64, action, readings: sim.step(action) };
        writer.write_step(&sample).unwrap();
        samples.push(sample);
    }
    writer.write_terrain(40.0, sim.terrain()).unwrap();
    writer.finish().unwrap();
    (std::fs::read(&path).unwrap(), samples)
}

fn rassor3d_log() -> (Vec<u8>, Vec<Sample3d>) {
    let config = Config3d::default();
    let mut sim = Rassor3d::new(config.clone(), 2).unwrap();
    let path = temp("r3d");
    let mut writer = Rassor3dLogWriter::create(&path, &SimRecord3d { config, seed: 2 }).unwrap();
    let command = Command3d { wheel_speed: 0.5, arm_targets: [0.5, 0.5], drum_speed: 5.0 };
    let mut samples = Vec::new();
    for _ in 0..120 {
        let sample = Sample3d { command, readings: sim.step(&command) };
        writer.write_step(&sample).unwrap();
        samples.push(sample);
    }
    writer.write_terrain(2.0, sim.terrain()).unwrap();
    writer.finish().unwrap();
    (std::fs::read(&path).unwrap(), samples)
}

fn rocks_log() -> (Vec<u8>, Vec<Trajectory>) {
    let config = RocksConfig::default();
    let mut trajectories = Vec::new();
    for id in 0..2u32 {
        let mut w = RocksWorld::new(config, u64::from(id)).unwrap();
        let mut steps = vec![w.record_step(None, Capture::WithImage)];
        for p in [Primitive::ZMinus, Primitive::XMinus] {
            let e = w.execute(p, Stream::Discard).unwrap();
            steps.push(w.record_step(Some(&e), Capture::WithImage));
        }
        trajectories.push(Trajectory {
            id,
            seed: u64::from(id),
            policy: "random".into(),
            steps,
            jammed: false,
            mass: 0.01,
        });
    }
    let path = temp("rocks");
    let mut writer = RocksLogWriter::create(&path, &config).unwrap();
    for t in &trajectories {
        writer.write_trajectory(t).unwrap();
    }
    writer.finish().unwrap();
    (std::fs::read(&path).unwrap(), trajectories)
}

/// A log read as `(salvaged items, damage reported)`, `None` for an error.
type Read<'a, T> = &'a dyn Fn(&[u8]) -> Option<(Vec<T>, bool)>;

/// Truncations and flips of `bytes`: the salvage is a prefix of `original`, equal to it when no
/// damage is reported; `read` returns `(salvaged items, damage reported)`.
fn hammer<T: PartialEq + std::fmt::Debug>(
    kind: &str,
    bytes: &[u8],
    original: &[T],
    read: Read<'_, T>,
) {
    let whole = read(bytes).expect("the intact log reads");
    assert!(!whole.1, "{kind}: the intact log reports damage");
    assert_eq!(whole.0, original, "{kind}: the intact log reads back exactly");
    let mut rng = rng_from_seed(0xdead);
    let mut damaged = 0;
    for case in 0..400 {
        let mut corrupt = bytes.to_vec();
        let what = if case % 4 == 0 {
            let cut = rng.random_range(0..bytes.len());
            corrupt.truncate(cut);
            format!("cut at {cut}")
        } else {
            let pos = rng.random_range(0..bytes.len());
            let bit = 1u8 << rng.random_range(0..8);
            corrupt[pos] ^= bit;
            format!("bit {bit:#04x} flipped at {pos}")
        };
        let Some((items, reported)) = read(&corrupt) else {
            damaged += 1;
            continue; // an error: fine, nothing was returned
        };
        assert!(items.len() <= original.len(), "{kind}, {what}: more items than written");
        assert_eq!(items[..], original[..items.len()], "{kind}, {what}: salvage altered data");
        if reported {
            damaged += 1;
        } else {
            assert_eq!(
                items.len(),
                original.len(),
                "{kind}, {what}: no damage reported but items lost"
            );
        }
    }
    assert!(damaged > 300, "{kind}: only {damaged} of 400 damaged copies were noticed");
}

fn salvaged<V, T>(
    r: excavo_sim::Result<Salvaged<V>>,
    items: impl FnOnce(V) -> Vec<T>,
) -> Option<(Vec<T>, bool)> {
    r.ok().map(|s| (items(s.value), s.damage.is_some()))
}

#[test]
fn damaged_m545_logs_salvage_a_prefix_and_never_altered_samples() {
    let (bytes, samples, _) = m545_log();
    hammer("m545", &bytes, &samples, &|b| salvaged(hydraulic::read_log_salvage(b), |l| l.samples));
}

#[test]
fn damaged_rassor_logs_salvage_a_prefix_and_never_altered_samples() {
    let (bytes, samples) = rassor2d_log();
    hammer("rassor2d", &bytes, &samples, &|b| salvaged(regolith::read_log_2d(b), |l| l.samples));
    let (bytes, samples) = rassor3d_log();
    hammer("rassor3d", &bytes, &samples, &|b| salvaged(regolith::read_log_3d(b), |l| l.samples));
}

#[test]
fn damaged_rocks_logs_salvage_whole_trajectories_only() {
    let (bytes, trajectories) = rocks_log();
    hammer("rocks", &bytes, &trajectories, &|b| salvaged(rocks::read_log(b), |l| l.trajectories));
}

#[test]
fn a_height_image_that_does_not_decode_is_damage_that_keeps_the_trajectories_before_it() {
    let (_, mut trajectories) = rocks_log();
    assert!(trajectories[0].steps.iter().all(|s| s.height_image.is_some()));
    // The second trajectory's last height image claims more pixels than it has.
    let bad = trajectories[1].steps[2].height_image.as_mut().unwrap();
    bad.data.truncate(bad.data.len() - 1);
    let path = temp("rocks-height");
    let mut writer = RocksLogWriter::create(&path, &RocksConfig::default()).unwrap();
    for t in &trajectories {
        writer.write_trajectory(t).unwrap();
    }
    writer.finish().unwrap();
    let read = rocks::read_log(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(read.value.trajectories, trajectories[..1]);
    let damage = read.damage.unwrap().to_string();
    assert!(damage.contains(rocks::HEIGHT_TOPIC) && damage.contains("16UC1"), "{damage}");
}

/// Offsets of the records of a well-formed log: `(offset, opcode, length)`.
fn records(bytes: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, op, len));
        if op == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}

#[test]
fn a_chunk_whose_size_field_is_huge_is_damage_not_an_allocation() {
    let (bytes, samples, _) = m545_log();
    let chunks: Vec<_> = records(&bytes).into_iter().filter(|r| r.1 == 0x06).collect();
    assert!(chunks.len() >= 3, "the test log has several chunks of messages");
    let (at, _, _) = chunks[2];
    let mut corrupt = bytes.clone();
    // The uncompressed size is the third u64 of the chunk body.
    corrupt[at + 9 + 16..at + 9 + 24].copy_from_slice(&(u64::MAX / 4).to_le_bytes());
    let s = hydraulic::read_log_salvage(&corrupt).unwrap();
    match &s.damage {
        Some(Error::DamagedLog { offset, reason }) => {
            assert_eq!(*offset, at as u64);
            assert!(reason.contains("uncompressed"), "{reason}");
        }
        other => panic!("expected damage at the chunk, got {other:?}"),
    }
    assert!(!s.value.samples.is_empty());
    assert_eq!(s.value.samples[..], samples[..s.value.samples.len()]);
}

#[test]
fn a_flipped_byte_inside_a_chunk_hands_out_none_of_its_messages() {
    let (bytes, samples, _) = m545_log();
    let chunks: Vec<_> = records(&bytes).into_iter().filter(|r| r.1 == 0x06).collect();
    let (at, _, len) = chunks[2];
    let per_chunk = {
        let whole = hydraulic::read_log(&bytes).unwrap();
        assert_eq!(whole.samples.len(), samples.len());
        // Messages before the second chunk: cut the file there.
        let cut = hydraulic::read_log_salvage(&bytes[..at]).unwrap();
        cut.value.samples.len()
    };
    for pos in [at + 9 + 40, at + len / 2, at + len] {
        let mut corrupt = bytes.clone();
        corrupt[pos] ^= 0x01;
        let s = hydraulic::read_log_salvage(&corrupt).unwrap();
        assert!(matches!(s.damage, Some(Error::DamagedLog { offset, .. }) if offset == at as u64));
        assert_eq!(s.value.samples.len(), per_chunk, "flip at {pos}: only whole chunks before it");
        assert_eq!(s.value.samples[..], samples[..per_chunk]);
    }
}

#[test]
fn a_flipped_chunk_opcode_is_damage_even_for_a_strict_read() {
    let (bytes, samples, _) = m545_log();
    let chunks: Vec<_> = records(&bytes).into_iter().filter(|r| r.1 == 0x06).collect();
    let mut corrupt = bytes.clone();
    corrupt[chunks[2].0] = 0x42;
    assert!(matches!(hydraulic::read_log(&corrupt), Err(Error::DamagedLog { .. })));
    let s = hydraulic::read_log_salvage(&corrupt).unwrap();
    assert!(s.value.samples.len() < samples.len());
}

#[test]
fn metadata_is_checked_and_its_damage_keeps_every_sample() {
    let (bytes, samples, record) = m545_log();
    let meta = records(&bytes).into_iter().find(|r| r.1 == 0x0C).unwrap();
    // A digit of the JSON changed: the checksum notices.
    let json_start =
        bytes[meta.0..meta.0 + meta.2].windows(9).position(|w| w == b"\"geometry").unwrap();
    let mut corrupt = bytes.clone();
    let digit = (meta.0 + json_start..meta.0 + meta.2)
        .find(|&i| corrupt[i].is_ascii_digit() && corrupt[i] != b'9')
        .unwrap();
    corrupt[digit] += 1;
    assert!(matches!(hydraulic::read_log(&corrupt), Err(Error::DamagedLog { .. })));
    let s = hydraulic::read_log_salvage(&corrupt).unwrap();
    assert!(s.damage.is_some() && s.value.machine.is_none(), "the changed config is not returned");
    assert_eq!(s.value.samples, samples, "every sample survives a damaged metadata record");
    let intact = hydraulic::read_log(&bytes).unwrap();
    assert_eq!(intact.machine, Some(record));
}

#[test]
fn a_message_that_does_not_decode_is_reported_and_the_ones_before_it_kept() {
    let path = temp("bad-message");
    let (_, samples, record) = m545_log();
    let mut writer = JsonMcapWriter::create(&path).unwrap();
    let topic = writer.add_topic(hydraulic::STATE_TOPIC, "excavo.m545.Sample", "{}").unwrap();
    writer.write_json_metadata(hydraulic::MACHINE_METADATA, &record).unwrap();
    for (i, s) in samples.iter().enumerate() {
        if i == 150 {
            writer.write(topic, i as u64, &BTreeMap::from([("not", "a sample")])).unwrap();
        }
        writer.write(topic, i as u64, s).unwrap();
    }
    writer.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let s = hydraulic::read_log_salvage(&bytes).unwrap();
    assert_eq!(s.value.samples[..], samples[..150]);
    match s.damage {
        Some(Error::DamagedLog { reason, .. }) => {
            assert!(reason.contains("message 150"), "{reason}")
        }
        other => panic!("expected a damaged message, got {other:?}"),
    }
}

#[test]
fn an_intact_log_without_samples_is_empty_not_missing() {
    let path = temp("empty");
    let (_, _, record) = m545_log();
    hydraulic::write_log(&path, &record, &[]).unwrap();
    let log = hydraulic::read_log(&std::fs::read(&path).unwrap()).unwrap();
    assert!(log.samples.is_empty());
    assert_eq!(log.machine, Some(record));
    // A log of another kind lacks the topic altogether: that is the missing-topic error.
    let (bytes, _) = rassor2d_log();
    assert!(matches!(hydraulic::read_log(&bytes), Err(Error::MissingTopic { .. })));
}
