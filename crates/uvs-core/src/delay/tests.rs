use super::*;
use crate::estimator::{EstimatorSpec, UpdateOutcome};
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
        tracking: Default::default(),
        init: InitialJacobian::Explore(Matrix2::identity() * 20.0),
        start: Default::default(),
        min_step_mm: 0.5,
        accumulate: false,
        max_delay_ticks: 8,
        alignment: Default::default(),
        age: Default::default(),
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
        spacing: 1,
    });
    for s in 0..6u64 {
        p.observe(s, Vector2::new(10.0 + 2.0 * s as f64, 5.0 - s as f64));
    }
    let (pos, motion) = p.predict(8).unwrap();
    assert!((pos - Vector2::new(26.0, -3.0)).norm() < 1e-9);
    assert!((motion - Vector2::new(2.0, -1.0)).norm() < 1e-9);
}

/// Points of several frames each (a high frame rate): a quadratic track is still predicted
/// exactly from the means, and the newest frame is the one not yet in a point.
#[test]
fn target_predictor_averages_spacing_frames_into_each_point() {
    let mut p = TargetPredictor::<2>::new(TargetConfig {
        model: TargetModel::ConstantAcceleration,
        window: 5,
        spacing: 4,
    });
    let track = |s: f64| Vector2::new(3.0 + 0.5 * s + 0.01 * s * s, 7.0 - 0.2 * s);
    for s in 0..42u64 {
        p.observe(s, track(s as f64));
    }
    assert_eq!(p.newest(), Some((41, track(41.0))));
    let (pos, motion) = p.predict(60).unwrap();
    // The mean of four frames of a quadratic is off its midpoint by a × var(t) = 0.01 × 1.25.
    let bias = Vector2::new(0.01 * 1.25, 0.0);
    assert!(
        (pos - track(60.0) - bias).norm() < 1e-6,
        "{pos} vs {}",
        track(60.0)
    );
    assert!(
        (motion - (track(61.0) - track(60.0))).norm() < 1e-6,
        "{motion}"
    );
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
            arrival: None,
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
            Phase::Hold | Phase::StartFailed => Vector2::zeros(),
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
            arrival: None,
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
            Phase::Hold | Phase::StartFailed => Vector2::zeros(),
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
            arrival: None,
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
            Phase::Hold | Phase::StartFailed => {}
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
            arrival: None,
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

/// A one-dimensional compensator with Broyden's α = 1 (each update is the secant of its step).
fn config_1d(method: Method, init: InitialJacobian<1, 1>) -> CompensatorConfig<1, 1> {
    CompensatorConfig {
        method,
        compensation: method.compensation(),
        estimator: EstimatorSpec::Broyden { alpha: 1.0 },
        fit: FitConfig::default(),
        target: TargetConfig::default(),
        tracking: Default::default(),
        init,
        start: Default::default(),
        min_step_mm: 0.5,
        accumulate: false,
        max_delay_ticks: 8,
        alignment: Default::default(),
        age: Default::default(),
    }
}

/// Runs `method` on [`f1`] with delay h: one exploratory move of 20 mm, then steps of Δ = 10 mm
/// every tick; returns the last estimate and p_k.
fn run_1d(method: Method, h: u64) -> (DelayCompensator<1, 1>, Estimate<1, 1>, f64) {
    use nalgebra::{Matrix1, Vector1};
    let mut comp = DelayCompensator::new(config_1d(
        method,
        InitialJacobian::Explore(Matrix1::new(20.0)),
    ))
    .unwrap();
    let mut frames = Vec::new();
    let mut p = 0.0;
    let mut last = None;
    for k in 0..30u64 {
        frames.push(FrameFeatures {
            seq: k,
            robot: Some(Vector1::new(f1(p))),
            target: None,
            arrival: None,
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
            Phase::Hold | Phase::StartFailed => 0.0,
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
            precompensate: true,
            track: false,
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

/// The true Jacobian of [`explore_losing`]'s camera.
const EXPLORED_J: Matrix2<f64> = Matrix2::new(0.5, 0.1, -0.05, -0.4);

/// Runs an exploration on [`EXPLORED_J`] with h = 2, the frames of the seqs for which `lost`
/// holds never delivered, the robot executing each commanded move through `execute(k, dp)`;
/// returns every tick's phase and Ĵ₀, the base Jacobian of the first tick that servos.
fn explore_losing(
    ticks: u64,
    lost: impl Fn(u64) -> bool,
    execute: impl FnMut(u64, Vector2<f64>) -> Vector2<f64>,
) -> (Vec<Phase<2>>, Option<Matrix2<f64>>) {
    explore(config(Method::Paper), ticks, linear_frames(lost), execute)
}

/// The frames of [`explore_losing`]: at tick k the frame of k − 2 on [`EXPLORED_J`], unless
/// `lost` holds for its seq.
fn linear_frames(
    lost: impl Fn(u64) -> bool,
) -> impl Fn(u64, &[Vector2<f64>]) -> Option<FrameFeatures<2>> {
    move |k, poses| {
        let s = k.checked_sub(2).filter(|&s| !lost(s))?;
        Some(FrameFeatures {
            seq: s,
            robot: Some(EXPLORED_J * poses[s as usize]),
            target: None,
            arrival: None,
        })
    }
}

/// Runs an exploration on the linear camera [`EXPLORED_J`]: at tick k the compensator takes
/// `frame(k, poses)` (poses: the robot's at ticks 0 … k), and the robot executes each commanded
/// move through `execute(k, dp)`. Returns every tick's phase and Ĵ₀, the base Jacobian of the
/// first tick that servos.
fn explore(
    config: CompensatorConfig<2, 2>,
    ticks: u64,
    frame: impl Fn(u64, &[Vector2<f64>]) -> Option<FrameFeatures<2>>,
    mut execute: impl FnMut(u64, Vector2<f64>) -> Vector2<f64>,
) -> (Vec<Phase<2>>, Option<Matrix2<f64>>) {
    let mut comp = DelayCompensator::new(config).unwrap();
    let (mut p, mut poses, mut phases, mut j0) = (Vector2::zeros(), Vec::new(), Vec::new(), None);
    for k in 0..ticks {
        poses.push(p);
        let odometry = OdometryReading {
            seq: k,
            position: p,
        };
        let e = comp.step(frame(k, &poses).as_ref(), &odometry, None);
        if let Phase::Explore(dp) = e.phase {
            p += execute(k, dp);
        }
        if e.phase == Phase::Servo && j0.is_none() {
            j0 = Some(e.base_jacobian);
        }
        phases.push(e.phase);
    }
    (phases, j0)
}

/// The moves actually made must span the plane with σ_min/σ_max of ΔP at least 1/10. Frames
/// come from tick 2 (h = 2): the robot holds still until then (sight before motion). A robot
/// that can move 1.9 mm in y at most (`move_ticks` 2): move (0, 20) at tick 3 makes 1.9 mm,
/// the rest (0, 18.1) is commanded at tick 4 and not made, the move ends at tick 5, and the
/// round's pairs (20, 0), (0, 1.9), (0, 0) (ratio 0.095) are refused once frame 5 is in (tick 7):
/// explored again with the plan turned by 45°, i.e. (20, 0)·R = (14.14, 14.14) and
/// (0, 20)·R = (−14.14, 14.14). With 2.1 mm (0.105) it is taken: the robot servos at tick 7.
#[test]
fn exploratory_moves_must_span_a_tenth_and_a_refused_plan_turns_by_45_degrees() {
    let capped = |cap: f64| {
        let mut y = 0.0f64;
        move |_: u64, dp: Vector2<f64>| {
            let dy = dp.y.clamp(-cap - y, cap - y);
            y += dy;
            Vector2::new(dp.x, dy)
        }
    };
    let config = CompensatorConfig {
        start: StartLimits {
            move_ticks: 2,
            ..Default::default()
        },
        ..config(Method::Paper)
    };
    let (refused, _) = explore(config.clone(), 12, linear_frames(|_| false), capped(1.9));
    assert_eq!(&refused[..2], &[Phase::Hold; 2], "no motion before a frame");
    assert_eq!(refused[2], Phase::Explore(Vector2::new(20.0, 0.0)));
    assert_eq!(refused[3], Phase::Explore(Vector2::new(0.0, 20.0)));
    assert!(
        matches!(refused[4], Phase::Explore(dp) if (dp - Vector2::new(0.0, 18.1)).norm() < 1e-9),
        "{:?}",
        refused[4]
    );
    assert_eq!(
        &refused[5..7],
        &[Phase::Hold, Phase::Hold],
        "waiting for the frames"
    );
    let r = 20.0 * std::f64::consts::FRAC_1_SQRT_2;
    let turned = |phase: &Phase<2>, want: Vector2<f64>| match phase {
        Phase::Explore(dp) => (dp - want).norm() < 1e-12,
        _ => false,
    };
    assert!(turned(&refused[7], Vector2::new(r, r)), "{:?}", refused[7]);
    let (taken, _) = explore(config, 12, linear_frames(|_| false), capped(2.1));
    assert_eq!(&taken[5..7], &[Phase::Hold, Phase::Hold]);
    assert_eq!(taken[7], Phase::Servo, "{taken:?}");
}

/// No frame ever shows the robot: it never moves, and the start fails at `max_ticks`.
/// Frames that stop after the first (seq 2, in at tick 4): the compensator holds for
/// end + max_delay_ticks + 1 = 11 ticks after the moves began (ticks 4 … 13) and explores
/// again at 14.
#[test]
fn no_frame_no_motion_and_a_round_restarts_when_its_frames_never_come() {
    let config = CompensatorConfig {
        start: StartLimits {
            max_ticks: 30,
            ..Default::default()
        },
        ..config(Method::Paper)
    };
    let (phases, _) = explore(config, 40, linear_frames(|_| true), |_, dp| dp);
    assert!(phases[..30].iter().all(|p| *p == Phase::Hold), "{phases:?}");
    assert!(
        phases[30..].iter().all(|p| *p == Phase::StartFailed),
        "{phases:?}"
    );
    let (phases, _) = explore_losing(16, |s| s > 2, |_, dp| dp);
    assert!(matches!(phases[2], Phase::Explore(_)));
    assert!(matches!(phases[3], Phase::Explore(_)));
    for (k, phase) in phases.iter().enumerate().take(14).skip(4) {
        assert_eq!(*phase, Phase::Hold, "tick {k}");
    }
    assert!(matches!(phases[14], Phase::Explore(_)), "{:?}", phases[14]);
}

/// A frame of the exploratory moves lost (frame 3, of ticks 2 … 4): once the moves' last is in
/// (frame 4, at tick 6), the lost one can never come (frames come in order), and a round of
/// moves starts at once rather than after the longest delay; its frames come, and the
/// robot servos once its last is in (frame 8 at tick 10).
#[test]
fn exploration_restarts_as_soon_as_one_of_its_frames_is_known_lost() {
    let (phases, _) = explore_losing(14, |s| s == 3, |_, dp| dp);
    assert!(matches!(phases[2], Phase::Explore(_)));
    assert!(matches!(phases[3], Phase::Explore(_)));
    for (k, phase) in phases.iter().enumerate().take(6).skip(4) {
        assert_eq!(*phase, Phase::Hold, "tick {k}");
    }
    assert!(matches!(phases[6], Phase::Explore(_)), "{:?}", phases[6]);
    assert!(matches!(phases[7], Phase::Explore(_)), "{:?}", phases[7]);
    assert_eq!(&phases[8..10], &[Phase::Hold, Phase::Hold], "{phases:?}");
    assert_eq!(phases[10], Phase::Servo, "{phases:?}");
}

/// The frame of the moves' last tick lost (frame 4, of ticks 2 … 4; a camera that skipped that
/// exposure): the robot holds still after its moves, so the first frame after it (frame 5, in
/// at tick 7) shows it where frame 4 would have, and with the odometry of tick 5 it completes
/// the pair: the robot servos at tick 7 with the exact Ĵ₀, without exploring again. Frames 4
/// and 5 both lost: frame 6 stands in (tick 8). Every frame from 4 on lost: explored again once
/// the longest delay is over (N + max_delay_ticks + 1 = 11 ticks after the start, tick 14).
#[test]
fn the_moves_last_frame_lost_is_stood_in_for_by_the_next() {
    let (phases, j0) = explore_losing(14, |s| s == 4, |_, dp| dp);
    assert_eq!(&phases[4..7], &[Phase::Hold; 3], "{phases:?}");
    assert_eq!(phases[7], Phase::Servo, "{phases:?}");
    let j0 = j0.expect("a Ĵ₀");
    assert!((j0 - EXPLORED_J).norm() < 1e-12, "{j0} vs {EXPLORED_J}");
    let (phases, j0) = explore_losing(14, |s| s == 4 || s == 5, |_, dp| dp);
    assert_eq!(&phases[4..8], &[Phase::Hold; 4], "{phases:?}");
    assert_eq!(phases[8], Phase::Servo, "{phases:?}");
    let j0 = j0.expect("a Ĵ₀");
    assert!((j0 - EXPLORED_J).norm() < 1e-12, "{j0} vs {EXPLORED_J}");
    let (phases, _) = explore_losing(16, |s| s >= 4, |_, dp| dp);
    assert_eq!(&phases[4..14], &[Phase::Hold; 10], "{phases:?}");
    assert!(matches!(phases[14], Phase::Explore(_)), "{phases:?}");
}

/// A base that cannot move sideways (a unicycle at 6° a tick, facing +y): each move is
/// commanded over several ticks toward its goal until half of it is made along its direction,
/// the round's every pair goes into a least-squares Ĵ₀, and the start completes: exact for
/// this linear camera, within 40 ticks.
#[test]
fn a_base_that_turns_slowly_completes_its_start() {
    use crate::drive::{UnicycleLimits, unicycle_step};
    let limits = UnicycleLimits {
        max_speed_mm: 32.0,
        max_turn_rad: 6f64.to_radians(),
    };
    let (mut heading, mut backward) = (std::f64::consts::FRAC_PI_2, false);
    let (phases, j0) = explore_losing(
        60,
        |_| false,
        |_, dp| {
            let Some(step) = unicycle_step(heading, &dp, &limits, backward) else {
                return Vector2::zeros();
            };
            let moved = step.displacement(heading);
            heading += step.turn_rad;
            backward = step.forward_mm < 0.0;
            moved
        },
    );
    let servo = phases
        .iter()
        .position(|p| *p == Phase::Servo)
        .expect("servos");
    assert!(servo < 40, "{phases:?}");
    let j0 = j0.expect("a Ĵ₀");
    assert!((j0 - EXPLORED_J).norm() < 1e-9, "{j0} vs {EXPLORED_J}");
}

/// Real time, frame ages estimated: the frame of capture c arrives at c + 2.4 (taken at tick
/// c + 3) and shows the robot at `shows(c)`. Returns every tick's phase and Ĵ₀.
fn explore_timed(ticks: u64, shows: impl Fn(u64) -> u64) -> (Vec<Phase<2>>, Option<Matrix2<f64>>) {
    let config = CompensatorConfig {
        alignment: Alignment::Estimated,
        ..config(Method::Paper)
    };
    let frame = |k: u64, poses: &[Vector2<f64>]| {
        let c = k.checked_sub(3)?;
        Some(FrameFeatures {
            seq: 0,
            robot: Some(EXPLORED_J * poses[shows(c) as usize]),
            target: None,
            arrival: Some(c as f64 + 2.4),
        })
    };
    explore(config, ticks, frame, |_, dp| dp)
}

/// Real time, ages estimated: the first frame is taken at tick 3, so the moves are made at
/// ticks 3 and 4; the exposure of tick 4 made before the robot's tick (a stale frame: it shows
/// the pose of tick 3), so the frames show the two moves as one step. The robot holds after its
/// moves, so a second still frame after that step (frame 6, taken at tick 9) tells the
/// round missed: another starts at tick 10, not once the longest delay is over, and its frames
/// lock the ages and give the exact Ĵ₀. Every frame on time: servo at tick 8.
#[test]
fn a_round_whose_frames_miss_a_move_is_explored_again_at_once() {
    let (phases, j0) = explore_timed(20, |c| if c == 4 { 3 } else { c });
    assert_eq!(&phases[..3], &[Phase::Hold; 3], "{phases:?}");
    assert!(matches!(phases[3], Phase::Explore(_)), "{phases:?}");
    assert!(matches!(phases[4], Phase::Explore(_)), "{phases:?}");
    assert_eq!(&phases[5..10], &[Phase::Hold; 5], "{phases:?}");
    assert!(matches!(phases[10], Phase::Explore(_)), "{phases:?}");
    assert!(matches!(phases[11], Phase::Explore(_)), "{phases:?}");
    assert_eq!(&phases[12..15], &[Phase::Hold; 3], "{phases:?}");
    assert_eq!(phases[15], Phase::Servo, "{phases:?}");
    let j0 = j0.expect("a Ĵ₀");
    assert!((j0 - EXPLORED_J).norm() < 1e-12, "{j0} vs {EXPLORED_J}");
    let (phases, j0) = explore_timed(10, |c| c);
    assert_eq!(phases[8], Phase::Servo, "{phases:?}");
    assert!((j0.expect("a Ĵ₀") - EXPLORED_J).norm() < 1e-12);
}

/// A lost frame before the moves' last merges two moves into one pair, which alone does not
/// span the plane: a round of moves starts again, and the pairs the first one did see join the
/// next one's, whose plan is turned so that losing any one of its frames still leaves pairs
/// that span. The moves are made at ticks 2 and 3 (the first frame is in at tick 2). Frame 2
/// lost: round 1 sees (3→4) = m₁ = (0, 20) only, is over once frame 4 is in (tick 6), and
/// round 2 (ticks 6, 7; turned by 135°, as 45° would move along m₁ should its frame 1 be lost)
/// completes at tick 10 with the least-squares Ĵ₀ of both rounds' pairs, exact for this linear
/// camera. Frames 3 and 7 lost, one in each round: round 1 sees (2→4) = m₀ + m₁, round 2
/// (6→8) = m₀' + m₁': together they span, and the robot servos at tick 10 rather than
/// exploring a third time.
#[test]
fn a_round_with_a_lost_frame_carries_its_pairs_into_the_next() {
    let (phases, j0) = explore_losing(16, |s| s == 2, |_, dp| dp);
    let r = 20.0 * std::f64::consts::FRAC_1_SQRT_2;
    assert_eq!(&phases[4..6], &[Phase::Hold; 2], "{phases:?}");
    assert!(
        matches!(phases[6], Phase::Explore(dp) if (dp - Vector2::new(-r, r)).norm() < 1e-12),
        "{phases:?}"
    );
    assert!(matches!(phases[7], Phase::Explore(_)), "{phases:?}");
    assert_eq!(&phases[8..10], &[Phase::Hold; 2], "{phases:?}");
    assert_eq!(phases[10], Phase::Servo, "{phases:?}");
    let j0 = j0.expect("a Ĵ₀");
    assert!((j0 - EXPLORED_J).norm() < 1e-12, "{j0} vs {EXPLORED_J}");

    let (phases, j0) = explore_losing(16, |s| s == 3 || s == 7, |_, dp| dp);
    assert!(matches!(phases[6], Phase::Explore(_)), "{phases:?}");
    assert!(matches!(phases[7], Phase::Explore(_)), "{phases:?}");
    assert_eq!(&phases[8..10], &[Phase::Hold; 2], "{phases:?}");
    assert_eq!(phases[10], Phase::Servo, "{phases:?}");
    let j0 = j0.expect("a Ĵ₀");
    assert!((j0 - EXPLORED_J).norm() < 1e-12, "{j0} vs {EXPLORED_J}");
}

proptest::proptest! {
    /// Whatever frames of the first 20 are lost, the exploration ends (by tick 60, every later
    /// round seeing all its frames), with the exact Ĵ₀ of this linear camera, and never
    /// explores again once it servos.
    #[test]
    fn any_lost_exploration_frames_still_give_the_exact_initial_jacobian(
        lost in proptest::collection::vec(proptest::bool::weighted(0.3), 20),
    ) {
        let (phases, j0) = explore_losing(60, |s| lost.get(s as usize) == Some(&true), |_, dp| dp);
        let servo = phases.iter().position(|p| *p == Phase::Servo);
        proptest::prop_assert!(servo.is_some(), "never servoed: {phases:?}");
        let servo = servo.unwrap_or_default();
        proptest::prop_assert!(phases[servo..].iter().all(|p| *p == Phase::Servo), "{phases:?}");
        let j0 = j0.unwrap_or_default();
        proptest::prop_assert!((j0 - EXPLORED_J).norm() < 1e-9 * EXPLORED_J.norm(), "{j0}");
    }
}

/// The traditional method pairs Δf_s (the frame's change) with the newest motion over as many
/// ticks, p_k − p_{k−(s−s')}. In one dimension with Broyden's α = 1 and growing steps
/// Δ_i = 10 + i, its estimate at tick k is (f(p_s) − f(p_{s−1})) / Δ_{k−1}, by hand, while the
/// aligned one is the secant of the frame's own step.
#[test]
fn traditional_pairs_the_frames_change_with_the_newest_motion() {
    use nalgebra::{Matrix1, Vector1};
    let h = 3u64;
    let run = |method: Method| {
        let mut comp =
            DelayCompensator::new(config_1d(method, InitialJacobian::Guess(Matrix1::new(0.5))))
                .unwrap();
        let mut ps = vec![0.0];
        let mut last = None;
        for k in 0..20u64 {
            let frame = k.checked_sub(h).map(|s| FrameFeatures {
                seq: s,
                robot: Some(Vector1::new(f1(ps[s as usize]))),
                target: None,
                arrival: None,
            });
            last = Some(comp.step(
                frame.as_ref(),
                &OdometryReading {
                    seq: k,
                    position: Vector1::new(ps[k as usize]),
                },
                None,
            ));
            ps.push(ps[k as usize] + 10.0 + k as f64);
        }
        (last.unwrap(), ps)
    };
    let (trad, ps) = run(Method::Traditional);
    let k = 19usize;
    let s = k - h as usize;
    let want = (f1(ps[s]) - f1(ps[s - 1])) / (ps[k] - ps[k - 1]);
    assert!(
        (trad.base_jacobian.x - want).abs() < 1e-12,
        "{} vs {want}",
        trad.base_jacobian.x
    );
    let (aligned, _) = run(Method::Aligned);
    let secant = (f1(ps[s]) - f1(ps[s - 1])) / (ps[s] - ps[s - 1]);
    assert!((aligned.base_jacobian.x - secant).abs() < 1e-12);
}

/// The oracle takes the true Jacobian and leaves what it sees where it saw it (it is given
/// undelayed frames; handed a delayed one it neither pre-compensates the robot nor predicts
/// the target). Methods without pre-compensation keep both in their frame too.
#[test]
fn the_oracle_and_the_unpredicted_methods_keep_what_they_see_where_they_saw_it() {
    let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
    let truth = Matrix2::new(0.6, 0.0, 0.0, -0.6);
    // 12 ticks along a straight line, each given the frame of tick k − 2 (robot and target
    // both moving) and the true Jacobian (which only the oracle may read).
    let straight = |method: Method| {
        let mut cfg = config(method);
        cfg.init = InitialJacobian::Guess(j);
        let mut comp = DelayCompensator::new(cfg).unwrap();
        let mut last = None;
        for k in 0..12u64 {
            let frame = k.checked_sub(2).map(|s| FrameFeatures {
                seq: s,
                robot: Some(j * Vector2::new(10.0 * s as f64, 5.0 * s as f64)),
                target: Some(Vector2::new(3.0 * s as f64, 100.0 - 2.0 * s as f64)),
                arrival: None,
            });
            last = Some(comp.step(
                frame.as_ref(),
                &OdometryReading {
                    seq: k,
                    position: Vector2::new(10.0 * k as f64, 5.0 * k as f64),
                },
                Some(&truth),
            ));
        }
        last.unwrap()
    };
    for method in [Method::Oracle, Method::Traditional, Method::Aligned] {
        let e = straight(method);
        let s = 9.0;
        assert_eq!(e.frame_seq, Some(9));
        assert!(
            (e.robot - j * Vector2::new(10.0 * s, 5.0 * s)).norm() < 1e-9,
            "{method}: {}",
            e.robot
        );
        assert!(
            (e.target - Vector2::new(3.0 * s, 100.0 - 2.0 * s)).norm() < 1e-9,
            "{method}: {}",
            e.target
        );
        if method == Method::Oracle {
            assert_eq!(e.jacobian, truth);
        } else {
            assert_ne!(e.jacobian, truth, "{method} reads no truth");
        }
    }
    assert!(Method::Oracle.is_oracle());
    assert!(Method::ALL.iter().filter(|m| m.is_oracle()).count() == 1);
    // A pre-compensating method predicts the target to now: on this straight track, exactly.
    let e = straight(Method::Smith);
    assert!(
        (e.target - Vector2::new(33.0, 78.0)).norm() < 1e-9,
        "smith: {}",
        e.target
    );
    assert!((e.target_motion - Vector2::new(3.0, -2.0)).norm() < 1e-9);
}

/// A frame handed over twice (or an older one after a newer) is taken once: the estimate is
/// the one of taking it once, and the report of the last update says what happened to it.
#[test]
fn a_frame_is_taken_once_and_the_last_outcome_is_reported() {
    let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
    let run = |twice: bool| {
        let mut cfg = config(Method::Paper);
        cfg.init = InitialJacobian::Guess(Matrix2::identity());
        let mut comp = DelayCompensator::new(cfg).unwrap();
        let mut e = None;
        for k in 0..15u64 {
            let p = Vector2::new(8.0 * k as f64, 3.0 * (k as f64).sin() * 10.0);
            let f = FrameFeatures {
                seq: k,
                robot: Some(j * p),
                target: Some(Vector2::new(k as f64, 2.0 * k as f64)),
                arrival: None,
            };
            let frames = if twice { vec![f, f] } else { vec![f] };
            e = Some(comp.step_frames(
                &frames,
                &OdometryReading {
                    seq: k,
                    position: p,
                },
                None,
            ));
        }
        (e.unwrap(), comp.last_outcome())
    };
    let (once, outcome) = run(false);
    let (twice, outcome_twice) = run(true);
    assert_eq!(once, twice);
    assert_eq!(outcome, Some(UpdateOutcome::Applied));
    assert_eq!(outcome_twice, Some(UpdateOutcome::Applied));
}

/// Methods without the fit keep the fit's window empty; a method with it fills it with one
/// estimate per applied update (r at most), and a skipped update adds none.
#[test]
fn only_fitting_methods_fill_the_window_and_only_with_applied_updates() {
    let (smith, _, _) = run_1d(Method::Smith, 3);
    assert!(smith.fit().is_empty());
    assert_eq!(smith.fit().len(), 0);
    let (paper, _, _) = run_1d(Method::Paper, 3);
    assert_eq!(paper.fit().len(), 6);
    assert!(!paper.fit().is_empty());
    let mut fit = JacobianFit::<2, 2>::new(FitConfig::default());
    fit.push(Vector2::new(1.0, 2.0), Matrix2::identity());
    assert_eq!(fit.len(), 1);
    fit.clear();
    assert!(fit.is_empty() && fit.eval(&Vector2::zeros()).is_none());
}

/// Anchored at the newest estimate, the fit supplies only the change of J since it:
/// Ĵ(p) = Ĵ_newest + ĵ(p) − ĵ(p_newest). On exact linear data that is J(p) again, and at
/// p_newest it is Ĵ_newest exactly even when the window's estimates disagree with a line.
#[test]
fn an_anchored_fit_adds_the_fitted_change_to_the_newest_estimate() {
    let cfg = FitConfig {
        degree: 1,
        window: 4,
        weight_decay: 1.0,
        min_spread_mm: 1.0,
        max_extrapolation: 2.5,
        anchored: true,
    };
    let mut fit = JacobianFit::<2, 2>::new(cfg);
    let ps: Vec<Vector2<f64>> = (0..4)
        .map(|i| Vector2::new(10.0 * i as f64, 5.0 * i as f64))
        .collect();
    for p in &ps {
        fit.push(*p, linear_jacobian(p));
    }
    let at = Vector2::new(45.0, 25.0);
    assert!((fit.eval(&at).unwrap() - linear_jacobian(&at)).norm() < 1e-12);
    // Off the line: the newest estimate is off by 0.1 in every element.
    let mut off = JacobianFit::<2, 2>::new(cfg);
    for (i, p) in ps.iter().enumerate() {
        let bump = if i == 3 { 0.1 } else { 0.0 };
        off.push(*p, linear_jacobian(p) + Matrix2::repeat(bump));
    }
    let newest = linear_jacobian(&ps[3]) + Matrix2::repeat(0.1);
    assert!((off.eval(&ps[3]).unwrap() - newest).norm() < 1e-12);
    // Elsewhere: the newest plus the fitted line's change from p_newest to p.
    let plain = {
        let mut f = JacobianFit::<2, 2>::new(FitConfig {
            anchored: false,
            ..cfg
        });
        for (i, p) in ps.iter().enumerate() {
            let bump = if i == 3 { 0.1 } else { 0.0 };
            f.push(*p, linear_jacobian(p) + Matrix2::repeat(bump));
        }
        f
    };
    let change = plain.eval(&at).unwrap() - plain.eval(&ps[3]).unwrap();
    assert!((off.eval(&at).unwrap() - (newest + change)).norm() < 1e-12);
}

/// With `model = "none"` the target stays where it was last seen, with no motion, however many
/// frames there are; the constant-acceleration model predicts a quadratic track exactly.
#[test]
fn the_target_models_none_and_constant_acceleration() {
    let track = |s: u64| {
        let t = s as f64;
        Vector2::new(5.0 + 2.0 * t + 0.25 * t * t, 40.0 - 0.5 * t * t)
    };
    let mut none = TargetPredictor::<2>::new(TargetConfig {
        model: TargetModel::None,
        window: 6,
        spacing: 1,
    });
    let mut ca = TargetPredictor::<2>::new(TargetConfig {
        model: TargetModel::ConstantAcceleration,
        window: 6,
        spacing: 1,
    });
    for s in 0..8 {
        none.observe(s, track(s));
        ca.observe(s, track(s));
    }
    assert_eq!(none.predict(11), Some((track(7), Vector2::zeros())));
    let (pos, motion) = ca.predict(11).unwrap();
    assert!((pos - track(11)).norm() < 1e-9, "{pos}");
    assert!((motion - (track(12) - track(11))).norm() < 1e-9, "{motion}");
}

#[test]
fn methods_display_their_names() {
    for m in Method::ALL {
        assert_eq!(m.to_string(), m.name());
    }
    assert_eq!(format!("{}", Method::Paper), "paper");
}

/// A target prediction whose position is finite but whose next step overflows (a target seen
/// at 1.5·10³⁰⁸ px after 0: the next step would be 3·10³⁰⁸) is not used: the estimate keeps
/// the target where it was seen, with no motion, and carries nothing non-finite.
#[test]
fn an_overflowing_target_prediction_is_not_used() {
    let mut cfg = config(Method::Smith);
    cfg.init = InitialJacobian::Guess(Matrix2::identity());
    cfg.target = TargetConfig {
        model: TargetModel::ConstantVelocity,
        window: 4,
        spacing: 1,
    };
    let mut comp = DelayCompensator::new(cfg).unwrap();
    let mut e = None;
    for (k, x) in [0.0, 1.5e308].into_iter().enumerate() {
        let frame = FrameFeatures {
            seq: k as u64,
            robot: Some(Vector2::new(k as f64, 0.0)),
            target: Some(Vector2::new(x, 0.0)),
            arrival: None,
        };
        e = Some(comp.step(
            Some(&frame),
            &OdometryReading {
                seq: k as u64,
                position: Vector2::new(k as f64, 0.0),
            },
            None,
        ));
    }
    let e = e.unwrap();
    assert_eq!(e.target, Vector2::new(1.5e308, 0.0));
    assert_eq!(e.target_motion, Vector2::zeros());
}
