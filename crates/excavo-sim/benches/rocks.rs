//! The rock world's speed: one primitive (1.5 s of simulated time) pushing into the pile, with
//! the 60 rocks and with the default pile (target: at least 50x real time on one core,
//! i.e. under 30 ms), a 64x64 camera render (target: well under a primitive), and settling a new
//! pile.

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use excavo_sim::rocks::{BucketPose, Primitive, RocksConfig, RocksWorld, Stream};

/// A world with its bucket resting on the pile at x = 0.6, ready to dig.
fn ready(rocks: usize, seed: u64) -> RocksWorld {
    let mut config = RocksConfig::default();
    config.rocks.count = rocks;
    let mut w = RocksWorld::new(config, seed).unwrap();
    let top = w.path_surface(0.0)(0.6);
    w.move_to(BucketPose { x: 0.6, y: 0.0, z: top + 0.005, pitch: 0.0 }, 0.05, Stream::Discard)
        .unwrap();
    w
}

fn primitive(c: &mut Criterion) {
    let mut group = c.benchmark_group("rocks");
    group.sample_size(10);
    for rocks in [60, RocksConfig::default().rocks.count] {
        // Each iteration digs one primitive further: down, drag, down, drag... from a fresh
        // pile every 6 primitives so that the bucket stays in the pile.
        let script = [
            Primitive::ZMinus,
            Primitive::XMinus,
            Primitive::ZMinus,
            Primitive::XMinus,
            Primitive::XMinus,
            Primitive::ZPlus,
        ];
        let mut w = ready(rocks, 3);
        let mut k = 0;
        group.bench_function(format!("primitive_{rocks}_rocks"), |b| {
            // Only the primitives are timed, not the piles settled between them.
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    if k % script.len() == 0 || w.halted() {
                        w = ready(rocks, 3 + k as u64);
                    }
                    let start = Instant::now();
                    let e = w.execute(script[k % script.len()], Stream::Discard).unwrap();
                    total += start.elapsed();
                    std::hint::black_box(e.peak_force);
                    k += 1;
                }
                total
            })
        });
    }
    let w = ready(RocksConfig::default().rocks.count, 5);
    group.bench_function("camera_64x64", |b| b.iter(|| w.image()));
    group.bench_function("reset_settle_pile", |b| {
        let mut w = ready(RocksConfig::default().rocks.count, 5);
        let mut seed = 0;
        b.iter(|| {
            seed += 1;
            w.reset(seed).unwrap();
        })
    });
    group.finish();
}

criterion_group!(benches, primitive);
criterion_main!(benches);
