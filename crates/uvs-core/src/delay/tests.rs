use super::*;
use crate::estimator::EstimatorSpec;
use nalgebra::{Matrix2, Vector2};

fn config(method: Method) -> CompensatorConfig<2, 2> {
    CompensatorConfig {
        method,
        compensation: method.compensation(),
        estimator: EstimatorSpec::Rls {
            lambda: 0.9,
            p0: 1.0,
        },
        fit: FitConfig::default(),
        target: TargetConfig::default(),
        init: InitialJacobian::Explore(Matrix2::identity() * 20.0),
        min_step_mm: 0.5,
        max_delay_ticks: 8,
    }
}

#[test]
fn methods_parse_and_name_round_trip() {
    for m in Method::ALL {
        assert_eq!(m.name().parse::<Method>().unwrap(), m);
    }
    assert!("fast".parse::<Method>().is_err());
}

#[test]
fn odometry_ring_looks_up_by_sequence_number() {
    let mut ring = OdometryRing::<2>::new(4);
    for s in 0..10u64 {
        ring.push(OdometryReading {
            seq: s,
            position: Vector2::new(s as f64, 0.0),
        });
    }
    assert_eq!(ring.get(9).unwrap().x, 9.0);
    assert_eq!(ring.get(6).unwrap().x, 6.0);
    assert!(ring.get(5).is_none(), "evicted");
    assert!(ring.get(10).is_none(), "not yet");
}

#[test]
fn target_predictor_extrapolates_a_constant_velocity() {
    let mut p = TargetPredictor::<2>::new(TargetConfig {
        model: TargetModel::ConstantVelocity,
        window: 4,
    });
    for s in 0..6u64 {
        p.observe(s, Vector2::new(10.0 + 2.0 * s as f64, 5.0 - s as f64));
    }
    let (pos, motion) = p.predict(8).unwrap();
    assert!((pos - Vector2::new(26.0, -3.0)).norm() < 1e-9);
    assert!((motion - Vector2::new(2.0, -1.0)).norm() < 1e-9);
}

/// Drives a compensator on a linear camera (constant J) with delay h, robot moving along a
/// curve, and returns the estimate at the end.
fn run_linear(method: Method, h: u64) -> (Estimate<2, 2>, Matrix2<f64>, Vector2<f64>) {
    let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
    let mut comp = DelayCompensator::new(config(method)).unwrap();
    let mut frames = Vec::new();
    let mut p = Vector2::new(0.0, 0.0);
    let mut est = None;
    for k in 0..40u64 {
        frames.push(FrameFeatures {
            seq: k,
            robot: Some(j * p),
            target: Some(Vector2::new(100.0, 50.0)),
        });
        let frame = k.checked_sub(h).map(|s| frames[s as usize]);
        let e = comp.step(
            frame.as_ref(),
            &OdometryReading {
                seq: k,
                position: p,
            },
            None,
        );
        let a = k as f64 * 0.3;
        let dp = match e.phase {
            Phase::Explore(dp) => dp,
            Phase::Hold => Vector2::zeros(),
            Phase::Servo => Vector2::new(10.0 * a.cos(), 10.0 * a.sin()),
        };
        est = Some(e);
        p += dp;
    }
    (est.unwrap(), j, p)
}

#[test]
fn exploration_initialises_and_aligned_methods_find_the_true_jacobian() {
    for method in [Method::Aligned, Method::Smith, Method::Paper] {
        let (est, j, _) = run_linear(method, 3);
        assert_eq!(est.phase, Phase::Servo);
        assert!(
            (est.jacobian - j).norm() < 1e-6 * j.norm(),
            "{method}: {}",
            est.jacobian
        );
    }
}

#[test]
fn traditional_is_biased_by_the_delay_and_exact_without_it() {
    let (est, j, _) = run_linear(Method::Traditional, 3);
    assert!((est.jacobian - j).norm() > 0.1 * j.norm());
    let (est, j, _) = run_linear(Method::Traditional, 0);
    assert!(
        (est.jacobian - j).norm() < 1e-6 * j.norm(),
        "{} vs {}",
        est.jacobian,
        j
    );
}

