//! Steps per second of the 2D RASSOR simulator (target: at least 10^6 on one core; the paper
//! reports about 10^5), digging with a scripted cycle so that the terrain deforms.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use excavo_sim::regolith::{Action2d, Config2d, Rassor2d};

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

criterion_group!(benches, steps);
criterion_main!(benches);
