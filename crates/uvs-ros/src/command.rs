//! A tick's displacement command as the `Twist` a real base takes.
//!
//! The controller commands Δp, mm on the plane over one tick. A differential-drive base gets
//! the point-tracking law of [`uvs_core::drive::DifferentialDrive`] (the simulated bases')
//! as a forward speed and a turn rate over the tick, within its accelerations when they are
//! given; a holonomic base (mecanum, omni) gets Δp itself, turned into its own frame (x
//! forward, y left), within its speed limit.

use crate::frame::MM_PER_M;
use crate::msg::{Twist, Vector3};
use uvs_core::Vec2;
use uvs_core::drive::{DifferentialDrive, DriveDynamics, UnicycleLimits};

/// What kind of base, with its limits per tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Base {
    /// A differential-drive base (`linear.x` and `angular.z` only).
    Differential {
        /// Its speed and turn limits.
        limits: UnicycleLimits,
        /// Its accelerations and the law's steering ([`DriveDynamics::KINEMATIC`]: none).
        dynamics: DriveDynamics,
    },
    /// A holonomic base (`linear.x` and `linear.y`), at most `max_speed_mm` per tick.
    Holonomic {
        /// Largest travel per tick, mm.
        max_speed_mm: f64,
    },
}

/// The law that turns each tick's Δp into the `Twist` to send: for a differential base it
/// remembers the last command (its ramps) and its direction of travel.
#[derive(Debug, Clone, PartialEq)]
pub struct TwistLaw {
    base: Base,
    period_s: f64,
    /// A differential base's law (idle for a holonomic one).
    drive: DifferentialDrive,
}

impl TwistLaw {
    /// The law for `base` at a tick of `period_s` seconds, the base at rest.
    pub fn new(base: &Base, period_s: f64) -> Self {
        let (limits, dynamics) = match *base {
            Base::Differential { limits, dynamics } => (limits, dynamics),
            Base::Holonomic { max_speed_mm } => (
                UnicycleLimits {
                    max_speed_mm,
                    max_turn_rad: 0.0,
                },
                DriveDynamics::KINEMATIC,
            ),
        };
        Self {
            base: *base,
            period_s,
            drive: DifferentialDrive::new(limits, dynamics),
        }
    }

