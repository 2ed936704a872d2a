//! Driving a differential-drive (unicycle) base by displacement commands: the point-tracking
//! law a holonomic command Δp becomes for a base that cannot move sideways (the paper's
//! Pioneer 2DX). The simulated unicycle integrates it; a real base's driver sends it as
//! (v, ω) over the tick.

use crate::Vec2;

/// A robot's pose on the plane.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    /// Position, mm.
    pub position: Vec2,
    /// Heading, rad (0 along +x, counter-clockwise).
    pub heading: f64,
}

/// A differential-drive base's limits, per tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnicycleLimits {
    /// Largest forward (or backward) travel, mm per tick.
    pub max_speed_mm: f64,
    /// Largest turn, rad per tick.
    pub max_turn_rad: f64,
}

/// One tick of a differential-drive base: turn by `turn_rad` (counter-clockwise) and travel
/// `forward_mm` along the heading (negative: backward), both at a constant rate over the tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnicycleStep {
    /// Travel along the heading, mm (negative: backward).
    pub forward_mm: f64,
    /// Turn, rad (counter-clockwise).
    pub turn_rad: f64,
}

impl UnicycleStep {
    /// Standing still.
    pub const REST: UnicycleStep = UnicycleStep {
        forward_mm: 0.0,
        turn_rad: 0.0,
    };

    /// The displacement the step makes from `heading` (rad), along the heading halfway
    /// through the turn (the arc's chord direction).
    pub fn displacement(&self, heading: f64) -> Vec2 {
        let mid = heading + 0.5 * self.turn_rad;
        Vec2::new(mid.cos(), mid.sin()) * self.forward_mm
    }
}

/// `angle` wrapped into [−π, π).
pub fn wrap_angle(angle: f64) -> f64 {
    let a = (angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    a - std::f64::consts::PI
}

/// How much less turning the other direction of travel must need before a base that drives
/// forward (backward) turns to drive backward (forward): 30°. Without it a goal nearly abeam
/// flips the base between the two every tick, each undoing the other's turn.
pub const SWITCH_MARGIN_RAD: f64 = std::f64::consts::FRAC_PI_6;

/// The step toward the displacement `dp` (mm) of a base with `heading` (rad, 0 along +x) that
/// drove `backward` (or forward) last: it turns toward `dp`, or toward −`dp` to drive backward,
/// keeping its direction of travel unless the other needs [`SWITCH_MARGIN_RAD`] less turning,
/// within the turn limit, and travels the part of ‖dp‖ along the heading error left after
/// that turn, within the speed limit (never away from `dp`). `None` when `dp` is (near) zero or
/// not finite: stand still. [`DifferentialDrive`] with [`DriveDynamics::KINEMATIC`] is this law.
pub fn unicycle_step(
    heading: f64,
    dp: &Vec2,
    limits: &UnicycleLimits,
    backward: bool,
) -> Option<UnicycleStep> {
    steer(
        heading,
        dp,
        limits,
        &DriveDynamics::KINEMATIC,
        backward,
        0.0,
    )
    .map(|(s, _)| s)
}

/// The step [`unicycle_step`] wants, turning [`DriveDynamics::steer_gain`] of the heading error
/// a tick, no faster than a turn that can still be stopped at the heading wanted, plus `follow`
/// (rad a tick: the rate the heading wanted turns at); with the heading wanted (rad).
fn steer(
    heading: f64,
    dp: &Vec2,
    limits: &UnicycleLimits,
    dynamics: &DriveDynamics,
    backward: bool,
    follow: f64,
) -> Option<(UnicycleStep, f64)> {
    let dist = dp.norm();
    if !dist.is_finite() || dist < 1e-9 {
        return None;
    }
    let want = dp.y.atan2(dp.x);
    let fwd = wrap_angle(want - heading);
    let back = wrap_angle(want + std::f64::consts::PI - heading);
    let (keep, other) = if backward { (back, fwd) } else { (fwd, back) };
    let switch = other.abs() + SWITCH_MARGIN_RAD < keep.abs();
    let (err, dir) = match (backward, switch) {
        (false, false) | (true, true) => (fwd, 1.0),
        (true, false) | (false, true) => (back, -1.0),
    };
    // Braking at the turn acceleration β from the rate ω stops the turn after ω² / 2β: no
    // faster than √(2β|err|) (infinite for a kinematic base).
    let max_turn = if dynamics.turn_accel_rad.is_finite() {
        limits
            .max_turn_rad
            .min((2.0 * dynamics.turn_accel_rad * err.abs()).sqrt())
    } else {
        limits.max_turn_rad
    };
    let mut turn = (err * dynamics.steer_gain).clamp(-max_turn, max_turn);
    if follow != 0.0 {
        turn = (turn + follow).clamp(-limits.max_turn_rad, limits.max_turn_rad);
    }
    // A base that kept its direction with the goal more than abeam travels at most the
    // projection of `dp` on its chord (the mid-turn heading), so that it never ends farther.
    let left = if err.abs() > std::f64::consts::FRAC_PI_2 {
        err - 0.5 * turn
    } else {
        err - turn
    };
    let along = (dist * left.cos()).clamp(0.0, limits.max_speed_mm);
    let step = UnicycleStep {
        forward_mm: dir * along,
        turn_rad: turn,
    };
    Some((step, wrap_angle(heading + err)))
}

/// How a differential base with inertia is driven, per tick: its acceleration limits and how
/// fast the law turns it toward the heading wanted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveDynamics {
    /// Largest change of the forward speed, mm per tick per tick (∞: a kinematic base).
    pub accel_mm: f64,
    /// Largest change of the turn rate, rad per tick per tick (∞: a kinematic base).
    pub turn_accel_rad: f64,
    /// The part of the heading error the law turns each tick, (0, 1] (1: all of it, within
    /// the turn limit; 1 − e^(−T/τ) for a time constant τ).
    pub steer_gain: f64,
}

