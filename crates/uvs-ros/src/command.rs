//! A tick's displacement command as the `Twist` a real base takes.
//!
//! The controller commands Δp, mm on the plane over one tick. A differential-drive base gets
//! the point-tracking law of [`uvs_core::drive::unicycle_step`] (the simulated unicycle's) as
//! a forward speed and a turn rate over the tick; a holonomic base (mecanum, omni) gets Δp
//! itself, turned into its own frame (x forward, y left), within its speed limit.

use crate::frame::MM_PER_M;
use crate::msg::{Twist, Vector3};
use uvs_core::Vec2;
use uvs_core::drive::{UnicycleLimits, unicycle_step};

/// What kind of base, with its limits per tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Base {
    /// A differential-drive base (`linear.x` and `angular.z` only).
    Differential(UnicycleLimits),
    /// A holonomic base (`linear.x` and `linear.y`), at most `max_speed_mm` per tick.
    Holonomic {
        /// Largest travel per tick, mm.
        max_speed_mm: f64,
    },
}

/// The `Twist` that makes the displacement `dp` (mm on the plane) over a tick of `period_s`
/// seconds, for a base of heading `heading` (rad on the plane) that drove `backward` last (a
/// differential base keeps its direction of travel within a margin: see
/// [`uvs_core::drive::SWITCH_MARGIN_RAD`]). A `dp` that is zero or not finite, or a period that
/// is not positive, gives [`Twist::STOP`].
pub fn twist_for(dp: &Vec2, heading: f64, base: &Base, period_s: f64, backward: bool) -> Twist {
    if !(period_s > 0.0) || !dp.iter().all(|v| v.is_finite()) {
        return Twist::STOP;
    }
    let per_s = 1.0 / period_s;
    match base {
        Base::Differential(limits) => match unicycle_step(heading, dp, limits, backward) {
            Some(step) => Twist {
                linear: Vector3 {
                    x: step.forward_mm / MM_PER_M * per_s,
                    ..Vector3::default()
                },
                angular: Vector3 {
                    z: step.turn_rad * per_s,
                    ..Vector3::default()
                },
            },
            None => Twist::STOP,
        },
        Base::Holonomic { max_speed_mm } => {
            let norm = dp.norm();
            let scale = if norm > *max_speed_mm && norm > 0.0 {
                max_speed_mm / norm
            } else {
                1.0
            };
            let (s, c) = heading.sin_cos();
            let d = dp * scale;
            // Into the base's frame: rotate by −heading.
            let (fwd, left) = (c * d.x + s * d.y, -s * d.x + c * d.y);
            Twist {
                linear: Vector3 {
                    x: fwd / MM_PER_M * per_s,
                    y: left / MM_PER_M * per_s,
                    z: 0.0,
                },
                angular: Vector3::default(),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    const DIFF: Base = Base::Differential(UnicycleLimits {
        max_speed_mm: 20.0,
        max_turn_rad: 0.5,
    });

    #[test]
    fn a_differential_base_gets_speed_and_turn_rate_within_its_limits() {
        // 50 mm ahead in a 20 ms tick: capped at 20 mm, i.e. 1 m/s.
        let t = twist_for(&Vec2::new(50.0, 0.0), 0.0, &DIFF, 0.02, false);
        assert!(
            (t.linear.x - 1.0).abs() < 1e-12 && t.angular.z == 0.0,
            "{t:?}"
        );
        assert_eq!(
            (t.linear.y, t.linear.z, t.angular.x, t.angular.y),
            (0.0, 0.0, 0.0, 0.0)
        );
        // Straight to the left: the turn limit, 0.5 rad in 20 ms = 25 rad/s.
        let t = twist_for(&Vec2::new(0.0, 10.0), 0.0, &DIFF, 0.02, false);
        assert!((t.angular.z - 25.0).abs() < 1e-12, "{t:?}");
        // Behind: backward.
        let t = twist_for(&Vec2::new(-10.0, 0.0), 0.0, &DIFF, 0.02, false);
        assert!((t.linear.x + 0.5).abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn a_holonomic_base_gets_the_displacement_in_its_own_frame() {
        let base = Base::Holonomic { max_speed_mm: 20.0 };
        // Facing +y: a displacement along the plane's +x is to its right (−y in its frame).
        let t = twist_for(&Vec2::new(10.0, 0.0), FRAC_PI_2, &base, 0.02, false);
        assert!(
            t.linear.x.abs() < 1e-12 && (t.linear.y + 0.5).abs() < 1e-12,
            "{t:?}"
        );
        // Beyond its speed: scaled to 20 mm per tick, the direction kept.
        let t = twist_for(&Vec2::new(30.0, 40.0), 0.0, &base, 0.02, false);
        assert!(
            (t.linear.x - 0.6).abs() < 1e-12 && (t.linear.y - 0.8).abs() < 1e-12,
            "{t:?}"
        );
        assert_eq!(t.angular, Vector3::default());
    }

    #[test]
    fn nothing_to_do_or_bad_input_stops() {
        for (dp, period) in [
            (Vec2::zeros(), 0.02),
            (Vec2::new(f64::NAN, 0.0), 0.02),
            (Vec2::new(5.0, 0.0), 0.0),
            (Vec2::new(5.0, 0.0), f64::NAN),
        ] {
            assert_eq!(
                twist_for(&dp, 0.0, &DIFF, period, false),
                Twist::STOP,
                "{dp} {period}"
            );
        }
    }
}
