//! The image-based control law.
//!
//! Δp = sat(Ĵ⁺ (K·e + feed-forward)), e = ĝ − f̂, where the feed-forward is the predicted target
//! image motion over the next tick and Ĵ⁺ is a damped pseudo-inverse: (ĴᵀĴ + μ²I)⁻¹Ĵᵀ with μ = 0
//! while Ĵ's smallest singular value σ_min is above `sigma_floor`, and μ² = sigma_floor² − σ_min²
//! below it, so no direction is amplified by more than 1/sigma_floor. `sat` clamps ‖Δp‖ to
//! `max_step_mm`. Anything non-finite yields a zero command.
//!
//! For a base with inertia, `max_accel_mm` bounds the approach: the feedback part K·Ĵ⁺e is
//! kept to √(2·a·‖Ĵ⁺e‖), the speed from which the robot still stops within the estimated gap
//! ‖Ĵ⁺e‖ at the deceleration a, so a far goal is not overrun; the feed-forward is added after.

use crate::delay::{Estimate, Phase};
use crate::linalg::min_symmetric_eigenvalue;
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Controller gains and limits (the `[controller]` config section).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Proportional gain K on the image error, per tick (0 < K ≤ 1).
    pub gain: f64,
    /// Largest commanded step, mm per tick.
    pub max_step_mm: f64,
    /// Singular values of Ĵ below this (px/mm) are damped.
    pub sigma_floor: f64,
    /// Add the predicted target motion as feed-forward.
    pub feed_forward: bool,
    /// The deceleration the approach is planned with, mm per tick per tick (twin
    /// `max_accel_mm_s2`); none: the gain alone sets the approach speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_accel_mm: Option<f64>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            gain: 0.3,
            max_step_mm: 80.0,
            sigma_floor: 0.02,
            feed_forward: true,
            max_accel_mm: None,
        }
    }
}

/// Damped pseudo-inverse applied to a vector: (ĴᵀĴ + μ²I)⁻¹Ĵᵀ v (see the module docs).
pub fn damped_solve<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
    v: &SVector<f64, M>,
    sigma_floor: f64,
) -> Option<SVector<f64, N>> {
    let jtj = j.transpose() * j;
    let sigma_min_sq = min_symmetric_eigenvalue(&jtj).max(0.0);
    let floor_sq = sigma_floor * sigma_floor;
    let mu_sq = if sigma_min_sq >= floor_sq {
        0.0
    } else {
        floor_sq - sigma_min_sq
    };
    let a = jtj + SMatrix::<f64, N, N>::identity() * mu_sq;
    let x = a.cholesky()?.solve(&(j.transpose() * v));
    crate::all_finite(&x).then_some(x)
}

/// Clamps a vector's norm to `max`.
pub fn saturate<const N: usize>(v: SVector<f64, N>, max: f64) -> SVector<f64, N> {
    let n = v.norm();
    if n > max && n > 0.0 { v * (max / n) } else { v }
}

/// The image-based controller.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageController {
    config: ControllerConfig,
}

impl ImageController {
    /// A controller with the given gains.
    pub fn new(config: ControllerConfig) -> Self {
        Self { config }
    }

    /// The gains.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The motion command Δp (mm) for an estimate.
    pub fn command<const M: usize, const N: usize>(&self, est: &Estimate<M, N>) -> SVector<f64, N> {
        let c = &self.config;
        let dp = match est.phase {
            Phase::Explore(dp) => dp,
            Phase::Hold | Phase::StartFailed => SVector::zeros(),
            Phase::Servo => match c.max_accel_mm {
                None => {
                    let mut v = (est.target - est.robot) * c.gain;
                    if c.feed_forward {
                        v += est.target_motion;
                    }
                    damped_solve(&est.jacobian, &v, c.sigma_floor).unwrap_or_else(SVector::zeros)
                }
                Some(accel) => self.braked(est, accel).unwrap_or_else(SVector::zeros),
            },
        };
        let dp = saturate(dp, c.max_step_mm);
        if crate::all_finite(&dp) {
            dp
        } else {
            SVector::zeros()
        }
    }