    /// The `Twist` that makes the displacement `dp` (mm on the plane) over a tick, for a base
    /// of heading `heading` (rad on the plane). A differential base keeps its direction of
    /// travel within a margin ([`uvs_core::drive::SWITCH_MARGIN_RAD`]) and, with
    /// accelerations, ramps toward the step wanted (to rest for a zero `dp`). A `dp` that is
    /// not finite, or a period that is not positive, gives [`Twist::STOP`] (and the ramps
    /// start again from rest).
    pub fn twist(&mut self, dp: &Vec2, heading: f64) -> Twist {
        if !(self.period_s > 0.0) || !dp.iter().all(|v| v.is_finite()) {
            self.halt();
            return Twist::STOP;
        }
        let per_s = 1.0 / self.period_s;
        match self.base {
            Base::Differential { .. } => {
                let step = self.drive.step(heading, dp);
                if step.forward_mm == 0.0 && step.turn_rad == 0.0 {
                    return Twist::STOP;
                }
                Twist {
                    linear: Vector3 {
                        x: step.forward_mm / MM_PER_M * per_s,
                        ..Vector3::default()
                    },
                    angular: Vector3 {
                        z: step.turn_rad * per_s,
                        ..Vector3::default()
                    },
                }
            }
            Base::Holonomic { max_speed_mm } => {
                let norm = dp.norm();
                let scale = if norm > max_speed_mm && norm > 0.0 {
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

    /// The base was stopped from outside (a timeout, a new run): ramps start from rest.
    pub fn halt(&mut self) {
        self.drive.halt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    const DIFF: Base = Base::Differential {
        limits: UnicycleLimits {
            max_speed_mm: 20.0,
            max_turn_rad: 0.5,
        },
        dynamics: DriveDynamics::KINEMATIC,
    };

    /// The Twist of one tick from rest.
    fn twist_for(dp: &Vec2, heading: f64, base: &Base, period_s: f64) -> Twist {
        TwistLaw::new(base, period_s).twist(dp, heading)
    }

    #[test]
    fn a_differential_base_gets_speed_and_turn_rate_within_its_limits() {
        // 50 mm ahead in a 20 ms tick: capped at 20 mm, i.e. 1 m/s.
        let t = twist_for(&Vec2::new(50.0, 0.0), 0.0, &DIFF, 0.02);
        assert!(
            (t.linear.x - 1.0).abs() < 1e-12 && t.angular.z == 0.0,
            "{t:?}"
        );
        assert_eq!(
            (t.linear.y, t.linear.z, t.angular.x, t.angular.y),
            (0.0, 0.0, 0.0, 0.0)
        );
        // Straight to the left: the turn limit, 0.5 rad in 20 ms = 25 rad/s.
        let t = twist_for(&Vec2::new(0.0, 10.0), 0.0, &DIFF, 0.02);
        assert!((t.angular.z - 25.0).abs() < 1e-12, "{t:?}");
        // Behind: backward.
        let t = twist_for(&Vec2::new(-10.0, 0.0), 0.0, &DIFF, 0.02);
        assert!((t.linear.x + 0.5).abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn a_holonomic_base_gets_the_displacement_in_its_own_frame() {
        let base = Base::Holonomic { max_speed_mm: 20.0 };
        // Facing +y: a displacement along the plane's +x is to its right (−y in its frame).
        let t = twist_for(&Vec2::new(10.0, 0.0), FRAC_PI_2, &base, 0.02);
        assert!(
            t.linear.x.abs() < 1e-12 && (t.linear.y + 0.5).abs() < 1e-12,
            "{t:?}"
        );
        // Beyond its speed: scaled to 20 mm per tick, the direction kept.
        let t = twist_for(&Vec2::new(30.0, 40.0), 0.0, &base, 0.02);
        assert!(
            (t.linear.x - 0.6).abs() < 1e-12 && (t.linear.y - 0.8).abs() < 1e-12,
            "{t:?}"
        );
        assert_eq!(t.angular, Vector3::default());
    }

    /// With accelerations (2 mm and 0.05 rad per tick², i.e. 5 m/s² and 125 rad/s² at 20 ms)
    /// the Twists ramp: 50 mm straight ahead each tick gives 0.1, 0.2, 0.3 m/s; told to go
    /// back, the base slows through zero by the same steps, never jumping to reverse.
    #[test]
    fn a_base_with_accelerations_gets_ramped_twists() {
        let base = Base::Differential {
            limits: UnicycleLimits {
                max_speed_mm: 20.0,
                max_turn_rad: 0.5,
            },
            dynamics: DriveDynamics {
                accel_mm: 2.0,
                turn_accel_rad: 0.05,
                steer_gain: 1.0,
            },
        };
        let mut law = TwistLaw::new(&base, 0.02);
        let mut v = Vec::new();
        for _ in 0..3 {
            v.push(law.twist(&Vec2::new(50.0, 0.0), 0.0).linear.x);
        }
        for (got, want) in v.iter().zip([0.1, 0.2, 0.3]) {
            assert!((got - want).abs() < 1e-12, "{v:?}");
        }
        let mut last = v[2];
        for _ in 0..6 {
            let t = law.twist(&Vec2::new(-50.0, 0.0), 0.0);
            assert!((last - t.linear.x - 0.1).abs() < 1e-12, "{last} {t:?}");
            last = t.linear.x;
        }
        assert!((last + 0.3).abs() < 1e-12, "{last}");
        // A timeout's stop: the next ramp starts from rest (a goal abeam: still backward, so
        // turning right).
        law.halt();
        let t = law.twist(&Vec2::new(0.0, 50.0), 0.0);
        assert!((t.angular.z + 0.05 / 0.02).abs() < 1e-12, "{t:?}");
        assert!((t.linear.x + 0.1).abs() < 1e-12, "{t:?}");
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
                twist_for(&dp, 0.0, &DIFF, period),
                Twist::STOP,
                "{dp} {period}"
            );
        }
    }
}
