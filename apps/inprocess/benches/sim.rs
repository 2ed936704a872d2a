//! Whole runs in one process: one 100-step `paper` run with direct features, and the default
//! sweep (7 delays × 5 methods × 20 seeds, direct features) on this machine's cores.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::{run_batch, run_lockstep};

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

fn bench(c: &mut Criterion) {
    let scenario = Scenario::from_toml(PAPER, &[]).expect("valid config");
    c.bench_function("paper run, 100 steps, direct", |b| {
        b.iter(|| black_box(run_lockstep(&scenario, Method::Paper, 1, false).expect("runs")))
    });
    let image = Scenario::from_toml(PAPER, &["run.features=\"image\"".into()]).expect("valid");
    c.bench_function("paper run, 100 steps, image 640x480 rgb", |b| {
        b.iter(|| black_box(run_lockstep(&image, Method::Paper, 1, false).expect("runs")))
    });
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let delays: Vec<Scenario> = (0..=6)
        .map(|h| Scenario::from_toml(PAPER, &[format!("run.delay_ticks={h}")]).expect("valid"))
        .collect();
    let mut group = c.benchmark_group("sweep");
    group.sample_size(10);
    group.bench_function("default sweep 7x5x20, direct", |b| {
        b.iter(|| {
            for s in &delays {
                black_box(run_batch(s, &Method::ALL, false, threads, &|| {}).expect("runs"));
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
