//! The ROS 2 robot bridge's stage: what a real robot is told, and what is read from it, as a
//! state machine over times and messages (no I/O, no clock: the host passes the times in).
//!
//! * A command (Δp for a tick) becomes the robot's `Twist` as soon as it arrives, if the tick
//!   it was computed for began within `robot.command_timeout_ms` ([`RobotDriver::on_command`]);
//!   a stale one is refused.
//! * At each tick, a robot without a fresh command within the timeout is told to stop (a zero
//!   `Twist`, every tick while it stands: a base's own watchdog wants commands)
//!   ([`RobotDriver::on_tick`]); every early end stops it too ([`RobotDriver::stop`]).
//! * The robot's odometry and (where a simulator gives it) its exact pose are taken into uvs's
//!   plane as they arrive; each tick reports the newest ([`RobotDriver::odometry`]).

use uvs_core::Vec2;
use uvs_core::drive::Pose2;
use uvs_ros::command::{Base, twist_for};
use uvs_ros::frame::PlaneFrame;
use uvs_ros::link::RobotLink;
use uvs_ros::msg::{Odometry, Twist};

/// The stage (see the module docs).
#[derive(Debug, Clone)]
pub struct RobotDriver {
    base: Base,
    frame: PlaneFrame,
    period_s: f64,
    timeout_ns: u64,
    odometry: Option<Pose2>,
    truth: Option<Pose2>,
    /// When the newest Twist that was not a stop was sent.
    driving_since: Option<u64>,
}

impl RobotDriver {
    /// The stage for the robot of `link`, at a tick of `period_ms`, refusing commands older
    /// than `command_timeout_ms`.
    pub fn new(link: &RobotLink, period_ms: f64, command_timeout_ms: f64) -> Self {
        Self {
            base: link.base(),
            frame: link.frame(),
            period_s: period_ms / 1000.0,
            timeout_ns: (command_timeout_ms.max(0.0) * 1e6) as u64,
            odometry: None,
            truth: None,
            driving_since: None,
        }
    }

    /// `msg`'s pose on the plane, if it is finite.
    fn on_plane(&self, msg: &Odometry) -> Option<Pose2> {
        let pose = self.frame.to_plane(&msg.pose.pose);
        (pose.position.iter().all(|v| v.is_finite()) && pose.heading.is_finite()).then_some(pose)
    }

    /// Takes the robot's odometry (a non-finite one is dropped).
    pub fn on_odometry(&mut self, msg: &Odometry) {
        self.odometry = self.on_plane(msg).or(self.odometry);
    }

    /// Takes the robot's exact pose (a simulator's ground truth; a non-finite one is dropped).
    pub fn on_truth(&mut self, msg: &Odometry) {
        self.truth = self.on_plane(msg).or(self.truth);
    }

    /// The newest odometry, on the plane (`None` before the robot's first).
    pub fn odometry(&self) -> Option<Pose2> {
        self.odometry
    }

    /// The newest exact pose, on the plane (`None` without a ground-truth topic).
    pub fn truth(&self) -> Option<Pose2> {
        self.truth
    }

    /// A command Δp (mm) computed for the tick that began at `tick_ns`, arrived at `now_ns`:
    /// the Twist to send now, or `None` when it is older than the timeout (the robot is told
    /// to stop at the next tick instead) or no odometry has come yet (its heading is unknown).
    pub fn on_command(&mut self, dp: &Vec2, tick_ns: u64, now_ns: u64) -> Option<Twist> {
        if now_ns.saturating_sub(tick_ns) > self.timeout_ns {
            return None;
        }
        let heading = self.odometry?.heading;
        let twist = twist_for(dp, heading, &self.base, self.period_s);
        self.driving_since = (twist != Twist::STOP).then_some(now_ns);
        Some(twist)
    }

    /// At a tick at `now_ns`: a stop when the newest Twist that drove is older than the timeout
    /// (or there was none), else nothing (the robot keeps its command).
    pub fn on_tick(&mut self, now_ns: u64) -> Option<Twist> {
        match self.driving_since {
            Some(t) if now_ns.saturating_sub(t) <= self.timeout_ns => None,
            _ => Some(self.stop()),
        }
    }

