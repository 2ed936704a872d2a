//! Where a robot's odometry frame lies on uvs's plane.
//!
//! ROS: x forward, y left, z up (REP 103), metres and radians, orientation as a quaternion;
//! a mobile base's pose is in its `odom` frame. uvs: positions in mm on the plane, heading in
//! rad counter-clockwise from +x. Both are right-handed with z up, so the odom frame is placed
//! on the plane by an origin and a yaw; nothing is mirrored.

use crate::msg::{Point, Pose, Quaternion, Twist};
use uvs_core::Vec2;
use uvs_core::drive::{Pose2, wrap_angle};

/// Millimetres per metre.
pub const MM_PER_M: f64 = 1000.0;

/// The odom frame's place on uvs's plane: its origin (mm) and the yaw of its x axis from the
/// plane's +x (rad).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlaneFrame {
    /// Where the odom frame's origin is on the plane, mm.
    pub origin_mm: Vec2,
    /// The odom frame's x axis, rad counter-clockwise from the plane's +x.
    pub yaw_rad: f64,
}

impl PlaneFrame {
    /// A pose in the odom frame, on the plane (z, roll and pitch dropped).
    pub fn to_plane(&self, pose: &Pose) -> Pose2 {
        let (s, c) = self.yaw_rad.sin_cos();
        let (x, y) = (pose.position.x * MM_PER_M, pose.position.y * MM_PER_M);
        Pose2 {
            position: self.origin_mm + Vec2::new(c * x - s * y, s * x + c * y),
            heading: wrap_angle(self.yaw_rad + pose.orientation.yaw()),
        }
    }

    /// A pose on the plane, in the odom frame (z = 0, level).
    pub fn to_ros(&self, pose: &Pose2) -> Pose {
        let (s, c) = self.yaw_rad.sin_cos();
        let d = pose.position - self.origin_mm;
        Pose {
            position: Point {
                x: (c * d.x + s * d.y) / MM_PER_M,
                y: (-s * d.x + c * d.y) / MM_PER_M,
                z: 0.0,
            },
            orientation: Quaternion::from_yaw(wrap_angle(pose.heading - self.yaw_rad)),
        }
    }
}

/// Where a base at `pose` (on the plane) is after driving the body twist `twist` (ROS: in the
/// base's own frame, x forward, y left, m/s and rad/s, as `nav_msgs/Odometry` reports it) for
/// `dt_s` seconds: the mid-point rule, as uvs's unicycle steps.
pub fn drive_for(pose: &Pose2, twist: &Twist, dt_s: f64) -> Pose2 {
    let turn = twist.angular.z * dt_s;
    let (s, c) = (pose.heading + 0.5 * turn).sin_cos();
    let (fwd, left) = (
        twist.linear.x * dt_s * MM_PER_M,
        twist.linear.y * dt_s * MM_PER_M,
    );
    Pose2 {
        position: pose.position + Vec2::new(c * fwd - s * left, s * fwd + c * left),
        heading: wrap_angle(pose.heading + turn),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn a_known_pose_lands_where_it_should() {
        // The odom frame at (100, 200) mm, turned 90°: its x axis is the plane's +y.
        let frame = PlaneFrame {
            origin_mm: Vec2::new(100.0, 200.0),
            yaw_rad: FRAC_PI_2,
        };
        // 1 m forward and 0.5 m left in odom, facing odom's +y (yaw 90°).
        let pose = Pose {
            position: Point {
                x: 1.0,
                y: 0.5,
                z: 0.3,
            },
            orientation: Quaternion::from_yaw(FRAC_PI_2),
        };
        let p = frame.to_plane(&pose);
        // odom +x = plane +y, odom +y = plane −x.
        assert!(
            (p.position - Vec2::new(100.0 - 500.0, 200.0 + 1000.0)).norm() < 1e-9,
            "{p:?}"
        );
        // Facing odom's +y = the plane's −x.
        assert!(
            (p.heading.abs() - std::f64::consts::PI).abs() < 1e-12,
            "{p:?}"
        );
    }

    proptest! {
        #[test]
        fn plane_and_odom_round_trip(
            ox in -5e3f64..5e3, oy in -5e3f64..5e3, yaw in -7.0f64..7.0,
            x in -5e3f64..5e3, y in -5e3f64..5e3, heading in -3.1f64..3.1,
        ) {
            let frame = PlaneFrame { origin_mm: Vec2::new(ox, oy), yaw_rad: yaw };
            let p = Pose2 { position: Vec2::new(x, y), heading };
            let back = frame.to_plane(&frame.to_ros(&p));
            prop_assert!((back.position - p.position).norm() < 1e-9);
            prop_assert!(wrap_angle(back.heading - heading).abs() < 1e-9);
        }
    }

    #[test]
    fn a_body_twist_drives_along_the_heading() {
        use crate::msg::Vector3;
        let pose = Pose2 {
            position: Vec2::new(100.0, 0.0),
            heading: FRAC_PI_2,
        };
        let twist = |x, y, z| Twist {
            linear: Vector3 { x, y, z: 0.0 },
            angular: Vector3 { x: 0.0, y: 0.0, z },
        };
        // Facing +y at 0.5 m/s for 20 ms: 10 mm along +y; y (left) is −x on the plane.
        let p = drive_for(&pose, &twist(0.5, 0.0, 0.0), 0.02);
        assert!((p.position - Vec2::new(100.0, 10.0)).norm() < 1e-9, "{p:?}");
        let p = drive_for(&pose, &twist(0.0, 0.5, 0.0), 0.02);
        assert!((p.position - Vec2::new(90.0, 0.0)).norm() < 1e-9, "{p:?}");
        // Turning π/2 while driving: the mid-point heading is 3π/4.
        let p = drive_for(&pose, &twist(1.0, 0.0, FRAC_PI_2 / 0.02), 0.02);
        let d = 20.0 * std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (p.position - Vec2::new(100.0 - d, d)).norm() < 1e-9,
            "{p:?}"
        );
        assert!(
            (p.heading - std::f64::consts::PI).abs() < 1e-9
                || (p.heading + std::f64::consts::PI).abs() < 1e-9
        );
        assert_eq!(drive_for(&pose, &Twist::STOP, 1.0), pose);
    }
}