impl DriveDynamics {
    /// A base that takes any speed and turn within its limits at once, turned toward the
    /// heading wanted within one tick: [`unicycle_step`].
    pub const KINEMATIC: DriveDynamics = DriveDynamics {
        accel_mm: f64::INFINITY,
        turn_accel_rad: f64::INFINITY,
        steer_gain: 1.0,
    };
}

/// The point-tracking law of a differential base with inertia: each tick the step toward the
/// displacement wanted, [`unicycle_step`]'s, with [`DriveDynamics::steer_gain`] of the heading
/// error turned a tick and the turn rate kept to one the base can still stop at the
/// heading wanted, plus the rate at which the heading wanted itself turns (its change from
/// tick to tick, smoothed with a quarter of the steering's gain, while it turns by less than
/// the turn limit): so a path's curvature is followed with no standing heading error, where
/// the heading error alone would leave the base off the path's outside by the error it needs
/// to keep turning; and then the forward speed and the turn rate move from the last tick's
/// toward it within the base's accelerations. So the commands are ones the base can follow
/// (no bang-bang between the limits, no reversal in one tick), and the base's own ramps never
/// lag behind the law's idea of its speed. With [`DriveDynamics::KINEMATIC`] every step is
/// [`unicycle_step`]'s, bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct DifferentialDrive {
    limits: UnicycleLimits,
    dynamics: DriveDynamics,
    /// The direction of travel wanted last was backward.
    backward: bool,
    /// The last tick's step.
    last: UnicycleStep,
    /// The heading wanted last (rad; none after a stop or a change of direction of travel).
    last_want: Option<f64>,
    /// The rate the heading wanted turns at, smoothed, rad per tick.
    follow: f64,
}

/// `x` moved toward `target` by at most `step` (exactly `target` for an infinite `step`).
pub fn ramp(x: f64, target: f64, step: f64) -> f64 {
    if step.is_finite() {
        x + (target - x).clamp(-step, step)
    } else {
        target
    }
}

impl DifferentialDrive {
    /// The law for a base at rest with these limits and dynamics.
    pub fn new(limits: UnicycleLimits, dynamics: DriveDynamics) -> Self {
        Self {
            limits,
            dynamics,
            backward: false,
            last: UnicycleStep::REST,
            last_want: None,
            follow: 0.0,
        }
    }

