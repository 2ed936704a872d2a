//! The service host of the camera stage (binary `uvs-camera`, or `uvs service camera`): the
//! simulated camera. It renders the scene directly into a loaned shared-memory slice
//! (`features = "image"`), or projects the markers and adds pixel noise (`features = "direct"`),
//! stamps the capture time and publishes. A frame's sequence number is the tick of the robot
//! pose it shows, which is what the estimator aligns odometry by.
//!
//! * Lock-step: one frame for each ground-truth sample, frame k of tick k.
//! * Real time: on its own clock of `pipeline.camera_period_ms`, starting
//!   `pipeline.camera_phase_ms` after `GO` (when the robot's clock starts), each frame shows the
//!   newest pose; the clock alone wakes it.

use crate::{DirectCamera, ImageCamera};
use anyhow::Result;
use uvs_config::FeatureSource;
use uvs_core::Vec2;
use uvs_msg::{FrameHeader, Header, StageId, Truth, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, Ticker, Wake, millis, start};

enum Eye {
    Direct(Box<DirectCamera>),
    Image(Box<ImageCamera>),
}

struct Run {
    run: u64,
    eye: Eye,
    /// Real time: the newest pose.
    scene: Option<Truth>,
    /// Real time: the camera's clock, from `GO` to the run's last pose.
    clock: Option<Ticker>,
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
    let steps = s.run.steps;
    let period = millis(s.pipeline.camera_period_ms);
    let phase = millis(s.pipeline.camera_phase_ms);
    // The camera's hop runs from the exposure (the capture time) to the publish.
    let capture = |run: u64, eye: &mut Eye, t: &Truth| -> Result<()> {
        let k = t.header.tick;
        let mut header = Header::new(k);
        header.frame_seq = k;
        header.capture_ns = monotonic_ns();
        let (robot, target) = (Vec2::from(t.robot), Vec2::from(t.target));
        match eye {
            Eye::Direct(cam) => {
                let seen = cam.observe(k, &robot, &target);
                header.push_hop(StageId::Camera, header.capture_ns, monotonic_ns());
                if let Some(p) = &observed {
                    p.send(uvs_msg::Features::from_frame(header, run, Some(&seen)))?;
                }
            }
            Eye::Image(cam) => {
                let Some(p) = &frames else { return Ok(()) };
                let mut loan = p.loan(frame_len)?;
                cam.capture(&robot, &target, loan.payload_mut())?;
                header.push_hop(StageId::Camera, header.capture_ns, monotonic_ns());
                *loan.user_header_mut() = FrameHeader {
                    header,
                    run,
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
        Ok(())
    };
    let mut current: Option<Run> = None;
    // Real time: the camera's clock is what wakes it; poses are picked up when it fires.
    let inputs = if s.realtime() {
        vec![]
    } else {
        vec![truth.listener()]
    };
    svc.serve(&inputs, |wake| {
        if let Wake::Control(event) = wake {
            if let (RunEvent::Go { run }, Some(r)) = (*event, current.as_mut())
                && r.run == run
                && s.realtime()
            {
                let start = monotonic_ns() + phase.as_nanos() as u64;
                r.clock = Some(Ticker::new(start, period));
                return Ok(Flow::WakeIn(phase));
            }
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
                current = Some(Run {
                    run,
                    eye,
                    scene: None,
                    clock: None,
                });
            }
            return Ok(Flow::Continue);
        }
        let Some(r) = current.as_mut() else {
            while truth.receive()?.is_some() {}
            return Ok(Flow::Continue);
        };
        while let Some(t) = truth.receive()? {
            if t.run != r.run {
                continue;
            }
            if !s.realtime() {
                capture(r.run, &mut r.eye, &t)?;
                continue;
            }
            // Real time: the newest pose is the scene.
            r.scene = Some(t);
        }
        let Some(mut clock) = r.clock else {
            return Ok(Flow::Continue);
        };
        if clock.take(monotonic_ns()).is_some() {
            r.clock = Some(clock);
            if let Some(t) = r.scene {
                capture(r.run, &mut r.eye, &t)?;
                // Nothing moves after the run's last tick.
                if t.header.tick + 1 >= steps {
                    r.clock = None;
                }
            }
        }
        Ok(match r.clock {
            Some(c) => Flow::WakeIn(c.wait(monotonic_ns())),
            None => Flow::Continue,
        })
    })
}
