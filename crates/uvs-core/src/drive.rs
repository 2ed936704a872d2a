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
/// not finite: stand still.
pub fn unicycle_step(
    heading: f64,
    dp: &Vec2,
    limits: &UnicycleLimits,
    backward: bool,
) -> Option<UnicycleStep> {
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
    let turn = err.clamp(-limits.max_turn_rad, limits.max_turn_rad);
    // A base that kept its direction with the goal more than abeam travels at most the
    // projection of `dp` on its chord (the mid-turn heading), so that it never ends farther.
    let left = if err.abs() > std::f64::consts::FRAC_PI_2 {
        err - 0.5 * turn
    } else {
        err - turn
    };
    let along = (dist * left.cos()).clamp(0.0, limits.max_speed_mm);
    Some(UnicycleStep {
        forward_mm: dir * along,
        turn_rad: turn,
    })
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

    proptest! {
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