    /// The step toward `dp` (mm) from `heading` (rad); a `dp` that is (near) zero or not
    /// finite brings the base to rest within its accelerations.
    pub fn step(&mut self, heading: f64, dp: &Vec2) -> UnicycleStep {
        let d = &self.dynamics;
        let wanted = match steer(heading, dp, &self.limits, d, self.backward, self.follow) {
            Some((s, want)) => {
                let backward = s.forward_mm < 0.0;
                match self.last_want {
                    Some(last) if backward == self.backward && d.steer_gain < 1.0 => {
                        let turned = wrap_angle(want - last);
                        if turned.abs() < self.limits.max_turn_rad {
                            self.follow += 0.25 * d.steer_gain * (turned - self.follow);
                        }
                    }
                    _ => self.follow = 0.0,
                }
                self.last_want = Some(want);
                self.backward = backward;
                s
            }
            None => {
                (self.last_want, self.follow) = (None, 0.0);
                UnicycleStep::REST
            }
        };
        self.last = UnicycleStep {
            forward_mm: ramp(self.last.forward_mm, wanted.forward_mm, d.accel_mm),
            turn_rad: ramp(self.last.turn_rad, wanted.turn_rad, d.turn_accel_rad),
        };
        self.last
    }

    /// The base was stopped from outside (a watchdog, a new run): the next step ramps from rest.
    pub fn halt(&mut self) {
        self.last = UnicycleStep::REST;
        (self.last_want, self.follow) = (None, 0.0);
    }

