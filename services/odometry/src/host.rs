//! The service host of the odometry stage (binary `uvs-odometry`, or `uvs service odometry`):
//! hosts the robot plant and is the pipeline's clock.
//!
//! * Lock-step: on `GO` it publishes tick 0 (odometry to the estimator, ground truth to the
//!   camera and the recorder), and each command of tick k moves the plant and publishes tick
//!   k + 1, as soon as the recorder allows it ([`Recorded`]: it never runs more than a few ticks
//!   ahead of the recorder, so no queue fills and nothing waits on a full queue).
//! * Real time: on `GO` it publishes tick 0 and starts a clock of `pipeline.period_ms`; at each
//!   tick it executes the newest command that arrived during the period (normally the one
//!   computed for the previous tick) and publishes the new tick. The robot stands still for a
//!   period in which no command arrived (or, with `robot.hold_ms`, goes on executing the one
//!   before while the tick it was computed for began at most that long ago: a drive holding its
//!   velocity), and never executes a command computed for a tick that began more than
//!   `robot.command_timeout_ms` ago: a stalled or dead pipeline cannot keep it driving. A clock
//!   that fell behind by more than [`uvs_service::max_behind_ticks`] (the process was stalled)
//!   skips to the present tick; the ticks it skipped are never published (gaps), and the robot
//!   stood still over them (and holds nothing after them).
//!   Each truth says what the robot executed over the period before it, and why
//!   ([`Execution`]).
//! * Restarted (`--resume`, real time): the plant continues from the pose and odometry
//!   reading last published, on the run's own clock, from the present tick.

use crate::OdometryStage;
use anyhow::Result;
use uvs_bus::BusError;
use uvs_msg::{Execution, Header, NO_TICK, Odometry, Recorded, StageId, Truth, monotonic_ns};
use uvs_service::{Flow, RobotState, RunEvent, ServiceArgs, Ticker, Wake, millis, start};
use uvs_sim::path::TargetPath;
use uvs_sim::plant::{AnyPlant, Pose2};

/// What the robot executed over the period that ends at the next tick.
#[derive(Debug, Clone, Copy)]
struct Executed {
    how: Execution,
    dp: [f64; 2],
    tick: u64,
}

impl Executed {
    const START: Executed = Executed {
        how: Execution::Start,
        dp: [0.0; 2],
        tick: NO_TICK,
    };
}

struct Run {
    run: u64,
    stage: OdometryStage<AnyPlant>,
    path: TargetPath,
    /// Real time: the clock, from `GO` until the last tick.
    clock: Option<Ticker>,
    /// Real time: the newest command not yet executed (its tick, its tick's start, Δp).
    command: Option<(u64, u64, [f64; 2])>,
    /// Real time: the command executed last, held through a period without one while young
    /// enough (`robot.hold_ms`).
    last: Option<(u64, u64, [f64; 2])>,
    /// Real time: a command older than the timeout arrived this period (and was refused).
    stale_seen: bool,
    /// Real time: the next tick follows ticks that were never taken (a stall or a restart).
    after_gap: bool,
    /// Real time: commands that arrived after their tick had passed.
    late: u64,
    /// Real time: commands refused as older than `robot.command_timeout_ms`.
    stale: u64,
    /// Real time: ticks skipped by a clock that fell behind.
    skipped: u64,
    /// Lock-step: the recorder's flow control, once the supervisor has sent it.
    recorded: Option<Recorded>,
    /// Lock-step: a tick applied but held back until the recorder catches up (its receive
    /// time).
    held: Option<u64>,
    /// What was executed over the period before the current tick.
    executed: Executed,
}

