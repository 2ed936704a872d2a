//! The service host of the estimator stage (binary `uvs-estimator`, or `uvs service estimator`): features + odometry of tick k → estimate of tick k (Ĵ, the predicted robot
//! and target image positions, and which frame it used), with the method and base estimator of
//! the config. The `oracle` method alone also reads ground truth.

use crate::EstimatorStage;
use anyhow::Result;
use uvs_core::Vec2;
use uvs_core::delay::Method;
use uvs_msg::{EstimateMsg, Features, NO_FRAME, Odometry, StageId, Truth, monotonic_ns, topic};
use uvs_service::{RunEvent, ServiceArgs, Wake, start};

struct Run {
    run: u64,
    method: Method,
    stage: EstimatorStage,
    next_tick: u64,
    features: Option<Features>,
    odometry: Option<Odometry>,
    truth: Option<Truth>,
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Estimator, "estimator")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let camera = s.camera_model()?;
    let features = svc.bus.subscriber::<Features>(topic::FEATURES, &qos)?;
    let odometry = svc.bus.subscriber::<Odometry>(topic::ODOMETRY, &qos)?;
    let truth = svc.bus.subscriber::<Truth>(topic::TRUTH, &qos)?;
    let estimates = svc.bus.publisher::<EstimateMsg>(topic::ESTIMATE, &qos)?;
    let mut current: Option<Run> = None;
    svc.serve(
        &[features.listener(), odometry.listener(), truth.listener()],
        |wake| {
            if let Wake::Control(event) = wake {
                if let RunEvent::Start { run, method, .. } = *event {
                    current = Some(Run {
                        run,
                        method,
                        stage: EstimatorStage::new(s.compensator(method)?)?,
                        next_tick: 0,
                        features: None,
                        odometry: None,
                        truth: None,
                    });
                }
                return Ok(());
            }
            let Some(r) = current.as_mut() else {
                while features.receive()?.is_some()
                    || odometry.receive()?.is_some()
                    || truth.receive()?.is_some()
                {}
                return Ok(());
            };
            while let Some(f) = features.receive()? {
                if f.run == r.run {
                    r.features = Some(f);
                }
            }
            while let Some(o) = odometry.receive()? {
                if o.run == r.run {
                    r.odometry = Some(o);
                }
            }
            while let Some(t) = truth.receive()? {
                if t.run == r.run {
                    r.truth = Some(t);
                }
            }
            let k = r.next_tick;
            let at_k = |h: &uvs_msg::Header| h.tick == k;
            let (Some(f), Some(o)) = (
                r.features.filter(|f| at_k(&f.header)),
                r.odometry.filter(|o| at_k(&o.header)),
            ) else {
                return Ok(());
            };
            let true_j = if r.method.is_oracle() {
                let Some(t) = r.truth.filter(|t| at_k(&t.header)) else {
                    return Ok(());
                };
                camera.plane_jacobian(&Vec2::from(t.robot))
            } else {
                None
            };
            let recv_ns = monotonic_ns();
            let est = r
                .stage
                .step(f.to_frame().as_ref(), &o.reading(), true_j.as_ref());
            let mut header = f.header;
            header.tick = k;
            header.frame_seq = est.frame_seq.unwrap_or(NO_FRAME);
            header.push_hop(StageId::Estimator, recv_ns, monotonic_ns());
            estimates.send(EstimateMsg::pack(header, r.run, &est))?;
            r.next_tick += 1;
            Ok(())
        },
    )
}
