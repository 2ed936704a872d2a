//! How uvs reaches a ROS 2 robot (`robot.plant = { kind = "ros2", … }`): its topics, their QoS,
//! the DDS domain, what kind of base it is and its limits, and where its odom frame lies on
//! uvs's plane.

use crate::command::Base;
use crate::frame::PlaneFrame;
use serde::{Deserialize, Serialize};
use uvs_core::Vec2;
use uvs_core::drive::{DriveDynamics, UnicycleLimits};

/// DDS reliability of the robot's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Resent until acknowledged (ROS 2's default for publishers).
    #[default]
    Reliable,
    /// Sent once (ROS 2's sensor-data profile).
    BestEffort,
}

/// What kind of base the robot is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaseKind {
    /// Differential drive: `linear.x` and `angular.z` (a Pioneer, a TurtleBot).
    #[default]
    Differential,
    /// Holonomic (mecanum, omni): `linear.x` and `linear.y`.
    Holonomic,
}

/// A ROS 2 robot's link (the `robot.plant` keys of `kind = "ros2"`). Limits are per tick, as
/// the simulated unicycle's: at a 20 ms tick, 80 mm is 4 m/s and 45° is 39.3 rad/s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotLink {
    /// The commands' topic (`geometry_msgs/msg/Twist`).
    #[serde(default = "default_cmd_vel")]
    pub cmd_vel: String,
    /// The robot's odometry (`nav_msgs/msg/Odometry`).
    #[serde(default = "default_odom")]
    pub odom: String,
    /// The robot's exact pose, where a simulator gives one (`nav_msgs/msg/Odometry`, e.g.
    /// Gazebo's ground-truth plugin): what a simulated camera renders and what metrics are
    /// computed against. None: a real robot seen by a real camera.
    #[serde(default)]
    pub truth: Option<String>,
    /// ROS_DOMAIN_ID.
    #[serde(default)]
    pub domain_id: u16,
    /// The topics' reliability.
    #[serde(default)]
    pub reliability: Reliability,
    /// The topics' history depth (keep last).
    #[serde(default = "default_depth")]
    pub depth: usize,
    /// The kind of base.
    #[serde(default)]
    pub base: BaseKind,
    /// Largest travel per tick, mm.
    pub max_speed_mm: f64,
    /// Largest turn per tick, degrees (a differential base).
    #[serde(default = "default_max_turn_deg")]
    pub max_turn_deg: f64,
    /// Largest change of a differential base's forward speed, mm per tick per tick (twin
    /// `accel_mm_s2`): its driver's acceleration limit, which the Twists then keep to. None:
    /// any speed at once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_mm: Option<f64>,
    /// Largest change of a differential base's turn rate, degrees per tick per tick (twin
    /// `turn_accel_deg_s2`). None: any turn rate at once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turn_accel_deg: Option<f64>,
    /// The part of the heading error a differential base is turned each tick (twin
    /// `steer_time_constant_s`; see [`DriveDynamics::steer_gain`]).
    #[serde(default = "default_steer_gain")]
    pub steer_gain: f64,
    /// Where the odom frame's origin is on the plane, mm.
    #[serde(default)]
    pub origin_mm: [f64; 2],
    /// The odom frame's x axis on the plane, degrees counter-clockwise from +x.
    #[serde(default)]
    pub yaw_deg: f64,
}

fn default_cmd_vel() -> String {
    "/cmd_vel".into()
}

fn default_odom() -> String {
    "/odom".into()
}

fn default_depth() -> usize {
    10
}

fn default_steer_gain() -> f64 {
    1.0
}

fn default_max_turn_deg() -> f64 {
    45.0
}

impl RobotLink {
    /// The base and its limits.
    pub fn base(&self) -> Base {
        match self.base {
            BaseKind::Differential => Base::Differential {
                limits: UnicycleLimits {
                    max_speed_mm: self.max_speed_mm,
                    max_turn_rad: self.max_turn_deg.to_radians(),
                },
                dynamics: DriveDynamics {
                    accel_mm: self.accel_mm.unwrap_or(f64::INFINITY),
                    turn_accel_rad: self.turn_accel_deg.map_or(f64::INFINITY, f64::to_radians),
                    steer_gain: self.steer_gain,
                },
            },
            BaseKind::Holonomic => Base::Holonomic {
                max_speed_mm: self.max_speed_mm,
            },
        }
    }

    /// The odom frame's place on the plane.
    pub fn frame(&self) -> PlaneFrame {
        PlaneFrame {
            origin_mm: Vec2::from(self.origin_mm),
            yaw_rad: self.yaw_deg.to_radians(),
        }
    }

    /// The first key out of range, with its value and the allowed range, if any.
    pub fn check(&self) -> Result<(), (&'static str, String, &'static str)> {
        let topic = |t: &str| t.starts_with('/') && t.len() > 1 && !t.contains(char::is_whitespace);
        if !topic(&self.cmd_vel) {
            return Err((
                "cmd_vel",
                self.cmd_vel.clone(),
                "a topic name such as \"/cmd_vel\"",
            ));
        }
        if !topic(&self.odom) {
            return Err(("odom", self.odom.clone(), "a topic name such as \"/odom\""));
        }
        if let Some(t) = self.truth.as_deref().filter(|t| !topic(t)) {
            return Err((
                "truth",
                t.to_owned(),
                "a topic name such as \"/ground_truth\"",
            ));
        }
        // ROS 2 (and DDS's port mapping) allow domain ids 0 … 232.
        if self.domain_id > 232 {
            return Err(("domain_id", self.domain_id.to_string(), "0 … 232"));
        }
        if self.depth == 0 || self.depth > 1000 {
            return Err(("depth", self.depth.to_string(), "1 … 1000"));
        }
        if !(self.max_speed_mm > 0.0 && self.max_speed_mm.is_finite()) {
            return Err(("max_speed_mm", self.max_speed_mm.to_string(), "> 0"));
        }
        if !(self.max_turn_deg > 0.0 && self.max_turn_deg <= 180.0) {
            return Err((
                "max_turn_deg",
                self.max_turn_deg.to_string(),
                "0 < max_turn_deg ≤ 180",
            ));
        }
        for (key, v) in [
            ("accel_mm", self.accel_mm),
            ("turn_accel_deg", self.turn_accel_deg),
        ] {
            if let Some(v) = v.filter(|v| !(*v > 0.0 && v.is_finite())) {
                return Err((key, v.to_string(), "a finite number > 0"));
            }
        }
        if !(self.steer_gain > 0.0 && self.steer_gain <= 1.0) {
            return Err((
                "steer_gain",
                self.steer_gain.to_string(),
                "0 < steer_gain ≤ 1 (steer_time_constant_s > 0)",
            ));
        }
        if !self.origin_mm.iter().all(|v| v.is_finite()) {
            return Err(("origin_mm", format!("{:?}", self.origin_mm), "finite mm"));
        }
        if !self.yaw_deg.is_finite() {
            return Err(("yaw_deg", self.yaw_deg.to_string(), "finite degrees"));
        }
        Ok(())
    }
}
