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
//!
//! [`dds`] is the robot's side on DDS (`ros2-client`), [`host`] the service that joins the two
//! (binary `uvs-robot-ros2`, which the supervisor starts as the `odometry` service of a
//! pipeline with `robot.plant.kind = "ros2"`).

pub mod bench;
pub mod dds;
pub mod host;

use uvs_core::Vec2;
use uvs_core::drive::Pose2;
use uvs_ros::command::TwistLaw;
use uvs_ros::frame::{PlaneFrame, drive_for};
use uvs_ros::link::RobotLink;
use uvs_ros::msg::{Odometry, Twist};

/// A pose the robot reported, on the plane, with its body twist and when it held
/// (CLOCK_MONOTONIC ns on this host).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reading {
    pose: Pose2,
    twist: Twist,
    at_ns: u64,
}

/// The stage (see the module docs).
#[derive(Debug, Clone)]
pub struct RobotDriver {
    /// Δp to Twist.
    law: TwistLaw,
    frame: PlaneFrame,
    period_s: f64,
    timeout_ns: u64,
    odometry: Option<Reading>,
    truth: Option<Reading>,
    /// When the newest Twist that was not a stop was sent.
    driving_since: Option<u64>,
    /// The Twists sent lately, with when (oldest first): what the robot drives by after the
    /// report it made last.
    sent: std::collections::VecDeque<(u64, Twist)>,
}

/// The most Twists [`RobotDriver`] keeps (a few periods' worth, several a period at most).
const SENT_KEPT: usize = 32;

impl RobotDriver {
    /// The stage for the robot of `link`, at a tick of `period_ms`, refusing commands older
    /// than `command_timeout_ms`.
    pub fn new(link: &RobotLink, period_ms: f64, command_timeout_ms: f64) -> Self {
        Self {
            law: TwistLaw::new(&link.base(), period_ms / 1000.0),
            frame: link.frame(),
            period_s: period_ms / 1000.0,
            timeout_ns: (command_timeout_ms.max(0.0) * 1e6) as u64,
            odometry: None,
            truth: None,
            driving_since: None,
            sent: std::collections::VecDeque::with_capacity(SENT_KEPT),
        }
    }

    /// Notes `twist` sent at `now_ns`.
    fn sent(&mut self, now_ns: u64, twist: Twist) {
        if self.sent.len() == SENT_KEPT {
            self.sent.pop_front();
        }
        self.sent.push_back((now_ns, twist));
    }

    /// The longest a reading is carried forward by its twist ([`RobotDriver::odometry_at`]):
    /// two periods. An older one is taken as it is (the robot has stopped reporting; its
    /// twist says nothing about the present).
    pub fn max_extrapolation_ns(&self) -> u64 {
        (2.0 * self.period_s * 1e9) as u64
    }

    /// `msg` (which held at `at_ns`) on the plane, if it is finite.
    fn reading(&self, msg: &Odometry, at_ns: u64) -> Option<Reading> {
        let pose = self.frame.to_plane(&msg.pose.pose);
        let twist = msg.twist.twist;
        let finite = pose.position.iter().all(|v| v.is_finite())
            && pose.heading.is_finite()
            && [twist.linear.x, twist.linear.y, twist.angular.z]
                .iter()
                .all(|v| v.is_finite());
        finite.then_some(Reading { pose, twist, at_ns })
    }

    /// `r` carried forward to `now_ns`: by the twist it reported, then by each Twist sent
    /// since, from when it was sent (the robot drives by the newest it has); for at most
    /// [`RobotDriver::max_extrapolation_ns`].
    fn at(&self, r: &Reading, now_ns: u64) -> Pose2 {
        if now_ns.saturating_sub(r.at_ns) > self.max_extrapolation_ns() {
            return r.pose;
        }
        let (mut pose, mut since, mut twist) = (r.pose, r.at_ns, r.twist);
        for &(t, next) in self
            .sent
            .iter()
            .filter(|(t, _)| *t > r.at_ns && *t < now_ns)
        {
            pose = drive_for(&pose, &twist, (t - since) as f64 * 1e-9);
            (since, twist) = (t, next);
        }
        drive_for(&pose, &twist, now_ns.saturating_sub(since) as f64 * 1e-9)
    }

    /// Takes the robot's odometry, which held at `at_ns` (its stamp on this host's clock, or
    /// its arrival); a non-finite one is dropped.
    pub fn on_odometry(&mut self, msg: &Odometry, at_ns: u64) {
        self.odometry = self.reading(msg, at_ns).or(self.odometry);
    }

    /// Takes the robot's exact pose (a simulator's ground truth), as
    /// [`RobotDriver::on_odometry`].
    pub fn on_truth(&mut self, msg: &Odometry, at_ns: u64) {
        self.truth = self.reading(msg, at_ns).or(self.truth);
    }

    /// The robot's odometry at `now_ns`: the newest, carried forward by the twist it reported
    /// and the Twists sent since (`None` before the robot's first). A tick's odometry is the
    /// robot's pose at the tick, not at whenever in the period the robot last reported.
    pub fn odometry_at(&self, now_ns: u64) -> Option<Pose2> {
        self.odometry.as_ref().map(|r| self.at(r, now_ns))
    }

