//! `uvs-controller`: estimate of tick k → motion command of tick k.

use anyhow::Result;
use clap::Parser;
use std::process::ExitCode;
use uvs_bus::{Flow, serve};
use uvs_controller::ControllerStage;
use uvs_msg::{CommandMsg, EstimateMsg, StageId, monotonic_ns, topic};
use uvs_service::{RunEvent, ServiceArgs, start};

#[derive(Parser)]
#[command(
    name = "uvs-controller",
    about = "Image-based controller of a uvs pipeline"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-controller", body(&cli.service))
}

fn body(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Controller, "controller")?;
    let qos = uvs_service::data_qos(&svc.scenario);
    let estimates = svc.bus.subscriber::<EstimateMsg>(topic::ESTIMATE, &qos)?;
    let commands = svc.bus.publisher::<CommandMsg>(topic::COMMAND, &qos)?;
    let stage = ControllerStage::new(svc.scenario.controller);
    let mut run = None;
    serve::<anyhow::Error>(
        &[svc.protocol.control().listener(), estimates.listener()],
        svc.wait,
        std::time::Duration::from_millis(200),
        || {
            while let Some(event) = svc.protocol.next()? {
                match event {
                    RunEvent::Start { run: r, .. } => {
                        run = Some(r);
                        svc.protocol.ready(r)?;
                    }
                    RunEvent::Go { .. } => {}
                    RunEvent::Exit => return Ok(Flow::Stop),
                }
            }
            while let Some(e) = estimates.receive()? {
                let recv_ns = monotonic_ns();
                if Some(e.run) != run {
                    continue;
                }
                let cmd = stage.step(&e.unpack());
                let mut header = e.header;
                header.push_hop(StageId::Controller, recv_ns, monotonic_ns());
                commands.send(CommandMsg {
                    header,
                    run: e.run,
                    dp: [cmd.dp.x, cmd.dp.y],
                })?;
            }
            Ok(Flow::Continue)
        },
    )?;
    Ok(())
}