/// Why this service cannot host the configured robot.
fn not_simulated() -> anyhow::Error {
    anyhow::anyhow!(
        "robot.plant: kind = \"ros2\" is a real robot, driven by the ROS 2 robot bridge, not by the odometry service"
    )
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Odometry, "odometry")?;
    let s = &svc.scenario;
    let uvs_service::OdometryPorts {
        truth,
        odometry,
        commands,
        recorded,
    } = uvs_service::OdometryPorts::open(&svc)?;
    let steps = s.run.steps;
    let period = millis(s.pipeline.period_ms);
    let timeout_ns = millis(s.robot.command_timeout_ms).as_nanos() as u64;
    let hold_ns = timeout_ns.min(millis(s.robot.hold_ms).as_nanos() as u64);
    let max_behind = uvs_service::max_behind_ticks(period);
    let mut skip_log = uvs_service::SkipLog::new("odometry: behind its clock, ticks skipped");
    let mut current: Option<Run> = None;
    let publish = |r: &Run, recv_ns: u64, tick_ns: u64| -> Result<(), BusError> {
        let k = r.stage.tick();
        let mut header = Header::new(k);
        header.tick_ns = tick_ns;
        header.push_hop(StageId::Odometry, recv_ns, monotonic_ns());
        let pose = r.stage.truth();
        let target = r.path.position(k);
        let mut t = Truth::new(
            header,
            r.run,
            [pose.position.x, pose.position.y],
            pose.heading,
            [target.x, target.y],
        );
        t.executed = r.executed.dp;
        t.executed_tick = r.executed.tick;
        t.execution = r.executed.how as u32;
        truth.send(t)?;
        let reading = r.stage.reading();
        odometry.send(Odometry {
            header,
            run: r.run,
            position: [reading.position.x, reading.position.y],
        })
    };
    // Real time: commands are executed at the next tick, so the clock alone wakes the robot.
    let inputs = if s.realtime() {
        vec![]
    } else {
        vec![commands.listener(), recorded.listener()]
    };
    svc.serve(&inputs, |wake| {
        if let Wake::Control(event) = wake {
            match *event {
                RunEvent::Start { run, seed, .. } => {
                    let noise = s.odometry_noise();
                    // A restarted service continues the run from the pose it last published.
                    let resumed = svc
                        .resume
                        .as_ref()
                        .filter(|r| r.run == run)
                        .and_then(|r| r.robot);
                    let stage = match resumed {
                        Some(RobotState {
                            tick,
                            position,
                            heading,
                            measured,
                        }) => {
                            let pose = Pose2 {
                                position: position.into(),
                                heading,
                            };
                            let plant = s.robot.plant.build_at(pose).ok_or_else(not_simulated)?;
                            OdometryStage::resume(plant, noise, seed, tick, measured.into())
                        }
                        None => {
                            let plant = s
                                .robot
                                .plant
                                .build(s.robot_start())
                                .ok_or_else(not_simulated)?;
                            OdometryStage::new(plant, noise, seed)
                        }
                    };
                    current = Some(Run {
                        run,
                        stage,
                        path: s.target_path(),
                        clock: None,
                        command: None,
                        last: None,
                        stale_seen: false,
                        after_gap: resumed.is_some(),
                        late: 0,
                        stale: 0,
                        skipped: 0,
                        recorded: None,
                        held: None,
                        executed: Executed::START,
                    });
                }
                RunEvent::Go { run } => {
                    if let Some(r) = current.as_mut().filter(|r| r.run == run) {
                        let now = monotonic_ns();
                        if let Some(resume) = svc.resume.as_ref().filter(|x| x.run == run) {
                            // Rejoin on the run's own clock: the next tick due from now.
                            let mut clock =
                                Ticker::resume(resume.origin_ns, period, r.stage.tick() + 1);
                            clock.drop_behind_within(now, 1, steps.saturating_sub(1));
                            r.clock = Some(clock);
                            return Ok(Flow::WakeIn(clock.wait(now)));
                        }
                        publish(r, now, now)?;
                        if s.realtime() && steps > 1 {
                            let mut clock = Ticker::new(now, period);
                            clock.take(now);
                            r.clock = Some(clock);
                            return Ok(Flow::WakeIn(period));
                        }
                    }
                }
                RunEvent::Exit => {}
            }
            return Ok(Flow::Continue);
        }
        let Some(r) = current.as_mut() else {
            while commands.receive()?.is_some() || recorded.receive()?.is_some() {}
            return Ok(Flow::Continue);
        };
        while let Some(rec) = recorded.receive()? {
            if rec.run == r.run {
                r.recorded = Some(rec);
            }
        }
        if let Some(recv_ns) = r.held
            && r.recorded.is_none_or(|rec| rec.allows(r.stage.tick()))
        {
            r.held = None;
            publish(r, recv_ns, recv_ns)?;
        }
        while let Some(cmd) = commands.receive()? {
            let recv_ns = monotonic_ns();
            if cmd.run != r.run {
                continue;
            }
            if s.realtime() {
                // The newest command is the one to execute; one computed for an earlier tick
                // (a slow link) is still better than standing still, unless its tick began
                // longer ago than the timeout.
                if recv_ns.saturating_sub(cmd.header.tick_ns) > timeout_ns {
                    r.stale += 1;
                    r.stale_seen = true;
                    continue;
                }
                if cmd.header.tick != r.stage.tick() {
                    r.late += 1;
                }
                if r.command.is_none_or(|(t, _, _)| cmd.header.tick >= t) {
                    r.command = Some((cmd.header.tick, cmd.header.tick_ns, cmd.dp));
                }
                continue;
            }
            if cmd.header.tick != r.stage.tick() || r.held.is_some() {
                continue;
            }
            r.executed = Executed {
                how: Execution::Fresh,
                dp: cmd.dp,
                tick: cmd.header.tick,
            };
            r.stage.apply(&uvs_core::Vec2::from(cmd.dp));
            if r.stage.tick() < steps {
                if r.recorded.is_none_or(|rec| rec.allows(r.stage.tick())) {
                    publish(r, recv_ns, recv_ns)?;
                } else {
                    r.held = Some(recv_ns);
                }
            }
        }
        let Some(mut clock) = r.clock else {
            return Ok(Flow::Continue);
        };
        let now = monotonic_ns();
        // A clock that fell behind (this process was not scheduled) by more than a few ms
        // skips to the present tick, but never past the run's last, whose truth ends the run.
        let skipped = clock.drop_behind_within(now, max_behind, steps.saturating_sub(1));
        if skipped > 0 {
            r.skipped += skipped;
            r.after_gap = true;
            skip_log.skipped(skipped);
        }
        let due_ns = clock.due_ns();
        if let Some(tick) = clock.take(now) {
            r.clock = Some(clock);
            if tick >= steps {
                return Ok(finish(r));
            }
            // Ticks never taken: the robot stood still over them.
            r.stage.idle_until(tick - 1);
            let begun = r.stage.tick();
            let command = r.command.take().filter(|&(_, tick_ns, _)| {
                // Still young enough now that it is to be executed?
                let young = now.saturating_sub(tick_ns) <= timeout_ns;
                r.stale_seen |= !young;
                young
            });
            // None came: the one executed last, while it may be held.
            let held = r.last.filter(|&(_, tick_ns, _)| {
                command.is_none() && now.saturating_sub(tick_ns) <= hold_ns
            });
            r.executed = match (command, held) {
                _ if r.after_gap => Executed {
                    how: Execution::Down,
                    dp: [0.0; 2],
                    tick: NO_TICK,
                },
                (Some((t, _, dp)), _) => Executed {
                    how: if t == begun {
                        Execution::Fresh
                    } else {
                        Execution::Late
                    },
                    dp,
                    tick: t,
                },
                (None, Some((t, _, dp))) => Executed {
                    how: Execution::Held,
                    dp,
                    tick: t,
                },
                (None, None) => Executed {
                    how: if r.stale_seen {
                        Execution::Stale
                    } else {
                        Execution::None
                    },
                    dp: [0.0; 2],
                    tick: NO_TICK,
                },
            };
            r.last = if r.after_gap { None } else { command.or(held) };
            r.stale_seen = false;
            r.after_gap = false;
            r.stage.apply(&uvs_core::Vec2::from(r.executed.dp));
            publish(r, now, due_ns)?;
            if r.stage.tick() + 1 >= steps {
                return Ok(finish(r));
            }
        }
        Ok(Flow::WakeIn(clock.wait(monotonic_ns())))
    })
}

/// Real time: the run's last tick is published; the clock stops.
fn finish(r: &mut Run) -> Flow {
    tracing::info!(
        run = r.run,
        late_commands = r.late,
        stale_commands = r.stale,
        skipped_ticks = r.skipped,
        "run done"
    );
    r.clock = None;
    Flow::Continue
}