    /// The robot's exact pose at `now_ns`, as [`RobotDriver::odometry_at`] (`None` without a
    /// ground-truth topic).
    pub fn truth_at(&self, now_ns: u64) -> Option<Pose2> {
        self.truth.as_ref().map(|r| self.at(r, now_ns))
    }

    /// A command Δp (mm) computed for the tick that began at `tick_ns`, arrived at `now_ns`:
    /// the Twist to send now, or `None` when it is older than the timeout (the robot is told
    /// to stop at the next tick instead) or no odometry has come yet (its heading is unknown).
    pub fn on_command(&mut self, dp: &Vec2, tick_ns: u64, now_ns: u64) -> Option<Twist> {
        if now_ns.saturating_sub(tick_ns) > self.timeout_ns {
            return None;
        }
        let heading = self.odometry_at(now_ns)?.heading;
        let twist = self.law.twist(dp, heading);
        self.driving_since = (twist != Twist::STOP).then_some(now_ns);
        self.sent(now_ns, twist);
        Some(twist)
    }

    /// At a tick at `now_ns`: a stop when the newest Twist that drove is older than the timeout
    /// (or there was none), else nothing (the robot keeps its command).
    pub fn on_tick(&mut self, now_ns: u64) -> Option<Twist> {
        match self.driving_since {
            Some(t) if now_ns.saturating_sub(t) <= self.timeout_ns => None,
            _ => {
                self.sent(now_ns, Twist::STOP);
                Some(self.stop())
            }
        }
    }

    /// Stop now (the run's end, a signal): the zero Twist to send.
    pub fn stop(&mut self) -> Twist {
        self.driving_since = None;
        self.law.halt();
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
            accel_mm: None,
            turn_accel_deg: None,
            steer_gain: 1.0,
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
        d.on_odometry(&odometry_at(0.5, std::f64::consts::PI), 0);
        let pose = d.odometry_at(MS).expect("odometry");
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
        d.on_odometry(&odometry_at(0.0, 0.0), 0);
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
        d.on_odometry(&odometry_at(f64::NAN, 0.0), 0);
        d.on_truth(&odometry_at(f64::INFINITY, 0.0), 0);
        assert_eq!((d.odometry_at(0), d.truth_at(0)), (None, None));
        d.on_truth(&odometry_at(1.0, 0.0), 0);
        assert!((d.truth_at(0).expect("truth").position.x - 1100.0).abs() < 1e-9);
        let mut moving = odometry_at(1.0, 0.0);
        moving.twist.twist.linear.x = f64::NAN;
        d.on_truth(&moving, MS);
        assert!((d.truth_at(MS).expect("the last finite").position.x - 1100.0).abs() < 1e-9);
    }

    #[test]
    fn a_reading_is_carried_to_the_tick_by_its_twist_for_at_most_two_periods() {
        let mut d = RobotDriver::new(&link(), 20.0, 100.0);
        let mut msg = odometry_at(0.0, 0.0);
        msg.twist.twist.linear.x = 0.5; // 0.5 m/s forward, along +x on the plane
        d.on_odometry(&msg, 10 * MS);
        let x = |t| d.odometry_at(t).expect("odometry").position.x;
        assert!((x(10 * MS) - 100.0).abs() < 1e-9, "as reported");
        assert!((x(25 * MS) - 107.5).abs() < 1e-9, "15 ms later: 7.5 mm on");
        assert!((x(50 * MS) - 120.0).abs() < 1e-9, "two periods on: 20 mm");
        assert!((x(51 * MS) - 100.0).abs() < 1e-9, "older: as reported");
        assert!((x(MS) - 100.0).abs() < 1e-9, "never carried backward");
    }

    #[test]
    fn a_reading_is_carried_by_the_twists_sent_after_it() {
        let mut d = RobotDriver::new(&link(), 20.0, 100.0);
        let mut msg = odometry_at(0.0, 0.0);
        msg.twist.twist.linear.x = 0.5; // reported: 0.5 m/s along +x
        d.on_odometry(&msg, 0);
        // A stop at 10 ms: 5 mm, then standing.
        assert_eq!(d.on_tick(10 * MS), Some(Twist::STOP));
        let x = |d: &RobotDriver, t| d.odometry_at(t).expect("odometry").position.x;
        assert!((x(&d, 30 * MS) - 105.0).abs() < 1e-9, "{}", x(&d, 30 * MS));
        // A command at 30 ms: 10 mm a 20 ms tick = 0.5 m/s from then on.
        let t = d
            .on_command(&Vec2::new(10.0, 0.0), 30 * MS, 30 * MS)
            .expect("fresh");
        assert!((t.linear.x - 0.5).abs() < 1e-9);
        assert!((x(&d, 34 * MS) - 107.0).abs() < 1e-9, "{}", x(&d, 34 * MS));
        // A newer reading replaces the past: only what was sent after it counts.
        let mut later = odometry_at(0.01, 0.0);
        later.twist.twist.linear.x = 0.5;
        d.on_odometry(&later, 32 * MS);
        assert!((x(&d, 34 * MS) - 111.0).abs() < 1e-9, "{}", x(&d, 34 * MS));
    }
}
