//! The service host of the odometry stage (binary `uvs-odometry`, or `uvs service odometry`): hosts the robot plant. It is the pipeline's clock in lock-step: on `GO` it
//! publishes tick 0 (odometry to the estimator, ground truth to the camera and the recorder),
//! and each command of tick k moves the plant and publishes tick k + 1.

use crate::OdometryStage;
use anyhow::Result;
use uvs_bus::BusError;
use uvs_msg::{CommandMsg, Header, Odometry, StageId, Truth, monotonic_ns, topic};
use uvs_service::{RunEvent, ServiceArgs, Wake, start};
use uvs_sim::path::TargetPath;
use uvs_sim::plant::AnyPlant;

struct Run {
    run: u64,
    stage: OdometryStage<AnyPlant>,
    path: TargetPath,
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Odometry, "odometry")?;
    let qos = uvs_service::data_qos(&svc.scenario);
    let truth = svc.bus.publisher::<Truth>(topic::TRUTH, &qos)?;
    let odometry = svc.bus.publisher::<Odometry>(topic::ODOMETRY, &qos)?;
    let commands = svc.bus.subscriber::<CommandMsg>(topic::COMMAND, &qos)?;
    let steps = svc.scenario.run.steps;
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
    svc.serve(&[commands.listener()], |wake| {
        if let Wake::Control(event) = wake {
            match *event {
                RunEvent::Start { run, seed, .. } => {
                    let plant = svc.scenario.robot.plant.build(svc.scenario.robot_start());
                    current = Some(Run {
                        run,
                        stage: OdometryStage::new(plant, svc.scenario.odometry_noise(), seed),
                        path: svc.scenario.target_path(),
                    });
                }
                RunEvent::Go { run } => {
                    if let Some(r) = current.as_ref().filter(|r| r.run == run) {
                        publish(r, monotonic_ns())?;
                    }
                }
                RunEvent::Exit => {}
            }
            return Ok(());
        }
        while let Some(cmd) = commands.receive()? {
            let recv_ns = monotonic_ns();
            let Some(r) = current.as_mut() else { continue };
            if cmd.run != r.run || cmd.header.tick != r.stage.tick() {
                continue;
            }
            r.stage.apply(&uvs_core::Vec2::from(cmd.dp));
            if r.stage.tick() < steps {
                publish(r, recv_ns)?;
            }
        }
        Ok(())
    })
}
