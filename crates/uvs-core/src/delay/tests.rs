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

/// A one-dimensional camera whose Jacobian varies with the robot's position: f(p) = 0.5 p +
/// 0.002 p², J(p) = 0.5 + 0.004 p. With Broyden's α = 1 in one dimension each aligned estimate is
/// the secant of its step, which for a quadratic f is J at the step's midpoint, exactly.
fn f1(p: f64) -> f64 {
    0.5 * p + 0.002 * p * p
}

fn j1(p: f64) -> f64 {
    0.5 + 0.004 * p
}

/// Runs `method` on [`f1`] with delay h: one exploratory move of 20 mm, then steps of Δ = 10 mm
/// every tick; returns the last estimate and p_k.
fn run_1d(method: Method, h: u64) -> (DelayCompensator<1, 1>, Estimate<1, 1>, f64) {
    use nalgebra::{Matrix1, Vector1};
    let config = CompensatorConfig::<1, 1> {
        method,
        compensation: method.compensation(),
        estimator: EstimatorSpec::Broyden { alpha: 1.0 },
        fit: FitConfig::default(),
        target: TargetConfig::default(),
        init: InitialJacobian::Explore(Matrix1::new(20.0)),
        min_step_mm: 0.5,
        max_delay_ticks: 8,
    };
    let mut comp = DelayCompensator::new(config).unwrap();
    let mut frames = Vec::new();
    let mut p = 0.0;
    let mut last = None;
    for k in 0..30u64 {
        frames.push(FrameFeatures {
            seq: k,
            robot: Some(Vector1::new(f1(p))),
            target: None,
        });
        let frame = k.checked_sub(h).map(|s| frames[s as usize]);
        let e = comp.step(
            frame.as_ref(),
            &OdometryReading {
                seq: k,
                position: Vector1::new(p),
            },
            None,
        );
        last = Some((e, p));
        p += match e.phase {
            Phase::Explore(dp) => dp.x,
            Phase::Hold => 0.0,
            Phase::Servo => 10.0,
        };
    }
    let (e, pk) = last.unwrap();
    (comp, e, pk)
}

/// Steps 2 and 3 of the paper, derived by hand on [`f1`] with Δ = 10 mm and h = 3: each aligned
/// estimate is Ĵ_s = J(p_s − Δ/2), fitted at p_s (eq. 9–10), so the fit is ĵ(p) = J(p − Δ/2) and
/// `paper` gives Ĵ_k = J(p_k − Δ/2) and, summing Ĵ(p_i)·Δ = J(midpoint of step i)·Δ over the
/// h steps since the frame, f̂_k = f(p_k) exactly. `smith` holds Ĵ_s = J(p_s − Δ/2), h steps
/// behind, and its prediction is off by the change of J.
#[test]
fn paper_fits_and_extrapolates_the_jacobian_smith_holds_the_newest() {
    assert_eq!(
        Method::Paper.compensation(),
        Compensation {
            align: true,
            fit: true,
            precompensate: true
        }
    );
    let h = 3;
    let (comp, paper, pk) = run_1d(Method::Paper, h);
    let (_, smith, pk_smith) = run_1d(Method::Smith, h);
    assert_eq!(pk, pk_smith, "both ran the same path");
    assert_eq!(paper.phase, Phase::Servo);
    let delta = 10.0;
    let ps = pk - h as f64 * delta;
    assert!(
        (paper.jacobian.x - j1(pk - delta / 2.0)).abs() < 1e-9,
        "paper Ĵ_k = {} vs J(p_k − Δ/2) = {}",
        paper.jacobian.x,
        j1(pk - delta / 2.0)
    );
    assert!(
        (paper.robot.x - f1(pk)).abs() < 1e-9,
        "paper f̂_k = {} vs f(p_k) = {}",
        paper.robot.x,
        f1(pk)
    );
    assert!((smith.jacobian.x - j1(ps - delta / 2.0)).abs() < 1e-9);
    // smith's f̂_k = f_s + Ĵ_s·hΔ misses f(p_k) by Σ (J(mid_i) − Ĵ_s)·Δ = 0.004·Δ²·(1 + 2 + 3).
    let miss = f1(pk) - smith.robot.x;
    assert!(
        (miss - 0.004 * delta * delta * 6.0).abs() < 1e-9,
        "smith misses by {miss}"
    );
    // The fit's window: r = 6 estimates, each at its frame's position p_s, one step apart.
    let window: Vec<(f64, f64)> = comp.fit().points().map(|(p, j)| (p.x, j.x)).collect();
    assert_eq!(window.len(), 6);
    for (i, &(p, j)) in window.iter().enumerate() {
        let want_p = ps - (5 - i) as f64 * delta;
        assert_eq!(p, want_p, "estimate {i} sits at p_s of its frame");
        assert!((j - j1(p - delta / 2.0)).abs() < 1e-9, "estimate {i}: {j}");
    }
}

