//! A recorded run as the estimator took it, and any method run over it open loop: the robot's
//! motion is what was recorded, whatever the method would have commanded.
//!
//! A real-time run's estimator publishes what it took at each tick (`uvs/estimator_input`: the
//! frames that arrived, the odometry, the true J of the oracle), so its inputs are read back as
//! they were. A lock-step run's are its features and odometry of each tick (`uvs/features`,
//! `uvs/odometry`), which is what the lock-step estimator pairs. Either way a fresh
//! [`EstimatorStage`] of the same method, fed those inputs, computes the recorded estimates
//! again, bit for bit: the stage is deterministic.

use std::collections::BTreeMap;
use uvs_config::Scenario;
use uvs_core::delay::{Estimate, FrameFeatures, Method, OdometryReading};
use uvs_core::{Mat2, Vec2};
use uvs_estimator::EstimatorStage;
use uvs_msg::{EstimateMsg, EstimatorInput, Features, Odometry, Truth, topic};
use uvs_record::{RecordError, Recording};

/// Why a recording cannot be re-estimated.
#[derive(Debug, thiserror::Error)]
pub enum OpenLoopError {
    /// The file does not read.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// It holds no inputs of an estimator.
    #[error(
        "{path}: holds neither uvs/estimator_input (a real-time run) nor uvs/odometry and uvs/features (a lock-step run): nothing an estimator took"
    )]
    NoInputs {
        /// The file.
        path: String,
    },
    /// The method needs what a recording of the pipeline does not hold.
    #[error(
        "--method {0}: it sees every frame undelayed, and a recording holds the frames as the estimator got them, delayed"
    )]
    Undelayed(Method),
    /// The scenario does not build the method's estimator.
    #[error("--method {method}: {reason}")]
    Method {
        /// The method.
        method: Method,
        /// Why.
        reason: String,
    },
}

/// What the estimator took at one tick, and what else the file says of that tick.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedTick {
    /// The tick.
    pub tick: u64,
    /// The odometry reading.
    pub reading: OdometryReading<2>,
    /// The frames that reached the estimator at this tick, oldest first.
    pub frames: Vec<FrameFeatures<2>>,
    /// The true Jacobian the recorded run's oracle was given.
    pub true_jacobian: Option<Mat2>,
    /// The tick's ground truth, if recorded.
    pub truth: Option<Truth>,
    /// The recorded run's own estimate of this tick.
    pub estimate: Option<EstimateMsg>,
}

/// One recorded run.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedRun {
    /// The run's index in the file.
    pub run: u64,
    /// Its ticks in order.
    pub ticks: Vec<RecordedTick>,
    /// The tick each frame was captured at, by frame number, from the camera's own samples
    /// (`uvs/frame`, `uvs/observed`) where recorded.
    pub captured: BTreeMap<u64, u64>,
}

impl RecordedRun {
    /// The tick frame `seq` was captured at: from the camera's samples, else its number (a
    /// camera numbers its frames by tick unless `camera.sequence` says otherwise).
    pub fn capture_tick(&self, seq: u64) -> u64 {
        self.captured.get(&seq).copied().unwrap_or(seq)
    }

    /// Where each frame the estimator took showed the robot and the target, by the tick it was
    /// captured at.
    pub fn observed(&self) -> BTreeMap<u64, (Option<Vec2>, Option<Vec2>)> {
        self.ticks
            .iter()
            .flat_map(|t| &t.frames)
            .map(|f| (self.capture_tick(f.seq), (f.robot, f.target)))
            .collect()
    }
}

/// Samples of one topic, by run then tick (the first of a tick, should a tick repeat).
fn by_run<T: uvs_msg::layout::Layout + uvs_record::Recordable + Copy>(
    r: &Recording,
    topic: &str,
) -> Result<BTreeMap<u64, BTreeMap<u64, T>>, RecordError> {
    let mut out: BTreeMap<u64, BTreeMap<u64, T>> = BTreeMap::new();
    if r.channel(topic).is_err() {
        return Ok(out);
    }
    for s in r.samples::<T>(topic)? {
        if let (Some(run), Some(h)) = (s.sample.run(), s.sample.header()) {
            out.entry(run)
                .or_default()
                .entry(h.tick)
                .or_insert(s.sample);
        }
    }
    Ok(out)
}