    /// The servo command with the approach kept to √(2·a·‖Ĵ⁺e‖) (see the module docs).
    fn braked<const M: usize, const N: usize>(
        &self,
        est: &Estimate<M, N>,
        accel: f64,
    ) -> Option<SVector<f64, N>> {
        let c = &self.config;
        let gap = damped_solve(&est.jacobian, &(est.target - est.robot), c.sigma_floor)?;
        let stoppable = (2.0 * accel * gap.norm()).sqrt();
        let mut dp = saturate(gap * c.gain, stoppable);
        if c.feed_forward {
            dp += damped_solve(&est.jacobian, &est.target_motion, c.sigma_floor)?;
        }
        Some(dp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};
    use proptest::prelude::*;

    fn estimate(j: Matrix2<f64>, robot: Vector2<f64>, target: Vector2<f64>) -> Estimate<2, 2> {
        Estimate {
            tick: 0,
            frame_seq: Some(0),
            phase: Phase::Servo,
            jacobian: j,
            base_jacobian: j,
            robot,
            target,
            target_motion: Vector2::zeros(),
        }
    }

    #[test]
    fn well_conditioned_jacobian_gives_the_exact_inverse() {
        let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
        let ctl = ImageController::new(ControllerConfig {
            gain: 0.5,
            ..Default::default()
        });
        let e = estimate(j, Vector2::new(100.0, 100.0), Vector2::new(110.0, 96.0));
        let dp = ctl.command(&e);
        assert!((j * dp - Vector2::new(5.0, -2.0)).norm() < 1e-12);
    }

    #[test]
    fn singular_jacobian_gives_finite_bounded_commands() {
        let ctl = ImageController::new(ControllerConfig::default());
        for j in [
            Matrix2::zeros(),
            Matrix2::new(1.0, 2.0, 2.0, 4.0),
            Matrix2::new(1e-300, 0.0, 0.0, 1e-300),
        ] {
            let dp = ctl.command(&estimate(j, Vector2::zeros(), Vector2::new(50.0, -20.0)));
            assert!(dp.iter().all(|x| x.is_finite()));
            assert!(dp.norm() <= 80.0 + 1e-9);
        }
        let nan = estimate(
            Matrix2::identity(),
            Vector2::new(f64::NAN, 0.0),
            Vector2::zeros(),
        );
        assert_eq!(ctl.command(&nan), Vector2::zeros());
    }

    /// Below the floor the damping is μ² = floor² − σ_min², by hand: Ĵ = diag(1, 0.01) with
    /// floor 0.02 gives μ² = 3·10⁻⁴, so Ĵ⁺v = (v₁ / (1 + μ²), v₂ · 0.01 / 4·10⁻⁴) = (…, 25 v₂):
    /// the weak direction is amplified 25×, not the 100× of the exact inverse and below
    /// 1 / floor = 50. Above the floor nothing is damped.
    #[test]
    fn a_singular_value_below_the_floor_is_damped_to_floor_squared() {
        let j = Matrix2::new(1.0, 0.0, 0.0, 0.01);
        let v = Vector2::new(2.0, 1.0);
        let x = damped_solve(&j, &v, 0.02).unwrap();
        assert!((x.x - 2.0 / (1.0 + 3e-4)).abs() < 1e-9, "{x}");
        assert!((x.y - 25.0).abs() < 1e-9, "{x}");
        let exact = damped_solve(&j, &v, 0.005).unwrap();
        assert!((exact - Vector2::new(2.0, 100.0)).norm() < 1e-9, "{exact}");
    }

    /// The feed-forward adds the predicted target motion: with Ĵ = diag(0.5, −0.25), K = 0.5,
    /// e = ĝ − f̂ = (4, 2) and a target motion (1, −1), Δp = Ĵ⁻¹(K·e + m) = (6, −0). Without
    /// it, Δp = Ĵ⁻¹(K·e) = (4, −4).
    #[test]
    fn the_feed_forward_adds_the_predicted_target_motion() {
        let j = Matrix2::new(0.5, 0.0, 0.0, -0.25);
        let mut e = estimate(j, Vector2::new(10.0, 10.0), Vector2::new(14.0, 12.0));
        e.target_motion = Vector2::new(1.0, -1.0);
        let cfg = ControllerConfig {
            gain: 0.5,
            max_step_mm: 80.0,
            sigma_floor: 0.02,
            feed_forward: true,
            max_accel_mm: None,
        };
        let with = ImageController::new(cfg).command(&e);
        assert!((with - Vector2::new(6.0, 0.0)).norm() < 1e-12, "{with}");
        let without = ImageController::new(ControllerConfig {
            feed_forward: false,
            ..cfg
        })
        .command(&e);
        assert!(
            (without - Vector2::new(4.0, -4.0)).norm() < 1e-12,
            "{without}"
        );
    }

    /// A command longer than `max_step_mm` keeps its direction at that length; exploratory
    /// moves pass through (saturated too) and holding is still.
    #[test]
    fn commands_saturate_along_their_direction_and_phases_pass_through() {
        let ctl = ImageController::new(ControllerConfig {
            gain: 1.0,
            max_step_mm: 10.0,
            sigma_floor: 0.02,
            feed_forward: false,
            max_accel_mm: None,
        });
        let e = estimate(
            Matrix2::identity(),
            Vector2::zeros(),
            Vector2::new(30.0, 40.0),
        );
        let dp = ctl.command(&e);
        assert!((dp - Vector2::new(6.0, 8.0)).norm() < 1e-12, "{dp}");
        let mut explore = e;
        explore.phase = Phase::Explore(Vector2::new(3.0, 0.0));
        assert_eq!(ctl.command(&explore), Vector2::new(3.0, 0.0));
        explore.phase = Phase::Explore(Vector2::new(0.0, 30.0));
        assert_eq!(ctl.command(&explore), Vector2::new(0.0, 10.0));
        let mut hold = e;
        hold.phase = Phase::Hold;
        assert_eq!(ctl.command(&hold), Vector2::zeros());
        assert_eq!(ctl.config().max_step_mm, 10.0);
    }

    /// With a planned deceleration the approach is √(2·a·gap): Ĵ = I/2, e = (200, 0) px is a
    /// gap of 400 mm; K = 0.5 would ask 200 mm a tick, a = 2 mm/tick² allows √1600 = 40; the
    /// feed-forward (target motion (1, 0) px: 2 mm) is added after. Near the goal (e = 2 px,
    /// 4 mm: K·gap = 2 mm ≤ √16 = 4) the gain alone acts.
    #[test]
    fn a_planned_deceleration_keeps_the_approach_to_what_can_still_stop() {
        let ctl = ImageController::new(ControllerConfig {
            gain: 0.5,
            max_step_mm: 1000.0,
            sigma_floor: 0.02,
            feed_forward: true,
            max_accel_mm: Some(2.0),
        });
        let j = Matrix2::identity() * 0.5;
        let mut e = estimate(j, Vector2::zeros(), Vector2::new(200.0, 0.0));
        e.target_motion = Vector2::new(1.0, 0.0);
        let dp = ctl.command(&e);
        assert!((dp - Vector2::new(42.0, 0.0)).norm() < 1e-9, "{dp}");
        let near = estimate(j, Vector2::zeros(), Vector2::new(0.0, 2.0));
        let dp = ctl.command(&near);
        assert!((dp - Vector2::new(0.0, 2.0)).norm() < 1e-9, "{dp}");
    }

    proptest! {
        #[test]
        fn commands_are_always_finite_and_saturated(
            j in prop::array::uniform4(-1e3f64..1e3),
            e in prop::array::uniform2(-1e6f64..1e6),
        ) {
            let ctl = ImageController::new(ControllerConfig::default());
            let est = estimate(Matrix2::from_row_slice(&j), Vector2::zeros(), Vector2::from(e));
            let dp = ctl.command(&est);
            prop_assert!(dp.iter().all(|x| x.is_finite()));
            prop_assert!(dp.norm() <= 80.0 + 1e-9);
        }

        /// No direction is amplified by more than 1 / sigma_floor (the module's claim).
        #[test]
        fn the_damped_inverse_amplifies_no_direction_beyond_one_over_the_floor(
            j in prop::array::uniform4(-2.0f64..2.0),
            v in prop::array::uniform2(-100.0f64..100.0),
            floor in 0.005f64..0.5,
        ) {
            let v = Vector2::from(v);
            if let Some(x) = damped_solve(&Matrix2::from_row_slice(&j), &v, floor) {
                prop_assert!(x.norm() <= v.norm() / floor * (1.0 + 1e-9) + 1e-12);
            }
        }
    }
}
