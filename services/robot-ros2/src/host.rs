//! The service host of the ROS 2 robot bridge (binary `uvs-robot-ros2`): the odometry stage of
//! a pipeline whose robot is real (`robot.plant = { kind = "ros2", … }`, real time only). The
//! supervisor starts it as the `odometry` service; the run protocol is the odometry's.
//!
//! * On `Start` it waits for the robot's first odometry (and exact pose, with a `truth`
//!   topic) before it reports ready: a run never starts on a robot that is not there.
//! * On `GO` it publishes tick 0 and starts a clock of `pipeline.period_ms`; at each tick it
//!   publishes the robot's newest odometry (uvs `Odometry`, to the estimator) and its newest
//!   exact pose (uvs `Truth`, to the camera and the recorder; the odometry where there is
//!   none), with what the robot did over the period.
//! * Each command becomes the robot's Twist as it arrives ([`RobotDriver::on_command`]); a
//!   tick without a fresh command within `robot.command_timeout_ms` sends a zero Twist, every
//!   tick while it lasts ([`RobotDriver::on_tick`]). The run's end, `EXIT`, SIGINT/SIGTERM and
//!   every error send a zero Twist before the process exits ([`StopOnExit`]). A SIGKILL of the
//!   bridge itself cannot: the robot's own watchdog must stop it then (ROS 2 bases have one).
//! * Every Twist sent is published on the bus too ([`RobotTwist`], with the command's hops and
//!   the bridge's), so the probe splits command → DDS; the odometry's hops carry the robot's
//!   stamp, so the probe splits robot → bus.

use crate::RobotDriver;
use crate::dds::{Arrived, DdsRobot};
use anyhow::Result;
use std::time::Duration;
use uvs_bus::BusError;
use uvs_config::Link;
use uvs_core::drive::Pose2;
use uvs_msg::{
    CommandMsg, Execution, Header, NO_TICK, Odometry, RobotTwist, StageId, Truth, monotonic_ns,
    topic,
};
use uvs_ros::msg::{self, Twist};
use uvs_service::{Flow, RunEvent, ServiceArgs, Ticker, UsageError, Wake, millis, start};
use uvs_sim::path::TargetPath;
use uvs_sim::plant::PlantSpec;

/// How long `Start` waits for the robot's first odometry.
pub const ROBOT_WAIT: Duration = Duration::from_secs(8);

/// How often a zero Twist is written when the bridge stops, and how long apart: a reliable
/// writer resends a lost one only while the process lives.
const FINAL_STOPS: (u32, Duration) = (3, Duration::from_millis(20));

/// Sends the robot a zero Twist when dropped: on every way out of [`run`].
struct StopOnExit<'a>(&'a DdsRobot);

impl Drop for StopOnExit<'_> {
    fn drop(&mut self) {
        for _ in 0..FINAL_STOPS.0 {
            if let Err(e) = self.0.send(Twist::STOP) {
                tracing::error!("the robot's last stop: {e}");
            }
            std::thread::sleep(FINAL_STOPS.1);
        }
        tracing::info!("robot stopped");
    }
}

/// One run.
struct Run {
    run: u64,
    driver: RobotDriver,
    path: TargetPath,
    clock: Option<Ticker>,
    /// The tick published last.
    tick: u64,
    /// The pose published with it (for what the robot did over the next period).
    pose: Option<Pose2>,
    /// The newest command forwarded this period (its tick, Δp).
    forwarded: Option<(u64, [f64; 2])>,
    /// The tick of the command whose Twist the robot is driving by (`None`: it was told to
    /// stop): a Twist is a velocity, kept until the next one or the stop.
    driving: Option<u64>,
    /// A command older than the timeout arrived this period (and was refused).
    stale_seen: bool,
    /// The next tick follows ticks never taken (a stall or a restart).
    after_gap: bool,
    /// Commands refused as older than the timeout.
    stale: u64,
    /// Stops sent because no fresh command came.
    stops: u64,
    /// Ticks skipped by a clock that fell behind.
    skipped: u64,
}

/// The robot's pose at `tick_ns`, for the tick's truth: its exact pose where a truth topic
/// gives one, else its odometry.
fn pose_for_truth(driver: &RobotDriver, tick_ns: u64) -> Option<Pose2> {
    driver
        .truth_at(tick_ns)
        .or_else(|| driver.odometry_at(tick_ns))
}

/// The CLOCK_MONOTONIC time of a ROS stamp (CLOCK_REALTIME of the robot's host), if it has one.
fn stamp_to_monotonic(stamp: &msg::Time) -> Option<u64> {
    let stamp_ns = stamp.as_nanos().filter(|&ns| ns > 0)?;
    let realtime_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos() as u64;
    let offset = realtime_ns.checked_sub(monotonic_ns())?;
    stamp_ns.checked_sub(offset)
}

