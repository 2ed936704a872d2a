//! The recorder of a run: it reads every tick's truth, features, estimate and command off the
//! bus as the pipeline publishes them, paces a lock-step pipeline (the odometry may run
//! [`RECORDER_WINDOW`] ticks ahead of it), notices a stalled run or an exited service, and
//! turns the ticks into the run's [`RunRecord`] with the very [`record_step`] `uvs sim` uses.

use crate::children::Children;
use anyhow::{Result, bail};
use std::time::{Duration, Instant};
use uvs_bus::{Flow, Publisher, Subscriber, WaitMode, serve};
use uvs_config::Scenario;
use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::delay::Method;
use uvs_core::metrics::summarize;
use uvs_msg::{CommandMsg, Control, EstimateMsg, Features, Ready, Recorded, StageId, Truth};
use uvs_report::{FrameDelay, RunRecord, StepInputs, record_step};

/// Lock-step: ticks the pipeline may run ahead of the recorder (its queues hold 64).
pub const RECORDER_WINDOW: u64 = 4;

/// The supervisor's ports: run control and flow control out, readiness and the recorded
/// topics in.
pub(crate) struct Ports {
    pub(crate) control: Publisher<Control>,
    pub(crate) recorded: Publisher<Recorded>,
    pub(crate) ready: Subscriber<Ready>,
    pub(crate) truth: Subscriber<Truth>,
    pub(crate) features: Subscriber<Features>,
    pub(crate) estimate: Subscriber<EstimateMsg>,
    pub(crate) command: Subscriber<CommandMsg>,
}

/// The supervisor's view of one tick.
#[derive(Default, Clone, Copy)]
pub(crate) struct Partial {
    truth: Option<Truth>,
    features: Option<Features>,
    estimate: Option<EstimateMsg>,
    command: Option<CommandMsg>,
}

/// Records run `run` until every tick of it is complete (fails if the run stalls for 10 s, a
/// service exits, or a signal interrupts it).
pub(crate) fn record_run(
    ports: &Ports,
    children: &mut Children,
    scenario: &Scenario,
    run: u64,
) -> Result<Vec<Partial>> {
    let steps = scenario.run.steps as usize;
    let realtime = scenario.realtime();
    let mut ticks = vec![Partial::default(); steps];
    let mut complete = 0usize;
    let mut failure = None;
    let stall = Duration::from_secs(10);
    let mut last_progress = Instant::now();
    // Lock-step: woken by every sample. Real time: nothing waits for the recorder, so it wakes
    // on a timer and drains its queues (64 samples deep) a few times a second.
    let (listeners, interval) = if realtime {
        let period = uvs_service::millis(scenario.pipeline.period_ms);
        (
            vec![],
            (period * 16).clamp(Duration::from_millis(1), Duration::from_millis(200)),
        )
    } else {
        (
            vec![
                ports.truth.listener(),
                ports.features.listener(),
                ports.estimate.listener(),
                ports.command.listener(),
            ],
            Duration::from_millis(100),
        )
    };
    let stopped = serve::<anyhow::Error>(&listeners, WaitMode::Block, interval, || {
        macro_rules! drain {
            ($sub:expr, $field:ident) => {
                while let Some(s) = $sub.receive()? {
                    let k = s.header.tick as usize;
                    if s.run == run && k < steps {
                        ticks[k].$field = Some(s);
                    }
                }
            };
        }
        drain!(ports.truth, truth);
        drain!(ports.features, features);
        drain!(ports.estimate, estimate);
        drain!(ports.command, command);
        let before = complete;
        while complete < steps && {
            let p = &ticks[complete];
            p.truth.is_some()
                && (realtime || p.features.is_some())
                && p.estimate.is_some()
                && p.command.is_some()
        } {
            complete += 1;
            last_progress = Instant::now();
        }
        if complete > before && !realtime {
            // Lock-step flow control: the odometry may run RECORDER_WINDOW ticks ahead.
            ports.recorded.send(Recorded {
                run,
                upto: complete as u64 - 1,
                window: RECORDER_WINDOW,
            })?;
        }
        if complete < steps && last_progress.elapsed() > stall {
            let p = &ticks[complete];
            failure = Some(format!(
                "run {run} stalled at tick {complete} for {stall:?}: truth {}, features {}, estimate {}, command {}",
                p.truth.is_some(),
                p.features.is_some(),
                p.estimate.is_some(),
                p.command.is_some()
            ));
            return Ok(Flow::Stop);
        }
        if complete == steps {
            return Ok(Flow::Stop);
        }
        if let Some(e) = children.exited() {
            failure = Some(e);
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    })?;
    if stopped == uvs_bus::Stopped::Signal {
        bail!("interrupted");
    }
    if let Some(f) = failure {
        bail!(f);
    }
    Ok(ticks)
}

/// Turns the recorded ticks of run `run` into its record, each step through [`record_step`].
pub(crate) fn to_record(
    ticks: &[Partial],
    scenario: &Scenario,
    camera: &Camera,
    run: u64,
    method: Method,
    seed: u64,
) -> Result<RunRecord> {
    let mut rows = Vec::with_capacity(ticks.len());
    let mut errors = Vec::with_capacity(ticks.len());
    let mut frames = Vec::new();
    let mut last_seq = None;
    for (k, p) in ticks.iter().enumerate() {
        let (Some(t), Some(e), Some(c)) = (p.truth, p.estimate, p.command) else {
            bail!("run {run}: tick {k} incomplete");
        };
        // Lock-step: the features of tick k. Real time: the frame the estimator took at
        // tick k, if it took a new one (features are filed under their frame's tick).
        let features = if scenario.realtime() {
            let seq = e.header.frame().filter(|&s| Some(s) != last_seq);
            last_seq = e.header.frame();
            seq.and_then(|s| ticks.get(s as usize))
                .and_then(|p| p.features)
        } else {
            match p.features {
                Some(f) => Some(f),
                None => bail!("run {run}: tick {k} incomplete"),
            }
        };
        let delivered = features.and_then(|f| f.to_frame());
        if let (Some(seq), Some(hop)) = (
            delivered.as_ref().map(|d| d.seq),
            e.header
                .hops()
                .iter()
                .find(|h| h.stage == StageId::Estimator as u32),
        ) {
            frames.push(FrameDelay {
                lag_ticks: (k as u64).saturating_sub(seq),
                age_ns: hop.recv_ns.saturating_sub(e.header.capture_ns),
            })
        }
        let estimate = e.unpack();
        let (err, row) = record_step(
            camera,
            StepInputs {
                seed,
                method,
                tick: k as u64,
                robot: Vec2::from(t.robot),
                target: Vec2::from(t.target),
                delivered: delivered.as_ref(),
                estimate: &estimate,
                command: Vec2::from(c.dp),
            },
        );
        errors.push(err);
        rows.push(row);
    }
    let summary = summarize(&errors, &scenario.metrics);
    let end_to_end_ns = ticks
        .iter()
        .filter_map(|p| p.command)
        .filter_map(|c| uvs_probe::end_to_end(&c.header))
        .collect();
    Ok(RunRecord {
        frames,
        end_to_end_ns,
        method,
        seed,
        rows,
        errors,
        summary,
    })
}
