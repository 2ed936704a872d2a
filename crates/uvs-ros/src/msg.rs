//! ROS 2 messages as serde types. Each struct has the fields of its `.msg` definition in order
//! and with the same primitive types, which is all CDR encodes (no names, no tags): a `Twist`
//! serialised by RustDDS is byte for byte the one rclcpp or Cyclone DDS writes.

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// A ROS 2 message type's names.
pub trait RosMessage {
    /// Its package, e.g. `geometry_msgs`.
    const PACKAGE: &'static str;
    /// Its type, e.g. `Twist`.
    const NAME: &'static str;

    /// The DDS type name ROS 2 gives it, e.g. `geometry_msgs::msg::dds_::Twist_`.
    fn dds_type_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }
}

macro_rules! ros_message {
    ($t:ty, $package:literal, $name:literal) => {
        impl RosMessage for $t {
            const PACKAGE: &'static str = $package;
            const NAME: &'static str = $name;
        }
    };
}

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds (of the sender's clock; ROS time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second, 0 … 999,999,999.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the clock's epoch (seconds saturate at `i32::MAX`).
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the clock's epoch (`None` before it).
    pub fn as_nanos(&self) -> Option<u64> {
        u64::try_from(self.sec)
            .ok()
            .map(|s| s * 1_000_000_000 + u64::from(self.nanosec))
    }
}
ros_message!(Time, "builtin_interfaces", "Time");

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// The frame the data is in, e.g. `odom`.
    pub frame_id: String,
}
ros_message!(Header, "std_msgs", "Header");

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}
ros_message!(Vector3, "geometry_msgs", "Vector3");

/// `geometry_msgs/msg/Point`, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}
ros_message!(Point, "geometry_msgs", "Point");

/// `geometry_msgs/msg/Quaternion` (x, y, z, w; the identity is w = 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}
ros_message!(Quaternion, "geometry_msgs", "Quaternion");

impl Default for Quaternion {
    fn default() -> Self {
        Self::from_yaw(0.0)
    }
}

impl Quaternion {
    /// A rotation by `yaw` (rad) about z.
    pub fn from_yaw(yaw: f64) -> Self {
        let (s, c) = (0.5 * yaw).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }

    /// The rotation's yaw about z (rad, in [−π, π]): the heading of a base on a level floor,
    /// whatever its quaternion's norm or sign.
    pub fn yaw(&self) -> f64 {
        let Self { x, y, z, w } = *self;
        (2.0 * (w * z + x * y)).atan2(w * w + x * x - y * y - z * z)
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position, metres.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}
ros_message!(Pose, "geometry_msgs", "Pose");

/// `geometry_msgs/msg/PoseWithCovariance`: the 6 × 6 covariance of (x, y, z, roll, pitch,
/// yaw), row-major.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its covariance.
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}
ros_message!(PoseWithCovariance, "geometry_msgs", "PoseWithCovariance");

impl Default for PoseWithCovariance {
    fn default() -> Self {
        Self {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

/// `geometry_msgs/msg/Twist`: a velocity in the base's own frame (x forward, y left; m/s and
/// rad/s). All zeros stops a base.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s (z: the turn rate, counter-clockwise).
    pub angular: Vector3,
}
ros_message!(Twist, "geometry_msgs", "Twist");

impl Twist {
    /// The zero twist: stop.
    pub const STOP: Twist = Twist {
        linear: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
    };
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Its covariance (row-major 6 × 6).
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}
ros_message!(TwistWithCovariance, "geometry_msgs", "TwistWithCovariance");

impl Default for TwistWithCovariance {
    fn default() -> Self {
        Self {
            twist: Twist::default(),
            covariance: [0.0; 36],
        }
    }
}

/// `nav_msgs/msg/Odometry`: the pose in `header.frame_id` (e.g. `odom`) and the twist in
/// `child_frame_id` (the base's own frame, e.g. `base_link`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The twist's frame.
    pub child_frame_id: String,
    /// The base's pose.
    pub pose: PoseWithCovariance,
    /// The base's velocity.
    pub twist: TwistWithCovariance,
}
ros_message!(Odometry, "nav_msgs", "Odometry");

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn dds_type_names_are_ros_2s() {
        assert_eq!(Twist::dds_type_name(), "geometry_msgs::msg::dds_::Twist_");
        assert_eq!(Odometry::dds_type_name(), "nav_msgs::msg::dds_::Odometry_");
    }

    #[test]
    fn time_splits_nanoseconds() {
        let t = Time::from_nanos(12_345_678_901);
        assert_eq!((t.sec, t.nanosec), (12, 345_678_901));
        assert_eq!(t.as_nanos(), Some(12_345_678_901));
        assert_eq!(
            Time {
                sec: -1,
                nanosec: 0
            }
            .as_nanos(),
            None
        );
    }

    proptest! {
        #[test]
        fn a_yaw_survives_its_quaternion(yaw in -3.1f64..3.1, scale in 0.1f64..10.0, flip in any::<bool>()) {
            let q = Quaternion::from_yaw(yaw);
            let s = if flip { -scale } else { scale };
            let scaled = Quaternion { x: q.x * s, y: q.y * s, z: q.z * s, w: q.w * s };
            prop_assert!((scaled.yaw() - yaw).abs() < 1e-9, "{} vs {yaw}", scaled.yaw());
        }
    }
}