/// When a message held, on this host's clock: its stamp, if that is a time shortly before its
/// arrival (the robot's clock is this host's, or synchronised with it), else its arrival.
fn held_at(a: &Arrived<msg::Odometry>) -> u64 {
    stamp_to_monotonic(&a.msg.header.stamp)
        .filter(|&t| t <= a.recv_ns + 1_000_000 && a.recv_ns.saturating_sub(t) < 1_000_000_000)
        .unwrap_or(a.recv_ns)
}

/// Hosts the bridge on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Odometry, "odometry")?;
    let s = &svc.scenario;
    let PlantSpec::Ros2(link) = &s.robot.plant else {
        return Err(UsageError(format!(
            "robot.plant: kind = {:?} is simulated: the ROS 2 robot bridge drives kind = \"ros2\" only",
            s.robot.plant.kind()
        ))
        .into());
    };
    if !s.realtime() {
        return Err(UsageError(
            "robot.plant: kind = \"ros2\" is a real robot, which runs in real time only (pipeline.mode = \"realtime\")".into(),
        )
        .into());
    }
    let robot = DdsRobot::open(link).map_err(|e| match e {
        crate::dds::DdsError::BadName { .. } => anyhow::Error::new(UsageError(e.to_string())),
        e => anyhow::Error::new(e),
    })?;
    let _stop = StopOnExit(&robot);
    let qos = uvs_service::data_qos(s);
    let truth = svc.bus.publisher::<Truth>(topic::TRUTH, &qos)?;
    let odometry = svc.bus.publisher::<Odometry>(topic::ODOMETRY, &qos)?;
    let twists = svc.bus.publisher::<RobotTwist>(topic::ROBOT_TWIST, &qos)?;
    let commands = svc
        .bus
        .subscriber::<CommandMsg>(uvs_service::input_topic(s, Link::Command), &qos)?;
    let steps = s.run.steps;
    let period = millis(s.pipeline.period_ms);
    let max_behind = uvs_service::max_behind_ticks(period);
    let mut skip_log = uvs_service::SkipLog::new("robot bridge: behind its clock, ticks skipped");
    let mut current: Option<Run> = None;

    // Sends `twist` and says so on the bus, with `header` (the command's, or one of its own).
    let send = |r: &mut Run, twist: Twist, mut header: Header, recv_ns: u64| -> Result<()> {
        robot.send(twist)?;
        r.driving = (twist != Twist::STOP).then_some(header.tick);
        header.push_hop(StageId::RobotBridge, recv_ns, monotonic_ns());
        twists.send(RobotTwist {
            header,
            run: r.run,
            linear: [twist.linear.x, twist.linear.y],
            angular: twist.angular.z,
            stop: u32::from(twist == Twist::STOP),
            reserved: 0,
        })?;
        Ok(())
    };
    // Publishes tick `r.tick` (due at `tick_ns`, taken at `taken_ns`) with the robot's newest
    // odometry and pose. The hops are the odometry's (received: when the tick was taken, which
    // the camera's clock follows) after the robot's (its stamp → its arrival from DDS).
    let publish =
        |r: &mut Run, executed: (Execution, u64), tick_ns: u64, taken_ns: u64| -> Result<()> {
            let newest: Option<Arrived<msg::Odometry>> = robot.odometry();
            let mut header = Header::new(r.tick);
            header.tick_ns = tick_ns;
            if let Some(a) = &newest
                && let Some(stamp) = stamp_to_monotonic(&a.msg.header.stamp)
            {
                header.push_hop(StageId::Robot, stamp, a.recv_ns);
            }
            header.push_hop(StageId::Odometry, taken_ns, monotonic_ns());
            let (Some(reading), Some(pose)) = (
                r.driver.odometry_at(tick_ns),
                pose_for_truth(&r.driver, tick_ns),
            ) else {
                anyhow::bail!("the robot's odometry is gone");
            };
            let moved = r.pose.map_or([0.0; 2], |p| {
                [
                    pose.position.x - p.position.x,
                    pose.position.y - p.position.y,
                ]
            });
            r.pose = Some(pose);
            let target = r.path.position(r.tick);
            let mut t = Truth::new(
                header,
                r.run,
                [pose.position.x, pose.position.y],
                pose.heading,
                [target.x, target.y],
            );
            if r.tick > 0 {
                t.executed = moved;
                t.executed_tick = executed.1;
                t.execution = executed.0 as u32;
            }
            truth.send(t).map_err(anyhow::Error::from)?;
            odometry
                .send(Odometry {
                    header,
                    run: r.run,
                    position: [reading.position.x, reading.position.y],
                })
                .map_err(|e: BusError| e.into())
        };
    // Takes the robot's newest messages into the driver.
    let take = |driver: &mut RobotDriver| {
        if let Some(a) = robot.odometry() {
            driver.on_odometry(&a.msg, held_at(&a));
        }
        if let Some(a) = robot.truth() {
            driver.on_truth(&a.msg, held_at(&a));
        }
    };

    svc.serve(&[commands.listener()], |wake| {
        if let Wake::Control(event) = wake {
            match *event {
                RunEvent::Start { run, .. } => {
                    if !robot.wait_for_robot(ROBOT_WAIT) {
                        anyhow::bail!(
                            "the robot is not there: within {} s no message on {}{}, or no reader of {} (ROS domain {}): is it up, and on this network?",
                            ROBOT_WAIT.as_secs(),
                            link.odom,
                            link.truth
                                .as_deref()
                                .map_or(String::new(), |t| format!(" and {t}")),
                            link.cmd_vel,
                            link.domain_id
                        );
                    }
                    let mut driver =
                        RobotDriver::new(link, s.pipeline.period_ms, s.robot.command_timeout_ms);
                    take(&mut driver);
                    current = Some(Run {
                        run,
                        driver,
                        path: s.target_path(),
                        clock: None,
                        tick: 0,
                        pose: None,
                        forwarded: None,
                        driving: None,
                        stale_seen: false,
                        after_gap: svc.resume.as_ref().is_some_and(|r| r.run == run),
                        stale: 0,
                        stops: 0,
                        skipped: 0,
                    });
                }
                RunEvent::Go { run } => {
                    if let Some(r) = current.as_mut().filter(|r| r.run == run) {
                        let now = monotonic_ns();
                        if let Some(resume) = svc.resume.as_ref().filter(|x| x.run == run) {
                            // Rejoin on the run's own clock: the next tick due from now.
                            let mut clock = Ticker::resume(resume.origin_ns, period, 1);
                            clock.drop_behind_within(now, 1, steps.saturating_sub(1));
                            r.clock = Some(clock);
                            return Ok(Flow::WakeIn(clock.wait(now)));
                        }
                        publish(r, (Execution::Start, NO_TICK), now, now)?;
                        if steps > 1 {
                            let mut clock = Ticker::new(now, period);
                            clock.take(now);
                            r.clock = Some(clock);
                            return Ok(Flow::WakeIn(period));
                        }
                        let stop = r.driver.stop();
                        send(r, stop, Header::new(0), now)?;
                    }
                }
                RunEvent::Exit => {}
            }
            return Ok(Flow::Continue);
        }
        let Some(r) = current.as_mut() else {
            while commands.receive()?.is_some() {}
            return Ok(Flow::Continue);
        };
        take(&mut r.driver);
        while let Some(cmd) = commands.receive()? {
            let recv_ns = monotonic_ns();
            if cmd.run != r.run || r.clock.is_none() {
                continue;
            }
            let dp = uvs_core::Vec2::from(cmd.dp);
            match r.driver.on_command(&dp, cmd.header.tick_ns, recv_ns) {
                Some(twist) => {
                    if r.forwarded.is_none_or(|(t, _)| cmd.header.tick >= t) {
                        r.forwarded = Some((cmd.header.tick, cmd.dp));
                    }
                    send(r, twist, cmd.header, recv_ns)?;
                }
                None => {
                    r.stale += 1;
                    r.stale_seen = true;
                }
            }
        }
        let Some(mut clock) = r.clock else {
            return Ok(Flow::Continue);
        };
        let now = monotonic_ns();
        let skipped = clock.drop_behind_within(now, max_behind, steps.saturating_sub(1));
        if skipped > 0 {
            r.skipped += skipped;
            r.after_gap = true;
            skip_log.skipped(skipped);
        }
        let due_ns = clock.due_ns();
        if let Some(tick) = clock.take(now) {
            r.clock = Some(clock);
            // Over the period that ends now, the robot drove by the newest Twist it had: one
            // sent this period, or one of an earlier tick, still younger than the timeout.
            let begun = r.tick;
            let executed = match (r.forwarded.take(), r.driving) {
                _ if r.after_gap => (Execution::Down, NO_TICK),
                (Some((t, _)), _) if t == begun => (Execution::Fresh, t),
                (Some((t, _)), _) | (None, Some(t)) => (Execution::Late, t),
                (None, None) if r.stale_seen => (Execution::Stale, NO_TICK),
                (None, None) => (Execution::None, NO_TICK),
            };
            if let Some(stop) = r.driver.on_tick(now) {
                r.stops += 1;
                send(r, stop, Header::new(tick), now)?;
            }
            if tick >= steps {
                return finish(r, &send, now);
            }
            r.stale_seen = false;
            r.after_gap = false;
            r.tick = tick;
            publish(r, executed, due_ns, now)?;
            if tick + 1 >= steps {
                return finish(r, &send, now);
            }
        }
        Ok(Flow::WakeIn(clock.wait(monotonic_ns())))
    })
}

/// The run's last tick is published: the robot stops, the clock too.
fn finish(
    r: &mut Run,
    send: &impl Fn(&mut Run, Twist, Header, u64) -> Result<()>,
    now: u64,
) -> Result<Flow> {
    let stop = r.driver.stop();
    send(r, stop, Header::new(r.tick), now)?;
    tracing::info!(
        run = r.run,
        stale_commands = r.stale,
        stops = r.stops,
        skipped_ticks = r.skipped,
        "run done"
    );
    r.clock = None;
    Ok(Flow::Continue)
}
