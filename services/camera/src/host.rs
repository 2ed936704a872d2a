//! The service host of the camera stage (binary `uvs-camera`, or `uvs service camera`): the simulated camera. For each ground-truth sample of tick k it renders frame k
//! directly into a loaned shared-memory slice (`features = "image"`), or projects the markers and
//! adds pixel noise (`features = "direct"`), stamps the capture time and publishes.

use crate::{DirectCamera, ImageCamera};
use anyhow::Result;
use uvs_config::FeatureSource;
use uvs_core::Vec2;
use uvs_msg::{FrameHeader, Header, StageId, Truth, monotonic_ns, topic};
use uvs_service::{RunEvent, ServiceArgs, Wake, start};

enum Eye {
    Direct(Box<DirectCamera>),
    Image(Box<ImageCamera>),
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Camera, "camera")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let camera = s.camera_model()?;
    let geometry = s.frame_geometry();
    let frame_len = geometry.byte_len()?;
    let truth = svc.bus.subscriber::<Truth>(topic::TRUTH, &qos)?;
    let (observed, frames) = match s.run.features {
        FeatureSource::Direct => (
            Some(
                svc.bus
                    .publisher::<uvs_msg::Features>(topic::OBSERVED, &qos)?,
            ),
            None,
        ),
        FeatureSource::Image => (
            None,
            Some(
                svc.bus
                    .frame_publisher(topic::FRAME, frame_len, &uvs_service::frame_qos(s))?,
            ),
        ),
    };
    let mut current: Option<(u64, Eye)> = None;
    svc.serve(&[truth.listener()], |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run, seed, .. } = *event {
                let eye = match s.run.features {
                    FeatureSource::Direct => Eye::Direct(Box::new(DirectCamera::new(
                        camera.clone(),
                        s.camera.width,
                        s.camera.height,
                        s.noise.pixel_sigma_px,
                        seed,
                    ))),
                    FeatureSource::Image => Eye::Image(Box::new(ImageCamera::new(
                        camera.clone(),
                        geometry,
                        s.render,
                        seed,
                    ))),
                };
                current = Some((run, eye));
            }
            return Ok(());
        }
        while let Some(t) = truth.receive()? {
            let recv_ns = monotonic_ns();
            let Some((run, eye)) = current.as_mut() else {
                continue;
            };
            if t.run != *run {
                continue;
            }
            let k = t.header.tick;
            let mut header = Header::new(k);
            header.frame_seq = k;
            header.capture_ns = recv_ns;
            let (robot, target) = (Vec2::from(t.robot), Vec2::from(t.target));
            match eye {
                Eye::Direct(cam) => {
                    let seen = cam.observe(k, &robot, &target);
                    header.push_hop(StageId::Camera, recv_ns, monotonic_ns());
                    if let Some(p) = &observed {
                        p.send(uvs_msg::Features::from_frame(header, *run, Some(&seen)))?;
                    }
                }
                Eye::Image(cam) => {
                    let Some(p) = &frames else { continue };
                    let mut loan = p.loan(frame_len)?;
                    cam.capture(&robot, &target, loan.payload_mut())?;
                    header.push_hop(StageId::Camera, recv_ns, monotonic_ns());
                    *loan.user_header_mut() = FrameHeader {
                        header,
                        run: *run,
                        width: geometry.width,
                        height: geometry.height,
                        stride: geometry.stride,
                        format: FrameHeader::format_code(geometry.format),
                        valid: 1,
                        reserved: 0,
                    };
                    p.send(loan)?;
                }
            }
        }
        Ok(())
    })
}
