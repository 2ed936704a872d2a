//! The service host of the odometry stage (binary `uvs-odometry`, or `uvs service odometry`):
//! hosts the robot plant and is the pipeline's clock.
//!
//! * Lock-step: on `GO` it publishes tick 0 (odometry to the estimator, ground truth to the
//!   camera and the recorder), and each command of tick k moves the plant and publishes tick
//!   k + 1, as soon as the recorder allows it ([`Recorded`]: it never runs more than a few ticks
//!   ahead of the recorder, so no queue fills and nothing waits on a full queue).
//! * Real time: on `GO` it publishes tick 0 and starts a clock of `pipeline.period_ms`; at each
//!   tick it executes the newest command that arrived during the period (normally the one
//!   computed for the previous tick; none: the robot stands still for the period) and publishes
//!   the new tick.

use crate::OdometryStage;
use anyhow::Result;
use uvs_bus::BusError;
use uvs_config::Link;
use uvs_msg::{CommandMsg, Header, Odometry, Recorded, StageId, Truth, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, Ticker, Wake, millis, start};
use uvs_sim::path::TargetPath;
use uvs_sim::plant::AnyPlant;

struct Run {
    run: u64,
    stage: OdometryStage<AnyPlant>,
    path: TargetPath,
    /// Real time: the clock, from `GO` until the last tick.
    clock: Option<Ticker>,
    /// Real time: the newest command not yet executed.
    command: Option<[f64; 2]>,
    /// Real time: commands that arrived after their tick had passed.
    late: u64,
    /// Lock-step: the recorder's flow control, once the supervisor has sent it.
    recorded: Option<Recorded>,
    /// Lock-step: a tick applied but held back until the recorder catches up (its receive
    /// time).
    held: Option<u64>,
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Odometry, "odometry")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let truth = svc.bus.publisher::<Truth>(topic::TRUTH, &qos)?;
    let odometry = svc.bus.publisher::<Odometry>(topic::ODOMETRY, &qos)?;
    let commands = svc
        .bus
        .subscriber::<CommandMsg>(uvs_service::input_topic(s, Link::Command), &qos)?;
    let recorded = svc
        .bus
        .subscriber::<Recorded>(topic::RECORDED, &uvs_service::control_qos())?;
    let steps = s.run.steps;
    let period = millis(s.pipeline.period_ms);
    let mut current: Option<Run> = None;
    let publish = |r: &Run, recv_ns: u64| -> Result<(), BusError> {
        let k = r.stage.tick();
        let mut header = Header::new(k);
        header.push_hop(StageId::Odometry, recv_ns, monotonic_ns());
        let pose = r.stage.truth();
        let target = r.path.position(k);
        truth.send(Truth {
            header,
            run: r.run,
            robot: [pose.position.x, pose.position.y],
            heading: pose.heading,
            target: [target.x, target.y],
        })?;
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
                    let plant = s.robot.plant.build(s.robot_start());
                    current = Some(Run {
                        run,
                        stage: OdometryStage::new(plant, s.odometry_noise(), seed),
                        path: s.target_path(),
                        clock: None,
                        command: None,
                        late: 0,
                        recorded: None,
                        held: None,
                    });
                }
                RunEvent::Go { run } => {
                    if let Some(r) = current.as_mut().filter(|r| r.run == run) {
                        let now = monotonic_ns();
                        publish(r, now)?;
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
            publish(r, recv_ns)?;
        }
        while let Some(cmd) = commands.receive()? {
            let recv_ns = monotonic_ns();
            if cmd.run != r.run {
                continue;
            }
            if s.realtime() {
                // The newest command is the one to execute; one computed for an earlier tick
                // (a slow link) is still better than standing still.
                if cmd.header.tick != r.stage.tick() {
                    r.late += 1;
                }
                r.command = Some(cmd.dp);
                continue;
            }
            if cmd.header.tick != r.stage.tick() || r.held.is_some() {
                continue;
            }
            r.stage.apply(&uvs_core::Vec2::from(cmd.dp));
            if r.stage.tick() < steps {
                if r.recorded.is_none_or(|rec| rec.allows(r.stage.tick())) {
                    publish(r, recv_ns)?;
                } else {
                    r.held = Some(recv_ns);
                }
            }
        }
        let Some(mut clock) = r.clock else {
            return Ok(Flow::Continue);
        };
        let now = monotonic_ns();
        if clock.take(now).is_some() {
            r.clock = Some(clock);
            let dp = r.command.take().unwrap_or_else(|| {
                tracing::debug!(
                    tick = r.stage.tick(),
                    "no new command this period: the robot stands still"
                );
                [0.0, 0.0]
            });
            r.stage.apply(&uvs_core::Vec2::from(dp));
            publish(r, now)?;
            if r.stage.tick() + 1 >= steps {
                tracing::info!(run = r.run, late_commands = r.late, "run done");
                r.clock = None;
                return Ok(Flow::Continue);
            }
        }
        Ok(Flow::WakeIn(clock.wait(monotonic_ns())))
    })
}