#[test]
fn precompensation_predicts_the_current_image() {
    // The last motion was applied after the last estimate: compare with the position before it.
    let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
    let mut comp = DelayCompensator::new(config(Method::Smith)).unwrap();
    let h = 2u64;
    let mut frames = Vec::new();
    let mut p = Vector2::zeros();
    for k in 0..30u64 {
        frames.push(FrameFeatures {
            seq: k,
            robot: Some(j * p),
            target: None,
        });
        let frame = k.checked_sub(h).map(|s| frames[s as usize]);
        let e = comp.step(
            frame.as_ref(),
            &OdometryReading {
                seq: k,
                position: p,
            },
            None,
        );
        if k > 12 {
            assert!(
                (e.robot - j * p).norm() < 1e-6,
                "tick {k}: {} vs {}",
                e.robot,
                j * p
            );
        }
        p += match e.phase {
            Phase::Explore(dp) => dp,
            Phase::Hold => Vector2::zeros(),
            Phase::Servo => Vector2::new(8.0, 3.0 * (k as f64).sin()),
        };
    }
}

#[test]
fn collinear_exploration_is_retried_with_a_turned_plan() {
    // A robot that can only move along x during its first exploration: ΔP is singular, so the
    // compensator must not accept a Ĵ₀, and must explore again with another plan.
    let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
    let mut comp = DelayCompensator::new(config(Method::Paper)).unwrap();
    let mut p = Vector2::zeros();
    let mut frames = Vec::new();
    let mut servo_at = None;
    for k in 0..40u64 {
        frames.push(FrameFeatures {
            seq: k,
            robot: Some(j * p),
            target: None,
        });
        let frame = k.checked_sub(2).map(|s| frames[s as usize]);
        let e = comp.step(
            frame.as_ref(),
            &OdometryReading {
                seq: k,
                position: p,
            },
            None,
        );
        assert!(crate::all_finite(&e.jacobian));
        match e.phase {
            Phase::Explore(dp) if k < 2 => p += Vector2::new(dp.x, 0.0),
            Phase::Explore(dp) => p += dp,
            Phase::Hold => {}
            Phase::Servo => {
                servo_at.get_or_insert(k);
            }
        }
    }
    let servo_at = servo_at.expect("initialised on the second attempt");
    assert!(
        servo_at > 4,
        "first attempt must be rejected (servo at {servo_at})"
    );
    let e = comp.step(
        None,
        &OdometryReading {
            seq: 40,
            position: p,
        },
        None,
    );
    assert!(
        (e.base_jacobian - j).norm() < 1e-6 * j.norm(),
        "{}",
        e.base_jacobian
    );
}

#[test]
fn a_robot_that_never_moves_yields_no_nan() {
    let mut comp = DelayCompensator::new(config(Method::Paper)).unwrap();
    for k in 0..50u64 {
        let f = FrameFeatures {
            seq: k,
            robot: Some(Vector2::new(100.0, 100.0)),
            target: Some(Vector2::new(100.0, 100.0)),
        };
        let e = comp.step(
            Some(&f),
            &OdometryReading {
                seq: k,
                position: Vector2::zeros(),
            },
            None,
        );
        assert!(crate::all_finite(&e.jacobian) && crate::all_finite(&e.robot));
        assert!(crate::all_finite(&e.target) && crate::all_finite(&e.target_motion));
    }
}

#[test]
fn bad_fit_settings_are_rejected() {
    let mut c = config(Method::Paper);
    c.fit.degree = 6;
    c.fit.window = 6;
    assert!(matches!(
        DelayCompensator::new(c),
        Err(CompensatorError::BadFit { .. })
    ));
    let mut c = config(Method::Paper);
    c.init = InitialJacobian::Explore(Matrix2::new(1.0, 2.0, 2.0, 4.0));
    assert!(matches!(
        DelayCompensator::new(c),
        Err(CompensatorError::SingularMoves(2))
    ));
}