fn has(r: &Recording, topic: &str) -> bool {
    r.channel(topic).is_ok_and(|c| c.messages > 0)
}

/// The runs of a recording, as their estimator took them.
pub fn recorded_runs(r: &Recording) -> Result<Vec<RecordedRun>, OpenLoopError> {
    let truth = by_run::<Truth>(r, topic::TRUTH)?;
    let estimates = by_run::<EstimateMsg>(r, topic::ESTIMATE)?;
    let mut captured: BTreeMap<u64, BTreeMap<u64, u64>> = BTreeMap::new();
    if has(r, topic::FRAME) {
        r.frames(topic::FRAME, |f| {
            if let Some(seq) = f.header.header.frame() {
                captured
                    .entry(f.header.run)
                    .or_default()
                    .insert(seq, f.header.header.tick);
            }
            Ok(())
        })?;
    } else if has(r, topic::OBSERVED) {
        for s in r.samples::<Features>(topic::OBSERVED)? {
            if let Some(seq) = s.sample.header.frame() {
                captured
                    .entry(s.sample.run)
                    .or_default()
                    .insert(seq, s.sample.header.tick);
            }
        }
    }
    let mut runs: BTreeMap<u64, Vec<RecordedTick>> = BTreeMap::new();
    let extra = |run: u64, tick: u64| {
        (
            truth.get(&run).and_then(|t| t.get(&tick)).copied(),
            estimates.get(&run).and_then(|e| e.get(&tick)).copied(),
        )
    };
    if has(r, topic::ESTIMATOR_INPUT) {
        for s in r.samples::<EstimatorInput>(topic::ESTIMATOR_INPUT)? {
            let input = s.sample;
            let (truth, estimate) = extra(input.run, input.header.tick);
            runs.entry(input.run).or_default().push(RecordedTick {
                tick: input.header.tick,
                reading: input.reading(),
                frames: input.frames().collect(),
                true_jacobian: input.true_jacobian(),
                truth,
                estimate,
            });
        }
    } else if has(r, topic::ODOMETRY) && has(r, topic::FEATURES) {
        let features = by_run::<Features>(r, topic::FEATURES)?;
        for (run, odometry) in by_run::<Odometry>(r, topic::ODOMETRY)? {
            for (tick, o) in odometry {
                let (truth, estimate) = extra(run, tick);
                let frame = features
                    .get(&run)
                    .and_then(|f| f.get(&tick))
                    .and_then(Features::to_frame);
                runs.entry(run).or_default().push(RecordedTick {
                    tick,
                    reading: o.reading(),
                    frames: frame.into_iter().collect(),
                    true_jacobian: None,
                    truth,
                    estimate,
                });
            }
        }
    } else {
        return Err(OpenLoopError::NoInputs {
            path: r.path().display().to_string(),
        });
    }
    Ok(runs
        .into_iter()
        .map(|(run, mut ticks)| {
            ticks.sort_by_key(|t| t.tick);
            RecordedRun {
                run,
                ticks,
                captured: captured.remove(&run).unwrap_or_default(),
            }
        })
        .collect())
}

/// Runs `method` of `scenario` over a recorded run, open loop: one estimate per recorded tick.
/// The methods that see every frame undelayed (`oracle`, `undelayed`) are refused: a recording
/// holds the frames as the estimator got them.
pub fn run_open_loop(
    scenario: &Scenario,
    method: Method,
    run: &RecordedRun,
) -> Result<Vec<Estimate<2, 2>>, OpenLoopError> {
    if method.sees_undelayed_frames() {
        return Err(OpenLoopError::Undelayed(method));
    }
    let reason = |e: &dyn std::fmt::Display| OpenLoopError::Method {
        method,
        reason: e.to_string(),
    };
    let config = scenario.compensator(method).map_err(|e| reason(&e))?;
    let mut stage = EstimatorStage::new(config).map_err(|e| reason(&e))?;
    Ok(run
        .ticks
        .iter()
        .map(|t| stage.step_frames(&t.frames, &t.reading, None))
        .collect())
}