    /// Stop now (the run's end, a signal): the zero Twist to send.
    pub fn stop(&mut self) -> Twist {
        self.driving_since = None;
        Twist::STOP
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uvs_ros::msg::{Point, Pose, PoseWithCovariance, Quaternion};

    const MS: u64 = 1_000_000;

    /// A differential base at 20 mm and 45° per tick, its odom frame's origin at (100, 0) mm.
    fn link() -> RobotLink {
        RobotLink {
            cmd_vel: "/cmd_vel".into(),
            odom: "/odom".into(),
            truth: None,
            domain_id: 0,
            reliability: Default::default(),
            depth: 10,
            base: Default::default(),
            max_speed_mm: 20.0,
            max_turn_deg: 45.0,
            origin_mm: [100.0, 0.0],
            yaw_deg: 0.0,
        }
    }

    fn odometry_at(x_m: f64, yaw: f64) -> Odometry {
        Odometry {
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: x_m,
                        y: 0.0,
                        z: 0.0,
                    },
                    orientation: Quaternion::from_yaw(yaw),
                },
                ..Default::default()
            },
            ..Default::default()
        }
    }

    #[test]
    fn odometry_lands_on_the_plane_and_commands_follow_its_heading() {
        let mut d = RobotDriver::new(&link(), 20.0, 100.0);
        assert_eq!(
            d.on_command(&Vec2::new(10.0, 0.0), 0, MS),
            None,
            "no heading yet"
        );
        d.on_odometry(&odometry_at(0.5, std::f64::consts::PI));
        let pose = d.odometry().expect("odometry");
        assert!(
            (pose.position - Vec2::new(600.0, 0.0)).norm() < 1e-9,
            "{pose:?}"
        );
        // Facing −x: a command along −x is straight ahead, 10 mm in 20 ms = 0.5 m/s.
        let t = d.on_command(&Vec2::new(-10.0, 0.0), 0, MS).expect("fresh");
        assert!(
            (t.linear.x - 0.5).abs() < 1e-9 && t.angular.z.abs() < 1e-9,
            "{t:?}"
        );
    }

    #[test]
    fn a_stale_command_is_refused_and_a_robot_without_commands_is_stopped() {
        let mut d = RobotDriver::new(&link(), 20.0, 100.0);
        d.on_odometry(&odometry_at(0.0, 0.0));
        assert_eq!(d.on_tick(0), Some(Twist::STOP), "never commanded");
        assert!(
            d.on_command(&Vec2::new(10.0, 0.0), 0, 100 * MS).is_some(),
            "at the bound"
        );
        assert_eq!(
            d.on_tick(150 * MS),
            None,
            "driving: 50 ms since its command"
        );
        assert_eq!(d.on_tick(200 * MS), None, "100 ms: still within");
        assert_eq!(d.on_tick(201 * MS), Some(Twist::STOP), "past the timeout");
        assert_eq!(
            d.on_tick(221 * MS),
            Some(Twist::STOP),
            "and every tick after"
        );
        assert_eq!(
            d.on_command(&Vec2::new(10.0, 0.0), 0, 101 * MS),
            None,
            "stale"
        );
        // A command to stand still drives nothing: the next tick stops.
        assert_eq!(
            d.on_command(&Vec2::zeros(), 300 * MS, 301 * MS),
            Some(Twist::STOP)
        );
        assert_eq!(d.on_tick(302 * MS), Some(Twist::STOP));
        // stop() ends driving at once.
        assert!(
            d.on_command(&Vec2::new(5.0, 0.0), 400 * MS, 401 * MS)
                .is_some()
        );
        assert_eq!(d.stop(), Twist::STOP);
        assert_eq!(d.on_tick(402 * MS), Some(Twist::STOP));
    }

    #[test]
    fn non_finite_poses_are_not_taken() {
        let mut d = RobotDriver::new(&link(), 20.0, 100.0);
        d.on_odometry(&odometry_at(f64::NAN, 0.0));
        d.on_truth(&odometry_at(f64::INFINITY, 0.0));
        assert_eq!((d.odometry(), d.truth()), (None, None));
        d.on_truth(&odometry_at(1.0, 0.0));
        assert!((d.truth().expect("truth").position.x - 1100.0).abs() < 1e-9);
    }
}
