//! The service host of the controller stage (binary `uvs-controller`, or `uvs service controller`): estimate of tick k → motion command of tick k.

use crate::ControllerStage;
use anyhow::Result;
use uvs_config::Link;
use uvs_msg::{CommandMsg, EstimateMsg, StageId, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, Wake, start};

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Controller, "controller")?;
    let qos = uvs_service::data_qos(&svc.scenario);
    let estimates = svc.bus.subscriber::<EstimateMsg>(
        uvs_service::input_topic(&svc.scenario, Link::Estimate),
        &qos,
    )?;
    let commands = svc.bus.publisher::<CommandMsg>(topic::COMMAND, &qos)?;
    let stage = ControllerStage::new(svc.scenario.controller);
    let mut run = None;
    svc.serve(&[estimates.listener()], |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run: r, .. } = *event {
                run = Some(r);
            }
            return Ok(Flow::Continue);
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
    })
}
