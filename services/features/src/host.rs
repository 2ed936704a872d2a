//! The service host of the features stage (binary `uvs-features`, or `uvs service features`): delayed frame of tick k → the markers' centroids, reading the frame in place
//! in shared memory (`features = "image"`), or the delayed projected features passed on
//! (`features = "direct"`). A frame whose payload does not match its header is counted and
//! reported as "nothing found", never a panic.

use crate::FeatureExtractor;
use anyhow::Result;
use uvs_config::FeatureSource;
use uvs_core::delay::FrameFeatures;
use uvs_msg::{Features, StageId, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, Wake, start};

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Features, "features")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let out = svc.bus.publisher::<Features>(topic::FEATURES, &qos)?;
    let direct = match s.run.features {
        FeatureSource::Direct => Some(
            svc.bus
                .subscriber::<Features>(topic::OBSERVED_DELAYED, &qos)?,
        ),
        FeatureSource::Image => None,
    };
    let frames = match s.run.features {
        FeatureSource::Image => Some(
            svc.bus
                .frame_subscriber(topic::FRAME_DELAYED, &uvs_service::frame_qos(s))?,
        ),
        FeatureSource::Direct => None,
    };
    let mut extractor = FeatureExtractor::new(s.features);
    let mut run = None;
    let mut bad_frames = 0u64;
    let mut listeners = Vec::new();
    listeners.extend(direct.as_ref().map(|d| d.listener()));
    listeners.extend(frames.as_ref().map(|f| f.listener()));
    svc.serve(&listeners, |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run: r, .. } = *event {
                run = Some(r);
            }
            return Ok(Flow::Continue);
        }
        if let Some(d) = &direct {
            while let Some(mut f) = d.receive()? {
                let recv_ns = monotonic_ns();
                if Some(f.run) != run {
                    continue;
                }
                f.header
                    .push_hop(StageId::Features, recv_ns, monotonic_ns());
                f.bad_frames = bad_frames;
                out.send(f)?;
            }
        }
        if let Some(fs) = &frames {
            while let Some(frame) = fs.receive()? {
                let recv_ns = monotonic_ns();
                let h = *frame.user_header();
                if Some(h.run) != run {
                    continue;
                }
                let seen = match (h.valid != 0, h.header.frame(), h.geometry()) {
                    (true, Some(seq), Some(geometry)) => {
                        match extractor.extract(&geometry, frame.payload()) {
                            Ok(d) => Some(FrameFeatures {
                                seq,
                                robot: d.robot.ok().map(|d| d.centroid),
                                target: d.target.ok().map(|d| d.centroid),
                                arrival: None,
                            }),
                            Err(e) => {
                                bad_frames += 1;
                                tracing::warn!(seq, %e, bad_frames, "frame skipped");
                                Some(FrameFeatures {
                                    seq,
                                    robot: None,
                                    target: None,
                                    arrival: None,
                                })
                            }
                        }
                    }
                    (true, Some(seq), None) => {
                        bad_frames += 1;
                        tracing::warn!(
                            seq,
                            format = h.format,
                            bad_frames,
                            "frame skipped: unknown format"
                        );
                        Some(FrameFeatures {
                            seq,
                            robot: None,
                            target: None,
                            arrival: None,
                        })
                    }
                    _ => None,
                };
                let mut header = h.header;
                header.push_hop(StageId::Features, recv_ns, monotonic_ns());
                let mut f = Features::from_frame(header, h.run, seen.as_ref());
                f.bad_frames = bad_frames;
                out.send(f)?;
            }
        }
        Ok(Flow::Continue)
    })
}
