//! The service host of the latency stage (binary `uvs-latency`, or `uvs service latency`): the network camera's delay, injectable on the camera → features edge. In
//! lock-step it republishes the input of tick k − h as the output of tick k (and "no frame yet"
//! for the first h ticks). Frames wait in shared memory, borrowed from the camera's publisher;
//! republishing copies each frame once into this stage's own loaned slice (iceoryx2 cannot
//! forward a sample of one service into another).

use crate::DelayLine;
use anyhow::Result;
use uvs_bus::FrameSample;
use uvs_config::FeatureSource;
use uvs_msg::{Features, FrameHeader, Header, StageId, monotonic_ns, topic};
use uvs_service::{RunEvent, ServiceArgs, Wake, start};

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Latency, "latency")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let image = s.run.features == FeatureSource::Image;
    let frame_len = s.frame_geometry().byte_len()?;
    let (feat_in, feat_out) = if image {
        (None, None)
    } else {
        (
            Some(svc.bus.subscriber::<Features>(topic::OBSERVED, &qos)?),
            Some(
                svc.bus
                    .publisher::<Features>(topic::OBSERVED_DELAYED, &qos)?,
            ),
        )
    };
    let (frame_in, frame_out) = if image {
        (
            Some(
                svc.bus
                    .frame_subscriber(topic::FRAME, &uvs_service::frame_qos(s))?,
            ),
            Some(svc.bus.frame_publisher(
                topic::FRAME_DELAYED,
                frame_len,
                &uvs_service::frame_qos(s),
            )?),
        )
    } else {
        (None, None)
    };
    let mut run = None;
    let mut features_line: DelayLine<Features> = DelayLine::new(0);
    let mut frames_line: DelayLine<FrameSample> = DelayLine::new(0);
    let mut listeners = Vec::new();
    listeners.extend(feat_in.as_ref().map(|x| x.listener()));
    listeners.extend(frame_in.as_ref().map(|x| x.listener()));
    svc.serve(&listeners, |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run: r, method, .. } = *event {
                let h = if method.is_oracle() { 0 } else { s.delay() };
                features_line = DelayLine::new(h);
                frames_line = DelayLine::new(h);
                run = Some(r);
            }
            return Ok(());
        }
        if let (Some(input), Some(output)) = (&feat_in, &feat_out) {
            while let Some(f) = input.receive()? {
                let recv_ns = monotonic_ns();
                if Some(f.run) != run {
                    continue;
                }
                let k = f.header.tick;
                let mut out = match features_line.push(f) {
                    Some(old) => old,
                    None => Features::from_frame(Header::new(k), f.run, None),
                };
                out.header.tick = k;
                out.header
                    .push_hop(StageId::Latency, recv_ns, monotonic_ns());
                output.send(out)?;
            }
        }
        if let (Some(input), Some(output)) = (&frame_in, &frame_out) {
            while let Some(frame) = input.receive()? {
                let recv_ns = monotonic_ns();
                let h = *frame.user_header();
                if Some(h.run) != run {
                    continue;
                }
                let k = h.header.tick;
                let (mut header, payload_len) = match frames_line.push(frame) {
                    Some(old) => {
                        let oh = *old.user_header();
                        let copy_start = monotonic_ns();
                        let mut loan = output.loan_copy(old.payload())?;
                        tracing::debug!(
                            bytes = old.payload().len(),
                            loan_and_copy_ns = monotonic_ns() - copy_start,
                            "frame forwarded"
                        );
                        let mut header = oh;
                        header.header.tick = k;
                        header
                            .header
                            .push_hop(StageId::Latency, recv_ns, monotonic_ns());
                        *loan.user_header_mut() = header;
                        output.send(loan)?;
                        continue;
                    }
                    None => (
                        FrameHeader {
                            header: Header::new(k),
                            run: h.run,
                            valid: 0,
                            ..Default::default()
                        },
                        0,
                    ),
                };
                header
                    .header
                    .push_hop(StageId::Latency, recv_ns, monotonic_ns());
                let mut loan = output.loan(payload_len)?;
                *loan.user_header_mut() = header;
                output.send(loan)?;
            }
        }
        Ok(())
    })
}
