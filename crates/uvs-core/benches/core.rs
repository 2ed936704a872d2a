//! Per-tick cost of the estimators: one `paper` tick (2×2, r = 6, v = 2, RLS) and the base
//! estimators alone, in steady state on a ring.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Instant;
use uvs_core::delay::{
    CompensatorConfig, DelayCompensator, FitConfig, FrameFeatures, InitialJacobian, Method,
    OdometryReading, TargetConfig, TargetModel,
};
use uvs_core::estimator::{EstimatorSpec, JacobianEstimator};
use uvs_core::nalgebra::{Matrix2, Vector2};

/// A smooth non-linear "camera" so the Jacobian varies along the path.
fn image(p: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(
        0.4 * p.x + 0.05 * p.y + 1e-4 * p.x * p.y,
        -0.35 * p.y + 0.06 * p.x - 5e-5 * p.y * p.y,
    )
}

fn ring(k: u64) -> Vector2<f64> {
    let a = k as f64 * std::f64::consts::TAU / 100.0;
    Vector2::new(240.0 * a.sin(), 720.0 - 240.0 * a.cos())
}

fn config(method: Method) -> CompensatorConfig<2, 2> {
    CompensatorConfig {
        method,
        compensation: method.compensation(),
        estimator: EstimatorSpec::Rls {
            lambda: 0.9,
            p0: 0.01,
        },
        fit: FitConfig {
            degree: 2,
            window: 6,
            ..Default::default()
        },
        target: TargetConfig {
            model: TargetModel::ConstantAcceleration,
            window: 10,
            spacing: 1,
        },
        tracking: Default::default(),
        init: InitialJacobian::Guess(Matrix2::new(0.4, 0.05, 0.06, -0.35)),
        start: Default::default(),
        min_step_mm: 1.0,
        accumulate: false,
        max_delay_ticks: 16,
        alignment: Default::default(),
        age: Default::default(),
    }
}

fn bench_compensator(c: &mut Criterion) {
    const H: u64 = 2;
    for method in [
        Method::Traditional,
        Method::Smith,
        Method::Paper,
        Method::Tracking,
    ] {
        c.bench_function(&format!("{method} tick (2x2, r=6, v=2, h=2, rls)"), |b| {
            b.iter_custom(|iters| {
                let mut comp = DelayCompensator::new(config(method)).expect("valid config");
                // Warm up into steady state.
                let mut k = 0u64;
                let step = |comp: &mut DelayCompensator<2, 2>, k: u64| {
                    let s = k.saturating_sub(H);
                    let frame = FrameFeatures {
                        seq: s,
                        robot: Some(image(&ring(s))),
                        target: Some(image(&ring(s)) + Vector2::new(1.0, 1.0)),
                        arrival: None,
                    };
                    let odo = OdometryReading {
                        seq: k,
                        position: ring(k),
                    };
                    black_box(comp.step(Some(&frame).filter(|_| k >= H), &odo, None))
                };
                for _ in 0..50 {
                    step(&mut comp, k);
                    k += 1;
                }
                let start = Instant::now();
                for _ in 0..iters {
                    step(&mut comp, k);
                    k += 1;
                }
                start.elapsed()
            })
        });
    }
}

fn bench_base(c: &mut Criterion) {
    for spec in [
        EstimatorSpec::Broyden { alpha: 0.5 },
        EstimatorSpec::Rls {
            lambda: 0.9,
            p0: 0.01,
        },
        EstimatorSpec::Kalman {
            q: 1e-5,
            r: 0.5,
            p0: 0.01,
        },
    ] {
        let mut est = spec.build::<2, 2>(Matrix2::new(0.4, 0.05, 0.06, -0.35), 1.0);
        let mut k = 0u64;
        c.bench_function(&format!("{} update (2x2)", spec.name()), |b| {
            b.iter(|| {
                let dp = ring(k + 1) - ring(k);
                let df = image(&ring(k + 1)) - image(&ring(k));
                k += 1;
                black_box(est.update(&df, &dp))
            })
        });
    }
}

criterion_group!(benches, bench_compensator, bench_base);
criterion_main!(benches);
