//! Speed of the M545 ground-truth model: steps per second, all four joints moving.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use excavo_sim::hydraulic::{M545, M545Config, OperatingConditions, modulated_sine};

fn bench_step(c: &mut Criterion) {
    let mut machine = M545::new(M545Config::default(), OperatingConditions::default()).unwrap();
    let mut k = 0u64;
    let mut group = c.benchmark_group("m545");
    group.throughput(Throughput::Elements(1));
    group.bench_function("step_4_joints", |b| {
        b.iter(|| {
            let t = k as f64 * 0.01;
            k += 1;
            let u = [0.0, 1.0, 2.0, 3.0].map(|p| 0.6 * modulated_sine(1.0, t, p, p / 7.0) + 0.2);
            std::hint::black_box(machine.step(u))
        })
    });
    group.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
