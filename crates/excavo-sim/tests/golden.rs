//! Golden determinism digests: each simulator stepped from a fixed seed with fixed commands, its
//! state reduced to one FNV-1a digest of the bits, compared with a constant committed here. The
//! in-process determinism tests show a run repeats itself; these show that a commit did not
//! change the numbers (rapier's `snapshot_portability` does the same). A change that is meant to
//! alter a simulator's numbers updates the constant in the same commit, and says why.

use excavo_sim::hydraulic::{self, ExcitationConfig, M545, M545Config, OperatingConditions};
use excavo_sim::regolith::{Action2d, Command3d, Config2d, Config3d, Rassor2d, Rassor3d};
use excavo_sim::rocks::{Primitive, RocksConfig, RocksWorld, Stream};

/// FNV-1a over the bits of a stream of numbers.
struct Digest(u64);

impl Digest {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    fn eat(&mut self, values: impl IntoIterator<Item = f64>) {
        for v in values {
            for byte in v.to_bits().to_le_bytes() {
                self.0 ^= u64::from(byte);
                self.0 = self.0.wrapping_mul(0x100_0000_01b3);
            }
        }
    }
}

fn check(name: &str, got: u64, golden: u64) {
    assert_eq!(
        got, golden,
        "{name}: the simulator's numbers changed (digest {got:#018x}, committed {golden:#018x}); \
         if that is intended, update the constant in tests/golden.rs and say why in the commit"
    );
}

#[test]
fn m545_excitation_digest() {
    let mut machine = M545::new(M545Config::default(), OperatingConditions::default()).unwrap();
    let excitation = ExcitationConfig { duration_s: 10.0, ..Default::default() };
    let mut d = Digest::new();
    hydraulic::collect(&mut machine, &excitation, &mut excavo_sim::rng_from_seed(11), |s| {
        d.eat(s.joint_pos.into_iter().chain(s.joint_vel).chain(s.valve_cmd));
        d.eat([s.engine_rpm, s.oil_temp_c]);
        Ok(())
    })
    .unwrap();
    check("M545", d.0, GOLDEN_M545);
}

#[test]
fn rock_world_digest() {
    let mut world = RocksWorld::new(RocksConfig::default(), 7).unwrap();
    for p in [Primitive::ZMinus, Primitive::XMinus, Primitive::Wiggle, Primitive::PitchPlus] {
        world.execute(p, Stream::Discard).unwrap();
    }
    check("rocks", world.digest(), GOLDEN_ROCKS);
}

#[test]
fn rassor_2d_digest() {
    let mut sim = Rassor2d::new(Config2d::default(), 5).unwrap();
    let mut d = Digest::new();
    for k in 0..2000 {
        let r = sim.step(Action2d::ALL[(k / 3) % 7]);
        d.eat([r.x, r.pitch, r.power, r.used_ah]);
        d.eat(r.drum_heights.into_iter().chain(r.fill).chain(r.removed));
    }
    d.eat(sim.terrain().heights().iter().copied());
    check("RASSOR 2D", d.0, GOLDEN_RASSOR_2D);
}

#[test]
fn rassor_3d_digest() {
    let mut sim = Rassor3d::new(Config3d::default(), 3).unwrap();
    let mut d = Digest::new();
    let command = Command3d { wheel_speed: 0.8, arm_targets: [0.45, 0.5], drum_speed: 5.0 };
    for _ in 0..180 {
        let r = sim.step(&command);
        d.eat(r.position.into_iter().chain(r.euler).chain(r.arms).chain(r.drum_heights));
        d.eat(r.fill.into_iter().chain(r.currents).chain([r.power, r.used_ah]));
    }
    d.eat(sim.terrain().heights().iter().copied());
    check("RASSOR 3D", d.0, GOLDEN_RASSOR_3D);
}

// Recorded on x86_64 Linux, Rust 1.95, rapier 0.36.1 (commit of this file).
const GOLDEN_M545: u64 = 0x5f65_b4e3_3adb_18c3;
const GOLDEN_ROCKS: u64 = 0x37e0_634e_af4e_627c;
const GOLDEN_RASSOR_2D: u64 = 0xbdd2_c6fe_70c9_f25c;
const GOLDEN_RASSOR_3D: u64 = 0x299c_53c0_2e72_d1ed;
