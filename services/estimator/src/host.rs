//! The service host of the estimator stage (binary `uvs-estimator`, or `uvs service estimator`):
//! features + odometry → estimate (Ĵ, the predicted robot and target image positions, and which
//! frame it used), with the method and base estimator of the config. The `oracle` method alone
//! also reads ground truth.
//!
//! * Lock-step: features of tick k + odometry of tick k → estimate of tick k.
//! * Real time, `pipeline.estimate_on = "tick"` (default): each odometry tick → its estimate,
//!   with every frame that arrived since the last (the compensator aligns them by their frame
//!   sequence number, however old they are; with `compensation.alignment = "estimated"` it
//!   ignores the numbers, takes every frame as it arrives and estimates its age).
//! * Real time, `estimate_on = "frame"`: the first frame to arrive in a tick → the tick's
//!   estimate at once (the frame does not wait for the next tick); a tick without a frame is
//!   estimated when the next tick begins (the run's last tick: a period after it began). One
//!   estimate per tick either way, so the compensator sees each tick's odometry once, in order.

use crate::EstimatorStage;
use anyhow::Result;
use std::time::Duration;
use uvs_config::{EstimateOn, Link};
use uvs_core::Vec2;
use uvs_core::delay::{Alignment, FrameFeatures, Method};
use uvs_msg::{
    EstimateMsg, EstimatorInput, Features, NO_FRAME, Odometry, StageId, Truth, monotonic_ns, topic,
};
use uvs_service::{Flow, Resume, RunEvent, ServiceArgs, Wake, start};

struct Run {
    run: u64,
    method: Method,
    stage: EstimatorStage,
    next_tick: u64,
    features: Option<Features>,
    odometry: Option<Odometry>,
    truth: Option<Truth>,
    /// Real time: the newest truths by tick (odometry may come later than its truth, over a
    /// delayed link).
    truths: [Option<Truth>; TRUTHS],
    /// Real time: the frames that arrived since the last tick, oldest first.
    pending: Vec<FrameFeatures<2>>,
    /// Real time: when tick 0 began on the robot's clock (from the odometry's tick stamps, which
    /// keep to a grid of periods), once an odometry sample came.
    origin_ns: Option<u64>,
    /// Real time, frame mode: when the run's last tick ends (CLOCK_MONOTONIC ns), while it
    /// waits for its frame (no next tick will end it).
    last_end_ns: Option<u64>,
}

/// Real time: truths kept for the oracle, by tick.
const TRUTHS: usize = 64;

