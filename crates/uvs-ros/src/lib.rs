//! ROS 2 for uvs, without a ROS installation.
//!
//! * [`msg`]: the messages a mobile robot speaks (`geometry_msgs/msg/Twist` on `/cmd_vel`,
//!   `nav_msgs/msg/Odometry` on `/odom`), as serde types laid out field for field as their
//!   `.msg` definitions, so that CDR (ROS 2's encoding over DDS) gives ROS 2's bytes.
//! * [`frame`]: where the robot's odometry frame lies on uvs's plane, and the conversions
//!   between ROS's conventions (x forward, y left, metres, radians, quaternions) and the plane's
//!   (mm, heading counter-clockwise from +x).
//! * [`link`]: how uvs reaches a robot (`robot.plant = { kind = "ros2", … }`): topics, QoS,
//!   domain, base, limits, frame.
//! * [`command`]: a tick's displacement command as the `Twist` a differential-drive or a
//!   holonomic base takes, within its limits.
//!
//! No I/O: the DDS transport is the robot bridge's.

pub mod command;
pub mod frame;
pub mod link;
pub mod msg;

pub use command::{Base, TwistLaw};
pub use frame::PlaneFrame;
pub use link::RobotLink;
pub use msg::{Odometry, RosMessage, Twist};
