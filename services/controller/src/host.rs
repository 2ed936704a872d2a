//! The service host of the controller stage (binary `uvs-controller`, or `uvs service controller`): estimate of tick k → motion command of tick k.

use crate::ControllerStage;
use anyhow::Result;
use uvs_config::Link;
use uvs_msg::{CommandMsg, EstimateMsg, StageId, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, Wake, millis, start};

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
///
/// Real time: an estimate for a tick that began more than `pipeline.estimate_max_age_ms` ago
/// (the estimator was stalled, a link was slow), or whose newest frame is more than
/// `compensation.max_delay_ticks` older than its tick (the camera stalled or died: its
/// prediction would run open loop), is never turned into a command. After a gap in
/// the estimates (more than [`GAP_TICKS`] ticks without one: the estimator was down or
/// stalled) and after the controller's own restart (`--resume`), the first
/// `pipeline.restart_ramp_ticks` commands are scaled by 1/n, 2/n, …, so that the robot does
/// not jump at an error that grew while the loop was open.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Controller, "controller")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let estimates = svc
        .bus
        .subscriber::<EstimateMsg>(uvs_service::input_topic(s, Link::Estimate), &qos)?;
    let commands = svc.bus.publisher::<CommandMsg>(topic::COMMAND, &qos)?;
    let stage = ControllerStage::new(s.controller);
    let max_age_ns = millis(s.pipeline.estimate_max_age_ms).as_nanos() as u64;
    let ramp_ticks = s.pipeline.restart_ramp_ticks;
    let mut run = None;
    let mut ramp = Ramp::off();
    // The tick of the last estimate turned into a command.
    let mut last_tick: Option<u64> = None;
    let max_lag = s.compensation.max_delay_ticks as u64;
    let mut refused = 0u64;
    svc.serve(&[estimates.listener()], |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run: r, .. } = *event {
                run = Some(r);
                last_tick = None;
                let rejoined = svc.resume.as_ref().is_some_and(|x| x.run == r);
                ramp = if rejoined {
                    Ramp::new(ramp_ticks)
                } else {
                    Ramp::off()
                };
            }
            return Ok(Flow::Continue);
        }
        while let Some(e) = estimates.receive()? {
            let recv_ns = monotonic_ns();
            if Some(e.run) != run {
                continue;
            }
            // Real time: never a command from an estimate of an old tick, nor from one whose
            // newest frame is older than the compensation reaches (a stalled camera: the
            // prediction would run open loop).
            let tick_age = recv_ns.saturating_sub(e.header.tick_ns);
            let frame_lag = e.header.frame().map_or(0, |f| e.header.tick.saturating_sub(f));
            if s.realtime() && (tick_age > max_age_ns || frame_lag > max_lag) {
                refused += 1;
                if refused.is_power_of_two() {
                    tracing::warn!(
                        tick = e.header.tick,
                        tick_age_ms = tick_age as f64 / 1e6,
                        frame_lag,
                        refused,
                        "controller: estimate too old (pipeline.estimate_max_age_ms, compensation.max_delay_ticks), no command"
                    );
                }
                continue;
            }
            if s.realtime() && last_tick.is_some_and(|t| e.header.tick > t + GAP_TICKS) {
                ramp = Ramp::new(ramp_ticks);
            }
            last_tick = Some(e.header.tick);
            let cmd = stage.step(&e.unpack());
            let dp = cmd.dp * ramp.scale();
            let mut header = e.header;
            header.push_hop(StageId::Controller, recv_ns, monotonic_ns());
            commands.send(CommandMsg {
                header,
                run: e.run,
                dp: [dp.x, dp.y],
            })?;
        }
        Ok(Flow::Continue)
    })
}

/// Real time: ticks without an estimate after which the controller ramps its commands up
/// again.
pub const GAP_TICKS: u64 = 2;

/// The scale of the first commands after a restart: 1/n, 2/n, …, 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    done: u32,
    of: u32,
}

impl Ramp {
    /// No ramp: every command at full scale.
    pub fn off() -> Self {
        Self { done: 0, of: 0 }
    }

    /// A ramp over `ticks` commands (0: off).
    pub fn new(ticks: u32) -> Self {
        Self { done: 0, of: ticks }
    }

    /// The scale of the next command.
    pub fn scale(&mut self) -> f64 {
        if self.done >= self.of {
            return 1.0;
        }
        self.done += 1;
        f64::from(self.done) / f64::from(self.of)
    }
}

#[cfg(test)]
mod tests {
    use super::Ramp;

    #[test]
    fn a_ramp_rises_to_full_scale_and_stays() {
        let mut r = Ramp::new(4);
        let got: Vec<f64> = (0..6).map(|_| r.scale()).collect();
        assert_eq!(got, [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]);
        let mut off = Ramp::off();
        assert_eq!(off.scale(), 1.0);
        assert_eq!(Ramp::new(0).scale(), 1.0);
    }
}