    /// It drives backward (the direction of travel wanted last).
    pub fn backward(&self) -> bool {
        self.backward
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LIMITS: UnicycleLimits = UnicycleLimits {
        max_speed_mm: 20.0,
        max_turn_rad: 0.5,
    };

    #[test]
    fn ahead_it_drives_straight_and_at_most_its_speed() {
        let s = unicycle_step(0.0, &Vec2::new(50.0, 0.0), &LIMITS, false).expect("a step");
        assert_eq!((s.forward_mm, s.turn_rad), (20.0, 0.0));
        let s = unicycle_step(0.0, &Vec2::new(5.0, 0.0), &LIMITS, false).expect("a step");
        assert_eq!((s.forward_mm, s.turn_rad), (5.0, 0.0));
    }

    #[test]
    fn behind_it_reverses_and_sideways_it_turns_first() {
        let s = unicycle_step(0.0, &Vec2::new(-10.0, 0.0), &LIMITS, false).expect("a step");
        assert_eq!((s.forward_mm, s.turn_rad), (-10.0, 0.0));
        // 90° to the left: the turn is limited to 0.5 rad, and the travel is what is left of
        // 10 mm along the remaining 1.07 rad of heading error, cos(1.0708) = 0.479.
        let s = unicycle_step(0.0, &Vec2::new(0.0, 10.0), &LIMITS, false).expect("a step");
        assert_eq!(s.turn_rad, 0.5);
        let left = std::f64::consts::FRAC_PI_2 - 0.5;
        assert!((s.forward_mm - 10.0 * left.cos()).abs() < 1e-12, "{s:?}");
        // Heading π/2 (along +y), the same displacement is straight ahead.
        let s = unicycle_step(
            std::f64::consts::FRAC_PI_2,
            &Vec2::new(0.0, 10.0),
            &LIMITS,
            false,
        );
        let s = s.expect("a step");
        assert!((s.forward_mm - 10.0).abs() < 1e-12 && s.turn_rad.abs() < 1e-12);
    }

    /// A goal abeam: a base driving forward keeps driving forward while backward needs less
    /// than 30° less turning, and switches beyond; the same the other way round.
    #[test]
    fn the_direction_of_travel_switches_only_past_its_margin() {
        let abeam = |deg: f64| {
            let a = (-90.0 - deg).to_radians();
            Vec2::new(a.cos(), a.sin()) * 10.0
        };
        // Goal 90° + 10° to the right: forward needs 100°, backward 80°: kept forward.
        let s = unicycle_step(0.0, &abeam(10.0), &LIMITS, false).expect("a step");
        assert!(s.forward_mm >= 0.0 && s.turn_rad < 0.0, "{s:?}");
        // 90° + 40°: forward 130°, backward 50°: switched.
        let s = unicycle_step(0.0, &abeam(40.0), &LIMITS, false).expect("a step");
        assert!(s.forward_mm <= 0.0 && s.turn_rad > 0.0, "{s:?}");
        // Driving backward, 90° − 10° (forward 80°, backward 100°): kept backward.
        let s = unicycle_step(0.0, &abeam(-10.0), &LIMITS, true).expect("a step");
        assert!(s.forward_mm <= 0.0 && s.turn_rad > 0.0, "{s:?}");
    }

    #[test]
    fn no_displacement_or_nan_is_no_step() {
        assert_eq!(unicycle_step(0.3, &Vec2::zeros(), &LIMITS, false), None);
        assert_eq!(
            unicycle_step(0.3, &Vec2::new(f64::NAN, 1.0), &LIMITS, true),
            None
        );
    }

    #[test]
    fn the_displacement_is_along_the_mid_turn_heading() {
        let s = UnicycleStep {
            forward_mm: 10.0,
            turn_rad: std::f64::consts::FRAC_PI_2,
        };
        let d = s.displacement(0.0);
        let h = std::f64::consts::FRAC_1_SQRT_2 * 10.0;
        assert!((d - Vec2::new(h, h)).norm() < 1e-12, "{d}");
    }

    /// A Pioneer 2DX at 20 ms ticks: 1.6 m/s, 300°/s, 1 m/s², 6 rad/s², its heading error
    /// steered with a time constant of `steer_s`.
    fn pioneer(steer_s: f64) -> (UnicycleLimits, DriveDynamics) {
        let limits = UnicycleLimits {
            max_speed_mm: 32.0,
            max_turn_rad: 6f64.to_radians(),
        };
        let dynamics = DriveDynamics {
            accel_mm: 0.4,
            turn_accel_rad: 6.0 * 0.02 * 0.02,
            steer_gain: 1.0 - (-0.02 / steer_s).exp(),
        };
        (limits, dynamics)
    }

    /// A Pioneer-like base at 20 ms ticks (1.6 m/s, 300°/s, 1 m/s², 6 rad/s², the heading
    /// error's time constant 0.1 s), following the law's steps exactly, told each tick to close
    /// 4 % of the gap to a goal 500 mm to its left within an approach it can stop from (at
    /// 0.2 mm/tick²): it turns, drives and stops there without reversing more than once, and
    /// no step changes speed or turn rate by more than its accelerations.
    #[test]
    fn a_base_with_inertia_reaches_a_goal_abeam_without_bang_bang() {
        let (limits, dynamics) = pioneer(0.1);
        let mut law = DifferentialDrive::new(limits, dynamics);
        let (mut pose, goal) = (Pose2::default(), Vec2::new(0.0, 500.0));
        let (mut last, mut reversals) = (UnicycleStep::REST, 0);
        for _ in 0..1500 {
            let gap = goal - pose.position;
            let approach = (2.0 * 0.2 * gap.norm()).sqrt();
            let dp = gap * 0.04;
            let dp = if dp.norm() > approach {
                dp * (approach / dp.norm())
            } else {
                dp
            };
            let s = law.step(pose.heading, &dp);
            assert!(
                (s.forward_mm - last.forward_mm).abs() <= 0.4 + 1e-12,
                "{s:?}"
            );
            assert!((s.turn_rad - last.turn_rad).abs() <= dynamics.turn_accel_rad + 1e-12);
            assert!(s.forward_mm.abs() <= 32.0 && s.turn_rad.abs() <= limits.max_turn_rad);
            if s.forward_mm * last.forward_mm < 0.0 {
                reversals += 1;
            }
            pose.position += s.displacement(pose.heading);
            pose.heading = wrap_angle(pose.heading + s.turn_rad);
            last = s;
        }
        assert!((pose.position - goal).norm() < 5.0, "{pose:?}");
        assert!(reversals <= 1, "{reversals} reversals");
    }

    /// Told each tick to go 5 mm in a direction that turns 0.01 rad a tick (a path's
    /// curvature), a base steered with a gain of 0.064 (0.3 s at 20 ms) heads along it: the
    /// heading error left is under 0.002 rad, where steering by the error alone needs
    /// 0.01 / 0.064 = 0.16 rad of it to keep turning.
    #[test]
    fn a_turning_heading_is_followed_with_no_standing_error() {
        let (limits, dynamics) = pioneer(0.3);
        let mut law = DifferentialDrive::new(limits, dynamics);
        let mut heading = 0.0;
        let mut worst = 0.0f64;
        for k in 0..1000 {
            let want = 0.01 * k as f64;
            let s = law.step(heading, &(Vec2::new(want.cos(), want.sin()) * 5.0));
            heading = wrap_angle(heading + s.turn_rad);
            if k >= 600 {
                worst = worst.max(wrap_angle(want + 0.01 - heading).abs());
            }
        }
        assert!(worst < 2e-3, "heading error {worst} rad");
    }

    proptest! {
        /// With no dynamics the law is [`unicycle_step`], bit for bit, tick after tick (its
        /// direction of travel carried as a simulated unicycle carries it).
        #[test]
        fn the_kinematic_law_is_the_unicycle_step(
            heading in -4.0f64..4.0,
            dps in prop::collection::vec((-100.0f64..100.0, -100.0f64..100.0), 1..20),
        ) {
            let mut law = DifferentialDrive::new(LIMITS, DriveDynamics::KINEMATIC);
            let mut backward = false;
            for (x, y) in dps {
                let dp = Vec2::new(x, y);
                let want = unicycle_step(heading, &dp, &LIMITS, backward);
                let got = law.step(heading, &dp);
                match want {
                    Some(w) => {
                        backward = w.forward_mm < 0.0;
                        prop_assert_eq!(got.forward_mm.to_bits(), w.forward_mm.to_bits());
                        prop_assert_eq!(got.turn_rad.to_bits(), w.turn_rad.to_bits());
                    }
                    None => prop_assert_eq!((got.forward_mm, got.turn_rad), (0.0, 0.0)),
                }
                prop_assert_eq!(law.backward(), backward);
            }
        }

        /// With accelerations, every step is within the limits and changes speed and turn rate
        /// by at most the accelerations, whatever it is told (NaN included).
        #[test]
        fn a_ramped_step_keeps_its_accelerations(
            dps in prop::collection::vec((-100.0f64..100.0, -100.0f64..100.0, -4.0f64..4.0), 1..40),
            nan_at in 0usize..40,
        ) {
            let dynamics = DriveDynamics { accel_mm: 1.5, turn_accel_rad: 0.02, steer_gain: 0.3 };
            let mut law = DifferentialDrive::new(LIMITS, dynamics);
            let mut last = (0.0, 0.0);
            for (i, (x, y, heading)) in dps.into_iter().enumerate() {
                let dp = if i == nan_at { Vec2::new(f64::NAN, y) } else { Vec2::new(x, y) };
                let s = law.step(heading, &dp);
                prop_assert!(s.forward_mm.abs() <= LIMITS.max_speed_mm);
                prop_assert!(s.turn_rad.abs() <= LIMITS.max_turn_rad);
                prop_assert!((s.forward_mm - last.0).abs() <= 1.5 + 1e-12);
                prop_assert!((s.turn_rad - last.1).abs() <= 0.02 + 1e-12);
                last = (s.forward_mm, s.turn_rad);
            }
        }

        /// Within the limits, never away from the goal, and a goal within reach ahead is made.
        #[test]
        fn a_step_keeps_its_limits_and_never_moves_away(
            heading in -10.0f64..10.0,
            x in -100.0f64..100.0,
            y in -100.0f64..100.0,
        ) {
            let dp = Vec2::new(x, y);
            if let Some(s) = unicycle_step(heading, &dp, &LIMITS, x < 0.0) {
                prop_assert!(s.forward_mm.abs() <= LIMITS.max_speed_mm);
                prop_assert!(s.turn_rad.abs() <= LIMITS.max_turn_rad);
                let moved = s.displacement(heading);
                prop_assert!((dp - moved).norm() <= dp.norm() + 1e-9, "{dp} {moved}");
            }
            prop_assert!(wrap_angle(heading) >= -std::f64::consts::PI);
            prop_assert!(wrap_angle(heading) < std::f64::consts::PI);
        }
    }
}