/// Real time: most frames taken in one tick (older ones beyond are skipped): what one journal
/// sample holds.
const MAX_PENDING: usize = uvs_msg::MAX_TICK_FRAMES;

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Estimator, "estimator")?;
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let camera = s.camera_model()?;
    let features = svc
        .bus
        .subscriber::<Features>(uvs_service::input_topic(s, Link::Features), &qos)?;
    let odometry = svc
        .bus
        .subscriber::<Odometry>(uvs_service::input_topic(s, Link::Odometry), &qos)?;
    let truth = svc.bus.subscriber::<Truth>(topic::TRUTH, &qos)?;
    let estimates = svc.bus.publisher::<EstimateMsg>(topic::ESTIMATE, &qos)?;
    let realtime = s.realtime();
    // Real time: the journal a restart replays (lock-step, a restart replays the whole run).
    let journal = if realtime {
        Some(
            svc.bus
                .publisher::<EstimatorInput>(topic::ESTIMATOR_INPUT, &qos)?,
        )
    } else {
        None
    };
    let mut current: Option<Run> = None;
    // Real time: each odometry tick is what triggers an estimate; features and truth that came
    // before it are drained then.
    let estimate_on = s.pipeline.estimate_on;
    let steps = s.run.steps;
    // Frame numbers are not to be trusted: frames are taken as they arrive, and their ages
    // estimated (`compensation.alignment = "estimated"`).
    let numbers_ignored = s.compensation.alignment == Alignment::Estimated;
    let period_ns = uvs_service::millis(s.pipeline.period_ms).as_nanos() as u64;
    let inputs = if realtime {
        match estimate_on {
            EstimateOn::Tick => vec![odometry.listener()],
            EstimateOn::Frame => vec![odometry.listener(), features.listener()],
        }
    } else {
        vec![features.listener(), odometry.listener(), truth.listener()]
    };
    svc.serve(&inputs, |wake| {
        if let Wake::Control(event) = wake {
            if let RunEvent::Start { run, method, .. } = *event {
                let mut stage = EstimatorStage::new(s.compensator(method)?)?;
                let mut next_tick = 0;
                // A restarted estimator replays its journal: the very state it had.
                if let Some(resume) = svc.resume.as_ref().filter(|r| r.run == run) {
                    next_tick = replay(&mut stage, resume);
                    tracing::info!(
                        run,
                        next_tick,
                        "estimator: rejoined with its state replayed"
                    );
                }
                current = Some(Run {
                    run,
                    method,
                    stage,
                    next_tick,
                    features: None,
                    odometry: None,
                    truth: None,
                    truths: [None; TRUTHS],
                    pending: Vec::with_capacity(MAX_PENDING),
                    origin_ns: None,
                    last_end_ns: None,
                });
            }
            return Ok(Flow::Continue);
        }
        let Some(r) = current.as_mut() else {
            while features.receive()?.is_some()
                || odometry.receive()?.is_some()
                || truth.receive()?.is_some()
            {}
            return Ok(Flow::Continue);
        };
        let mut arrived = false;
        while let Some(f) = features.receive()? {
            if f.run != r.run {
                continue;
            }
            if realtime {
                // Real time: every frame since the last tick is taken, in order; the
                // newest one's header goes on with the estimate. Each keeps when it came (its
                // last hop's publication), in ticks of the robot's clock.
                if let Some(mut frame) = f.to_frame() {
                    frame.arrival = r
                        .origin_ns
                        .zip(f.header.hops().last())
                        .map(|(o, h)| (h.publish_ns as i64 - o as i64) as f64 / period_ns as f64);
                    if r.pending.len() == MAX_PENDING {
                        r.pending.remove(0);
                    }
                    r.pending.push(frame);
                    arrived = true;
                }
                if numbers_ignored
                    || r.features
                        .is_none_or(|old| f.header.frame() >= old.header.frame())
                {
                    r.features = Some(f);
                }
            } else {
                r.features = Some(f);
            }
        }
        while let Some(t) = truth.receive()? {
            if t.run == r.run {
                r.truth = Some(t);
                r.truths[t.header.tick as usize % TRUTHS] = Some(t);
            }
        }
        if realtime {
            // Estimates tick `o` with the pending frames of seq ≤ its tick (the rest wait).
            let estimate = |r: &mut Run, o: &Odometry| -> Result<()> {
                let tick = o.header.tick;
                let true_j = if r.method.is_oracle() {
                    // A tick's truth is sent before its odometry, but may have come in after
                    // this wake drained the truths.
                    while let Some(t) = truth.receive()? {
                        if t.run == r.run {
                            r.truths[t.header.tick as usize % TRUTHS] = Some(t);
                        }
                    }
                    // Never skip a tick (the recorder waits for each): without this tick's
                    // truth, the newest earlier one (the true J changes slowly).
                    let exact = r.truths[tick as usize % TRUTHS].filter(|t| t.header.tick == tick);
                    let t = exact.or_else(|| {
                        tracing::warn!(
                            tick,
                            "oracle: no truth for this tick; taking the newest before"
                        );
                        r.truths
                            .iter()
                            .flatten()
                            .filter(|t| t.header.tick < tick)
                            .max_by_key(|t| t.header.tick)
                            .copied()
                    });
                    t.and_then(|t| camera.plane_jacobian(&Vec2::from(t.robot)))
                } else {
                    None
                };
                // Only frames of this tick or before (after a stall, the odometry backlog is
                // worked off before the frames that came with it).
                let taken = if numbers_ignored {
                    r.pending.len()
                } else {
                    r.pending.iter().take_while(|f| f.seq <= tick).count()
                };
                let recv_ns = monotonic_ns();
                let est = r
                    .stage
                    .step_frames(&r.pending[..taken], &o.reading(), true_j.as_ref());
                if let Some(j) = &journal {
                    j.send(EstimatorInput::of(
                        o.header,
                        r.run,
                        &o.reading(),
                        &r.pending[..taken],
                        true_j.as_ref(),
                    ))?;
                }
                r.pending.drain(..taken);
                let mut header = r.features.map(|f| f.header).unwrap_or_default();
                header.tick = tick;
                header.tick_ns = o.header.tick_ns;
                header.frame_seq = est.frame_seq.unwrap_or(NO_FRAME);
                header.push_hop(StageId::Estimator, recv_ns, monotonic_ns());
                estimates.send(EstimateMsg::pack(header, r.run, &est))?;
                r.next_tick = tick + 1;
                Ok(())
            };
            // Every odometry tick, in order. (The odometry service sends a tick's truth
            // before its odometry.)
            while let Some(o) = odometry.receive()? {
                if o.run != r.run || o.header.tick < r.next_tick {
                    continue;
                }
                if r.origin_ns.is_none() && o.header.tick_ns != 0 {
                    r.origin_ns = Some(o.header.tick_ns - o.header.tick * period_ns);
                }
                match estimate_on {
                    // With the newest features there are.
                    EstimateOn::Tick => estimate(r, &o)?,
                    EstimateOn::Frame => {
                        // The tick before, if no frame came in it, is estimated now.
                        if let Some(prev) = r.odometry.filter(|p| p.header.tick >= r.next_tick) {
                            estimate(r, &prev)?;
                        }
                        r.odometry = Some(o);
                        // Frames left over from the tick before wait for this tick's first
                        // frame (or its end): taking them now would spend this tick's estimate
                        // on them, and every later frame would then wait a tick too.
                        // The run's last tick has no next one to end it: it ends one period on.
                        if o.header.tick + 1 >= steps {
                            r.last_end_ns = Some(monotonic_ns() + period_ns);
                        }
                    }
                }
            }
            // Frame mode: the first frame to arrive in the tick, at once.
            if estimate_on == EstimateOn::Frame
                && arrived
                && let Some(o) = r.odometry.filter(|o| o.header.tick >= r.next_tick)
                && r.pending
                    .first()
                    .is_some_and(|f| numbers_ignored || f.seq <= o.header.tick)
            {
                estimate(r, &o)?;
            }
            // Frame mode: the run's last tick, at its end if no frame came in it.
            if let Some(end) = r.last_end_ns {
                match r.odometry.filter(|o| o.header.tick >= r.next_tick) {
                    None => r.last_end_ns = None,
                    Some(o) => {
                        let now = monotonic_ns();
                        if now < end {
                            return Ok(Flow::WakeIn(Duration::from_nanos(end - now)));
                        }
                        estimate(r, &o)?;
                        r.last_end_ns = None;
                    }
                }
            }
            return Ok(Flow::Continue);
        }
        while let Some(o) = odometry.receive()? {
            if o.run == r.run {
                r.odometry = Some(o);
            }
        }
        let k = r.next_tick;
        let at_k = |h: &uvs_msg::Header| h.tick == k;
        let (Some(f), Some(o)) = (
            r.features.filter(|f| at_k(&f.header)),
            r.odometry.filter(|o| at_k(&o.header)),
        ) else {
            return Ok(Flow::Continue);
        };
        let true_j = if r.method.is_oracle() {
            let Some(t) = r.truth.filter(|t| at_k(&t.header)) else {
                return Ok(Flow::Continue);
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
        header.tick_ns = o.header.tick_ns;
        header.frame_seq = est.frame_seq.unwrap_or(NO_FRAME);
        header.push_hop(StageId::Estimator, recv_ns, monotonic_ns());
        estimates.send(EstimateMsg::pack(header, r.run, &est))?;
        r.next_tick += 1;
        Ok(Flow::Continue)
    })
}

/// Replays a resume file's journal through a fresh `stage`, then the odometry of the ticks the
/// estimator missed (with no frames: those were lost with it), and returns the next tick to
/// estimate. The stage is deterministic, so it ends in the state the lost process had (and
/// then as if no frame had come while it was down).
pub fn replay(stage: &mut EstimatorStage, resume: &Resume) -> u64 {
    let mut next = 0;
    for step in &resume.journal {
        stage.step_frames(
            &step.frames(),
            &step.reading(),
            step.true_jacobian().as_ref(),
        );
        next = step.tick + 1;
    }
    for &(tick, position) in &resume.missed {
        if tick < next {
            continue;
        }
        let reading = uvs_core::delay::OdometryReading {
            seq: tick,
            position: Vec2::from(position),
        };
        stage.step_frames(&[], &reading, None);
        next = tick + 1;
    }
    next
}
