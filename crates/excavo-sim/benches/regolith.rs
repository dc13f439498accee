//! Steps per second of the RASSOR simulators, digging so that the terrain deforms: the 2D one
//! (target: at least 10^6 on one core; the paper reports about 10^5) and the 3D one (target: at
//! least 20x real time at its 60 Hz physics rate, i.e. 1,200 steps/s).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use excavo_sim::regolith::{Action2d, Command3d, Config2d, Config3d, Rassor2d, Rassor3d};

fn steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("regolith2d");
    let n = 100_000u64;
    group.throughput(Throughput::Elements(n));
    group.sample_size(10);
    let script = [
        Action2d::LowerFront,
        Action2d::Forward,
        Action2d::Idle,
        Action2d::LowerRear,
        Action2d::Forward,
    ];
    group.bench_function("digging_steps", |b| {
        b.iter(|| {
            let mut sim = Rassor2d::new(Config2d::default(), 7).unwrap();
            let mut total = 0.0;
            for k in 0..n as usize {
                let r = sim.step(script[(k / 5) % script.len()]);
                total += r.removed[0] + r.power;
                if r.full || r.out_of_bounds {
                    sim = Rassor2d::new(Config2d::default(), k as u64).unwrap();
                }
            }
            total
        })
    });
    group.finish();
}

fn steps_3d(c: &mut Criterion) {
    let mut group = c.benchmark_group("regolith3d");
    let n = 600u64; // 10 s of simulated time
    group.throughput(Throughput::Elements(n));
    group.sample_size(10);
    group.bench_function("digging_while_driving_10s", |b| {
        b.iter(|| {
            let mut sim = Rassor3d::new(Config3d::default(), 3).unwrap();
            let cmd = Command3d { wheel_speed: 0.5, arm_targets: [0.55, 0.55], drum_speed: 3.0 };
            let mut total = 0.0;
            for _ in 0..n {
                let r = sim.step(&cmd);
                total += r.removed[0] + r.power;
            }
            total
        })
    });
    group.finish();
}

criterion_group!(benches, steps, steps_3d);
criterion_main!(benches);