/// The fit weights β_i = decay^age (eq. 10–11): a degree-0 fit is the weighted mean of the
/// window's estimates, the newest weighing most.
#[test]
fn the_fit_weights_newer_estimates_by_weight_decay() {
    let mut fit = JacobianFit::<2, 2>::new(FitConfig {
        degree: 0,
        window: 3,
        weight_decay: 0.5,
        min_spread_mm: 0.0,
        max_extrapolation: 2.5,
        anchored: false,
    });
    for (x, v) in [(0.0, 1.0), (10.0, 2.0), (20.0, 4.0)] {
        fit.push(Vector2::new(x, x), Matrix2::repeat(v));
    }
    // β = 0.25, 0.5, 1 for ages 2, 1, 0.
    let want = (0.25 * 1.0 + 0.5 * 2.0 + 1.0 * 4.0) / 1.75;
    let j = fit.eval(&Vector2::new(20.0, 20.0)).unwrap();
    assert!((j - Matrix2::repeat(want)).norm() < 1e-12, "{j} vs {want}");
    // A fourth estimate drops the oldest.
    fit.push(Vector2::new(30.0, 30.0), Matrix2::repeat(8.0));
    let want = (0.25 * 2.0 + 0.5 * 4.0 + 1.0 * 8.0) / 1.75;
    let j = fit.eval(&Vector2::new(0.0, 0.0)).unwrap();
    assert!((j - Matrix2::repeat(want)).norm() < 1e-12, "{j} vs {want}");
}

/// J(p) = [[0.5 + 0.0016 p_x, 0.1], [−0.05, −0.4 + 0.0012 p_y]]: linear in p.
fn linear_jacobian(p: &Vector2<f64>) -> Matrix2<f64> {
    Matrix2::new(0.5 + 0.0016 * p.x, 0.1, -0.05, -0.4 + 0.0012 * p.y)
}

/// A Jacobian linear in p is fitted exactly by degree 1 and extrapolated to a p beyond the
/// window (within `max_extrapolation` half-spreads); beyond that the fit holds its value at the
/// limit.
#[test]
fn the_fit_extrapolates_a_jacobian_linear_in_p_and_holds_beyond_its_limit() {
    let cfg = FitConfig {
        degree: 1,
        window: 4,
        weight_decay: 1.0,
        min_spread_mm: 1.0,
        max_extrapolation: 2.0,
        anchored: false,
    };
    let mut fit = JacobianFit::<2, 2>::new(cfg);
    for i in 0..4 {
        let p = Vector2::new(10.0 * i as f64, 100.0 - 5.0 * i as f64);
        fit.push(p, linear_jacobian(&p));
    }
    // Window x ∈ [0, 30] (centre 15, half-spread 15), y ∈ [85, 100] (centre 92.5, 7.5).
    let inside = Vector2::new(40.0, 80.0);
    let j = fit.eval(&inside).unwrap();
    assert!((j - linear_jacobian(&inside)).norm() < 1e-12, "{j}");
    // x = 100 is 5.67 half-spreads out: held at 15 + 2·15 = 45; y = 50 held at 92.5 − 2·7.5.
    let far = fit.eval(&Vector2::new(100.0, 50.0)).unwrap();
    let held = linear_jacobian(&Vector2::new(45.0, 77.5));
    assert!((far - held).norm() < 1e-12, "{far} vs {held}");
}
